//! The trained network as the application sees it: what data it was trained on, which faults it
//! estimates, and the [`Estimator`] that answers a signal in microseconds.

use crate::evaluate::{EstimateError, Estimator};
use crate::fault_box::FaultBox;
use ema_nn::Model;
use ema_sim::{Channel, Command, K_NAMES, MODEL_VERSION, Params, Sampling, Simulator, fault_index};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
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
    /// Noise levels, % of each channel's RMS. A level of 0 stands for exact copies of the clean
    /// signals, so that they weigh more in the error trained on (the trainer weighs the clean
    /// rows instead of adding the copies); a level listed twice adds its copies twice.
    pub percents: Vec<f64>,
    /// Copies per level.
    pub copies: usize,
    /// Seed of the noise.
    pub seed: u64,
    /// Whether every epoch trains on copies with noise of its own (absent: drawn once).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub every_epoch: bool,
    /// Whether the network reads the noise level as one more input after the signal: 0 on the
    /// clean rows, the copy's level on the noisy ones, and the level a user declares when it
    /// answers (absent: it reads the signal alone and must suit every level at once).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub level_input: bool,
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
    /// The network reads the noise level, and the level asked for is not one.
    #[error(
        "noise level {percent} %: the network reads the measurement noise as an input; declare \
         it as a % ≥ 0 of the signal's RMS (it was trained at {trained})"
    )]
    NoiseLevel {
        /// The level asked for.
        percent: f64,
        /// The levels it was trained at, in words.
        trained: String,
    },
    /// The network reads the noise level, and none was declared.
    #[error(
        "the network reads the measurement noise level as an input: declare it (`--noise-percent \
         P`, a % of the signal's RMS; it was trained at {trained})"
    )]
    NoNoiseLevel {
        /// The levels it was trained at, in words.
        trained: String,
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
#[derive(Clone)]
pub struct Network {
    /// The model as saved (weights, scalings, names).
    pub model: Model,
    /// Its training database.
    pub identity: DataIdentity,
    indices: Vec<usize>,
    /// A network that reads the noise level: the level it answers at and the model with that
    /// level folded into its first layer ([`Network::at_noise_level`]).
    at_level: Option<(f64, Model)>,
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
            at_level: None,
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
        let level = usize::from(self.reads_noise_level());
        let samples = per_channel
            .saturating_mul(id.channels.len())
            .saturating_add(level);
        if samples != inputs {
            return Err(format!(
                "the data identity describes {} channel(s) × {per_channel} samples{} = {samples} \
                 inputs, the network has {inputs}",
                id.channels.len(),
                if level == 1 { " + the noise level" } else { "" },
            ));
        }
        Ok(())
    }

    /// Whether the network reads the measurement noise level as its last input (trained with
    /// `--noise-level-input`); it then answers only at a declared level.
    pub fn reads_noise_level(&self) -> bool {
        self.identity
            .noise_augmentation
            .as_ref()
            .is_some_and(|noise| noise.level_input)
    }

    /// Samples of one input signal, every channel together.
    pub fn signal_width(&self) -> usize {
        let id = &self.identity;
        id.sampling.samples_per_channel(id.params.n_samples()) * id.channels.len()
    }

    /// The network answering signals with `percent` % measurement noise (of each channel's
    /// RMS). A network that reads the noise level gets it folded into its first layer, at most
    /// the highest level it was trained at (it has not seen more); any other is itself.
    pub fn at_noise_level(&self, percent: f64) -> Result<Cow<'_, Self>, NetError> {
        let Some(noise) = self
            .identity
            .noise_augmentation
            .as_ref()
            .filter(|n| n.level_input)
        else {
            return Ok(Cow::Borrowed(self));
        };
        let highest = noise.percents.iter().copied().fold(0.0, f64::max);
        if !(percent.is_finite() && percent >= 0.0) {
            return Err(NetError::NoiseLevel {
                percent,
                trained: self.trained_levels(),
            });
        }
        let level = percent.min(highest);
        let folded = self.model.with_last_input_fixed(level)?;
        Ok(Cow::Owned(Self {
            at_level: Some((level, folded)),
            ..self.clone()
        }))
    }

    /// [`Network::at_noise_level`] at a level a user declared, which a network that reads the
    /// noise level needs; any other network is itself.
    pub fn at_declared_noise(&self, percent: Option<f64>) -> Result<Cow<'_, Self>, NetError> {
        match percent {
            Some(percent) => self.at_noise_level(percent),
            None if self.reads_noise_level() => Err(NetError::NoNoiseLevel {
                trained: self.trained_levels(),
            }),
            None => Ok(Cow::Borrowed(self)),
        }
    }

    /// The noise levels the network was trained at, in words (0 % being the clean signals).
    fn trained_levels(&self) -> String {
        let mut levels = vec![0.0];
        if let Some(noise) = &self.identity.noise_augmentation {
            levels.extend(&noise.percents);
        }
        levels.sort_by(f64::total_cmp);
        levels.dedup();
        let words: Vec<String> = levels.iter().map(f64::to_string).collect();
        format!("{} %", words.join(", "))
    }

    /// The model that answers signals: the saved one, or for a network that reads the noise
    /// level, the one at the level [`Network::at_noise_level`] fixed.
    pub fn answering_model(&self) -> Result<&Model, NetError> {
        match &self.at_level {
            Some((_, model)) => Ok(model),
            None if self.reads_noise_level() => Err(NetError::NoNoiseLevel {
                trained: self.trained_levels(),
            }),
            None => Ok(&self.model),
        }
    }

    /// The noise level the network answers at, for one that reads it and has been given one.
    pub fn answering_noise_level(&self) -> Option<f64> {
        self.at_level.as_ref().map(|(level, _)| *level)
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

impl From<NetError> for EstimateError {
    fn from(error: NetError) -> Self {
        Self::Level(Box::new(error))
    }
}

impl Estimator for Network {
    fn name(&self) -> String {
        "net".into()
    }

    fn fault_indices(&self) -> &[usize] {
        &self.indices
    }

    fn estimate(&self, signal: &[f64]) -> Result<Vec<f64>, EstimateError> {
        Ok(self.answering_model()?.predict(signal)?)
    }

    fn estimate_batch(&self, signals: &[f64], _samples: usize) -> Result<Vec<f64>, EstimateError> {
        Ok(self.answering_model()?.predict_batch(signals, 0)?)
    }

    fn for_noise(&self, percent: f64) -> Result<Option<Box<dyn Estimator + '_>>, EstimateError> {
        if !self.reads_noise_level() {
            return Ok(None);
        }
        Ok(Some(Box::new(self.at_noise_level(percent)?.into_owned())))
    }
}
