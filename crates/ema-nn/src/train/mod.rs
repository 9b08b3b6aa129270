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
pub use lm::{F32_SAFETY, Lm, LmState, curvature_rows, curvature_rows_of, epoch_form};

use crate::augment::{Augment, join};
use crate::balance::OutputBalance;
use crate::data::{Dataset, hex, split};
use crate::error::{NnError, Result, io_err, json_err};
use crate::kernels::{mse, par};
use crate::model::{Model, ModelMeta, SubsetStream, TrainingInfo};
use crate::network::{Network, Shape};
use crate::pca::InputPca;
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

/// Training rows that change from epoch to epoch (noise drawn afresh, say).
pub trait EpochTrainingSet: Sync + std::fmt::Debug {
    /// The scaled training set of the 0-based epoch `epoch` (epoch 0's is
    /// [`LoopSetup::train`]), with as many rows as that one.
    fn for_epoch(&self, epoch: usize) -> Result<Dataset>;
}

/// Inputs of [`run_loop`] besides the trainer.
#[derive(Clone, Copy, Debug)]
pub struct LoopSetup<'a> {
    /// Network sizes.
    pub shape: Shape,
    /// Scaled training data (of every epoch, or of the first where `redraw` is set).
    pub train: &'a Dataset,
    /// The training sets of the later epochs, when they change; `None`: `train` every epoch.
    pub redraw: Option<&'a dyn EpochTrainingSet>,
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
    let env = LoopEnv::new(setup);
    let checkpoint = read_checkpoint(trainer, &env, options)?;
    let resumed = checkpoint.is_some();
    let resumed_at = checkpoint.as_ref().map(|c| c.epoch);
    let (log, history) = open_log(options.log_path.as_deref(), resumed_at)?;
    let mut run = match checkpoint {
        Some(c) => RunState::from(c),
        None => RunState::fresh(trainer, &env)?,
    };
    let mut sinks = Sinks {
        log,
        checkpoint: options.checkpoint_path.as_deref(),
        history,
        observer,
    };
    let session = Instant::now();
    // Resumed from a run that had already stopped (a kill after its last checkpoint, or a
    // rerun of a finished run): end with the same reason, even when no epoch is left to run
    // (the epochs would say MaxEpochs), and without running another epoch.
    let stop = match run.already_stopped(setup.config.max_fail) {
        Some(reason) => reason,
        None => run_epochs(trainer, &env, &mut run, &mut sinks, session)?,
    };
    let summary = run.summary(trainer.name(), &env, stop, session);
    Ok(LoopOutput {
        best_params: run.best_params,
        last_params: run.params,
        history: sinks.history,
        summary,
        resumed,
    })
}

/// What every epoch of a run shares, derived once from its [`LoopSetup`].
struct LoopEnv<'a> {
    setup: LoopSetup<'a>,
    par: Par,
    chunk: usize,
    /// The validation set; `None` when there is none or it is empty.
    validation: Option<&'a Dataset>,
    /// The run's identity in its checkpoints ([`run_fingerprint`]).
    fingerprint: String,
}

impl<'a> LoopEnv<'a> {
    fn new(setup: LoopSetup<'a>) -> Self {
        let cfg = setup.config;
        Self {
            setup,
            par: par(cfg.threads),
            chunk: cfg.chunk_size.max(1),
            validation: setup.validation.filter(|v| v.n_samples() > 0),
            fingerprint: run_fingerprint(cfg, setup.data_fingerprint),
        }
    }

    /// The training set of the 0-based epoch `epoch`: borrowed when it does not change.
    fn train_of(&self, epoch: usize) -> Result<std::borrow::Cow<'a, Dataset>> {
        use std::borrow::Cow;
        match self.setup.redraw {
            Some(redraw) if epoch > 0 => Ok(Cow::Owned(redraw.for_epoch(epoch)?)),
            _ => Ok(Cow::Borrowed(self.setup.train)),
        }
    }

    /// The context of the 0-based epoch `epoch`, training on `train`.
    fn ctx<'b>(&self, epoch: usize, train: &'b Dataset) -> EpochContext<'b> {
        EpochContext {
            shape: self.setup.shape,
            train,
            epoch,
            max_epochs: self.setup.config.max_epochs,
            seed: self.setup.config.seed,
            par: self.par,
            chunk: self.chunk,
        }
    }

    fn val_mse(&self, params: &[f64]) -> Option<f64> {
        let (shape, chunk, par) = (self.setup.shape, self.chunk, self.par);
        self.validation.map(|v| mse(shape, params, v, chunk, par))
    }

    fn train_mse(&self, params: &[f64]) -> f64 {
        mse(
            self.setup.shape,
            params,
            self.setup.train,
            self.chunk,
            self.par,
        )
    }
}

/// The checkpoint to continue from: `None` on a fresh run, or on a resume that finds none yet.
fn read_checkpoint<T: Trainer>(
    trainer: &T,
    env: &LoopEnv<'_>,
    options: &RunOptions,
) -> Result<Option<Checkpoint<T::State>>> {
    if options.resume && options.checkpoint_path.is_none() {
        return Err(NnError::NoCheckpointPath);
    }
    let Some(path) = options.checkpoint_path.as_ref() else {
        return Ok(None);
    };
    if !(options.resume && path.exists()) {
        return Ok(None);
    }
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let c: Checkpoint<T::State> = serde_json::from_slice(&bytes).map_err(json_err(path))?;
    if c.format_version != CHECKPOINT_VERSION {
        return Err(NnError::UnsupportedFormat {
            path: path.clone(),
            found: c.format_version,
            supported: CHECKPOINT_VERSION,
        });
    }
    check_resumable(&c, trainer.name(), env).map_err(|reason| NnError::CheckpointMismatch {
        path: path.clone(),
        reason,
    })?;
    Ok(Some(c))
}

/// Why the checkpoint `c` belongs to another run than this `method` on `env`, if it does.
fn check_resumable<S>(
    c: &Checkpoint<S>,
    method: &str,
    env: &LoopEnv<'_>,
) -> std::result::Result<(), String> {
    if c.method != method {
        return Err(format!("method `{}`, this run uses `{method}`", c.method));
    }
    if c.fingerprint != env.fingerprint {
        let epochs = if env.setup.config.method.schedule_spans_max_epochs() {
            " (the cosine schedule spans max_epochs, so it must match too)"
        } else {
            ""
        };
        return Err(format!("configuration or training data differ{epochs}"));
    }
    let p = env.setup.shape.n_params();
    if c.params.len() != p || c.best_params.len() != p {
        return Err(format!("parameter count {}, expected {p}", c.params.len()));
    }
    Ok(())
}

/// The log, open for appending, and the records it already holds. A fresh run truncates it; a
/// run resumed from the checkpoint of epoch `resumed_at` keeps the records up to that epoch
/// (later ones were never checkpointed and will be run again) and rewrites the file with them.
fn open_log(
    path: Option<&Path>,
    resumed_at: Option<usize>,
) -> Result<(Option<LogFile<'_>>, Vec<EpochRecord>)> {
    let Some(path) = path else {
        return Ok((None, Vec::new()));
    };
    let Some(epoch) = resumed_at else {
        let file = File::create(path).map_err(io_err(path))?;
        return Ok((Some(LogFile { file, path }), Vec::new()));
    };
    let history = logged_records(path, epoch);
    let mut text = String::new();
    for r in &history {
        text.push_str(&serde_json::to_string(r).map_err(json_err(path))?);
        text.push('\n');
    }
    atomic_write(path, text.as_bytes())?;
    let file = OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io_err(path))?;
    Ok((Some(LogFile { file, path }), history))
}

/// The records of epochs up to `epoch` in the log at `path`; unreadable lines (a line cut by a
/// kill) and a missing log give none.
fn logged_records(path: &Path, epoch: usize) -> Vec<EpochRecord> {
    let Ok(f) = File::open(path) else {
        return Vec::new();
    };
    BufReader::new(f)
        .lines()
        .map_while(|l| l.ok())
        .filter_map(|line| serde_json::from_str::<EpochRecord>(&line).ok())
        .filter(|r| r.epoch <= epoch)
        .collect()
}

/// Where a run stands between epochs: everything its checkpoint keeps.
struct RunState<S> {
    params: Vec<f64>,
    trainer: S,
    best_params: Vec<f64>,
    best_val: Option<f64>,
    best_epoch: usize,
    val_fail: usize,
    /// Epochs done, across resumes.
    epoch: usize,
    /// Seconds of training before this session.
    earlier_s: f64,
    /// The trainer's stopping rule that had ended the run, when it was checkpointed.
    stopped: Option<StopReason>,
}

impl<S> From<Checkpoint<S>> for RunState<S> {
    fn from(c: Checkpoint<S>) -> Self {
        Self {
            params: c.params,
            trainer: c.trainer,
            best_params: c.best_params,
            best_val: c.best_val,
            best_epoch: c.best_epoch,
            val_fail: c.val_fail,
            epoch: c.epoch,
            earlier_s: c.elapsed_s,
            stopped: c.stop,
        }
    }
}

impl<S: Clone> RunState<S> {
    /// The state before the first epoch: the initial parameters are the best so far.
    fn fresh<T: Trainer<State = S>>(trainer: &mut T, env: &LoopEnv<'_>) -> Result<Self> {
        let params = env.setup.init_params.to_vec();
        let expected = env.setup.shape.n_params();
        if params.len() != expected {
            return Err(NnError::ShapeMismatch {
                what: "initial parameters".into(),
                expected,
                got: params.len(),
            });
        }
        let trainer = trainer.init(&env.ctx(0, env.setup.train), &params)?;
        Ok(Self {
            best_val: env.val_mse(&params),
            best_params: params.clone(),
            params,
            trainer,
            best_epoch: 0,
            val_fail: 0,
            epoch: 0,
            earlier_s: 0.0,
            stopped: None,
        })
    }

    /// The reason a resumed run had already stopped for, if it had.
    fn already_stopped(&self, max_fail: usize) -> Option<StopReason> {
        self.stopped
            .or((self.val_fail >= max_fail).then_some(StopReason::ValidationFail))
    }

    /// Seconds of training across resumes, this session having begun at `session`.
    fn elapsed_at(&self, session: Instant) -> f64 {
        self.earlier_s + session.elapsed().as_secs_f64()
    }

    /// Counts the 1-based epoch `epoch` done and weighs its validation MSE `val`: new best
    /// weights, or one more failure (a tie is neither). Without validation every epoch is the
    /// best. Returns whether these weights are the best so far.
    fn advance(&mut self, epoch: usize, val: Option<f64>) -> bool {
        self.epoch = epoch;
        if let (Some(v), Some(b)) = (val, self.best_val) {
            if v < b {
                self.val_fail = 0;
            } else {
                if v > b || v.is_nan() {
                    self.val_fail += 1;
                }
                return false;
            }
        }
        self.best_val = val;
        self.best_params.copy_from_slice(&self.params);
        self.best_epoch = epoch;
        true
    }

    /// The summary of the run, stopped for `stop`: its best weights and their errors.
    fn summary(
        &self,
        method: &str,
        env: &LoopEnv<'_>,
        stop: StopReason,
        session: Instant,
    ) -> HistorySummary {
        HistorySummary {
            method: method.to_string(),
            epochs: self.epoch,
            best_epoch: self.best_epoch,
            train_mse: env.train_mse(&self.best_params),
            val_mse: self.best_val,
            stop_reason: stop,
            seconds: self.elapsed_at(session),
        }
    }

    /// The checkpoint of this state, `elapsed_s` seconds into training.
    fn checkpoint(
        &self,
        method: &str,
        fingerprint: &str,
        elapsed_s: f64,
        stop: Option<StopReason>,
    ) -> Checkpoint<S> {
        Checkpoint {
            format_version: CHECKPOINT_VERSION,
            method: method.to_string(),
            fingerprint: fingerprint.to_string(),
            epoch: self.epoch,
            params: self.params.clone(),
            best_params: self.best_params.clone(),
            best_val: self.best_val,
            best_epoch: self.best_epoch,
            val_fail: self.val_fail,
            elapsed_s,
            trainer: self.trainer.clone(),
            stop,
        }
    }
}

/// The training log, open for appending.
struct LogFile<'p> {
    file: File,
    path: &'p Path,
}

/// Where each epoch's record goes: the log, the checkpoint, the history and the observer.
struct Sinks<'o> {
    log: Option<LogFile<'o>>,
    checkpoint: Option<&'o Path>,
    history: Vec<EpochRecord>,
    observer: &'o mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
}

impl Sinks<'_> {
    /// Appends `record` to the log, flushed.
    fn write_log(&mut self, record: &EpochRecord) -> Result<()> {
        let Some(LogFile { file, path }) = self.log.as_mut() else {
            return Ok(());
        };
        let mut line = serde_json::to_string(record).map_err(json_err(*path))?;
        line.push('\n');
        file.write_all(line.as_bytes()).map_err(io_err(*path))?;
        file.flush().map_err(io_err(*path))
    }

    /// Rewrites the checkpoint atomically with the one `make` builds (only when there is a
    /// checkpoint file: building one copies the parameters).
    fn write_checkpoint<S: Serialize + DeserializeOwned>(
        &self,
        make: impl FnOnce() -> Checkpoint<S>,
    ) -> Result<()> {
        let Some(path) = self.checkpoint else {
            return Ok(());
        };
        let bytes = serde_json::to_vec(&make()).map_err(json_err(path))?;
        atomic_write(path, &bytes)
    }
}

/// Runs epochs from where `run` stands until a stopping rule fires; returns the rule.
fn run_epochs<T: Trainer>(
    trainer: &mut T,
    env: &LoopEnv<'_>,
    run: &mut RunState<T::State>,
    sinks: &mut Sinks<'_>,
    session: Instant,
) -> Result<StopReason> {
    let cfg = env.setup.config;
    for epoch in run.epoch..cfg.max_epochs {
        if let Some(limit) = cfg.time_limit_s
            && run.elapsed_at(session) >= limit
        {
            return Ok(StopReason::TimeLimit);
        }
        let t0 = Instant::now();
        let train = env.train_of(epoch)?;
        let out = trainer.next_epoch(&env.ctx(epoch, &train), &mut run.params, &mut run.trainer)?;
        if !out.stepped {
            return Ok(out.stop.unwrap_or(StopReason::MaxEpochs));
        }
        let val_mse = env.val_mse(&run.params);
        let best = run.advance(epoch + 1, val_mse);
        let elapsed = run.elapsed_at(session);
        let record = EpochRecord {
            epoch: run.epoch,
            train_mse: out.train_mse,
            val_mse,
            mu: out.mu,
            grad_norm: out.grad_norm,
            seconds: t0.elapsed().as_secs_f64(),
            elapsed_s: elapsed,
            jtj_gflops: out.jtj_gflops,
            jtj_f32: out.jtj_f32,
            curvature_samples: out.curvature_samples,
            cg_iterations: out.cg_iterations,
            step: out.step,
            val_fail: run.val_fail,
            best,
        };
        // The log line goes first: a run killed between the two writes leaves a log ahead of
        // its checkpoint, whose extra records a resume drops and writes again. The other order
        // would leave a checkpoint ahead of its log, and the resumed log would lack an epoch.
        sinks.write_log(&record)?;
        sinks.write_checkpoint(|| {
            run.checkpoint(trainer.name(), &env.fingerprint, elapsed, out.stop)
        })?;
        sinks.history.push(record.clone());
        if (sinks.observer)(&record).is_break() {
            return Ok(StopReason::Interrupted);
        }
        if let Some(s) = out.stop {
            return Ok(s);
        }
        if run.val_fail >= cfg.max_fail {
            return Ok(StopReason::ValidationFail);
        }
    }
    Ok(StopReason::MaxEpochs)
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
    train_augmented(config, data, None, meta, options, observer)
}

/// [`train`] on the clean rows and the extra rows `augment` makes of them (see
/// [`crate::augment`]): the split is of the clean rows, each side gets the extra rows of its
/// own, and the scalers are fitted on the training side's clean and extra rows of draw 0.
pub fn train_augmented(
    config: &TrainConfig,
    data: &Dataset,
    augment: Option<&dyn Augment>,
    meta: ModelMeta,
    options: &RunOptions,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput> {
    config.validate()?;
    if augment.is_some_and(|a| a.redraws_every_epoch()) && matches!(config.method, Method::Lbfgs(_))
    {
        return Err(NnError::InvalidParam {
            name: "method",
            value: "lbfgs with extra rows drawn afresh every epoch".into(),
            expected: "lm or adam (L-BFGS's curvature pairs assume the same rows every epoch)",
        });
    }
    let train_in_pool = |observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send)| {
        train_in_pool(config, data, augment, meta, options, observer)
    };
    if config.threads == 0 {
        return train_in_pool(observer);
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads)
        .build()
        .map_err(|e| NnError::InvalidParam {
            name: "threads",
            value: format!("{} ({e})", config.threads),
            expected: "a thread count the system can start",
        })?;
    pool.install(|| train_in_pool(observer))
}

/// [`train`] on the current rayon pool.
fn train_in_pool(
    config: &TrainConfig,
    data: &Dataset,
    augment: Option<&dyn Augment>,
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
    let mut sets = ScaledSplit::new(config, data, augment)?;
    let pca = match config.input_pca {
        Some(fraction) => Some(sets.project_onto_principal_axes(fraction)?),
        None => None,
    };
    let raw_shape = Shape::new(data.n_inputs(), config.hidden, data.n_outputs())?;
    let init = Network::nguyen_widrow(raw_shape, config.seed)?;
    let (shape, init) = match &pca {
        Some(pca) => {
            let restricted = pca.restrict(&init)?;
            (restricted.shape(), restricted)
        }
        None => (raw_shape, init),
    };
    let fp = match augment {
        Some(a) => format!("{} with {}", data.fingerprint(), a.identity()),
        None => data.fingerprint(),
    };
    let redrawn = augment
        .filter(|a| a.redraws_every_epoch())
        .map(|augment| Redrawn {
            data,
            augment,
            sets: &sets,
            pca: pca.as_ref(),
        });
    let setup = LoopSetup {
        shape,
        train: &sets.train,
        redraw: redrawn.as_ref().map(|r| r as &dyn EpochTrainingSet),
        validation: sets.validation.as_ref(),
        init_params: init.params(),
        config,
        data_fingerprint: &fp,
    };
    let out = match &config.method {
        Method::Lm(p) => run_loop(&mut Lm::new(p.clone()), setup, options, observer)?,
        Method::Adam(p) => run_loop(&mut Adam::new(p.clone()), setup, options, observer)?,
        Method::Lbfgs(p) => run_loop(&mut Lbfgs::new(p.clone()), setup, options, observer)?,
    };
    let output_names = if meta.output_names.is_empty() {
        (1..=data.n_outputs()).map(|i| format!("y{i}")).collect()
    } else {
        meta.output_names
    };
    let trained = Network::from_params(shape, out.best_params)?;
    let trained = match &sets.balance {
        Some(balance) => balance.fold(&trained)?,
        None => trained,
    };
    let model = Model {
        network: match &pca {
            Some(pca) => pca.fold(&trained)?,
            None => trained,
        },
        training: Some(TrainingInfo {
            config: config.clone(),
            summary: out.summary.clone(),
            curvature_subsets: curvature_subsets(config, &sets.train),
            input_pca: pca.as_ref().map(InputPca::info),
        }),
        input_scaler: sets.in_scaler,
        target_scaler: sets.out_scaler,
        output_names,
        data_identity: meta.data_identity,
    };
    Ok(TrainOutput {
        model,
        history: out.history,
        summary: out.summary,
        resumed: out.resumed,
    })
}

/// The seeded training/validation split of a dataset, with the extra rows of an augmentation
/// (draw 0) on each side, scaled by `mapminmax` scalers fitted on the training rows alone.
#[derive(Debug)]
struct ScaledSplit {
    /// The clean training rows, then their extra rows.
    train: Dataset,
    /// `None` without validation rows.
    validation: Option<Dataset>,
    in_scaler: MinMaxScaler,
    out_scaler: MinMaxScaler,
    /// The gains of balanced output errors (`config.error_scales`), applied after `out_scaler`.
    balance: Option<OutputBalance>,
    /// The rows of the dataset the training set was made from, in its order.
    train_rows: Vec<usize>,
}

impl ScaledSplit {
    fn new(config: &TrainConfig, data: &Dataset, augment: Option<&dyn Augment>) -> Result<Self> {
        let sp = split(data.n_samples(), config.val_fraction, config.seed)?;
        let with_extra_rows = |rows: &[usize]| -> Result<Dataset> {
            let clean = data.select(rows);
            let Some(a) = augment.filter(|_| !rows.is_empty()) else {
                return Ok(clean);
            };
            let clean = match a.clean_weight() {
                1.0 => clean,
                w => clean.with_weights(Some(vec![w; rows.len()]))?,
            };
            join(&clean, clean.n_samples(), &a.extra_rows(data, rows, 0)?)
        };
        let train_raw = with_extra_rows(&sp.train)?;
        let val_raw = with_extra_rows(&sp.validation)?;
        let in_scaler = MinMaxScaler::fit(train_raw.inputs(), data.n_inputs())?;
        let out_scaler = MinMaxScaler::fit(train_raw.targets(), data.n_outputs())?;
        let balance = match &config.error_scales {
            Some(scales) => Some(OutputBalance::new(scales, &out_scaler)?),
            None => None,
        };
        let scale = |raw| scaled(&in_scaler, &out_scaler, balance.as_ref(), raw);
        let train = scale(&train_raw)?;
        let validation = if val_raw.n_samples() > 0 {
            Some(scale(&val_raw)?)
        } else {
            None
        };
        Ok(Self {
            train,
            validation,
            in_scaler,
            out_scaler,
            balance,
            train_rows: sp.train,
        })
    }

    /// `raw` in the scaled units the network trains on.
    fn scale(&self, raw: &Dataset) -> Result<Dataset> {
        scaled(
            &self.in_scaler,
            &self.out_scaler,
            self.balance.as_ref(),
            raw,
        )
    }

    /// Replaces the scaled inputs of both sets by their coordinates on the principal axes of
    /// the training inputs that carry at least `fraction` of their variance.
    fn project_onto_principal_axes(&mut self, fraction: f64) -> Result<InputPca> {
        let train = &self.train;
        let pca = InputPca::fit(train.inputs(), train.n_inputs(), train.weights(), fraction)?;
        self.train = pca.project(&self.train)?;
        if let Some(v) = &self.validation {
            self.validation = Some(pca.project(v)?);
        }
        Ok(pca)
    }
}

/// `raw` scaled by `inputs` and `targets`, its targets then by the gains of `balance`.
fn scaled(
    inputs: &MinMaxScaler,
    targets: &MinMaxScaler,
    balance: Option<&OutputBalance>,
    raw: &Dataset,
) -> Result<Dataset> {
    if raw.n_samples() == 0 {
        return Ok(raw.clone());
    }
    let mut scaled_targets = targets.transform(raw.targets());
    if let Some(balance) = balance {
        balance.apply(&mut scaled_targets);
    }
    Dataset::new(
        inputs.transform(raw.inputs()),
        scaled_targets,
        raw.n_inputs(),
        raw.n_outputs(),
    )?
    .with_weights(raw.weights().map(<[f64]>::to_vec))
}

/// The training sets of an augmentation that draws afresh every epoch: the clean training rows
/// of draw 0's set, then the epoch's own extra rows, scaled and projected as draw 0's were.
#[derive(Debug)]
struct Redrawn<'a> {
    data: &'a Dataset,
    augment: &'a dyn Augment,
    sets: &'a ScaledSplit,
    pca: Option<&'a InputPca>,
}

impl EpochTrainingSet for Redrawn<'_> {
    fn for_epoch(&self, epoch: usize) -> Result<Dataset> {
        let rows = &self.sets.train_rows;
        let extra = self
            .sets
            .scale(&self.augment.extra_rows(self.data, rows, epoch as u64)?)?;
        let extra = match self.pca {
            Some(pca) => pca.project(&extra)?,
            None => extra,
        };
        join(&self.sets.train, rows.len(), &extra)
    }
}

/// Where LM's sub-sampled curvature rows of a run on `train` came from, so that they can be
/// drawn again; `None` when every epoch used every row.
fn curvature_subsets(config: &TrainConfig, train: &Dataset) -> Option<SubsetStream> {
    let Method::Lm(lm) = &config.method else {
        return None;
    };
    lm.curvature_samples
        .filter(|&m| m < train.n_samples())
        .map(|samples| SubsetStream {
            rng: "ChaCha8".into(),
            seed: config.seed,
            first_stream: crate::STREAM_CURVATURE_BASE,
            samples,
            of_rows: train.n_samples(),
            by_weight: train.weights().is_some(),
        })
}
