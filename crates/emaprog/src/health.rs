//! How a user reads an estimated k: the paper's health zones.

use serde::{Deserialize, Serialize};

/// Start tracking a fault from this level (the paper's reading of k = 0.25).
pub const MONITOR_FROM: f64 = 0.25;
/// Act before total failure from this level (the paper's "red zone", k = 0.7).
pub const ACT_FROM: f64 = 0.7;

/// The health zone of one fault level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Zone {
    /// k < 0.25.
    Healthy,
    /// 0.25 ≤ k < 0.7: degrading, keep tracking.
    Monitor,
    /// 0.7 ≤ k ≤ 1: plan maintenance now.
    Act,
    /// k outside [0, 1] (or not a number): no health state can be read from it.
    OutOfRange,
}

impl Zone {
    /// The zone of `k`.
    pub fn of(k: f64) -> Self {
        if !(0.0..=1.0).contains(&k) {
            Zone::OutOfRange
        } else if k >= ACT_FROM {
            Zone::Act
        } else if k >= MONITOR_FROM {
            Zone::Monitor
        } else {
            Zone::Healthy
        }
    }

    /// `"healthy"`, `"monitor"`, `"act"` or `"out_of_range"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Zone::Healthy => "healthy",
            Zone::Monitor => "monitor",
            Zone::Act => "act",
            Zone::OutOfRange => "out_of_range",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zone_boundaries() {
        assert_eq!(Zone::of(0.0), Zone::Healthy);
        assert_eq!(Zone::of(0.2499), Zone::Healthy);
        assert_eq!(Zone::of(0.25), Zone::Monitor);
        assert_eq!(Zone::of(0.6999), Zone::Monitor);
        assert_eq!(Zone::of(0.7), Zone::Act);
        assert_eq!(Zone::of(1.0).as_str(), "act");
        for k in [-0.64, -1e-9, 1.0 + 1e-9, f64::NAN, f64::INFINITY] {
            assert_eq!(Zone::of(k), Zone::OutOfRange, "k = {k}");
        }
    }
}
