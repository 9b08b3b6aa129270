//! Levenberg–Marquardt as MATLAB `trainlm` does it.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, MatRef};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{EpochContext, EpochOutcome, StopReason, Trainer};
use crate::STREAM_CURVATURE_BASE;
use crate::data::Dataset;
use crate::error::Result;
use crate::gram::GramWorkspace;
use crate::kernels::{JtjForm, JtjStats, JtjWorkspace, Rows, mse, residual_count, sse_grad};
use crate::train::config::{LmParams, LmSolve};
use crate::train::pcg::{CgVectors, GaussNewton, conjugate_gradients};

/// LM's checkpointed state: the damping, and the rounding estimate the adaptive precision rule
/// reads (JᵀJ itself is rebuilt from the parameters each epoch, its subset from the epoch).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LmState {
    /// Current damping mu.
    pub mu: f64,
    /// Estimated f32 rounding error of the last JᵀJ (`None` before the first epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f32_rounding: Option<f64>,
}

/// Safety factor of the adaptive precision rule: f32 JᵀJ only while mu is at least this many
/// times the estimated spectral norm of its rounding error
/// ([`JtjWorkspace::f32_rounding_norm`]), so the rounding moves the damped system's eigenvalues
/// by at most a tenth.
pub const F32_SAFETY: f64 = 10.0;

/// The JᵀJ form an epoch builds: `form` itself, or for [`JtjForm::Adaptive`] the f32 form while
/// `mu ≥ F32_SAFETY · rounding`, the estimated f32 rounding error of the previous epoch's JᵀJ,
/// and all f64 otherwise. Without a previous JᵀJ (the first epoch) it is all f64.
pub fn epoch_form(form: JtjForm, mu: f64, rounding: Option<f64>) -> JtjForm {
    match (form, rounding) {
        (JtjForm::Adaptive, Some(rounding)) if mu >= F32_SAFETY * rounding => {
            JtjForm::StructuredMixed
        }
        (JtjForm::Adaptive, _) => JtjForm::Structured,
        (other, _) => other,
    }
}

/// The training rows whose curvature epoch `epoch` builds: `m` of the `n` rows drawn without
/// replacement from ChaCha8 (`seed`, stream [`STREAM_CURVATURE_BASE`] + epoch), in increasing
/// order. `None` when `m ≥ n`: every row.
pub fn curvature_rows(n: usize, m: usize, seed: u64, epoch: usize) -> Option<Vec<usize>> {
    if m >= n {
        return None;
    }
    let mut rows = rand::seq::index::sample(&mut curvature_rng(seed, epoch), n, m).into_vec();
    rows.sort_unstable();
    Some(rows)
}

/// [`curvature_rows`] of a training set; of a weighted one, `m` draws with replacement, each
/// row drawn with probability in proportion to its weight (in increasing order, a row as often
/// as drawn): what uniform draws among copies of the rows would give, so the curvature of a
/// row weighed 50 does not hang on whether that row happens to be drawn.
pub fn curvature_rows_of(train: &Dataset, m: usize, seed: u64, epoch: usize) -> Option<Vec<usize>> {
    let n = train.n_samples();
    let Some(weights) = train.weights() else {
        return curvature_rows(n, m, seed, epoch);
    };
    if m >= n {
        return None;
    }
    let cumulative: Vec<f64> = weights
        .iter()
        .scan(0.0, |sum, w| {
            *sum += w;
            Some(*sum)
        })
        .collect();
    let total = cumulative[n - 1];
    let mut rng = curvature_rng(seed, epoch);
    let mut rows: Vec<usize> = (0..m)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            cumulative.partition_point(|&c| c <= u).min(n - 1)
        })
        .collect();
    rows.sort_unstable();
    Some(rows)
}

fn curvature_rng(seed: u64, epoch: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(STREAM_CURVATURE_BASE + epoch as u64);
    rng
}

/// Builds the epoch's JᵀJ into `ws`: over every row, or over `subset` (drawn by
/// [`curvature_rows_of`], each row once as drawn) scaled by `n / |subset|` (the rows' total
/// weight for `n`), with the gradient Jᵀe and the SSE always over every row (into `ws.grad` and
/// the stats).
pub(crate) fn build_curvature(
    ws: &mut JtjWorkspace,
    form: JtjForm,
    params: &[f64],
    ctx: &EpochContext<'_>,
    subset: Option<&[usize]>,
) -> JtjStats {
    let Some(rows) = subset else {
        return ws.build(form, params, ctx.train, ctx.par);
    };
    let t0 = Instant::now();
    let mut stats = ws.build_rows(form, params, ctx.train, Rows::Drawn(rows), ctx.par);
    let factor = ctx.train.total_weight() / rows.len() as f64;
    ws.scale_jtj(factor);
    stats.f32_rounding *= factor;
    stats.sse = sse_grad(
        ctx.shape,
        params,
        ctx.train,
        Rows::All,
        ctx.chunk,
        ctx.par,
        &mut ws.grad,
    );
    stats.seconds = t0.elapsed().as_secs_f64();
    stats
}

/// Levenberg–Marquardt trainer. Each epoch builds JᵀJ and Jᵀe at the current weights, then
/// solves `(JᵀJ + mu·I)·δ = −Jᵀe` by Cholesky, accepting the first δ that lowers the training
/// MSE (mu ·= mu_dec) and otherwise raising mu ·= mu_inc and re-solving from the same JᵀJ; a
/// failed factorisation counts as a failed step. With `curvature_samples`, JᵀJ comes from a
/// fresh random subset each epoch (scaled to the full set); everything else uses every signal.
/// A subset of M signals with M·K < P is solved in the dual form ([`GramWorkspace`]): the same
/// step through an MK × MK system.
pub struct Lm {
    params: LmParams,
    primal: Option<JtjWorkspace>,
    dual: Option<GramWorkspace>,
    /// The factorisation buffer (P × P primal, MK × MK dual).
    work: Vec<f64>,
    grad: Vec<f64>,
    rhs: Vec<f64>,
    jb: Vec<f64>,
    back: Vec<f64>,
    trial: Vec<f64>,
    stack: Option<(usize, MemBuffer)>,
    /// Conjugate-gradient solve: the exact Gauss–Newton products and the CG vectors.
    gauss_newton: Option<GaussNewton>,
    cg: CgVectors,
    /// Timing of the last JᵀJ build.
    pub last_jtj: Option<JtjStats>,
    /// Number of mu trials (Cholesky solves) in the last epoch.
    pub last_trials: usize,
    /// The form the last epoch built (the adaptive rule's choice).
    pub last_form: Option<JtjForm>,
    /// Whether the last epoch solved in the dual (Gram) form.
    pub last_dual: bool,
}

impl std::fmt::Debug for Lm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lm")
            .field("params", &self.params)
            .field("last_jtj", &self.last_jtj)
            .field("last_trials", &self.last_trials)
            .field("last_form", &self.last_form)
            .field("last_dual", &self.last_dual)
            .finish_non_exhaustive()
    }
}

impl Lm {
    /// A trainer with these (already validated) hyperparameters.
    pub fn new(params: LmParams) -> Self {
        Self {
            params,
            primal: None,
            dual: None,
            work: Vec::new(),
            grad: Vec::new(),
            rhs: Vec::new(),
            jb: Vec::new(),
            back: Vec::new(),
            trial: Vec::new(),
            stack: None,
            gauss_newton: None,
            cg: CgVectors::default(),
            last_jtj: None,
            last_trials: 0,
            last_form: None,
            last_dual: false,
        }
    }

    /// Builds the epoch's curvature (primal JᵀJ or dual Gram matrix) and the full gradient into
    /// `self.grad`. Returns the build's statistics and the form it used.
    fn build(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &[f64],
        state: &LmState,
        subset: Option<&[usize]>,
    ) -> (JtjStats, JtjForm) {
        let s = ctx.shape;
        self.grad.resize(s.n_params(), 0.0);
        match subset {
            Some(rows) if uses_dual(s, rows.len()) => {
                let t0 = Instant::now();
                let m = rows.len();
                let ws = match &mut self.dual {
                    Some(ws) if ws.dim() == m * s.n_out => ws,
                    slot => slot.insert(GramWorkspace::new(s, m)),
                };
                let flops = ws.build(params, ctx.train, rows, ctx.par);
                let sse = sse_grad(
                    s,
                    params,
                    ctx.train,
                    Rows::All,
                    ctx.chunk,
                    ctx.par,
                    &mut self.grad,
                );
                let stats = JtjStats {
                    sse,
                    flops,
                    seconds: t0.elapsed().as_secs_f64(),
                    // All f64, no JᵀJ to estimate: the adaptive rule keeps its last estimate.
                    f32_rounding: 0.0,
                };
                (stats, JtjForm::Structured)
            }
            _ => {
                let form = epoch_form(self.params.jtj, state.mu, state.f32_rounding);
                let stats = build_curvature(self.primal_workspace(ctx), form, params, ctx, subset);
                let ws = self.primal.as_ref().expect("made just now");
                self.grad.copy_from_slice(&ws.grad);
                (stats, form)
            }
        }
    }

    /// The primal JᵀJ workspace, made on first use.
    fn primal_workspace(&mut self, ctx: &EpochContext<'_>) -> &mut JtjWorkspace {
        let configured = self.params.jtj;
        let chunk = match configured {
            JtjForm::Textbook => (ctx.chunk / ctx.shape.n_out).max(1),
            _ => ctx.chunk,
        };
        self.primal
            .get_or_insert_with(|| JtjWorkspace::new(ctx.shape, configured, chunk))
    }

    /// Factorises the damped system for `mu` (the epoch's JᵀJ or Gram matrix + shift·I) into
    /// `self.work`. `false` when the matrix is not positive definite at this damping.
    fn factorize(&mut self, ctx: &EpochContext<'_>, mu: f64, dual: bool) -> bool {
        let s = ctx.shape;
        let nu = mu + self.params.weight_decay;
        let (dim, source, shift) = if dual {
            let ws = self.dual.as_ref().expect("built this epoch");
            let m = ws.dim() / s.n_out;
            let scale = ctx.train.total_weight() / m as f64;
            (ws.dim(), &ws.gram, nu / scale)
        } else {
            let ws = self.primal.as_ref().expect("built this epoch");
            (s.n_params(), &ws.jtj, nu)
        };
        // Lower triangle of the matrix + shift·I into the factorisation buffer.
        self.work.resize(dim * dim, 0.0);
        self.work
            .par_chunks_mut(dim)
            .zip(source.par_chunks(dim))
            .enumerate()
            .for_each(|(c, (w, j))| {
                w[c..].copy_from_slice(&j[c..]);
                w[c] += shift;
            });
        let stack = scratch(&mut self.stack, ctx, dim);
        let a = MatMut::from_column_major_slice_mut(&mut self.work, dim, dim);
        llt::factor::cholesky_in_place(
            a,
            Default::default(),
            ctx.par,
            MemStack::new(stack),
            Default::default(),
        )
        .is_ok()
    }

    /// The step δ for the right-hand side `self.rhs` from the factor in `self.work` (made at
    /// damping `mu` from the curvature built at `params`), into `self.trial`.
    fn apply_factor(&mut self, ctx: &EpochContext<'_>, params: &[f64], mu: f64, dual: bool) {
        let s = ctx.shape;
        let nu = mu + self.params.weight_decay;
        let dim = if dual {
            // δ = (b − Jᵀu) / ν with (G + (ν/f)·I)·u = J·b.
            self.trial.clone_from(&self.jb);
            self.jb.len()
        } else {
            self.trial.clone_from(&self.rhs);
            s.n_params()
        };
        llt::solve::solve_in_place(
            MatRef::from_column_major_slice(&self.work, dim, dim),
            MatMut::from_column_major_slice_mut(&mut self.trial, dim, 1),
            ctx.par,
            MemStack::new(scratch(&mut self.stack, ctx, dim)),
        );
        if dual {
            let ws = self.dual.as_mut().expect("built");
            self.back.resize(s.n_params(), 0.0);
            ws.vjp(params, &self.trial, &mut self.back, ctx.par);
            self.trial.clear();
            self.trial
                .extend(self.rhs.iter().zip(&self.back).map(|(b, jt)| (b - jt) / nu));
        }
    }

    /// The epoch's right-hand side `self.rhs = −(Jᵀe + λ·w)` from `self.grad`, and for the
    /// dual form `self.jb = J·b` (both independent of mu).
    fn set_rhs(&mut self, ctx: &EpochContext<'_>, params: &[f64], dual: bool) {
        let decay = self.params.weight_decay;
        self.rhs.clear();
        self.rhs
            .extend(self.grad.iter().zip(params).map(|(g, w)| -(g + decay * w)));
        if dual {
            let ws = self.dual.as_mut().expect("built this epoch");
            self.jb.resize(ws.dim(), 0.0);
            ws.jvp(&self.rhs, &mut self.jb, ctx.par);
        }
    }
}

/// Factorisation and solve scratch for a system of size `dim`, kept between epochs.
fn scratch<'a>(
    slot: &'a mut Option<(usize, MemBuffer)>,
    ctx: &EpochContext<'_>,
    dim: usize,
) -> &'a mut MemBuffer {
    if slot.as_ref().is_none_or(|(d, _)| *d != dim) {
        let req = llt::factor::cholesky_in_place_scratch::<f64>(dim, ctx.par, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(dim, 1, ctx.par));
        *slot = Some((dim, MemBuffer::new(req)));
    }
    &mut slot.as_mut().expect("just made").1
}

/// The conjugate-gradient solve's settings ([`LmSolve::Pcg`]).
#[derive(Clone, Copy, Debug)]
struct CgSettings {
    tolerance: f64,
    max_iterations: usize,
}

impl Lm {
    /// One epoch with the conjugate-gradient solve: trainlm's JᵀJ, damping trials and
    /// acceptance, but only the first trial pays for a Cholesky factorisation. Every trial's step
    /// is solved by CG on the exact Gauss–Newton system over every training signal,
    /// preconditioned by that factor: at the factor's own damping (and with JᵀJ from every
    /// signal) CG ends after one product with trainlm's step; at mu·10 the preconditioned
    /// system's eigenvalues lie in [1, 10] and CG needs a few. A solve that misses the tolerance
    /// gets a factorisation of its own, trainlm's cost.
    fn next_epoch_pcg(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        state: &mut LmState,
        cg: CgSettings,
    ) -> EpochOutcome {
        let s = ctx.shape;
        let n = ctx.train.n_samples();
        let form = epoch_form(self.params.jtj, state.mu, state.f32_rounding);
        let subset = self
            .params
            .curvature_samples
            .and_then(|m| curvature_rows_of(ctx.train, m, ctx.seed, ctx.epoch));
        let stats = build_curvature(
            self.primal_workspace(ctx),
            form,
            params,
            ctx,
            subset.as_deref(),
        );
        state.f32_rounding = Some(stats.f32_rounding);
        self.last_jtj = Some(stats);
        self.last_form = Some(form);
        self.last_dual = false;
        self.last_trials = 0;
        self.grad.resize(s.n_params(), 0.0);
        let gn = self
            .gauss_newton
            .get_or_insert_with(|| GaussNewton::new(s, n, ctx.chunk));
        let sse = gn.linearize(params, ctx.train, ctx.par, &mut self.grad);
        let start = Start::new(
            sse,
            residual_count(ctx.train),
            self.params.weight_decay,
            params,
            &self.grad,
        );
        let mut out = start.outcome(state.mu, &stats, form, subset.as_ref().map_or(n, Vec::len));
        out.cg_iterations = Some(0);
        if start.grad_norm < self.params.min_grad {
            out.stop = Some(StopReason::MinGrad);
            return out;
        }
        self.set_rhs(ctx, params, false);
        // The damping the factor in `work` was made at; `None` before the first factorisation.
        let mut factor_mu = None;
        let mut products = 0;
        while state.mu <= self.params.mu_max {
            self.last_trials += 1;
            let mu = state.mu;
            if factor_mu.is_none() {
                if !self.factorize(ctx, mu, false) {
                    state.mu *= self.params.mu_inc;
                    continue;
                }
                factor_mu = Some(mu);
            }
            let mut report = self.solve_cg(ctx, params, mu, cg);
            products += report.iterations;
            if report.relative_residual > cg.tolerance && factor_mu != Some(mu) {
                // A factorisation at this damping makes the solve exact.
                if !self.factorize(ctx, mu, false) {
                    factor_mu = None;
                    state.mu *= self.params.mu_inc;
                    continue;
                }
                factor_mu = Some(mu);
                report = self.solve_cg(ctx, params, mu, cg);
                products += report.iterations;
            }
            out.cg_iterations = Some(products);
            if self.take_step_if_better(ctx, params, state, &start, &mut out) {
                return out;
            }
        }
        out.mu = Some(state.mu);
        out.stop = Some(StopReason::MuMax);
        out
    }

    /// trainlm's acceptance of the step in `self.trial`: kept (and mu ·= mu_dec) if it lowers the
    /// penalised objective of `start`, otherwise mu ·= mu_inc for the next trial.
    fn take_step_if_better(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        state: &mut LmState,
        start: &Start,
        out: &mut EpochOutcome,
    ) -> bool {
        for (t, x) in self.trial.iter_mut().zip(params.iter()) {
            *t += x;
        }
        let perf = mse(ctx.shape, &self.trial, ctx.train, ctx.chunk, ctx.par);
        if perf + start.penalty(&self.trial) < start.objective {
            params.copy_from_slice(&self.trial);
            state.mu = (state.mu * self.params.mu_dec).max(1e-20);
            out.stepped = true;
            out.train_mse = perf;
            out.mu = Some(state.mu);
            return true;
        }
        state.mu *= self.params.mu_inc;
        false
    }

    /// The step for damping `mu` into `self.trial`, by CG from the right-hand side `self.rhs`.
    fn solve_cg(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &[f64],
        mu: f64,
        cg: CgSettings,
    ) -> crate::train::pcg::CgReport {
        let nu = mu + self.params.weight_decay;
        let p = ctx.shape.n_params();
        let Lm {
            gauss_newton,
            work,
            stack,
            cg: vectors,
            rhs,
            trial,
            ..
        } = self;
        let gn = gauss_newton.as_mut().expect("linearised this epoch");
        let apply = |v: &[f64], out: &mut [f64]| {
            gn.apply(params, v, out, ctx.par);
            for (o, v) in out.iter_mut().zip(v) {
                *o += nu * v;
            }
        };
        let precondition = |z: &mut [f64]| {
            llt::solve::solve_in_place(
                MatRef::from_column_major_slice(work, p, p),
                MatMut::from_column_major_slice_mut(z, p, 1),
                ctx.par,
                MemStack::new(scratch(stack, ctx, p)),
            );
        };
        conjugate_gradients(
            apply,
            precondition,
            rhs,
            trial,
            cg.tolerance,
            cg.max_iterations,
            vectors,
        )
    }
}

/// Where an epoch starts: the training MSE, the penalised objective a step must lower (in MSE
/// units; with weight_decay = 0 it is the MSE exactly) and trainlm's gradient norm.
struct Start {
    residuals: f64,
    decay: f64,
    train_mse: f64,
    objective: f64,
    grad_norm: f64,
}

impl Start {
    fn new(sse: f64, residuals: f64, decay: f64, params: &[f64], grad: &[f64]) -> Self {
        let train_mse = sse / residuals;
        let mut start = Self {
            residuals,
            decay,
            train_mse,
            objective: 0.0,
            grad_norm: 2.0 * sq_norm(grad).sqrt() / residuals,
        };
        start.objective = train_mse + start.penalty(params);
        start
    }

    /// The L2 penalty of weights `w` in MSE units.
    fn penalty(&self, w: &[f64]) -> f64 {
        self.decay * sq_norm(w) / self.residuals
    }

    /// The epoch's outcome before any step, with its JᵀJ build (`form`, from `curvature_samples`
    /// signals).
    fn outcome(
        &self,
        mu: f64,
        jtj: &JtjStats,
        form: JtjForm,
        curvature_samples: usize,
    ) -> EpochOutcome {
        EpochOutcome {
            stepped: false,
            train_mse: self.train_mse,
            grad_norm: self.grad_norm,
            mu: Some(mu),
            jtj_gflops: Some(jtj.gflops()),
            jtj_f32: Some(form.is_f32()),
            curvature_samples: Some(curvature_samples),
            cg_iterations: None,
            step: None,
            stop: None,
        }
    }
}

fn sq_norm(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum()
}

/// Whether a subset of `m` signals is solved in the dual form: when its Jacobian has fewer rows
/// (M·K) than the network has parameters.
pub fn uses_dual(shape: crate::network::Shape, m: usize) -> bool {
    m * shape.n_out < shape.n_params()
}

impl Trainer for Lm {
    type State = LmState;

    fn name(&self) -> &'static str {
        "lm"
    }

    fn init(&mut self, _ctx: &EpochContext<'_>, _params: &[f64]) -> Result<LmState> {
        Ok(LmState {
            mu: self.params.mu,
            f32_rounding: None,
        })
    }

    fn next_epoch(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        state: &mut LmState,
    ) -> Result<EpochOutcome> {
        if let LmSolve::Pcg {
            tolerance,
            max_iterations,
        } = self.params.solve
        {
            let cg = CgSettings {
                tolerance,
                max_iterations,
            };
            return Ok(self.next_epoch_pcg(ctx, params, state, cg));
        }
        let s = ctx.shape;
        let n = ctx.train.n_samples();
        let subset = self
            .params
            .curvature_samples
            .and_then(|m| curvature_rows_of(ctx.train, m, ctx.seed, ctx.epoch));
        let dual = subset.as_ref().is_some_and(|rows| uses_dual(s, rows.len()));
        let (stats, form) = self.build(ctx, params, state, subset.as_deref());
        self.last_jtj = Some(stats);
        self.last_form = Some(form);
        self.last_dual = dual;
        if !dual {
            state.f32_rounding = Some(stats.f32_rounding);
        }
        let start = Start::new(
            stats.sse,
            residual_count(ctx.train),
            self.params.weight_decay,
            params,
            &self.grad,
        );
        let mut out = start.outcome(state.mu, &stats, form, subset.as_ref().map_or(n, Vec::len));
        self.last_trials = 0;
        if start.grad_norm < self.params.min_grad {
            out.stop = Some(StopReason::MinGrad);
            return Ok(out);
        }
        self.set_rhs(ctx, params, dual);
        while state.mu <= self.params.mu_max {
            self.last_trials += 1;
            let mu = state.mu;
            if !self.factorize(ctx, mu, dual) {
                state.mu *= self.params.mu_inc;
                continue;
            }
            self.apply_factor(ctx, params, mu, dual);
            if self.take_step_if_better(ctx, params, state, &start, &mut out) {
                return Ok(out);
            }
        }
        out.mu = Some(state.mu);
        out.stop = Some(StopReason::MuMax);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Dataset;
    use crate::kernels::par;
    use crate::network::{Network, Shape};

    fn setup(n: usize, n_in: usize, hidden: usize, n_out: usize) -> (Shape, Dataset, Network) {
        let data = crate::bench::synthetic_dataset(n, n_in, n_out, 5).unwrap();
        let shape = Shape::new(n_in, hidden, n_out).unwrap();
        let net = Network::nguyen_widrow(shape, 3).unwrap();
        (shape, data, net)
    }

    fn ctx<'a>(shape: Shape, data: &'a Dataset, chunk: usize) -> EpochContext<'a> {
        EpochContext {
            shape,
            train: data,
            epoch: 0,
            max_epochs: 1,
            seed: 0,
            par: par(2),
            chunk,
        }
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn a_subset_of_every_row_is_bit_identical_to_plain_lm() {
        let (shape, data, net) = setup(300, 9, 6, 4);
        let ctx = ctx(shape, &data, 64);
        let all: Vec<usize> = (0..data.n_samples()).collect();
        let mut plain = JtjWorkspace::new(shape, JtjForm::Structured, 64);
        let mut subset = JtjWorkspace::new(shape, JtjForm::Structured, 64);
        let a = build_curvature(&mut plain, JtjForm::Structured, net.params(), &ctx, None);
        let b = build_curvature(
            &mut subset,
            JtjForm::Structured,
            net.params(),
            &ctx,
            Some(&all),
        );
        assert_eq!(a.sse.to_bits(), b.sse.to_bits());
        assert_eq!(bits(&plain.jtj), bits(&subset.jtj));
        assert_eq!(bits(&plain.grad), bits(&subset.grad));
    }

    #[test]
    fn a_subsets_curvature_is_its_own_jtj_scaled_to_the_full_set() {
        let (shape, data, net) = setup(400, 9, 6, 4);
        let ctx = ctx(shape, &data, 50);
        let rows = curvature_rows(data.n_samples(), 70, 11, 2).unwrap();
        assert_eq!(rows.len(), 70);
        assert!(rows.windows(2).all(|w| w[0] < w[1]), "distinct and sorted");
        let (ws, error) = subset_curvature_error(&ctx, &net, &data.select(&rows), &rows, 400.0);
        assert!(error <= 1e-10, "JᵀJ relative error {error}");
        // The gradient is the full set's, not the subset's.
        let mut full = vec![0.0; shape.n_params()];
        sse_grad(shape, net.params(), &data, Rows::All, 50, par(1), &mut full);
        for (g, f) in ws.grad.iter().zip(&full) {
            assert!((g - f).abs() <= 1e-10 * f.abs().max(1.0));
        }
    }

    #[test]
    fn subsets_are_seeded_per_epoch() {
        let a = curvature_rows(1000, 100, 7, 3).unwrap();
        assert_eq!(a, curvature_rows(1000, 100, 7, 3).unwrap());
        assert_ne!(a, curvature_rows(1000, 100, 7, 4).unwrap());
        assert_ne!(a, curvature_rows(1000, 100, 8, 3).unwrap());
        assert_eq!(curvature_rows(1000, 1000, 7, 3), None);
        assert_eq!(curvature_rows(1000, 5000, 7, 3), None);
    }

    #[test]
    fn a_weighted_sets_curvature_rows_are_drawn_by_weight_and_count_once() {
        let (shape, data, net) = setup(400, 9, 6, 4);
        assert_eq!(
            curvature_rows_of(&data, 70, 11, 2),
            curvature_rows(400, 70, 11, 2)
        );
        // Rows weighing 1, 2, 3 and 4 in turn: drawn about in proportion.
        let weights: Vec<f64> = (0..400).map(|r| (1 + r % 4) as f64).collect();
        let weighed = data.clone().with_weights(Some(weights)).unwrap();
        let mut drawn = [0usize; 4];
        for epoch in 0..50 {
            let rows = curvature_rows_of(&weighed, 200, 3, epoch).unwrap();
            assert_eq!(rows.len(), 200);
            assert!(rows.windows(2).all(|w| w[0] <= w[1]), "sorted");
            rows.iter().for_each(|r| drawn[r % 4] += 1);
        }
        for (class, &count) in drawn.iter().enumerate() {
            let expected = 10_000.0 * (class + 1) as f64 / 10.0;
            assert!(
                (count as f64 - expected).abs() < 0.05 * expected,
                "{drawn:?}"
            );
        }
        // Each drawn row counts once, the whole scaled to the set's total weight (1,000).
        let ctx = ctx(shape, &weighed, 50);
        let rows = curvature_rows_of(&weighed, 70, 11, 2).unwrap();
        let (_, error) = subset_curvature_error(&ctx, &net, &data.select(&rows), &rows, 1000.0);
        assert!(error <= 1e-10, "JᵀJ relative error {error}");
    }

    /// The curvature `build_curvature` makes of `rows` against the plain structured JᵀJ of
    /// `own` (those rows as a dataset of their own, unweighted) scaled by `total / |rows|`: the
    /// workspace and the largest difference relative to the largest entry.
    fn subset_curvature_error(
        ctx: &EpochContext<'_>,
        net: &Network,
        own: &Dataset,
        rows: &[usize],
        total: f64,
    ) -> (JtjWorkspace, f64) {
        let shape = ctx.shape;
        let mut ws = JtjWorkspace::new(shape, JtjForm::Structured, 50);
        build_curvature(&mut ws, JtjForm::Structured, net.params(), ctx, Some(rows));
        let mut reference = JtjWorkspace::new(shape, JtjForm::Structured, 50);
        reference.build(JtjForm::Structured, net.params(), own, par(1));
        let p = shape.n_params();
        let scale = total / rows.len() as f64;
        let (mut worst, mut largest) = (0.0f64, 0.0f64);
        for c in 0..p {
            for r in c..p {
                let want = scale * reference.jtj[c * p + r];
                worst = worst.max((ws.jtj[c * p + r] - want).abs());
                largest = largest.max(want.abs());
            }
        }
        (ws, worst / largest)
    }

    #[test]
    fn the_dual_step_is_the_primal_step() {
        // 30 signals × 3 outputs = 90 Jacobian rows < P = 8·13 + 3·9 = 131 parameters.
        let (shape, data, net) = setup(200, 12, 8, 3);
        let ctx = ctx(shape, &data, 64);
        let rows = curvature_rows(data.n_samples(), 30, 1, 0).unwrap();
        assert!(uses_dual(shape, rows.len()));
        let state = LmState {
            mu: 1e-2,
            f32_rounding: None,
        };
        let params = LmParams {
            weight_decay: 1e-3,
            curvature_samples: Some(30),
            ..LmParams::default()
        };
        let mut dual = Lm::new(params.clone());
        dual.build(&ctx, net.params(), &state, Some(&rows));
        let b: Vec<f64> = dual
            .grad
            .iter()
            .zip(net.params())
            .map(|(g, w)| -(g + 1e-3 * w))
            .collect();
        dual.set_rhs(&ctx, net.params(), true);
        assert_eq!(bits(&dual.rhs), bits(&b));
        // The same subset through the primal JᵀJ.
        let mut primal = Lm::new(params);
        let mut jtj = JtjWorkspace::new(shape, JtjForm::Structured, 64);
        build_curvature(
            &mut jtj,
            JtjForm::Structured,
            net.params(),
            &ctx,
            Some(&rows),
        );
        primal.primal = Some(jtj);
        primal.rhs = b;
        for mu in [1e-3, 1e-1, 10.0] {
            assert!(dual.factorize(&ctx, mu, true));
            dual.apply_factor(&ctx, net.params(), mu, true);
            assert!(primal.factorize(&ctx, mu, false));
            primal.apply_factor(&ctx, net.params(), mu, false);
            let norm = primal.trial.iter().map(|x| x * x).sum::<f64>().sqrt();
            let diff = dual
                .trial
                .iter()
                .zip(&primal.trial)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            assert!(
                diff <= 1e-8 * norm,
                "mu {mu}: |dual − primal| = {diff}, |step| = {norm}"
            );
        }
    }

    #[test]
    fn adaptive_precision_uses_f32_only_where_mu_swamps_its_rounding() {
        let rounding = 0.05;
        let f32_from = F32_SAFETY * rounding;
        let form = |mu, r| epoch_form(JtjForm::Adaptive, mu, r);
        assert_eq!(form(f32_from, Some(rounding)), JtjForm::StructuredMixed);
        assert_eq!(form(10.0, Some(rounding)), JtjForm::StructuredMixed);
        assert_eq!(form(0.99 * f32_from, Some(rounding)), JtjForm::Structured);
        assert_eq!(form(1e-3, Some(rounding)), JtjForm::Structured);
        // The first epoch has no JᵀJ to judge by: all f64.
        assert_eq!(form(1e6, None), JtjForm::Structured);
        // Fixed forms are not adapted.
        for fixed in [
            JtjForm::Structured,
            JtjForm::StructuredMixed,
            JtjForm::Textbook,
        ] {
            assert_eq!(epoch_form(fixed, 1e-9, Some(rounding)), fixed);
            assert_eq!(epoch_form(fixed, 1e9, Some(rounding)), fixed);
        }
    }
}
