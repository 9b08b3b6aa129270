//! The simulator's speed, measured as `emaprog bench sim` reports it: ns per integration step
//! on one thread (scalar and lane-batched) and simulations per second on all cores.

use crate::{FaultVector, Simulator};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// What one run of [`sim_bench`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct SimBenchReport {
    /// Threads of the current rayon pool (the all-cores batch).
    pub threads: usize,
    /// Integration steps of one simulation.
    pub steps_per_simulation: usize,
    /// Best of five passes over 20 random fault vectors in [0.25, 0.75]^8, one thread.
    pub ns_per_step: f64,
    /// Median single-thread pass, for the spread.
    pub ns_per_step_median: f64,
    /// Best of five passes of the lane-batched path (`run_batch_into`) over 64 random fault
    /// vectors in [0.25, 0.75]^8 on a one-thread pool: ns per simulated step, throughput.
    pub batched_ns_per_step: f64,
    /// Median batched pass, for the spread.
    pub batched_ns_per_step_median: f64,
    /// Simulations per second of the all-cores batch.
    pub sims_per_s: f64,
    /// ms of one simulation on one thread (from the best scalar pass).
    pub ms_per_simulation_one_thread: f64,
}

/// `n` fault vectors uniform in [0.25, 0.75]^8, the same for the same `seed`.
fn random_faults(n: usize, seed: u64) -> Vec<FaultVector> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let values: [f64; 8] = std::array::from_fn(|_| rng.random_range(0.25..0.75));
            FaultVector::new(values).expect("levels drawn inside [0, 1]")
        })
        .collect()
}

/// Five timed passes of `pass` over `simulations` simulations of `steps` steps each, as ns per
/// step, fastest first.
fn passes(simulations: usize, steps: usize, mut pass: impl FnMut()) -> Vec<f64> {
    let mut passes: Vec<f64> = (0..5)
        .map(|_| {
            let start = Instant::now();
            pass();
            start.elapsed().as_secs_f64() * 1e9 / (simulations * steps) as f64
        })
        .collect();
    passes.sort_by(f64::total_cmp);
    passes
}

/// Measures the nominal simulator: one thread scalar, one thread lane-batched, and a batch of
/// `batch` simulations (at least 1) on the current rayon pool.
pub fn sim_bench(batch: usize) -> Result<SimBenchReport, rayon::ThreadPoolBuildError> {
    let sim = Simulator::nominal();
    let steps = sim.n_steps();
    let faults = random_faults(20, 1);
    let mut out = vec![0.0; sim.n_samples()];
    let scalar = passes(faults.len(), steps, || {
        for k in &faults {
            std::hint::black_box(sim.run_into(k, &mut out));
        }
    });

    // The batched path on one thread: a multiple of every plausible lane count, so no lane idles.
    let lane_faults = random_faults(64, 3);
    let mut lane_rows = vec![0.0; lane_faults.len() * sim.n_samples()];
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let batched = passes(lane_faults.len(), steps, || {
        one_thread.install(|| sim.run_batch_into(&lane_faults, &mut lane_rows));
        std::hint::black_box(&lane_rows);
    });

    let many = random_faults(batch.max(1), 2);
    let mut rows = vec![0.0; many.len() * sim.n_samples()];
    let start = Instant::now();
    sim.run_batch_into(&many, &mut rows);
    let sims_per_s = many.len() as f64 / start.elapsed().as_secs_f64();

    Ok(SimBenchReport {
        threads: rayon::current_num_threads(),
        steps_per_simulation: steps,
        ns_per_step: scalar[0],
        ns_per_step_median: scalar[scalar.len() / 2],
        batched_ns_per_step: batched[0],
        batched_ns_per_step_median: batched[batched.len() / 2],
        sims_per_s,
        ms_per_simulation_one_thread: scalar[0] * steps as f64 * 1e-6,
    })
}
