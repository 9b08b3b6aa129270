//! The trained network as the application sees it: what data it was trained on, which faults it
//! estimates, and the [`Estimator`] that answers a signal in microseconds.

use crate::evaluate::Estimator;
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
}

fn current_only() -> Vec<Channel> {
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
        let identity: DataIdentity =
            serde_json::from_value(model.data_identity.clone()).map_err(|e| {
                NetError::Identity {
                    path: path.clone(),
                    message: e.to_string(),
                }
            })?;
        if identity.model_version != MODEL_VERSION {
            return Err(NetError::ModelVersion {
                path,
                found: identity.model_version,
                expected: MODEL_VERSION.to_string(),
            });
        }
        let indices = output_indices(&model, &path)?;
        Ok(Self {
            model,
            identity,
            indices,
        })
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

    /// The training box: the smallest and largest bound over the estimated faults.
    pub fn training_box(&self) -> (f64, f64) {
        let lo = self
            .identity
            .lo
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let hi = self
            .identity
            .hi
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        if lo.is_finite() && hi.is_finite() {
            (lo, hi)
        } else {
            (0.25, 0.75)
        }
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

/// The fault indices named by the model's outputs (`k1` → 0, ...).
fn output_indices(model: &Model, path: &str) -> Result<Vec<usize>, NetError> {
    model
        .output_names
        .iter()
        .map(|name| fault_index(name))
        .collect::<Result<Vec<usize>, _>>()
        .map_err(|e| NetError::Identity {
            path: path.to_string(),
            message: e.to_string(),
        })
}

impl Estimator for Network {
    fn name(&self) -> String {
        "net".into()
    }

    fn fault_indices(&self) -> &[usize] {
        &self.indices
    }

    fn estimate(&self, signal: &[f64]) -> Vec<f64> {
        self.model
            .predict(signal)
            .unwrap_or_else(|_| vec![f64::NAN; self.indices.len()])
    }

    fn estimate_batch(&self, signals: &[f64], _samples: usize) -> Vec<f64> {
        self.model.predict_batch(signals, 0).unwrap_or_else(|_| {
            vec![f64::NAN; signals.len() / self.model.network.shape().n_in * self.indices.len()]
        })
    }
}
