//! The trained network as the application sees it: what data it was trained on, which faults it
//! estimates, and the [`Estimator`] that answers a signal in microseconds.

use crate::evaluate::{EstimateError, Estimator};
use crate::fault_box::FaultBox;
use ema_nn::Model;
use ema_sim::{Channel, Command, K_NAMES, MODEL_VERSION, Params, Sampling, Simulator, fault_index};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The identity of a network's training database, stored in the model file's `data_identity`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataIdentity {
    /// Simulator equations the signals came from (`mm-1`).
    pub model_version: String,
    /// Hash of the full parameter set.
    pub params_hash: String,
    /// The full parameter set.
    pub params: Params,
    /// The position command.
    pub command: Command,
    /// How the fine traces were resampled.
    pub sampling: Sampling,
    /// The channels of each input signal, in order (absent in model files: `i` alone).
    #[serde(default = "current_only", skip_serializing_if = "is_current_only")]
    pub channels: Vec<Channel>,
    /// The design of experiments (design-file JSON).
    pub design: serde_json::Value,
    /// Names of the faults the design varies (the network's outputs).
    pub faults: Vec<String>,
    /// Lower corner of the design box, per fault.
    pub lo: Vec<f64>,
    /// Upper corner of the design box, per fault.
    pub hi: Vec<f64>,
    /// Seed of the design.
    pub seed: u64,
    /// Rows in the database.
    pub rows: u64,
    /// SHA-256 of the database file.
    pub dataset_sha256: String,
    /// Program that wrote the database.
    pub code_version: String,
    /// The noisy copies of the signals the network was trained on besides the clean ones
    /// (absent: clean signals only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_augmentation: Option<NoiseAugmentation>,
}

/// Noisy copies of a database's signals added to its training rows: for every level, `copies`
/// copies of every signal with Gaussian noise of that % of each channel's RMS, seeded per row.
/// The validation signals get copies of their own; the training signals' copies are drawn once,
/// or afresh every epoch with `every_epoch`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseAugmentation {
    /// Noise levels, % of each channel's RMS.
    pub percents: Vec<f64>,
    /// Copies per level.
    pub copies: usize,
    /// Seed of the noise.
    pub seed: u64,
    /// Whether every epoch trains on copies with noise of its own (absent: drawn once).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub every_epoch: bool,
}

/// The paper's signal: the current `i` alone (the serde default of a channel list).
pub(crate) fn current_only() -> Vec<Channel> {
    vec![Channel::I]
}

fn is_current_only(channels: &[Channel]) -> bool {
    channels == [Channel::I]
}

/// Why a model cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// The model file itself is bad (corrupt, truncated, mismatched).
    #[error(transparent)]
    Model(#[from] ema_nn::NnError),
    /// The model says nothing usable about its training data.
    #[error("{path}: the model's data identity is missing or malformed: {message}")]
    Identity {
        /// The model folder.
        path: String,
        /// The cause.
        message: String,
    },
    /// The model was trained on another simulator version.
    #[error("{path}: the model was trained on signals of {found}, this build simulates {expected}")]
    ModelVersion {
        /// The model folder.
        path: String,
        /// Version in the model.
        found: String,
        /// This build's version.
        expected: String,
    },
    /// The model's parameters no longer build a simulator.
    #[error("{path}: {source}")]
    Simulator {
        /// The model folder.
        path: String,
        /// The cause.
        source: ema_sim::SimError,
    },
}

/// A loaded network with its training identity.
pub struct Network {
    /// The model (weights, scalings, names).
    pub model: Model,
    /// Its training database.
    pub identity: DataIdentity,
    indices: Vec<usize>,
}

impl Network {
    /// Loads and checks a model folder written by `emaprog train`.
    pub fn load(dir: &Path) -> Result<Self, NetError> {
        let path = dir.display().to_string();
        let model = Model::load(dir)?;
        let identity: DataIdentity = serde_path_to_error::deserialize(model.data_identity.clone())
            .map_err(|e| NetError::Identity {
                path: path.clone(),
                message: format!("{}: {}", json_field("data_identity", e.path()), e.inner()),
            })?;
        if identity.model_version != MODEL_VERSION {
            return Err(NetError::ModelVersion {
                path,
                found: identity.model_version,
                expected: MODEL_VERSION.to_string(),
            });
        }
        let indices = output_indices(&model, &path)?;
        let network = Self {
            model,
            identity,
            indices,
        };
        network
            .check_identity()
            .map_err(|message| NetError::Identity { path, message })?;
        Ok(network)
    }

    /// The data identity agrees with the weights and with itself: the faults are the outputs,
    /// each has an ordered box inside [0, 1] that holds the targets the network was scaled on,
    /// and the signal the simulator produces is the network's input.
    fn check_identity(&self) -> Result<(), String> {
        let id = &self.identity;
        id.params
            .validate()
            .map_err(|e| format!("`data_identity.params`: {e}"))?;
        if id.params.hash() != id.params_hash {
            return Err(format!(
                "`data_identity.params_hash` {} is not the hash of its `params` ({})",
                id.params_hash,
                id.params.hash()
            ));
        }
        let outputs = &self.model.output_names;
        if &id.faults != outputs {
            return Err(format!(
                "`data_identity.faults` {:?} differs from `output_names` {outputs:?}",
                id.faults
            ));
        }
        for (field, bounds) in [("lo", &id.lo), ("hi", &id.hi)] {
            if bounds.len() != id.faults.len() {
                return Err(format!(
                    "`data_identity.{field}` has {} values for {} faults",
                    bounds.len(),
                    id.faults.len()
                ));
            }
        }
        FaultBox::new(self.indices.clone(), id.lo.clone(), id.hi.clone())
            .map_err(|e| format!("`data_identity.lo/hi`: {e}"))?;
        let targets = &self.model.target_scaler;
        for (f, name) in id.faults.iter().enumerate() {
            let (lo, hi) = (id.lo[f], id.hi[f]);
            let margin = 1e-9;
            if targets.x_min[f] < lo - margin || targets.x_max[f] > hi + margin {
                return Err(format!(
                    "`target_scaling` of {name} spans [{}, {}], outside the design box [{lo}, {hi}]",
                    targets.x_min[f], targets.x_max[f]
                ));
            }
        }
        if id.channels.is_empty() {
            return Err("`data_identity.channels` is empty".into());
        }
        id.command
            .validate()
            .map_err(|e| format!("`data_identity.command`: {e}"))?;
        let inputs = self.model.network.shape().n_in;
        let per_channel = id.sampling.samples_per_channel(id.params.n_samples());
        let samples = per_channel.saturating_mul(id.channels.len());
        if samples != inputs {
            return Err(format!(
                "the data identity describes {} channel(s) × {per_channel} samples = {samples} inputs, the network has {inputs}",
                id.channels.len(),
            ));
        }
        Ok(())
    }

    /// The simulator that produced the training data (same parameters, command, sampling).
    pub fn simulator(&self) -> Result<Simulator, NetError> {
        Simulator::new(
            self.identity.params.clone(),
            self.identity.command.clone(),
            self.identity.sampling,
        )
        .map_err(|source| NetError::Simulator {
            path: "model".into(),
            source,
        })
    }

    /// The box of the training design: each estimated fault with its own interval.
    pub fn training_box(&self) -> FaultBox {
        FaultBox::new(
            self.indices.clone(),
            self.identity.lo.clone(),
            self.identity.hi.clone(),
        )
        .expect("checked on load")
    }

    /// The channels of the network's input signal, in order.
    pub fn channels(&self) -> &[Channel] {
        &self.identity.channels
    }

    /// Names of the estimated faults.
    pub fn fault_names(&self) -> Vec<&'static str> {
        self.indices.iter().map(|&i| K_NAMES[i]).collect()
    }
}

/// `prefix.path` as a field name in backquotes (`prefix` alone for the object itself).
fn json_field(prefix: &str, path: &serde_path_to_error::Path) -> String {
    match path.to_string().as_str() {
        "." => format!("`{prefix}`"),
        path => format!("`{prefix}.{path}`"),
    }
}

/// The fault indices named by the model's outputs (`k1` → 0, ...).
fn output_indices(model: &Model, path: &str) -> Result<Vec<usize>, NetError> {
    let refuse = |message: String| NetError::Identity {
        path: path.to_string(),
        message,
    };
    let indices = model
        .output_names
        .iter()
        .map(|name| fault_index(name))
        .collect::<Result<Vec<usize>, _>>()
        .map_err(|e| refuse(format!("`output_names`: {e}")))?;
    if let Some(twice) = (0..indices.len()).find(|&i| indices[..i].contains(&indices[i])) {
        return Err(refuse(format!(
            "`output_names` names {} twice",
            K_NAMES[indices[twice]]
        )));
    }
    Ok(indices)
}

impl Estimator for Network {
    fn name(&self) -> String {
        "net".into()
    }

    fn fault_indices(&self) -> &[usize] {
        &self.indices
    }

    fn estimate(&self, signal: &[f64]) -> Result<Vec<f64>, EstimateError> {
        Ok(self.model.predict(signal)?)
    }

    fn estimate_batch(&self, signals: &[f64], _samples: usize) -> Result<Vec<f64>, EstimateError> {
        Ok(self.model.predict_batch(signals, 0)?)
    }
}
