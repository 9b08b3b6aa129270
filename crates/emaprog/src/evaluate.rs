//! The paper's evaluation (paper-protocol.md, steps 6–8): a seeded test set, per-k error
//! statistics, a larger held-out set, robustness to measurement noise, the re-simulation check of
//! the worst case, and the inference latency. Any [`Estimator`] — the network, a metaheuristic,
//! a refined network — goes through the same code.

use crate::doe::{Design, Part};
use crate::fault_box::FaultBox;
use crate::model_based::IdentifyError;
use crate::stats::{ErrorStats, MODULUS_INDEX, PHASE_INDEX, Spread, fault_error, per_output_stats};
use ema_sim::{Channel, FaultVector, FineTrace, K_NAMES, Simulator, add_measurement_noise, rms};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

/// Why an estimator gave no estimate.
#[derive(Debug, thiserror::Error)]
pub enum EstimateError {
    /// The network refused the signal (wrong length, non-finite values).
    #[error("the network: {0}")]
    Network(#[from] ema_nn::NnError),
    /// The model-based fit could not run.
    #[error("the model-based fit: {0}")]
    ModelBased(#[from] IdentifyError),
    /// A network that reads the noise level was not given one it can use.
    #[error(transparent)]
    Level(Box<crate::network::NetError>),
    /// Test sets drawn for other faults than the estimator estimates.
    #[error("the test sets hold {sets:?}, the estimator estimates {estimator:?}")]
    OtherFaults {
        /// The estimator's faults.
        estimator: Vec<String>,
        /// The test sets' faults.
        sets: Vec<String>,
    },
}

/// Anything that maps a signal to estimates of some of k1..k8.
pub trait Estimator: Sync {
    /// Short name for tables ("net", "de", ...).
    fn name(&self) -> String;
    /// 0-based indices (into k1..k8) of the faults it estimates, in output order.
    fn fault_indices(&self) -> &[usize];
    /// Estimates for one signal, one value per fault index.
    fn estimate(&self, signal: &[f64]) -> Result<Vec<f64>, EstimateError>;
    /// Estimates for many signals (row-major), in parallel; override when a batch path is faster.
    fn estimate_batch(&self, signals: &[f64], samples: usize) -> Result<Vec<f64>, EstimateError> {
        let rows: Vec<Vec<f64>> = signals
            .par_chunks(samples)
            .map(|s| self.estimate(s))
            .collect::<Result<_, _>>()?;
        Ok(rows.concat())
    }
    /// The estimator for signals with `percent` % measurement noise (of each channel's RMS), for
    /// one that reads the noise level; `None` for one that answers every signal alike.
    fn for_noise(&self, _percent: f64) -> Result<Option<Box<dyn Estimator + '_>>, EstimateError> {
        Ok(None)
    }
}

/// How the test sets are drawn and what is measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Test signals for the paper's table (100).
    pub tests: usize,
    /// Held-out signals for RMSE and max |error| that do not rest on 100 draws (10,000).
    pub heldout: usize,
    /// Seed of the test sets; the same seed gives the same signals for every network.
    pub seed: u64,
    /// Noise levels for the robustness study, % of each signal's RMS.
    pub noise_percent: Vec<f64>,
    /// Latency repetitions per test signal.
    pub latency_repeats: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            tests: 100,
            heldout: 10_000,
            seed: 1,
            noise_percent: vec![0.0, 0.5, 1.0, 2.0],
            latency_repeats: 100,
        }
    }
}

/// Signals and their true k.
#[derive(Debug, Clone)]
pub struct TestSet {
    /// The full fault vectors.
    pub faults: Vec<FaultVector>,
    /// The true levels of the considered faults, row-major (cases × fault indices).
    pub truth: Vec<f64>,
    /// The simulated signals, row-major (cases × samples; each row channel after channel).
    pub signals: Vec<f64>,
    /// Values per signal (all channels).
    pub samples: usize,
    /// The channels of each signal, in order.
    pub channels: Vec<Channel>,
}

impl TestSet {
    /// Simulates `faults` (sampling `channels`) and keeps the levels at `indices` as the truth.
    pub fn simulate(
        sim: &Simulator,
        channels: &[Channel],
        faults: Vec<FaultVector>,
        indices: &[usize],
    ) -> Self {
        let samples = channels.len() * sim.n_samples();
        let mut signals = vec![0.0; faults.len() * samples];
        sim.run_channels_batch_into(&faults, channels, &mut signals);
        let truth = faults
            .iter()
            .flat_map(|k| indices.iter().map(|&i| k.values()[i]))
            .collect();
        Self {
            faults,
            truth,
            signals,
            samples,
            channels: channels.to_vec(),
        }
    }

    /// Number of cases.
    pub fn len(&self) -> usize {
        self.faults.len()
    }

    /// Whether there are no cases.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// The signal of case `i`.
    pub fn signal(&self, i: usize) -> &[f64] {
        &self.signals[i * self.samples..(i + 1) * self.samples]
    }

    /// A copy with Gaussian noise of `percent` % of each channel's RMS in each signal, seeded
    /// per case and channel.
    pub fn with_noise(&self, percent: f64, seed: u64) -> Self {
        let mut noisy = self.clone();
        let channels = self.channels.len().max(1);
        noisy
            .signals
            .par_chunks_mut(self.samples / channels)
            .enumerate()
            .for_each(|(stream, channel)| {
                let std = percent / 100.0 * rms(channel);
                add_measurement_noise(channel, std, seed, stream as u64);
            });
        noisy
    }
}

/// The test and held-out sets of an evaluation and the box their faults were drawn from.
#[derive(Debug, Clone)]
pub struct TestSets {
    /// Where the considered faults were drawn, uniformly.
    pub test_box: FaultBox,
    /// The paper's test signals (its Table 1).
    pub tests: TestSet,
    /// The larger held-out set.
    pub heldout: TestSet,
}

/// Error statistics per fault name.
pub type PerK = BTreeMap<String, ErrorStats>;

/// Error statistics at one noise level.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NoiseLevel {
    /// Noise standard deviation, % of each signal's RMS.
    pub percent_of_rms: f64,
    /// Statistics per k.
    pub per_k: PerK,
}

/// The re-simulation check of the worst test case (the paper's Figs. 3–8).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Resimulation {
    /// 0-based test case.
    pub case: usize,
    /// The fault with the largest |error| over the test set.
    pub worst_k: String,
    /// Its error in that case.
    pub error: f64,
    /// The true fault vector (all eight).
    pub true_k: Vec<f64>,
    /// The estimated fault vector (estimates clamped to [0, 1], the rest as in the truth).
    pub estimated_k: Vec<f64>,
    /// RMS of the difference of the two 100-sample signals, A.
    pub rms_difference_coarse: f64,
    /// RMS of the difference of the two fine traces, A.
    pub rms_difference_fine: f64,
    /// RMS of the true coarse signal, A (for scale).
    pub rms_true_coarse: f64,
}

/// Everything measured for one estimator.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// The estimator's name.
    pub method: String,
    /// Names of the estimated faults.
    pub k_names: Vec<String>,
    /// The evaluation settings.
    pub config: EvalConfig,
    /// The box the test and held-out faults were drawn from.
    pub test_box: FaultBox,
    /// Statistics over the test set (the paper's Table 1 layout).
    pub per_k: PerK,
    /// Statistics over the held-out set.
    pub heldout: PerK,
    /// Statistics per noise level over the test set.
    pub robustness: Vec<NoiseLevel>,
    /// The worst case re-simulated.
    pub resimulation: Resimulation,
    /// Latency of one estimate on one thread, µs.
    pub latency_us: Spread,
    /// How well the phase k7 is read, by eccentricity modulus k6: when both are estimated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase: Option<PhaseReading>,
}

/// The modulus above which the phase k7 is reported separately.
pub const PHASE_MODULUS_THRESHOLD: f64 = 0.5;

/// The phase k7's error (wrapped) where the eccentricity is large, and as it depends on k6: the
/// phase of a small eccentricity barely changes the signal, so its error grows as k6 falls.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PhaseReading {
    /// k6 at or above which `tests` and `heldout` count a case.
    pub k6_at_least: f64,
    /// k7's error over the test signals with k6 ≥ `k6_at_least` (`None`: no such test).
    pub tests: Option<ErrorStats>,
    /// The same over the held-out signals.
    pub heldout: Option<ErrorStats>,
    /// k7's held-out error in equal bins of the true k6 over the test box.
    pub heldout_by_k6: Vec<PhaseBin>,
}

/// k7's error over the held-out cases whose true k6 lies in [`from`, `to`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PhaseBin {
    /// Lower edge of the k6 bin.
    pub from: f64,
    /// Upper edge (the last bin includes it).
    pub to: f64,
    /// k7's error statistics there (`None`: no case).
    pub stats: Option<ErrorStats>,
}

/// A worst-case re-simulation with its traces, for plotting.
pub struct ResimulationTraces {
    /// Output sample times, s.
    pub t: Vec<f64>,
    /// True and estimated 100-sample signals, A.
    pub coarse: (Vec<f64>, Vec<f64>),
    /// True and estimated fine traces.
    pub fine: (FineTrace, FineTrace),
}

/// Uniform fault vectors in `test_box` (the faults it does not consider nominal): the design of
/// experiments' random part, so case i is a pure function of (seed, i).
pub fn uniform_faults(test_box: &FaultBox, count: usize, seed: u64) -> Vec<FaultVector> {
    if count == 0 {
        return Vec::new();
    }
    let design = Design::new(
        "test",
        test_box.indices().to_vec(),
        test_box.lo().to_vec(),
        test_box.hi().to_vec(),
        vec![Part::Random {
            count: count as u64,
        }],
    )
    .expect("a built box is a valid design box");
    let sampler = design.sampler(seed);
    (0..count as u64)
        .map(|i| sampler.point(i).expect("index inside the design").k)
        .collect()
}

fn names(indices: &[usize]) -> Vec<String> {
    indices.iter().map(|&i| K_NAMES[i].to_string()).collect()
}

fn per_k(estimator: &dyn Estimator, set: &TestSet) -> Result<(PerK, Vec<f64>), EstimateError> {
    let indices = estimator.fault_indices();
    let estimates = estimator.estimate_batch(&set.signals, set.samples)?;
    let stats = per_output_stats(&set.truth, &estimates, indices);
    let map = names(indices)
        .into_iter()
        .zip(stats)
        .map(|(name, s)| {
            let nan = f64::NAN;
            let fallback = ErrorStats {
                count: 0,
                mean: nan,
                std: nan,
                min: nan,
                max: nan,
                max_abs: nan,
                rmse: nan,
            };
            (name, s.unwrap_or(fallback))
        })
        .collect();
    Ok((map, estimates))
}

/// Times one estimate per call over the test signals, on the calling thread.
pub fn latency(estimator: &dyn Estimator, set: &TestSet, repeats: usize) -> Spread {
    let micros: Vec<f64> = (0..set.len())
        .flat_map(|i| call_times_us(estimator, set.signal(i), repeats))
        .collect();
    Spread::of(&micros).unwrap_or(Spread {
        median: f64::NAN,
        max: f64::NAN,
        min: f64::NAN,
    })
}

/// Wall time of each of `repeats` (at least one) estimates of `signal` on this thread, µs.
pub fn call_times_us(estimator: &dyn Estimator, signal: &[f64], repeats: usize) -> Vec<f64> {
    (0..repeats.max(1))
        .map(|_| {
            let start = Instant::now();
            let _ = std::hint::black_box(estimator.estimate(std::hint::black_box(signal)));
            start.elapsed().as_secs_f64() * 1e6
        })
        .collect()
}

/// Runs the whole evaluation of one estimator on the sets `draw_sets` drew from `config`
/// (pre-simulated, so that several networks share them).
pub fn evaluate(
    estimator: &dyn Estimator,
    sim: &Simulator,
    config: &EvalConfig,
    sets: &TestSets,
) -> Result<(Evaluation, ResimulationTraces), EstimateError> {
    let (tests, heldout) = (&sets.tests, &sets.heldout);
    let indices = estimator.fault_indices();
    if indices != sets.test_box.indices() {
        return Err(EstimateError::OtherFaults {
            estimator: names(indices),
            sets: names(sets.test_box.indices()),
        });
    }
    let at_level = |percent| -> Result<_, EstimateError> { estimator.for_noise(percent) };
    let noiseless = at_level(0.0)?;
    let noiseless = noiseless.as_deref().unwrap_or(estimator);
    let (test_stats, estimates) = per_k(noiseless, tests)?;
    let (heldout_stats, heldout_estimates) = if heldout.is_empty() {
        (PerK::new(), Vec::new())
    } else {
        per_k(noiseless, heldout)?
    };
    let robustness = config
        .noise_percent
        .iter()
        .map(|&percent| {
            let noisy = tests.with_noise(percent, config.seed ^ 0x6e6f697365);
            let at_percent = at_level(percent)?;
            Ok(NoiseLevel {
                percent_of_rms: percent,
                per_k: per_k(at_percent.as_deref().unwrap_or(estimator), &noisy)?.0,
            })
        })
        .collect::<Result<_, EstimateError>>()?;
    let (resimulation, traces) = resimulate(sim, tests, indices, &estimates);
    let evaluation = Evaluation {
        method: estimator.name(),
        k_names: names(indices),
        config: config.clone(),
        test_box: sets.test_box.clone(),
        per_k: test_stats,
        heldout: heldout_stats,
        robustness,
        resimulation,
        latency_us: latency(noiseless, tests, config.latency_repeats),
        phase: phase_reading(
            indices,
            &sets.test_box,
            (tests, &estimates),
            (heldout, &heldout_estimates),
        ),
    };
    Ok((evaluation, traces))
}

/// Bins of k6 in [`phase_reading`]'s table.
const PHASE_BINS: usize = 5;

/// k7's errors at large k6 and by k6, when the estimator estimates both.
fn phase_reading(
    indices: &[usize],
    test_box: &FaultBox,
    tests: (&TestSet, &[f64]),
    heldout: (&TestSet, &[f64]),
) -> Option<PhaseReading> {
    let phase = indices.iter().position(|&i| i == PHASE_INDEX)?;
    let modulus = indices.iter().position(|&i| i == MODULUS_INDEX)?;
    let outputs = indices.len();
    // The phase errors of the cases whose true modulus passes `keep`.
    let errors = |(set, estimates): (&TestSet, &[f64]), keep: &dyn Fn(f64) -> bool| {
        let errors: Vec<f64> = set
            .truth
            .chunks(outputs)
            .zip(estimates.chunks(outputs))
            .filter(|(t, _)| keep(t[modulus]))
            .map(|(t, e)| fault_error(PHASE_INDEX, e[phase], t[phase]))
            .collect();
        ErrorStats::of(&errors)
    };
    let large = |k6: f64| k6 >= PHASE_MODULUS_THRESHOLD;
    let (lo, hi) = test_box.interval(MODULUS_INDEX)?;
    let width = (hi - lo) / PHASE_BINS as f64;
    let heldout_by_k6 = (0..PHASE_BINS)
        .map(|b| {
            let last = b + 1 == PHASE_BINS;
            let from = lo + b as f64 * width;
            let to = if last { hi } else { from + width };
            let inside = |k6: f64| k6 >= from && (k6 < to || (last && k6 <= to));
            PhaseBin {
                from,
                to,
                stats: errors(heldout, &inside),
            }
        })
        .collect();
    Some(PhaseReading {
        k6_at_least: PHASE_MODULUS_THRESHOLD,
        tests: errors(tests, &large),
        heldout: errors(heldout, &large),
        heldout_by_k6,
    })
}

/// Simulates the shared test and held-out sets of `config`, the faults of `test_box` drawn
/// uniformly in their intervals, each signal sampling `channels`.
pub fn draw_sets(
    sim: &Simulator,
    channels: &[Channel],
    test_box: &FaultBox,
    config: &EvalConfig,
) -> TestSets {
    let indices = test_box.indices();
    let tests = uniform_faults(test_box, config.tests, config.seed);
    // A different seed stream keeps the held-out set disjoint in draws from the test set.
    let heldout = uniform_faults(
        test_box,
        config.heldout,
        config.seed.wrapping_add(0x9e37_79b9),
    );
    TestSets {
        test_box: test_box.clone(),
        tests: TestSet::simulate(sim, channels, tests, indices),
        heldout: TestSet::simulate(sim, channels, heldout, indices),
    }
}

/// The case with the largest |error| on the worst k, simulated with the true and estimated k.
fn resimulate(
    sim: &Simulator,
    tests: &TestSet,
    indices: &[usize],
    estimates: &[f64],
) -> (Resimulation, ResimulationTraces) {
    let outputs = indices.len();
    let error = |case: usize, o: usize| {
        let at = case * outputs + o;
        fault_error(indices[o], estimates[at], tests.truth[at])
    };
    let (case, output) = (0..tests.len())
        .flat_map(|case| (0..outputs).map(move |o| (case, o)))
        .max_by(|&(a, i), &(b, j)| error(a, i).abs().total_cmp(&error(b, j).abs()))
        .unwrap_or((0, 0));
    let true_k = tests.faults[case];
    let mut estimated = *true_k.values();
    for (o, &index) in indices.iter().enumerate() {
        estimated[index] = estimates[case * outputs + o].clamp(0.0, 1.0);
    }
    let estimated_k = FaultVector::new(estimated).expect("clamped into [0, 1]");
    let (true_signal, true_fine) = sim.run_fine(&true_k);
    let (est_signal, est_fine) = sim.run_fine(&estimated_k);
    let rms_diff = |a: &[f64], b: &[f64]| {
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        rms(&d)
    };
    let report = Resimulation {
        case,
        worst_k: K_NAMES[indices[output]].to_string(),
        error: error(case, output),
        true_k: true_k.values().to_vec(),
        estimated_k: estimated.to_vec(),
        rms_difference_coarse: rms_diff(&true_signal.current, &est_signal.current),
        rms_difference_fine: rms_diff(&true_fine.current, &est_fine.current),
        rms_true_coarse: rms(&true_signal.current),
    };
    let traces = ResimulationTraces {
        t: sim.sample_times(),
        coarse: (true_signal.current, est_signal.current),
        fine: (true_fine, est_fine),
    };
    (report, traces)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Knows the test set: returns each case's truth plus a fixed offset, so the statistics
    /// must show exactly that offset.
    struct Lookup {
        indices: Vec<usize>,
        set: TestSet,
        offset: f64,
    }

    impl Estimator for Lookup {
        fn name(&self) -> String {
            "lookup".into()
        }
        fn fault_indices(&self) -> &[usize] {
            &self.indices
        }
        fn estimate(&self, signal: &[f64]) -> Result<Vec<f64>, EstimateError> {
            let n = self.indices.len();
            let case = (0..self.set.len())
                .find(|&i| self.set.signal(i) == signal)
                .expect("a known signal");
            Ok(self.set.truth[case * n..(case + 1) * n]
                .iter()
                .map(|v| v + self.offset)
                .collect())
        }
    }

    fn paper_box(indices: &[usize]) -> FaultBox {
        FaultBox::uniform(indices, 0.25, 0.75).unwrap()
    }

    #[test]
    fn uniform_faults_are_seeded_and_boxed() {
        let test_box = FaultBox::new(vec![0, 1, 2], vec![0.25, 0.1, 0.5], vec![0.75, 0.2, 0.6]);
        let test_box = test_box.unwrap();
        let a = uniform_faults(&test_box, 50, 9);
        assert_eq!(a, uniform_faults(&test_box, 50, 9));
        assert_ne!(a, uniform_faults(&test_box, 50, 10));
        for k in &a {
            for f in 0..3 {
                let (lo, hi) = test_box.interval(f).unwrap();
                assert!(
                    (lo..=hi).contains(&k.values()[f]),
                    "k{} = {}",
                    f + 1,
                    k.values()[f]
                );
            }
            assert_eq!(k.values()[3..], ema_sim::K_NOMINAL[3..]);
        }
    }

    #[test]
    fn a_constant_offset_shows_in_every_statistic() {
        let sim = Simulator::nominal();
        let indices = vec![0, 1];
        let set = TestSet::simulate(
            &sim,
            &[Channel::I],
            uniform_faults(&paper_box(&indices), 6, 3),
            &indices,
        );
        let lookup = Lookup {
            indices,
            set: set.clone(),
            offset: 0.01,
        };
        let config = EvalConfig {
            tests: 6,
            heldout: 0,
            noise_percent: vec![0.0],
            latency_repeats: 2,
            ..EvalConfig::default()
        };
        let empty = TestSet {
            faults: vec![],
            truth: vec![],
            signals: vec![],
            samples: 100,
            channels: vec![Channel::I],
        };
        let sets = TestSets {
            test_box: paper_box(&[0, 1]),
            tests: set,
            heldout: empty,
        };
        let (evaluation, traces) = evaluate(&lookup, &sim, &config, &sets).unwrap();
        assert_eq!(evaluation.k_names, ["k1", "k2"]);
        for s in evaluation
            .per_k
            .values()
            .chain(evaluation.robustness[0].per_k.values())
        {
            assert_eq!(s.count, 6);
            assert!(
                (s.mean - 0.01).abs() < 1e-12 && s.std < 1e-12 && (s.max_abs - 0.01).abs() < 1e-12
            );
        }
        assert!((evaluation.resimulation.error - 0.01).abs() < 1e-12);
        assert!(evaluation.resimulation.rms_difference_coarse > 0.0);
        assert_eq!(traces.coarse.0.len(), 100);
        assert!(evaluation.latency_us.median > 0.0);
    }

    #[test]
    fn the_phase_is_read_where_the_eccentricity_is_large_and_by_k6() {
        let sim = Simulator::nominal();
        let indices = vec![MODULUS_INDEX, PHASE_INDEX];
        let set = TestSet::simulate(
            &sim,
            &[Channel::I],
            uniform_faults(&paper_box(&indices), 40, 2),
            &indices,
        );
        let lookup = Lookup {
            indices: indices.clone(),
            set: set.clone(),
            offset: 0.02,
        };
        let config = EvalConfig {
            tests: 40,
            heldout: 40,
            noise_percent: vec![],
            latency_repeats: 1,
            ..EvalConfig::default()
        };
        let sets = TestSets {
            test_box: paper_box(&indices),
            tests: set.clone(),
            heldout: set.clone(),
        };
        let (evaluation, _) = evaluate(&lookup, &sim, &config, &sets).unwrap();
        let phase = evaluation.phase.expect("k6 and k7 are both estimated");
        let large = set
            .faults
            .iter()
            .filter(|k| k.values()[MODULUS_INDEX] >= PHASE_MODULUS_THRESHOLD)
            .count();
        assert!(large > 0 && large < 40);
        let tests = phase.tests.unwrap();
        assert_eq!(tests.count, large);
        assert!((tests.mean - 0.02).abs() < 1e-12 && (tests.max_abs - 0.02).abs() < 1e-12);
        assert_eq!(phase.heldout_by_k6.len(), PHASE_BINS);
        let binned: usize = phase
            .heldout_by_k6
            .iter()
            .map(|b| b.stats.map_or(0, |s| s.count))
            .sum();
        assert_eq!(binned, 40, "every held-out case falls in one bin");
        assert_eq!(phase.heldout_by_k6[0].from, 0.25);
        assert_eq!(phase.heldout_by_k6[PHASE_BINS - 1].to, 0.75);
        // Without k6 there is nothing to read k7 against.
        let only_phase = Lookup {
            indices: vec![PHASE_INDEX],
            set: TestSet::simulate(&sim, &[Channel::I], set.faults.clone(), &[PHASE_INDEX]),
            offset: 0.0,
        };
        let sets = TestSets {
            test_box: paper_box(&[PHASE_INDEX]),
            tests: only_phase.set.clone(),
            heldout: only_phase.set.clone(),
        };
        let (evaluation, _) = evaluate(&only_phase, &sim, &config, &sets).unwrap();
        assert!(evaluation.phase.is_none());
        // Sets drawn for other faults than the estimator's are refused, not mixed up.
        let other = TestSets {
            test_box: paper_box(&[0]),
            ..sets
        };
        assert!(matches!(
            evaluate(&only_phase, &sim, &config, &other),
            Err(EstimateError::OtherFaults { .. })
        ));
    }

    #[test]
    fn noise_scales_with_signal_rms_and_is_seeded() {
        let sim = Simulator::nominal();
        let set = TestSet::simulate(
            &sim,
            &[Channel::I],
            uniform_faults(&paper_box(&[0]), 3, 1),
            &[0],
        );
        let a = set.with_noise(1.0, 5);
        assert_eq!(a.signals, set.with_noise(1.0, 5).signals);
        assert_eq!(set.with_noise(0.0, 5).signals, set.signals);
        let diff: Vec<f64> = a
            .signals
            .iter()
            .zip(&set.signals)
            .map(|(x, y)| x - y)
            .collect();
        let ratio = rms(&diff) / rms(&set.signals);
        assert!((0.005..0.02).contains(&ratio), "noise ratio {ratio}");
    }
}
