//! Training hyperparameters, with MATLAB `trainlm`/`fitnet` defaults, validated once.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};
use crate::kernels::JtjForm;

/// Everything that defines a training run (besides the data). Defaults follow `fitnet`/`trainlm`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Hidden neurons N (≥ 1).
    pub hidden: usize,
    /// Seed of the initialisation, the split and any sampling (ChaCha8 streams).
    pub seed: u64,
    /// Fraction of samples held out for validation, in [0, 0.5] (paper: 0.05).
    pub val_fraction: f64,
    /// Maximum number of epochs (trainlm: 1000).
    pub max_epochs: usize,
    /// Stop after this many consecutive validation increases (trainlm `max_fail`: 6; ≥ 1).
    pub max_fail: usize,
    /// Wall-clock limit in seconds (none by default); the run stops resumably when it is exceeded.
    pub time_limit_s: Option<f64>,
    /// Threads for the whole training, kernels and per-sample loops (0 = rayon's global pool).
    pub threads: usize,
    /// Samples per chunk in the streamed kernels (bounds memory; ≥ 1).
    pub chunk_size: usize,
    /// The optimiser and its hyperparameters.
    pub method: Method,
    /// Input processing by principal components ([`crate::pca`], MATLAB's `processpca`): the
    /// network trains on the principal axes of the scaled training inputs that carry at least
    /// this fraction of their variance, and is saved folded back onto the raw inputs. `None`
    /// (the default) trains on the inputs as they are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_pca: Option<f64>,
    /// Balanced output errors ([`crate::balance`]): one scale per output, in the targets' raw
    /// units, and the trainer minimises `Σ_j (e_j / scale_j)²` instead of the squared error of
    /// the `mapminmax` targets (so the logged training and validation MSE are of the balanced
    /// targets). `None` (the default) is `mapminmax`'s equal weighting.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_scales: Option<Vec<f64>>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            hidden: 10,
            seed: 0,
            val_fraction: 0.05,
            max_epochs: 1000,
            max_fail: 6,
            time_limit_s: None,
            threads: 0,
            chunk_size: 1024,
            method: Method::Lm(LmParams::default()),
            input_pca: None,
            error_scales: None,
        }
    }
}

/// The optimiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "snake_case")]
pub enum Method {
    /// Levenberg–Marquardt (MATLAB `trainlm`).
    Lm(LmParams),
    /// Adam on shuffled mini-batches.
    Adam(AdamParams),
    /// Full-batch L-BFGS with a backtracking Armijo line search.
    Lbfgs(LbfgsParams),
}

/// The optimisers by name, without their hyperparameters (configuration files, command lines).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum MethodKind {
    /// Levenberg–Marquardt as MATLAB's trainlm (structured JᵀJ).
    Lm,
    /// Adam on mini-batches.
    Adam,
    /// Full-batch L-BFGS.
    Lbfgs,
}

impl MethodKind {
    /// The method with its default hyperparameters.
    pub fn with_defaults(self) -> Method {
        match self {
            MethodKind::Lm => Method::Lm(LmParams::default()),
            MethodKind::Adam => Method::Adam(AdamParams::default()),
            MethodKind::Lbfgs => Method::Lbfgs(LbfgsParams::default()),
        }
    }

    /// The name used in reports.
    pub fn label(self) -> &'static str {
        match self {
            MethodKind::Lm => "Levenberg–Marquardt (trainlm rules)",
            MethodKind::Adam => "Adam",
            MethodKind::Lbfgs => "L-BFGS",
        }
    }
}

impl Method {
    /// Whether the learning rate of an epoch depends on `max_epochs` (Adam's cosine schedule):
    /// a resumed run must then keep the same `max_epochs`.
    pub fn schedule_spans_max_epochs(&self) -> bool {
        matches!(self, Method::Adam(p) if matches!(p.schedule, LrSchedule::Cosine { .. }))
    }

    /// Short name: `lm`, `adam` or `lbfgs`.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Lm(_) => "lm",
            Method::Adam(_) => "adam",
            Method::Lbfgs(_) => "lbfgs",
        }
    }
}

/// Levenberg–Marquardt hyperparameters (MATLAB `trainlm` defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LmParams {
    /// Initial damping mu (1e-3).
    pub mu: f64,
    /// Factor applied to mu after a successful step (0.1), in (0, 1).
    pub mu_dec: f64,
    /// Factor applied to mu after a failed step (10), > 1.
    pub mu_inc: f64,
    /// Stop when mu exceeds this (1e10).
    pub mu_max: f64,
    /// Stop when the gradient norm of the training MSE falls below this (1e-7).
    pub min_grad: f64,
    /// JᵀJ algorithm (structured by default; the textbook form is for checks and benchmarks).
    pub jtj: JtjForm,
    /// L2 penalty λ on all weights and biases: LM then minimises MSE + λ·‖w‖²/m (m residuals),
    /// i.e. SSE + λ·‖w‖². 0 (the default) is plain trainlm.
    pub weight_decay: f64,
    /// Sub-sampled curvature: each epoch builds JᵀJ from this many training signals, drawn
    /// afresh without replacement (ChaCha8 keyed by the seed, stream
    /// [`STREAM_CURVATURE_BASE`](crate::STREAM_CURVATURE_BASE) + epoch) and scaled to the full
    /// set; the gradient, the step's acceptance, validation and stopping use every signal.
    /// `None` (the default) or at least the training-set size is plain trainlm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curvature_samples: Option<usize>,
    /// How each damped step is solved: a Cholesky per damping trial (trainlm, the default) or
    /// one per epoch, reused by conjugate gradients for the further trials.
    #[serde(default, skip_serializing_if = "LmSolve::is_cholesky")]
    pub solve: LmSolve,
}

/// LM's solves by name, without their settings (configuration files, command lines).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum SolveKind {
    /// A Cholesky factorisation per damping trial, as trainlm.
    #[default]
    Cholesky,
    /// One Cholesky per epoch; the further damping trials by conjugate gradients on the exact
    /// Gauss–Newton system, preconditioned by it. With a sub-sampled JᵀJ even the first trial
    /// needs CG over every signal (on 751,094 signals: 60-100 products, epochs 5x as long).
    Pcg,
}

impl SolveKind {
    /// The solve with its default settings.
    pub fn with_defaults(self) -> LmSolve {
        match self {
            SolveKind::Cholesky => LmSolve::Cholesky,
            SolveKind::Pcg => LmSolve::PCG,
        }
    }
}

/// How LM solves its damped step `(JᵀJ + (mu + λ)·I)·δ = −(Jᵀe + λ·w)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LmSolve {
    /// One Cholesky factorisation of the epoch's JᵀJ per damping trial, as trainlm.
    #[default]
    Cholesky,
    /// Conjugate gradients on the exact Gauss–Newton system over every training signal,
    /// preconditioned by the epoch's first (and usually only) Cholesky factor: the first
    /// trial's step is trainlm's, the further trials (mu·10, …) cost a few Gauss–Newton
    /// products each instead of a factorisation. A solve that misses the tolerance within
    /// `max_iterations` products is redone with a factorisation at its own damping.
    Pcg {
        /// Relative residual (in the preconditioner's inverse norm) at which a solve stops,
        /// in (0, 1).
        tolerance: f64,
        /// Products per solve at most (≥ 1).
        max_iterations: usize,
    },
}

impl LmSolve {
    /// The conjugate-gradient solve with its default settings: tight enough that training
    /// follows trainlm's own trajectory (measured: the simple case's N = 80 window network, 71
    /// epochs, the same validation MSE to 4 digits every epoch, about 16 products an epoch);
    /// 1e-4 already changed it from the first epoch on.
    pub const PCG: LmSolve = LmSolve::Pcg {
        tolerance: 1e-8,
        max_iterations: 80,
    };

    /// Whether this is trainlm's per-trial Cholesky.
    pub fn is_cholesky(&self) -> bool {
        *self == LmSolve::Cholesky
    }
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            mu: 1e-3,
            mu_dec: 0.1,
            mu_inc: 10.0,
            mu_max: 1e10,
            min_grad: 1e-7,
            jtj: JtjForm::Structured,
            weight_decay: 0.0,
            curvature_samples: None,
            solve: LmSolve::Cholesky,
        }
    }
}

/// Learning-rate schedule for Adam, as a function of the epoch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LrSchedule {
    /// The base rate throughout.
    Constant,
    /// `lr · factor^(epoch / every)` (integer division).
    Step {
        /// Epochs between decays (≥ 1).
        every: usize,
        /// Multiplicative decay in (0, 1].
        factor: f64,
    },
    /// Cosine annealing from the base rate to `final_lr` over `max_epochs`.
    Cosine {
        /// Rate reached at the last epoch (≥ 0, ≤ base rate).
        final_lr: f64,
    },
}

impl LrSchedule {
    /// The rate for `epoch` (0-based) out of `max_epochs`.
    pub fn rate(&self, base: f64, epoch: usize, max_epochs: usize) -> f64 {
        match *self {
            LrSchedule::Constant => base,
            LrSchedule::Step { every, factor } => base * factor.powi((epoch / every.max(1)) as i32),
            LrSchedule::Cosine { final_lr } => {
                let t = if max_epochs > 1 {
                    epoch as f64 / (max_epochs - 1) as f64
                } else {
                    1.0
                };
                final_lr
                    + 0.5 * (base - final_lr) * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }
}

/// Adam hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdamParams {
    /// Base learning rate (1e-3), > 0.
    pub lr: f64,
    /// First-moment decay (0.9), in [0, 1).
    pub beta1: f64,
    /// Second-moment decay (0.999), in [0, 1).
    pub beta2: f64,
    /// Denominator guard (1e-8), > 0.
    pub eps: f64,
    /// Samples per mini-batch (64), ≥ 1.
    pub batch_size: usize,
    /// Learning-rate schedule (cosine to 1 % of `lr` by default).
    pub schedule: LrSchedule,
    /// Stop when the full-batch gradient norm falls below this (0 = never).
    pub min_grad: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            batch_size: 64,
            schedule: LrSchedule::Cosine { final_lr: 1e-5 },
            min_grad: 0.0,
        }
    }
}

/// L-BFGS hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LbfgsParams {
    /// Number of (s, y) pairs kept (10), ≥ 1.
    pub history: usize,
    /// Stop when the gradient norm falls below this (1e-7).
    pub min_grad: f64,
    /// Armijo sufficient-decrease constant (1e-4), in (0, 0.5).
    pub c1: f64,
    /// Step shrink factor of the backtracking line search (0.5), in (0, 1).
    pub backtrack: f64,
    /// Maximum function evaluations per line search (30), ≥ 1.
    pub max_line_search: usize,
}

impl Default for LbfgsParams {
    fn default() -> Self {
        Self {
            history: 10,
            min_grad: 1e-7,
            c1: 1e-4,
            backtrack: 0.5,
            max_line_search: 30,
        }
    }
}

fn pos(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(name, v, "a finite value > 0"))
    }
}

fn nonneg(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(name, v, "a finite value ≥ 0"))
    }
}

impl TrainConfig {
    /// Checks every hyperparameter, naming the first one out of range.
    pub fn validate(&self) -> Result<()> {
        if self.hidden == 0 {
            return Err(invalid("hidden", self.hidden, "at least 1"));
        }
        if !(0.0..=0.5).contains(&self.val_fraction) {
            return Err(invalid(
                "val_fraction",
                self.val_fraction,
                "a fraction in [0, 0.5]",
            ));
        }
        if self.max_epochs == 0 {
            return Err(invalid("max_epochs", self.max_epochs, "at least 1"));
        }
        if self.max_fail == 0 {
            return Err(invalid("max_fail", self.max_fail, "at least 1"));
        }
        if let Some(t) = self.time_limit_s {
            pos("time_limit_s", t)?;
        }
        if self.chunk_size == 0 {
            return Err(invalid("chunk_size", self.chunk_size, "at least 1"));
        }
        if let Some(f) = self.input_pca
            && !(f > 0.0 && f < 1.0)
        {
            return Err(invalid(
                "input_pca",
                f,
                "a fraction of the variance in (0, 1)",
            ));
        }
        if let Some(scales) = &self.error_scales {
            if scales.is_empty() {
                return Err(invalid("error_scales", "[]", "one scale per output"));
            }
            if let Some(s) = scales.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
                return Err(invalid("error_scales", s, "finite scales > 0"));
            }
        }
        match &self.method {
            Method::Lm(p) => {
                pos("mu", p.mu)?;
                if !(p.mu_dec > 0.0 && p.mu_dec < 1.0) {
                    return Err(invalid("mu_dec", p.mu_dec, "a factor in (0, 1)"));
                }
                if !(p.mu_inc > 1.0 && p.mu_inc.is_finite()) {
                    return Err(invalid("mu_inc", p.mu_inc, "a finite factor > 1"));
                }
                pos("mu_max", p.mu_max)?;
                if p.mu > p.mu_max {
                    return Err(invalid("mu", p.mu, "at most mu_max"));
                }
                nonneg("min_grad", p.min_grad)?;
                nonneg("weight_decay", p.weight_decay)?;
                if p.curvature_samples == Some(0) {
                    return Err(invalid("curvature_samples", 0, "at least 1 signal"));
                }
                if let LmSolve::Pcg {
                    tolerance,
                    max_iterations,
                    ..
                } = p.solve
                {
                    if !(tolerance > 0.0 && tolerance < 1.0) {
                        return Err(invalid("solve.tolerance", tolerance, "a value in (0, 1)"));
                    }
                    if max_iterations == 0 {
                        return Err(invalid("solve.max_iterations", 0, "at least 1"));
                    }
                }
            }
            Method::Adam(p) => {
                pos("lr", p.lr)?;
                if !(0.0..1.0).contains(&p.beta1) {
                    return Err(invalid("beta1", p.beta1, "a value in [0, 1)"));
                }
                if !(0.0..1.0).contains(&p.beta2) {
                    return Err(invalid("beta2", p.beta2, "a value in [0, 1)"));
                }
                pos("eps", p.eps)?;
                if p.batch_size == 0 {
                    return Err(invalid("batch_size", p.batch_size, "at least 1"));
                }
                nonneg("min_grad", p.min_grad)?;
                match p.schedule {
                    LrSchedule::Constant => {}
                    LrSchedule::Step { every, factor } => {
                        if every == 0 {
                            return Err(invalid("schedule.every", every, "at least 1"));
                        }
                        if !(factor > 0.0 && factor <= 1.0) {
                            return Err(invalid("schedule.factor", factor, "a factor in (0, 1]"));
                        }
                    }
                    LrSchedule::Cosine { final_lr } => {
                        if !(final_lr >= 0.0 && final_lr <= p.lr) {
                            return Err(invalid(
                                "schedule.final_lr",
                                final_lr,
                                "a rate in [0, lr]",
                            ));
                        }
                    }
                }
            }
            Method::Lbfgs(p) => {
                if p.history == 0 {
                    return Err(invalid("history", p.history, "at least 1"));
                }
                nonneg("min_grad", p.min_grad)?;
                if !(p.c1 > 0.0 && p.c1 < 0.5) {
                    return Err(invalid("c1", p.c1, "a constant in (0, 0.5)"));
                }
                if !(p.backtrack > 0.0 && p.backtrack < 1.0) {
                    return Err(invalid("backtrack", p.backtrack, "a factor in (0, 1)"));
                }
                if p.max_line_search == 0 {
                    return Err(invalid("max_line_search", p.max_line_search, "at least 1"));
                }
            }
        }
        Ok(())
    }
}
