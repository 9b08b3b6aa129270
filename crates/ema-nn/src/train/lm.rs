//! Levenberg–Marquardt as MATLAB `trainlm` does it.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, MatRef};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{EpochContext, EpochOutcome, StopReason, Trainer};
use crate::error::Result;
use crate::kernels::{JtjStats, JtjWorkspace, mse};
use crate::train::config::LmParams;

/// LM's checkpointed state: only the damping (JᵀJ is rebuilt from the parameters each epoch).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LmState {
    /// Current damping mu.
    pub mu: f64,
}

/// Levenberg–Marquardt trainer. Each epoch builds JᵀJ and Jᵀe at the current weights, then
/// solves `(JᵀJ + mu·I)·δ = −Jᵀe` by Cholesky, accepting the first δ that lowers the training
/// MSE (mu ·= mu_dec) and otherwise raising mu ·= mu_inc and re-solving from the same JᵀJ; a
/// failed factorisation counts as a failed step.
pub struct Lm {
    params: LmParams,
    ws: Option<JtjWorkspace>,
    work: Vec<f64>,
    trial: Vec<f64>,
    stack: Option<MemBuffer>,
    /// Timing of the last JᵀJ build.
    pub last_jtj: Option<JtjStats>,
    /// Number of mu trials (Cholesky solves) in the last epoch.
    pub last_trials: usize,
}

impl std::fmt::Debug for Lm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lm")
            .field("params", &self.params)
            .field("last_jtj", &self.last_jtj)
            .field("last_trials", &self.last_trials)
            .finish_non_exhaustive()
    }
}

impl Lm {
    /// A trainer with these (already validated) hyperparameters.
    pub fn new(params: LmParams) -> Self {
        Self {
            params,
            ws: None,
            work: Vec::new(),
            trial: Vec::new(),
            stack: None,
            last_jtj: None,
            last_trials: 0,
        }
    }
}

impl Trainer for Lm {
    type State = LmState;

    fn name(&self) -> &'static str {
        "lm"
    }

    fn init(&mut self, _ctx: &EpochContext<'_>, _params: &[f64]) -> Result<LmState> {
        Ok(LmState { mu: self.params.mu })
    }

    fn next_epoch(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        state: &mut LmState,
    ) -> Result<EpochOutcome> {
        let s = ctx.shape;
        let p = s.n_params();
        let form = self.params.jtj;
        let chunk = match form {
            crate::kernels::JtjForm::Textbook => (ctx.chunk / s.n_out).max(1),
            _ => ctx.chunk,
        };
        let ws = self
            .ws
            .get_or_insert_with(|| JtjWorkspace::new(s, form, chunk));
        if self.work.len() != p * p {
            self.work = vec![0.0; p * p];
            self.trial = vec![0.0; p];
        }
        let stack = self.stack.get_or_insert_with(|| {
            MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
                p,
                ctx.par,
                Default::default(),
            ))
        });
        let stats = ws.build(form, params, ctx.train, ctx.par);
        self.last_jtj = Some(stats);
        let m = (ctx.train.n_samples() * s.n_out) as f64;
        let perf = stats.sse / m;
        // The penalised objective in MSE units; with weight_decay = 0 it is the MSE exactly.
        let decay = self.params.weight_decay;
        let penalty = |w: &[f64]| decay * w.iter().map(|x| x * x).sum::<f64>() / m;
        let objective = perf + penalty(params);
        let gnorm = 2.0 * ws.grad.iter().map(|g| g * g).sum::<f64>().sqrt() / m;
        let mut out = EpochOutcome {
            stepped: false,
            train_mse: perf,
            grad_norm: gnorm,
            mu: Some(state.mu),
            jtj_gflops: Some(stats.gflops()),
            step: None,
            stop: None,
        };
        self.last_trials = 0;
        if gnorm < self.params.min_grad {
            out.stop = Some(StopReason::MinGrad);
            return Ok(out);
        }
        while state.mu <= self.params.mu_max {
            self.last_trials += 1;
            let mu = state.mu;
            // Lower triangle of JᵀJ + mu·I into the factorisation buffer.
            self.work
                .par_chunks_mut(p)
                .zip(ws.jtj.par_chunks(p))
                .enumerate()
                .for_each(|(c, (w, j))| {
                    w[c..].copy_from_slice(&j[c..]);
                    w[c] += mu + decay;
                });
            let mut a = MatMut::from_column_major_slice_mut(&mut self.work, p, p);
            let factored = llt::factor::cholesky_in_place(
                a.as_mut(),
                Default::default(),
                ctx.par,
                MemStack::new(stack),
                Default::default(),
            );
            if factored.is_err() {
                state.mu *= self.params.mu_inc;
                continue;
            }
            for ((t, g), w) in self.trial.iter_mut().zip(&ws.grad).zip(params.iter()) {
                *t = -(g + decay * w);
            }
            llt::solve::solve_in_place(
                MatRef::from_column_major_slice(&self.work, p, p),
                MatMut::from_column_major_slice_mut(&mut self.trial, p, 1),
                ctx.par,
                MemStack::new(stack),
            );
            for (t, x) in self.trial.iter_mut().zip(params.iter()) {
                *t += x;
            }
            let perf2 = mse(s, &self.trial, ctx.train, ctx.chunk, ctx.par);
            if perf2 + penalty(&self.trial) < objective {
                params.copy_from_slice(&self.trial);
                state.mu = (state.mu * self.params.mu_dec).max(1e-20);
                out.stepped = true;
                out.train_mse = perf2;
                out.mu = Some(state.mu);
                return Ok(out);
            }
            state.mu *= self.params.mu_inc;
        }
        out.mu = Some(state.mu);
        out.stop = Some(StopReason::MuMax);
        Ok(out)
    }
}
