//! Calibrated RUL intervals, learnt on simulated runs to failure: the estimator's mean error by
//! estimate, taken off the estimates before they are tracked ([`EstimateCorrection`]), then a
//! split-conformal stretch of the tracker's intervals about their median.
//!
//! The tracker's posterior intervals assume that a track scatters about its growth law. An
//! estimator's error is not like that: its bias moves smoothly with k, so the track bends where
//! the fault does not, and the intervals come out too narrow (90 % intervals covering 45–70 %
//! of the true RULs on the simple case). Measured on scenarios with known truth, the ratio by
//! which each interval must be stretched about its median to cover the truth is a conformal
//! score; its ⌈(n + 1)·level⌉-th smallest value stretches every later interval so that, on runs
//! like the calibration's, the intervals cover at the stated level.
//!
//! A tracker's interval says how well the history pins its growth law down, not how far the true
//! track may bend away from that law beyond the history; that error grows with the RUL itself.
//! So before the stretch each side's half-width gets a [`RelativeSpread`] in quadrature, a
//! fraction of the median RUL that may grow with the RUL over the history's span: of those of
//! [`relative_spreads`], the one whose stretched intervals cover the runs of each growth law at
//! each λ most evenly. On the simple case's runs the tracker's intervals alone, stretched to cover
//! 90 % of them all, covered the linear runs in 100 % and the power-law ones in 77 %.
//!
//! Before the stretch, the tracks' curvature prior is chosen on the same runs: the one of
//! [`CURVATURE_PRIORS`] under which the most predictions are within ±α of the true RUL (the
//! field's α-λ accuracy). How much faults bend per cycle² is a property of the fleet the runs
//! simulate, which no single history shows well: over half a life an exponential track bends by
//! about one estimator standard deviation.

use super::correction::EstimateCorrection;
use super::growth::{CurvaturePrior, RelativeSpread, RulPrediction};
use super::metrics::{Prediction, alpha_lambda_hit};
use super::{
    EvaluationSettings, PrognosisError, ScenarioEvaluation, Settings, evaluate_estimates,
    scenario_estimates,
};
use crate::calibration::{CalibrationError, conformal_half_width, load_for_weights, save_json};
use crate::evaluate::Estimator;
use crate::network::Network;
use crate::provenance::CODE_VERSION;
use ema_data::scenario::{GrowthLaw, Scenarios};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file in a model folder that holds its RUL interval calibration.
pub const RUL_CALIBRATION_FILE: &str = "rul_calibration.json";

const FORMAT_VERSION: u32 = 4;
const METHOD: &str =
    "estimate_correction_curvature_prior_relative_spread_then_split_conformal_interval_stretch";

/// The curvature priors a calibration chooses among: the weak one (chosen on a tie), then
/// standard deviations of q from 1e-7 to 1e-3 k per cycle² in half decades, which bend a track
/// by 0.1 over lives of about 1,000 to 10 cycles.
pub const CURVATURE_PRIORS: [CurvaturePrior; 10] = [
    CurvaturePrior::Weak,
    CurvaturePrior::PerCycleSquared(1e-7),
    CurvaturePrior::PerCycleSquared(3.162_277_660_168_379_5e-7),
    CurvaturePrior::PerCycleSquared(1e-6),
    CurvaturePrior::PerCycleSquared(3.162_277_660_168_379_5e-6),
    CurvaturePrior::PerCycleSquared(1e-5),
    CurvaturePrior::PerCycleSquared(3.162_277_660_168_379_5e-5),
    CurvaturePrior::PerCycleSquared(1e-4),
    CurvaturePrior::PerCycleSquared(3.162_277_660_168_379_5e-4),
    CurvaturePrior::PerCycleSquared(1e-3),
];

/// The fractions of the median RUL a relative spread may have ...
const SPREAD_FRACTIONS: [f64; 7] = [0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0];
/// ... and its horizon exponents: 0.5 widens an interval twice as much, relative to its RUL, at a
/// crossing four history spans ahead as at one a span ahead.
const HORIZON_EXPONENTS: [f64; 3] = [0.0, 0.25, 0.5];

/// The relative spreads a calibration chooses among, in order (the first is chosen on a tie):
/// none (the tracker's intervals alone), then every fraction at each horizon exponent in turn.
pub fn relative_spreads() -> Vec<RelativeSpread> {
    let mut spreads = vec![RelativeSpread::NONE];
    for horizon_exponent in HORIZON_EXPONENTS {
        spreads.extend(SPREAD_FRACTIONS.map(|fraction| RelativeSpread {
            fraction,
            horizon_exponent,
        }));
    }
    spreads
}

/// How much a network's RUL intervals are stretched about their median, and what that was
/// learnt from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RulCalibration {
    /// Layout of this file.
    pub format_version: u32,
    /// How the stretch was computed.
    pub method: String,
    /// SHA-256 of the weights whose predictions were calibrated.
    pub weights_sha256: String,
    /// The program that calibrated them.
    pub code_version: String,
    /// The fault level whose crossing ends the life.
    pub threshold: f64,
    /// Central probability of the intervals.
    pub level: f64,
    /// The stretch about the median (1: the tracker's own intervals).
    pub scale: f64,
    /// The spread added in quadrature to each side of every interval before the stretch, chosen
    /// among [`relative_spreads`] (absent from files of format 3, which are refused by their
    /// format).
    #[serde(default)]
    pub relative_spread: RelativeSpread,
    /// The stretch and coverage under each spread of [`relative_spreads`].
    #[serde(default)]
    pub relative_spreads_tried: Vec<SpreadScore>,
    /// The estimator's mean error by estimate, taken off the estimates before the stretch was
    /// learnt (and before every calibrated prediction).
    pub estimate_correction: EstimateCorrection,
    /// The tracks' curvature prior, chosen on the runs before the stretch was learnt (absent
    /// from files of format 2, which are refused by their format).
    #[serde(default)]
    pub curvature_prior: CurvaturePrior,
    /// The α-λ accuracy on the runs under each prior of [`CURVATURE_PRIORS`].
    #[serde(default)]
    pub curvature_priors_tried: Vec<CurvatureScore>,
    /// Predictions the stretch was learnt from (every scenario at every λ).
    pub predictions: usize,
    /// The coverage of the unstretched intervals on those predictions.
    pub raw_coverage: f64,
    /// The scenario files, with their growth law, seed and noise.
    pub sources: Vec<CalibrationSource>,
}

/// How well the predictions on the calibration runs did under one curvature prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvatureScore {
    /// The prior.
    pub prior: CurvaturePrior,
    /// The fraction of predictions (every scenario at every λ) within ±α of the true RUL.
    pub alpha_lambda_accuracy: f64,
}

/// The intervals on the calibration runs under one relative spread, each stretched to cover
/// them all at the level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpreadScore {
    /// The spread added in quadrature to each side.
    pub relative_spread: RelativeSpread,
    /// The conformal stretch under it.
    pub scale: f64,
    /// The largest gap between the level and the coverage of the predictions of one growth law
    /// at one λ (the spread with the smallest is chosen).
    pub largest_coverage_gap: f64,
    /// The mean width of the finite intervals, in cycles.
    pub mean_width: f64,
}

/// One scenario file a calibration was learnt from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSource {
    /// Where it was read (as given).
    pub file: String,
    /// Its growth law.
    pub law: String,
    /// Its seed.
    pub seed: u64,
    /// Its measurement noise, % of the signal's RMS.
    pub noise_percent: f64,
    /// Its scenarios.
    pub scenarios: usize,
}

/// The conformal score of one prediction: the smallest stretch of its interval about the median,
/// each side widened by `spread`, that covers the true RUL (∞ when no crossing was predicted).
/// Scored histories begin at cycle 0, so the prediction's cycle is its history's span.
pub fn stretch_needed(prediction: &Prediction, eol: f64, spread: RelativeSpread) -> f64 {
    let truth = eol - prediction.cycle;
    let Some(median) = prediction.median else {
        return f64::INFINITY;
    };
    let lo = prediction.lo.unwrap_or(median);
    let hi = prediction.hi.unwrap_or(f64::INFINITY);
    let side = |gap: f64, half: f64| {
        if gap <= 0.0 {
            0.0
        } else if half > 0.0 {
            gap / half
        } else {
            f64::INFINITY
        }
    };
    let s = spread.cycles(median, prediction.cycle);
    let half = |h: f64| h.hypot(s);
    side(median - truth, half(median - lo)).max(side(truth - median, half(hi - median)))
}

impl RulCalibration {
    /// Learns, from `runs` (each a scenario file and where it came from), `network`'s mean
    /// error by estimate, then the stretch of its intervals from its predictions on the same
    /// runs with that correction, made with `settings` but the tracker's own intervals.
    pub fn learn(
        network: &Network,
        runs: &[(&Scenarios, String)],
        settings: &EvaluationSettings,
    ) -> Result<Self, PrognosisError> {
        let mut settings = settings.clone();
        settings.prognosis.interval_scale = 1.0;
        settings.prognosis.estimate_correction = None;
        settings.prognosis.validate()?;
        // Only the predictions at each λ are scored here; the horizon's series (the fewest
        // points it allows) would cost most of each evaluation.
        settings.predictions = 2;
        // Each run is estimated once: the raw estimates teach the correction, then are
        // corrected and scored.
        let estimates = runs
            .iter()
            .map(|(scenarios, _)| scenario_estimates(network, scenarios))
            .collect::<Result<Vec<_>, _>>()?;
        let estimate_correction =
            learn_correction(network, runs, &estimates, settings.prognosis.threshold);
        settings.prognosis.estimate_correction = Some(estimate_correction.clone());
        let evaluate_all = |settings: &EvaluationSettings| {
            runs.iter()
                .zip(&estimates)
                .map(|((scenarios, _), e)| {
                    evaluate_estimates(network.fault_indices(), scenarios, e.clone(), settings)
                })
                .collect::<Result<Vec<ScenarioEvaluation>, _>>()
        };
        // The first prior that scores best, with its predictions.
        let mut best: Option<(f64, CurvaturePrior, Vec<ScenarioEvaluation>)> = None;
        let mut curvature_priors_tried = Vec::with_capacity(CURVATURE_PRIORS.len());
        for prior in CURVATURE_PRIORS {
            settings.prognosis.curvature_prior = prior;
            let evaluations = evaluate_all(&settings)?;
            let accuracy = alpha_lambda_accuracy(&evaluations, settings.alpha);
            curvature_priors_tried.push(CurvatureScore {
                prior,
                alpha_lambda_accuracy: accuracy,
            });
            if best.as_ref().is_none_or(|(top, ..)| accuracy > *top) {
                best = Some((accuracy, prior, evaluations));
            }
        }
        let (_, curvature_prior, evaluations) = best.expect("CURVATURE_PRIORS is not empty");
        let predictions = run_predictions(runs, &evaluations);
        let level = settings.prognosis.level;
        // The conformal rank ⌈(n + 1)·level⌉ must be at most n (level < 1: validated).
        let needed = (1..)
            .find(|&n: &usize| ((n as f64 + 1.0) * level).ceil() as usize <= n)
            .expect("a level below 1 has a rank within n for some n");
        if predictions.len() < needed {
            return Err(PrognosisError::TooFewToCalibrate {
                predictions: predictions.len(),
                needed,
                level,
            });
        }
        let relative_spreads_tried = relative_spreads()
            .into_iter()
            .map(|spread| score_spread(&predictions, spread, level))
            .collect::<Result<Vec<_>, _>>()?;
        // The first spread whose intervals cover the laws and λs most evenly.
        let chosen = relative_spreads_tried
            .iter()
            .reduce(|best, s| {
                if s.largest_coverage_gap < best.largest_coverage_gap {
                    s
                } else {
                    best
                }
            })
            .expect("there are relative spreads to try");
        let (scale, relative_spread) = (chosen.scale, chosen.relative_spread);
        if !scale.is_finite() {
            return Err(PrognosisError::Setting {
                name: "level",
                value: level,
                allowed: "a level at which the calibration runs' intervals can cover (too many predicted no crossing; calibrate on longer runs)",
            });
        }
        let covered = predictions
            .iter()
            .filter(|p| stretch_needed(&p.prediction, p.eol, RelativeSpread::NONE) <= 1.0)
            .count();
        let calibration = Self {
            format_version: FORMAT_VERSION,
            method: METHOD.into(),
            weights_sha256: network
                .model
                .weights_sha256()
                .map_err(|e| PrognosisError::Calibration(e.into()))?,
            code_version: CODE_VERSION.to_string(),
            threshold: settings.prognosis.threshold,
            level,
            scale,
            relative_spread,
            relative_spreads_tried,
            estimate_correction,
            curvature_prior,
            curvature_priors_tried,
            predictions: predictions.len(),
            raw_coverage: covered as f64 / predictions.len().max(1) as f64,
            sources: runs
                .iter()
                .map(|(s, file)| CalibrationSource {
                    file: file.clone(),
                    law: s.spec.law.to_string(),
                    seed: s.spec.seed,
                    noise_percent: s.spec.noise_percent,
                    scenarios: s.spec.scenarios,
                })
                .collect(),
        };
        Ok(calibration)
    }

    /// The α-λ accuracy on the calibration runs with `prior` (0 for one not tried).
    pub fn accuracy_of(&self, prior: CurvaturePrior) -> f64 {
        self.curvature_priors_tried
            .iter()
            .find(|s| s.prior == prior)
            .map_or(0.0, |s| s.alpha_lambda_accuracy)
    }

    /// The largest gap between the level and one law's coverage at one λ on the calibration
    /// runs with `relative_spread` (1 for one not tried).
    pub fn coverage_gap_of(&self, relative_spread: RelativeSpread) -> f64 {
        self.relative_spreads_tried
            .iter()
            .find(|s| s.relative_spread == relative_spread)
            .map_or(1.0, |s| s.largest_coverage_gap)
    }

    /// The file of the RUL calibration of the model in `dir`.
    pub fn path(dir: &Path) -> PathBuf {
        dir.join(RUL_CALIBRATION_FILE)
    }

    /// Writes `dir/rul_calibration.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<(), CalibrationError> {
        save_json(&Self::path(dir), self)
    }

    /// The RUL calibration of `network` in its folder `dir`; `None` if there is none. A file made
    /// for other weights is refused.
    pub fn load(dir: &Path, network: &Network) -> Result<Option<Self>, CalibrationError> {
        let layout = |c: &Self| {
            if c.format_version != FORMAT_VERSION || c.method != METHOD {
                Err(format!(
                    "format {} (method {:?}) where this build reads format {FORMAT_VERSION}: \
                     calibrate again (emaprog prognose --model DIR --calibrate RUNS.parquet)",
                    c.format_version, c.method
                ))
            } else if !(c.scale.is_finite() && c.scale > 0.0) {
                Err(format!("scale {}", c.scale))
            } else if !c.relative_spread.is_valid() {
                Err(format!("relative spread {:?}", c.relative_spread))
            } else if !c.curvature_prior.is_valid() {
                Err(format!("curvature prior {:?}", c.curvature_prior))
            } else {
                c.estimate_correction.check(&network.fault_names())
            }
        };
        load_for_weights(&Self::path(dir), network, layout, |c: &Self| {
            &c.weights_sha256
        })
    }

    /// Whether the calibration applies to predictions at this threshold and level (it was
    /// learnt at one of each).
    pub fn applies_to(&self, threshold: f64, level: f64) -> bool {
        self.threshold == threshold && self.level == level
    }

    /// Makes `settings` predict as calibrated: the estimates corrected, the tracks' prior set, the
    /// intervals widened and stretched.
    pub fn apply_to(&self, settings: &mut Settings) {
        settings.interval_scale = self.scale;
        settings.relative_spread = self.relative_spread;
        settings.estimate_correction = Some(self.estimate_correction.clone());
        settings.curvature_prior = self.curvature_prior;
    }
}

/// One prediction on a calibration run, with what it is grouped and scored by.
struct RunPrediction {
    /// The run's growth law.
    law: GrowthLaw,
    /// Which of the evaluation's λ it was made at.
    lambda: usize,
    prediction: Prediction,
    /// The run's end of life.
    eol: f64,
}

/// Every prediction at the λ of `evaluations` (one per run of `runs`).
fn run_predictions(
    runs: &[(&Scenarios, String)],
    evaluations: &[ScenarioEvaluation],
) -> Vec<RunPrediction> {
    runs.iter()
        .zip(evaluations)
        .flat_map(|((scenarios, _), e)| {
            e.per_scenario.iter().flat_map(move |s| {
                s.at_lambda
                    .iter()
                    .enumerate()
                    .map(move |(lambda, &prediction)| RunPrediction {
                        law: scenarios.spec.law,
                        lambda,
                        prediction,
                        eol: s.eol,
                    })
            })
        })
        .collect()
}

/// The conformal stretch at `level` of `predictions` under `relative_spread`, and how evenly the
/// stretched intervals cover each growth law at each λ.
fn score_spread(
    predictions: &[RunPrediction],
    relative_spread: RelativeSpread,
    level: f64,
) -> Result<SpreadScore, PrognosisError> {
    let scores: Vec<f64> = predictions
        .iter()
        .map(|p| stretch_needed(&p.prediction, p.eol, relative_spread))
        .collect();
    let mut sorted = scores.clone();
    sorted.sort_by(f64::total_cmp);
    let scale = conformal_half_width(&sorted, level).map_err(PrognosisError::Calibration)?;
    // (covered, predictions) per law and λ.
    let mut groups: Vec<((GrowthLaw, usize), (usize, usize))> = Vec::new();
    for (p, &score) in predictions.iter().zip(&scores) {
        let key = (p.law, p.lambda);
        let at = match groups.iter().position(|(k, _)| *k == key) {
            Some(i) => i,
            None => {
                groups.push((key, (0, 0)));
                groups.len() - 1
            }
        };
        let (covered, total) = &mut groups[at].1;
        *covered += usize::from(score <= scale);
        *total += 1;
    }
    let largest_coverage_gap = groups
        .iter()
        .map(|(_, (covered, total))| (*covered as f64 / *total as f64 - level).abs())
        .fold(0.0, f64::max);
    let widths: Vec<f64> = predictions
        .iter()
        .filter_map(|p| {
            let Prediction { median, lo, hi, .. } = p.prediction;
            let rul = RulPrediction { median, lo, hi }.stretched(
                scale,
                relative_spread,
                p.prediction.cycle,
            );
            Some(rul.hi? - rul.lo?).filter(|w| w.is_finite())
        })
        .collect();
    Ok(SpreadScore {
        relative_spread,
        scale,
        largest_coverage_gap,
        mean_width: widths.iter().sum::<f64>() / widths.len().max(1) as f64,
    })
}

/// The fraction of all predictions at the λ of `evaluations` within ±`alpha` of the true RUL.
fn alpha_lambda_accuracy(evaluations: &[ScenarioEvaluation], alpha: f64) -> f64 {
    let hits: Vec<bool> = evaluations
        .iter()
        .flat_map(|e| &e.per_scenario)
        .flat_map(|s| {
            s.at_lambda
                .iter()
                .map(|p| alpha_lambda_hit(p, s.eol, alpha))
        })
        .collect();
    hits.iter().filter(|&&hit| hit).count() as f64 / hits.len().max(1) as f64
}

/// `network`'s mean error by estimate (`estimates`: its own, one block per run) on the cycles of
/// `runs` before each run's end of life.
fn learn_correction(
    network: &Network,
    runs: &[(&Scenarios, String)],
    estimates: &[Vec<f64>],
    threshold: f64,
) -> EstimateCorrection {
    let n = network.fault_indices().len();
    let per_scenario = runs.iter().zip(estimates).flat_map(|((s, _), e)| {
        (0..s.spec.scenarios).map(move |i| {
            let rows = s.rows_of(i);
            (&e[rows.start * n..rows.end * n], &s.k[rows])
        })
    });
    EstimateCorrection::learn(&network.training_box(), per_scenario, threshold)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(cycle: f64, median: f64, lo: f64, hi: f64) -> Prediction {
        Prediction {
            cycle,
            median: Some(median),
            lo: Some(lo),
            hi: Some(hi),
        }
    }

    #[test]
    fn the_stretch_needed_is_the_gap_over_the_half_width_on_the_truths_side() {
        // End of life 200, prediction at cycle 100: the true RUL is 100.
        assert_eq!(
            stretch_needed(&at(100.0, 90.0, 80.0, 95.0), 200.0, RelativeSpread::NONE),
            2.0
        );
        assert_eq!(
            stretch_needed(&at(100.0, 120.0, 110.0, 150.0), 200.0, RelativeSpread::NONE),
            2.0
        );
        assert_eq!(
            stretch_needed(&at(100.0, 100.0, 90.0, 110.0), 200.0, RelativeSpread::NONE),
            0.0
        );
        assert!(stretch_needed(&at(100.0, 95.0, 90.0, 110.0), 200.0, RelativeSpread::NONE) < 1.0);
        // An open upper end covers any later truth; no predicted crossing covers none.
        let open = Prediction {
            hi: None,
            ..at(100.0, 50.0, 40.0, 0.0)
        };
        assert_eq!(stretch_needed(&open, 200.0, RelativeSpread::NONE), 0.0);
        let none = Prediction {
            median: None,
            lo: None,
            hi: None,
            cycle: 100.0,
        };
        assert_eq!(
            stretch_needed(&none, 200.0, RelativeSpread::NONE),
            f64::INFINITY
        );
        // A relative spread widens the side in quadrature: gap 10 over √(5² + (0.1·90)²).
        let spread = RelativeSpread {
            fraction: 0.1,
            horizon_exponent: 0.0,
        };
        let widened = stretch_needed(&at(100.0, 90.0, 80.0, 95.0), 200.0, spread);
        assert!((widened - 10.0 / 106f64.sqrt()).abs() < 1e-12, "{widened}");
    }

    /// Predictions of median 100 cycles whose true RUL is off by up to ±10 % on both laws, with
    /// tracker half-widths `half`.
    fn off_by_ten_percent(law: GrowthLaw, half: f64) -> Vec<RunPrediction> {
        (0..40)
            .map(|i| {
                let error = 10.0 * (i as f64 + 0.5) / 40.0 * if i % 2 == 0 { 1.0 } else { -1.0 };
                RunPrediction {
                    law,
                    lambda: 0,
                    prediction: at(0.0, 100.0, 100.0 - half, 100.0 + half),
                    eol: 100.0 + error,
                }
            })
            .collect()
    }

    #[test]
    fn a_relative_spread_evens_out_the_coverage_of_laws_whose_tracker_intervals_differ() {
        // The same relative errors, but the tracker is sure of one law (±1) and not of the
        // other (±10): stretched alone to cover 90 % of all, its intervals cover every run of the
        // unsure law and 80 % of the sure one's.
        let mut predictions = off_by_ten_percent(GrowthLaw::Linear, 1.0);
        predictions.extend(off_by_ten_percent(GrowthLaw::Power, 10.0));
        let alone = score_spread(&predictions, RelativeSpread::NONE, 0.9).unwrap();
        let fraction = RelativeSpread {
            fraction: 1.0,
            horizon_exponent: 0.0,
        };
        let spread = score_spread(&predictions, fraction, 0.9).unwrap();
        assert!(alone.largest_coverage_gap >= 0.09, "{alone:?}");
        assert!(spread.largest_coverage_gap < 0.03, "{spread:?}");
        // Both cover 90 % of all predictions; the spread's intervals are ±(9 to 10) cycles.
        assert!((spread.scale * 100.0 - 9.0).abs() < 1.0, "{spread:?}");
        assert!(spread.mean_width < alone.mean_width, "{spread:?} {alone:?}");
    }
}
