//! Model-based identification: fit the simulator to a measured signal by searching k.
//! This is the method the paper's network replaces (metaheuristics over many simulations per
//! identification), plus a local bounded Levenberg–Marquardt on k that refines any start — the
//! network's answer included.
//!
//! Every optimiser is seeded and evaluates its simulations in parallel but decides sequentially,
//! so the same seed gives the same answer whatever the thread count.

use crate::evaluate::{EstimateError, Estimator};
use crate::fault_box::FaultBox;
use ema_sim::{FaultVector, Simulator};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Why an identification could not start.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The estimator that gives the refinement its first guess failed.
    #[error("the first guess: {0}")]
    Start(#[source] Box<EstimateError>),
    /// A search box whose interval of some fault is a single point (nothing to search).
    #[error("the search box {0} leaves a fault no room: need lo < hi for each")]
    FlatBox(String),
    /// A measured signal of the wrong length.
    #[error("the measured signal has {got} samples, the simulator produces {expected}")]
    WrongLength {
        /// Samples given.
        got: usize,
        /// Samples expected.
        expected: usize,
    },
    /// A setting out of range.
    #[error("{name} = {value} is not allowed: {allowed}")]
    BadSetting {
        /// Setting name.
        name: &'static str,
        /// The value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
}

/// A box: one [lo, hi] interval per fault searched.
#[derive(Debug, Clone, PartialEq)]
struct Bounds {
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl Bounds {
    fn clamp(&self, levels: &mut [f64]) {
        for ((v, lo), hi) in levels.iter_mut().zip(&self.lo).zip(&self.hi) {
            *v = v.clamp(*lo, *hi);
        }
    }

    /// This box intersected with the cube of half-width `radius` around `centre`.
    fn around(&self, centre: &[f64], radius: f64) -> Bounds {
        let mut lo = self.lo.clone();
        let mut hi = self.hi.clone();
        for (d, c) in centre.iter().enumerate() {
            lo[d] = lo[d].max(c - radius).min(self.hi[d]);
            hi[d] = hi[d].min(c + radius).max(lo[d]);
        }
        Bounds { lo, hi }
    }

    fn random_point(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.lo
            .iter()
            .zip(&self.hi)
            .map(|(&lo, &hi)| rng.random_range(lo..=hi))
            .collect()
    }
}

/// The fitting problem: which faults, within which box, against which measured signal.
pub struct Problem<'a> {
    sim: &'a Simulator,
    measured: &'a [f64],
    indices: Vec<usize>,
    bounds: Bounds,
    simulations: AtomicUsize,
}

impl<'a> Problem<'a> {
    /// Fits the faults of `search_box` within their intervals; checks the signal length.
    pub fn new(
        sim: &'a Simulator,
        measured: &'a [f64],
        search_box: &FaultBox,
    ) -> Result<Self, IdentifyError> {
        if search_box
            .lo()
            .iter()
            .zip(search_box.hi())
            .any(|(lo, hi)| lo >= hi)
        {
            return Err(IdentifyError::FlatBox(search_box.describe()));
        }
        if measured.len() != sim.n_samples() {
            return Err(IdentifyError::WrongLength {
                got: measured.len(),
                expected: sim.n_samples(),
            });
        }
        Ok(Self {
            sim,
            measured,
            indices: search_box.indices().to_vec(),
            bounds: Bounds {
                lo: search_box.lo().to_vec(),
                hi: search_box.hi().to_vec(),
            },
            simulations: AtomicUsize::new(0),
        })
    }

    /// Number of faults searched.
    pub fn dims(&self) -> usize {
        self.indices.len()
    }

    /// Simulations run so far.
    pub fn simulations(&self) -> usize {
        self.simulations.load(Ordering::Relaxed)
    }

    fn fault_vector(&self, levels: &[f64]) -> FaultVector {
        FaultVector::with_levels(&self.indices, levels).expect("levels are kept inside the box")
    }

    /// The simulated signal for these levels.
    fn simulate(&self, levels: &[f64]) -> Vec<f64> {
        self.simulations.fetch_add(1, Ordering::Relaxed);
        self.sim.run(&self.fault_vector(levels)).current
    }

    /// Sum of squared differences between the simulated and the measured signal, A².
    pub fn cost(&self, levels: &[f64]) -> f64 {
        self.simulate(levels)
            .iter()
            .zip(self.measured)
            .map(|(s, m)| (s - m).powi(2))
            .sum()
    }

    fn costs(&self, candidates: &[Vec<f64>]) -> Vec<f64> {
        candidates.par_iter().map(|c| self.cost(c)).collect()
    }
}

/// Simulations a metaheuristic (DE, PSO) gets per identification by default.
pub const SEARCH_BUDGET: usize = 4_000;

/// Simulations a refinement gets per identification by default: "a few hundred".
pub const REFINE_BUDGET: usize = 300;

/// When to stop searching.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// At most this many simulations.
    pub max_simulations: usize,
    /// Stop once the cost (A²) falls below this.
    pub tolerance: f64,
}

impl Default for Budget {
    fn default() -> Self {
        Self {
            max_simulations: 5_000,
            tolerance: 1e-10,
        }
    }
}

/// What an identification found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identification {
    /// Estimated levels, in the order of the problem's faults.
    pub k: Vec<f64>,
    /// Final cost: sum of squared signal differences, A².
    pub residual: f64,
    /// Simulations used.
    pub simulations: usize,
    /// Wall time, s.
    pub seconds: f64,
}

/// Differential evolution (rand/1/bin) settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeParams {
    /// Population size.
    pub population: usize,
    /// Differential weight F.
    pub weight: f64,
    /// Crossover probability CR.
    pub crossover: f64,
    /// Generations at most.
    pub generations: usize,
}

impl Default for DeParams {
    fn default() -> Self {
        Self {
            population: 40,
            weight: 0.7,
            crossover: 0.9,
            generations: 200,
        }
    }
}

/// Particle swarm settings (constriction coefficients of Clerc and Kennedy).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PsoParams {
    /// Particles.
    pub particles: usize,
    /// Inertia weight.
    pub inertia: f64,
    /// Attraction to the particle's own best.
    pub cognitive: f64,
    /// Attraction to the swarm's best.
    pub social: f64,
    /// Iterations at most.
    pub iterations: usize,
}

impl Default for PsoParams {
    fn default() -> Self {
        Self {
            particles: 40,
            inertia: 0.7298,
            cognitive: 1.49618,
            social: 1.49618,
            iterations: 200,
        }
    }
}

/// Local refinement: bounded Levenberg–Marquardt descents on k with a forward-difference
/// Jacobian of the simulator, restarted near the best fit so far (see [`refine`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RefineParams {
    /// Iterations at most per descent.
    pub iterations: usize,
    /// Finite-difference step in k.
    pub fd_step: f64,
    /// Initial damping (relative to the diagonal of JᵀJ).
    pub damping: f64,
    /// Stop a descent when a step moves no level by more than this.
    pub min_step: f64,
    /// Every descent stays within this distance of the start (per k): a trust box a few times
    /// the first guess's error, so no descent wanders to a distant look-alike fit.
    pub radius: f64,
    /// Restarts begin uniformly within this distance (per k) of the best fit so far: basin
    /// hopping, which walks along the valleys where the coil shorts trade off.
    pub restart_spread: f64,
    /// The best fit is kept only if its RMS residual is at most this fraction of the measured
    /// signal's RMS; otherwise the start is returned. Raise it above the measurement noise for
    /// noisy signals.
    pub fit_tolerance: f64,
    /// Fraction of the samples the first descent fits (the early transient, before most of the
    /// stick/slip events that make the cost jump).
    pub early_horizon: f64,
}

/// How far above the noise a noisy signal's fit may stay and still be kept: the residual of the
/// true k is the noise itself, and on the noise-trained window network at 1 % noise (100 tests)
/// 1.25× kept the fits that lower the RMSE most (RMSE 1.2–1.4× the Cramér–Rao bound, against
/// 1.5–1.8× at 1.05×, 1.3–1.5× at 2× and 1.4–1.9× when every fit is kept).
pub const NOISE_FIT_MARGIN: f64 = 1.25;

impl RefineParams {
    /// The fit tolerance for a signal with white noise of `noise_percent` % of its RMS: the
    /// noiseless default, or [`NOISE_FIT_MARGIN`] times the noise where that is larger.
    pub fn fit_tolerance_for_noise(noise_percent: f64) -> f64 {
        Self::default()
            .fit_tolerance
            .max(NOISE_FIT_MARGIN * noise_percent / 100.0)
    }
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            iterations: 30,
            fd_step: 1e-3,
            damping: 1e-3,
            min_step: 1e-7,
            radius: 0.05,
            restart_spread: 0.01,
            fit_tolerance: 1e-3,
            early_horizon: 0.3,
        }
    }
}

/// `Ok` when `ok`, else the typed error naming the setting, its value and what is allowed.
fn require(
    ok: bool,
    name: &'static str,
    value: f64,
    allowed: &'static str,
) -> Result<(), IdentifyError> {
    if ok {
        Ok(())
    } else {
        Err(IdentifyError::BadSetting {
            name,
            value,
            allowed,
        })
    }
}

fn check_positive(name: &'static str, value: f64) -> Result<(), IdentifyError> {
    require(
        value.is_finite() && value > 0.0,
        name,
        value,
        "a finite value > 0",
    )
}

fn best_of(costs: &[f64]) -> usize {
    costs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i)
}

/// Differential evolution over the problem's box.
pub fn differential_evolution(
    problem: &Problem,
    params: &DeParams,
    budget: &Budget,
    seed: u64,
) -> Result<Identification, IdentifyError> {
    require(
        params.population >= 4,
        "population",
        params.population as f64,
        "at least 4",
    )?;
    check_positive("weight", params.weight)?;
    require(
        (0.0..=1.0).contains(&params.crossover),
        "crossover",
        params.crossover,
        "[0, 1]",
    )?;
    let start = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut population: Vec<Vec<f64>> = (0..params.population)
        .map(|_| problem.bounds.random_point(&mut rng))
        .collect();
    let mut costs = problem.costs(&population);
    let dims = problem.dims();
    for _ in 0..params.generations {
        let best = best_of(&costs);
        if costs[best] < budget.tolerance
            || problem.simulations() + params.population > budget.max_simulations
        {
            break;
        }
        let trials: Vec<Vec<f64>> = (0..params.population)
            .map(|i| {
                let pick = |rng: &mut ChaCha8Rng, not: &[usize]| loop {
                    let j = rng.random_range(0..params.population);
                    if !not.contains(&j) {
                        return j;
                    }
                };
                let a = pick(&mut rng, &[i]);
                let b = pick(&mut rng, &[i, a]);
                let c = pick(&mut rng, &[i, a, b]);
                let forced = rng.random_range(0..dims);
                let mut trial = population[i].clone();
                for d in 0..dims {
                    if d == forced || rng.random::<f64>() < params.crossover {
                        trial[d] = population[a][d]
                            + params.weight * (population[b][d] - population[c][d]);
                    }
                }
                problem.bounds.clamp(&mut trial);
                trial
            })
            .collect();
        let trial_costs = problem.costs(&trials);
        for (i, (trial, cost)) in trials.into_iter().zip(trial_costs).enumerate() {
            if cost <= costs[i] {
                population[i] = trial;
                costs[i] = cost;
            }
        }
    }
    let best = best_of(&costs);
    Ok(Identification {
        k: population[best].clone(),
        residual: costs[best],
        simulations: problem.simulations(),
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Particle swarm optimisation over the problem's box.
pub fn particle_swarm(
    problem: &Problem,
    params: &PsoParams,
    budget: &Budget,
    seed: u64,
) -> Result<Identification, IdentifyError> {
    require(
        params.particles >= 2,
        "particles",
        params.particles as f64,
        "at least 2",
    )?;
    check_positive("inertia", params.inertia)?;
    let start = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dims = problem.dims();
    let bounds = &problem.bounds;
    let max_speed: Vec<f64> = (0..dims)
        .map(|d| 0.2 * (bounds.hi[d] - bounds.lo[d]))
        .collect();
    let mut positions: Vec<Vec<f64>> = (0..params.particles)
        .map(|_| bounds.random_point(&mut rng))
        .collect();
    let mut velocities: Vec<Vec<f64>> = (0..params.particles)
        .map(|_| {
            max_speed
                .iter()
                .map(|&m| rng.random_range(-m..=m))
                .collect()
        })
        .collect();
    let costs = problem.costs(&positions);
    let mut own_best = positions.clone();
    let mut own_cost = costs.clone();
    let mut swarm = best_of(&own_cost);
    for _ in 0..params.iterations {
        if own_cost[swarm] < budget.tolerance
            || problem.simulations() + params.particles > budget.max_simulations
        {
            break;
        }
        let leader = own_best[swarm].clone();
        for (p, (x, v)) in positions.iter_mut().zip(velocities.iter_mut()).enumerate() {
            for d in 0..dims {
                let (r1, r2): (f64, f64) = (rng.random(), rng.random());
                v[d] = (params.inertia * v[d]
                    + params.cognitive * r1 * (own_best[p][d] - x[d])
                    + params.social * r2 * (leader[d] - x[d]))
                    .clamp(-max_speed[d], max_speed[d]);
                x[d] = (x[d] + v[d]).clamp(bounds.lo[d], bounds.hi[d]);
            }
        }
        let costs = problem.costs(&positions);
        for (p, cost) in costs.into_iter().enumerate() {
            if cost < own_cost[p] {
                own_cost[p] = cost;
                own_best[p] = positions[p].clone();
            }
        }
        swarm = best_of(&own_cost);
    }
    Ok(Identification {
        k: own_best[swarm].clone(),
        residual: own_cost[swarm],
        simulations: problem.simulations(),
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Refines `start` by bounded Levenberg–Marquardt descents, all inside the trust box around it:
/// 1. a descent on the first `early_horizon` of the samples, then one on all of them from there;
/// 2. descents from seeded restarts near the best fit so far (basin hopping) until the budget
///    is spent or the cost is below the budget's tolerance;
/// 3. the best fit if it fits the signal to `fit_tolerance`, else `start` itself.
///
/// Why: the current is a discontinuous function of k — a stick or slip event late in the
/// transient, and the commutation sector the load comes to rest in, jump with k — so the cost
/// is piecewise smooth with a small basin around the truth, and a start 0.01–0.03 off often lies
/// across a jump. The early samples come before most such events and pull the descent towards
/// the true basin. A descent that reaches it fits a noiseless signal to about 1e-4 of its RMS;
/// one that stays above the tolerance has stalled in a look-alike basin, lower in cost than the
/// start yet often further from the truth, so the start is the better answer there.
pub fn refine(
    problem: &Problem,
    start: &[f64],
    params: &RefineParams,
    budget: &Budget,
    seed: u64,
) -> Result<Identification, IdentifyError> {
    check_positive("fd_step", params.fd_step)?;
    check_positive("damping", params.damping)?;
    check_positive("radius", params.radius)?;
    check_positive("restart_spread", params.restart_spread)?;
    check_positive("fit_tolerance", params.fit_tolerance)?;
    require(
        params.early_horizon > 0.0 && params.early_horizon <= 1.0,
        "early_horizon",
        params.early_horizon,
        "a fraction of the samples in (0, 1]",
    )?;
    require(
        start.len() == problem.dims(),
        "start",
        start.len() as f64,
        "one level per fault searched",
    )?;
    let clock = Instant::now();
    let mut start = start.to_vec();
    problem.bounds.clamp(&mut start);
    let start_cost = problem.cost(&start);
    let trust = problem.bounds.around(&start, params.radius);
    let signal_energy: f64 = problem.measured.iter().map(|m| m * m).sum();
    let fitted = (params.fit_tolerance.powi(2) * signal_energy).max(budget.tolerance);
    let n = problem.measured.len();
    let early = ((params.early_horizon * n as f64).ceil() as usize).clamp(1, n);
    let early_fit = descend(problem, &trust, start.clone(), params, budget, early).0;
    let mut best = descend(problem, &trust, early_fit, params, budget, n);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // A descent needs its first simulation and one Jacobian to do anything.
    while best.1 > budget.tolerance
        && problem.simulations() + problem.dims() + 2 <= budget.max_simulations
    {
        let restart_box = trust.around(&best.0, params.restart_spread);
        let restart = restart_box.random_point(&mut rng);
        let found = descend(problem, &trust, restart, params, budget, n);
        if found.1 < best.1 {
            best = found;
        }
    }
    let (k, residual) = if best.1 <= fitted {
        best
    } else {
        (start, start_cost)
    };
    Ok(Identification {
        k,
        residual,
        simulations: problem.simulations(),
        seconds: clock.elapsed().as_secs_f64(),
    })
}

/// One bounded Levenberg–Marquardt descent inside `bounds` from `k`: forward-difference
/// Jacobian (one simulation per fault, in parallel), damped normal equations, steps projected
/// onto the box, a step kept only if it lowers the cost. Returns the levels and their cost.
fn descend(
    problem: &Problem,
    bounds: &Bounds,
    mut k: Vec<f64>,
    params: &RefineParams,
    budget: &Budget,
    horizon: usize,
) -> (Vec<f64>, f64) {
    let dims = problem.dims();
    bounds.clamp(&mut k);
    let measured = &problem.measured[..horizon];
    let simulate = |levels: &[f64]| {
        let mut s = problem.simulate(levels);
        s.truncate(horizon);
        s
    };
    let mut signal = simulate(&k);
    let residual = |s: &[f64]| -> Vec<f64> { s.iter().zip(measured).map(|(a, b)| a - b).collect() };
    let mut r = residual(&signal);
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let mut damping = params.damping;
    for _ in 0..params.iterations {
        if cost < budget.tolerance || problem.simulations() + dims + 1 > budget.max_simulations {
            break;
        }
        // Step inwards at the upper bound so every perturbed point stays in the box.
        let steps: Vec<f64> = k
            .iter()
            .zip(&bounds.hi)
            .map(|(&v, &hi)| {
                if v + params.fd_step > hi {
                    -params.fd_step
                } else {
                    params.fd_step
                }
            })
            .collect();
        let columns: Vec<Vec<f64>> = (0..dims)
            .into_par_iter()
            .map(|d| {
                let mut shifted = k.clone();
                shifted[d] += steps[d];
                let s = simulate(&shifted);
                s.iter()
                    .zip(&signal)
                    .map(|(a, b)| (a - b) / steps[d])
                    .collect()
            })
            .collect();
        let mut jtj = vec![0.0; dims * dims];
        let mut jtr = vec![0.0; dims];
        for a in 0..dims {
            jtr[a] = columns[a].iter().zip(&r).map(|(j, e)| j * e).sum();
            for b in 0..=a {
                let v: f64 = columns[a].iter().zip(&columns[b]).map(|(x, y)| x * y).sum();
                jtj[a * dims + b] = v;
                jtj[b * dims + a] = v;
            }
        }
        let mut improved = false;
        while problem.simulations() < budget.max_simulations {
            let mut system = jtj.clone();
            for d in 0..dims {
                system[d * dims + d] += damping * jtj[d * dims + d].max(1e-12);
            }
            let Some(delta) = solve_spd(&system, &jtr, dims) else {
                damping *= 10.0;
                if damping > 1e8 {
                    break;
                }
                continue;
            };
            let mut candidate: Vec<f64> = k.iter().zip(&delta).map(|(v, d)| v - d).collect();
            bounds.clamp(&mut candidate);
            let moved = candidate
                .iter()
                .zip(&k)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if moved < params.min_step {
                break;
            }
            let candidate_signal = simulate(&candidate);
            let candidate_r = residual(&candidate_signal);
            let candidate_cost: f64 = candidate_r.iter().map(|v| v * v).sum();
            if candidate_cost < cost {
                (k, signal, r, cost) = (candidate, candidate_signal, candidate_r, candidate_cost);
                damping = (damping / 3.0).max(1e-12);
                improved = true;
                break;
            }
            damping *= 4.0;
            if damping > 1e8 {
                break;
            }
        }
        if !improved {
            break;
        }
    }
    (k, cost)
}

/// Solves the small symmetric positive definite system A x = b by Cholesky; `None` if A is not SPD.
pub(crate) fn solve_spd(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = a[i * n + j] - (0..j).map(|m| l[i * n + m] * l[j * n + m]).sum::<f64>();
            if i == j {
                // NaN fails this test too: not positive definite.
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|m| l[i * n + m] * y[m]).sum::<f64>()) / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (y[i] - (i + 1..n).map(|m| l[m * n + i] * x[m]).sum::<f64>()) / l[i * n + i];
    }
    Some(x)
}

/// Which model-based search an estimator runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Search {
    /// Differential evolution.
    De(DeParams),
    /// Particle swarm.
    Pso(PsoParams),
}

/// The ways `identify` and `evaluate` can answer: the network, or a fit of the simulator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum IdentifyMethod {
    /// The trained network (microseconds).
    Net,
    /// Differential evolution over the simulator.
    De,
    /// Particle swarm over the simulator.
    Pso,
    /// The network's answer refined by bounded Levenberg–Marquardt on k.
    #[value(name = "net+refine")]
    #[serde(rename = "net+refine")]
    NetRefine,
}

impl IdentifyMethod {
    /// The name on the command line and in JSON (`net`, `de`, `pso`, `net+refine`).
    pub fn as_str(self) -> &'static str {
        match self {
            IdentifyMethod::Net => "net",
            IdentifyMethod::De => "de",
            IdentifyMethod::Pso => "pso",
            IdentifyMethod::NetRefine => "net+refine",
        }
    }

    /// Simulations per identification when the user sets none.
    pub fn default_budget(self) -> usize {
        match self {
            IdentifyMethod::NetRefine => REFINE_BUDGET,
            _ => SEARCH_BUDGET,
        }
    }
}

/// An [`Estimator`] that identifies k by fitting the simulator (optionally refining a first guess).
pub struct ModelBasedEstimator<'a> {
    /// The simulator that produced the training data.
    pub sim: &'a Simulator,
    /// The faults searched and the interval of each.
    pub search_box: FaultBox,
    /// Stopping budget per identification.
    pub budget: Budget,
    /// Seed of the search.
    pub seed: u64,
    /// A global search, or `None` to refine the `start` estimator's answer.
    pub search: Option<Search>,
    /// The first guess to refine (e.g. the network) when `search` is `None`.
    pub start: Option<&'a dyn Estimator>,
    /// Refinement settings.
    pub refine: RefineParams,
}

impl<'a> ModelBasedEstimator<'a> {
    /// The fit `method` names, searching `search_box` with at most `max_simulations` per
    /// identification; `start` is the network whose answer net+refine refines. `None` for
    /// [`IdentifyMethod::Net`], which is no fit.
    pub fn for_method(
        method: IdentifyMethod,
        sim: &'a Simulator,
        search_box: FaultBox,
        max_simulations: usize,
        seed: u64,
        start: Option<&'a dyn Estimator>,
        refine: RefineParams,
    ) -> Option<Self> {
        let search = match method {
            IdentifyMethod::Net => return None,
            IdentifyMethod::De => Some(Search::De(DeParams::default())),
            IdentifyMethod::Pso => Some(Search::Pso(PsoParams::default())),
            IdentifyMethod::NetRefine => None,
        };
        Some(Self {
            sim,
            search_box,
            budget: Budget {
                max_simulations,
                ..Budget::default()
            },
            seed,
            search,
            start,
            refine,
        })
    }

    /// The full identification record for one signal.
    pub fn identify(&self, signal: &[f64]) -> Result<Identification, IdentifyError> {
        let problem = Problem::new(self.sim, signal, &self.search_box)?;
        match (&self.search, self.start) {
            (Some(Search::De(p)), _) => {
                differential_evolution(&problem, p, &self.budget, self.seed)
            }
            (Some(Search::Pso(p)), _) => particle_swarm(&problem, p, &self.budget, self.seed),
            (None, Some(start)) => {
                let clock = Instant::now();
                let guess = start
                    .estimate(signal)
                    .map_err(|e| IdentifyError::Start(Box::new(e)))?;
                let mut found = refine(&problem, &guess, &self.refine, &self.budget, self.seed)?;
                found.seconds = clock.elapsed().as_secs_f64();
                Ok(found)
            }
            (None, None) => Err(IdentifyError::BadSetting {
                name: "start",
                value: 0.0,
                allowed: "a first-guess estimator or a search",
            }),
        }
    }
}

impl Estimator for ModelBasedEstimator<'_> {
    fn name(&self) -> String {
        match (&self.search, self.start) {
            (Some(Search::De(_)), _) => "de".into(),
            (Some(Search::Pso(_)), _) => "pso".into(),
            (None, Some(start)) => format!("{}+refine", start.name()),
            (None, None) => "refine".into(),
        }
    }

    fn fault_indices(&self) -> &[usize] {
        self.search_box.indices()
    }

    fn estimate(&self, signal: &[f64]) -> Result<Vec<f64>, EstimateError> {
        Ok(self.identify(signal)?.k)
    }

    /// One identification at a time: each already uses every core for its simulations.
    fn estimate_batch(&self, signals: &[f64], samples: usize) -> Result<Vec<f64>, EstimateError> {
        let rows: Vec<Vec<f64>> = signals
            .chunks(samples)
            .map(|s| self.estimate(s))
            .collect::<Result<_, _>>()?;
        Ok(rows.concat())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target(sim: &Simulator, indices: &[usize], levels: &[f64]) -> Vec<f64> {
        sim.run(&FaultVector::with_levels(indices, levels).unwrap())
            .current
    }

    #[test]
    fn a_noisy_signals_fit_may_stay_a_margin_above_its_noise() {
        let noiseless = RefineParams::default().fit_tolerance;
        assert_eq!(RefineParams::fit_tolerance_for_noise(0.0), noiseless);
        // 1.25 × 0.05 % is under the noiseless tolerance, which then stays.
        assert_eq!(RefineParams::fit_tolerance_for_noise(0.05), noiseless);
        assert!((RefineParams::fit_tolerance_for_noise(1.0) - 0.0125).abs() < 1e-15);
    }

    #[test]
    fn refine_recovers_a_known_k_from_a_nearby_start() {
        let sim = Simulator::new(
            ema_sim::Params::default(),
            ema_sim::Command::step(),
            ema_sim::Sampling::Window,
        )
        .unwrap();
        let indices = [0, 1, 2, 3, 4];
        let truth = [0.41, 0.62, 0.33, 0.55, 0.47];
        let measured = target(&sim, &indices, &truth);
        let problem = Problem::new(
            &sim,
            &measured,
            &FaultBox::uniform(&indices, 0.25, 0.75).unwrap(),
        )
        .unwrap();
        let start = [0.415, 0.615, 0.335, 0.545, 0.475];
        let found = refine(
            &problem,
            &start,
            &RefineParams::default(),
            &Budget {
                max_simulations: 300,
                tolerance: 1e-14,
            },
            0,
        )
        .unwrap();
        for (f, t) in found.k.iter().zip(&truth) {
            assert!((f - t).abs() < 1e-3, "found {:?}, truth {truth:?}", found.k);
        }
        assert!(found.simulations <= 300);
    }

    fn window_simulator() -> Simulator {
        Simulator::new(
            ema_sim::Params::default(),
            ema_sim::Command::step(),
            ema_sim::Sampling::Window,
        )
        .unwrap()
    }

    /// A start 0.026 off on k5, across a slip event from the truth (a network's answer on the
    /// simple case's test set): one descent stalls in the wrong basin, the refinement fits.
    #[test]
    fn refine_crosses_a_jump_that_stalls_a_single_descent() {
        let sim = window_simulator();
        let indices = [0, 1, 2, 3, 4];
        let truth = [0.591549, 0.327689, 0.733880, 0.669708, 0.337403];
        let start = [0.597225, 0.329625, 0.728355, 0.690486, 0.310957];
        let measured = target(&sim, &indices, &truth);
        let problem = Problem::new(
            &sim,
            &measured,
            &FaultBox::uniform(&indices, 0.25, 0.75).unwrap(),
        )
        .unwrap();
        let budget = Budget {
            max_simulations: REFINE_BUDGET,
            tolerance: 1e-14,
        };
        let params = RefineParams::default();
        let (stalled, stalled_cost) = descend(
            &problem,
            &problem.bounds,
            start.to_vec(),
            &params,
            &budget,
            100,
        );
        let stalled_error = stalled
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            stalled_cost > 1e-3 && stalled_error > 0.01,
            "one descent: cost {stalled_cost}, max error {stalled_error}"
        );
        let problem = Problem::new(
            &sim,
            &measured,
            &FaultBox::uniform(&indices, 0.25, 0.75).unwrap(),
        )
        .unwrap();
        let found = refine(&problem, &start, &params, &budget, 0).unwrap();
        for (f, t) in found.k.iter().zip(&truth) {
            assert!((f - t).abs() < 2e-3, "found {:?}, truth {truth:?}", found.k);
        }
        assert!(found.simulations <= REFINE_BUDGET);
    }

    /// A signal no k reproduces: nothing fits, so the start comes back with its own cost.
    #[test]
    fn refine_keeps_the_start_when_nothing_fits() {
        let sim = window_simulator();
        let indices = [0, 1, 2, 3, 4];
        let truth = [0.41, 0.62, 0.33, 0.55, 0.47];
        let offset: Vec<f64> = target(&sim, &indices, &truth)
            .iter()
            .map(|v| v + 0.5)
            .collect();
        let problem = Problem::new(
            &sim,
            &offset,
            &FaultBox::uniform(&indices, 0.25, 0.75).unwrap(),
        )
        .unwrap();
        let start = [0.42, 0.61, 0.34, 0.56, 0.46];
        let budget = Budget {
            max_simulations: 120,
            tolerance: 1e-14,
        };
        let found = refine(&problem, &start, &RefineParams::default(), &budget, 3).unwrap();
        assert_eq!(found.k, start);
        assert_eq!(found.residual, problem.cost(&start));
        assert!(
            found.simulations <= 121,
            "{} simulations",
            found.simulations
        );
    }

    #[test]
    fn trust_box_stays_inside_the_problem_box() {
        let outer = Bounds {
            lo: vec![0.25, 0.25],
            hi: vec![0.75, 0.75],
        };
        let trust = outer.around(&[0.27, 0.5], 0.05);
        assert_eq!(trust.lo, vec![0.25, 0.45]);
        assert_eq!(trust.hi, vec![0.32, 0.55]);
        let mut levels = [0.1, 0.9];
        trust.clamp(&mut levels);
        assert_eq!(levels, [0.25, 0.55]);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..100 {
            let p = trust.random_point(&mut rng);
            assert!((0.25..=0.32).contains(&p[0]) && (0.45..=0.55).contains(&p[1]));
        }
    }

    #[test]
    fn de_and_pso_recover_a_known_k_in_two_dimensions() {
        let sim = Simulator::nominal();
        let indices = [0, 1];
        let truth = [0.6, 0.35];
        let measured = target(&sim, &indices, &truth);
        let budget = Budget {
            max_simulations: 600,
            tolerance: 1e-12,
        };
        // Each search counts its own simulations, so each gets a fresh problem.
        let problem = || {
            Problem::new(
                &sim,
                &measured,
                &FaultBox::uniform(&indices, 0.25, 0.75).unwrap(),
            )
            .unwrap()
        };
        let run_de = || {
            let params = DeParams {
                population: 20,
                generations: 29,
                ..DeParams::default()
            };
            differential_evolution(&problem(), &params, &budget, 3).unwrap()
        };
        let de = run_de();
        let pso = particle_swarm(
            &problem(),
            &PsoParams {
                particles: 20,
                iterations: 29,
                ..PsoParams::default()
            },
            &budget,
            3,
        )
        .unwrap();
        for found in [&de, &pso] {
            for (f, t) in found.k.iter().zip(&truth) {
                assert!((f - t).abs() < 0.02, "found {:?}, truth {truth:?}", found.k);
            }
            assert!(found.k.iter().all(|v| (0.25..=0.75).contains(v)), "bounds");
            assert!(found.simulations <= 600);
        }
        // Same seed, same answer.
        assert_eq!(run_de().k, de.k);
    }

    #[test]
    fn bad_inputs_are_rejected() {
        let sim = Simulator::nominal();
        let signal = vec![0.0; 100];
        let k1 = |lo, hi| FaultBox::uniform(&[0], lo, hi).unwrap();
        assert!(matches!(
            Problem::new(&sim, &signal, &k1(0.4, 0.4)),
            Err(IdentifyError::FlatBox(_))
        ));
        assert!(matches!(
            Problem::new(&sim, &signal[..50], &k1(0.2, 0.5)),
            Err(IdentifyError::WrongLength { got: 50, .. })
        ));
        let problem = Problem::new(&sim, &signal, &k1(0.25, 0.75)).unwrap();
        let bad = DeParams {
            population: 2,
            ..DeParams::default()
        };
        assert!(differential_evolution(&problem, &bad, &Budget::default(), 0).is_err());
        let bad_horizon = RefineParams {
            early_horizon: 0.0,
            ..RefineParams::default()
        };
        assert!(matches!(
            refine(&problem, &[0.5], &bad_horizon, &Budget::default(), 0),
            Err(IdentifyError::BadSetting {
                name: "early_horizon",
                ..
            })
        ));
    }

    #[test]
    fn spd_solver_solves_and_refuses_indefinite() {
        let a = [4.0, 2.0, 2.0, 3.0];
        let x = solve_spd(&a, &[2.0, 1.0], 2).unwrap();
        assert!(
            (4.0 * x[0] + 2.0 * x[1] - 2.0).abs() < 1e-12
                && (2.0 * x[0] + 3.0 * x[1] - 1.0).abs() < 1e-12
        );
        assert!(solve_spd(&[1.0, 2.0, 2.0, 1.0], &[1.0, 1.0], 2).is_none());
    }
}

/// One method's accuracy and cost on some test cases.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodResult {
    /// Method name.
    pub method: String,
    /// Test cases identified.
    pub cases: usize,
    /// Error statistics per k.
    pub per_k: crate::evaluate::PerK,
    /// Mean simulations per identification.
    pub simulations_per_case: f64,
    /// Mean wall time per identification, s.
    pub seconds_per_case: f64,
}

/// A model-based method next to the network on the same test cases.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Comparison {
    /// The network alone.
    pub baseline: MethodResult,
    /// The model-based method.
    pub method: MethodResult,
}

/// Identifies the first `cases` signals of `tests` with `estimator` and with `net`. A fit that
/// cannot start is an error; one that runs out of budget counts with the answer it reached.
pub fn compare(
    estimator: &ModelBasedEstimator,
    net: &dyn Estimator,
    tests: &crate::evaluate::TestSet,
    cases: usize,
) -> Result<Comparison, EstimateError> {
    let cases = cases.min(tests.len());
    let indices = estimator.fault_indices();
    let outputs = indices.len();
    let truth = &tests.truth[..cases * outputs];
    let names: Vec<String> = indices
        .iter()
        .map(|&i| ema_sim::K_NAMES[i].to_string())
        .collect();
    let summarise = |method: String, estimates: &[f64], simulations: usize, seconds: f64| {
        let stats = crate::stats::per_output_stats(truth, estimates, indices);
        let per_k = names
            .iter()
            .cloned()
            .zip(stats)
            .filter_map(|(n, s)| Some((n, s?)))
            .collect();
        MethodResult {
            method,
            cases,
            per_k,
            simulations_per_case: simulations as f64 / cases.max(1) as f64,
            seconds_per_case: seconds / cases.max(1) as f64,
        }
    };
    let (mut estimates, mut simulations, mut seconds) = (Vec::new(), 0, 0.0);
    for case in 0..cases {
        let found = estimator.identify(tests.signal(case))?;
        simulations += found.simulations;
        seconds += found.seconds;
        estimates.extend(found.k);
    }
    let method = summarise(estimator.name(), &estimates, simulations, seconds);
    let clock = Instant::now();
    let mut net_estimates = Vec::with_capacity(cases * outputs);
    for case in 0..cases {
        net_estimates.extend(net.estimate(tests.signal(case))?);
    }
    let baseline = summarise(net.name(), &net_estimates, 0, clock.elapsed().as_secs_f64());
    Ok(Comparison { baseline, method })
}

/// The settings of [`compare_methods`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompareSettings {
    /// Simulations allowed per de/pso identification.
    pub search_budget: usize,
    /// Simulations allowed per net+refine identification.
    pub refine_budget: usize,
    /// Test signals de and pso identify (each identification costs thousands of simulations);
    /// net+refine identifies them all.
    pub search_tests: usize,
    /// Seed of the fits.
    pub seed: u64,
    /// net+refine's [`RefineParams::fit_tolerance`] (above the noise on noisy signals).
    pub fit_tolerance: f64,
}

/// Each fit among `methods` next to the network `net` on `tests` (see [`compare`]), in order;
/// [`IdentifyMethod::Net`], which is no fit, is skipped. The fits search `search_box` with
/// `sim`; net+refine refines `net`'s answers. `starting(cases, name)` is told before each fit.
pub fn compare_methods(
    methods: &[IdentifyMethod],
    net: &dyn Estimator,
    sim: &Simulator,
    search_box: &FaultBox,
    tests: &crate::evaluate::TestSet,
    settings: &CompareSettings,
    starting: &mut dyn FnMut(usize, &str),
) -> Result<Vec<Comparison>, EstimateError> {
    let mut comparisons = Vec::new();
    for &method in methods {
        let (budget, cases) = match method {
            IdentifyMethod::NetRefine => (settings.refine_budget, tests.len()),
            _ => (
                settings.search_budget,
                settings.search_tests.min(tests.len()),
            ),
        };
        let fit = ModelBasedEstimator::for_method(
            method,
            sim,
            search_box.clone(),
            budget,
            settings.seed,
            Some(net),
            RefineParams {
                fit_tolerance: settings.fit_tolerance,
                ..RefineParams::default()
            },
        );
        let Some(estimator) = fit else { continue };
        starting(cases, &estimator.name());
        comparisons.push(compare(&estimator, net, tests, cases)?);
    }
    Ok(comparisons)
}
