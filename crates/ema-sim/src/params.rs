//! The physical and numerical parameters of the monitoring model `mm-1` (ema-model.md, section 4).

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Every constant of the monitoring model. The defaults are the values of the specification;
/// a change to any of them changes [`Params::hash`], so old data can never mix with new.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// DC bus voltage, V.
    pub v_dc: f64,
    /// Pole pairs.
    pub pole_pairs: f64,
    /// Phase resistance, Ω.
    pub r_ph: f64,
    /// Phase inductance, H.
    pub l_ph: f64,
    /// Per-phase back-EMF / torque constant, V·s/rad.
    pub k_ph: f64,
    /// Current-reference limit, A.
    pub i_max: f64,
    /// Current-loop proportional gain, V/A.
    pub kp_i: f64,
    /// Current-loop integral gain, V/(A·s).
    pub ki_i: f64,
    /// Gear ratio, motor rad per user rad.
    pub gear_ratio: f64,
    /// Motor plus gear-input inertia, kg·m².
    pub j_m: f64,
    /// Motor viscous coefficient, N·m·s/rad.
    pub c_m: f64,
    /// Healthy static friction torque, N·m.
    pub t_s0: f64,
    /// Healthy dynamic friction torque, N·m.
    pub t_d0: f64,
    /// User (load) inertia, kg·m².
    pub j_u: f64,
    /// User viscous coefficient, N·m·s/rad.
    pub c_u: f64,
    /// Gear mesh stiffness, N·m/rad (user side).
    pub k_g: f64,
    /// Gear mesh damping, N·m·s/rad (user side).
    pub c_g: f64,
    /// External load torque on the user shaft, N·m.
    pub t_l: f64,
    /// Healthy position-loop proportional gain, A/rad.
    pub kp0: f64,
    /// Position-loop integral gain, A/(rad·s).
    pub ki: f64,
    /// Position-loop derivative (speed feedback) gain, A·s/rad.
    pub kd: f64,
    /// Integration step, s.
    pub dt: f64,
    /// Simulated horizon, s.
    pub horizon: f64,
    /// Output sampling period, s.
    pub dt_sample: f64,
    /// Electrical angle offset θ_e0 of the commutation, rad.
    pub theta_e0: f64,
    /// Derivative on the user-side speed instead of the reflected motor speed (option, section 2.2).
    pub d_on_user_speed: bool,
    /// Fault scale: k1 = 1 multiplies both friction torques by 1 + this.
    pub friction_gain: f64,
    /// Fault scale: total backlash gap at k2 = 1, rad (user side).
    pub backlash_max: f64,
    /// Fault scale: shorted turn fraction at k3..k5 = 1.
    pub short_max: f64,
    /// Fault scale: eccentricity modulation at k6 = 1.
    pub eccentricity_max: f64,
    /// Fault scale: relative proportional-gain drift at k8 = 0 and 1 (±).
    pub gain_drift: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            v_dc: 48.0,
            pole_pairs: 4.0,
            r_ph: 0.5,
            l_ph: 1.0e-3,
            k_ph: 0.05,
            i_max: 20.0,
            kp_i: 6.0,
            ki_i: 3000.0,
            gear_ratio: 100.0,
            j_m: 5e-5,
            c_m: 1e-4,
            t_s0: 0.07,
            t_d0: 0.05,
            j_u: 0.5,
            c_u: 2.0,
            k_g: 2.22e5,
            c_g: 47.0,
            t_l: 0.0,
            kp0: 100.0,
            ki: 100.0,
            kd: 6.0,
            dt: 1e-5,
            horizon: 0.5,
            dt_sample: 5e-3,
            theta_e0: 0.0,
            d_on_user_speed: false,
            friction_gain: 4.0,
            backlash_max: 0.01,
            short_max: 0.5,
            eccentricity_max: 0.2,
            gain_drift: 0.5,
        }
    }
}

/// A parameter outside what the model can integrate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("parameter {name} = {value} is not allowed: {allowed}")]
pub struct ParamError {
    /// Field name.
    pub name: &'static str,
    /// The rejected value.
    pub value: f64,
    /// What would be accepted.
    pub allowed: &'static str,
}

impl Params {
    /// Most integration steps `horizon / dt` a parameter set may ask for (2,000 times the
    /// specification's 50,000): beyond, one simulation would allocate gigabytes.
    pub const MAX_STEPS: u64 = 100_000_000;

    /// Checks the values the integrator relies on (positive step, whole steps per sample, ...).
    pub fn validate(&self) -> Result<(), ParamError> {
        let positive = [
            ("v_dc", self.v_dc),
            ("pole_pairs", self.pole_pairs),
            ("l_ph", self.l_ph),
            ("k_ph", self.k_ph),
            ("i_max", self.i_max),
            ("gear_ratio", self.gear_ratio),
            ("j_m", self.j_m),
            ("j_u", self.j_u),
            ("dt", self.dt),
            ("horizon", self.horizon),
            ("dt_sample", self.dt_sample),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamError {
                    name,
                    value,
                    allowed: "a finite value > 0",
                });
            }
        }
        let non_negative = [
            ("r_ph", self.r_ph),
            ("kp_i", self.kp_i),
            ("ki_i", self.ki_i),
            ("c_m", self.c_m),
            ("t_s0", self.t_s0),
            ("t_d0", self.t_d0),
            ("c_u", self.c_u),
            ("k_g", self.k_g),
            ("c_g", self.c_g),
            ("kp0", self.kp0),
            ("ki", self.ki),
            ("kd", self.kd),
            ("friction_gain", self.friction_gain),
            ("backlash_max", self.backlash_max),
            ("eccentricity_max", self.eccentricity_max),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ParamError {
                    name,
                    value,
                    allowed: "a finite value >= 0",
                });
            }
        }
        if self.t_s0 < self.t_d0 {
            return Err(ParamError {
                name: "t_s0",
                value: self.t_s0,
                allowed: "static friction at least the dynamic friction t_d0",
            });
        }
        if !(0.0..1.0).contains(&self.short_max) {
            return Err(ParamError {
                name: "short_max",
                value: self.short_max,
                allowed: "[0, 1)",
            });
        }
        if !(0.0..1.0).contains(&self.gain_drift) {
            return Err(ParamError {
                name: "gain_drift",
                value: self.gain_drift,
                allowed: "[0, 1)",
            });
        }
        if !self.theta_e0.is_finite() {
            return Err(ParamError {
                name: "theta_e0",
                value: self.theta_e0,
                allowed: "a finite angle",
            });
        }
        // Checked before the whole-multiple tests below, which an overflowing or underflowing
        // ratio (inf, 0) would pass: the simulator allocates per sample and per step. The
        // values are finite and positive here, so no ratio is NaN.
        if (self.horizon / self.dt_sample).round() < 1.0 {
            return Err(ParamError {
                name: "horizon",
                value: self.horizon,
                allowed: "at least one sampling period dt_sample",
            });
        }
        if self.horizon / self.dt > Self::MAX_STEPS as f64 {
            return Err(ParamError {
                name: "horizon",
                value: self.horizon,
                allowed: "at most 10^8 integration steps (horizon / dt <= 1e8)",
            });
        }
        let per_sample = self.dt_sample / self.dt;
        if (per_sample - per_sample.round()).abs() > 1e-6 * per_sample {
            return Err(ParamError {
                name: "dt_sample",
                value: self.dt_sample,
                allowed: "a whole multiple of dt",
            });
        }
        let samples = self.horizon / self.dt_sample;
        if (samples - samples.round()).abs() > 1e-6 * samples {
            return Err(ParamError {
                name: "horizon",
                value: self.horizon,
                allowed: "a whole multiple of dt_sample",
            });
        }
        Ok(())
    }

    /// Integration steps between two output samples (500 by default).
    pub fn steps_per_sample(&self) -> usize {
        (self.dt_sample / self.dt).round() as usize
    }

    /// Output samples over the horizon (100 by default).
    pub fn n_samples(&self) -> usize {
        (self.horizon / self.dt_sample).round() as usize
    }

    /// A stable hash of the full parameter set: the first 16 hex digits of the SHA-256 of its
    /// canonical JSON (fields in declaration order, shortest round-trip float formatting).
    pub fn hash(&self) -> String {
        let json = serde_json::to_vec(self).expect("parameters always serialise");
        let digest = Sha256::digest(&json);
        digest[..8].iter().map(|b| format!("{b:02x}")).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_sized_like_the_spec() {
        let p = Params::default();
        p.validate().unwrap();
        assert_eq!(p.steps_per_sample(), 500);
        assert_eq!(p.n_samples(), 100);
    }

    #[test]
    fn hash_is_stable_and_sensitive() {
        let p = Params::default();
        assert_eq!(p.hash(), Params::default().hash());
        assert_eq!(p.hash().len(), 16);
        let q = Params {
            c_g: 47.000001,
            ..Params::default()
        };
        assert_ne!(p.hash(), q.hash());
    }

    #[test]
    fn invalid_parameters_are_named() {
        let e = Params {
            dt: 0.0,
            ..Params::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.name, "dt");
        let e = Params {
            dt: 3e-5,
            ..Params::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.name, "dt_sample");
        let e = Params {
            t_s0: 0.01,
            ..Params::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.name, "t_s0");
    }

    #[test]
    fn horizons_too_long_or_too_short_to_sample_are_rejected() {
        // 1e19 samples (past usize on a multiply), a ratio that overflows to infinity, and one
        // that underflows to zero samples all passed the whole-multiple tests.
        for (horizon, dt, dt_sample) in [
            (5e16, 1e-5, 5e-3),
            (1e300, 1e-5, 5e-3),
            (1e-292, 1e-300, 1e300),
        ] {
            let p = Params {
                horizon,
                dt,
                dt_sample,
                ..Params::default()
            };
            assert_eq!(p.validate().unwrap_err().name, "horizon", "{horizon}");
        }
    }

    #[test]
    fn unknown_fields_are_rejected_in_json() {
        assert!(serde_json::from_str::<Params>(r#"{"v_dcc": 1.0}"#).is_err());
        let p: Params = serde_json::from_str(r#"{"v_dc": 24.0}"#).unwrap();
        assert_eq!(p.v_dc, 24.0);
        assert_eq!(p.j_u, 0.5);
    }
}
