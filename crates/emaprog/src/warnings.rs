//! What an answer must say about itself: an estimate outside the physical range or the training
//! box, or a signal unlike any the network was trained on, is reported rather than given with
//! confidence it does not have.

use crate::fault_box::FaultBox;
use crate::network::Network;
use ema_sim::Channel;
use serde::Serialize;
use std::fmt;

/// How far outside the training range a sample may lie before the signal is flagged, as a
/// fraction of its channel's span over the training database (measurement noise of a few % of
/// the signal's RMS stays well inside it).
pub const INPUT_MARGIN: f64 = 0.1;

/// How far an estimate may lie outside the training box before it is flagged, in units of k:
/// the network's own error near the edges is of this order.
pub const BOX_MARGIN: f64 = 0.01;

/// One reason not to take an answer at face value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Warning {
    /// An estimate outside [0, 1], where no fault level exists.
    EstimateOutOfRange {
        /// The fault.
        k: String,
        /// Its estimate.
        value: f64,
    },
    /// An estimate outside the box the network was trained on: an extrapolation.
    EstimateOutsideTrainingBox {
        /// The fault.
        k: String,
        /// Its estimate.
        value: f64,
        /// The training interval of that fault.
        lo: f64,
        /// Its upper end.
        hi: f64,
    },
    /// The network has no calibration, so its estimates come without intervals.
    NotCalibrated,
    /// The declared noise lies outside the levels the intervals were calibrated for.
    NoiseOutsideCalibration {
        /// The declared noise, %.
        noise_percent: f64,
        /// The calibrated levels, %.
        calibrated: Vec<f64>,
    },
    /// Samples of a channel outside the range the training signals covered, by more than
    /// [`INPUT_MARGIN`] of the channel's span.
    InputOutsideTrainingRange {
        /// The channel.
        channel: Channel,
        /// How many of its samples.
        samples: usize,
        /// 0-based index (within the channel) of the sample farthest outside.
        worst_sample: usize,
        /// Its value.
        worst_value: f64,
        /// The training range at that sample.
        training_min: f64,
        /// Its upper end.
        training_max: f64,
    },
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Warning::EstimateOutOfRange { k, value } => write!(
                f,
                "{k} = {value:.5} is outside [0, 1], where fault levels lie: the signal is not one the network can explain"
            ),
            Warning::EstimateOutsideTrainingBox { k, value, lo, hi } => write!(
                f,
                "{k} = {value:.5} lies outside the training box [{lo}, {hi}]: an extrapolation"
            ),
            Warning::NotCalibrated => write!(
                f,
                "the model has no calibration, so no intervals: run `emaprog calibrate --model DIR`"
            ),
            Warning::NoiseOutsideCalibration {
                noise_percent,
                calibrated,
            } => write!(
                f,
                "noise {noise_percent} % lies outside the calibrated levels {calibrated:?} %: the intervals are those of the nearest level and are not calibrated"
            ),
            Warning::InputOutsideTrainingRange {
                channel,
                samples,
                worst_sample,
                worst_value,
                training_min,
                training_max,
            } => write!(
                f,
                "{samples} sample(s) of {channel} lie outside the training signals' range; the worst, sample {worst_sample} = {worst_value:e}, against [{training_min:e}, {training_max:e}]: the estimate cannot be trusted"
            ),
        }
    }
}

impl Warning {
    /// The warning as JSON: its fields, `kind`, and `message` (the sentence printed).
    pub fn to_json(&self) -> serde_json::Value {
        let mut value = serde_json::to_value(self).expect("a warning always serialises");
        value["message"] = serde_json::Value::String(self.to_string());
        value
    }
}

/// Estimates outside [0, 1] or, when the box is known, outside the training box.
pub fn estimate_warnings(
    names: &[&str],
    k: &[f64],
    training_box: Option<&FaultBox>,
) -> Vec<Warning> {
    names
        .iter()
        .zip(k)
        .enumerate()
        .filter_map(|(o, (&name, &value))| {
            if !(0.0..=1.0).contains(&value) {
                return Some(Warning::EstimateOutOfRange {
                    k: name.to_string(),
                    value,
                });
            }
            let (lo, hi) = training_box.map(|b| (b.lo()[o], b.hi()[o]))?;
            (value < lo - BOX_MARGIN || value > hi + BOX_MARGIN).then(|| {
                Warning::EstimateOutsideTrainingBox {
                    k: name.to_string(),
                    value,
                    lo,
                    hi,
                }
            })
        })
        .collect()
}

/// Channels of `signal` (the network's input layout) with samples outside the training range.
pub fn input_warnings(network: &Network, signal: &[f64]) -> Vec<Warning> {
    // A network that reads the noise level is checked on its signal inputs, once it has a level.
    let Ok(model) = network.answering_model() else {
        return Vec::new();
    };
    let scaler = &model.input_scaler;
    let channels = network.channels();
    if signal.len() != scaler.len() || channels.is_empty() {
        return Vec::new();
    }
    let per_channel = signal.len() / channels.len();
    let mut warnings = Vec::new();
    for (c, &channel) in channels.iter().enumerate() {
        let at = c * per_channel..(c + 1) * per_channel;
        let (lo, hi) = (&scaler.x_min[at.clone()], &scaler.x_max[at.clone()]);
        let span = hi.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - lo.iter().copied().fold(f64::INFINITY, f64::min);
        let margin = INPUT_MARGIN * span;
        // How far each sample lies outside its training range, in units of the margin.
        let excess = |n: usize, v: f64| {
            let outside = (lo[n] - v).max(v - hi[n]);
            if outside.is_nan() {
                f64::INFINITY
            } else {
                outside
            }
        };
        let outside: Vec<usize> = (0..per_channel)
            .filter(|&n| excess(n, signal[at.start + n]) > margin)
            .collect();
        let Some(&worst) = outside.iter().max_by(|&&a, &&b| {
            excess(a, signal[at.start + a]).total_cmp(&excess(b, signal[at.start + b]))
        }) else {
            continue;
        };
        warnings.push(Warning::InputOutsideTrainingRange {
            channel,
            samples: outside.len(),
            worst_sample: worst,
            worst_value: signal[at.start + worst],
            training_min: lo[worst],
            training_max: hi[worst],
        });
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_outside_the_range_or_the_box_are_flagged() {
        let training = FaultBox::uniform(&[0, 1, 2], 0.25, 0.75).unwrap();
        let names = ["k1", "k2", "k3"];
        let w = estimate_warnings(&names, &[0.5, -0.64, 0.1], Some(&training));
        assert_eq!(w.len(), 2);
        assert!(matches!(&w[0], Warning::EstimateOutOfRange { k, .. } if k == "k2"));
        assert!(matches!(&w[1], Warning::EstimateOutsideTrainingBox { k, .. } if k == "k3"));
        assert!(w[0].to_string().contains("outside [0, 1]"));
        assert_eq!(w[1].to_json()["kind"], "estimate_outside_training_box");
        // Within the margin of the box's edge, and with no box known, only [0, 1] counts.
        assert!(estimate_warnings(&names, &[0.245, 0.755, 0.5], Some(&training)).is_empty());
        assert!(estimate_warnings(&names, &[0.1, 0.0, 1.0], None).is_empty());
        assert_eq!(
            estimate_warnings(&names, &[f64::NAN, 0.5, 0.5], None).len(),
            1
        );
    }
}
