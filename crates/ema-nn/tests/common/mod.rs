//! Shared helpers for the integration tests.
#![allow(dead_code)]

use std::ops::ControlFlow;

use ema_nn::{Dataset, ModelMeta, RunOptions, TrainConfig, TrainOutput, train};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Smooth synthetic regression: a 2-D latent `u ∈ [-1, 1]²` drawn into `n_in` signal samples
/// `x_i = sin(a_i·u + φ_i)`, and 5 nonlinear targets of `u`.
pub fn latent_dataset(n: usize, n_in: usize, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let freq: Vec<(f64, f64, f64)> = (0..n_in)
        .map(|i| {
            let t = i as f64 / n_in as f64;
            (1.2 * (3.0 * t).cos(), 1.2 * (5.0 * t).sin(), 0.3 * t)
        })
        .collect();
    let mut x = Vec::with_capacity(n * n_in);
    let mut t = Vec::with_capacity(n * 5);
    for _ in 0..n {
        let u1: f64 = rng.random_range(-1.0..1.0);
        let u2: f64 = rng.random_range(-1.0..1.0);
        for &(a, b, p) in &freq {
            x.push((a * u1 + b * u2 + p).sin());
        }
        t.extend([
            u1 * u1,
            u1 * u2,
            (2.0 * u1).cos(),
            u2 * u2 - 0.5 * u1,
            u1.exp() * u2,
        ]);
    }
    Dataset::new(x, t, n_in, 5).unwrap()
}

/// Uniform random dataset with smooth targets of random projections.
pub fn random_dataset(n: usize, n_in: usize, n_out: usize, seed: u64) -> Dataset {
    ema_nn::bench::synthetic_dataset(n, n_in, n_out, seed).unwrap()
}

/// The bits of a trained network's weights, for bit-for-bit comparisons of runs.
pub fn weight_bits(o: &TrainOutput) -> Vec<u64> {
    o.model
        .network
        .params()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// `train` without a log, checkpoints or an observer.
pub fn train_quietly(config: &TrainConfig, data: &Dataset) -> TrainOutput {
    train(
        config,
        data,
        ModelMeta::default(),
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap()
}
