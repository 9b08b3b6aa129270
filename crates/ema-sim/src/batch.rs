//! Lane-batched integration: [`LANES`] independent fault vectors advanced together, step by step.
//!
//! Why: one simulation is a serial dependency chain (θ_m → mesh torque → Borello friction → ω_m →
//! θ_m, and the current loop), so a single run is latency-bound and leaves the FP units mostly
//! idle. Running several fault vectors in the same inner loop gives the out-of-order core (and
//! LLVM's SLP vectoriser) independent chains to overlap.
//!
//! Bit-identity with `Simulator::integrate_with` (the scalar path): both run the step's stages
//! from `stage` (branch-free, written once) on the same operands in the same order, with the
//! scalar path's own `Plant::new` and `RotorAngle`.

use crate::command::Sampling;
use crate::fault::FaultVector;
use crate::model::{Demand, Plant, RotorAngle, Sector, Simulator};
use crate::params::Params;
use crate::stage;
use std::array::from_fn;

/// Fault vectors per inner loop. Measured on the baseline x86-64 target (SSE2, AMD EPYC Zen 4),
/// one thread: 2 lanes ≈ 16 ns/step, 4 ≈ 11, 6 ≈ 11.6, 8 ≈ 12.7, 16 ≈ 12.2 (scalar ≈ 21). With
/// 4, LLVM unrolls each stage and packs the lanes pairwise into SSE2 registers; more lanes spill
/// the state to the stack and leave the loops rolled.
pub(crate) const LANES: usize = 4;

type Lanes = [f64; LANES];

/// Simulates `ks` (1 ..= LANES fault vectors) into `out`, row-major (`ks.len()` × n_samples), and
/// returns θ_U at the end for every lane. A short chunk is padded with copies of its last vector,
/// whose results are dropped: the padding costs lanes, not correctness.
///
/// # Panics
/// If `ks` is empty or longer than [`LANES`], or `out` has the wrong length.
pub(crate) fn run_chunk(sim: &Simulator, ks: &[FaultVector], out: &mut [f64]) -> Lanes {
    assert!(
        (1..=LANES).contains(&ks.len()),
        "a chunk holds 1..={LANES} fault vectors"
    );
    assert_eq!(out.len(), ks.len() * sim.n_samples(), "output buffer size");
    if !matches!(sim.sampling(), Sampling::Point | Sampling::Window) {
        // Not lane-batched (window RMS, the Hall samplings): the scalar path, run by run.
        let n = sim.n_samples();
        return from_fn(|l| match ks.get(l) {
            Some(k) => sim.run_into(k, &mut out[l * n..(l + 1) * n]),
            None => 0.0,
        });
    }
    let lane_k: [FaultVector; LANES] = from_fn(|l| ks[l.min(ks.len() - 1)]);
    // The options that are the same for every lane become compile-time constants, so that the
    // hot loop carries no uniform branches.
    match (sim.demand(), sim.params().d_on_user_speed) {
        (Demand::Constant(c), false) => integrate::<false, _>(sim, &lane_k, out, |_| *c),
        (Demand::Constant(c), true) => integrate::<true, _>(sim, &lane_k, out, |_| *c),
        (Demand::Table(table), false) => integrate::<false, _>(sim, &lane_k, out, |s| table[s]),
        (Demand::Table(table), true) => integrate::<true, _>(sim, &lane_k, out, |s| table[s]),
    }
}

/// The per-lane constants of [`Plant`], laid out lane-major for the inner loop.
struct LanePlants {
    t_s: Lanes,
    t_d: Lanes,
    half_gap: Lanes,
    kp: Lanes,
    phi: Lanes,
    eccentric: [bool; LANES],
    sectors: [[Sector; 6]; LANES],
}

impl LanePlants {
    fn new(p: &Params, ks: &[FaultVector; LANES]) -> Self {
        let plants: [Plant; LANES] = from_fn(|l| Plant::new(p, &ks[l]));
        Self {
            t_s: from_fn(|l| plants[l].t_s),
            t_d: from_fn(|l| plants[l].t_d),
            half_gap: from_fn(|l| plants[l].half_gap),
            kp: from_fn(|l| plants[l].kp),
            phi: from_fn(|l| plants[l].phi),
            eccentric: from_fn(|l| plants[l].eccentric),
            sectors: from_fn(|l| plants[l].sectors),
        }
    }
}

/// The scalar `integrate_with`, lane by lane; see the module comment for the identity argument.
#[inline(always)]
fn integrate<const USER_SPEED: bool, D: Fn(usize) -> f64>(
    sim: &Simulator,
    ks: &[FaultVector; LANES],
    out: &mut [f64],
    demand: D,
) -> Lanes {
    let p = sim.params();
    let plant = LanePlants::new(p, ks);
    let n_samples = sim.n_samples();
    let used = out.len() / n_samples;
    let dt = p.dt;
    let inv_n = 1.0 / p.gear_ratio;
    let steps_per_sample = p.steps_per_sample();
    let window = sim.sampling() == Sampling::Window;
    let inv_window = 1.0 / steps_per_sample as f64;

    let mut i: Lanes = [0.0; LANES];
    let mut x_i: Lanes = [0.0; LANES];
    let mut x_p: Lanes = [0.0; LANES];
    let mut theta_m: Lanes = [0.0; LANES];
    let mut omega_m: Lanes = [0.0; LANES];
    let mut theta_u: Lanes = [0.0; LANES];
    let mut omega_u: Lanes = [0.0; LANES];
    // The start is at(−φ) exactly as in the scalar code (0 − φ would turn φ = 0 into +0, not −0).
    // The rotated sin/cos of θ_m − φ, split into two arrays so that lanes sit side by side.
    let split = |r: [RotorAngle; LANES]| -> (Lanes, Lanes) {
        (from_fn(|l| r[l].sin), from_fn(|l| r[l].cos))
    };
    let (mut rot_sin, mut rot_cos) = split(from_fn(|l| RotorAngle::at(-plant.phi[l])));

    let mut step = 0usize;
    for sample in 0..n_samples {
        let mut window_sum: Lanes = [0.0; LANES];
        for _ in 0..steps_per_sample {
            let command = demand(step);
            // The step runs in stages, each a short loop over all lanes: the independent
            // chains of the lanes then sit next to each other in the instruction stream, where
            // the out-of-order window can overlap them (one long per-lane body would not fit).
            // Stage order does not matter for identity: a lane's values are the same whichever
            // lane is computed first, and each stage reads only the states of the step's start.
            let mut v: Lanes = [0.0; LANES];
            for l in 0..LANES {
                let speed = if USER_SPEED {
                    omega_u[l]
                } else {
                    omega_m[l] * inv_n
                };
                let e = command - theta_u[l];
                let drive = stage::controller(p, plant.kp[l], e, speed, i[l], x_p[l], x_i[l]);
                (v[l], x_p[l], x_i[l]) = (drive.v, drive.x_p, drive.x_i);
            }

            let mut di: Lanes = [0.0; LANES];
            let mut t_m: Lanes = [0.0; LANES];
            for l in 0..LANES {
                // The sector lookup is a per-lane gather.
                let s = &plant.sectors[l][stage::sector_index(p, theta_m[l])];
                (di[l], t_m[l]) = stage::conducting_pair(
                    s,
                    plant.eccentric[l],
                    RotorAngle {
                        sin: rot_sin[l],
                        cos: rot_cos[l],
                    },
                    v[l],
                    i[l],
                    omega_m[l],
                );
            }

            let mut t_c: Lanes = [0.0; LANES];
            for l in 0..LANES {
                // (LLVM compiles this stage to short per-lane branches; they predict well,
                // contact changes slowly.)
                let delta = theta_m[l] * inv_n - theta_u[l];
                let relative_speed = omega_m[l] * inv_n - omega_u[l];
                t_c[l] = stage::mesh_torque(p, plant.half_gap[l], delta, relative_speed);
            }

            for l in 0..LANES {
                let t_act = t_m[l] - p.c_m * omega_m[l] - t_c[l] * inv_n;
                let omega_m_new =
                    stage::motor_speed(p, omega_m[l], t_act, plant.t_s[l], plant.t_d[l]);
                let omega_u_new = stage::user_speed(p, omega_u[l], t_c[l]);

                omega_m[l] = omega_m_new;
                let dtheta = omega_m_new * dt;
                theta_m[l] += dtheta;
                // Advanced whatever the lane: a non-eccentric lane never reads its rotor.
                let mut rotor = RotorAngle {
                    sin: rot_sin[l],
                    cos: rot_cos[l],
                };
                rotor.advance(dtheta);
                (rot_sin[l], rot_cos[l]) = (rotor.sin, rotor.cos);
                omega_u[l] = omega_u_new;
                theta_u[l] += omega_u_new * dt;
                i[l] += di[l] * dt;
                window_sum[l] += i[l];
            }
            step += 1;
        }
        for l in 0..used {
            out[l * n_samples + sample] = if window {
                window_sum[l] * inv_window
            } else {
                i[l]
            };
        }
        // Re-anchor the rotated sin/cos on the exact angle, as the scalar path does every sample.
        (rot_sin, rot_cos) = split(from_fn(|l| RotorAngle::at(theta_m[l] - plant.phi[l])));
    }
    theta_u
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Command, FaultVector, Params, Sampling, Signal};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random vectors in [0, 1]^8, with exact 0 / 1 corners and k6 = 0 mixed in, so that one
    /// chunk holds eccentric and non-eccentric lanes, clamped and unclamped, stuck and moving.
    fn faults(n: usize, seed: u64) -> Vec<FaultVector> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ks = vec![
            FaultVector::NOMINAL,
            FaultVector::new([0.0; 8]).unwrap(),
            FaultVector::new([1.0; 8]).unwrap(),
            FaultVector::new([1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0]).unwrap(),
            FaultVector::new([0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]).unwrap(),
        ];
        while ks.len() < n {
            let values: [f64; 8] = from_fn(|j| match rng.random_range(0..8) {
                0 => 0.0,
                1 => 1.0,
                _ if j == 5 && rng.random_bool(0.3) => 0.0,
                _ => rng.random::<f64>(),
            });
            ks.push(FaultVector::new(values).unwrap());
        }
        ks.truncate(n);
        ks
    }

    fn simulators() -> Vec<Simulator> {
        let user_speed = Params {
            d_on_user_speed: true,
            ..Params::default()
        };
        let series = Command::series(vec![0.0, 0.1, 0.3], vec![0.0, 0.08, -0.03]).unwrap();
        let mut sims = Vec::new();
        for sampling in [Sampling::Point, Sampling::Window] {
            for command in [Command::step(), Command::sine()] {
                for params in [Params::default(), user_speed.clone()] {
                    sims.push(Simulator::new(params, command.clone(), sampling).unwrap());
                }
            }
        }
        sims.push(Simulator::new(Params::default(), series, Sampling::Window).unwrap());
        sims
    }

    fn bits(values: &[f64]) -> Vec<u64> {
        values.iter().map(|v| v.to_bits()).collect()
    }

    /// The lane kernel against the scalar `run_into`, bit for bit, for every chunk length.
    #[test]
    fn lanes_are_bit_identical_to_the_scalar_path() {
        let ks = faults(12 * LANES + 5, 11);
        for sim in simulators() {
            let n = sim.n_samples();
            let scalar: Vec<(Vec<f64>, f64)> = ks
                .iter()
                .map(|k| {
                    let mut row = vec![0.0; n];
                    let theta = sim.run_into(k, &mut row);
                    (row, theta)
                })
                .collect();
            // Chunks of every length 1..=LANES, so padding is exercised at each position.
            let mut start = 0;
            let mut len = 1;
            while start < ks.len() {
                let chunk = &ks[start..(start + len).min(ks.len())];
                let mut out = vec![0.0; chunk.len() * n];
                let theta = run_chunk(&sim, chunk, &mut out);
                for (lane, row) in out.chunks(n).enumerate() {
                    let (want, want_theta) = &scalar[start + lane];
                    assert_eq!(
                        bits(row),
                        bits(want),
                        "{} {} user_speed={} k=[{}]",
                        sim.command(),
                        sim.sampling(),
                        sim.params().d_on_user_speed,
                        chunk[lane]
                    );
                    assert_eq!(theta[lane].to_bits(), want_theta.to_bits());
                }
                start += chunk.len();
                len = len % LANES + 1;
            }
        }
    }

    /// The public batch entry points, on 1 and 2 threads, against `run` one by one; the batch
    /// length is not a multiple of LANES.
    #[test]
    fn batch_api_is_bit_identical_whatever_the_thread_count() {
        let ks = faults(5 * LANES + 3, 12);
        for sim in simulators() {
            let n = sim.n_samples();
            let scalar: Vec<Signal> = ks.iter().map(|k| sim.run(k)).collect();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let mut rows = vec![0.0; ks.len() * n];
                pool.install(|| sim.run_batch_into(&ks, &mut rows));
                let signals = pool.install(|| sim.run_batch(&ks));
                assert_eq!(signals.len(), ks.len());
                for ((row, signal), want) in rows.chunks(n).zip(&signals).zip(&scalar) {
                    assert_eq!(bits(row), bits(&want.current));
                    assert_eq!(bits(&signal.current), bits(&want.current));
                    assert_eq!(signal.theta_u_final.to_bits(), want.theta_u_final.to_bits());
                }
            }
        }
    }

    #[test]
    fn empty_batch_is_empty() {
        let sim = Simulator::nominal();
        assert!(sim.run_batch(&[]).is_empty());
        sim.run_batch_into(&[], &mut []);
    }
}
