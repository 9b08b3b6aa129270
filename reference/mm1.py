"""An independent implementation of the EMA monitoring model `mm-1` in numpy.

Written from `shared/docs/ema-model.md` alone (not from the Rust simulator), so that a network can
be checked on signals the training code's simulator did not make. It simulates a batch of fault
vectors at once: every array below has one entry per simulation, and the 50,000 steps loop in
Python over whole arrays.

    python reference/mm1.py --check     # the model document's golden values (its section 5)
"""

import argparse
import math
import sys

import numpy as np

# Section 4: parameters.
V_DC, POLE_PAIRS, R_PH, L_PH, K_PH, I_MAX = 48.0, 4, 0.5, 1.0e-3, 0.05, 20.0
KP_I, KI_I, GEAR = 6.0, 3000.0, 100.0
J_M, C_M, T_S0, T_D0 = 5e-5, 1e-4, 0.07, 0.05
J_U, C_U, K_G, C_G, T_L = 0.5, 2.0, 2.22e5, 47.0, 0.0
KP0, KI, KD = 100.0, 100.0, 6.0
DT, HORIZON, DT_SAMPLE = 1e-5, 0.5, 5e-3
STEP_COMMAND = 0.1

# Section 2.3: the conducting pair of each sector, phases A = 0, B = 1, C = 2.
PAIRS = np.array([(0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1)])
PHASE_OFFSETS = np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3])
NOMINAL = np.array([0, 0, 0, 0, 0, 0, 0.5, 0.5], dtype=float)


CHANNELS = ("i", "i_a", "i_b", "i_c", "theta_u", "omega_m")
SAMPLINGS = ("point", "window", "window_rms", "hall", "window_hall")
# The Hall samplings: the mean over each of the first 28 commutation intervals. Interval m
# (0-based) runs from the step after the rotor first stood m sectors away from its start sector
# (either direction) to the step at which it first stands m + 1 away. An interval the horizon
# cuts ends at the last step; intervals a step jumps over, or never begun, take that step's value.
HALL_INTERVALS = 28


def simulate(k, sampling="window"):
    """The pair current `i` (A) of each fault vector (rows of `k`, shape (B, 8), each in [0, 1])
    after a 0.1 rad step, sampled every 5 ms. Returns an array of shape (B, 100)."""
    return simulate_channels(k, ("i",), (sampling,))[sampling]["i"]


def simulate_channels(k, channels, samplings=("window",)):
    """The output channels of section 2.7 (`i`, `i_a`, `i_b`, `i_c` in A, `theta_u` in rad,
    `omega_m` in rad/s) of each fault vector, sampled every 5 ms in each of `samplings`: point
    samples at t_n = n·5 ms, window means or window RMS over the steps of each window, the means
    over the first 28 commutation intervals (`hall`) or the window means followed by those
    (`window_hall`), all from one simulation. Returns {sampling: {channel: (B, samples)}}."""
    k = np.atleast_2d(np.asarray(k, dtype=float))
    if k.shape[1] != 8 or np.any(~np.isfinite(k)) or np.any((k < 0) | (k > 1)):
        raise ValueError("k must have 8 columns, each in [0, 1]")
    if not samplings or any(x not in SAMPLINGS for x in samplings):
        raise ValueError(f"samplings must be some of {SAMPLINGS}")
    if not channels or any(c not in CHANNELS for c in channels):
        raise ValueError(f"channels must be some of {CHANNELS}")
    b = len(k)
    rows = np.arange(b)
    # Section 3: k -> physics.
    static = T_S0 * (1 + 4 * k[:, 0])
    dynamic = T_D0 * (1 + 4 * k[:, 0])
    half_gap = 0.01 * k[:, 1] / 2
    shorted = 0.5 * k[:, 2:5]
    zeta = 0.2 * k[:, 5]
    phi = 2 * math.pi * (k[:, 6] - 0.5)
    kp = KP0 * (1 + 0.5 * (2 * k[:, 7] - 1))
    r_phase = R_PH * (1 - shorted)
    l_phase = L_PH * (1 - shorted) ** 2
    k_phase = K_PH * (1 - shorted)

    i = np.zeros(b)
    x_i = np.zeros(b)
    x_p = np.zeros(b)
    theta_m = np.zeros(b)
    omega_m = np.zeros(b)
    theta_u = np.zeros(b)
    omega_u = np.zeros(b)

    steps = round(HORIZON / DT)
    per_sample = round(DT_SAMPLE / DT)
    out = {x: {c: np.zeros((b, steps // per_sample)) for c in channels} for x in SAMPLINGS[:3]}
    sums = {c: np.zeros(b) for c in channels}
    squares = {c: np.zeros(b) for c in channels}
    hall = HallIntervals(b, channels)
    for s in range(steps):
        # 2.2 controller.
        e = STEP_COMMAND - theta_u
        i_ref_u = kp * e + KI * x_p - KD * (omega_m / GEAR)
        i_ref = np.clip(i_ref_u, -I_MAX, I_MAX)
        x_p = np.where((i_ref == i_ref_u) | (e * i_ref_u < 0), x_p + e * DT, x_p)
        e_i = i_ref - i
        v_u = KP_I * e_i + KI_I * x_i
        v = np.clip(v_u, -V_DC, V_DC)
        x_i = np.where((v == v_u) | (e_i * v_u < 0), x_i + e_i * DT, x_i)
        # 2.3 commutation.
        p, n = conducting_pair(theta_m)
        # 2.4 the conducting pair.
        k_now = k_phase * (1 + zeta[:, None] * np.cos(theta_m[:, None] - phi[:, None] - PHASE_OFFSETS))
        r_pair = r_phase[rows, p] + r_phase[rows, n]
        l_pair = l_phase[rows, p] + l_phase[rows, n]
        k_pair = k_now[rows, p] + k_now[rows, n]
        di = (v - r_pair * i - k_pair * omega_m) / l_pair
        torque = k_pair * i
        # 2.5 mesh with backlash, then Borello's four cases.
        delta = theta_m / GEAR - theta_u
        contact = np.where(delta > half_gap, delta - half_gap, np.where(delta < -half_gap, delta + half_gap, 0.0))
        t_c = K_G * contact + C_G * (omega_m / GEAR - omega_u)
        t_c = np.where(contact > 0, np.maximum(t_c, 0.0), np.where(contact < 0, np.minimum(t_c, 0.0), 0.0))
        t_act = torque - C_M * omega_m - t_c / GEAR
        moving = omega_m != 0
        sliding = omega_m + DT * (t_act - dynamic * np.sign(omega_m)) / J_M
        sliding = np.where(sliding * omega_m < 0, 0.0, sliding)
        breakaway = DT * (t_act - dynamic * np.sign(t_act)) / J_M
        omega_m_new = np.where(moving, sliding, np.where(np.abs(t_act) <= static, 0.0, breakaway))
        omega_u_new = omega_u + DT * (t_c - C_U * omega_u - T_L) / J_U
        # 2.6 semi-implicit update, then the output.
        omega_m = omega_m_new
        theta_m = theta_m + omega_m * DT
        omega_u = omega_u_new
        theta_u = theta_u + omega_u * DT
        i = i + di * DT
        # 2.7 the channels, from the updated state (the phases from the updated angle).
        now = read_channels(channels, i, theta_m, theta_u, omega_m)
        hall.take(now, theta_m, last=s == steps - 1)
        for c in channels:
            sums[c] += now[c]
            squares[c] += now[c] ** 2
        if (s + 1) % per_sample == 0:
            column = (s + 1) // per_sample - 1
            for c in channels:
                sampled = {"point": now[c], "window": sums[c] / per_sample,
                           "window_rms": np.sqrt(squares[c] / per_sample)}
                for x in SAMPLINGS[:3]:
                    out[x][c][:, column] = sampled[x]
                sums[c] = np.zeros(b)
                squares[c] = np.zeros(b)
    out["hall"] = hall.out
    out["window_hall"] = {c: np.hstack([out["window"][c], hall.out[c]]) for c in channels}
    return {x: out[x] for x in samplings}


class HallIntervals:
    """The running means of the Hall samplings (see HALL_INTERVALS)."""

    def __init__(self, b, channels):
        self.sums = {c: np.zeros(b) for c in channels}
        self.steps = np.zeros(b)
        self.done = np.zeros(b, dtype=int)
        self.out = {c: np.zeros((b, HALL_INTERVALS)) for c in channels}

    def take(self, now, theta_m, last):
        # Sector boundaries of section 2.3 (θ_e0 = 0) at P·θ_m = π/6 + j·π/3, counted unwrapped;
        # the start angle θ_m = 0 lies in the sector just below the boundary j = 0.
        away = np.abs(np.floor((POLE_PAIRS * theta_m - math.pi / 6) / (math.pi / 3)) + 1)
        away = np.minimum(away, HALL_INTERVALS).astype(int)
        running = self.done < HALL_INTERVALS
        for c in self.sums:
            self.sums[c] += now[c]
        self.steps += 1
        closing = running & ((away > self.done) | last)
        for r in np.flatnonzero(closing):
            through = HALL_INTERVALS if last else away[r]
            for c in self.sums:
                self.out[c][r, self.done[r]] = self.sums[c][r] / self.steps[r]
                self.out[c][r, self.done[r] + 1:through] = now[c][r]
                self.sums[c][r] = 0.0
            self.steps[r] = 0
            self.done[r] = through


def conducting_pair(theta_m):
    """Section 2.3: the phases (p, n) the current flows into and out of at rotor angle
    `theta_m` (θ_e0 = 0); `% 6` folds an angle that rounds up to 2π back into sector 0."""
    theta_c = np.mod(POLE_PAIRS * theta_m - math.pi / 6, 2 * math.pi)
    sector = np.floor(theta_c / (math.pi / 3)).astype(int) % 6
    return PAIRS[sector, 0], PAIRS[sector, 1]


def read_channels(channels, i, theta_m, theta_u, omega_m):
    """The values of `channels` at this step: i_p = +i, i_n = −i and 0 in the third phase of the
    updated angle's sector."""
    now = {"i": i, "theta_u": theta_u, "omega_m": omega_m}
    if any(c.startswith("i_") for c in channels):
        p, n = conducting_pair(theta_m)
        phases = np.zeros((len(i), 3))
        rows = np.arange(len(i))
        phases[rows, p] = i
        phases[rows, n] = -i
        now.update(i_a=phases[:, 0], i_b=phases[:, 1], i_c=phases[:, 2])
    return {c: now[c] for c in channels}


# Section 5: golden point samples (A) at n = 1, 2, 3, 4, 5, 10, 20, 50, 100.
GOLDEN_SAMPLES = [1, 2, 3, 4, 5, 10, 20, 50, 100]
GOLDEN = {
    "nominal": (NOMINAL, [8.0183, 5.5789, 4.0213, 2.9224, 1.9745, -0.2441, -0.2860, 0.4715, 0.4747]),
    "all ones": (np.ones(8), [12.1276, 10.5836, 13.1620, 10.3645, 8.5915, 4.9340, 1.6445, 4.0648, 4.9573]),
}


def check_golden(tolerance=1e-3):
    """Compares point samples with the model document's golden values; returns the largest gap."""
    cases = list(GOLDEN.values())
    trace = simulate(np.array([k for k, _ in cases]), sampling="point")
    worst = 0.0
    for (name, (_, expected)), row in zip(GOLDEN.items(), trace):
        got = row[np.array(GOLDEN_SAMPLES) - 1]
        gap = float(np.max(np.abs(got - expected)))
        worst = max(worst, gap)
        print(f"{name}: max |i - golden| = {gap:.2e} A")
    if worst > tolerance:
        sys.exit(f"golden values missed by {worst:.2e} A (tolerance {tolerance:.0e})")
    return worst


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="compare with the golden values")
    args = parser.parse_args()
    if args.check:
        check_golden()
    else:
        parser.print_help()
