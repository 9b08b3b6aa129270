//! Training a network on a database file: the glue between the dataset reader and `ema-nn`,
//! shared by `emaprog train` and `emaprog reproduce`.

use crate::dataset::{Dataset, DatasetError, Manifest};
use crate::network::DataIdentity;
use ema_nn::{EpochRecord, ModelMeta, NnError, RunOptions, TrainConfig, TrainOutput};
use ema_sim::K_NAMES;
use std::ops::ControlFlow;
use std::path::Path;

/// File names inside a model folder besides the model itself.
pub const LOG_FILE: &str = "train.log.jsonl";
/// The per-epoch checkpoint that `--resume` continues from.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";

/// Why training could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The database could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The trainer refused the data or the configuration, or failed.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// The output folder could not be made.
    #[error("cannot create {path}: {source}")]
    Io {
        /// The folder.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// The identity of a database as a model records it.
pub fn data_identity(dataset: &Dataset, sha256: &str) -> DataIdentity {
    let meta = dataset.metadata();
    let faults = meta.design.faults();
    DataIdentity {
        model_version: meta.model_version.clone(),
        params_hash: meta.params_hash.clone(),
        params: meta.params.clone(),
        command: meta.command.clone(),
        sampling: meta.sampling,
        channels: meta.channels.clone(),
        design: serde_json::from_str(&meta.design.to_json()).unwrap_or(serde_json::Value::Null),
        faults: faults.iter().map(|&i| K_NAMES[i].to_string()).collect(),
        lo: meta.design.lo().to_vec(),
        hi: meta.design.hi().to_vec(),
        seed: meta.seed,
        rows: dataset.rows() as u64,
        dataset_sha256: sha256.to_string(),
        code_version: meta.code_version.clone(),
    }
}

/// Trains `config` on the database at `data` and writes the model, its log and checkpoints to
/// `out`. `observer` sees every epoch (progress displays); it may stop the run.
pub fn train_on_file(
    data: &Path,
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput, TrainError> {
    let dataset = Dataset::open(data)?;
    let sha256 = Manifest::read(data)?.sha256;
    train_on_dataset(&dataset, &sha256, config, out, resume, observer)
}

/// Like [`train_on_file`] with the database already in memory.
pub fn train_on_dataset(
    dataset: &Dataset,
    sha256: &str,
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput, TrainError> {
    std::fs::create_dir_all(out).map_err(|source| TrainError::Io {
        path: out.display().to_string(),
        source,
    })?;
    let identity = data_identity(dataset, sha256);
    let faults = dataset.chosen_faults().len();
    let data = ema_nn::Dataset::new(
        dataset.signals().to_vec(),
        dataset.k_chosen(),
        dataset.signal_width(),
        faults,
    )?;
    let meta = ModelMeta {
        output_names: identity.faults.clone(),
        data_identity: serde_json::to_value(&identity).unwrap_or(serde_json::Value::Null),
    };
    let options = RunOptions {
        log_path: Some(out.join(LOG_FILE)),
        checkpoint_path: Some(out.join(CHECKPOINT_FILE)),
        resume,
    };
    let output = ema_nn::train(config, &data, meta, &options, observer)?;
    output.model.save(out)?;
    Ok(output)
}
