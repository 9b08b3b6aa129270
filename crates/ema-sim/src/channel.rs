//! Output channels read off the model's state (ema-model.md §2.7): the equivalent current, the
//! three phase currents, the output position and the motor speed. The physics is unchanged; a
//! channel only says which state is sampled.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use crate::command::Sampling;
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

/// Samples channels step by step into a channel-major buffer (`channels.len()` × n_samples):
/// point samples, window means or window RMS over each `dt_sample` window.
pub(crate) struct Readout<'a> {
    channels: &'a [Channel],
    sampling: Sampling,
    steps_per_sample: usize,
    inv_window: f64,
    pole_pairs: f64,
    sector_shift: f64,
    n_samples: usize,
    sums: Vec<f64>,
    step_in_window: usize,
    sample: usize,
    out: &'a mut [f64],
}

impl<'a> Readout<'a> {
    /// # Panics
    /// If `out` is not `channels.len()` × n_samples long (a programming error).
    pub(crate) fn new(
        p: &Params,
        channels: &'a [Channel],
        sampling: Sampling,
        out: &'a mut [f64],
    ) -> Self {
        let n_samples = p.n_samples();
        assert_eq!(out.len(), channels.len() * n_samples, "output buffer size");
        let steps_per_sample = p.steps_per_sample();
        Self {
            channels,
            sampling,
            steps_per_sample,
            inv_window: 1.0 / steps_per_sample as f64,
            pole_pairs: p.pole_pairs,
            sector_shift: p.theta_e0 - std::f64::consts::PI / 6.0,
            n_samples,
            sums: vec![0.0; channels.len()],
            step_in_window: 0,
            sample: 0,
            out,
        }
    }

    /// The phase currents (A, B, C) for pair current `i` at motor angle `theta_m`: the sector
    /// of θ_m (§2.3) routes +i to the pair's positive phase and −i to its negative one.
    fn phase_currents(&self, i: f64, theta_m: f64) -> [f64; 3] {
        let scale = 3.0 / std::f64::consts::PI;
        let sector = floor_to_int((self.pole_pairs * theta_m + self.sector_shift) * scale);
        let (positive, negative) = PAIRS[sector.rem_euclid(6) as usize];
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
            let v = self.value(self.channels[c], state);
            match self.sampling {
                Sampling::Point => self.sums[c] = v,
                Sampling::Window => self.sums[c] += v,
                Sampling::WindowRms => self.sums[c] += v * v,
            }
        }
        self.step_in_window += 1;
        if self.step_in_window < self.steps_per_sample {
            return;
        }
        for (c, sum) in self.sums.iter_mut().enumerate() {
            self.out[c * self.n_samples + self.sample] = match self.sampling {
                Sampling::Point => *sum,
                Sampling::Window => *sum * self.inv_window,
                Sampling::WindowRms => (*sum * self.inv_window).sqrt(),
            };
            *sum = 0.0;
        }
        self.step_in_window = 0;
        self.sample += 1;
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
}
