//! Calibrated uncertainty on every k: split-conformal intervals from held-out simulations at the
//! noise levels a user declares.
//!
//! For each declared noise level, `calibrate` simulates fresh signals with k drawn uniformly in
//! the network's training box (a seed stream of its own, disjoint from the training design and
//! from the evaluation's test sets), adds Gaussian noise of that % of each channel's RMS, and
//! keeps every fault's sorted absolute errors |k̂ − k|. The interval at level L is then
//! k̂ ± the ⌈(n + 1)·L⌉-th smallest of them: for a signal drawn like the calibration signals it
//! covers the true k with probability at least L, whatever the network (split conformal
//! prediction). Between two calibrated levels the half-width is interpolated linearly in the
//! noise; outside them, or for a signal or estimate the network was not trained for, the
//! interval is still given but marked as not calibrated.
//!
//! Why this method: it needs no assumption about the network's errors, which are neither
//! Gaussian nor constant over the box, costs one batch of simulations per level (seconds) and
//! nothing at identification time; the Gauss–Newton (Laplace) covariance would need the
//! Jacobian per signal and assumes the network's own error is negligible, which it is not at
//! low noise.

use crate::evaluate::{EstimateError, Estimator, TestSet, uniform_faults};
use crate::network::Network;
use crate::provenance::CODE_VERSION;
use ema_nn::durable::write_atomic;
use ema_sim::MODEL_VERSION;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The calibration file inside a model folder.
pub const CALIBRATION_FILE: &str = "calibration.json";

/// Version of the calibration file's layout.
pub const FORMAT_VERSION: u32 = 1;

/// The calibration method, as the file names it.
pub const METHOD: &str = "split_conformal_absolute_error";

/// Added to the seed for the calibration's fault draws (disjoint from the evaluation's streams).
const FAULT_STREAM: u64 = 0x6361_6c69_6272_6174;

/// Added to the seed for the calibration's measurement noise.
const NOISE_STREAM: u64 = 0x6e6f_6973_6563_616c;

/// What to calibrate on.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationConfig {
    /// Simulated signals per noise level (the same k for every level).
    pub signals: usize,
    /// Noise levels, % of each channel's RMS.
    pub noise_percent: Vec<f64>,
    /// Seed of the fault draws and the noise.
    pub seed: u64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            // 2,000 left the observed 90 % coverage of one fault 2.3 points off on 4,000 fresh
            // signals (the same k draws at every level make their fluctuations alike); 5,000
            // keep every fault within 1.5 points (README, "Calibrated intervals").
            signals: 5000,
            noise_percent: vec![0.0, 0.5, 1.0, 2.0],
            seed: 0,
        }
    }
}

/// Why a calibration cannot be made, read or used.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// A setting out of range.
    #[error("{name} = {value}: {allowed}")]
    Setting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// The network could not estimate the calibration signals.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// The network's parameters no longer build a simulator.
    #[error(transparent)]
    Network(#[from] crate::network::NetError),
    /// The weights could not be serialised for their checksum.
    #[error(transparent)]
    Model(#[from] ema_nn::NnError),
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a calibration of this layout.
    #[error("{path}: not a calibration file this build reads: {message}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// The file calibrates other weights than the model's.
    #[error(
        "{path} was made for other weights (SHA-256 {found}, the model's is {expected}): run `emaprog calibrate --model DIR` again"
    )]
    OtherModel {
        /// The file.
        path: PathBuf,
        /// The weights it calibrates.
        found: String,
        /// The model's weights.
        expected: String,
    },
}

/// One noise level's errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseCalibration {
    /// Noise, % of each channel's RMS.
    pub noise_percent: f64,
    /// RMS error per fault (output order).
    pub rmse: Vec<f64>,
    /// Mean error k̂ − k per fault.
    pub bias: Vec<f64>,
    /// |k̂ − k| of every calibration signal per fault, ascending.
    pub abs_errors: Vec<Vec<f64>>,
}

/// A network's calibration: what `calibration.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Layout version ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// [`METHOD`].
    pub method: String,
    /// SHA-256 of the weights calibrated.
    pub weights_sha256: String,
    /// Program that made it.
    pub code_version: String,
    /// Simulator equations of the calibration signals.
    pub model_version: String,
    /// Seed of the fault draws and the noise.
    pub seed: u64,
    /// Signals per level.
    pub signals: usize,
    /// The faults, in output order.
    pub faults: Vec<String>,
    /// The calibrated levels, by increasing noise.
    pub levels: Vec<NoiseCalibration>,
}

/// Intervals for one estimate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Intervals {
    /// Central probability of the intervals.
    pub level: f64,
    /// The measurement noise they are for, % of the signal's RMS.
    pub noise_percent: f64,
    /// Lower ends, per fault (output order).
    pub lo: Vec<f64>,
    /// Upper ends.
    pub hi: Vec<f64>,
    /// The estimates' RMS error at that noise, per fault.
    pub std: Vec<f64>,
    /// Whether the noise lies within the calibrated levels (a caller also withdraws this for
    /// a signal or an estimate outside the training range).
    pub calibrated: bool,
}

impl CalibrationConfig {
    fn validate(&self) -> Result<(), CalibrationError> {
        if self.signals < 10 {
            return Err(setting("signals", self.signals, "at least 10 signals"));
        }
        if self.noise_percent.is_empty() {
            return Err(setting("noise_percent", "[]", "at least one noise level"));
        }
        for &p in &self.noise_percent {
            if !(p.is_finite() && (0.0..=50.0).contains(&p)) {
                return Err(setting("noise_percent", p, "a level in [0, 50] %"));
            }
        }
        Ok(())
    }
}

fn setting(
    name: &'static str,
    value: impl std::fmt::Display,
    allowed: impl Into<String>,
) -> CalibrationError {
    CalibrationError::Setting {
        name,
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

/// Calibrates `network` on fresh simulations (see the module documentation).
pub fn calibrate(
    network: &Network,
    config: &CalibrationConfig,
) -> Result<Calibration, CalibrationError> {
    config.validate()?;
    let mut noise = config.noise_percent.clone();
    noise.sort_by(f64::total_cmp);
    noise.dedup();
    let clean = simulate(network, config.signals, config.seed)?;
    let levels = noise
        .iter()
        .map(|&percent| errors_at(network, &clean, percent, config.seed))
        .collect::<Result<_, _>>()?;
    Ok(Calibration {
        format_version: FORMAT_VERSION,
        method: METHOD.into(),
        weights_sha256: network.model.weights_sha256()?,
        code_version: CODE_VERSION.into(),
        model_version: MODEL_VERSION.into(),
        seed: config.seed,
        signals: config.signals,
        faults: network
            .fault_names()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        levels,
    })
}

/// `signals` noiseless signals with k uniform in the network's training box.
fn simulate(network: &Network, signals: usize, seed: u64) -> Result<TestSet, CalibrationError> {
    let sim = network.simulator()?;
    let faults = uniform_faults(
        &network.training_box(),
        signals,
        seed.wrapping_add(FAULT_STREAM),
    );
    Ok(TestSet::simulate(
        &sim,
        network.channels(),
        faults,
        network.fault_indices(),
    ))
}

/// The network's errors on `clean` with `percent` % noise (seeded by `seed`).
fn errors_at(
    network: &Network,
    clean: &TestSet,
    percent: f64,
    seed: u64,
) -> Result<NoiseCalibration, CalibrationError> {
    let set = clean.with_noise(percent, seed.wrapping_add(NOISE_STREAM));
    let estimates = network
        .at_noise_level(percent)?
        .estimate_batch(&set.signals, set.samples)?;
    let outputs = network.fault_indices().len();
    Ok(NoiseCalibration::of(
        percent, &set.truth, &estimates, outputs,
    ))
}

impl NoiseCalibration {
    /// The errors of `estimates` against `truth` (both row-major, `outputs` per signal).
    pub fn of(noise_percent: f64, truth: &[f64], estimates: &[f64], outputs: usize) -> Self {
        let rows = truth.len() / outputs.max(1);
        let error = |r: usize, o: usize| estimates[r * outputs + o] - truth[r * outputs + o];
        let n = rows.max(1) as f64;
        let mut abs_errors = Vec::with_capacity(outputs);
        let mut rmse = Vec::with_capacity(outputs);
        let mut bias = Vec::with_capacity(outputs);
        for o in 0..outputs {
            let errors: Vec<f64> = (0..rows).map(|r| error(r, o)).collect();
            rmse.push((errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt());
            bias.push(errors.iter().sum::<f64>() / n);
            let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
            abs.sort_by(f64::total_cmp);
            abs_errors.push(abs);
        }
        Self {
            noise_percent,
            rmse,
            bias,
            abs_errors,
        }
    }
}

/// The split-conformal half-width at `level` of the ascending absolute errors `sorted`: the
/// ⌈(n + 1)·level⌉-th smallest.
pub fn conformal_half_width(sorted: &[f64], level: f64) -> Result<f64, CalibrationError> {
    check_level(level)?;
    let n = sorted.len();
    let rank = ((n as f64 + 1.0) * level).ceil() as usize;
    if rank > n {
        return Err(setting(
            "level",
            level,
            format!(
                "at most {:.4} with {n} calibration signals (n / (n + 1)); calibrate on more signals for a higher level",
                n as f64 / (n as f64 + 1.0)
            ),
        ));
    }
    Ok(sorted[rank.max(1) - 1])
}

/// Writes `value` as JSON to `path` atomically (a calibration file of a model folder).
pub(crate) fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<(), CalibrationError> {
    let bytes = serde_json::to_vec(value).expect("a calibration always serialises");
    write_atomic(path, &bytes).map_err(|source| CalibrationError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads the calibration file at `path` (`None` if there is none), refusing one whose `layout`
/// is wrong (`Err` says why) or that was made for other weights than `network`'s.
pub(crate) fn load_for_weights<T: serde::de::DeserializeOwned>(
    path: &Path,
    network: &Network,
    layout: impl FnOnce(&T) -> Result<(), String>,
    weights_sha256: impl FnOnce(&T) -> &str,
) -> Result<Option<T>, CalibrationError> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(CalibrationError::Io {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    let malformed = |message: String| CalibrationError::Malformed {
        path: path.to_path_buf(),
        message,
    };
    let value: T = serde_json::from_slice(&bytes).map_err(|e| malformed(e.to_string()))?;
    layout(&value).map_err(malformed)?;
    let expected = network.model.weights_sha256()?;
    let found = weights_sha256(&value);
    if found != expected {
        return Err(CalibrationError::OtherModel {
            path: path.to_path_buf(),
            found: found.to_string(),
            expected,
        });
    }
    Ok(Some(value))
}

/// A level in (0, 1).
pub fn check_level(level: f64) -> Result<(), CalibrationError> {
    if level.is_finite() && level > 0.0 && level < 1.0 {
        Ok(())
    } else {
        Err(setting("level", level, "a probability in (0, 1), e.g. 0.9"))
    }
}

impl Calibration {
    /// The file of the calibration of the model in `dir`.
    pub fn path(dir: &Path) -> PathBuf {
        dir.join(CALIBRATION_FILE)
    }

    /// Writes `dir/calibration.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<(), CalibrationError> {
        save_json(&Self::path(dir), self)
    }

    /// The calibration of `network`, saved in its folder `dir`; `None` if there is none. A file
    /// made for other weights is refused.
    pub fn load(dir: &Path, network: &Network) -> Result<Option<Self>, CalibrationError> {
        let path = Self::path(dir);
        let layout = |c: &Self| {
            if c.format_version == FORMAT_VERSION && c.method == METHOD {
                Ok(())
            } else {
                Err(format!(
                    "format {} / method {:?}",
                    c.format_version, c.method
                ))
            }
        };
        let Some(calibration) =
            load_for_weights(&path, network, layout, |c: &Self| &c.weights_sha256)?
        else {
            return Ok(None);
        };
        calibration
            .check_shape(network)
            .map_err(|message| CalibrationError::Malformed { path, message })?;
        Ok(Some(calibration))
    }

    /// Every level has every fault's errors, by increasing noise.
    fn check_shape(&self, network: &Network) -> Result<(), String> {
        let faults = network.fault_names();
        if self.faults != faults {
            return Err(format!(
                "faults {:?}, the model's are {faults:?}",
                self.faults
            ));
        }
        if self.levels.is_empty() {
            return Err("no noise level".into());
        }
        if self
            .levels
            .windows(2)
            .any(|w| w[0].noise_percent >= w[1].noise_percent)
        {
            return Err("noise levels not in increasing order".into());
        }
        for level in &self.levels {
            let sizes_ok = [level.rmse.len(), level.bias.len(), level.abs_errors.len()]
                .iter()
                .all(|&len| len == faults.len());
            if !sizes_ok || level.abs_errors.iter().any(|e| e.len() != self.signals) {
                return Err(format!(
                    "the {} % level lacks errors of some fault",
                    level.noise_percent
                ));
            }
        }
        Ok(())
    }

    /// The RMS error per fault on noiseless signals (the network's systematic error), if the
    /// calibration has a 0 % level.
    pub fn noiseless_rmse(&self) -> Option<&[f64]> {
        let first = &self.levels[0];
        (first.noise_percent == 0.0).then_some(first.rmse.as_slice())
    }

    /// The calibrated noise levels, %.
    pub fn noise_levels(&self) -> Vec<f64> {
        self.levels.iter().map(|l| l.noise_percent).collect()
    }

    /// Intervals at `level` around the estimates `k` of a signal with `noise_percent` % noise
    /// (the smallest calibrated noise when `None`).
    pub fn intervals(
        &self,
        k: &[f64],
        level: f64,
        noise_percent: Option<f64>,
    ) -> Result<Intervals, CalibrationError> {
        check_level(level)?;
        let noise = noise_percent.unwrap_or(self.levels[0].noise_percent);
        if !(noise.is_finite() && noise >= 0.0) {
            return Err(setting("noise_percent", noise, "a level ≥ 0 %"));
        }
        let (below, above, weight) = self.bracket(noise);
        let mut out = Intervals {
            level,
            noise_percent: noise,
            lo: Vec::with_capacity(k.len()),
            hi: Vec::with_capacity(k.len()),
            std: Vec::with_capacity(k.len()),
            calibrated: self.covers_noise(noise),
        };
        for (o, &estimate) in k.iter().enumerate() {
            let blend = |a: f64, b: f64| a + weight * (b - a);
            let half = blend(
                conformal_half_width(&below.abs_errors[o], level)?,
                conformal_half_width(&above.abs_errors[o], level)?,
            );
            out.lo.push(estimate - half);
            out.hi.push(estimate + half);
            out.std.push(blend(below.rmse[o], above.rmse[o]));
        }
        Ok(out)
    }

    /// Whether `noise` lies within the calibrated levels.
    pub fn covers_noise(&self, noise: f64) -> bool {
        let levels = self.noise_levels();
        let (first, last) = (levels[0], levels[levels.len() - 1]);
        (first - 1e-12..=last + 1e-12).contains(&noise)
    }

    /// The calibrated levels around `noise` and the weight of the upper one (the nearest level
    /// alone outside the calibrated range).
    fn bracket(&self, noise: f64) -> (&NoiseCalibration, &NoiseCalibration, f64) {
        let levels = &self.levels;
        let above = levels.iter().position(|l| l.noise_percent >= noise);
        match above {
            None => (&levels[levels.len() - 1], &levels[levels.len() - 1], 0.0),
            Some(0) => (&levels[0], &levels[0], 0.0),
            Some(i) => {
                let (a, b) = (&levels[i - 1], &levels[i]);
                let weight = (noise - a.noise_percent) / (b.noise_percent - a.noise_percent);
                (a, b, weight)
            }
        }
    }
}

/// The nominal levels of a reliability diagram.
pub const RELIABILITY_LEVELS: [f64; 9] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];

/// Coverage and mean width of intervals at one noise level, per fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Noise, %.
    pub noise_percent: f64,
    /// Fraction of signals whose interval holds the true k, per fault.
    pub coverage: Vec<f64>,
    /// Mean interval width (hi − lo), per fault.
    pub mean_width: Vec<f64>,
    /// The estimates' RMS error, per fault.
    pub rmse: Vec<f64>,
    /// Coverage at each of [`RELIABILITY_LEVELS`] (rows), per fault: the reliability diagram.
    pub reliability: Vec<Vec<f64>>,
}

/// A network's intervals checked on signals they were not calibrated on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntervalCheck {
    /// Central probability of the intervals checked.
    pub level: f64,
    /// Calibration signals per noise level.
    pub calibration_signals: usize,
    /// Checked signals per noise level.
    pub signals: usize,
    /// The faults, in output order.
    pub faults: Vec<String>,
    /// One entry per calibrated noise level.
    pub noise_levels: Vec<Coverage>,
}

/// Checks `calibration`'s intervals at `level` on `signals` fresh simulations per calibrated
/// noise level, faults and noise drawn with `seed` (use another seed than the calibration's).
pub fn check_coverage(
    network: &Network,
    calibration: &Calibration,
    level: f64,
    signals: usize,
    seed: u64,
) -> Result<IntervalCheck, CalibrationError> {
    let fresh = simulate(network, signals, seed)?;
    check_on(network, calibration, &fresh, level, seed)
}

/// Checks `calibration`'s intervals at `level` on the noiseless signals `clean`, with each
/// calibrated level's noise added (seeded by `seed`).
pub fn check_on(
    network: &Network,
    calibration: &Calibration,
    clean: &TestSet,
    level: f64,
    seed: u64,
) -> Result<IntervalCheck, CalibrationError> {
    check_level(level)?;
    let mut noise_levels = Vec::new();
    for calibrated in &calibration.levels {
        let test = errors_at(network, clean, calibrated.noise_percent, seed)?;
        let covered = |level: f64| -> Result<(Vec<f64>, Vec<f64>), CalibrationError> {
            let mut coverage = Vec::new();
            let mut width = Vec::new();
            for (errors, reference) in test.abs_errors.iter().zip(&calibrated.abs_errors) {
                let half = conformal_half_width(reference, level)?;
                let inside = errors.iter().filter(|&&e| e <= half).count();
                coverage.push(inside as f64 / errors.len().max(1) as f64);
                width.push(2.0 * half);
            }
            Ok((coverage, width))
        };
        let (coverage, mean_width) = covered(level)?;
        let reliability = RELIABILITY_LEVELS
            .iter()
            .map(|&nominal| covered(nominal).map(|(c, _)| c))
            .collect::<Result<_, _>>()?;
        noise_levels.push(Coverage {
            noise_percent: test.noise_percent,
            coverage,
            mean_width,
            rmse: test.rmse,
            reliability,
        });
    }
    Ok(IntervalCheck {
        level,
        calibration_signals: calibration.signals,
        signals: clean.len(),
        faults: calibration.faults.clone(),
        noise_levels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian_errors(sigma: f64, n: usize, seed: u64) -> Vec<f64> {
        let mut errors = vec![0.0; n];
        ema_sim::add_measurement_noise(&mut errors, sigma, seed, 0);
        errors
    }

    fn toy(noise: &[(f64, f64)], n: usize) -> Calibration {
        let levels = noise
            .iter()
            .map(|&(percent, sigma)| {
                let errors = gaussian_errors(sigma, n, percent.to_bits());
                let truth = vec![0.5; n];
                let estimates: Vec<f64> = errors.iter().map(|e| 0.5 + e).collect();
                NoiseCalibration::of(percent, &truth, &estimates, 1)
            })
            .collect();
        Calibration {
            format_version: FORMAT_VERSION,
            method: METHOD.into(),
            weights_sha256: String::new(),
            code_version: CODE_VERSION.into(),
            model_version: MODEL_VERSION.into(),
            seed: 0,
            signals: n,
            faults: vec!["k1".into()],
            levels,
        }
    }

    #[test]
    fn intervals_cover_fresh_errors_of_known_noise_at_their_level() {
        let sigma = 0.01;
        let calibration = toy(&[(1.0, sigma)], 2000);
        let fresh = gaussian_errors(sigma, 20_000, 99);
        for level in [0.5, 0.8, 0.9, 0.95] {
            let iv = calibration.intervals(&[0.5], level, Some(1.0)).unwrap();
            let half = iv.hi[0] - 0.5;
            let covered = fresh.iter().filter(|e| e.abs() <= half).count() as f64 / 20_000.0;
            assert!(
                (covered - level).abs() < 0.02,
                "level {level}: covered {covered}"
            );
            // The Gaussian's own quantile: ±1.645σ at 0.9, within the sampling error of 2,000.
            if level == 0.9 {
                assert!((half / sigma - 1.645).abs() < 0.08, "half-width {half}");
            }
            assert!(iv.calibrated);
            assert!((iv.std[0] - sigma).abs() < 0.05 * sigma);
        }
    }

    #[test]
    fn half_widths_follow_the_conformal_rank_and_refuse_levels_past_it() {
        let sorted: Vec<f64> = (1..=9).map(f64::from).collect();
        // ⌈10·0.9⌉ = 9th smallest; ⌈10·0.5⌉ = 5th.
        assert_eq!(conformal_half_width(&sorted, 0.9).unwrap(), 9.0);
        assert_eq!(conformal_half_width(&sorted, 0.5).unwrap(), 5.0);
        let refused = conformal_half_width(&sorted, 0.95).unwrap_err().to_string();
        assert!(refused.contains("at most 0.9000 with 9"), "{refused}");
        for bad in [0.0, 1.0, -0.1, f64::NAN] {
            assert!(conformal_half_width(&sorted, bad).is_err());
        }
    }

    #[test]
    fn noise_between_levels_interpolates_and_outside_is_not_calibrated() {
        let calibration = toy(&[(0.0, 0.01), (1.0, 0.03)], 2000);
        let at = |p: f64| calibration.intervals(&[0.5], 0.9, Some(p)).unwrap();
        let (low, mid, high) = (at(0.0), at(0.5), at(1.0));
        let half = |iv: &Intervals| iv.hi[0] - 0.5;
        assert!((half(&mid) - 0.5 * (half(&low) + half(&high))).abs() < 1e-12);
        assert!(mid.calibrated && low.calibrated && high.calibrated);
        let beyond = at(2.0);
        assert!(!beyond.calibrated);
        assert_eq!(half(&beyond), half(&high));
        // No noise given: the smallest calibrated level.
        let default = calibration.intervals(&[0.5], 0.9, None).unwrap();
        assert_eq!(default.noise_percent, 0.0);
        assert!(calibration.intervals(&[0.5], 0.9, Some(-1.0)).is_err());
    }
}
