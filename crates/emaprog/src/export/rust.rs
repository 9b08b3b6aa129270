//! The Rust export: one source file, the weights as a `static ema_infer::Weights` and the network
//! over them.

use super::{About, Float, Layers, header_lines, write_rows};
use std::fmt::Write as _;

/// A constant as a Rust literal of `float` that parses back to the same bits (`{:e}` is the
/// shortest decimal that round-trips, in f64 or in f32).
fn literal(v: f64, float: Float) -> String {
    match float {
        Float::F64 => format!("{v:e}"),
        Float::F32 => format!("{:e}", v as f32),
    }
}

fn field(out: &mut String, name: &str, values: &[f64], float: Float) {
    let _ = writeln!(out, "    {name}: [");
    write_rows(out, values, 4, "        ", |v| literal(v, float));
    out.push_str("    ],\n");
}

fn matrix_field(out: &mut String, name: &str, values: &[f64], cols: usize, float: Float) {
    let _ = writeln!(out, "    {name}: [");
    for row in values.chunks(cols.max(1)) {
        out.push_str("        [\n");
        write_rows(out, row, 4, "            ", |v| literal(v, float));
        out.push_str("        ],\n");
    }
    out.push_str("    ],\n");
}

/// The source file.
pub(super) fn render(layers: &Layers, about: &About, float: Float) -> String {
    let cost = layers.cost(float.bytes());
    let t = float.as_str();
    let mut out = String::new();
    for line in header_lines(layers, about, "rust", Some(&cost)) {
        let _ = writeln!(out, "// {line}");
    }
    let _ = write!(
        out,
        "// Stack: {} bytes of buffers plus the frame; weights: {} bytes of read-only data.\n\
         //\n\
         // With the `ema-infer` crate (no_std, no allocation, no panicking path):\n\
         // `NETWORK.predict(&signal)` gives the N_OUTPUTS levels in the order of OUTPUT_NAMES, or\n\
         // an `ema_infer::Error`; in {t}, the arithmetic of `emaprog identify` operation for\n\
         // operation{}.\n\n",
        cost.buffer_bytes,
        cost.weight_bytes,
        match float {
            Float::F64 => "",
            Float::F32 => " but rounded to single precision",
        }
    );
    let _ = write!(
        out,
        "/// Samples per signal.\npub const N_INPUTS: usize = {};\n\
         /// Hidden tanh neurons.\npub const N_HIDDEN: usize = {};\n\
         /// Outputs.\npub const N_OUTPUTS: usize = {};\n\
         /// Names of the outputs, in order.\npub const OUTPUT_NAMES: [&str; N_OUTPUTS] = {:?};\n\n",
        layers.n_in, layers.n_hidden, layers.n_out, layers.output_names
    );
    let _ = write!(
        out,
        "/// The weights, in read-only memory.\n\
         #[rustfmt::skip]\n\
         #[allow(clippy::approx_constant, clippy::excessive_precision, clippy::unreadable_literal)]\n\
         pub static WEIGHTS: ema_infer::Weights<{t}, N_INPUTS, N_HIDDEN, N_OUTPUTS> = ema_infer::Weights {{\n"
    );
    field(&mut out, "input_offset", &layers.input_offset, float);
    field(&mut out, "input_gain", &layers.input_gain, float);
    matrix_field(&mut out, "w1", &layers.w1, layers.n_in, float);
    field(&mut out, "b1", &layers.b1, float);
    matrix_field(&mut out, "w2", &layers.w2, layers.n_hidden, float);
    field(&mut out, "b2", &layers.b2, float);
    field(&mut out, "output_offset", &layers.output_offset, float);
    field(&mut out, "output_gain", &layers.output_gain, float);
    let _ = write!(
        out,
        "}};\n\n\
         /// The network: `NETWORK.predict(&signal)`.\n\
         pub static NETWORK: ema_infer::Network<{t}, N_INPUTS, N_HIDDEN, N_OUTPUTS> =\n    \
         ema_infer::Network::new(&WEIGHTS);\n"
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::tests::small_model;

    #[test]
    fn literals_round_trip_in_their_type() {
        for v in [0.1, -0.0, 1.0, 1e-300, -1.2345678901234567e-8] {
            let text = literal(v, Float::F64);
            assert_eq!(text.parse::<f64>().unwrap().to_bits(), v.to_bits());
            let text = literal(v, Float::F32);
            assert_eq!(text.parse::<f32>().unwrap().to_bits(), (v as f32).to_bits());
        }
    }

    #[test]
    fn the_file_names_its_sizes_and_type() {
        let layers = Layers::of(&small_model());
        let text = render(&layers, &About::default(), Float::F32);
        for needle in [
            "pub const N_INPUTS: usize = 7;",
            "pub const OUTPUT_NAMES: [&str; N_OUTPUTS] = [\"k1\", \"k4\"];",
            "ema_infer::Weights<f32, N_INPUTS, N_HIDDEN, N_OUTPUTS>",
            "ema_infer::Network::new(&WEIGHTS)",
        ] {
            assert!(text.contains(needle), "missing {needle:?}");
        }
    }
}
