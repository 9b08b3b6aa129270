//! The faults a network or a search considers and the interval of each: the box a design was
//! drawn in, a network was trained on, a test set is drawn from and a fit searches.
//!
//! Each fault keeps its own interval: collapsing a design with different intervals per fault to
//! one scalar box would test and identify on a larger box than the network was trained on.

use crate::doe::Design;
use ema_sim::{K_NAMES, N_FAULTS};
use serde::{Deserialize, Serialize};

/// Why a box cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoxError {
    /// No fault, a fault outside k1..k8, or one named twice.
    #[error("the faults of a box must be distinct names from k1..k8, at least one (got {0:?})")]
    Faults(Vec<usize>),
    /// Bounds whose count is not the faults'.
    #[error("{bounds} bounds for {faults} faults")]
    Lengths {
        /// Faults.
        faults: usize,
        /// Bounds given.
        bounds: usize,
    },
    /// An interval that is not finite, inverted or leaves [0, 1].
    #[error("the interval of {fault} is [{lo}, {hi}]: need 0 <= lo <= hi <= 1")]
    Interval {
        /// The fault's name.
        fault: &'static str,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
}

/// One interval [lo, hi] ⊆ [0, 1] per considered fault, in the faults' order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultBox {
    indices: Vec<usize>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl FaultBox {
    /// A box with its own interval per fault (`indices` 0-based: k1 = 0).
    pub fn new(indices: Vec<usize>, lo: Vec<f64>, hi: Vec<f64>) -> Result<Self, BoxError> {
        let distinct = indices
            .iter()
            .enumerate()
            .all(|(i, f)| *f < N_FAULTS && !indices[..i].contains(f));
        if indices.is_empty() || !distinct {
            return Err(BoxError::Faults(indices));
        }
        for bounds in [&lo, &hi] {
            if bounds.len() != indices.len() {
                return Err(BoxError::Lengths {
                    faults: indices.len(),
                    bounds: bounds.len(),
                });
            }
        }
        for ((&f, &lo), &hi) in indices.iter().zip(&lo).zip(&hi) {
            if !(0.0 <= lo && lo <= hi && hi <= 1.0) {
                return Err(BoxError::Interval {
                    fault: K_NAMES[f],
                    lo,
                    hi,
                });
            }
        }
        Ok(Self { indices, lo, hi })
    }

    /// The same interval [lo, hi] for every fault at `indices`.
    pub fn uniform(indices: &[usize], lo: f64, hi: f64) -> Result<Self, BoxError> {
        Self::new(
            indices.to_vec(),
            vec![lo; indices.len()],
            vec![hi; indices.len()],
        )
    }

    /// The box a design draws its points in.
    pub fn of_design(design: &Design) -> Self {
        Self {
            indices: design.faults().to_vec(),
            lo: design.lo().to_vec(),
            hi: design.hi().to_vec(),
        }
    }

    /// 0-based indices of the faults (k1 = 0), in order.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// Lower bound per fault.
    pub fn lo(&self) -> &[f64] {
        &self.lo
    }

    /// Upper bound per fault.
    pub fn hi(&self) -> &[f64] {
        &self.hi
    }

    /// Number of faults.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// Whether the box has no fault (never true of a built box).
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The interval of the fault at 0-based index `fault` (k1 = 0), if the box considers it.
    pub fn interval(&self, fault: usize) -> Option<(f64, f64)> {
        let at = self.indices.iter().position(|&f| f == fault)?;
        Some((self.lo[at], self.hi[at]))
    }

    /// The same box over a subset of its faults, or `None` if one of `indices` is not in it.
    pub fn restricted_to(&self, indices: &[usize]) -> Option<Self> {
        let (lo, hi) = indices
            .iter()
            .map(|&f| self.interval(f))
            .collect::<Option<Vec<_>>>()?
            .into_iter()
            .unzip();
        Self::new(indices.to_vec(), lo, hi).ok()
    }

    /// `[0.25, 0.75]` when every fault has that interval, else `k1 [0.2, 0.6], k2 […]`.
    pub fn describe(&self) -> String {
        let same =
            self.lo.iter().all(|&v| v == self.lo[0]) && self.hi.iter().all(|&v| v == self.hi[0]);
        if same && !self.is_empty() {
            return format!("[{}, {}]", self.lo[0], self.hi[0]);
        }
        self.indices
            .iter()
            .zip(&self.lo)
            .zip(&self.hi)
            .map(|((&f, lo), hi)| format!("{} [{lo}, {hi}]", K_NAMES[f]))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_keep_an_interval_per_fault() {
        let b = FaultBox::new(vec![0, 3], vec![0.2, 0.4], vec![0.6, 0.9]).unwrap();
        assert_eq!(b.interval(3), Some((0.4, 0.9)));
        assert_eq!(b.interval(1), None);
        assert_eq!(b.describe(), "k1 [0.2, 0.6], k4 [0.4, 0.9]");
        assert_eq!(
            FaultBox::uniform(&[0, 1], 0.25, 0.75).unwrap().describe(),
            "[0.25, 0.75]"
        );
        let sub = b.restricted_to(&[3]).unwrap();
        assert_eq!((sub.lo(), sub.hi()), (&[0.4][..], &[0.9][..]));
        assert!(b.restricted_to(&[1]).is_none());
    }

    #[test]
    fn bad_boxes_are_refused_by_name() {
        let inverted = FaultBox::new(vec![4], vec![0.7], vec![0.2]).unwrap_err();
        assert!(inverted.to_string().contains("k5"), "{inverted}");
        assert!(FaultBox::new(vec![], vec![], vec![]).is_err());
        assert!(FaultBox::new(vec![1, 1], vec![0.0; 2], vec![1.0; 2]).is_err());
        assert!(FaultBox::new(vec![8], vec![0.0], vec![1.0]).is_err());
        assert!(FaultBox::new(vec![0], vec![0.0, 0.1], vec![1.0]).is_err());
        assert!(FaultBox::uniform(&[0], f64::NAN, 1.0).is_err());
        assert!(FaultBox::uniform(&[0], 0.0, 1.5).is_err());
    }
}
