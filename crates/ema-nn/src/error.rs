//! The crate's typed error.

use std::path::PathBuf;

/// Everything that can go wrong in `ema-nn`: bad hyperparameters, mismatched shapes, non-finite
/// data, and damaged model or checkpoint files. Each variant names the offending field or file.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// A hyperparameter or argument lies outside its allowed range.
    #[error("invalid parameter `{name}` = {value}: expected {expected}")]
    InvalidParam {
        /// The parameter's name, as written in the config struct.
        name: &'static str,
        /// The rejected value, formatted.
        value: String,
        /// The allowed range, in words.
        expected: &'static str,
    },
    /// A buffer, signal or tensor has the wrong length or shape.
    #[error("shape mismatch for `{what}`: expected {expected}, got {got}")]
    ShapeMismatch {
        /// What was measured (e.g. `signal`, `inputs`).
        what: String,
        /// The expected length or size.
        expected: usize,
        /// The length or size found.
        got: usize,
    },
    /// A value that must be finite is NaN or infinite.
    #[error("non-finite value in `{what}` at index {index}")]
    NonFinite {
        /// Which array holds it.
        what: &'static str,
        /// Flat index of the first non-finite value.
        index: usize,
    },
    /// A file could not be read or written.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file could not be parsed or written.
    #[error("JSON error in {path}: {source}")]
    Json {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// A model or checkpoint file's format version is not supported.
    #[error("{path}: unsupported format version {found} (this build reads version {supported})")]
    UnsupportedFormat {
        /// The file concerned.
        path: PathBuf,
        /// The version found in the file.
        found: u32,
        /// The version this build reads.
        supported: u32,
    },
    /// The weights file does not match the checksum recorded in the sidecar.
    #[error("{path}: SHA-256 mismatch (sidecar says {expected}, file has {actual})")]
    ChecksumMismatch {
        /// The weights file.
        path: PathBuf,
        /// Checksum recorded in `model.json`.
        expected: String,
        /// Checksum of the file on disk.
        actual: String,
    },
    /// A model file is structurally damaged or inconsistent with its sidecar.
    #[error("{path}: corrupt or mismatched model file: {reason}")]
    CorruptModel {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A field of a model file holds a value no trained model can have.
    #[error("`{field}`: {reason}")]
    BadField {
        /// The field, as written in `model.json` (`target_scaling.x_min[2]`).
        field: String,
        /// What is wrong with its value.
        reason: String,
    },
    /// A checkpoint does not belong to this configuration and dataset.
    #[error("{path}: checkpoint does not match this run: {reason}")]
    CheckpointMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// `resume` was asked for but no checkpoint path was configured.
    #[error("resume requested but no checkpoint path was given")]
    NoCheckpointPath,
}

/// Shorthand for results in this crate.
pub type Result<T, E = NnError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> NnError {
    let path = path.into();
    move |source| NnError::Io { path, source }
}

pub(crate) fn json_err(path: impl Into<PathBuf>) -> impl FnOnce(serde_json::Error) -> NnError {
    let path = path.into();
    move |source| NnError::Json { path, source }
}

pub(crate) fn invalid(
    name: &'static str,
    value: impl std::fmt::Display,
    expected: &'static str,
) -> NnError {
    NnError::InvalidParam {
        name,
        value: value.to_string(),
        expected,
    }
}

pub(crate) fn check_finite(what: &'static str, v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(NnError::NonFinite { what, index }),
        None => Ok(()),
    }
}
