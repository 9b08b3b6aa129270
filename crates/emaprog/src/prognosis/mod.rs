//! From fault estimates over flights to a prognosis: each fault's track fitted on a growth law,
//! the cycle at which it is predicted to cross a threshold, and the field's metrics of such
//! predictions.

pub mod calibration;
pub mod correction;
pub mod growth;
pub mod metrics;

use crate::evaluate::{EstimateError, Estimator};
use crate::network::Network;
use crate::warnings::{Warning, estimate_warnings, input_warnings};
use correction::EstimateCorrection;
use ema_data::history::History;
use ema_data::scenario::Scenarios;
use ema_sim::K_NAMES;
use growth::{CurvaturePrior, GrowthError, GrowthFit, RelativeSpread, RulPrediction};
use metrics::Prediction;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Why a prognosis cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum PrognosisError {
    /// A setting out of range.
    #[error("{name} = {value}: {allowed}")]
    Setting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// Signals of another length than the network reads.
    #[error("the history's signals have {got} values; the network reads {expected}")]
    SignalWidth {
        /// Values per signal in the history.
        got: usize,
        /// Values per signal the network reads.
        expected: usize,
    },
    /// Scenarios simulated with other settings than the network's training data.
    #[error(
        "the scenarios were simulated with {what} {found}, the network was trained on {expected}"
    )]
    Mismatch {
        /// The setting.
        what: &'static str,
        /// The scenarios'.
        found: String,
        /// The network's.
        expected: String,
    },
    /// The network could not estimate a signal.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// The RUL intervals could not be calibrated, or their calibration read.
    #[error(transparent)]
    Calibration(#[from] crate::calibration::CalibrationError),
    /// Too few scored predictions for a conformal stretch at the level.
    #[error(
        "{predictions} scored predictions cannot calibrate {level} intervals (at least {needed}): calibrate on more scenarios, or on longer ones"
    )]
    TooFewToCalibrate {
        /// Predictions scored (three per scored scenario).
        predictions: usize,
        /// Predictions the level needs.
        needed: usize,
        /// The level.
        level: f64,
    },
    /// A fault's track could not be fitted.
    #[error("{fault}: {source}")]
    Track {
        /// The fault.
        fault: &'static str,
        /// Why.
        source: GrowthError,
    },
}

/// How tracks are turned into predictions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Settings {
    /// The level whose crossing ends the useful life (the paper's "act" zone starts at 0.7).
    pub threshold: f64,
    /// Central probability of the RUL intervals.
    pub level: f64,
    /// How far ahead a crossing is looked for, in multiples of the history's length.
    pub horizon_factor: f64,
    /// The estimates' standard deviation assumed at least (k units); the tracks' own scatter
    /// takes over when it is larger.
    pub sigma_floor: f64,
    /// The network's systematic error per fault (its RMS error on noiseless signals over the
    /// training box, from its calibration), in the network's output order: each RUL draw
    /// crosses a threshold shifted by this much times a standard normal, since a bias that
    /// moves smoothly with k goes into the fitted track, not into its scatter. `None`: no shift.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub systematic_std: Option<Vec<f64>>,
    /// Every RUL interval is stretched about its median by this factor: the conformal stretch
    /// of a [`calibration::RulCalibration`] (1: the tracker's posterior intervals as they are).
    pub interval_scale: f64,
    /// Before the stretch, each side of every RUL interval gets this spread in quadrature (learnt
    /// with the RUL calibration; none: the tracker's spread alone).
    #[serde(default)]
    pub relative_spread: RelativeSpread,
    /// The estimator's mean error by estimate, taken off every estimate before it is tracked
    /// (learnt with the RUL calibration; `None`: the estimates as they are).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimate_correction: Option<EstimateCorrection>,
    /// The prior of every track's curvature (learnt with the RUL calibration; the weak one
    /// without).
    #[serde(default)]
    pub curvature_prior: CurvaturePrior,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            threshold: 0.7,
            level: 0.9,
            horizon_factor: 10.0,
            sigma_floor: 1e-3,
            systematic_std: None,
            interval_scale: 1.0,
            relative_spread: RelativeSpread::NONE,
            estimate_correction: None,
            curvature_prior: CurvaturePrior::Weak,
        }
    }
}

impl Settings {
    /// `rul`, after a history of `span` cycles, as these settings predict it: widened by the
    /// relative spread, then stretched.
    fn widened(&self, rul: RulPrediction, span: f64) -> RulPrediction {
        rul.stretched(self.interval_scale, self.relative_spread, span)
    }

    /// Takes the estimate correction, if any, off `estimates` (row-major, a column per fault).
    fn correct(&self, estimates: &mut [f64]) {
        if let Some(c) = &self.estimate_correction {
            c.apply(estimates);
        }
    }

    fn validate(&self) -> Result<(), PrognosisError> {
        let bad = |name, value, allowed| {
            Err(PrognosisError::Setting {
                name,
                value,
                allowed,
            })
        };
        if !(self.threshold > 0.0 && self.threshold <= 1.0) {
            return bad("threshold", self.threshold, "a fault level in (0, 1]");
        }
        if !(self.level > 0.0 && self.level < 1.0) {
            return bad("level", self.level, "a probability in (0, 1)");
        }
        if !(self.horizon_factor.is_finite() && self.horizon_factor > 0.0) {
            return bad("horizon_factor", self.horizon_factor, "a finite number > 0");
        }
        if !(self.sigma_floor.is_finite() && self.sigma_floor > 0.0) {
            return bad("sigma_floor", self.sigma_floor, "a finite number > 0");
        }
        if !(self.interval_scale.is_finite() && self.interval_scale > 0.0) {
            return bad("interval_scale", self.interval_scale, "a finite number > 0");
        }
        let spread = self.relative_spread;
        for (name, value) in [
            ("relative_spread.fraction", spread.fraction),
            ("relative_spread.horizon_exponent", spread.horizon_exponent),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(name, value, "a finite number ≥ 0");
            }
        }
        for &s in self.systematic_std.iter().flatten() {
            if !(s.is_finite() && s >= 0.0) {
                return bad("systematic_std", s, "finite numbers ≥ 0");
            }
        }
        if let CurvaturePrior::PerCycleSquared(std) = self.curvature_prior
            && !self.curvature_prior.is_valid()
        {
            return bad(
                "curvature_prior",
                std,
                "a standard deviation per cycle² finite and > 0",
            );
        }
        Ok(())
    }
}

/// One fault's state and predicted crossing.
#[derive(Debug, Clone, Serialize)]
pub struct FaultPrognosis {
    /// The fault's name.
    pub k: &'static str,
    /// The fitted level at the last cycle.
    pub k_now: f64,
    /// The fitted growth rate at the last cycle, k per cycle.
    pub rate: f64,
    /// Cycles after the last one until the threshold (`None`: not predicted to cross within the
    /// horizon).
    pub rul_cycles: Option<RulPrediction>,
    /// The estimates' standard deviation the fit used.
    pub sigma: f64,
    /// The network's systematic error the RUL draws allowed for (0: none).
    pub systematic_std: f64,
    /// Posterior probability that the track bends (the curved law).
    pub curvature_probability: f64,
    /// The estimate at every cycle, for plots.
    #[serde(skip)]
    pub track: Vec<f64>,
    #[serde(skip)]
    fit: GrowthFit,
}

/// The fault predicted to cross first and when.
#[derive(Debug, Clone, Serialize)]
pub struct FirstCrossing {
    /// Its name.
    pub k: &'static str,
    /// Cycles until the first crossing of any fault: the minimum over faults of each draw.
    pub rul_cycles: RulPrediction,
}

/// A history's prognosis.
#[derive(Debug, Clone, Serialize)]
pub struct Prognosis {
    /// The history's cycles.
    pub cycles: Vec<u64>,
    /// The settings used.
    pub settings: Settings,
    /// Per fault, in the network's output order.
    pub per_k: Vec<FaultPrognosis>,
    /// The fault predicted to cross first (`None` if none is predicted to cross).
    pub first: Option<FirstCrossing>,
    /// What `identify` would have warned of, cycle by cycle, one entry per fault or channel.
    #[serde(skip)]
    pub warnings: Vec<HistoryWarning>,
}

/// One of `identify`'s warnings, raised at some cycles of a history.
#[derive(Debug, Clone)]
pub struct HistoryWarning {
    /// The first cycle that raised it (its numbers are that cycle's).
    pub first_cycle: u64,
    /// How many cycles raised it.
    pub cycles: usize,
    /// The warning at the first cycle.
    pub warning: Warning,
}

impl HistoryWarning {
    /// The warning's JSON (`kind`, `message`, its numbers) with `first_cycle` and `cycles`.
    pub fn to_json(&self) -> serde_json::Value {
        let mut value = self.warning.to_json();
        value["first_cycle"] = self.first_cycle.into();
        value["cycles"] = self.cycles.into();
        value
    }
}

/// The warnings of every cycle, one entry per kind and fault or channel, in order of first
/// appearance.
fn history_warnings(
    network: &Network,
    history: &History,
    estimates: &[f64],
) -> Vec<HistoryWarning> {
    let names = network.fault_names();
    let training_box = network.training_box();
    let width = history.signal_width();
    let mut grouped: Vec<(String, HistoryWarning)> = Vec::new();
    for (row, &cycle) in history.cycles.iter().enumerate() {
        let signal = &history.signals[row * width..(row + 1) * width];
        let k = &estimates[row * names.len()..(row + 1) * names.len()];
        let raised = input_warnings(network, signal)
            .into_iter()
            .chain(estimate_warnings(&names, k, Some(&training_box)));
        for warning in raised {
            let subject = match &warning {
                Warning::EstimateOutOfRange { k, .. } => format!("range {k}"),
                Warning::EstimateOutsideTrainingBox { k, .. } => format!("box {k}"),
                Warning::InputOutsideTrainingRange { channel, .. } => format!("input {channel}"),
                Warning::NotCalibrated | Warning::NoiseOutsideCalibration { .. } => {
                    "calibration".into()
                }
            };
            match grouped.iter_mut().find(|(s, _)| *s == subject) {
                Some((_, entry)) => entry.cycles += 1,
                None => grouped.push((
                    subject,
                    HistoryWarning {
                        first_cycle: cycle,
                        cycles: 1,
                        warning,
                    },
                )),
            }
        }
    }
    grouped.into_iter().map(|(_, w)| w).collect()
}

impl FaultPrognosis {
    /// The fitted level at `cycle`.
    pub fn level_at(&self, cycle: f64) -> f64 {
        self.fit.level_at(cycle)
    }
}

/// Identifies every cycle of `history` with `network` (at the history's noise level, if it reads
/// the level: [`Network::at_noise_level`]), fits each fault's track and predicts its crossing of
/// the threshold.
pub fn prognose(
    network: &Network,
    history: &History,
    settings: &Settings,
) -> Result<Prognosis, PrognosisError> {
    settings.validate()?;
    let width = network.signal_width();
    if history.signal_width() != width {
        return Err(PrognosisError::SignalWidth {
            got: history.signal_width(),
            expected: width,
        });
    }
    let mut estimates = network.estimate_batch(&history.signals, width)?;
    // The warnings judge the network's own answers, before any correction.
    let warnings = history_warnings(network, history, &estimates);
    settings.correct(&mut estimates);
    let cycles: Vec<f64> = history.cycles.iter().map(|&c| c as f64).collect();
    let (per_k, first) = predict(network.fault_indices(), &cycles, &estimates, settings)?;
    Ok(Prognosis {
        cycles: history.cycles.clone(),
        settings: settings.clone(),
        per_k,
        first,
        warnings,
    })
}

/// Fits the tracks (`estimates` row-major: one row per cycle, one column per fault of `faults`)
/// and predicts each crossing and the first.
fn predict(
    faults: &[usize],
    cycles: &[f64],
    estimates: &[f64],
    settings: &Settings,
) -> Result<(Vec<FaultPrognosis>, Option<FirstCrossing>), PrognosisError> {
    let n = faults.len();
    if let Some(systematic) = &settings.systematic_std
        && systematic.len() != n
    {
        return Err(PrognosisError::Setting {
            name: "systematic_std",
            value: systematic.len() as f64,
            allowed: "one value per fault the network estimates",
        });
    }
    let last = cycles[cycles.len() - 1];
    let span = last - cycles[0];
    let horizon = settings.horizon_factor * (cycles.len() as f64);
    let mut per_k = Vec::with_capacity(n);
    let mut first_draws: Option<Vec<f64>> = None;
    for (j, &fault) in faults.iter().enumerate() {
        let name = K_NAMES[fault];
        let track: Vec<f64> = estimates.iter().skip(j).step_by(n).copied().collect();
        let fit = GrowthFit::fit(
            cycles,
            &track,
            settings.sigma_floor,
            settings.curvature_prior,
        )
        .map_err(|source| PrognosisError::Track {
            fault: name,
            source,
        })?;
        let systematic = settings.systematic_std.as_ref().map_or(0.0, |s| s[j]);
        let draws = fit.crossing_draws(settings.threshold, systematic, horizon, fault as u64);
        first_draws = Some(match first_draws {
            None => draws.clone(),
            Some(min) => min.iter().zip(&draws).map(|(a, b)| a.min(*b)).collect(),
        });
        let rul = settings.widened(RulPrediction::of(draws, settings.level), span);
        per_k.push(FaultPrognosis {
            k: name,
            k_now: fit.level_at(last),
            rate: fit.rate_at(last),
            rul_cycles: rul.median.is_some().then_some(rul),
            sigma: fit.sigma(),
            systematic_std: systematic,
            curvature_probability: fit.curvature_probability(),
            track,
            fit,
        });
    }
    let first = per_k
        .iter()
        .filter_map(|p| p.rul_cycles.and_then(|r| r.median).map(|m| (m, p.k)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, k)| FirstCrossing {
            k,
            rul_cycles: settings.widened(
                RulPrediction::of(first_draws.unwrap_or_default(), settings.level),
                span,
            ),
        });
    Ok((per_k, first))
}

/// How scenarios are scored.
#[derive(Debug, Clone, Serialize)]
pub struct EvaluationSettings {
    /// The prognosis settings.
    pub prognosis: Settings,
    /// α of the α-λ accuracy and the prognostic horizon.
    pub alpha: f64,
    /// The λ at which α-λ accuracy, relative accuracy and coverage are read.
    pub lambdas: Vec<f64>,
    /// The first prediction is made after this many cycles of history.
    pub first_prediction: usize,
    /// Predictions per scenario for the prognostic horizon (evenly spaced from the first
    /// prediction to the end of life).
    pub predictions: usize,
}

impl Default for EvaluationSettings {
    fn default() -> Self {
        Self {
            prognosis: Settings::default(),
            alpha: 0.2,
            lambdas: vec![0.25, 0.5, 0.75],
            first_prediction: 10,
            predictions: 40,
        }
    }
}

/// One scenario's truth and predictions of the first crossing.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioScore {
    /// The scenario's number.
    pub scenario: usize,
    /// The first cycle at which a true level reached the threshold.
    pub eol: f64,
    /// The fault that truly crossed first.
    pub first_fault: &'static str,
    /// The predictions of the first crossing, in cycle order.
    pub predictions: Vec<Prediction>,
    /// The prediction at each λ.
    pub at_lambda: Vec<Prediction>,
    /// Prognostic horizon (cycles before the end of life), if any.
    pub horizon: Option<f64>,
}

/// The field's metrics at one λ over all scored scenarios.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LambdaMetrics {
    /// λ.
    pub lambda: f64,
    /// Fraction of scenarios whose median RUL lies within ±α of the truth.
    pub alpha_lambda_accuracy: f64,
    /// Mean relative accuracy of the predictions of a crossing.
    pub relative_accuracy: f64,
    /// Scenarios whose prediction was of no crossing within the horizon (left out of the
    /// relative accuracy, and misses of the α-λ accuracy).
    #[serde(default)]
    pub no_crossing_predicted: usize,
    /// Fraction of scenarios whose RUL interval contains the truth.
    pub interval_coverage: f64,
    /// Mean width of the RUL intervals, cycles (scenarios with an open interval left out).
    pub mean_interval_width: f64,
}

/// The evaluation over a scenario file.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioEvaluation {
    /// The settings.
    pub settings: EvaluationSettings,
    /// Scenarios in the file.
    pub scenarios: usize,
    /// Scenarios scored (those in which a fault crossed the threshold after the first
    /// prediction).
    pub scored: usize,
    /// Metrics per λ.
    pub per_lambda: Vec<LambdaMetrics>,
    /// Median prognostic horizon as a fraction of the end of life (0 where there is none).
    pub median_horizon_fraction: f64,
    /// Every scored scenario.
    pub per_scenario: Vec<ScenarioScore>,
}

/// Scores `network`'s prognosis of the first crossing on every scenario of a file.
pub fn evaluate(
    network: &Network,
    scenarios: &Scenarios,
    settings: &EvaluationSettings,
) -> Result<ScenarioEvaluation, PrognosisError> {
    settings.prognosis.validate()?;
    let estimates = scenario_estimates(network, scenarios)?;
    evaluate_estimates(network.fault_indices(), scenarios, estimates, settings)
}

/// `network`'s own estimates of every row of a scenario file (row-major, a column per fault),
/// once the file is checked to be simulated like the network's training data; a network that
/// reads the noise level reads the file's.
fn scenario_estimates(
    network: &Network,
    scenarios: &Scenarios,
) -> Result<Vec<f64>, PrognosisError> {
    check_compatible(network, scenarios)?;
    let network = network
        .at_noise_level(scenarios.spec.noise_percent)
        .map_err(EstimateError::from)?;
    let width = network.signal_width();
    Ok(network.estimate_batch(&scenarios.signals, width)?)
}

/// [`evaluate`] from the network's own estimates of the file's rows (`settings` validated by
/// the caller): the estimates are corrected as `settings` says, then every scenario scored.
fn evaluate_estimates(
    faults: &[usize],
    scenarios: &Scenarios,
    mut estimates: Vec<f64>,
    settings: &EvaluationSettings,
) -> Result<ScenarioEvaluation, PrognosisError> {
    settings.prognosis.correct(&mut estimates);
    let n = faults.len();
    let per_scenario: Vec<ScenarioScore> = (0..scenarios.spec.scenarios)
        .into_par_iter()
        .map(|s| {
            let rows = scenarios.rows_of(s);
            let truth = &scenarios.k[rows.clone()];
            let est = &estimates[rows.start * n..rows.end * n];
            score_scenario(s, faults, truth, est, settings)
        })
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .flatten()
        .collect();
    Ok(summarise(scenarios.spec.scenarios, per_scenario, settings))
}

fn check_compatible(network: &Network, scenarios: &Scenarios) -> Result<(), PrognosisError> {
    let (id, spec) = (&network.identity, &scenarios.spec);
    let checks = [
        (
            "parameters (hash)",
            spec.params.hash(),
            id.params_hash.clone(),
        ),
        ("command", spec.command.label(), id.command.label()),
        (
            "sampling",
            spec.sampling.to_string(),
            id.sampling.to_string(),
        ),
        (
            "channels",
            ema_sim::Channel::join(&spec.channels),
            ema_sim::Channel::join(&id.channels),
        ),
    ];
    for (what, found, expected) in checks {
        if found != expected {
            return Err(PrognosisError::Mismatch {
                what,
                found,
                expected,
            });
        }
    }
    Ok(())
}

/// One scenario's predictions of the first crossing (`None` when no fault of the network crosses
/// after the first prediction).
fn score_scenario(
    scenario: usize,
    faults: &[usize],
    truth: &[[f64; ema_sim::N_FAULTS]],
    estimates: &[f64],
    settings: &EvaluationSettings,
) -> Result<Option<ScenarioScore>, PrognosisError> {
    let threshold = settings.prognosis.threshold;
    let crossing = truth
        .iter()
        .enumerate()
        .find_map(|(c, k)| faults.iter().find(|&&f| k[f] >= threshold).map(|&f| (c, f)));
    let Some((eol, first_fault)) = crossing else {
        return Ok(None);
    };
    let start = settings.first_prediction.max(3);
    if eol <= start {
        return Ok(None);
    }
    let n = faults.len();
    let prediction_at = |cycle: usize| -> Result<Prediction, PrognosisError> {
        let cycles: Vec<f64> = (0..=cycle).map(|c| c as f64).collect();
        let (_, first) = predict(
            faults,
            &cycles,
            &estimates[..(cycle + 1) * n],
            &settings.prognosis,
        )?;
        let rul = first.map(|f| f.rul_cycles);
        Ok(Prediction {
            cycle: cycle as f64,
            median: rul.and_then(|r| r.median),
            lo: rul.and_then(|r| r.lo),
            hi: rul.and_then(|r| r.hi),
        })
    };
    // Evenly spaced from the first prediction to the cycle before the end of life.
    let count = settings.predictions.max(2);
    let last = eol - 1;
    let mut predicted: Vec<usize> = (0..count)
        .map(|i| start + ((last - start) as f64 * i as f64 / (count - 1) as f64).round() as usize)
        .collect();
    predicted.dedup();
    let eol = eol as f64;
    let predictions = predicted
        .into_iter()
        .map(prediction_at)
        .collect::<Result<Vec<_>, _>>()?;
    let at_lambda = settings
        .lambdas
        .iter()
        .map(|&l| prediction_at(metrics::lambda_cycle(start as f64, eol, l).floor() as usize))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Some(ScenarioScore {
        scenario,
        eol,
        first_fault: K_NAMES[first_fault],
        horizon: metrics::prognostic_horizon(&predictions, eol, settings.alpha),
        predictions,
        at_lambda,
    }))
}

fn summarise(
    scenarios: usize,
    per_scenario: Vec<ScenarioScore>,
    settings: &EvaluationSettings,
) -> ScenarioEvaluation {
    let count = per_scenario.len().max(1) as f64;
    let per_lambda = settings
        .lambdas
        .iter()
        .enumerate()
        .map(|(i, &lambda)| {
            let at = |s: &ScenarioScore| (s.at_lambda[i], s.eol);
            let fraction = |hit: &dyn Fn(&Prediction, f64) -> bool| {
                per_scenario
                    .iter()
                    .map(at)
                    .filter(|(p, eol)| hit(p, *eol))
                    .count() as f64
                    / count
            };
            let widths: Vec<f64> = per_scenario
                .iter()
                .filter_map(|s| Some(s.at_lambda[i].hi? - s.at_lambda[i].lo?))
                .collect();
            let ras: Vec<f64> = per_scenario
                .iter()
                .filter_map(|s| metrics::relative_accuracy(&s.at_lambda[i], s.eol))
                .collect();
            LambdaMetrics {
                lambda,
                alpha_lambda_accuracy: fraction(&|p, eol| {
                    metrics::alpha_lambda_hit(p, eol, settings.alpha)
                }),
                relative_accuracy: if ras.is_empty() {
                    f64::NAN
                } else {
                    ras.iter().sum::<f64>() / ras.len() as f64
                },
                no_crossing_predicted: per_scenario.len() - ras.len(),
                interval_coverage: fraction(&metrics::interval_covers),
                mean_interval_width: widths.iter().sum::<f64>() / widths.len().max(1) as f64,
            }
        })
        .collect();
    let mut horizons: Vec<f64> = per_scenario
        .iter()
        .map(|s| s.horizon.map_or(0.0, |h| h / s.eol))
        .collect();
    horizons.sort_by(f64::total_cmp);
    ScenarioEvaluation {
        settings: settings.clone(),
        scenarios,
        scored: per_scenario.len(),
        per_lambda,
        median_horizon_fraction: crate::stats::quantile(&horizons, 0.5),
        per_scenario,
    }
}

/// The chart of a prognosis: each fault's estimates, its fitted law carried on to its predicted
/// crossing, the threshold, and the first crossing's interval drawn along the threshold.
pub fn chart(prognosis: &Prognosis) -> crate::plot::Chart {
    use crate::plot::{Chart, Mark, Series};
    let cycles: Vec<f64> = prognosis.cycles.iter().map(|&c| c as f64).collect();
    let last = cycles[cycles.len() - 1];
    let mut series = Vec::new();
    let mut right = last;
    for p in &prognosis.per_k {
        series.push(Series::new(
            format!("{} estimate", p.k),
            &cycles,
            &p.track,
            Mark::Dots,
        ));
        let end = last + p.rul_cycles.and_then(|r| r.median).unwrap_or(0.0);
        right = right.max(end);
        let fitted: Vec<f64> = (0..=100)
            .map(|i| cycles[0] + (end - cycles[0]) * i as f64 / 100.0)
            .collect();
        let levels: Vec<f64> = fitted.iter().map(|&c| p.level_at(c)).collect();
        series.push(Series::new(
            format!("{} fitted law", p.k),
            &fitted,
            &levels,
            Mark::Line,
        ));
    }
    let threshold = prognosis.settings.threshold;
    if let Some(first) = &prognosis.first {
        let lo = last + first.rul_cycles.lo.unwrap_or(0.0);
        let hi = last + first.rul_cycles.hi.unwrap_or(right - last);
        right = right.max(hi);
        let level = (prognosis.settings.level * 100.0).round();
        series.push(Series::new(
            format!("first crossing ({}), {level} % interval", first.k),
            &[lo, hi],
            &[threshold, threshold],
            Mark::LineWithDots,
        ));
    }
    series.push(Series::new(
        "threshold",
        &[cycles[0], right],
        &[threshold, threshold],
        Mark::Line,
    ));
    Chart {
        title: "Fault tracks and predicted crossings".into(),
        x_label: "flight cycle".into(),
        y_label: "k".into(),
        series,
    }
}

/// The α-λ cone of a scenario evaluation: every scenario's median predicted RUL against the time
/// of the prediction, both as fractions of that scenario's end of life, with the true RUL
/// (1 − t) and the ±α cone around it.
pub fn cone_chart(evaluation: &ScenarioEvaluation) -> crate::plot::Chart {
    use crate::plot::{Chart, Mark, Series};
    let alpha = evaluation.settings.alpha;
    let points: Vec<(f64, f64)> = evaluation
        .per_scenario
        .iter()
        .flat_map(|s| {
            s.predictions.iter().filter_map(move |p| {
                let rul = p.median.filter(|m| m.is_finite())?;
                Some((p.cycle / s.eol, rul / s.eol))
            })
        })
        .collect();
    let (t, rul): (Vec<f64>, Vec<f64>) = points.into_iter().unzip();
    let edge = |scale: f64| (vec![0.0, 1.0], vec![scale, 0.0]);
    let line = |name: String, (x, y): (Vec<f64>, Vec<f64>)| Series::new(name, &x, &y, Mark::Line);
    Chart {
        title: format!(
            "α-λ cone: median predicted RUL of the first crossing, {} scenarios",
            evaluation.scored
        ),
        x_label: "time of the prediction [fraction of the end of life]".into(),
        y_label: "RUL [fraction of the end of life]".into(),
        series: vec![
            Series::new("median predictions", &t, &rul, Mark::Dots),
            line("true RUL".into(), edge(1.0)),
            line(format!("+{alpha} cone"), edge(1.0 + alpha)),
            line(format!("−{alpha} cone"), edge(1.0 - alpha)),
        ],
    }
}
