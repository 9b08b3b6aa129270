//! Identifiability: how precisely the sampled current can determine each k at all, whatever the
//! estimator. At random fault vectors in the box, the signal's sensitivity to each k (central
//! finite differences), the Fisher information under white Gaussian noise of a given % of the
//! signal's RMS, and the Cramér–Rao lower bound on the standard deviation of an unbiased estimate
//! of each k. A network's error near its bound is the signal's limit; far above it, the network's
//! shortfall.
//!
//! The signal is not smooth in k: stick/slip and commutation instants move across sample times,
//! so a very small difference step sees those jumps or nothing at all. The step is therefore a
//! resolution, chosen at the scale of the errors that matter (0.01, the paper's error level), and
//! every analysis also reports the bound at a range of steps around it so its stability is shown.
//!
//! The bound is local information, not learnability: a network interpolates between the signals
//! of its database, which lie a grid spacing apart. The analysis therefore also measures how far
//! the signal is from affine in each k at that spacing H, the *fold ratio*
//! ‖x(k+H) − 2x(k) + x(k−H)‖ / ‖x(k+H) − x(k−H)‖ (each channel weighted by its RMS): 0 for a
//! signal affine in k, about √3 for one whose three values are as unrelated as independent noise.

use crate::evaluate::uniform_faults;
use crate::fault_box::FaultBox;
use crate::model_based::solve_spd;
use crate::network::current_only;
use crate::stats::quantile;
use ema_sim::{Channel, FaultVector, K_NAMES, Sampling, Simulator, rms};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The default difference step, in units of k.
pub const DEFAULT_STEP: f64 = 0.01;
/// The steps of the stability study, as multiples of the chosen step.
pub const STEP_MULTIPLES: [f64; 5] = [0.25, 0.5, 1.0, 2.0, 4.0];
/// The largest step allowed (a quarter of the unit interval).
pub const MAX_STEP: f64 = 0.25;
/// The default spacing of the fold ratio: the paper's 5-level grid over [0.25, 0.75].
pub const DEFAULT_FOLD_SPACING: f64 = 0.125;

/// What to analyse.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// 0-based indices of the faults considered (the rest stay nominal); names (`"k1"`…) in JSON.
    #[serde(with = "fault_names")]
    pub faults: Vec<usize>,
    /// Sampling of the signal (for the record; the model decides).
    pub sampling: Sampling,
    /// The channels of the signal (for the record; the model decides).
    #[serde(default = "current_only")]
    pub channels: Vec<Channel>,
    /// Noise standard deviation, % of each channel's RMS in each signal.
    pub noise_percent: f64,
    /// Random fault vectors.
    pub points: usize,
    /// Seed of the fault vectors.
    pub seed: u64,
    /// Lower edge of the box the fault vectors are drawn from, per fault.
    pub lo: Vec<f64>,
    /// Upper edge of the box, per fault.
    pub hi: Vec<f64>,
    /// Central difference step in k.
    pub step: f64,
    /// Spacing in k of the fold ratio (a design's grid spacing).
    #[serde(default = "default_fold_spacing")]
    pub fold_spacing: f64,
}

impl Settings {
    /// The paper's box at 1 % noise, 200 points, seed 0, the default step.
    pub fn new(faults: Vec<usize>, sampling: Sampling) -> Self {
        Self {
            lo: vec![0.25; faults.len()],
            hi: vec![0.75; faults.len()],
            faults,
            sampling,
            channels: current_only(),
            noise_percent: 1.0,
            points: 200,
            seed: 0,
            step: DEFAULT_STEP,
            fold_spacing: DEFAULT_FOLD_SPACING,
        }
    }

    fn validate(&self) -> Result<(), IdentifiabilityError> {
        let bad = |what: &str, value: String, allowed: &str| {
            Err(IdentifiabilityError::Setting {
                what: what.into(),
                value,
                allowed: allowed.into(),
            })
        };
        let mut sorted = self.faults.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if self.faults.is_empty() || sorted.len() != self.faults.len() {
            return bad(
                "faults",
                format!("{:?}", self.names()),
                "one or more distinct faults of k1..k8",
            );
        }
        if let Some(&i) = self.faults.iter().find(|&&i| i >= K_NAMES.len()) {
            return bad("faults", format!("index {i}"), "k1..k8");
        }
        if !(self.noise_percent.is_finite() && self.noise_percent > 0.0) {
            return bad(
                "noise",
                self.noise_percent.to_string(),
                "a finite percentage > 0",
            );
        }
        if self.points == 0 {
            return bad("points", "0".into(), "at least 1");
        }
        let points_box = self.points_box()?;
        if self.lo.iter().zip(&self.hi).any(|(lo, hi)| lo >= hi) {
            return bad(
                "box",
                points_box.describe(),
                "0 <= lo < hi <= 1 for each fault",
            );
        }
        if !(self.step > 0.0 && self.step <= MAX_STEP) {
            return bad("step", self.step.to_string(), "0 < step <= 0.25");
        }
        if !(self.fold_spacing > 0.0 && self.fold_spacing <= 0.5) {
            return bad(
                "fold spacing",
                self.fold_spacing.to_string(),
                "0 < spacing <= 0.5",
            );
        }
        Ok(())
    }

    /// The box the fault vectors are drawn from.
    pub fn points_box(&self) -> Result<FaultBox, IdentifiabilityError> {
        FaultBox::new(self.faults.clone(), self.lo.clone(), self.hi.clone()).map_err(|e| {
            IdentifiabilityError::Setting {
                what: "box".into(),
                value: e.to_string(),
                allowed: "0 <= lo < hi <= 1, one interval per fault".into(),
            }
        })
    }

    fn names(&self) -> Vec<String> {
        self.faults
            .iter()
            .map(|&i| K_NAMES.get(i).map_or(format!("#{i}"), |n| n.to_string()))
            .collect()
    }
}

fn default_fold_spacing() -> f64 {
    DEFAULT_FOLD_SPACING
}

/// `faults` as the names k1..k8 in files, as indices in code.
mod fault_names {
    use ema_sim::{K_NAMES, fault_index};
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub fn serialize<S: Serializer>(faults: &[usize], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(
            faults
                .iter()
                .map(|&i| K_NAMES.get(i).copied().unwrap_or("?")),
        )
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<usize>, D::Error> {
        let names = Vec::<String>::deserialize(d)?;
        names
            .iter()
            .map(|n| fault_index(n).map_err(D::Error::custom))
            .collect()
    }
}

/// Why an analysis could not run.
#[derive(Debug, thiserror::Error)]
pub enum IdentifiabilityError {
    /// A setting is out of range.
    #[error("identifiability: {what} = {value} is not allowed: {allowed}")]
    Setting {
        /// The setting.
        what: String,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

/// Anything that turns fault vectors into sampled signals (the simulator; a toy model in tests).
pub trait SignalModel: Sync {
    /// Values per signal (all channels).
    fn samples(&self) -> usize;
    /// Channels per signal: each signal is that many equal segments, each with its own noise
    /// level.
    fn channels(&self) -> usize {
        1
    }
    /// The signals of `faults`, row-major (faults × samples).
    fn signals(&self, faults: &[FaultVector]) -> Vec<f64>;
}

impl SignalModel for Simulator {
    fn samples(&self) -> usize {
        self.n_samples()
    }

    fn signals(&self, faults: &[FaultVector]) -> Vec<f64> {
        let mut out = vec![0.0; faults.len() * self.n_samples()];
        self.run_batch_into(faults, &mut out);
        out
    }
}

/// The simulator sampling several channels (§2.7), one after another in each signal.
pub struct Channels<'a> {
    /// The simulator (parameters, command, sampling).
    pub sim: &'a Simulator,
    /// The channels, in order.
    pub channels: &'a [Channel],
}

impl SignalModel for Channels<'_> {
    fn samples(&self) -> usize {
        self.channels.len() * self.sim.n_samples()
    }

    fn channels(&self) -> usize {
        self.channels.len()
    }

    fn signals(&self, faults: &[FaultVector]) -> Vec<f64> {
        let mut out = vec![0.0; faults.len() * self.samples()];
        self.sim
            .run_channels_batch_into(faults, self.channels, &mut out);
        out
    }
}

/// The bound at one difference step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepBound {
    /// The difference step.
    pub step: f64,
    /// Median over the points of the bound per k (`null`: not identifiable at most points).
    pub crb_median: BTreeMap<String, f64>,
}

/// The result (`emaprog identifiability --json` prints it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identifiability {
    /// The settings.
    pub settings: Settings,
    /// Median over the points of the Cramér–Rao bound on the standard deviation of each k.
    pub crb_median: BTreeMap<String, f64>,
    /// Its 90th percentile over the points.
    pub crb_p90: BTreeMap<String, f64>,
    /// Its root mean square over the points: the RMSE over the box that an efficient unbiased
    /// estimator would reach, the yardstick of an estimator's RMSE on signals drawn there.
    #[serde(default)]
    pub crb_rms: BTreeMap<String, f64>,
    /// Median over the points of the signal's sensitivity to each k: the RMS over the samples of
    /// ∂signal/∂k, in the channels' units (A for the currents) per unit of k.
    pub sensitivity_median: BTreeMap<String, f64>,
    /// Points where the Fisher information is singular (some k leaves the signal unchanged, or
    /// two move it alike): their bound is unbounded and counts as +∞ in the quantiles.
    pub singular_points: usize,
    /// The median bound at [`STEP_MULTIPLES`] of the step, to show it does not hang on the step.
    pub step_study: Vec<StepBound>,
    /// Median over the points of each k's fold ratio at the fold spacing (module docs): near 0
    /// the signal is affine in k between neighbouring grid points, near √3 it is folded there.
    #[serde(default)]
    pub fold_median: BTreeMap<String, f64>,
}

impl Identifiability {
    /// Over the step study, the largest ratio of a k's highest median bound to its lowest, and
    /// that k: how much the bound hangs on the difference step.
    pub fn step_sensitivity(&self) -> Option<(f64, String)> {
        self.crb_median
            .keys()
            .map(|k| {
                let bounds = self.step_study.iter().map(|s| s.crb_median[k]);
                let (lo, hi) = bounds.fold((f64::INFINITY, 0.0f64), |(lo, hi), b| {
                    (lo.min(b), hi.max(b))
                });
                (hi / lo, k.clone())
            })
            .max_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// The bound at another noise level: the bound is proportional to the noise.
    pub fn crb_median_at(&self, noise_percent: f64, k: &str) -> Option<f64> {
        let scale = noise_percent / self.settings.noise_percent;
        self.crb_median.get(k).map(|b| b * scale)
    }
}

/// Runs the analysis on `model`.
pub fn analyse(
    model: &dyn SignalModel,
    settings: &Settings,
) -> Result<Identifiability, IdentifiabilityError> {
    settings.validate()?;
    let points = uniform_faults(&settings.points_box()?, settings.points, settings.seed);
    let steps: Vec<f64> = STEP_MULTIPLES
        .iter()
        .map(|m| (m * settings.step).min(MAX_STEP))
        .collect();
    // Per step, per point: the bound and the sensitivity RMS of each fault.
    let per_step: Vec<Vec<PointBound>> = steps
        .iter()
        .map(|&h| point_bounds(model, settings, &points, h))
        .collect();
    let names = settings.names();
    let by_k = |bounds: &[PointBound], q: f64, of: fn(&PointBound) -> &[f64]| {
        quantile_by_k(&names, bounds.iter().map(of), q)
    };
    let folds = fold_ratios(model, settings, &points);
    let chosen = &per_step[STEP_MULTIPLES
        .iter()
        .position(|&m| m == 1.0)
        .expect("1 is listed")];
    Ok(Identifiability {
        settings: settings.clone(),
        crb_median: by_k(chosen, 0.5, |b| &b.crb),
        crb_p90: by_k(chosen, 0.9, |b| &b.crb),
        crb_rms: names
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let column = sorted_column(chosen.iter().map(|b| b.crb.as_slice()), j);
                let mean_square = column.iter().map(|b| b * b).sum::<f64>() / column.len() as f64;
                (name.clone(), mean_square.sqrt())
            })
            .collect(),
        sensitivity_median: by_k(chosen, 0.5, |b| &b.sensitivity_rms),
        singular_points: chosen
            .iter()
            .filter(|b| b.crb.iter().any(|v| v.is_infinite()))
            .count(),
        step_study: steps
            .iter()
            .zip(&per_step)
            .map(|(&step, bounds)| StepBound {
                step,
                crb_median: by_k(bounds, 0.5, |b| &b.crb),
            })
            .collect(),
        fold_median: quantile_by_k(&names, folds.iter().map(Vec::as_slice), 0.5),
    })
}

/// Entry `j` of every point's row, sorted.
fn sorted_column<'a>(rows: impl Iterator<Item = &'a [f64]>, j: usize) -> Vec<f64> {
    let mut values: Vec<f64> = rows.map(|row| row[j]).collect();
    values.sort_by(f64::total_cmp);
    values
}

/// Quantile `q` over the points of each fault's entry, keyed by the fault's name.
fn quantile_by_k<'a>(
    names: &[String],
    rows: impl Iterator<Item = &'a [f64]> + Clone,
    q: f64,
) -> BTreeMap<String, f64> {
    names
        .iter()
        .enumerate()
        .map(|(j, name)| (name.clone(), quantile(&sorted_column(rows.clone(), j), q)))
        .collect()
}

/// Each point's fold ratio per considered fault at `settings.fold_spacing`, narrowed where the
/// point lies closer than that to 0 or 1 so the stencil stays central. +∞ where the fault moves
/// the signal not at all (or sits at 0 or 1, leaving no room for a stencil).
fn fold_ratios(
    model: &dyn SignalModel,
    settings: &Settings,
    points: &[FaultVector],
) -> Vec<Vec<f64>> {
    let d = settings.faults.len();
    let per_point = 1 + 2 * d;
    let (faults, _) = stencil(settings, points, |k| {
        let h = settings.fold_spacing.min(k).min(1.0 - k);
        (k - h, k + h)
    });
    let n = model.samples();
    let segment = n / model.channels().max(1);
    let signals = model.signals(&faults);
    signals
        .chunks(per_point * n)
        .map(|block| {
            let base = &block[..n];
            let weights: Vec<f64> = base.chunks(segment).map(|c| 1.0 / rms(c)).collect();
            (0..d)
                .map(|j| {
                    let down = &block[(1 + 2 * j) * n..(2 + 2 * j) * n];
                    let up = &block[(2 + 2 * j) * n..(3 + 2 * j) * n];
                    let (mut second, mut first) = (0.0, 0.0);
                    for i in 0..n {
                        let w = weights[i / segment];
                        second += (w * (up[i] - 2.0 * base[i] + down[i])).powi(2);
                        first += (w * (up[i] - down[i])).powi(2);
                    }
                    if first > 0.0 {
                        (second / first).sqrt()
                    } else {
                        f64::INFINITY
                    }
                })
                .collect()
        })
        .collect()
}

/// One point's bound and sensitivities, per considered fault.
struct PointBound {
    crb: Vec<f64>,
    sensitivity_rms: Vec<f64>,
}

/// Bounds at every point with difference step `h`, the points simulated in one batch.
fn point_bounds(
    model: &dyn SignalModel,
    settings: &Settings,
    points: &[FaultVector],
    h: f64,
) -> Vec<PointBound> {
    let d = settings.faults.len();
    let per_point = 1 + 2 * d;
    // Central where the box allows; one-sided against k = 0 or 1.
    let (faults, spans) = stencil(settings, points, |k| ((k - h).max(0.0), (k + h).min(1.0)));
    let n = model.samples();
    let segment = n / model.channels().max(1);
    let signals = model.signals(&faults);
    signals
        .chunks(per_point * n)
        .zip(spans.chunks(d))
        .map(|(block, spans)| {
            // Each channel's noise: its share of the base signal's RMS in that channel.
            let sigmas: Vec<f64> = block[..n]
                .chunks(segment)
                .map(|channel| settings.noise_percent / 100.0 * rms(channel))
                .collect();
            let sensitivity: Vec<Vec<f64>> = (0..d)
                .map(|j| {
                    let down = &block[(1 + 2 * j) * n..(2 + 2 * j) * n];
                    let up = &block[(2 + 2 * j) * n..(3 + 2 * j) * n];
                    up.iter()
                        .zip(down)
                        .map(|(u, w)| (u - w) / spans[j])
                        .collect()
                })
                .collect();
            // Whitened by each channel's noise, the Fisher information is SᵀS at unit noise.
            let whitened: Vec<Vec<f64>> = sensitivity
                .iter()
                .map(|s| {
                    s.iter()
                        .enumerate()
                        .map(|(i, v)| v / sigmas[i / segment])
                        .collect()
                })
                .collect();
            PointBound {
                crb: cramer_rao(&whitened, 1.0),
                sensitivity_rms: sensitivity.iter().map(|s| rms(s)).collect(),
            }
        })
        .collect()
}

/// The batch of a difference stencil: each point, then per considered fault the point with that
/// fault at `around(k)`'s lower and upper value; with the spans (upper − lower), point by point.
fn stencil(
    settings: &Settings,
    points: &[FaultVector],
    around: impl Fn(f64) -> (f64, f64),
) -> (Vec<FaultVector>, Vec<f64>) {
    let d = settings.faults.len();
    let mut faults = Vec::with_capacity(points.len() * (1 + 2 * d));
    let mut spans = Vec::with_capacity(points.len() * d);
    for point in points {
        faults.push(*point);
        for &index in &settings.faults {
            let (down, up) = around(point.values()[index]);
            faults.push(with_fault(point, index, down));
            faults.push(with_fault(point, index, up));
            spans.push(up - down);
        }
    }
    (faults, spans)
}

fn with_fault(point: &FaultVector, index: usize, value: f64) -> FaultVector {
    let mut values = *point.values();
    values[index] = value;
    FaultVector::new(values).expect("kept inside [0, 1]")
}

/// The Cramér–Rao bound on each parameter's standard deviation, √diag(F⁻¹) with Fisher
/// information F = SᵀS / σ² for signal sensitivities S (one column per parameter) under white
/// Gaussian noise σ. +∞ for every parameter when F is singular (or σ = 0 makes it infinite).
pub fn cramer_rao(sensitivity: &[Vec<f64>], sigma: f64) -> Vec<f64> {
    let d = sensitivity.len();
    let mut fisher = vec![0.0; d * d];
    for a in 0..d {
        for b in 0..d {
            let dot: f64 = sensitivity[a]
                .iter()
                .zip(&sensitivity[b])
                .map(|(x, y)| x * y)
                .sum();
            fisher[a * d + b] = dot / (sigma * sigma);
        }
    }
    (0..d)
        .map(|j| {
            let unit: Vec<f64> = (0..d).map(|i| f64::from(u8::from(i == j))).collect();
            // A singular F (or a zero σ making it infinite) fails the Cholesky.
            solve_spd(&fisher, &unit, d)
                .map(|column| column[j])
                .filter(|v| v.is_finite() && *v > 0.0)
                .map_or(f64::INFINITY, f64::sqrt)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// y = A·k over the considered faults, plus an offset so the signal's RMS is known.
    struct Linear {
        faults: Vec<usize>,
        a: Vec<Vec<f64>>,
        offset: f64,
    }

    impl SignalModel for Linear {
        fn samples(&self) -> usize {
            self.a[0].len()
        }
        fn signals(&self, faults: &[FaultVector]) -> Vec<f64> {
            faults
                .iter()
                .flat_map(|k| {
                    (0..self.samples()).map(move |t| {
                        self.offset
                            + self
                                .faults
                                .iter()
                                .zip(&self.a)
                                .map(|(&i, col)| col[t] * k.values()[i])
                                .sum::<f64>()
                    })
                })
                .collect()
        }
    }

    #[test]
    fn the_bound_of_a_linear_model_is_its_analytic_value() {
        // Two columns, deliberately correlated, over 4 samples; the offset dominates the RMS so
        // that σ is nearly the same at every point, but the exact σ per point is used below.
        let a = vec![vec![1.0, 2.0, 0.0, 1.0], vec![1.0, 1.0, 1.0, 0.0]];
        let model = Linear {
            faults: vec![0, 3],
            a: a.clone(),
            offset: 10.0,
        };
        let settings = Settings {
            points: 1,
            ..Settings::new(vec![0, 3], Sampling::Point)
        };
        let result = analyse(&model, &settings).unwrap();
        // Analytic: AᵀA = [[6, 3], [3, 3]], det 9, inverse [[3, −3], [−3, 6]] / 9.
        let point = uniform_faults(&FaultBox::uniform(&[0, 3], 0.25, 0.75).unwrap(), 1, 0)[0];
        let base = model.signals(&[point]);
        let sigma = 0.01 * rms(&base);
        let expected = [sigma * (3.0f64 / 9.0).sqrt(), sigma * (6.0f64 / 9.0).sqrt()];
        for (name, want) in ["k1", "k4"].iter().zip(expected) {
            let got = result.crb_median[*name];
            assert!((got - want).abs() < 1e-9 * want, "{name}: {got} vs {want}");
            // Over one point, its RMS is the bound itself.
            assert!((result.crb_rms[*name] - want).abs() < 1e-9 * want);
            // A linear model's derivative does not depend on the step.
            for s in &result.step_study {
                assert!((s.crb_median[*name] - want).abs() < 1e-9 * want);
            }
        }
        assert_eq!(result.singular_points, 0);
        // An affine signal does not fold.
        for name in ["k1", "k4"] {
            assert!(result.fold_median[name].abs() < 1e-9, "{name}");
        }
        // Files name the faults; reading them back gives the same settings.
        let json = serde_json::to_value(&result.settings).unwrap();
        assert_eq!(json["faults"], serde_json::json!(["k1", "k4"]));
        let back: Settings = serde_json::from_value(json).unwrap();
        assert_eq!(back, result.settings);
        // The bound scales with the noise.
        let at_2 = result.crb_median_at(2.0, "k1").unwrap();
        assert!((at_2 - 2.0 * expected[0]).abs() < 1e-9 * expected[0]);
    }

    #[test]
    fn a_fault_that_changes_nothing_is_unbounded() {
        let model = Linear {
            faults: vec![0, 1],
            a: vec![vec![1.0, 2.0, 3.0], vec![0.0, 0.0, 0.0]],
            offset: 1.0,
        };
        let settings = Settings {
            points: 3,
            ..Settings::new(vec![0, 1], Sampling::Point)
        };
        let result = analyse(&model, &settings).unwrap();
        assert_eq!(result.singular_points, 3);
        assert!(result.crb_median["k1"].is_infinite());
        assert!(result.fold_median["k2"].is_infinite());
    }

    /// y = offset + Σ a·k² over the considered faults.
    struct Quadratic {
        faults: Vec<usize>,
        a: Vec<f64>,
    }

    impl SignalModel for Quadratic {
        fn samples(&self) -> usize {
            self.a.len()
        }
        fn signals(&self, faults: &[FaultVector]) -> Vec<f64> {
            faults
                .iter()
                .flat_map(|k| {
                    let square: f64 = self.faults.iter().map(|&i| k.values()[i].powi(2)).sum();
                    self.a.iter().map(move |a| 1.0 + a * square)
                })
                .collect()
        }
    }

    #[test]
    fn the_fold_ratio_of_a_parabola_is_its_analytic_value() {
        // Second difference 2aH², central first difference 4aHk: the ratio is H / (2k).
        let model = Quadratic {
            faults: vec![1, 2],
            a: vec![0.5, -2.0, 1.0],
        };
        for spacing in [0.125, 0.05] {
            let settings = Settings {
                points: 1,
                fold_spacing: spacing,
                ..Settings::new(vec![1, 2], Sampling::Point)
            };
            let result = analyse(&model, &settings).unwrap();
            let point = uniform_faults(&settings.points_box().unwrap(), 1, 0)[0];
            for (name, index) in [("k2", 1), ("k3", 2)] {
                let want = spacing / (2.0 * point.values()[index]);
                let got = result.fold_median[name];
                assert!(
                    (got - want).abs() < 1e-9,
                    "{name} at {spacing}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn bad_settings_are_named() {
        let sim = Simulator::nominal();
        let base = Settings::new(vec![0, 1], Sampling::Point);
        for (settings, what) in [
            (
                Settings {
                    noise_percent: 0.0,
                    ..base.clone()
                },
                "noise",
            ),
            (
                Settings {
                    points: 0,
                    ..base.clone()
                },
                "points",
            ),
            (
                Settings {
                    step: 0.5,
                    ..base.clone()
                },
                "step",
            ),
            (
                Settings {
                    fold_spacing: 0.0,
                    ..base.clone()
                },
                "fold spacing",
            ),
            (
                Settings {
                    faults: vec![1, 1],
                    ..base.clone()
                },
                "faults",
            ),
            (
                Settings {
                    lo: vec![0.8; base.faults.len()],
                    ..base.clone()
                },
                "box",
            ),
            (
                Settings {
                    hi: vec![0.75],
                    ..base.clone()
                },
                "box",
            ),
        ] {
            let message = analyse(&sim, &settings).unwrap_err().to_string();
            assert!(message.contains(what), "{message}");
        }
    }
}
