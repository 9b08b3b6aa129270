//! `mapminmax`-style scaling of each feature to [-1, 1].

use serde::{Deserialize, Serialize};

use crate::error::{NnError, Result, check_finite};

/// Lower end of the scaled range (MATLAB `mapminmax` default `ymin`).
pub const Y_MIN: f64 = -1.0;
/// Upper end of the scaled range (MATLAB `mapminmax` default `ymax`).
pub const Y_MAX: f64 = 1.0;

/// Per-feature affine scaling `y = (x - x_offset) * gain + Y_MIN`, fitted like MATLAB's
/// `mapminmax`: `x_offset = min`, `gain = 2 / (max - min)`.
///
/// A constant feature (or one whose gain would exceed 1e10 or be non-finite) gets `gain = 1`,
/// `x_offset = Y_MIN`, exactly as `mapminmax` does, so it passes through unchanged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MinMaxScaler {
    /// Minimum of each feature over the fitting data.
    pub x_min: Vec<f64>,
    /// Maximum of each feature over the fitting data.
    pub x_max: Vec<f64>,
    /// Offset subtracted before scaling (per feature).
    pub x_offset: Vec<f64>,
    /// Multiplicative gain (per feature).
    pub gain: Vec<f64>,
}

/// `mapminmax`'s gain for a feature spanning `[lo, hi]`, or `None` for a feature it passes
/// through unchanged (constant, or a gain that would be non-finite or exceed 1e10).
fn fitted_gain(lo: f64, hi: f64) -> Option<f64> {
    let range = hi - lo;
    let gain = (Y_MAX - Y_MIN) / range;
    (range.is_finite() && range != 0.0 && gain.is_finite() && gain.abs() <= 1e10).then_some(gain)
}

/// Equal to within rounding (a sidecar's values went through JSON and back).
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

impl MinMaxScaler {
    /// Fits the scaler on a row-major `n_rows × n_features` matrix.
    pub fn fit(data: &[f64], n_features: usize) -> Result<Self> {
        if n_features == 0 {
            return Err(crate::error::invalid("n_features", 0, "at least 1"));
        }
        if data.is_empty() || !data.len().is_multiple_of(n_features) {
            return Err(NnError::ShapeMismatch {
                what: "scaler fitting data (a non-empty multiple of n_features)".into(),
                expected: n_features,
                got: data.len(),
            });
        }
        check_finite("scaler fitting data", data)?;
        let mut x_min = vec![f64::INFINITY; n_features];
        let mut x_max = vec![f64::NEG_INFINITY; n_features];
        for row in data.chunks_exact(n_features) {
            for ((lo, hi), &v) in x_min.iter_mut().zip(x_max.iter_mut()).zip(row) {
                *lo = lo.min(v);
                *hi = hi.max(v);
            }
        }
        let mut x_offset = x_min.clone();
        let mut gain = vec![0.0; n_features];
        for f in 0..n_features {
            match fitted_gain(x_min[f], x_max[f]) {
                Some(g) => gain[f] = g,
                None => {
                    gain[f] = 1.0;
                    x_offset[f] = Y_MIN;
                }
            }
        }
        Ok(Self {
            x_min,
            x_max,
            x_offset,
            gain,
        })
    }

    /// The identity scaling for `n` features (gain 1, offset `Y_MIN`).
    pub fn identity(n: usize) -> Self {
        Self {
            x_min: vec![Y_MIN; n],
            x_max: vec![Y_MAX; n],
            x_offset: vec![Y_MIN; n],
            gain: vec![1.0; n],
        }
    }

    /// Number of features.
    pub fn len(&self) -> usize {
        self.gain.len()
    }

    /// Whether the scaler has no features.
    pub fn is_empty(&self) -> bool {
        self.gain.is_empty()
    }

    /// Checks that the scaling is one [`MinMaxScaler::fit`] could have produced: equal lengths,
    /// finite values, `x_min ≤ x_max`, and per feature either `x_offset = x_min` with
    /// `gain = 2 / (x_max − x_min)` or the pass-through of a constant feature. `name` is the
    /// field the scaler was read from (`input_scaling`, `target_scaling`): errors name
    /// `name.x_min[3]` and so on.
    pub fn validate(&self, name: &str) -> Result<()> {
        let bad = |field: String, reason: String| NnError::BadField { field, reason };
        let n = self.gain.len();
        for (what, v) in [
            ("x_min", &self.x_min),
            ("x_max", &self.x_max),
            ("x_offset", &self.x_offset),
        ] {
            if v.len() != n {
                return Err(bad(
                    format!("{name}.{what}"),
                    format!("{} values, but `{name}.gain` has {n}", v.len()),
                ));
            }
        }
        for (what, v) in [
            ("x_min", &self.x_min),
            ("x_max", &self.x_max),
            ("x_offset", &self.x_offset),
            ("gain", &self.gain),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(
                    format!("{name}.{what}[{i}]"),
                    format!("{} is not finite", v[i]),
                ));
            }
        }
        for f in 0..n {
            let (lo, hi) = (self.x_min[f], self.x_max[f]);
            if lo > hi {
                return Err(bad(
                    format!("{name}.x_min[{f}]"),
                    format!("{lo} is above `{name}.x_max[{f}]` = {hi}: the box is inverted"),
                ));
            }
            let (offset, gain) = match fitted_gain(lo, hi) {
                Some(gain) => (lo, gain),
                None => (Y_MIN, 1.0),
            };
            if !close(self.gain[f], gain) {
                return Err(bad(
                    format!("{name}.gain[{f}]"),
                    format!(
                        "{} does not match the box [{lo}, {hi}], which gives {gain}",
                        self.gain[f]
                    ),
                ));
            }
            if !close(self.x_offset[f], offset) {
                return Err(bad(
                    format!("{name}.x_offset[{f}]"),
                    format!(
                        "{} does not match the box [{lo}, {hi}], which gives {offset}",
                        self.x_offset[f]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Scales one sample (`x.len() == out.len() == self.len()`) into `out`.
    #[inline]
    pub fn transform_into(&self, x: &[f64], out: &mut [f64]) {
        for (((o, &v), &off), &g) in out.iter_mut().zip(x).zip(&self.x_offset).zip(&self.gain) {
            *o = (v - off) * g + Y_MIN;
        }
    }

    /// Feature `f`'s value `v`, scaled.
    pub fn transform_feature(&self, f: usize, v: f64) -> f64 {
        (v - self.x_offset[f]) * self.gain[f] + Y_MIN
    }

    /// The scaling of the first `n` features alone.
    pub fn first_features(&self, n: usize) -> Self {
        Self {
            x_min: self.x_min[..n].to_vec(),
            x_max: self.x_max[..n].to_vec(),
            x_offset: self.x_offset[..n].to_vec(),
            gain: self.gain[..n].to_vec(),
        }
    }

    /// Maps one scaled sample back to original units.
    #[inline]
    pub fn inverse_into(&self, y: &[f64], out: &mut [f64]) {
        for (((o, &v), &off), &g) in out.iter_mut().zip(y).zip(&self.x_offset).zip(&self.gain) {
            *o = (v - Y_MIN) / g + off;
        }
    }

    /// Scales a row-major matrix whose rows have `self.len()` features.
    pub fn transform(&self, data: &[f64]) -> Vec<f64> {
        let n = self.len().max(1);
        let mut out = vec![0.0; data.len()];
        for (row, o) in data.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
            self.transform_into(row, o);
        }
        out
    }

    /// Maps a row-major scaled matrix back to original units.
    pub fn inverse(&self, data: &[f64]) -> Vec<f64> {
        let n = self.len().max(1);
        let mut out = vec![0.0; data.len()];
        for (row, o) in data.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
            self.inverse_into(row, o);
        }
        out
    }
}
