//! The C export: one header-only C99 file, `static const` weights and `emaprog_predict`.

use super::{About, Layers, header_lines, write_rows};
use ema_infer::Error;
use std::fmt::Write as _;

/// Return code of `emaprog_predict` for a null pointer (C only; the others are ema-infer's).
pub const NULL_POINTER: i32 = -5;

/// A double as a C literal that parses back to the same bits: Rust's `{:e}` is the shortest
/// decimal that round-trips, and C99 compilers convert decimal constants correctly rounded.
fn literal(v: f64) -> String {
    format!("{v:e}")
}

/// `text` as a C string literal: printable ASCII as is, everything else as octal escapes.
fn c_string(text: &str) -> String {
    let mut out = String::from("\"");
    for b in text.bytes() {
        match b {
            b'"' | b'\\' | b'?' => {
                out.push('\\');
                out.push(b as char);
            }
            0x20..=0x7e => out.push(b as char),
            _ => {
                let _ = write!(out, "\\{b:03o}");
            }
        }
    }
    out.push('"');
    out
}

fn array(out: &mut String, name: &str, dims: &str, values: &[f64]) {
    let _ = writeln!(out, "static const double {name}{dims} = {{");
    write_rows(out, values, 4, "    ", literal);
    out.push_str("};\n");
}

fn matrix(out: &mut String, name: &str, dims: &str, values: &[f64], cols: usize) {
    let _ = writeln!(out, "static const double {name}{dims} = {{");
    for row in values.chunks(cols.max(1)) {
        out.push_str("    {\n");
        write_rows(out, row, 4, "        ", literal);
        out.push_str("    },\n");
    }
    out.push_str("};\n");
}

/// The header file.
pub(super) fn render(layers: &Layers, about: &About) -> String {
    let cost = layers.cost(8);
    let mut lines = header_lines(layers, about, "c", Some(&cost));
    lines.extend([
        format!(
            "Stack: {} bytes of buffers plus the frame; weights: {} bytes of read-only data.",
            cost.buffer_bytes, cost.weight_bytes
        ),
        String::new(),
        "int emaprog_predict(const double *signal, size_t n, double *k_out, size_t n_k):".into(),
        format!(
            "k_out receives the {} outputs for the {} samples of signal; returns EMAPROG_OK (0),",
            layers.n_out, layers.n_in
        ),
        "or a negative EMAPROG_ERR_* code and leaves k_out untouched. Double precision, the".into(),
        "arithmetic of `emaprog identify` operation for operation (the same sums in the same"
            .into(),
        "order: keep floating-point contraction off, as -std=c99 does, for the same bits).".into(),
        "Header-only C99; needs libm alone (tanh, isfinite: link with -lm).".into(),
    ]);
    let mut out = String::from("/*\n");
    for line in lines {
        if line.is_empty() {
            out.push_str(" *\n");
        } else {
            let _ = writeln!(out, " * {line}");
        }
    }
    out.push_str(" */\n");
    let _ = write!(
        out,
        "#ifndef EMAPROG_MODEL_H\n#define EMAPROG_MODEL_H\n\n#include <math.h>\n#include <stddef.h>\n\n\
         #define EMAPROG_N_INPUTS {}\n#define EMAPROG_N_HIDDEN {}\n#define EMAPROG_N_OUTPUTS {}\n\
         #define EMAPROG_MULTIPLY_ADDS {}\n#define EMAPROG_TANH {}\n#define EMAPROG_BUFFER_BYTES {}\n\n",
        layers.n_in,
        layers.n_hidden,
        layers.n_out,
        cost.multiply_adds,
        cost.tanh,
        cost.buffer_bytes
    );
    let codes = [
        ("OK", 0, "an estimate in k_out"),
        (
            "ERR_SIGNAL_LENGTH",
            Error::SignalLength {
                expected: 0,
                got: 0,
            }
            .code(),
            "n is not EMAPROG_N_INPUTS",
        ),
        (
            "ERR_OUTPUT_LENGTH",
            Error::OutputLength {
                expected: 0,
                got: 0,
            }
            .code(),
            "n_k is not EMAPROG_N_OUTPUTS",
        ),
        (
            "ERR_NOT_FINITE",
            Error::NotFinite { index: 0 }.code(),
            "a sample is infinite or NaN",
        ),
        (
            "ERR_RESULT_NOT_FINITE",
            Error::ResultNotFinite { index: 0 }.code(),
            "the signal is so far out of range that an output overflowed",
        ),
        ("ERR_NULL", NULL_POINTER, "signal or k_out is NULL"),
    ];
    out.push_str("/* Return codes of emaprog_predict. */\n");
    for (name, code, meaning) in codes {
        let value = if code < 0 {
            format!("({code})")
        } else {
            code.to_string()
        };
        let _ = writeln!(out, "#define EMAPROG_{name} {value} /* {meaning} */");
    }
    out.push_str("\n/* Names of the outputs, in order. */\n");
    let names: Vec<String> = layers.output_names.iter().map(|n| c_string(n)).collect();
    let _ = writeln!(
        out,
        "static const char *const emaprog_output_names[EMAPROG_N_OUTPUTS] = {{{}}};\n",
        names.join(", ")
    );
    out.push_str("/* Input scaling: x = (signal - offset) * gain - 1. */\n");
    array(
        &mut out,
        "emaprog_input_offset",
        "[EMAPROG_N_INPUTS]",
        &layers.input_offset,
    );
    array(
        &mut out,
        "emaprog_input_gain",
        "[EMAPROG_N_INPUTS]",
        &layers.input_gain,
    );
    out.push_str("/* Hidden layer: h = tanh(w1 x + b1). */\n");
    matrix(
        &mut out,
        "emaprog_w1",
        "[EMAPROG_N_HIDDEN][EMAPROG_N_INPUTS]",
        &layers.w1,
        layers.n_in,
    );
    array(&mut out, "emaprog_b1", "[EMAPROG_N_HIDDEN]", &layers.b1);
    out.push_str("/* Output layer: y = w2 h + b2. */\n");
    matrix(
        &mut out,
        "emaprog_w2",
        "[EMAPROG_N_OUTPUTS][EMAPROG_N_HIDDEN]",
        &layers.w2,
        layers.n_hidden,
    );
    array(&mut out, "emaprog_b2", "[EMAPROG_N_OUTPUTS]", &layers.b2);
    out.push_str("/* Output scaling: k = (y + 1) / gain + offset. */\n");
    array(
        &mut out,
        "emaprog_output_offset",
        "[EMAPROG_N_OUTPUTS]",
        &layers.output_offset,
    );
    array(
        &mut out,
        "emaprog_output_gain",
        "[EMAPROG_N_OUTPUTS]",
        &layers.output_gain,
    );
    out.push_str(FUNCTIONS);
    out.push_str("\n#endif /* EMAPROG_MODEL_H */\n");
    out
}

/// The forward pass: ema-infer's, line for line.
const FUNCTIONS: &str = r#"
/* Sum of a[i] * b[i]: eight interleaved partial sums (in scalars, which GCC vectorises at -O2),
 * combined pairwise, then the tail. */
static inline double emaprog_dot_(const double *a, const double *b, size_t n)
{
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0, s5 = 0.0, s6 = 0.0, s7 = 0.0;
    double tail = 0.0;
    size_t chunks = n / 8, c, i;
    for (c = 0; c < chunks; c++) {
        const double *x = a + 8 * c, *y = b + 8 * c;
        s0 = s0 + x[0] * y[0];
        s1 = s1 + x[1] * y[1];
        s2 = s2 + x[2] * y[2];
        s3 = s3 + x[3] * y[3];
        s4 = s4 + x[4] * y[4];
        s5 = s5 + x[5] * y[5];
        s6 = s6 + x[6] * y[6];
        s7 = s7 + x[7] * y[7];
    }
    for (i = 8 * chunks; i < n; i++) {
        tail = tail + a[i] * b[i];
    }
    return ((s0 + s4) + (s1 + s5)) + ((s2 + s6) + (s3 + s7)) + tail;
}

static inline int emaprog_predict(const double *signal, size_t n, double *k_out, size_t n_k)
{
    double x[EMAPROG_N_INPUTS];
    double h[EMAPROG_N_HIDDEN];
    double k[EMAPROG_N_OUTPUTS];
    size_t i;
    if (signal == NULL || k_out == NULL) {
        return EMAPROG_ERR_NULL;
    }
    if (n != EMAPROG_N_INPUTS) {
        return EMAPROG_ERR_SIGNAL_LENGTH;
    }
    if (n_k != EMAPROG_N_OUTPUTS) {
        return EMAPROG_ERR_OUTPUT_LENGTH;
    }
    for (i = 0; i < EMAPROG_N_INPUTS; i++) {
        if (!isfinite(signal[i])) {
            return EMAPROG_ERR_NOT_FINITE;
        }
        x[i] = (signal[i] - emaprog_input_offset[i]) * emaprog_input_gain[i] + -1.0;
    }
    for (i = 0; i < EMAPROG_N_HIDDEN; i++) {
        h[i] = tanh(emaprog_dot_(emaprog_w1[i], x, EMAPROG_N_INPUTS) + emaprog_b1[i]);
    }
    for (i = 0; i < EMAPROG_N_OUTPUTS; i++) {
        double y = emaprog_dot_(emaprog_w2[i], h, EMAPROG_N_HIDDEN) + emaprog_b2[i];
        k[i] = (y - -1.0) / emaprog_output_gain[i] + emaprog_output_offset[i];
        if (!isfinite(k[i])) {
            return EMAPROG_ERR_RESULT_NOT_FINITE;
        }
    }
    for (i = 0; i < EMAPROG_N_OUTPUTS; i++) {
        k_out[i] = k[i];
    }
    return EMAPROG_OK;
}
"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::tests::small_model;

    #[test]
    fn literals_round_trip_and_strings_escape() {
        for v in [0.1, -0.0, 1.0, 5e-324, f64::MAX, -1.2345678901234567e-8] {
            let text = literal(v);
            assert_eq!(
                text.parse::<f64>().unwrap().to_bits(),
                v.to_bits(),
                "{text}"
            );
        }
        assert_eq!(literal(1.0), "1e0");
        assert_eq!(c_string("k1"), "\"k1\"");
        assert_eq!(c_string("a\"b\\c?é\n"), "\"a\\\"b\\\\c\\?\\303\\251\\012\"");
    }

    #[test]
    fn the_header_declares_the_shape_the_codes_and_every_constant() {
        let model = small_model();
        let text = render(&Layers::of(&model), &About::default());
        for needle in [
            "#define EMAPROG_N_INPUTS 7\n",
            "#define EMAPROG_N_HIDDEN 3\n",
            "#define EMAPROG_N_OUTPUTS 2\n",
            "#define EMAPROG_MULTIPLY_ADDS 34\n",
            "#define EMAPROG_ERR_SIGNAL_LENGTH (-1)",
            "#define EMAPROG_ERR_NULL (-5)",
            "{\"k1\", \"k4\"}",
            "static inline int emaprog_predict(const double *signal, size_t n, double *k_out, size_t n_k)",
        ] {
            assert!(text.contains(needle), "missing {needle:?}");
        }
        let w1 = Layers::of(&model).w1;
        assert!(w1.iter().all(|&w| text.contains(&literal(w))));
    }
}
