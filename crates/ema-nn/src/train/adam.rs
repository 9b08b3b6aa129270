//! Adam on shuffled mini-batches.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{EpochContext, EpochOutcome, StopReason, Trainer};
use crate::error::Result;
use crate::kernels::{Rows, residual_count, sse_grad};
use crate::train::config::AdamParams;

/// Adam's checkpointed state: the moment estimates and the step count.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// First-moment estimate.
    pub m: Vec<f64>,
    /// Second-moment estimate.
    pub v: Vec<f64>,
    /// Number of updates so far.
    pub t: u64,
}

/// Adam trainer: each epoch visits every training sample once in a fresh order (ChaCha8 keyed by
/// seed and epoch, so resumed runs see the same batches), minimising the batch MSE.
#[derive(Debug)]
pub struct Adam {
    params: AdamParams,
    grad: Vec<f64>,
}

impl Adam {
    /// A trainer with these (already validated) hyperparameters.
    pub fn new(params: AdamParams) -> Self {
        Self {
            params,
            grad: Vec::new(),
        }
    }
}

impl Trainer for Adam {
    type State = AdamState;

    fn name(&self) -> &'static str {
        "adam"
    }

    fn init(&mut self, _ctx: &EpochContext<'_>, params: &[f64]) -> Result<AdamState> {
        Ok(AdamState {
            m: vec![0.0; params.len()],
            v: vec![0.0; params.len()],
            t: 0,
        })
    }

    fn next_epoch(
        &mut self,
        ctx: &EpochContext<'_>,
        params: &mut [f64],
        st: &mut AdamState,
    ) -> Result<EpochOutcome> {
        let hp = &self.params;
        let n = ctx.train.n_samples();
        let k = ctx.shape.n_out as f64;
        self.grad.resize(params.len(), 0.0);
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(ctx.seed);
        rng.set_stream(crate::STREAM_EPOCH_BASE + ctx.epoch as u64);
        order.shuffle(&mut rng);
        let lr = hp.schedule.rate(hp.lr, ctx.epoch, ctx.max_epochs);
        for batch in order.chunks(hp.batch_size) {
            sse_grad(
                ctx.shape,
                params,
                ctx.train,
                Rows::Index(batch),
                ctx.chunk,
                ctx.par,
                &mut self.grad,
            );
            let batch_weight: f64 = batch.iter().map(|&r| ctx.train.weight(r)).sum();
            let scale = 2.0 / (batch_weight * k);
            st.t += 1;
            let b1t = 1.0 - hp.beta1.powi(st.t.min(i32::MAX as u64) as i32);
            let b2t = 1.0 - hp.beta2.powi(st.t.min(i32::MAX as u64) as i32);
            for (((x, g), m), v) in params
                .iter_mut()
                .zip(&self.grad)
                .zip(st.m.iter_mut())
                .zip(st.v.iter_mut())
            {
                let g = g * scale;
                *m = hp.beta1 * *m + (1.0 - hp.beta1) * g;
                *v = hp.beta2 * *v + (1.0 - hp.beta2) * g * g;
                *x -= lr * (*m / b1t) / ((*v / b2t).sqrt() + hp.eps);
            }
        }
        let sse = sse_grad(
            ctx.shape,
            params,
            ctx.train,
            Rows::All,
            ctx.chunk,
            ctx.par,
            &mut self.grad,
        );
        let m = residual_count(ctx.train);
        let gnorm = 2.0 * self.grad.iter().map(|g| g * g).sum::<f64>().sqrt() / m;
        Ok(EpochOutcome {
            stepped: true,
            train_mse: sse / m,
            grad_norm: gnorm,
            mu: None,
            jtj_gflops: None,
            jtj_f32: None,
            curvature_samples: None,
            cg_iterations: None,
            step: Some(lr),
            stop: (gnorm < hp.min_grad).then_some(StopReason::MinGrad),
        })
    }
}
