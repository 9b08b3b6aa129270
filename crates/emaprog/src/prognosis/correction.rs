//! The estimator's mean error as a function of its own estimate, learnt on runs to failure with
//! known truth and taken off every estimate before it is tracked.
//!
//! A network's error is not noise about the truth: near the edges of its training box it
//! compresses its answers towards the box (−0.008 at 0.25 to +0.006 at 0.35 on k4 of the simple
//! case's noise-trained window network), so a fault growing steadily out of the box's low corner
//! is tracked as one that slows down, and its crossing is predicted late. Binned by the estimate,
//! the mean of estimate − truth over many simulated tracks is that distortion (plus the pull of
//! the noise towards the runs' typical levels, which is the conditional mean of the truth given
//! the estimate, what a corrected estimate should be); subtracting it, linearly interpolated
//! between bins, straightens the tracks.

use crate::fault_box::FaultBox;
use ema_sim::K_NAMES;
use serde::{Deserialize, Serialize};

/// Bins of the estimate per fault, spread over its training interval widened by
/// [`BIN_MARGIN`] of its width on each side (0.025 wide on the simple case's [0.25, 0.75]).
const BINS: usize = 24;

/// How far beyond its training interval a fault's bins reach, as a fraction of its width:
/// estimates of a fault near an edge scatter past it.
const BIN_MARGIN: f64 = 0.1;

/// Estimates a bin needs for its mean error to be used (fewer: the bin is left out and its
/// neighbours interpolate across it).
const MIN_PER_BIN: usize = 30;

/// One fault's mean error at the centres of the bins that had enough estimates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultCorrection {
    /// The fault.
    pub k: String,
    /// Bin centres (estimate, k units), increasing.
    pub estimate: Vec<f64>,
    /// Mean of estimate − truth in each bin.
    pub mean_error: Vec<f64>,
    /// Estimates in each bin.
    pub count: Vec<usize>,
}

impl FaultCorrection {
    /// The mean error at `estimate`: linear between bin centres, the end bins' beyond them, 0
    /// when no bin had enough estimates.
    fn at(&self, estimate: f64) -> f64 {
        let (x, y) = (&self.estimate, &self.mean_error);
        let Some((&first, &last)) = x.first().zip(x.last()) else {
            return 0.0;
        };
        if estimate <= first {
            return y[0];
        }
        if estimate >= last {
            return y[y.len() - 1];
        }
        let i = x.partition_point(|&c| c <= estimate);
        let w = (estimate - x[i - 1]) / (x[i] - x[i - 1]);
        y[i - 1] + w * (y[i] - y[i - 1])
    }
}

/// The correction of every fault a network estimates, in its output order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimateCorrection {
    /// One per fault, in the network's output order.
    pub per_k: Vec<FaultCorrection>,
}

impl EstimateCorrection {
    /// Learns the correction from `(estimates, truths)` pairs: each a row-major block of one
    /// run, one row per cycle, `estimates` with a column per fault of `training_box`, `truths`
    /// the full k vectors. Only cycles at which no fault of the box has yet reached `threshold`
    /// count, since those are what a tracker sees before the end of life.
    pub fn learn<'a>(
        training_box: &FaultBox,
        runs: impl IntoIterator<Item = (&'a [f64], &'a [[f64; ema_sim::N_FAULTS]])>,
        threshold: f64,
    ) -> Self {
        let faults = training_box.indices();
        let n = faults.len();
        let bins_of = |j: usize| {
            let (lo, hi) = (training_box.lo()[j], training_box.hi()[j]);
            let margin = BIN_MARGIN * (hi - lo);
            (lo - margin, (hi - lo + 2.0 * margin) / BINS as f64)
        };
        let mut sums = vec![[0.0; BINS]; n];
        let mut counts = vec![[0usize; BINS]; n];
        for (estimates, truths) in runs {
            let before_end = truths
                .iter()
                .zip(estimates.chunks_exact(n))
                .take_while(|(k, _)| faults.iter().all(|&f| k[f] < threshold));
            for (k, row) in before_end {
                for (j, (&f, &e)) in faults.iter().zip(row).enumerate() {
                    let (start, width) = bins_of(j);
                    let bin = ((e - start) / width).floor();
                    if e.is_finite() && bin >= 0.0 && bin < BINS as f64 {
                        sums[j][bin as usize] += e - k[f];
                        counts[j][bin as usize] += 1;
                    }
                }
            }
        }
        let per_k = faults
            .iter()
            .enumerate()
            .map(|(j, &f)| {
                let (start, width) = bins_of(j);
                let used = (0..BINS).filter(|&b| counts[j][b] >= MIN_PER_BIN);
                let (mut estimate, mut mean_error, mut count) = (vec![], vec![], vec![]);
                for b in used {
                    estimate.push(start + (b as f64 + 0.5) * width);
                    mean_error.push(sums[j][b] / counts[j][b] as f64);
                    count.push(counts[j][b]);
                }
                FaultCorrection {
                    k: K_NAMES[f].to_string(),
                    estimate,
                    mean_error,
                    count,
                }
            })
            .collect();
        Self { per_k }
    }

    /// Takes each fault's mean error off its estimates (row-major, a column per fault).
    pub fn apply(&self, estimates: &mut [f64]) {
        let n = self.per_k.len().max(1);
        for row in estimates.chunks_exact_mut(n) {
            for (e, fault) in row.iter_mut().zip(&self.per_k) {
                *e -= fault.at(*e);
            }
        }
    }

    /// Whether the correction is for these faults, in this order, and its bins are well formed.
    pub fn check(&self, fault_names: &[&str]) -> Result<(), String> {
        let names: Vec<&str> = self.per_k.iter().map(|c| c.k.as_str()).collect();
        if names != fault_names {
            return Err(format!(
                "correction for {} but the network estimates {}",
                names.join(","),
                fault_names.join(",")
            ));
        }
        for c in &self.per_k {
            let lengths = [c.estimate.len(), c.mean_error.len(), c.count.len()];
            let finite = c
                .estimate
                .iter()
                .chain(&c.mean_error)
                .all(|v| v.is_finite());
            let increasing = c.estimate.windows(2).all(|w| w[0] < w[1]);
            if lengths.iter().any(|&l| l != lengths[0]) || !finite || !increasing {
                return Err(format!(
                    "{}: the bins must be finite, increasing and as many as their errors",
                    c.k
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> FaultBox {
        FaultBox::new(vec![0, 1], vec![0.25, 0.25], vec![0.75, 0.75]).unwrap()
    }

    #[test]
    fn the_mean_error_is_interpolated_between_bins_and_held_beyond_them() {
        let c = FaultCorrection {
            k: "k1".into(),
            estimate: vec![0.3, 0.4, 0.6],
            mean_error: vec![0.01, -0.01, 0.03],
            count: vec![40, 40, 40],
        };
        assert_eq!(c.at(0.1), 0.01);
        assert!((c.at(0.35) - 0.0).abs() < 1e-15);
        assert!((c.at(0.5) - 0.01).abs() < 1e-15);
        assert_eq!(c.at(0.9), 0.03);
        let empty = FaultCorrection {
            estimate: vec![],
            mean_error: vec![],
            count: vec![],
            ..c
        };
        assert_eq!(empty.at(0.5), 0.0);
    }

    #[test]
    fn a_known_distortion_is_learnt_and_taken_off() {
        // k1's estimator reads 0.02 high everywhere; k2's is exact. Truths sweep the box; the
        // cycles after k2 reaches the threshold must not count.
        let truths: Vec<[f64; ema_sim::N_FAULTS]> = (0..2000)
            .map(|c| {
                let mut k = [0.0; ema_sim::N_FAULTS];
                k[0] = 0.25 + 0.4 * (c % 500) as f64 / 500.0;
                k[1] = 0.25 + 0.5 * c as f64 / 2000.0;
                k
            })
            .collect();
        let estimates: Vec<f64> = truths
            .iter()
            .flat_map(|k| {
                // Past the threshold k1's estimator is wildly off: seen only if those cycles
                // counted.
                let off = if k[1] >= 0.7 { 0.5 } else { 0.02 };
                [k[0] + off, k[1]]
            })
            .collect();
        let c = EstimateCorrection::learn(&unit_box(), [(&estimates[..], &truths[..])], 0.7);
        for (j, fault) in c.per_k.iter().enumerate() {
            assert!(!fault.estimate.is_empty());
            let expected = if j == 0 { 0.02 } else { 0.0 };
            for e in &fault.mean_error {
                assert!((e - expected).abs() < 1e-12, "{}: {e}", fault.k);
            }
        }
        let mut row = [0.52, 0.4];
        c.apply(&mut row);
        assert!((row[0] - 0.50).abs() < 1e-12 && (row[1] - 0.4).abs() < 1e-12);
        assert!(c.check(&["k1", "k2"]).is_ok());
        assert!(c.check(&["k1", "k3"]).is_err());
    }

    #[test]
    fn bins_with_too_few_estimates_are_left_out() {
        let truths = vec![[0.3; ema_sim::N_FAULTS]; MIN_PER_BIN - 1];
        let estimates = vec![0.31; 2 * truths.len()];
        let c = EstimateCorrection::learn(&unit_box(), [(&estimates[..], &truths[..])], 0.7);
        assert!(c.per_k.iter().all(|f| f.estimate.is_empty()));
        let mut row = [0.31, 0.31];
        c.apply(&mut row);
        assert_eq!(row, [0.31, 0.31]);
    }
}
