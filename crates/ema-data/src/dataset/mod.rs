//! Training databases: one simulation per row of a Parquet file, generated in parallel,
//! byte-identical whatever the thread count or sharding, written atomically and resumable.
//!
//! # File layout (format `emaprog-dataset-1`)
//! One row per simulation, row groups of [`DatasetSpec::chunk_rows`] rows aligned on multiples
//! of it in the global index (so a merged set of shards equals a single run), Snappy
//! compression, plain-encoded floats:
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `index` | uint64 | the design point's global index |
//! | `part` | string | `grid`, `lhs`, `sobol` or `random` |
//! | `k1`..`k8` | float64 | the fault vector (unchosen faults at nominal) |
//! | `i_005ms`..`i_500ms` | float64 | motor current, A, at t = 5, 10, …, 500 ms |
//!
//! The file's key-value metadata (keys `emaprog.*`, see [`Metadata`]) records the format,
//! model version, parameter hash and parameters, command, sampling, design (JSON), seed, code
//! version, chunk size, shard and index range. `PATH.manifest.json` beside it holds the row
//! count, byte size, SHA-256 and the same metadata.

mod generate;
mod reuse;
mod table;
mod verify;

pub use generate::{
    GenerateOptions, GenerateOutcome, GenerateReport, Progress, generate, spool_path,
};
pub use table::{Dataset, DatasetInfo, read_info, signal_column_names};
pub use verify::{Manifest, MergeReport, VerifyReport, manifest_path, merge, verify};

use crate::doe::{Design, DesignError};
use crate::provenance::CODE_VERSION;
use ema_sim::{Channel, Command, MODEL_VERSION, Params, Sampling, SimError, Simulator};
use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::str::FromStr;

/// The file format written and read here.
pub const FORMAT: &str = "emaprog-dataset-1";

/// Rows per row group and per generation chunk unless a spec says otherwise.
pub const DEFAULT_CHUNK_ROWS: u64 = 8_192;

/// Largest allowed chunk (row group) size.
pub const MAX_CHUNK_ROWS: u64 = 1 << 20;

/// Why a database could not be generated, read, verified or merged.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A bad design.
    #[error(transparent)]
    Design(#[from] DesignError),
    /// A simulator that cannot be built from the spec.
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    /// A file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The Parquet or Arrow layer refused the file.
    #[error("{path}: not a readable dataset file: {message}")]
    Parquet {
        /// The file.
        path: String,
        /// The library's message.
        message: String,
    },
    /// A metadata key missing or unparsable.
    #[error("{path}: metadata `{key}`: {message}")]
    Metadata {
        /// The file.
        path: String,
        /// The key, e.g. `emaprog.seed`.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// Columns that are not the dataset schema.
    #[error("{path}: schema: {message}")]
    Schema {
        /// The file.
        path: String,
        /// What differs.
        message: String,
    },
    /// A missing, unreadable or inconsistent manifest.
    #[error("{path}: manifest: {message}")]
    Manifest {
        /// The dataset file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A file whose size differs from its manifest's.
    #[error(
        "{path}: {actual} bytes but the manifest records {expected}: the file is truncated or was modified"
    )]
    Size {
        /// The file.
        path: String,
        /// Bytes in the manifest.
        expected: u64,
        /// Bytes on disk.
        actual: u64,
    },
    /// A file whose SHA-256 differs from its manifest's.
    #[error(
        "{path}: SHA-256 {actual} but the manifest records {expected}: the file is corrupted or was modified"
    )]
    Checksum {
        /// The file.
        path: String,
        /// Digest in the manifest.
        expected: String,
        /// Digest of the file.
        actual: String,
    },
    /// A row whose content is wrong (index gap, k not the design's, non-finite number).
    #[error("{path}: row with index {index}: {message}")]
    Row {
        /// The file.
        path: String,
        /// The row's design index.
        index: u64,
        /// What is wrong.
        message: String,
    },
    /// A bad `--shard I/N`.
    #[error("shard `{value}`: {message}")]
    Shard {
        /// As given.
        value: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A spec field out of range.
    #[error("dataset field `{field}` = {value}: allowed {allowed}")]
    Field {
        /// Field name.
        field: &'static str,
        /// The rejected value.
        value: String,
        /// What would be accepted.
        allowed: String,
    },
    /// An output that exists and was not made by the same run.
    #[error(
        "{path} already exists and is not this run's output ({message}); remove it or pass --force"
    )]
    Exists {
        /// The output file.
        path: String,
        /// Why it is not this run's.
        message: String,
    },
    /// A resume directory left by a different run.
    #[error(
        "{path} holds an unfinished run with different settings ({message}); rerun with that run's arguments or delete the directory"
    )]
    Spool {
        /// The `.partial` directory.
        path: String,
        /// Which setting differs.
        message: String,
    },
    /// A `reuse` database whose rows cannot be this run's.
    #[error("{path}: its rows cannot be reused: {message}")]
    Reuse {
        /// The database offered for reuse.
        path: String,
        /// What differs, or what is wrong with it.
        message: String,
    },
    /// Shard files that do not join into one database.
    #[error("merge: {message}")]
    Merge {
        /// What is wrong.
        message: String,
    },
    /// The simulator returned a non-finite current.
    #[error("simulation of design point {index} (k = {k}) returned a non-finite current")]
    NonFinite {
        /// Design index.
        index: u64,
        /// The fault vector.
        k: String,
    },
}

impl DatasetError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}

/// A contiguous slice `index/count` of a design's points for array jobs: shard I of N holds
/// indices `floor(I·L/N)..floor((I+1)·L/N)` of a design of L points. I is 0-based (as
/// `SLURM_ARRAY_TASK_ID` from 0 and Kubernetes `JOB_COMPLETION_INDEX`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based shard number, < `count`.
    pub index: u32,
    /// Number of shards, ≥ 1.
    pub count: u32,
}

impl Shard {
    /// The whole design.
    pub const FULL: Shard = Shard { index: 0, count: 1 };

    /// Validates `index < count`, `count ≥ 1`.
    pub fn new(index: u32, count: u32) -> Result<Self, DatasetError> {
        if count == 0 || index >= count {
            return Err(DatasetError::Shard {
                value: format!("{index}/{count}"),
                message: "need I/N with N ≥ 1 and 0 ≤ I < N".into(),
            });
        }
        Ok(Self { index, count })
    }

    /// The index range of this shard in a design of `len` points.
    pub fn range(self, len: u64) -> Range<u64> {
        let at = |i: u32| ((u128::from(len) * u128::from(i)) / u128::from(self.count)) as u64;
        at(self.index)..at(self.index + 1)
    }

    /// Whether this is the whole design.
    pub fn is_full(self) -> bool {
        self.count == 1
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = DatasetError;
    fn from_str(s: &str) -> Result<Self, DatasetError> {
        let bad = || DatasetError::Shard {
            value: s.to_string(),
            message: "expected I/N with N ≥ 1 and 0 ≤ I < N, e.g. 0/4".into(),
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let i = i.trim().parse().map_err(|_| bad())?;
        let n = n.trim().parse().map_err(|_| bad())?;
        Shard::new(i, n).map_err(|_| bad())
    }
}

/// Everything that determines a database's bytes: its identity.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    /// Which fault vectors.
    pub design: Design,
    /// Seed of the design's random parts.
    pub seed: u64,
    /// Position command simulated.
    pub command: Command,
    /// Output sampling.
    pub sampling: Sampling,
    /// Output channels, in column order (default: `i` alone, the paper's current).
    pub channels: Vec<Channel>,
    /// Simulator parameters (default: the `mm-1` set).
    pub params: Params,
    /// Rows per chunk and row group.
    pub chunk_rows: u64,
}

/// The paper's databases.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// 6,125 simulations over k1..k5 ([`Design::simple`]).
    Simple,
    /// 790,625 simulations over k1..k8 ([`Design::complete`]).
    Complete,
}

impl DatasetSpec {
    /// A spec with the defaults: seed 0, step command, point sampling, default parameters.
    pub fn new(design: Design) -> Self {
        Self {
            design,
            seed: 0,
            command: Command::step(),
            sampling: Sampling::Point,
            channels: vec![Channel::I],
            params: Params::default(),
            chunk_rows: DEFAULT_CHUNK_ROWS,
        }
    }

    /// The paper's simple or complete database (step command, point sampling, seed 0).
    pub fn preset(preset: Preset) -> Self {
        Self::new(match preset {
            Preset::Simple => Design::simple(),
            Preset::Complete => Design::complete(),
        })
    }

    /// The simulator this spec runs.
    pub fn simulator(&self) -> Result<Simulator, DatasetError> {
        Ok(Simulator::new(
            self.params.clone(),
            self.command.clone(),
            self.sampling,
        )?)
    }

    /// The metadata of the file (or shard file) this spec produces.
    pub fn metadata(&self, shard: Shard) -> Result<Metadata, DatasetError> {
        if !(1..=MAX_CHUNK_ROWS).contains(&self.chunk_rows) {
            return Err(DatasetError::Field {
                field: "chunk_rows",
                value: self.chunk_rows.to_string(),
                allowed: format!("1..={MAX_CHUNK_ROWS}"),
            });
        }
        let sim = self.simulator()?;
        check_channels(&self.channels).map_err(|message| DatasetError::Field {
            field: "channels",
            value: Channel::join(&self.channels),
            allowed: message,
        })?;
        let range = shard.range(self.design.len());
        if range.is_empty() {
            return Err(DatasetError::Shard {
                value: shard.to_string(),
                message: format!("empty: the design has only {} points", self.design.len()),
            });
        }
        Ok(Metadata {
            format: FORMAT.to_string(),
            model_version: MODEL_VERSION.to_string(),
            params_hash: self.params.hash(),
            params: self.params.clone(),
            command: self.command.clone(),
            sampling: self.sampling,
            channels: self.channels.clone(),
            design: self.design.clone(),
            seed: self.seed,
            code_version: CODE_VERSION.to_string(),
            chunk_rows: self.chunk_rows,
            shard,
            index_start: range.start,
            index_end: range.end,
            sample_times: sim.sample_times(),
        })
    }
}

/// What a database file says about itself (its `emaprog.*` key-value metadata).
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    /// `emaprog.format`: [`FORMAT`].
    pub format: String,
    /// `emaprog.model_version`: the simulator's equations, e.g. `mm-1`.
    pub model_version: String,
    /// `emaprog.params_hash`: [`Params::hash`] of the parameters used.
    pub params_hash: String,
    /// `emaprog.params`: the full parameter set (JSON).
    pub params: Params,
    /// `emaprog.command_json` (and the label in `emaprog.command`).
    pub command: Command,
    /// `emaprog.sampling`: `point`, `window` or `window_rms`.
    pub sampling: Sampling,
    /// `emaprog.channels`: the channels, in column order (absent for `i` alone, so that such
    /// files are byte-identical to those written before channels existed).
    pub channels: Vec<Channel>,
    /// `emaprog.design`: the design (JSON, the design-file schema).
    pub design: Design,
    /// `emaprog.seed`.
    pub seed: u64,
    /// `emaprog.code_version`: the program that wrote the file.
    pub code_version: String,
    /// `emaprog.chunk_rows`: rows per row group.
    pub chunk_rows: u64,
    /// `emaprog.shard`: `I/N` (`0/1` for a whole database).
    pub shard: Shard,
    /// `emaprog.index_start`: first design index in the file.
    pub index_start: u64,
    /// `emaprog.index_end`: one past the last design index.
    pub index_end: u64,
    /// Sample times of each channel's columns, s (from the parameters).
    pub sample_times: Vec<f64>,
}

/// A channel list a database can hold: at least one, each once.
fn check_channels(channels: &[Channel]) -> Result<(), String> {
    let allowed = || "one or more of i, i_a, i_b, i_c, theta_u, omega_m, each once".to_string();
    if channels.is_empty() {
        return Err(allowed());
    }
    for (n, c) in channels.iter().enumerate() {
        if channels[..n].contains(c) {
            return Err(allowed());
        }
    }
    Ok(())
}

/// Metadata keys, in the order written.
pub mod keys {
    /// [`super::Metadata::format`].
    pub const FORMAT: &str = "emaprog.format";
    /// [`super::Metadata::model_version`].
    pub const MODEL_VERSION: &str = "emaprog.model_version";
    /// [`super::Metadata::params_hash`].
    pub const PARAMS_HASH: &str = "emaprog.params_hash";
    /// [`super::Metadata::params`].
    pub const PARAMS: &str = "emaprog.params";
    /// The command's label, e.g. `step(0.1)`.
    pub const COMMAND: &str = "emaprog.command";
    /// [`super::Metadata::command`] as JSON.
    pub const COMMAND_JSON: &str = "emaprog.command_json";
    /// [`super::Metadata::sampling`].
    pub const SAMPLING: &str = "emaprog.sampling";
    /// [`super::Metadata::channels`] (written only when they are not `i` alone).
    pub const CHANNELS: &str = "emaprog.channels";
    /// [`super::Metadata::design`].
    pub const DESIGN: &str = "emaprog.design";
    /// Number of points in the whole design.
    pub const DESIGN_ROWS: &str = "emaprog.design_rows";
    /// [`super::Metadata::seed`].
    pub const SEED: &str = "emaprog.seed";
    /// [`super::Metadata::code_version`].
    pub const CODE_VERSION: &str = "emaprog.code_version";
    /// [`super::Metadata::chunk_rows`].
    pub const CHUNK_ROWS: &str = "emaprog.chunk_rows";
    /// [`super::Metadata::shard`].
    pub const SHARD: &str = "emaprog.shard";
    /// [`super::Metadata::index_start`].
    pub const INDEX_START: &str = "emaprog.index_start";
    /// [`super::Metadata::index_end`].
    pub const INDEX_END: &str = "emaprog.index_end";
    /// A human-readable description of the columns and units.
    pub const COLUMNS: &str = "emaprog.columns";
}

impl Metadata {
    /// Rows in the file.
    pub fn rows(&self) -> u64 {
        self.index_end - self.index_start
    }

    /// Samples per channel and row.
    pub fn n_samples(&self) -> usize {
        self.sampling.samples_per_channel(self.sample_times.len())
    }

    /// Signal values per row: every channel's samples, one channel after another.
    pub fn signal_width(&self) -> usize {
        self.channels.len() * self.n_samples()
    }

    /// The spec that produced the file (for re-simulation, merging or extension).
    pub fn spec(&self) -> DatasetSpec {
        DatasetSpec {
            design: self.design.clone(),
            seed: self.seed,
            command: self.command.clone(),
            sampling: self.sampling,
            channels: self.channels.clone(),
            params: self.params.clone(),
            chunk_rows: self.chunk_rows,
        }
    }

    /// The key-value pairs written into the file, in order.
    pub fn to_key_values(&self) -> Vec<(String, String)> {
        let params = serde_json::to_string(&self.params).expect("parameters always serialise");
        let command = serde_json::to_string(&self.command).expect("a command always serialises");
        let fixed = "index: design point (uint64); part: grid|lhs|sobol|random; k1..k8: fault levels in [0,1] (unchosen at nominal)";
        let columns = format!("{fixed}{}", self.signal_columns_described());
        let channels = (self.channels != [Channel::I])
            .then(|| (keys::CHANNELS, Channel::join(&self.channels)));
        [
            (keys::FORMAT, self.format.clone()),
            (keys::MODEL_VERSION, self.model_version.clone()),
            (keys::PARAMS_HASH, self.params_hash.clone()),
            (keys::PARAMS, params),
            (keys::COMMAND, self.command.label()),
            (keys::COMMAND_JSON, command),
            (keys::SAMPLING, self.sampling.as_str().to_string()),
        ]
        .into_iter()
        .chain(channels)
        .chain([
            (keys::DESIGN, self.design.to_json()),
            (keys::DESIGN_ROWS, self.design.len().to_string()),
            (keys::SEED, self.seed.to_string()),
            (keys::CODE_VERSION, self.code_version.clone()),
            (keys::CHUNK_ROWS, self.chunk_rows.to_string()),
            (keys::SHARD, self.shard.to_string()),
            (keys::INDEX_START, self.index_start.to_string()),
            (keys::INDEX_END, self.index_end.to_string()),
            (keys::COLUMNS, columns),
        ])
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// The signal columns in words, for [`keys::COLUMNS`] (unchanged from before the Hall
    /// samplings for the others).
    fn signal_columns_described(&self) -> String {
        let intervals = self.sampling.hall_intervals();
        let hall = format!("mean over each of the first {intervals} commutation intervals");
        let (t0, t1) = (
            self.sample_times.first().map_or(0.0, |t| t * 1e3),
            self.sample_times.last().map_or(0.0, |t| t * 1e3),
        );
        let names = signal_column_names(&[Channel::I], &self.sample_times, Sampling::Point);
        let (first, last) = (
            names.first().map_or("", |s| s.as_str()),
            names.last().map_or("", |s| s.as_str()),
        );
        if self.channels == [Channel::I] {
            let mut text = String::new();
            if !self.sample_times.is_empty() {
                text += &format!("; {first}..{last}: motor current in A at t = {t0}..{t1} ms");
            }
            if intervals > 0 {
                text += &format!("; i_hall01..i_hall{intervals:02}: motor current in A, {hall}");
            }
            return text;
        }
        let described: Vec<String> = self
            .channels
            .iter()
            .map(|c| format!("{c} [{}]", c.unit()))
            .collect();
        let mut parts = Vec::new();
        if !self.sample_times.is_empty() {
            parts.push(format!(
                "<channel>_{}..<channel>_{} at t = {t0}..{t1} ms",
                &first[2..],
                &last[2..]
            ));
        }
        if intervals > 0 {
            parts.push(format!(
                "<channel>_hall01..<channel>_hall{intervals:02}, the {hall}"
            ));
        }
        format!(
            "; then per channel ({}) its samples {} ({} sampling)",
            described.join(", "),
            parts.join(", then "),
            self.sampling
        )
    }

    /// The `emaprog.*` pairs as a sorted map (the manifest's `metadata`).
    pub fn to_map(&self) -> BTreeMap<String, String> {
        self.to_key_values().into_iter().collect()
    }

    /// Parses the key-value pairs of a file; `path` names it in errors.
    pub fn from_map(map: &BTreeMap<String, String>, path: &str) -> Result<Self, DatasetError> {
        let err = |key: &str, message: String| DatasetError::Metadata {
            path: path.to_string(),
            key: key.to_string(),
            message,
        };
        let get = |key: &str| {
            map.get(key)
                .ok_or_else(|| err(key, "missing (not an emaprog dataset?)".into()))
        };
        let num = |key: &str| -> Result<u64, DatasetError> {
            get(key)?
                .parse::<u64>()
                .map_err(|e| err(key, format!("not an unsigned integer: {e}")))
        };
        let format = get(keys::FORMAT)?.clone();
        if format != FORMAT {
            return Err(err(
                keys::FORMAT,
                format!("{format:?} is not the supported {FORMAT:?}"),
            ));
        }
        let params: Params = serde_json::from_str(get(keys::PARAMS)?)
            .map_err(|e| err(keys::PARAMS, e.to_string()))?;
        params
            .validate()
            .map_err(|e| err(keys::PARAMS, e.to_string()))?;
        let command: Command = serde_json::from_str(get(keys::COMMAND_JSON)?)
            .map_err(|e| err(keys::COMMAND_JSON, e.to_string()))?;
        let sampling: Sampling = get(keys::SAMPLING)?
            .parse()
            .map_err(|e: String| err(keys::SAMPLING, e))?;
        let channels = match map.get(keys::CHANNELS) {
            None => vec![Channel::I],
            Some(list) => {
                let channels =
                    Channel::parse_list(list).map_err(|e| err(keys::CHANNELS, e.to_string()))?;
                if channels == [Channel::I] {
                    return Err(err(
                        keys::CHANNELS,
                        "written only for channels other than i alone".into(),
                    ));
                }
                channels
            }
        };
        let design =
            Design::from_json(get(keys::DESIGN)?).map_err(|e| err(keys::DESIGN, e.to_string()))?;
        let shard: Shard = get(keys::SHARD)?
            .parse()
            .map_err(|e: DatasetError| err(keys::SHARD, e.to_string()))?;
        let (index_start, index_end) = (num(keys::INDEX_START)?, num(keys::INDEX_END)?);
        if shard.range(design.len()) != (index_start..index_end) {
            return Err(err(
                keys::INDEX_START,
                format!(
                    "range {index_start}..{index_end} is not shard {shard} of a design of {} points",
                    design.len()
                ),
            ));
        }
        let sim = Simulator::new(params.clone(), command.clone(), sampling)
            .map_err(|e| err(keys::PARAMS, e.to_string()))?;
        let meta = Self {
            format,
            model_version: get(keys::MODEL_VERSION)?.clone(),
            params_hash: get(keys::PARAMS_HASH)?.clone(),
            params,
            command,
            sampling,
            channels,
            design,
            seed: num(keys::SEED)?,
            code_version: get(keys::CODE_VERSION)?.clone(),
            chunk_rows: num(keys::CHUNK_ROWS)?,
            shard,
            index_start,
            index_end,
            sample_times: sim.sample_times(),
        };
        if !(1..=MAX_CHUNK_ROWS).contains(&meta.chunk_rows) {
            return Err(err(
                keys::CHUNK_ROWS,
                format!("{}: allowed 1..={MAX_CHUNK_ROWS}", meta.chunk_rows),
            ));
        }
        Ok(meta)
    }
}
