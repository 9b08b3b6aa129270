//! Full-batch L-BFGS with a backtracking (Armijo) line search.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::{EpochContext, EpochOutcome, StopReason, Trainer};
use crate::error::Result;
use crate::kernels::{Rows, residual_count, sse_grad};
use crate::train::config::LbfgsParams;

/// L-BFGS's checkpointed state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LbfgsState {
    /// Recent steps `s = x_{k+1} − x_k`, oldest first.
    pub s: VecDeque<Vec<f64>>,
    /// Recent gradient changes `y = g_{k+1} − g_k`, oldest first.
    pub y: VecDeque<Vec<f64>>,
    /// Training MSE at the current parameters.
    pub f: f64,
    /// Gradient of the training MSE at the current parameters.
    pub g: Vec<f64>,
}

/// L-BFGS trainer: one quasi-Newton iteration (two-loop recursion + line search) per epoch on the
/// training MSE.
#[derive(Debug)]
pub struct Lbfgs {
    params: LbfgsParams,
}

impl Lbfgs {
    /// A trainer with these (already validated) hyperparameters.
    pub fn new(params: LbfgsParams) -> Self {
        Self { params }
    }
}

fn dotp(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// MSE and its gradient over the whole training set.
fn eval(ctx: &EpochContext<'_>, x: &[f64], g: &mut [f64]) -> f64 {
    let sse = sse_grad(ctx.shape, x, ctx.train, Rows::All, ctx.chunk, ctx.par, g);
    let m = residual_count(ctx.train);
    for v in g.iter_mut() {
        *v *= 2.0 / m;
    }
    sse / m
}

impl Trainer for Lbfgs {
    type State = LbfgsState;

    fn name(&self) -> &'static str {
        "lbfgs"
    }

    fn init(&mut self, ctx: &EpochContext<'_>, params: &[f64]) -> Result<LbfgsState> {
        let mut g = vec![0.0; params.len()];
        let f = eval(ctx, params, &mut g);
        Ok(LbfgsState {
            s: VecDeque::new(),
            y: VecDeque::new(),
            f,
            g,
        })
    }

    fn next_epoch(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        st: &mut LbfgsState,
    ) -> Result<EpochOutcome> {
        let hp = &self.params;
        let gnorm = dotp(&st.g, &st.g).sqrt();
        let mut out = EpochOutcome {
            stepped: false,
            train_mse: st.f,
            grad_norm: gnorm,
            mu: None,
            jtj_gflops: None,
            jtj_f32: None,
            curvature_samples: None,
            cg_iterations: None,
            step: None,
            stop: None,
        };
        if gnorm < hp.min_grad {
            out.stop = Some(StopReason::MinGrad);
            return Ok(out);
        }
        let n = params.len();
        let mut trial = vec![0.0; n];
        let mut g2 = vec![0.0; n];
        for attempt in 0..2 {
            // Two-loop recursion: d = −H·g.
            let mut q = st.g.clone();
            let mut alphas = Vec::with_capacity(st.s.len());
            for (s, y) in st.s.iter().zip(&st.y).rev() {
                let rho = 1.0 / dotp(y, s);
                let a = rho * dotp(s, &q);
                for (qi, yi) in q.iter_mut().zip(y) {
                    *qi -= a * yi;
                }
                alphas.push((a, rho));
            }
            let gamma = match (st.s.back(), st.y.back()) {
                (Some(s), Some(y)) => dotp(s, y) / dotp(y, y),
                _ => 1.0 / gnorm.max(1e-300),
            };
            for v in q.iter_mut() {
                *v *= gamma;
            }
            for ((s, y), (a, rho)) in st.s.iter().zip(&st.y).zip(alphas.into_iter().rev()) {
                let b = rho * dotp(y, &q);
                for (qi, si) in q.iter_mut().zip(s) {
                    *qi += (a - b) * si;
                }
            }
            let d: Vec<f64> = q.iter().map(|v| -v).collect();
            let slope = dotp(&st.g, &d);
            if slope >= 0.0 || slope.is_nan() {
                // Not a descent direction: drop the history and fall back to steepest descent.
                st.s.clear();
                st.y.clear();
                if attempt == 0 {
                    continue;
                }
                break;
            }
            let mut step = 1.0;
            for _ in 0..hp.max_line_search {
                for ((t, x), di) in trial.iter_mut().zip(params.iter()).zip(&d) {
                    *t = x + step * di;
                }
                let f2 = eval(ctx, &trial, &mut g2);
                if f2.is_finite() && f2 <= st.f + hp.c1 * step * slope {
                    let s: Vec<f64> = trial
                        .iter()
                        .zip(params.iter())
                        .map(|(a, b)| a - b)
                        .collect();
                    let y: Vec<f64> = g2.iter().zip(&st.g).map(|(a, b)| a - b).collect();
                    let sy = dotp(&s, &y);
                    if sy > 1e-12 * dotp(&s, &s).sqrt() * dotp(&y, &y).sqrt() {
                        if st.s.len() == hp.history {
                            st.s.pop_front();
                            st.y.pop_front();
                        }
                        st.s.push_back(s);
                        st.y.push_back(y);
                    }
                    params.copy_from_slice(&trial);
                    st.f = f2;
                    st.g.copy_from_slice(&g2);
                    out.stepped = true;
                    out.train_mse = f2;
                    out.step = Some(step);
                    return Ok(out);
                }
                step *= hp.backtrack;
            }
            if st.s.is_empty() {
                break;
            }
            // Retry once along steepest descent with the history dropped.
            st.s.clear();
            st.y.clear();
        }
        out.stop = Some(StopReason::LineSearchFailed);
        Ok(out)
    }
}
