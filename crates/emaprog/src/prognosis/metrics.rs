//! The prognostics field's metrics of a remaining-useful-life predictor (Saxena et al., "Metrics
//! for offline evaluation of prognostic performance", 2010; NASA's Prognostics Metrics Library):
//! α-λ accuracy, prognostic horizon, relative accuracy and interval coverage.
//!
//! One scenario is a run to failure: the true end of life `eol` (the cycle at which the true k
//! first reaches the threshold) and, at a series of prediction cycles, predicted RULs. The true
//! RUL at cycle t is `eol − t`.

use serde::Serialize;

/// One prediction of a run: at `cycle`, the predicted RUL (cycles after `cycle`) and its
/// interval. `None` stands for "not predicted to fail within the horizon".
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Prediction {
    /// The cycle at which the prediction was made (the last cycle of the history it saw).
    pub cycle: f64,
    /// Median predicted RUL.
    pub median: Option<f64>,
    /// Lower end of the predicted RUL's interval.
    pub lo: Option<f64>,
    /// Upper end of the predicted RUL's interval.
    pub hi: Option<f64>,
}

/// The cycle at fraction `lambda` of the way from `start` (the first prediction) to `eol`.
pub fn lambda_cycle(start: f64, eol: f64, lambda: f64) -> f64 {
    start + lambda * (eol - start)
}

/// α-λ accuracy of one prediction: whether the median lies within ±α of the true RUL
/// `eol − prediction.cycle` (relative bounds that narrow as the end of life nears).
pub fn alpha_lambda_hit(prediction: &Prediction, eol: f64, alpha: f64) -> bool {
    let truth = eol - prediction.cycle;
    prediction
        .median
        .is_some_and(|m| (1.0 - alpha) * truth <= m && m <= (1.0 + alpha) * truth)
}

/// Relative accuracy of one prediction: 1 − |r* − r̂| / r* (1 is perfect); `None` for a
/// prediction of no failure, which has no error to measure (counted apart).
pub fn relative_accuracy(prediction: &Prediction, eol: f64) -> Option<f64> {
    let truth = eol - prediction.cycle;
    prediction.median.map(|m| 1.0 - (truth - m).abs() / truth)
}

/// Whether the prediction's interval contains the true RUL (an open upper end counts as ∞).
pub fn interval_covers(prediction: &Prediction, eol: f64) -> bool {
    let truth = eol - prediction.cycle;
    let lo = prediction.lo.unwrap_or(f64::INFINITY);
    let hi = prediction.hi.unwrap_or(f64::INFINITY);
    lo <= truth && truth <= hi
}

/// Prognostic horizon: `eol − t_i`, where t_i is the first prediction cycle from which on every
/// prediction's median lies within the constant α-bounds `r* ± α·eol` (`predictions` in cycle
/// order). `None` if even the last prediction is outside. Saxena's definition takes the first
/// entry into the bounds; requiring the predictions to stay inside is the stricter, commoner
/// reading and does not reward a lucky early guess.
pub fn prognostic_horizon(predictions: &[Prediction], eol: f64, alpha: f64) -> Option<f64> {
    let inside = |p: &Prediction| {
        let truth = eol - p.cycle;
        p.median.is_some_and(|m| (m - truth).abs() <= alpha * eol)
    };
    let first_of_last_run = predictions
        .iter()
        .rposition(|p| !inside(p))
        .map_or(0, |i| i + 1);
    predictions.get(first_of_last_run).map(|p| eol - p.cycle)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(cycle: f64, median: f64) -> Prediction {
        Prediction {
            cycle,
            median: Some(median),
            lo: Some(median - 10.0),
            hi: Some(median + 10.0),
        }
    }

    #[test]
    fn alpha_lambda_against_hand_computed_values() {
        // End of life 300, prediction at 150: truth 150, bounds [120, 180] at α = 0.2.
        assert!(alpha_lambda_hit(&at(150.0, 120.0), 300.0, 0.2));
        assert!(alpha_lambda_hit(&at(150.0, 180.0), 300.0, 0.2));
        assert!(!alpha_lambda_hit(&at(150.0, 119.0), 300.0, 0.2));
        assert!(!alpha_lambda_hit(&at(150.0, 181.0), 300.0, 0.2));
        let no_failure = Prediction {
            median: None,
            ..at(150.0, 0.0)
        };
        assert!(!alpha_lambda_hit(&no_failure, 300.0, 0.2));
        assert_eq!(lambda_cycle(100.0, 300.0, 0.5), 200.0);
        assert_eq!(lambda_cycle(0.0, 300.0, 0.25), 75.0);
    }

    #[test]
    fn relative_accuracy_and_coverage_against_hand_computed_values() {
        // Truth 100 at cycle 200 of a life of 300; predicted 90: RA = 1 − 10/100.
        assert!((relative_accuracy(&at(200.0, 90.0), 300.0).unwrap() - 0.9).abs() < 1e-15);
        let no_failure = Prediction {
            median: None,
            ..at(200.0, 0.0)
        };
        assert_eq!(relative_accuracy(&no_failure, 300.0), None);
        assert!(interval_covers(&at(200.0, 90.0), 300.0)); // [80, 100] ∋ 100
        assert!(!interval_covers(&at(200.0, 85.0), 300.0)); // [75, 95] ∌ 100
        let open = Prediction {
            hi: None,
            ..at(200.0, 95.0)
        };
        assert!(interval_covers(&open, 300.0));
    }

    #[test]
    fn prognostic_horizon_against_hand_computed_values() {
        // eol 100, α = 0.1: bounds r* ± 10.
        let predictions = [
            at(10.0, 50.0), // truth 90: outside
            at(20.0, 75.0), // truth 80: inside
            at(30.0, 50.0), // truth 70: outside — the run restarts after it
            at(40.0, 55.0), // truth 60: inside
            at(50.0, 45.0), // truth 50: inside
            at(60.0, 40.0), // truth 40: inside
        ];
        assert_eq!(prognostic_horizon(&predictions, 100.0, 0.1), Some(60.0));
        assert_eq!(prognostic_horizon(&predictions[..3], 100.0, 0.1), None);
        assert_eq!(
            prognostic_horizon(&predictions[3..], 100.0, 0.1),
            Some(60.0)
        );
        assert_eq!(prognostic_horizon(&[], 100.0, 0.1), None);
    }
}
