//! `ema-nn`: the shallow network of the EMA prognostics paper and its trainers.
//!
//! - [`Network`]: `f(x) = b2 + W2·tanh(b1 + W1·x)` in f64, on `mapminmax`-scaled data
//!   ([`MinMaxScaler`]), Nguyen–Widrow initialised.
//! - [`train()`]: `fitnet`-style training (seeded 95/5 split, scaling, initialisation) driven by
//!   one shared loop ([`train::run_loop`]) for Levenberg–Marquardt ([`train::Lm`], faithful to
//!   MATLAB `trainlm`, with the structured JᵀJ), Adam and L-BFGS; per-epoch JSON-lines logs,
//!   atomic checkpoints and resume. [`train_augmented`]: the same on the clean rows and extra
//!   rows made of them (noisy copies), drawn once or afresh every epoch ([`augment`]).
//! - [`Model`]: weights in safetensors + `model.json` sidecar, verified on load; [`predict`].
//! - [`bench::lm_epoch_bench`]: one LM epoch timed with the structured and the textbook JᵀJ;
//!   [`bench::predict_latency_bench`]: single-signal prediction, vectorised ([`forward`]) and not.

pub mod augment;
pub mod balance;
pub mod bench;
pub mod data;
pub mod durable;
pub mod error;
pub mod forward;
pub mod gram;
pub mod kernels;
pub mod model;
pub mod network;
mod pairs;
pub mod pca;
pub mod scaler;
pub mod train;

pub use data::{Dataset, Split, split};
pub use error::{NnError, Result};
pub use kernels::{JtjForm, JtjStats, JtjWorkspace};
pub use model::{Model, ModelMeta, PredictScratch, SubsetStream, TrainingInfo, predict};
pub use network::{Network, Shape};
pub use scaler::MinMaxScaler;
pub use train::{
    AdamParams, EpochRecord, HistorySummary, LbfgsParams, LmParams, LmSolve, LrSchedule, Method,
    MethodKind, RunOptions, SolveKind, StopReason, TrainConfig, TrainOutput, train,
    train_augmented,
};

/// ChaCha8 stream of the weight initialisation.
pub(crate) const STREAM_INIT: u64 = 0;
/// ChaCha8 stream of the train/validation split.
pub(crate) const STREAM_SPLIT: u64 = 1;
/// First ChaCha8 stream of per-epoch sampling (stream = base + epoch).
pub(crate) const STREAM_EPOCH_BASE: u64 = 1 << 32;
/// First ChaCha8 stream of LM's sub-sampled curvature (stream = base + epoch).
pub const STREAM_CURVATURE_BASE: u64 = 2 << 32;
