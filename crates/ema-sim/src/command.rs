//! Position commands and output resampling modes (ema-model.md, sections 2.1 and 2.6).

use serde::{Deserialize, Serialize};
use std::fmt;

/// The position demand at the user shaft, rad.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Command {
    /// θ_cmd(t) = amplitude for t ≥ 0.
    Step {
        /// Step height, rad.
        amplitude: f64,
    },
    /// θ_cmd(t) = amplitude · sin(2π · frequency · t).
    Sine {
        /// Peak, rad.
        amplitude: f64,
        /// Frequency, Hz.
        frequency: f64,
    },
    /// A user-supplied demand, linear between the given points and held beyond the ends.
    Series {
        /// Strictly increasing times, s.
        times: Vec<f64>,
        /// Demands at those times, rad.
        positions: Vec<f64>,
    },
}

/// The named position commands (those a design file or a command line may choose).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum CommandKind {
    /// 0.1 rad step at t = 0 (the paper's).
    Step,
    /// 0.05 rad sine at 4 Hz.
    Sine,
}

impl CommandKind {
    /// The command.
    pub fn command(self) -> Command {
        match self {
            CommandKind::Step => Command::step(),
            CommandKind::Sine => Command::sine(),
        }
    }
}

impl Command {
    /// The specification's default: a 0.1 rad step.
    pub fn step() -> Self {
        Command::Step { amplitude: 0.1 }
    }

    /// The specification's sine option: 0.05 rad at 4 Hz.
    pub fn sine() -> Self {
        Command::Sine {
            amplitude: 0.05,
            frequency: 4.0,
        }
    }

    /// A validated user series.
    pub fn series(times: Vec<f64>, positions: Vec<f64>) -> Result<Self, CommandError> {
        let cmd = Command::Series { times, positions };
        cmd.validate()?;
        Ok(cmd)
    }

    /// Checks the command's numbers.
    pub fn validate(&self) -> Result<(), CommandError> {
        match self {
            Command::Step { amplitude } => finite("amplitude", *amplitude),
            Command::Sine {
                amplitude,
                frequency,
            } => {
                finite("amplitude", *amplitude)?;
                finite("frequency", *frequency)
            }
            Command::Series { times, positions } => {
                if times.is_empty() {
                    return Err(CommandError::EmptySeries);
                }
                if times.len() != positions.len() {
                    return Err(CommandError::LengthMismatch {
                        times: times.len(),
                        positions: positions.len(),
                    });
                }
                for (row, (&t, &p)) in times.iter().zip(positions).enumerate() {
                    if !t.is_finite() || !p.is_finite() {
                        return Err(CommandError::NotFinite { row });
                    }
                    if row > 0 && t <= times[row - 1] {
                        return Err(CommandError::NotIncreasing { row, time: t });
                    }
                }
                Ok(())
            }
        }
    }

    /// The demand at time `t`, rad.
    pub fn at(&self, t: f64) -> f64 {
        match self {
            Command::Step { amplitude } => *amplitude,
            Command::Sine {
                amplitude,
                frequency,
            } => amplitude * (2.0 * std::f64::consts::PI * frequency * t).sin(),
            Command::Series { times, positions } => interpolate(times, positions, t),
        }
    }

    /// A short, stable label naming the command and its numbers, part of a dataset's identity.
    pub fn label(&self) -> String {
        match self {
            Command::Step { amplitude } => format!("step({amplitude})"),
            Command::Sine {
                amplitude,
                frequency,
            } => format!("sine({amplitude},{frequency})"),
            Command::Series { times, .. } => {
                let json = serde_json::to_vec(self).expect("a command always serialises");
                let digest = <sha2::Sha256 as sha2::Digest>::digest(&json);
                let short: String = digest[..6].iter().map(|b| format!("{b:02x}")).collect();
                format!("series({} points,{short})", times.len())
            }
        }
    }
}

fn finite(field: &'static str, value: f64) -> Result<(), CommandError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(CommandError::NotFiniteField { field, value })
    }
}

fn interpolate(times: &[f64], positions: &[f64], t: f64) -> f64 {
    let after = times.partition_point(|&ti| ti <= t);
    if after == 0 {
        return positions[0];
    }
    if after == times.len() {
        return positions[times.len() - 1];
    }
    let (t0, t1) = (times[after - 1], times[after]);
    let (p0, p1) = (positions[after - 1], positions[after]);
    p0 + (p1 - p0) * (t - t0) / (t1 - t0)
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.label())
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// A number that is NaN or infinite.
    #[error("command {field} = {value} must be finite")]
    NotFiniteField {
        /// Field name.
        field: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A series without points.
    #[error("a command series needs at least one (t, position) point")]
    EmptySeries,
    /// Times and positions of different lengths.
    #[error("a command series has {times} times but {positions} positions")]
    LengthMismatch {
        /// Number of times.
        times: usize,
        /// Number of positions.
        positions: usize,
    },
    /// A non-finite time or position.
    #[error("command series row {row} holds a non-finite number")]
    NotFinite {
        /// 0-based row.
        row: usize,
    },
    /// Times that do not strictly increase.
    #[error("command series time at row {row} ({time} s) does not increase strictly")]
    NotIncreasing {
        /// 0-based row.
        row: usize,
        /// The offending time, s.
        time: f64,
    },
}

/// How the fine current trace becomes the output samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// The value at each sample instant t_n = n · dt_sample (the paper's protocol).
    #[default]
    Point,
    /// The mean over each sampling window (anti-aliased).
    Window,
    /// The root mean square over each sampling window, as a true-RMS sensor reports it.
    WindowRms,
    /// The mean over each of the first 28 commutation intervals (between two Hall-sensor
    /// edges): samples that follow the rotor, not the clock.
    Hall,
    /// The window means, then the 28 commutation-interval means (hall), channel by channel.
    WindowHall,
}

/// Commutation intervals a Hall sampling reads. Under the step command every signal of the
/// simple preset's database crosses at least 29 sector edges before the horizon, the slowest
/// corner of the complete box (k1, k2, k4, k5, k7 at 0.75, the others at 0.25) 27: an interval
/// the horizon cuts ends there, and its mean moves continuously as its end edge leaves the run.
pub const HALL_INTERVALS: usize = 28;

impl Sampling {
    /// Every sampling, in the order of the command line's list.
    pub const ALL: [Sampling; 5] = [
        Sampling::Point,
        Sampling::Window,
        Sampling::WindowRms,
        Sampling::Hall,
        Sampling::WindowHall,
    ];

    /// `"point"`, `"window"`, `"window_rms"`, `"hall"` or `"window_hall"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Sampling::Point => "point",
            Sampling::Window => "window",
            Sampling::WindowRms => "window_rms",
            Sampling::Hall => "hall",
            Sampling::WindowHall => "window_hall",
        }
    }

    /// Whether the samples include one per `dt_sample` window (all but [`Sampling::Hall`]).
    pub fn has_time_samples(self) -> bool {
        self != Sampling::Hall
    }

    /// Commutation-interval samples per channel: [`HALL_INTERVALS`] or 0.
    pub fn hall_intervals(self) -> usize {
        match self {
            Sampling::Hall | Sampling::WindowHall => HALL_INTERVALS,
            _ => 0,
        }
    }

    /// Samples per channel when the horizon holds `time_samples` sampling windows.
    pub fn samples_per_channel(self, time_samples: usize) -> usize {
        let time = if self.has_time_samples() {
            time_samples
        } else {
            0
        };
        time + self.hall_intervals()
    }
}

impl fmt::Display for Sampling {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Sampling {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Sampling::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| {
                let allowed: Vec<&str> = Sampling::ALL.iter().map(|x| x.as_str()).collect();
                format!("unknown sampling {s:?}: allowed are {}", allowed.join(", "))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_interpolates_and_holds() {
        let c = Command::series(vec![0.0, 0.1, 0.2], vec![0.0, 0.1, 0.1]).unwrap();
        assert_eq!(c.at(-1.0), 0.0);
        assert!((c.at(0.05) - 0.05).abs() < 1e-15);
        assert_eq!(c.at(0.15), 0.1);
        assert_eq!(c.at(9.0), 0.1);
    }

    #[test]
    fn bad_series_rejected() {
        assert_eq!(
            Command::series(vec![], vec![]),
            Err(CommandError::EmptySeries)
        );
        assert!(matches!(
            Command::series(vec![0.0, 0.0], vec![1.0, 2.0]),
            Err(CommandError::NotIncreasing { row: 1, .. })
        ));
        assert!(matches!(
            Command::series(vec![0.0], vec![f64::NAN]),
            Err(CommandError::NotFinite { row: 0 })
        ));
        assert!(matches!(
            Command::series(vec![0.0], vec![1.0, 2.0]),
            Err(CommandError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn samplings_round_trip_and_size_their_signals() {
        for sampling in Sampling::ALL {
            assert_eq!(sampling.as_str().parse::<Sampling>(), Ok(sampling));
            let json = serde_json::to_string(&sampling).unwrap();
            assert_eq!(json, format!("\"{}\"", sampling.as_str()));
        }
        let unknown = "hal".parse::<Sampling>().unwrap_err();
        assert!(
            unknown.contains("point, window, window_rms, hall, window_hall"),
            "{unknown}"
        );
        let sizes = Sampling::ALL.map(|s| s.samples_per_channel(100));
        assert_eq!(sizes, [100, 100, 100, HALL_INTERVALS, 100 + HALL_INTERVALS]);
    }

    #[test]
    fn labels_identify_commands() {
        assert_eq!(Command::step().label(), "step(0.1)");
        assert_eq!(Command::sine().label(), "sine(0.05,4)");
        let a = Command::series(vec![0.0, 1.0], vec![0.0, 0.1])
            .unwrap()
            .label();
        let b = Command::series(vec![0.0, 1.0], vec![0.0, 0.2])
            .unwrap()
            .label();
        assert_ne!(a, b);
    }
}
