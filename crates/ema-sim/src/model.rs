//! The monitoring model's fixed-step integrator (ema-model.md, section 2) and its batch driver.

use crate::batch;
use crate::channel::{Channel, ChannelState, Readout};
use crate::command::{Command, CommandError, Sampling};
use crate::fault::FaultVector;
use crate::params::{ParamError, Params};
use crate::stage;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Conducting phase pair (p, n) for each of the six commutation sectors, A = 0, B = 1, C = 2.
pub(crate) const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1)];

/// Mechanical angle offsets of the three phases for the eccentricity modulation, rad.
const PHASE_OFFSETS: [f64; 3] = [0.0, 2.0 * PI / 3.0, 4.0 * PI / 3.0];

/// Why a simulator could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A model parameter out of range.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// A malformed command.
    #[error(transparent)]
    Command(#[from] CommandError),
}

/// The output of one simulation.
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    /// The equivalent pair current at the output samples, A (100 values by default).
    pub current: Vec<f64>,
    /// The user-shaft angle at the end of the horizon, rad.
    pub theta_u_final: f64,
}

/// Every state of every integration step, for plots and re-simulation checks.
/// Entry s holds the values after step s, i.e. at t = (s + 1) · dt.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FineTrace {
    /// Time, s.
    pub t: Vec<f64>,
    /// Equivalent pair current `i`, A.
    pub current: Vec<f64>,
    /// Current reference of the position loop, A.
    pub i_ref: Vec<f64>,
    /// Applied voltage, V.
    pub voltage: Vec<f64>,
    /// Motor angle, rad.
    pub theta_m: Vec<f64>,
    /// Motor speed, rad/s.
    pub omega_m: Vec<f64>,
    /// User-shaft angle, rad.
    pub theta_u: Vec<f64>,
    /// User-shaft speed, rad/s.
    pub omega_u: Vec<f64>,
}

/// The values of one step offered to an observer.
#[derive(Clone, Copy)]
struct StepRecord {
    i: f64,
    i_ref: f64,
    v: f64,
    theta_m: f64,
    omega_m: f64,
    theta_u: f64,
    omega_u: f64,
}

/// Sees every step; the no-op observer compiles away, so the plain run pays nothing for it.
trait Observer {
    fn record(&mut self, step: StepRecord);
}

struct NoObserver;

impl Observer for NoObserver {
    #[inline(always)]
    fn record(&mut self, _: StepRecord) {}
}

/// Two observers of the same run, the first one first.
struct Both<'o, A, B>(&'o mut A, B);

impl<A: Observer, B: Observer> Observer for Both<'_, A, B> {
    #[inline(always)]
    fn record(&mut self, r: StepRecord) {
        self.0.record(r);
        self.1.record(r);
    }
}

impl Observer for Readout<'_> {
    #[inline(always)]
    fn record(&mut self, r: StepRecord) {
        self.take(&ChannelState {
            i: r.i,
            theta_m: r.theta_m,
            omega_m: r.omega_m,
            theta_u: r.theta_u,
        });
    }
}

impl Observer for FineTrace {
    fn record(&mut self, r: StepRecord) {
        self.current.push(r.i);
        self.i_ref.push(r.i_ref);
        self.voltage.push(r.v);
        self.theta_m.push(r.theta_m);
        self.omega_m.push(r.omega_m);
        self.theta_u.push(r.theta_u);
        self.omega_u.push(r.omega_u);
    }
}

/// Electrical constants of one commutation sector for a given fault vector.
/// K_pair(θ_m) = k0 + kc·cos(θ_m − φ) + ks·sin(θ_m − φ).
#[derive(Clone, Copy, Default)]
pub(crate) struct Sector {
    pub(crate) r: f64,
    pub(crate) inv_l: f64,
    pub(crate) k0: f64,
    pub(crate) kc: f64,
    pub(crate) ks: f64,
}

/// Everything the inner loop needs that depends on k, computed once per run (section 3).
pub(crate) struct Plant {
    pub(crate) t_s: f64,
    pub(crate) t_d: f64,
    pub(crate) half_gap: f64,
    pub(crate) kp: f64,
    pub(crate) phi: f64,
    pub(crate) eccentric: bool,
    pub(crate) sectors: [Sector; 6],
}

impl Plant {
    pub(crate) fn new(p: &Params, k: &FaultVector) -> Self {
        let k = k.values();
        let friction = 1.0 + p.friction_gain * k[0];
        let sigma = [p.short_max * k[2], p.short_max * k[3], p.short_max * k[4]];
        let zeta = p.eccentricity_max * k[5];
        let mut sectors = [Sector::default(); 6];
        for (sector, &(a, b)) in sectors.iter_mut().zip(&PAIRS) {
            let (ca, cb) = (p.k_ph * (1.0 - sigma[a]), p.k_ph * (1.0 - sigma[b]));
            let l_pair = p.l_ph * ((1.0 - sigma[a]).powi(2) + (1.0 - sigma[b]).powi(2));
            // cos(u − α) = cos u · cos α + sin u · sin α, so the two phases fold into one pair.
            *sector = Sector {
                r: p.r_ph * (1.0 - sigma[a]) + p.r_ph * (1.0 - sigma[b]),
                inv_l: 1.0 / l_pair,
                k0: ca + cb,
                kc: zeta * (ca * PHASE_OFFSETS[a].cos() + cb * PHASE_OFFSETS[b].cos()),
                ks: zeta * (ca * PHASE_OFFSETS[a].sin() + cb * PHASE_OFFSETS[b].sin()),
            };
        }
        Self {
            t_s: p.t_s0 * friction,
            t_d: p.t_d0 * friction,
            half_gap: 0.5 * p.backlash_max * k[1],
            kp: p.kp0 * (1.0 + p.gain_drift * (2.0 * k[7] - 1.0)),
            phi: 2.0 * PI * (k[6] - 0.5),
            eccentric: zeta != 0.0,
            sectors,
        }
    }
}

/// Where the demand comes from: a constant (step) or a table precomputed at every step.
#[derive(Debug, Clone)]
pub(crate) enum Demand {
    Constant(f64),
    Table(Vec<f64>),
}

/// A configured monitoring model: parameters, command and sampling, ready to run any fault vector.
#[derive(Debug, Clone)]
pub struct Simulator {
    params: Params,
    command: Command,
    sampling: Sampling,
    demand: Demand,
}

impl Simulator {
    /// Validates the parameters and the command and tabulates the demand.
    pub fn new(params: Params, command: Command, sampling: Sampling) -> Result<Self, SimError> {
        params.validate()?;
        command.validate()?;
        let demand = match command {
            Command::Step { amplitude } => Demand::Constant(amplitude),
            _ => {
                let steps = params.n_samples() * params.steps_per_sample();
                Demand::Table(
                    (0..steps)
                        .map(|s| command.at(s as f64 * params.dt))
                        .collect(),
                )
            }
        };
        Ok(Self {
            params,
            command,
            sampling,
            demand,
        })
    }

    /// The specification's defaults: step command, point sampling.
    pub fn nominal() -> Self {
        Self::new(Params::default(), Command::step(), Sampling::Point)
            .expect("the default parameters are valid")
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The command.
    pub fn command(&self) -> &Command {
        &self.command
    }

    /// The tabulated demand, shared with the lane-batched integrator.
    pub(crate) fn demand(&self) -> &Demand {
        &self.demand
    }

    /// The resampling mode.
    pub fn sampling(&self) -> Sampling {
        self.sampling
    }

    /// Number of output samples per channel and run: one per `dt_sample` window, one per
    /// commutation interval, or both, as the sampling says.
    pub fn n_samples(&self) -> usize {
        self.sampling.samples_per_channel(self.params.n_samples())
    }

    /// Number of integration steps per run.
    pub fn n_steps(&self) -> usize {
        self.params.n_samples() * self.params.steps_per_sample()
    }

    /// The times of the per-window samples t_n = n · dt_sample, n = 1..=horizon / dt_sample, s
    /// (none for [`Sampling::Hall`], whose samples follow the rotor, not the clock).
    pub fn sample_times(&self) -> Vec<f64> {
        if !self.sampling.has_time_samples() {
            return Vec::new();
        }
        (1..=self.params.n_samples())
            .map(|n| n as f64 * self.params.dt_sample)
            .collect()
    }

    /// Simulates one fault vector.
    pub fn run(&self, k: &FaultVector) -> Signal {
        let mut current = vec![0.0; self.n_samples()];
        let theta_u_final = self.run_into(k, &mut current);
        Signal {
            current,
            theta_u_final,
        }
    }

    /// Simulates one fault vector and keeps every step.
    pub fn run_fine(&self, k: &FaultVector) -> (Signal, FineTrace) {
        let steps = self.n_steps();
        let mut trace = FineTrace {
            t: (1..=steps).map(|s| s as f64 * self.params.dt).collect(),
            ..FineTrace::default()
        };
        let mut current = vec![0.0; self.n_samples()];
        let theta_u_final = self.integrate_i(k, &mut current, &mut trace);
        (
            Signal {
                current,
                theta_u_final,
            },
            trace,
        )
    }

    /// Simulates one fault vector into `out` (length [`Self::n_samples`]); returns θ_U at the end.
    ///
    /// # Panics
    /// If `out` has the wrong length (a programming error, not user input).
    pub fn run_into(&self, k: &FaultVector, out: &mut [f64]) -> f64 {
        self.integrate_i(k, out, &mut NoObserver)
    }

    /// The `i` channel into `out`: straight from the integrator for the per-window samplings,
    /// through the channel readout (which follows the sectors) for the Hall ones.
    fn integrate_i<O: Observer>(&self, k: &FaultVector, out: &mut [f64], observer: &mut O) -> f64 {
        if self.sampling.hall_intervals() == 0 {
            return self.integrate(k, out, observer);
        }
        let mut windows = vec![0.0; self.params.n_samples()];
        let mut both = Both(
            observer,
            Readout::new(&self.params, &[Channel::I], self.sampling, out),
        );
        self.integrate(k, &mut windows, &mut both)
    }

    /// Simulates one fault vector and samples `channels` (§2.7) into `out`, channel-major
    /// (`channels.len()` × n_samples, each channel's samples in time order); returns θ_U at
    /// the end. The `i` channel is bit-identical to [`Self::run_into`].
    ///
    /// # Panics
    /// If `out` has the wrong length (a programming error, not user input).
    pub fn run_channels_into(&self, k: &FaultVector, channels: &[Channel], out: &mut [f64]) -> f64 {
        let mut windows = vec![0.0; self.params.n_samples()];
        let mut readout = Readout::new(&self.params, channels, self.sampling, out);
        self.integrate(k, &mut windows, &mut readout)
    }

    /// [`Self::run_channels_into`] for many fault vectors on all cores, row-major: row r holds
    /// fault vector r's channels one after another. Identical whatever the thread count.
    ///
    /// # Panics
    /// If `out.len() != ks.len() * channels.len() * n_samples` (a programming error).
    pub fn run_channels_batch_into(
        &self,
        ks: &[FaultVector],
        channels: &[Channel],
        out: &mut [f64],
    ) {
        if channels == [Channel::I] && self.sampling.hall_intervals() == 0 {
            // The lane-batched integrator gives the same bits, twice as fast.
            return self.run_batch_into(ks, out);
        }
        let row = channels.len() * self.n_samples();
        assert_eq!(out.len(), ks.len() * row, "output buffer size");
        if row == 0 {
            return;
        }
        out.par_chunks_mut(row).zip(ks).for_each(|(out, k)| {
            self.run_channels_into(k, channels, out);
        });
    }

    /// Simulates many fault vectors on all cores of the current rayon pool. The result is in
    /// input order and identical whatever the thread count (each run is independent).
    ///
    /// The runs go a few at a time (`batch::LANES`) through the lane-interleaved integrator,
    /// whose results are bit-identical to [`Self::run`] for every fault vector.
    pub fn run_batch(&self, ks: &[FaultVector]) -> Vec<Signal> {
        let n = self.n_samples();
        let chunks: Vec<Vec<Signal>> = ks
            .par_chunks(batch::LANES)
            .map(|chunk| {
                let mut rows = vec![0.0; chunk.len() * n];
                let theta_u = batch::run_chunk(self, chunk, &mut rows);
                rows.chunks(n)
                    .zip(theta_u)
                    .map(|(row, theta_u_final)| Signal {
                        current: row.to_vec(),
                        theta_u_final,
                    })
                    .collect()
            })
            .collect();
        chunks.into_iter().flatten().collect()
    }

    /// Like [`Self::run_batch`], writing row-major into `out` (ks.len() × n_samples).
    ///
    /// # Panics
    /// If `out.len() != ks.len() * n_samples` (a programming error).
    pub fn run_batch_into(&self, ks: &[FaultVector], out: &mut [f64]) {
        let n = self.n_samples();
        assert_eq!(out.len(), ks.len() * n, "output buffer size");
        if n == 0 {
            return;
        }
        out.par_chunks_mut(n * batch::LANES)
            .zip(ks.par_chunks(batch::LANES))
            .for_each(|(rows, chunk)| {
                batch::run_chunk(self, chunk, rows);
            });
    }

    /// Integrates one run; `out` (horizon / dt_sample long) takes the per-window samples of `i`.
    fn integrate<O: Observer>(&self, k: &FaultVector, out: &mut [f64], observer: &mut O) -> f64 {
        assert_eq!(out.len(), self.params.n_samples(), "output buffer size");
        match &self.demand {
            Demand::Constant(c) => self.integrate_with(k, out, observer, |_| *c),
            Demand::Table(table) => self.integrate_with(k, out, observer, |s| table[s]),
        }
    }

    /// Semi-implicit Euler in the order of section 2.6, one call per stage of [`stage`] (the
    /// batched stepper's own). The two eccentricity cosines fold into one sin/cos pair per step.
    #[inline(always)]
    fn integrate_with<O: Observer, D: Fn(usize) -> f64>(
        &self,
        k: &FaultVector,
        out: &mut [f64],
        observer: &mut O,
        demand: D,
    ) -> f64 {
        let p = &self.params;
        let plant = Plant::new(p, k);
        let dt = p.dt;
        let inv_n = 1.0 / p.gear_ratio;
        let steps_per_sample = p.steps_per_sample();
        let window = matches!(self.sampling, Sampling::Window | Sampling::WindowHall);
        let rms = self.sampling == Sampling::WindowRms;
        let inv_window = 1.0 / steps_per_sample as f64;

        let (mut i, mut x_i, mut x_p) = (0.0f64, 0.0f64, 0.0f64);
        let (mut theta_m, mut omega_m) = (0.0f64, 0.0f64);
        let (mut theta_u, mut omega_u) = (0.0f64, 0.0f64);

        let mut rotor = RotorAngle::at(-plant.phi);
        let mut step = 0usize;
        for sample in out.iter_mut() {
            let (mut window_sum, mut window_squares) = (0.0, 0.0);
            for _ in 0..steps_per_sample {
                let speed = if p.d_on_user_speed {
                    omega_u
                } else {
                    omega_m * inv_n
                };
                let drive =
                    stage::controller(p, plant.kp, demand(step) - theta_u, speed, i, x_p, x_i);
                (x_p, x_i) = (drive.x_p, drive.x_i);
                let sector = &plant.sectors[stage::sector_index(p, theta_m)];
                let (di, t_m) =
                    stage::conducting_pair(sector, plant.eccentric, rotor, drive.v, i, omega_m);
                let t_c = stage::mesh_torque(
                    p,
                    plant.half_gap,
                    theta_m * inv_n - theta_u,
                    omega_m * inv_n - omega_u,
                );
                let t_act = t_m - p.c_m * omega_m - t_c * inv_n;
                let omega_m_new = stage::motor_speed(p, omega_m, t_act, plant.t_s, plant.t_d);
                let omega_u_new = stage::user_speed(p, omega_u, t_c);

                omega_m = omega_m_new;
                theta_m += omega_m * dt;
                if plant.eccentric {
                    rotor.advance(omega_m * dt);
                }
                omega_u = omega_u_new;
                theta_u += omega_u * dt;
                i += di * dt;
                window_sum += i;
                if rms {
                    window_squares += i * i;
                }
                step += 1;
                observer.record(StepRecord {
                    i,
                    i_ref: drive.i_ref,
                    v: drive.v,
                    theta_m,
                    omega_m,
                    theta_u,
                    omega_u,
                });
            }
            *sample = if window {
                window_sum * inv_window
            } else if rms {
                (window_squares * inv_window).sqrt()
            } else {
                i
            };
            // Re-anchor the rotated sin/cos on the exact angle so that rounding cannot drift.
            rotor = RotorAngle::at(theta_m - plant.phi);
        }
        theta_u
    }
}

/// ⌊x⌋ as an integer without a libm call (baseline x86-64 has no rounding instruction).
/// Exact for |x| < 2^52, far beyond any commutation angle reached in a run.
#[inline(always)]
pub(crate) fn floor_to_int(x: f64) -> i64 {
    let truncated = x as i64;
    if (truncated as f64) > x {
        truncated - 1
    } else {
        truncated
    }
}

/// sin and cos of θ_m − φ, advanced by a small rotation each step instead of evaluated anew:
/// the eccentricity then costs a few multiplications per step instead of a sin/cos pair.
#[derive(Clone, Copy)]
pub(crate) struct RotorAngle {
    pub(crate) sin: f64,
    pub(crate) cos: f64,
}

impl RotorAngle {
    pub(crate) fn at(angle: f64) -> Self {
        let (sin, cos) = angle.sin_cos();
        Self { sin, cos }
    }

    /// Rotates by `delta` rad. Taylor terms to the 7th order: for |delta| ≤ 0.05 rad (a motor
    /// speed of 5,000 rad/s at dt = 1e-5 s) the truncation error stays below 1e-15.
    #[inline(always)]
    pub(crate) fn advance(&mut self, delta: f64) {
        let d2 = delta * delta;
        let cos_d = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)));
        let sin_d = delta * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))));
        let (sin, cos) = (self.sin, self.cos);
        self.sin = sin * cos_d + cos * sin_d;
        self.cos = cos * cos_d - sin * sin_d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_to_int_matches_floor() {
        for &x in &[
            -3.5,
            -3.0,
            -0.0,
            0.0,
            0.2,
            1.0,
            2.999,
            -1e-300,
            1e9 + 0.5,
            -1e9 - 0.5,
        ] {
            assert_eq!(floor_to_int(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn rotor_rotation_tracks_sin_cos() {
        let mut r = RotorAngle::at(0.3);
        let mut angle = 0.3;
        for step in 0..500 {
            let delta = 0.01 * ((step % 7) as f64 - 3.0);
            r.advance(delta);
            angle += delta;
        }
        assert!((r.sin - angle.sin()).abs() < 1e-12);
        assert!((r.cos - angle.cos()).abs() < 1e-12);
    }
}
