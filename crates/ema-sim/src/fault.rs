//! The fault vector k1..k8: what each fault means and which values are allowed.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Number of injectable faults.
pub const N_FAULTS: usize = 8;

/// Short names of the faults, in vector order.
pub const K_NAMES: [&str; N_FAULTS] = ["k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8"];

/// What each fault is, in vector order (ema-model.md, section 3).
pub const K_MEANINGS: [&str; N_FAULTS] = [
    "dry friction",
    "backlash",
    "coil short, phase A",
    "coil short, phase B",
    "coil short, phase C",
    "static eccentricity modulus",
    "static eccentricity phase",
    "proportional-gain drift",
];

/// The healthy machine: no friction growth, backlash, shorts or eccentricity; phase and gain centred.
pub const K_NOMINAL: [f64; N_FAULTS] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5];

/// Why a fault vector was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    /// A component outside the closed interval [0, 1].
    #[error("k{index} = {value} is outside the allowed range [0, 1]")]
    OutOfRange {
        /// 1-based fault number (k1 = 1).
        index: usize,
        /// The rejected value.
        value: f64,
    },
    /// A NaN or infinite component.
    #[error("k{index} = {value} is not a finite number (allowed: [0, 1])")]
    NotFinite {
        /// 1-based fault number (k1 = 1).
        index: usize,
        /// The rejected value.
        value: f64,
    },
    /// A vector of the wrong length.
    #[error("a fault vector has {expected} components (k1..k8), got {got}")]
    WrongLength {
        /// Components given.
        got: usize,
        /// Components required.
        expected: usize,
    },
    /// A fault name that is not one of k1..k8.
    #[error("unknown fault name {name:?}: allowed are k1..k8")]
    UnknownName {
        /// The rejected name.
        name: String,
    },
}

/// A validated fault vector: eight levels in [0, 1], never clamped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<f64>", into = "Vec<f64>")]
pub struct FaultVector([f64; N_FAULTS]);

impl FaultVector {
    /// The healthy machine, [`K_NOMINAL`].
    pub const NOMINAL: FaultVector = FaultVector(K_NOMINAL);

    /// Validates eight levels: each must be finite and in [0, 1].
    pub fn new(values: [f64; N_FAULTS]) -> Result<Self, FaultError> {
        for (i, &value) in values.iter().enumerate() {
            let index = i + 1;
            if !value.is_finite() {
                return Err(FaultError::NotFinite { index, value });
            }
            if !(0.0..=1.0).contains(&value) {
                return Err(FaultError::OutOfRange { index, value });
            }
        }
        Ok(Self(values))
    }

    /// Validates a slice that must hold exactly eight levels.
    pub fn from_slice(values: &[f64]) -> Result<Self, FaultError> {
        let array: [f64; N_FAULTS] = values.try_into().map_err(|_| FaultError::WrongLength {
            got: values.len(),
            expected: N_FAULTS,
        })?;
        Self::new(array)
    }

    /// The nominal vector with the faults at `indices` (0-based) set to `levels`.
    pub fn with_levels(indices: &[usize], levels: &[f64]) -> Result<Self, FaultError> {
        if indices.len() != levels.len() || indices.iter().any(|&i| i >= N_FAULTS) {
            return Err(FaultError::WrongLength {
                got: levels.len(),
                expected: indices.len(),
            });
        }
        let mut values = K_NOMINAL;
        for (&i, &level) in indices.iter().zip(levels) {
            values[i] = level;
        }
        Self::new(values)
    }

    /// The eight levels.
    pub fn values(&self) -> &[f64; N_FAULTS] {
        &self.0
    }
}

impl Default for FaultVector {
    fn default() -> Self {
        Self::NOMINAL
    }
}

impl TryFrom<Vec<f64>> for FaultVector {
    type Error = FaultError;
    fn try_from(values: Vec<f64>) -> Result<Self, FaultError> {
        Self::from_slice(&values)
    }
}

impl From<FaultVector> for Vec<f64> {
    fn from(k: FaultVector) -> Vec<f64> {
        k.0.to_vec()
    }
}

impl fmt::Display for FaultVector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, v) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(",")?;
            }
            write!(f, "{v}")?;
        }
        Ok(())
    }
}

/// The 0-based index of a fault name such as `"k3"` (case-insensitive).
pub fn fault_index(name: &str) -> Result<usize, FaultError> {
    let trimmed = name.trim().to_ascii_lowercase();
    K_NAMES
        .iter()
        .position(|&n| n == trimmed)
        .ok_or_else(|| FaultError::UnknownName {
            name: name.to_string(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_the_closed_unit_box() {
        assert!(FaultVector::new([0.0; 8]).is_ok());
        assert!(FaultVector::new([1.0; 8]).is_ok());
        assert_eq!(FaultVector::default(), FaultVector::NOMINAL);
    }

    #[test]
    fn rejects_out_of_range_naming_the_k() {
        let mut v = K_NOMINAL;
        v[2] = 1.5;
        assert_eq!(
            FaultVector::new(v),
            Err(FaultError::OutOfRange {
                index: 3,
                value: 1.5
            })
        );
        v[2] = -0.0001;
        assert!(matches!(
            FaultVector::new(v),
            Err(FaultError::OutOfRange { index: 3, .. })
        ));
        let msg = FaultVector::new([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("k8") && msg.contains('2') && msg.contains("[0, 1]"),
            "{msg}"
        );
    }

    #[test]
    fn rejects_non_finite_and_wrong_length() {
        let mut v = K_NOMINAL;
        v[0] = f64::NAN;
        assert!(matches!(
            FaultVector::new(v),
            Err(FaultError::NotFinite { index: 1, .. })
        ));
        v[0] = f64::INFINITY;
        assert!(matches!(
            FaultVector::new(v),
            Err(FaultError::NotFinite { index: 1, .. })
        ));
        assert_eq!(
            FaultVector::from_slice(&[0.0; 7]),
            Err(FaultError::WrongLength {
                got: 7,
                expected: 8
            })
        );
        assert!(FaultVector::from_slice(&[0.0; 9]).is_err());
    }

    #[test]
    fn serde_round_trip_validates() {
        let k = FaultVector::new([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]).unwrap();
        let json = serde_json::to_string(&k).unwrap();
        assert_eq!(serde_json::from_str::<FaultVector>(&json).unwrap(), k);
        assert!(serde_json::from_str::<FaultVector>("[0,0,0,0,0,0,0,3]").is_err());
    }

    #[test]
    fn names_resolve() {
        assert_eq!(fault_index("k1").unwrap(), 0);
        assert_eq!(fault_index(" K8 ").unwrap(), 7);
        assert!(fault_index("k9").is_err());
    }
}
