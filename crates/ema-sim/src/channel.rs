//! Output channels read off the model's state (ema-model.md §2.7): the equivalent current, the
//! three phase currents, the output position and the motor speed. The physics is unchanged; a
//! channel only says which state is sampled.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use crate::command::{HALL_INTERVALS, Sampling};
use crate::model::{PAIRS, floor_to_int};
use crate::params::Params;

/// One signal an EMA controller measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Channel {
    /// The conducting pair's current i, A (the paper's "current").
    #[serde(rename = "i")]
    I,
    /// Phase A's current, A: +i while A is the pair's positive phase, −i while negative, else 0.
    #[serde(rename = "i_a")]
    IA,
    /// Phase B's current, A.
    #[serde(rename = "i_b")]
    IB,
    /// Phase C's current, A.
    #[serde(rename = "i_c")]
    IC,
    /// The user (output) angle θ_U, rad: the position loop's feedback.
    #[serde(rename = "theta_u")]
    ThetaU,
    /// The motor speed ω_m, rad/s (resolver or Hall sensors).
    #[serde(rename = "omega_m")]
    OmegaM,
}

/// Why a channel list was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChannelError {
    /// A name that is not a channel.
    #[error("unknown channel {name:?}: allowed are {}", Channel::allowed())]
    Unknown {
        /// The rejected name.
        name: String,
    },
    /// The same channel twice.
    #[error("channel {name} is listed twice")]
    Duplicate {
        /// The repeated channel.
        name: &'static str,
    },
    /// No channel at all.
    #[error("no channel given: allowed are {}", Channel::allowed())]
    Empty,
}

impl Channel {
    /// Every channel, in the order of §2.7.
    pub const ALL: [Channel; 6] = [
        Channel::I,
        Channel::IA,
        Channel::IB,
        Channel::IC,
        Channel::ThetaU,
        Channel::OmegaM,
    ];

    /// The channel's name: `i`, `i_a`, `i_b`, `i_c`, `theta_u`, `omega_m`.
    pub fn name(self) -> &'static str {
        match self {
            Channel::I => "i",
            Channel::IA => "i_a",
            Channel::IB => "i_b",
            Channel::IC => "i_c",
            Channel::ThetaU => "theta_u",
            Channel::OmegaM => "omega_m",
        }
    }

    /// The channel's unit: `A`, `rad` or `rad/s`.
    pub fn unit(self) -> &'static str {
        match self {
            Channel::I | Channel::IA | Channel::IB | Channel::IC => "A",
            Channel::ThetaU => "rad",
            Channel::OmegaM => "rad/s",
        }
    }

    fn allowed() -> String {
        Channel::ALL.map(Channel::name).join(", ")
    }

    /// A comma-separated list (`i_a,i_b,i_c`), in the given order, each channel once.
    pub fn parse_list(list: &str) -> Result<Vec<Channel>, ChannelError> {
        let mut channels = Vec::new();
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let channel: Channel = name.parse()?;
            if channels.contains(&channel) {
                return Err(ChannelError::Duplicate {
                    name: channel.name(),
                });
            }
            channels.push(channel);
        }
        if channels.is_empty() {
            return Err(ChannelError::Empty);
        }
        Ok(channels)
    }

    /// The list as `parse_list` reads it.
    pub fn join(channels: &[Channel]) -> String {
        channels
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(",")
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Channel {
    type Err = ChannelError;
    fn from_str(s: &str) -> Result<Self, ChannelError> {
        Channel::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| ChannelError::Unknown { name: s.into() })
    }
}

/// The state after one step that the channels read.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ChannelState {
    pub(crate) i: f64,
    pub(crate) theta_m: f64,
    pub(crate) omega_m: f64,
    pub(crate) theta_u: f64,
}

/// Samples channels step by step into a channel-major buffer (`channels.len()` × samples per
/// channel): point samples, window means or window RMS over each `dt_sample` window, and/or the
/// mean over each commutation interval (the Hall samplings).
pub(crate) struct Readout<'a> {
    channels: &'a [Channel],
    sampling: Sampling,
    steps_per_sample: usize,
    inv_window: f64,
    pole_pairs: f64,
    sector_shift: f64,
    time_samples: usize,
    per_channel: usize,
    values: Vec<f64>,
    sums: Vec<f64>,
    step_in_window: usize,
    sample: usize,
    hall: Option<HallIntervals>,
    out: &'a mut [f64],
}

/// The running state of the Hall samplings: interval m (0-based) runs from the step after the
/// rotor first came m sectors away from its start sector, in either direction, to the step at
/// which it first comes m + 1 away (that step included).
struct HallIntervals {
    start_sector: i64,
    finished: usize,
    sums: Vec<f64>,
    steps: usize,
    steps_left: usize,
}

impl<'a> Readout<'a> {
    /// # Panics
    /// If `out` is not `channels.len()` × samples per channel long (a programming error).
    pub(crate) fn new(
        p: &Params,
        channels: &'a [Channel],
        sampling: Sampling,
        out: &'a mut [f64],
    ) -> Self {
        let time_samples = p.n_samples();
        let per_channel = sampling.samples_per_channel(time_samples);
        assert_eq!(
            out.len(),
            channels.len() * per_channel,
            "output buffer size"
        );
        let steps_per_sample = p.steps_per_sample();
        let mut readout = Self {
            channels,
            sampling,
            steps_per_sample,
            inv_window: 1.0 / steps_per_sample as f64,
            pole_pairs: p.pole_pairs,
            sector_shift: p.theta_e0 - std::f64::consts::PI / 6.0,
            time_samples: per_channel - sampling.hall_intervals(),
            per_channel,
            values: vec![0.0; channels.len()],
            sums: vec![0.0; channels.len()],
            step_in_window: 0,
            sample: 0,
            hall: None,
            out,
        };
        if sampling.hall_intervals() > 0 {
            readout.hall = Some(HallIntervals {
                // The motor starts at θ_m = 0 (§2.6).
                start_sector: readout.sector(0.0),
                finished: 0,
                sums: vec![0.0; channels.len()],
                steps: 0,
                steps_left: time_samples * steps_per_sample,
            });
        }
        readout
    }

    /// The commutation sector (§2.3) at motor angle `theta_m`, unwrapped: it counts on past 5.
    fn sector(&self, theta_m: f64) -> i64 {
        let scale = 3.0 / std::f64::consts::PI;
        floor_to_int((self.pole_pairs * theta_m + self.sector_shift) * scale)
    }

    /// The phase currents (A, B, C) for pair current `i` at motor angle `theta_m`: the sector
    /// of θ_m (§2.3) routes +i to the pair's positive phase and −i to its negative one.
    fn phase_currents(&self, i: f64, theta_m: f64) -> [f64; 3] {
        let (positive, negative) = PAIRS[self.sector(theta_m).rem_euclid(6) as usize];
        let mut phases = [0.0; 3];
        phases[positive] = i;
        phases[negative] = -i;
        phases
    }

    fn value(&self, channel: Channel, s: &ChannelState) -> f64 {
        match channel {
            Channel::I => s.i,
            Channel::IA => self.phase_currents(s.i, s.theta_m)[0],
            Channel::IB => self.phase_currents(s.i, s.theta_m)[1],
            Channel::IC => self.phase_currents(s.i, s.theta_m)[2],
            Channel::ThetaU => s.theta_u,
            Channel::OmegaM => s.omega_m,
        }
    }

    /// Takes the state after one step.
    pub(crate) fn take(&mut self, state: &ChannelState) {
        for c in 0..self.channels.len() {
            self.values[c] = self.value(self.channels[c], state);
        }
        if self.hall.is_some() {
            self.take_hall(state.theta_m);
        }
        if self.time_samples > 0 {
            self.take_window();
        }
    }

    fn take_window(&mut self) {
        for (sum, &v) in self.sums.iter_mut().zip(&self.values) {
            match self.sampling {
                Sampling::Point => *sum = v,
                Sampling::WindowRms => *sum += v * v,
                _ => *sum += v,
            }
        }
        self.step_in_window += 1;
        if self.step_in_window < self.steps_per_sample {
            return;
        }
        for (c, sum) in self.sums.iter_mut().enumerate() {
            self.out[c * self.per_channel + self.sample] = match self.sampling {
                Sampling::Point => *sum,
                Sampling::WindowRms => (*sum * self.inv_window).sqrt(),
                _ => *sum * self.inv_window,
            };
            *sum = 0.0;
        }
        self.step_in_window = 0;
        self.sample += 1;
    }

    /// Closes the running interval when the rotor reaches a new sector edge. Intervals that a
    /// single step jumps over, and those the horizon never reaches, take the step's own value:
    /// the limit of an interval's mean as it shrinks to that step.
    fn take_hall(&mut self, theta_m: f64) {
        let sector = self.sector(theta_m);
        let (offset, per_channel) = (self.time_samples, self.per_channel);
        let Some(hall) = self.hall.as_mut() else {
            return;
        };
        hall.steps_left -= 1;
        if hall.finished == HALL_INTERVALS {
            return;
        }
        for (sum, &v) in hall.sums.iter_mut().zip(&self.values) {
            *sum += v;
        }
        hall.steps += 1;
        let distance = usize::try_from((sector - hall.start_sector).unsigned_abs())
            .unwrap_or(usize::MAX)
            .min(HALL_INTERVALS);
        let last_step = hall.steps_left == 0;
        if distance <= hall.finished && !last_step {
            return;
        }
        let inv_steps = 1.0 / hall.steps as f64;
        let through = if last_step { HALL_INTERVALS } else { distance };
        for (c, (sum, &v)) in hall.sums.iter_mut().zip(&self.values).enumerate() {
            let base = c * per_channel + offset;
            self.out[base + hall.finished] = *sum * inv_steps;
            for m in hall.finished + 1..through {
                self.out[base + m] = v;
            }
            *sum = 0.0;
        }
        hall.steps = 0;
        hall.finished = through;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_lists_are_checked() {
        for c in Channel::ALL {
            assert_eq!(c.name().parse::<Channel>(), Ok(c));
            let json = serde_json::to_string(&c).unwrap();
            assert_eq!(json, format!("\"{}\"", c.name()));
        }
        assert_eq!(
            Channel::parse_list("i_a, i_b,i_c"),
            Ok(vec![Channel::IA, Channel::IB, Channel::IC])
        );
        let unknown = Channel::parse_list("i,i_d").unwrap_err();
        assert!(unknown.to_string().contains("\"i_d\""), "{unknown}");
        assert!(
            unknown
                .to_string()
                .contains("i, i_a, i_b, i_c, theta_u, omega_m")
        );
        assert_eq!(
            Channel::parse_list("i,i"),
            Err(ChannelError::Duplicate { name: "i" })
        );
        assert_eq!(Channel::parse_list(" , "), Err(ChannelError::Empty));
        assert_eq!(Channel::join(&[Channel::I, Channel::OmegaM]), "i,omega_m");
    }

    #[test]
    fn phase_currents_follow_the_sector_table() {
        let p = Params::default();
        let mut out = vec![0.0; p.n_samples()];
        let readout = Readout::new(&p, &[Channel::I], Sampling::Point, &mut out);
        // Sector k spans electrical angles [k·60°, (k+1)·60°) of P·θ_m + θ_e0 − 30°; the middle
        // of sector k is at P·θ_m = (k + 1)·60° − θ_e0 (in radians, /P for θ_m).
        let sixty = std::f64::consts::PI / 3.0;
        let want = [
            [2.0, -2.0, 0.0], // (A, B)
            [2.0, 0.0, -2.0], // (A, C)
            [0.0, 2.0, -2.0], // (B, C)
            [-2.0, 2.0, 0.0], // (B, A)
            [-2.0, 0.0, 2.0], // (C, A)
            [0.0, -2.0, 2.0], // (C, B)
        ];
        for (k, phases) in want.iter().enumerate() {
            let theta_m = ((k as f64 + 1.0) * sixty - p.theta_e0) / p.pole_pairs;
            assert_eq!(&readout.phase_currents(2.0, theta_m), phases, "sector {k}");
            // One electrical turn later, the same sector.
            let turn = theta_m + 2.0 * std::f64::consts::PI / p.pole_pairs;
            assert_eq!(
                &readout.phase_currents(2.0, turn),
                phases,
                "sector {k} + 360°"
            );
        }
    }

    /// θ_m in the middle of the sector `away` sectors above (or below, if negative) the start one.
    fn sectors_away(p: &Params, away: i64) -> f64 {
        // The start sector spans P·θ_m in [−π/6, π/6) (θ_e0 = 0); each sector is π/3 wide.
        away as f64 * std::f64::consts::PI / 3.0 / p.pole_pairs
    }

    #[test]
    fn hall_intervals_close_at_first_crossings_in_either_direction() {
        let p = Params::default();
        let steps = p.n_samples() * p.steps_per_sample();
        let mut out = vec![0.0; 2 * HALL_INTERVALS];
        let channels = [Channel::I, Channel::ThetaU];
        let mut readout = Readout::new(&p, &channels, Sampling::Hall, &mut out);
        // Steps 1..=10 in the start sector, step 11 one sector up, step 12 three up (interval 2
        // jumped over), steps 13..=20 back to the start, step 21 four sectors down, then there
        // to the horizon: i is the step number, θ_U its square.
        let angle = |s: usize| match s {
            1..=10 => 0.0,
            11 => sectors_away(&p, 1),
            12 => sectors_away(&p, 3),
            13..=20 => 0.0,
            _ => sectors_away(&p, -4),
        };
        for s in 1..=steps {
            let i = s as f64;
            readout.take(&ChannelState {
                i,
                theta_m: angle(s),
                omega_m: 0.0,
                theta_u: i * i,
            });
        }
        let mean = |range: std::ops::RangeInclusive<usize>| {
            let n = range.clone().count() as f64;
            range.map(|s| s as f64).sum::<f64>() / n
        };
        let last = steps as f64;
        let mut want = vec![mean(1..=11), 12.0, 12.0, mean(13..=21), mean(22..=steps)];
        want.resize(HALL_INTERVALS, last);
        assert_eq!(&out[..HALL_INTERVALS], &want[..]);
        assert_eq!(out[HALL_INTERVALS + 1], 144.0);
        assert_eq!(out[2 * HALL_INTERVALS - 1], last * last);
    }

    #[test]
    fn window_hall_is_the_window_means_then_the_interval_means() {
        let p = Params::default();
        let (n, h) = (p.n_samples(), HALL_INTERVALS);
        let channels = [Channel::I, Channel::IA];
        let run = |sampling: Sampling, per_channel: usize| {
            let mut out = vec![0.0; channels.len() * per_channel];
            let mut readout = Readout::new(&p, &channels, sampling, &mut out);
            for s in 1..=n * p.steps_per_sample() {
                let t = s as f64 * p.dt;
                readout.take(&ChannelState {
                    i: (40.0 * t).sin(),
                    theta_m: 20.0 * t,
                    omega_m: 20.0,
                    theta_u: 0.2 * t,
                });
            }
            out
        };
        let (window, hall, both) = (
            run(Sampling::Window, n),
            run(Sampling::Hall, h),
            run(Sampling::WindowHall, n + h),
        );
        for c in 0..channels.len() {
            let row = &both[c * (n + h)..(c + 1) * (n + h)];
            assert_eq!(&row[..n], &window[c * n..(c + 1) * n]);
            assert_eq!(&row[n..], &hall[c * h..(c + 1) * h]);
        }
        // θ_m = 20 t first reaches the edge P·θ_m = π/6 at step ⌈π / (24 · 20 · dt)⌉ = 655.
        let first: f64 = (1..=655)
            .map(|s| (40.0 * s as f64 * p.dt).sin())
            .sum::<f64>()
            / 655.0;
        assert!(
            (hall[0] - first).abs() < 1e-12,
            "{} against {first}",
            hall[0]
        );
    }
}
