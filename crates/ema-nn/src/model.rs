//! The trained model, its files (`model.safetensors` + `model.json`) and prediction.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::data::hex;
use crate::error::{NnError, Result, io_err, json_err};
use crate::network::{Network, Shape};
use crate::scaler::MinMaxScaler;
use crate::train::{HistorySummary, TrainConfig, atomic_write};

/// Version of the model file format written by this build.
pub const MODEL_FORMAT_VERSION: u32 = 1;
/// Format tag written in `model.json`.
pub const MODEL_FORMAT: &str = "ema-nn/shallow-tanh";
/// File name of the weights inside a model folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of the JSON sidecar inside a model folder.
pub const SIDECAR_FILE: &str = "model.json";

/// Caller-supplied metadata attached to a trained model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Names of the outputs, e.g. `["k1", …, "k5"]` (empty: `y1…yK`).
    pub output_names: Vec<String>,
    /// Identity of the training data (dataset model version, parameter hash, command, design…).
    pub data_identity: serde_json::Value,
}

/// How the model was trained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    /// The full training configuration.
    pub config: TrainConfig,
    /// Summary of the run.
    pub summary: HistorySummary,
    /// Where LM's curvature subsets came from (sub-sampled runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curvature_subsets: Option<SubsetStream>,
    /// The principal-component input processing it trained with (folded into the first layer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_pca: Option<crate::pca::PcaInfo>,
}

/// The random stream of LM's sub-sampled curvature: epoch e (1-based) built JᵀJ from `samples`
/// training rows drawn without replacement by `rng` seeded with `seed` on stream
/// `first_stream + e − 1` (with `by_weight`, with replacement and in proportion to the rows'
/// weights: [`crate::train::curvature_rows_of`]).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SubsetStream {
    /// The generator (`ChaCha8`).
    pub rng: String,
    /// Its seed (the run's).
    pub seed: u64,
    /// The stream of the first epoch.
    pub first_stream: u64,
    /// Rows drawn per epoch.
    pub samples: usize,
    /// Training rows they were drawn from.
    pub of_rows: usize,
    /// Whether the rows were weighted and drawn in proportion to their weights.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub by_weight: bool,
}

/// A network with the scalings that map raw signals to it and its outputs back to k.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    /// The network on scaled data.
    pub network: Network,
    /// `mapminmax` scaling of the inputs.
    pub input_scaler: MinMaxScaler,
    /// `mapminmax` scaling of the targets.
    pub target_scaler: MinMaxScaler,
    /// Names of the outputs (length K).
    pub output_names: Vec<String>,
    /// Identity of the training data, free-form JSON supplied by the caller.
    pub data_identity: serde_json::Value,
    /// Training configuration and summary, if the model came from [`crate::train()`].
    pub training: Option<TrainingInfo>,
}

#[derive(Serialize, Deserialize)]
struct Sidecar {
    format: String,
    format_version: u32,
    n_inputs: usize,
    n_hidden: usize,
    n_outputs: usize,
    hidden_activation: String,
    output_activation: String,
    input_scaling: MinMaxScaler,
    target_scaling: MinMaxScaler,
    output_names: Vec<String>,
    data_identity: serde_json::Value,
    training: Option<TrainingInfo>,
    weights_file: String,
    weights_sha256: String,
}

/// Scratch buffers for allocation-free prediction, sized for one model shape.
#[derive(Clone, Debug)]
pub struct PredictScratch {
    x: Vec<f64>,
    h: Vec<f64>,
    y: Vec<f64>,
}

impl PredictScratch {
    /// Buffers for `model`'s sizes.
    pub fn new(model: &Model) -> Self {
        let s = model.network.shape();
        Self {
            x: vec![0.0; s.n_in],
            h: vec![0.0; s.n_hidden],
            y: vec![0.0; s.n_out],
        }
    }
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Model {
    /// Checks that the scalers and names agree with the network's sizes.
    pub fn validate(&self) -> Result<()> {
        let s = self.network.shape();
        self.input_scaler.validate("input_scaling")?;
        self.target_scaler.validate("target_scaling")?;
        for (field, got, expected, size) in [
            ("input_scaling", self.input_scaler.len(), s.n_in, "n_inputs"),
            (
                "target_scaling",
                self.target_scaler.len(),
                s.n_out,
                "n_outputs",
            ),
            (
                "output_names",
                self.output_names.len(),
                s.n_out,
                "n_outputs",
            ),
        ] {
            if got != expected {
                return Err(NnError::BadField {
                    field: field.into(),
                    reason: format!("{got} entries, but `{size}` is {expected}"),
                });
            }
        }
        Ok(())
    }

    /// The model with its last input held at `value` (raw units) and folded into the first
    /// layer's biases: one input fewer, the same answers for every signal whose last input is
    /// `value`. A network that reads a condition (the noise level, say) after its signal becomes
    /// a plain network of the signal at that condition.
    pub fn with_last_input_fixed(&self, value: f64) -> Result<Model> {
        let s = self.network.shape();
        if s.n_in < 2 || !value.is_finite() {
            return Err(NnError::BadField {
                field: "fixed input".into(),
                reason: format!(
                    "{value} for the last of {} inputs: needs ≥ 2 inputs and a finite value",
                    s.n_in
                ),
            });
        }
        let last = s.n_in - 1;
        let scaled = self.input_scaler.transform_feature(last, value);
        let mut b1 = self.network.b1();
        let kept: Vec<f64> = self
            .network
            .w1()
            .chunks_exact(s.n_in)
            .zip(&mut b1)
            .flat_map(|(row, b)| {
                *b += row[last] * scaled;
                row[..last].to_vec()
            })
            .collect();
        let shape = Shape::new(last, s.n_hidden, s.n_out)?;
        let network =
            Network::from_layers(shape, &kept, &b1, &self.network.w2(), &self.network.b2())?;
        Ok(Model {
            network,
            input_scaler: self.input_scaler.first_features(last),
            ..self.clone()
        })
    }

    /// Predicts k (original units) for one raw signal; allocation-free.
    pub fn predict_into(
        &self,
        signal: &[f64],
        scratch: &mut PredictScratch,
        out: &mut [f64],
    ) -> Result<()> {
        let s = self.network.shape();
        for (what, got, expected) in [
            ("signal", signal.len(), s.n_in),
            ("output buffer", out.len(), s.n_out),
            ("scratch inputs", scratch.x.len(), s.n_in),
            ("scratch hidden", scratch.h.len(), s.n_hidden),
            ("scratch outputs", scratch.y.len(), s.n_out),
        ] {
            if got != expected {
                return Err(NnError::ShapeMismatch {
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        self.input_scaler.transform_into(signal, &mut scratch.x);
        crate::forward::forward(
            s,
            self.network.params(),
            &scratch.x,
            &mut scratch.h,
            &mut scratch.y,
        );
        self.target_scaler.inverse_into(&scratch.y, out);
        Ok(())
    }

    /// Predicts k (original units) for one raw signal.
    pub fn predict(&self, signal: &[f64]) -> Result<Vec<f64>> {
        let mut scratch = PredictScratch::new(self);
        let mut out = vec![0.0; self.network.shape().n_out];
        self.predict_into(signal, &mut scratch, &mut out)?;
        Ok(out)
    }

    /// Predicts for a row-major matrix of raw signals (batched faer kernels); returns row-major
    /// `n × K` outputs in original units.
    pub fn predict_batch(&self, signals: &[f64], threads: usize) -> Result<Vec<f64>> {
        let s = self.network.shape();
        if !signals.len().is_multiple_of(s.n_in) {
            return Err(NnError::ShapeMismatch {
                what: "signals (a multiple of n_inputs)".into(),
                expected: s.n_in,
                got: signals.len(),
            });
        }
        let x = self.input_scaler.transform(signals);
        let y = self.network.forward_batch(&x, threads)?;
        Ok(self.target_scaler.inverse(&y))
    }

    fn weights_bytes(&self) -> Result<Vec<u8>> {
        let n = &self.network;
        let s = n.shape();
        let tensors = [
            ("b1", f64_bytes(&n.b1()), vec![s.n_hidden]),
            ("b2", f64_bytes(&n.b2()), vec![s.n_out]),
            ("w1", f64_bytes(&n.w1()), vec![s.n_hidden, s.n_in]),
            ("w2", f64_bytes(&n.w2()), vec![s.n_out, s.n_hidden]),
        ];
        let mut views = Vec::new();
        for (name, bytes, shape) in &tensors {
            let v = TensorView::new(Dtype::F64, shape.clone(), bytes).map_err(|e| {
                NnError::CorruptModel {
                    path: WEIGHTS_FILE.into(),
                    reason: e.to_string(),
                }
            })?;
            views.push((name.to_string(), v));
        }
        let mut info = HashMap::new();
        info.insert("format".to_string(), MODEL_FORMAT.to_string());
        safetensors::serialize(views, Some(info)).map_err(|e| NnError::CorruptModel {
            path: WEIGHTS_FILE.into(),
            reason: e.to_string(),
        })
    }

    /// SHA-256 of the weights as `model.safetensors` holds them (hex): what the model's
    /// sidecar records, and what files made for these weights (a calibration) refer to.
    pub fn weights_sha256(&self) -> Result<String> {
        Ok(hex(&Sha256::digest(&self.weights_bytes()?)))
    }

    /// Writes `dir/model.safetensors` and `dir/model.json` (each atomically; the sidecar, which
    /// holds the weights' checksum, last). Creates `dir` if needed.
    pub fn save(&self, dir: &Path) -> Result<()> {
        self.validate()?;
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let weights = self.weights_bytes()?;
        let sha = hex(&Sha256::digest(&weights));
        let s = self.network.shape();
        let sidecar = Sidecar {
            format: MODEL_FORMAT.into(),
            format_version: MODEL_FORMAT_VERSION,
            n_inputs: s.n_in,
            n_hidden: s.n_hidden,
            n_outputs: s.n_out,
            hidden_activation: "tanh".into(),
            output_activation: "linear".into(),
            input_scaling: self.input_scaler.clone(),
            target_scaling: self.target_scaler.clone(),
            output_names: self.output_names.clone(),
            data_identity: self.data_identity.clone(),
            training: self.training.clone(),
            weights_file: WEIGHTS_FILE.into(),
            weights_sha256: sha,
        };
        let json_path = dir.join(SIDECAR_FILE);
        let json = serde_json::to_vec_pretty(&sidecar).map_err(json_err(&json_path))?;
        atomic_write(&dir.join(WEIGHTS_FILE), &weights)?;
        atomic_write(&json_path, &json)?;
        Ok(())
    }

    /// Reads a model folder written by [`Model::save`], verifying the format version, the
    /// weights' SHA-256, tensor names, dtypes and shapes against the sidecar, and the scalers.
    pub fn load(dir: &Path) -> Result<Self> {
        let json_path = dir.join(SIDECAR_FILE);
        let json = std::fs::read(&json_path).map_err(io_err(&json_path))?;
        let value: serde_json::Value =
            serde_json::from_slice(&json).map_err(json_err(&json_path))?;
        let corrupt = |path: &Path, reason: String| NnError::CorruptModel {
            path: path.to_path_buf(),
            reason,
        };
        let format = value.get("format");
        if format.and_then(|f| f.as_str()) != Some(MODEL_FORMAT) {
            let found = format.map_or("missing".to_string(), |f| f.to_string());
            return Err(corrupt(
                &json_path,
                format!("`format` is {found}, not \"{MODEL_FORMAT}\""),
            ));
        }
        let version = value
            .get("format_version")
            .and_then(|v| v.as_u64())
            .unwrap_or(0);
        if version != MODEL_FORMAT_VERSION as u64 {
            return Err(NnError::UnsupportedFormat {
                path: json_path,
                found: version.min(u32::MAX as u64) as u32,
                supported: MODEL_FORMAT_VERSION,
            });
        }
        let sc: Sidecar = serde_path_to_error::deserialize(value).map_err(|e| {
            // The path of a field missing at the top level is `.`: the message names the field.
            let reason = match e.path().to_string().as_str() {
                "." => e.inner().to_string(),
                at => format!("`{at}`: {}", e.inner()),
            };
            corrupt(&json_path, reason)
        })?;
        if sc.hidden_activation != "tanh" || sc.output_activation != "linear" {
            return Err(corrupt(
                &json_path,
                format!(
                    "`hidden_activation` / `output_activation` are {:?} / {:?}: must be \"tanh\" / \"linear\"",
                    sc.hidden_activation, sc.output_activation
                ),
            ));
        }
        if sc.weights_file.contains(['/', '\\']) || sc.weights_file.starts_with('.') {
            return Err(corrupt(
                &json_path,
                format!(
                    "`weights_file` {:?} is not a plain file name",
                    sc.weights_file
                ),
            ));
        }
        let wpath = dir.join(&sc.weights_file);
        let bytes = std::fs::read(&wpath).map_err(io_err(&wpath))?;
        let actual = hex(&Sha256::digest(&bytes));
        if actual != sc.weights_sha256 {
            return Err(NnError::ChecksumMismatch {
                path: wpath,
                expected: sc.weights_sha256,
                actual,
            });
        }
        let st = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(&wpath, e.to_string()))?;
        let shape = Shape::new(sc.n_inputs, sc.n_hidden, sc.n_outputs).map_err(|_| {
            corrupt(
                &json_path,
                format!(
                    "`n_inputs`, `n_hidden`, `n_outputs` are {}, {}, {}: each must be at least 1",
                    sc.n_inputs, sc.n_hidden, sc.n_outputs
                ),
            )
        })?;
        let read = |name: &str, dims: Vec<usize>| -> Result<Vec<f64>> {
            let t = st
                .tensor(name)
                .map_err(|e| corrupt(&wpath, e.to_string()))?;
            if t.dtype() != Dtype::F64 {
                return Err(corrupt(
                    &wpath,
                    format!("tensor `{name}` has dtype {:?}, expected F64", t.dtype()),
                ));
            }
            if t.shape() != dims.as_slice() {
                return Err(corrupt(
                    &wpath,
                    format!(
                        "tensor `{name}` has shape {:?}, expected {dims:?}",
                        t.shape()
                    ),
                ));
            }
            Ok(t.data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect())
        };
        if st.len() != 4 {
            return Err(corrupt(
                &wpath,
                format!("{} tensors, expected 4 (w1, b1, w2, b2)", st.len()),
            ));
        }
        let w1 = read("w1", vec![shape.n_hidden, shape.n_in])?;
        let b1 = read("b1", vec![shape.n_hidden])?;
        let w2 = read("w2", vec![shape.n_out, shape.n_hidden])?;
        let b2 = read("b2", vec![shape.n_out])?;
        let network = Network::from_layers(shape, &w1, &b1, &w2, &b2)
            .map_err(|e| corrupt(&wpath, e.to_string()))?;
        let model = Model {
            network,
            input_scaler: sc.input_scaling,
            target_scaler: sc.target_scaling,
            output_names: sc.output_names,
            data_identity: sc.data_identity,
            training: sc.training,
        };
        model
            .validate()
            .map_err(|e| corrupt(&json_path, e.to_string()))?;
        Ok(model)
    }
}

/// Predicts k (original units) for one raw signal: `model.predict(signal)`.
pub fn predict(model: &Model, signal: &[f64]) -> Result<Vec<f64>> {
    model.predict(signal)
}
