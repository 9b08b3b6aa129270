//! A trained network as code for the actuator's own computer: a header-only C99 file, a Rust
//! source file over `ema-infer`, or an ONNX model, each computing what `emaprog identify` does.
//!
//! The C and Rust exports carry the model's constants unchanged (doubles printed shortest
//! round-trip, which C and Rust parse back to the same bits) and do its arithmetic operation for
//! operation: the same scaling formulas and the same order of every sum, so they agree with
//! `emaprog identify` but for tanh, which comes from the target's libm (identify's own is within
//! 4 ulp of glibc's: results agree to their last few bits). The ONNX export folds both scalings
//! into the layers and runs in float32.

pub mod bench;
mod c;
mod onnx;
mod rust;

use crate::network::Network;
use crate::provenance::CODE_VERSION;
use ema_infer::Cost;
use ema_nn::Model;
use std::path::Path;

/// What to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// One header-only C99 file: `static const` weights and `emaprog_predict`, double precision.
    C,
    /// One Rust source file: the weights as a `static ema_infer::Weights` and the network over it.
    Rust,
    /// An ONNX model (opset 13, float32), the scalings folded into the layers.
    Onnx,
}

impl Format {
    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Format::C => "c",
            Format::Rust => "rust",
            Format::Onnx => "onnx",
        }
    }
}

/// The scalar type of a Rust export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Float {
    /// Double precision: the model's constants unchanged.
    #[default]
    F64,
    /// Single precision, for targets whose FPU has no doubles: constants rounded to f32.
    F32,
}

impl Float {
    /// The Rust type name.
    pub fn as_str(self) -> &'static str {
        match self {
            Float::F64 => "f64",
            Float::F32 => "f32",
        }
    }

    /// Bytes per scalar.
    pub fn bytes(self) -> usize {
        match self {
            Float::F64 => 8,
            Float::F32 => 4,
        }
    }
}

/// Why an export could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file could not be read or written, or a program not started.
    #[error("cannot use {path}: {source}")]
    Io {
        /// The file or program.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A combination of options no export has.
    #[error("{0}")]
    Unsupported(String),
    /// A network of the asked shape cannot be built (a size of 0).
    #[error(transparent)]
    Model(#[from] ema_nn::NnError),
    /// A program the benchmark runs failed or answered nonsense.
    #[error("{program}: {message}")]
    Tool {
        /// The program.
        program: String,
        /// What went wrong (its stderr).
        message: String,
    },
}

/// A network's constants as the exports lay them out: row-major layers (one row per hidden
/// neuron or output) between the two `mapminmax` scalings.
#[derive(Clone, Debug, PartialEq)]
pub struct Layers {
    /// Signal samples I.
    pub n_in: usize,
    /// Hidden neurons H.
    pub n_hidden: usize,
    /// Outputs O.
    pub n_out: usize,
    /// Input scaling offsets, signal units.
    pub input_offset: Vec<f64>,
    /// Input scaling gains, 1/signal units.
    pub input_gain: Vec<f64>,
    /// `H × I` hidden weights.
    pub w1: Vec<f64>,
    /// Hidden biases.
    pub b1: Vec<f64>,
    /// `O × H` output weights.
    pub w2: Vec<f64>,
    /// Output biases.
    pub b2: Vec<f64>,
    /// Output scaling offsets, units of k.
    pub output_offset: Vec<f64>,
    /// Output scaling gains, 1/units of k.
    pub output_gain: Vec<f64>,
    /// Names of the outputs.
    pub output_names: Vec<String>,
}

impl Layers {
    /// The constants of `model`.
    pub fn of(model: &Model) -> Self {
        let net = &model.network;
        let s = net.shape();
        Self {
            n_in: s.n_in,
            n_hidden: s.n_hidden,
            n_out: s.n_out,
            input_offset: model.input_scaler.x_offset.clone(),
            input_gain: model.input_scaler.gain.clone(),
            w1: net.w1(),
            b1: net.b1(),
            w2: net.w2(),
            b2: net.b2(),
            output_offset: model.target_scaler.x_offset.clone(),
            output_gain: model.target_scaler.gain.clone(),
            output_names: model.output_names.clone(),
        }
    }

    /// What one forward pass costs in scalars of `scalar_bytes` bytes.
    pub fn cost(&self, scalar_bytes: usize) -> Cost {
        Cost::of(self.n_in, self.n_hidden, self.n_out, scalar_bytes)
    }

    /// Multiply-adds per signal of the ONNX export, whose layers absorbed the scalings:
    /// `H·I + O·H`.
    pub fn folded_multiply_adds(&self) -> usize {
        self.n_hidden * self.n_in + self.n_out * self.n_hidden
    }

    /// `I → H → O`, e.g. `100 → 80 → 5`.
    pub fn shape_label(&self) -> String {
        format!("{} → {} → {}", self.n_in, self.n_hidden, self.n_out)
    }
}

/// What an export says in its header about where it came from and what it expects.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct About {
    /// One fact a line, e.g. `model: models/N80 (weights sha256 …)`.
    pub lines: Vec<String>,
}

impl About {
    /// The facts of a model folder loaded as `net`: where it is, its weights' checksum, the
    /// signal it reads (channels, samples, sampling, command), the data it was trained on.
    pub fn of(net: &Network, dir: &Path) -> Result<Self, ExportError> {
        // The sidecar's checksum of the weights, which loading the model has just verified.
        let sidecar = dir.join(ema_nn::model::SIDECAR_FILE);
        let text = std::fs::read(&sidecar).map_err(|source| ExportError::Io {
            path: sidecar.display().to_string(),
            source,
        })?;
        let sha = serde_json::from_slice::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["weights_sha256"].as_str().map(str::to_string))
            .unwrap_or_else(|| "unknown".into());
        let id = &net.identity;
        let channels = ema_sim::Channel::join(net.channels());
        let mut lines = vec![
            format!("model: {} (weights sha256 {sha})", dir.display()),
            format!(
                "signal: {} samples of {channels} ({} sampling, {} s apart), under the command {}, simulator {}",
                net.signal_width(),
                id.sampling.as_str(),
                id.params.dt_sample,
                id.command.label(),
                id.model_version,
            ),
            format!(
                "trained on: {} rows, dataset sha256 {}, parameters {}",
                id.rows, id.dataset_sha256, id.params_hash
            ),
            format!("outputs: {}", net.model.output_names.join(", ")),
        ];
        if let Some(level) = net.answering_noise_level() {
            lines.push(format!(
                "measurement noise: answers signals with {level} % noise (of each channel's RMS), folded into the first layer"
            ));
        }
        Ok(Self { lines })
    }
}

/// `model` as a `format` file, described by `about`; `float` is the scalar type of a Rust
/// export (C is double, ONNX float32).
pub fn export(
    model: &Model,
    about: &About,
    format: Format,
    float: Float,
) -> Result<Vec<u8>, ExportError> {
    if float != Float::F64 && format != Format::Rust {
        return Err(ExportError::Unsupported(format!(
            "--float {}: only the Rust export has a choice (C is double, ONNX float32)",
            float.as_str()
        )));
    }
    let layers = Layers::of(model);
    Ok(match format {
        Format::C => c::render(&layers, about).into_bytes(),
        Format::Rust => rust::render(&layers, about, float).into_bytes(),
        Format::Onnx => onnx::render(&layers, about),
    })
}

/// The lines every export's header opens with: what wrote it, the function, and `cost`, the
/// operations of the unfolded pass (C, Rust).
fn header_lines(layers: &Layers, about: &About, format: &str, cost: Option<&Cost>) -> Vec<String> {
    let mut lines = vec![
        format!("Generated by {CODE_VERSION} (`emaprog export --format {format}`); do not edit."),
        String::new(),
    ];
    lines.extend(about.lines.iter().map(|l| printable(l)));
    lines.extend([
        String::new(),
        format!(
            "k = f(signal), {}: mapminmax scaling, tanh hidden layer, linear output, mapminmax back.",
            layers.shape_label()
        ),
    ]);
    lines.extend(cost.map(|cost| format!(
        "Per signal, whatever its values: {} multiply-adds, {} other additions, {} tanh, {} divisions, {} finiteness tests.",
        cost.multiply_adds, cost.additions, cost.tanh, cost.divisions, cost.finiteness_tests
    )));
    lines
}

/// `text` with control characters replaced, safe inside a one-line comment.
fn printable(text: &str) -> String {
    text.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect::<String>()
        .replace("*/", "* /")
}

/// Writes `values` as comma-separated literals, `per_line` to a line, each line indented by
/// `indent`; `literal` formats one value.
fn write_rows(
    out: &mut String,
    values: &[f64],
    per_line: usize,
    indent: &str,
    literal: impl Fn(f64) -> String,
) {
    for line in values.chunks(per_line.max(1)) {
        out.push_str(indent);
        let items: Vec<String> = line.iter().map(|&v| literal(v)).collect();
        out.push_str(&items.join(", "));
        out.push_str(",\n");
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ema_nn::{MinMaxScaler, Shape};

    /// A 7 → 3 → 2 model with a constant input feature (passed through by the scaler).
    pub(crate) fn small_model() -> Model {
        let rows: Vec<f64> = (0..40)
            .flat_map(|r| {
                (0..7).map(move |i| {
                    if i == 2 {
                        4.5
                    } else {
                        ((r * 7 + i) as f64 * 0.37).sin() * 3.0 + 2.0
                    }
                })
            })
            .collect();
        let input_scaler = MinMaxScaler::fit(&rows, 7).unwrap();
        assert_eq!(
            (input_scaler.gain[2], input_scaler.x_offset[2]),
            (1.0, -1.0)
        );
        let targets: Vec<f64> = (0..40)
            .flat_map(|r| [0.25 + r as f64 / 80.0, 0.7 - r as f64 / 100.0])
            .collect();
        Model {
            network: ema_nn::Network::nguyen_widrow(Shape::new(7, 3, 2).unwrap(), 5).unwrap(),
            input_scaler,
            target_scaler: MinMaxScaler::fit(&targets, 2).unwrap(),
            output_names: vec!["k1".into(), "k4".into()],
            data_identity: serde_json::Value::Null,
            training: None,
        }
    }

    #[test]
    fn the_layers_are_the_models_constants() {
        let model = small_model();
        let layers = Layers::of(&model);
        assert_eq!((layers.n_in, layers.n_hidden, layers.n_out), (7, 3, 2));
        assert_eq!(layers.w1.len(), 21);
        assert_eq!(layers.cost(8).multiply_adds, 7 + 21 + 6);
        assert_eq!(layers.folded_multiply_adds(), 21 + 6);
        assert_eq!(layers.shape_label(), "7 → 3 → 2");
    }

    #[test]
    fn only_rust_exports_choose_their_float() {
        let model = small_model();
        let about = About::default();
        for format in [Format::C, Format::Onnx] {
            let err = export(&model, &about, format, Float::F32).unwrap_err();
            assert!(err.to_string().contains("--float f32"), "{err}");
        }
        assert!(export(&model, &about, Format::Rust, Float::F32).is_ok());
    }

    #[test]
    fn header_text_cannot_end_a_comment_or_a_line() {
        assert_eq!(printable("a */ b\nc"), "a * / b?c");
    }
}
