//! Error statistics of the paper's Tables 1 and 2, in one place for every method and report.

use serde::{Deserialize, Serialize};

/// Statistics of the errors (predicted − true) of one fault parameter over a test set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Number of errors.
    pub count: usize,
    /// Mean error.
    pub mean: f64,
    /// Sample standard deviation (divisor n − 1, as MATLAB's `std`); 0 for one error.
    pub std: f64,
    /// Most negative error.
    pub min: f64,
    /// Most positive error.
    pub max: f64,
    /// Largest absolute error.
    pub max_abs: f64,
    /// Root mean square error.
    pub rmse: f64,
}

impl ErrorStats {
    /// The statistics of `errors`; `None` when it is empty or holds a non-finite value.
    pub fn of(errors: &[f64]) -> Option<Self> {
        if errors.is_empty() || errors.iter().any(|e| !e.is_finite()) {
            return None;
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let squares_about_mean: f64 = errors.iter().map(|e| (e - mean).powi(2)).sum();
        let std = if errors.len() > 1 {
            (squares_about_mean / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        let min = errors.iter().copied().fold(f64::INFINITY, f64::min);
        let max = errors.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        Some(Self {
            count: errors.len(),
            mean,
            std,
            min,
            max,
            max_abs: min.abs().max(max.abs()),
            rmse,
        })
    }
}

/// 0-based index of k7, the static eccentricity phase φ = 2π·(k7 − 0.5): a point on a circle,
/// k7 = 0 and k7 = 1 being the same machine (ema-model.md §3).
pub const PHASE_INDEX: usize = 6;
/// 0-based index of k6, the eccentricity modulus that makes the phase observable.
pub const MODULUS_INDEX: usize = 5;

/// The error (estimated − true) of fault `index`: the plain difference, except for the phase k7,
/// whose error is the signed shortest way round its circle of period 1, in [−0.5, 0.5).
pub fn fault_error(index: usize, estimated: f64, truth: f64) -> f64 {
    let error = estimated - truth;
    if index == PHASE_INDEX {
        (error + 0.5).rem_euclid(1.0) - 0.5
    } else {
        error
    }
}

/// Per-output statistics of the [`fault_error`]s over a set of cases, output `o` estimating the
/// fault at `indices[o]`. `truth` and `predicted` are row-major (cases × outputs).
pub fn per_output_stats(
    truth: &[f64],
    predicted: &[f64],
    indices: &[usize],
) -> Vec<Option<ErrorStats>> {
    assert_eq!(
        truth.len(),
        predicted.len(),
        "truth and predictions must have the same shape"
    );
    let outputs = indices.len();
    indices
        .iter()
        .enumerate()
        .map(|(o, &index)| {
            let errors: Vec<f64> = truth
                .chunks(outputs)
                .zip(predicted.chunks(outputs))
                .map(|(t, p)| fault_error(index, p[o], t[o]))
                .collect();
            ErrorStats::of(&errors)
        })
        .collect()
}

/// The `q`-quantile (0 ≤ q ≤ 1) of ascending `sorted` values by nearest rank: the smallest value
/// with at least a fraction q of the values at or below it. NaN when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Median and maximum of a set of durations or latencies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Median (the lower middle value for an even count).
    pub median: f64,
    /// Maximum.
    pub max: f64,
    /// Minimum.
    pub min: f64,
}

impl Spread {
    /// The spread of `values` (`None` if empty).
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        Some(Self {
            median: sorted[(sorted.len() - 1) / 2],
            max: sorted[sorted.len() - 1],
            min: sorted[0],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_match_hand_computed_values() {
        // errors: -0.02, 0.01, 0.04 → mean 0.01, deviations -0.03, 0, 0.03,
        // sample variance (0.0009 + 0 + 0.0009) / 2 = 0.0009 → std 0.03,
        // rmse sqrt((0.0004 + 0.0001 + 0.0016) / 3) = sqrt(0.0007).
        let s = ErrorStats::of(&[-0.02, 0.01, 0.04]).unwrap();
        assert_eq!(s.count, 3);
        assert!((s.mean - 0.01).abs() < 1e-15);
        assert!((s.std - 0.03).abs() < 1e-15);
        assert_eq!((s.min, s.max), (-0.02, 0.04));
        assert_eq!(s.max_abs, 0.04);
        assert!((s.rmse - 0.0007f64.sqrt()).abs() < 1e-15);
        let neg = ErrorStats::of(&[-0.5, 0.1]).unwrap();
        assert_eq!(neg.max_abs, 0.5);
    }

    #[test]
    fn degenerate_inputs() {
        assert!(ErrorStats::of(&[]).is_none());
        assert!(ErrorStats::of(&[0.1, f64::NAN]).is_none());
        assert_eq!(ErrorStats::of(&[0.25]).unwrap().std, 0.0);
    }

    #[test]
    fn per_output_uses_columns() {
        let truth = [0.3, 0.5, 0.4, 0.6];
        let predicted = [0.31, 0.5, 0.38, 0.7];
        let stats = per_output_stats(&truth, &predicted, &[0, 1]);
        let k1 = stats[0].unwrap();
        assert!((k1.mean - (-0.005)).abs() < 1e-12);
        assert!((k1.max_abs - 0.02).abs() < 1e-12);
        let k2 = stats[1].unwrap();
        assert!((k2.max - 0.1).abs() < 1e-12 && k2.min.abs() < 1e-12);
    }

    #[test]
    fn the_phase_error_is_the_shortest_way_round_the_circle() {
        // Inside the paper's box the phase does not wrap: the plain difference.
        assert!((fault_error(PHASE_INDEX, 0.7, 0.3) - 0.4).abs() < 1e-12);
        assert!((fault_error(PHASE_INDEX, 0.3, 0.7) + 0.4).abs() < 1e-12);
        // 0.95 and 0.05 are 0.1 apart round the circle, not 0.9.
        assert!((fault_error(PHASE_INDEX, 0.95, 0.05) + 0.1).abs() < 1e-12);
        assert!((fault_error(PHASE_INDEX, 0.05, 0.95) - 0.1).abs() < 1e-12);
        assert!((fault_error(PHASE_INDEX, 1.0, 0.0)).abs() < 1e-12);
        // Every other k is a plain difference, however large.
        assert!((fault_error(5, 0.95, 0.05) - 0.9).abs() < 1e-12);
        let truth = [0.3, 0.02, 0.4, 0.98];
        let predicted = [0.3, 0.97, 0.4, 0.01];
        let stats = per_output_stats(&truth, &predicted, &[5, PHASE_INDEX]);
        let k7 = stats[1].unwrap();
        assert!((k7.min + 0.05).abs() < 1e-12 && (k7.max - 0.03).abs() < 1e-12);
    }

    #[test]
    fn quantiles_by_nearest_rank() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 5.0);
        assert_eq!(quantile(&v, 0.9), 9.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 10.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn spread_takes_median_and_max() {
        let s = Spread::of(&[5.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((s.median, s.max, s.min), (2.0, 5.0, 1.0));
        assert!(Spread::of(&[]).is_none());
    }
}
