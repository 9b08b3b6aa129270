//! The shared training loop and the trainers (LM, Adam, L-BFGS) it drives.
//!
//! A trainer is a state machine in the argmin style: [`Trainer::init`] builds its serialisable
//! state, [`Trainer::next_epoch`] advances the parameters by one epoch. Validation checks and
//! early stopping, best-weights keeping, logging, checkpoints, resume and the time limit all live
//! in [`run_loop`], once for every trainer.

mod adam;
mod config;
mod lbfgs;
mod lm;
mod pcg;

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use faer::Par;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use adam::{Adam, AdamState};
pub use config::{
    AdamParams, LbfgsParams, LmParams, LmSolve, LrSchedule, Method, MethodKind, SolveKind,
    TrainConfig,
};
pub use lbfgs::{Lbfgs, LbfgsState};
pub use lm::{F32_SAFETY, Lm, LmState, curvature_rows, epoch_form};

use crate::data::{Dataset, hex, split};
use crate::error::{NnError, Result, io_err, json_err};
use crate::kernels::{mse, par};
use crate::model::{Model, ModelMeta, SubsetStream, TrainingInfo};
use crate::network::{Network, Shape};
use crate::scaler::MinMaxScaler;

/// Why training stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// `max_epochs` epochs were run.
    MaxEpochs,
    /// LM's mu exceeded `mu_max`.
    MuMax,
    /// The gradient norm fell below `min_grad`.
    MinGrad,
    /// `max_fail` consecutive validation increases.
    ValidationFail,
    /// The wall-clock limit was reached (resumable).
    TimeLimit,
    /// The observer asked to stop (resumable).
    Interrupted,
    /// L-BFGS found no descent step even along the steepest-descent direction.
    LineSearchFailed,
}

/// What a trainer's epoch reports to the loop.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochOutcome {
    /// Whether the parameters changed. An epoch that did not step (e.g. stopped on `min_grad`
    /// before stepping) is not logged.
    pub stepped: bool,
    /// Training MSE (scaled units) at the parameters after the epoch.
    pub train_mse: f64,
    /// Norm of the gradient of the training MSE (before the step, for LM as in trainlm).
    pub grad_norm: f64,
    /// LM damping after the epoch.
    pub mu: Option<f64>,
    /// Achieved GFLOP/s of the JᵀJ kernel (LM).
    pub jtj_gflops: Option<f64>,
    /// Whether JᵀJ's big block was accumulated in f32 (LM).
    pub jtj_f32: Option<bool>,
    /// Training signals JᵀJ was built from (LM; all of them without sub-sampling; `None` for
    /// an epoch of the conjugate-gradient solve that built no JᵀJ).
    pub curvature_samples: Option<usize>,
    /// Gauss–Newton products of the epoch's conjugate-gradient solves, all trials together (LM
    /// with `solve = pcg`).
    pub cg_iterations: Option<usize>,
    /// Learning rate used (Adam) or accepted step length (L-BFGS).
    pub step: Option<f64>,
    /// A trainer-specific stopping rule that fired.
    pub stop: Option<StopReason>,
}

/// Read-only context of one epoch.
#[derive(Clone, Copy, Debug)]
pub struct EpochContext<'a> {
    /// The network's sizes.
    pub shape: Shape,
    /// Scaled training data.
    pub train: &'a Dataset,
    /// 0-based index of the epoch about to run.
    pub epoch: usize,
    /// The configured maximum number of epochs.
    pub max_epochs: usize,
    /// The run's seed.
    pub seed: u64,
    /// Parallelism for the kernels.
    pub par: Par,
    /// Samples per chunk in the streamed kernels.
    pub chunk: usize,
}

/// A training algorithm as a state machine over epochs.
pub trait Trainer {
    /// Everything needed to continue after a checkpoint (buffers excluded).
    type State: Clone + Serialize + DeserializeOwned;
    /// Short name (`lm`, `adam`, `lbfgs`), recorded in checkpoints.
    fn name(&self) -> &'static str;
    /// The state before the first epoch, at parameters `params`.
    fn init(&mut self, ctx: &EpochContext<'_>, params: &[f64]) -> Result<Self::State>;
    /// Runs one epoch, updating `params` and `state`.
    fn next_epoch(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        state: &mut Self::State,
    ) -> Result<EpochOutcome>;
}

/// One line of the training log (JSON lines), also passed to the observer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based epoch number.
    pub epoch: usize,
    /// Training MSE (scaled targets) after the epoch.
    pub train_mse: f64,
    /// Validation MSE (scaled targets) after the epoch; `None` without a validation set.
    pub val_mse: Option<f64>,
    /// LM damping after the epoch.
    pub mu: Option<f64>,
    /// Norm of the gradient of the training MSE.
    pub grad_norm: f64,
    /// Wall-clock seconds of this epoch (including validation).
    pub seconds: f64,
    /// Wall-clock seconds since the start of training (across resumes).
    pub elapsed_s: f64,
    /// Achieved GFLOP/s of the JᵀJ kernel (LM).
    pub jtj_gflops: Option<f64>,
    /// Whether JᵀJ's big block was accumulated in f32 (LM).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jtj_f32: Option<bool>,
    /// Training signals JᵀJ was built from (LM); with sub-sampling, drawn from ChaCha8 stream
    /// `STREAM_CURVATURE_BASE + epoch − 1` of the run's seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curvature_samples: Option<usize>,
    /// Gauss–Newton products of the epoch's conjugate-gradient solves (LM with `solve = pcg`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cg_iterations: Option<usize>,
    /// Learning rate (Adam) or step length (L-BFGS).
    pub step: Option<f64>,
    /// Consecutive validation failures after this epoch.
    pub val_fail: usize,
    /// Whether these weights are the best so far on validation.
    pub best: bool,
}

/// Summary of a finished (or stopped) run, stored in `model.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistorySummary {
    /// Optimiser name.
    pub method: String,
    /// Epochs run (across resumes).
    pub epochs: usize,
    /// Epoch of the returned (best-validation) weights; 0 = the initial weights.
    pub best_epoch: usize,
    /// Training MSE of the returned weights (scaled).
    pub train_mse: f64,
    /// Validation MSE of the returned weights (scaled), if there is a validation set.
    pub val_mse: Option<f64>,
    /// Why training stopped.
    pub stop_reason: StopReason,
    /// Wall-clock seconds of training (across resumes).
    pub seconds: f64,
}

/// Where the loop writes its files.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunOptions {
    /// JSON-lines log, one [`EpochRecord`] per epoch (truncated on a fresh run).
    pub log_path: Option<PathBuf>,
    /// Checkpoint file, rewritten atomically after each epoch.
    pub checkpoint_path: Option<PathBuf>,
    /// Continue from the checkpoint if it exists (a missing checkpoint starts afresh).
    pub resume: bool,
}

/// The result of [`train`].
#[derive(Clone, Debug)]
pub struct TrainOutput {
    /// The best-validation model, with scalers and metadata.
    pub model: Model,
    /// Per-epoch records (including those before a resume, read back from the log).
    pub history: Vec<EpochRecord>,
    /// Summary, also stored in the model.
    pub summary: HistorySummary,
    /// Whether this run continued from a checkpoint.
    pub resumed: bool,
}

/// The result of [`run_loop`].
#[derive(Clone, Debug)]
pub struct LoopOutput {
    /// Best-validation parameters.
    pub best_params: Vec<f64>,
    /// Parameters after the last epoch.
    pub last_params: Vec<f64>,
    /// Per-epoch records.
    pub history: Vec<EpochRecord>,
    /// Summary of the run.
    pub summary: HistorySummary,
    /// Whether the run continued from a checkpoint.
    pub resumed: bool,
}

const CHECKPOINT_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(bound = "S: Serialize + DeserializeOwned")]
struct Checkpoint<S> {
    format_version: u32,
    method: String,
    fingerprint: String,
    epoch: usize,
    params: Vec<f64>,
    best_params: Vec<f64>,
    best_val: Option<f64>,
    best_epoch: usize,
    val_fail: usize,
    elapsed_s: f64,
    trainer: S,
    /// The trainer's stopping rule that fired at this epoch, ending the run: a resume must end
    /// there too, not run another epoch. Absent otherwise (and in older checkpoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    stop: Option<StopReason>,
}

/// Writes `bytes` to `path` atomically and durably ([`crate::durable::write_atomic`]).
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::durable::write_atomic(path, bytes).map_err(io_err(path))
}

/// Identity of a run for resume checks: the config without the fields that may change between
/// sessions (time limit, threads, chunking; epochs unless the learning-rate schedule spans
/// them), plus the data fingerprint.
fn run_fingerprint(config: &TrainConfig, data_fp: &str) -> String {
    use sha2::{Digest, Sha256};
    let mut c = config.clone();
    if !config.method.schedule_spans_max_epochs() {
        c.max_epochs = 0;
    }
    c.time_limit_s = None;
    c.threads = 0;
    c.chunk_size = 0;
    let mut h = Sha256::new();
    h.update(serde_json::to_vec(&c).unwrap_or_default());
    h.update(data_fp.as_bytes());
    hex(&h.finalize())
}

/// Inputs of [`run_loop`] besides the trainer.
#[derive(Clone, Copy, Debug)]
pub struct LoopSetup<'a> {
    /// Network sizes.
    pub shape: Shape,
    /// Scaled training data.
    pub train: &'a Dataset,
    /// Scaled validation data (`None` or empty: no early stopping, last weights are best).
    pub validation: Option<&'a Dataset>,
    /// Initial parameters (ignored on resume).
    pub init_params: &'a [f64],
    /// The run's configuration (epochs, max_fail, time limit, threads, chunks, seed).
    pub config: &'a TrainConfig,
    /// Identity of the data (for checkpoints).
    pub data_fingerprint: &'a str,
}

/// The one training loop: epochs, validation and early stopping, best weights, logging,
/// checkpoints, resume and stopping rules, for any [`Trainer`].
pub fn run_loop<T: Trainer>(
    trainer: &mut T,
    setup: LoopSetup<'_>,
    options: &RunOptions,
    observer: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<LoopOutput> {
    let cfg = setup.config;
    let par = par(cfg.threads);
    let chunk = cfg.chunk_size.max(1);
    let shape = setup.shape;
    let val = setup.validation.filter(|v| v.n_samples() > 0);
    let val_mse = |p: &[f64]| val.map(|v| mse(shape, p, v, chunk, par));
    let fingerprint = run_fingerprint(cfg, setup.data_fingerprint);
    let ctx = |epoch: usize| EpochContext {
        shape,
        train: setup.train,
        epoch,
        max_epochs: cfg.max_epochs,
        seed: cfg.seed,
        par,
        chunk,
    };

    if options.resume && options.checkpoint_path.is_none() {
        return Err(NnError::NoCheckpointPath);
    }
    let ckpt: Option<Checkpoint<T::State>> = match &options.checkpoint_path {
        Some(path) if options.resume && path.exists() => {
            let bytes = std::fs::read(path).map_err(io_err(path))?;
            let c: Checkpoint<T::State> = serde_json::from_slice(&bytes).map_err(json_err(path))?;
            if c.format_version != CHECKPOINT_VERSION {
                return Err(NnError::UnsupportedFormat {
                    path: path.clone(),
                    found: c.format_version,
                    supported: CHECKPOINT_VERSION,
                });
            }
            let mismatch = |reason: String| NnError::CheckpointMismatch {
                path: path.clone(),
                reason,
            };
            if c.method != trainer.name() {
                return Err(mismatch(format!(
                    "method `{}`, this run uses `{}`",
                    c.method,
                    trainer.name()
                )));
            }
            if c.fingerprint != fingerprint {
                let epochs = if cfg.method.schedule_spans_max_epochs() {
                    " (the cosine schedule spans max_epochs, so it must match too)"
                } else {
                    ""
                };
                return Err(mismatch(format!(
                    "configuration or training data differ{epochs}"
                )));
            }
            let p = shape.n_params();
            if c.params.len() != p || c.best_params.len() != p {
                return Err(mismatch(format!(
                    "parameter count {}, expected {p}",
                    c.params.len()
                )));
            }
            Some(c)
        }
        _ => None,
    };
    let resumed = ckpt.is_some();

    let mut history: Vec<EpochRecord> = Vec::new();
    let mut log = match &options.log_path {
        Some(path) => {
            if let Some(c) = &ckpt {
                // Keep the records up to the checkpoint; later ones were never checkpointed.
                if let Ok(f) = File::open(path) {
                    for line in BufReader::new(f).lines().map_while(|l| l.ok()) {
                        if let Ok(r) = serde_json::from_str::<EpochRecord>(&line) {
                            if r.epoch <= c.epoch {
                                history.push(r);
                            }
                        }
                    }
                }
                let mut text = String::new();
                for r in &history {
                    text.push_str(&serde_json::to_string(r).map_err(json_err(path))?);
                    text.push('\n');
                }
                atomic_write(path, text.as_bytes())?;
                Some(
                    OpenOptions::new()
                        .append(true)
                        .open(path)
                        .map_err(io_err(path))?,
                )
            } else {
                Some(File::create(path).map_err(io_err(path))?)
            }
        }
        None => None,
    };

    let (
        mut params,
        mut state,
        mut best_params,
        mut best_val,
        mut best_epoch,
        mut val_fail,
        start,
        elapsed0,
        stopped,
    ) = match ckpt {
        Some(c) => (
            c.params,
            c.trainer,
            c.best_params,
            c.best_val,
            c.best_epoch,
            c.val_fail,
            c.epoch,
            c.elapsed_s,
            c.stop,
        ),
        None => {
            let params = setup.init_params.to_vec();
            if params.len() != shape.n_params() {
                return Err(NnError::ShapeMismatch {
                    what: "initial parameters".into(),
                    expected: shape.n_params(),
                    got: params.len(),
                });
            }
            let state = trainer.init(&ctx(0), &params)?;
            let bv = val_mse(&params);
            (params.clone(), state, params, bv, 0, 0, 0, 0.0, None)
        }
    };

    let t_start = Instant::now();
    let mut epochs_done = start;
    let mut stop = StopReason::MaxEpochs;
    // Resumed from a run that had already stopped (a kill after its last checkpoint, or a
    // rerun of a finished run): end with the same reason, even when no epoch is left to run
    // (the loop below would say MaxEpochs), and without running another epoch.
    let already = stopped.or((val_fail >= cfg.max_fail).then_some(StopReason::ValidationFail));
    let epochs = match already {
        Some(reason) => {
            stop = reason;
            start..start
        }
        None => start..cfg.max_epochs,
    };
    for epoch in epochs {
        if let Some(limit) = cfg.time_limit_s {
            if elapsed0 + t_start.elapsed().as_secs_f64() >= limit {
                stop = StopReason::TimeLimit;
                break;
            }
        }
        let t0 = Instant::now();
        let out = trainer.next_epoch(&ctx(epoch), &mut params, &mut state)?;
        if !out.stepped {
            stop = out.stop.unwrap_or(StopReason::MaxEpochs);
            break;
        }
        epochs_done = epoch + 1;
        let v = val_mse(&params);
        let mut is_best = false;
        match (v, best_val) {
            (Some(v), Some(b)) => {
                if v < b {
                    best_val = Some(v);
                    best_params.copy_from_slice(&params);
                    best_epoch = epochs_done;
                    val_fail = 0;
                    is_best = true;
                } else if v > b || v.is_nan() {
                    val_fail += 1;
                }
            }
            _ => {
                best_val = v;
                best_params.copy_from_slice(&params);
                best_epoch = epochs_done;
                is_best = true;
            }
        }
        let elapsed = elapsed0 + t_start.elapsed().as_secs_f64();
        let record = EpochRecord {
            epoch: epochs_done,
            train_mse: out.train_mse,
            val_mse: v,
            mu: out.mu,
            grad_norm: out.grad_norm,
            seconds: t0.elapsed().as_secs_f64(),
            elapsed_s: elapsed,
            jtj_gflops: out.jtj_gflops,
            jtj_f32: out.jtj_f32,
            curvature_samples: out.curvature_samples,
            cg_iterations: out.cg_iterations,
            step: out.step,
            val_fail,
            best: is_best,
        };
        // The log line goes first: a run killed between the two writes leaves a log ahead of
        // its checkpoint, whose extra records a resume drops and writes again. The other order
        // would leave a checkpoint ahead of its log, and the resumed log would lack an epoch.
        if let (Some(f), Some(path)) = (log.as_mut(), &options.log_path) {
            let mut line = serde_json::to_string(&record).map_err(json_err(path))?;
            line.push('\n');
            f.write_all(line.as_bytes()).map_err(io_err(path))?;
            f.flush().map_err(io_err(path))?;
        }
        if let Some(path) = &options.checkpoint_path {
            let c = Checkpoint {
                format_version: CHECKPOINT_VERSION,
                method: trainer.name().to_string(),
                fingerprint: fingerprint.clone(),
                epoch: epochs_done,
                params: params.clone(),
                best_params: best_params.clone(),
                best_val,
                best_epoch,
                val_fail,
                elapsed_s: elapsed,
                trainer: state.clone(),
                stop: out.stop,
            };
            let bytes = serde_json::to_vec(&c).map_err(json_err(path))?;
            atomic_write(path, &bytes)?;
        }
        history.push(record.clone());
        if observer(&record).is_break() {
            stop = StopReason::Interrupted;
            break;
        }
        if let Some(s) = out.stop {
            stop = s;
            break;
        }
        if val_fail >= cfg.max_fail {
            stop = StopReason::ValidationFail;
            break;
        }
    }
    let summary = HistorySummary {
        method: trainer.name().to_string(),
        epochs: epochs_done,
        best_epoch,
        train_mse: mse(shape, &best_params, setup.train, chunk, par),
        val_mse: best_val,
        stop_reason: stop,
        seconds: elapsed0 + t_start.elapsed().as_secs_f64(),
    };
    Ok(LoopOutput {
        best_params,
        last_params: params,
        history,
        summary,
        resumed,
    })
}

/// Full `fitnet`-style training: seeded split, `mapminmax` scalers fitted on the training rows,
/// Nguyen–Widrow initialisation, then [`run_loop`] with the configured method. Returns the
/// best-validation model with `meta` attached.
///
/// `config.threads` > 0 runs the whole training in a rayon pool of that many threads; 0 uses
/// rayon's global pool.
pub fn train(
    config: &TrainConfig,
    data: &Dataset,
    meta: ModelMeta,
    options: &RunOptions,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput> {
    config.validate()?;
    if config.threads == 0 {
        return train_in_pool(config, data, meta, options, observer);
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads)
        .build()
        .map_err(|e| NnError::InvalidParam {
            name: "threads",
            value: format!("{} ({e})", config.threads),
            expected: "a thread count the system can start",
        })?;
    pool.install(|| train_in_pool(config, data, meta, options, observer))
}

/// [`train`] on the current rayon pool.
fn train_in_pool(
    config: &TrainConfig,
    data: &Dataset,
    meta: ModelMeta,
    options: &RunOptions,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput> {
    if !meta.output_names.is_empty() && meta.output_names.len() != data.n_outputs() {
        return Err(NnError::ShapeMismatch {
            what: "output_names".into(),
            expected: data.n_outputs(),
            got: meta.output_names.len(),
        });
    }
    let shape = Shape::new(data.n_inputs(), config.hidden, data.n_outputs())?;
    let sp = split(data.n_samples(), config.val_fraction, config.seed)?;
    let train_raw = data.select(&sp.train);
    let val_raw = data.select(&sp.validation);
    let in_scaler = MinMaxScaler::fit(train_raw.inputs(), data.n_inputs())?;
    let out_scaler = MinMaxScaler::fit(train_raw.targets(), data.n_outputs())?;
    let scale = |d: &Dataset| -> Result<Dataset> {
        if d.n_samples() == 0 {
            return Ok(d.clone());
        }
        Dataset::new(
            in_scaler.transform(d.inputs()),
            out_scaler.transform(d.targets()),
            d.n_inputs(),
            d.n_outputs(),
        )
    };
    let train_set = scale(&train_raw)?;
    let val_set = if val_raw.n_samples() > 0 {
        Some(scale(&val_raw)?)
    } else {
        None
    };
    let init = Network::nguyen_widrow(shape, config.seed)?;
    let fp = data.fingerprint();
    let setup = LoopSetup {
        shape,
        train: &train_set,
        validation: val_set.as_ref(),
        init_params: init.params(),
        config,
        data_fingerprint: &fp,
    };
    let out = match &config.method {
        Method::Lm(p) => run_loop(&mut Lm::new(p.clone()), setup, options, observer)?,
        Method::Adam(p) => run_loop(&mut Adam::new(p.clone()), setup, options, observer)?,
        Method::Lbfgs(p) => run_loop(&mut Lbfgs::new(p.clone()), setup, options, observer)?,
    };
    let network = Network::from_params(shape, out.best_params)?;
    let output_names = if meta.output_names.is_empty() {
        (1..=data.n_outputs()).map(|i| format!("y{i}")).collect()
    } else {
        meta.output_names
    };
    let model = Model {
        network,
        input_scaler: in_scaler,
        target_scaler: out_scaler,
        output_names,
        data_identity: meta.data_identity,
        training: Some(TrainingInfo {
            config: config.clone(),
            summary: out.summary.clone(),
            curvature_subsets: match &config.method {
                Method::Lm(lm) => lm
                    .curvature_samples
                    .filter(|&m| m < train_set.n_samples())
                    .map(|samples| SubsetStream {
                        rng: "ChaCha8".into(),
                        seed: config.seed,
                        first_stream: crate::STREAM_CURVATURE_BASE,
                        samples,
                        of_rows: train_set.n_samples(),
                    }),
                _ => None,
            },
        }),
    };
    Ok(TrainOutput {
        model,
        history: out.history,
        summary: out.summary,
        resumed: out.resumed,
    })
}
