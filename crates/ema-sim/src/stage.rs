//! The stages of one integration step (ema-model.md §2.2–2.5), written once for the scalar
//! stepper (`Simulator::integrate_with`) and the lane-batched one (`batch::integrate`), so that
//! both are bit-identical by construction, not by keeping two copies in step.
//!
//! The model's cases stay branches: in the scalar stepper, a well-predicted branch keeps the
//! untaken arm off the step's serial dependency chain (all-select stages cost it 1.6× per step,
//! a select-form friction alone 1.3×, measured); in the lane loops LLVM if-converts the cheap
//! arms, computing both and picking by the same comparison, which gives the same value bit for
//! bit (f64 arithmetic never traps). The branchy friction costs the lanes about 5 % against the
//! select form they had when written apart (`emaprog bench sim`, 12.4 against 11.8 ns per step).

use crate::model::{RotorAngle, Sector, floor_to_int};
use crate::params::Params;
use std::f64::consts::PI;

/// `f64::clamp` written out (the standard library's exact definition), so the bounds assertion
/// stays out of the hot loop.
#[inline(always)]
pub(crate) fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x < lo { lo } else { x };
    if x > hi { hi } else { x }
}

/// What the controller of §2.2 commands in one step, with its updated integrators.
pub(crate) struct Drive {
    /// The current reference after saturation, A.
    pub(crate) i_ref: f64,
    /// The voltage after saturation, V.
    pub(crate) v: f64,
    /// The position loop's integrator.
    pub(crate) x_p: f64,
    /// The current loop's integrator.
    pub(crate) x_i: f64,
}

/// §2.2: the position PID (gain `kp`) on the error `e` with derivative on `speed`, then the
/// current PI on `i`; each integrator holds while its output saturates in the error's direction.
#[inline(always)]
pub(crate) fn controller(
    p: &Params,
    kp: f64,
    e: f64,
    speed: f64,
    i: f64,
    x_p: f64,
    x_i: f64,
) -> Drive {
    let i_ref_u = kp * e + p.ki * x_p - p.kd * speed;
    let i_ref = clamp(i_ref_u, -p.i_max, p.i_max);
    // Non-short-circuit `|`: both comparisons are cheap, and one branch follows.
    let integrate_p = (i_ref == i_ref_u) | (e * i_ref_u < 0.0);
    let x_p = if integrate_p { x_p + e * p.dt } else { x_p };
    let e_i = i_ref - i;
    let v_u = p.kp_i * e_i + p.ki_i * x_i;
    let v = clamp(v_u, -p.v_dc, p.v_dc);
    let integrate_i = (v == v_u) | (e_i * v_u < 0.0);
    let x_i = if integrate_i { x_i + e_i * p.dt } else { x_i };
    Drive { i_ref, v, x_p, x_i }
}

/// §2.3: the commutation sector (0..6) at motor angle `theta_m`.
#[inline(always)]
pub(crate) fn sector_index(p: &Params, theta_m: f64) -> usize {
    let scale = 3.0 / PI;
    let shift = p.theta_e0 - PI / 6.0;
    floor_to_int((p.pole_pairs * theta_m + shift) * scale).rem_euclid(6) as usize
}

/// §2.4: the conducting pair's current derivative and motor torque. A non-eccentric plant never
/// reads `rotor`, so its rotor need not be kept up to date.
#[inline(always)]
pub(crate) fn conducting_pair(
    s: &Sector,
    eccentric: bool,
    rotor: RotorAngle,
    v: f64,
    i: f64,
    omega_m: f64,
) -> (f64, f64) {
    let k_pair = if eccentric {
        s.k0 + s.kc * rotor.cos + s.ks * rotor.sin
    } else {
        s.k0
    };
    ((v - s.r * i - k_pair * omega_m) * s.inv_l, k_pair * i)
}

/// §2.5: the mesh torque through the backlash gap of half-width `half_gap`, one-sided contact.
/// (δ + b is written δ − (−b), which IEEE 754 defines as the same operation.)
#[inline(always)]
pub(crate) fn mesh_torque(p: &Params, half_gap: f64, delta: f64, relative_speed: f64) -> f64 {
    if delta > half_gap {
        (p.k_g * (delta - half_gap) + p.c_g * relative_speed).max(0.0)
    } else if delta < -half_gap {
        (p.k_g * (delta - -half_gap) + p.c_g * relative_speed).min(0.0)
    } else {
        0.0
    }
}

/// §2.5: the motor speed after one step of Borello's four-case dry friction (static `t_s`,
/// dynamic `t_d`) under the net torque `t_act`. Moving and breakaway share the increment; its
/// direction is the sign of ω_m when moving and of T_act when breaking away.
#[inline(always)]
pub(crate) fn motor_speed(p: &Params, omega_m: f64, t_act: f64, t_s: f64, t_d: f64) -> f64 {
    let increment = |direction: f64| p.dt * (t_act - t_d * direction) * (1.0 / p.j_m);
    if omega_m != 0.0 {
        let next = omega_m + increment(if omega_m > 0.0 { 1.0 } else { -1.0 });
        if next * omega_m < 0.0 { 0.0 } else { next }
    } else if t_act.abs() <= t_s {
        0.0
    } else {
        increment(if t_act > 0.0 { 1.0 } else { -1.0 })
    }
}

/// §2.5: the output speed after one step under the mesh torque `t_c`.
#[inline(always)]
pub(crate) fn user_speed(p: &Params, omega_u: f64, t_c: f64) -> f64 {
    omega_u + p.dt * (t_c - p.c_u * omega_u - p.t_l) * (1.0 / p.j_u)
}
