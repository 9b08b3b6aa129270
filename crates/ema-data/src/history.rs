//! One actuator's history: a sampled signal per flight cycle, cycle after cycle.
//!
//! On disk either a CSV in long format — columns `cycle`, `t` (s) and one column per channel
//! named as in a signal file (`current` or `i` for the motor current, see
//! [`crate::signal::column_names`]), one row per sample, each cycle's samples together in time
//! order — or one scenario of a scenario file ([`crate::scenario`]). Cycles must be consecutive
//! integers, each once, each with the network's number of samples.

use crate::scenario::{ScenarioError, Scenarios};
use crate::signal::column_names;
use ema_sim::Channel;
use std::path::Path;

/// Why a history cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum HistoryError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The history is malformed; the message says where and what is allowed.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A scenario file that cannot be read.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
}

/// The signals of consecutive flight cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct History {
    /// The cycle numbers, consecutive.
    pub cycles: Vec<u64>,
    /// One signal per cycle (channels × samples values each), cycle after cycle.
    pub signals: Vec<f64>,
}

impl History {
    /// Values per signal.
    pub fn signal_width(&self) -> usize {
        self.signals.len() / self.cycles.len().max(1)
    }

    /// Scenario `scenario` of a scenario file.
    pub fn from_scenarios(scenarios: &Scenarios, scenario: usize) -> Result<Self, HistoryError> {
        let count = scenarios.spec.scenarios;
        if scenario >= count {
            return Err(HistoryError::Format {
                path: "scenario file".into(),
                message: format!(
                    "scenario {scenario} does not exist: allowed are 0..{}",
                    count - 1
                ),
            });
        }
        let rows = scenarios.rows_of(scenario);
        let w = scenarios.signal_width();
        Ok(Self {
            cycles: (0..rows.len() as u64).collect(),
            signals: scenarios.signals[rows.start * w..rows.end * w].to_vec(),
        })
    }

    /// Reads a CSV history of `channels`, `samples` samples per channel and cycle.
    pub fn read_csv(
        path: &Path,
        channels: &[Channel],
        samples: usize,
    ) -> Result<Self, HistoryError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| HistoryError::Io {
            path: name.clone(),
            source,
        })?;
        parse_csv(&text, channels, samples).map_err(|message| HistoryError::Format {
            path: name,
            message,
        })
    }
}

/// One data row: its line number, cycle, time and channel values.
struct Row {
    line: usize,
    cycle: u64,
    t: f64,
    values: Vec<f64>,
}

fn parse_csv(text: &str, channels: &[Channel], samples: usize) -> Result<History, String> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (_, header) = lines
        .next()
        .ok_or("empty file: the first row must name the columns (cycle,t,current)")?;
    let columns: Vec<String> = header
        .split(',')
        .map(|c| c.trim().trim_matches('"').to_ascii_lowercase())
        .collect();
    let find = |wanted: &[&str]| columns.iter().position(|c| wanted.contains(&c.as_str()));
    let cycle_col =
        find(&["cycle"]).ok_or_else(|| format!("no `cycle` column in the header {header:?}"))?;
    let t_col =
        find(&["t", "t_s"]).ok_or_else(|| format!("no `t` column in the header {header:?}"))?;
    let channel_cols = channels
        .iter()
        .map(|&c| {
            find(column_names(c)).ok_or_else(|| {
                format!(
                    "no column for channel {c} (named one of {:?}) in the header {header:?}",
                    column_names(c)
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let rows = lines
        .map(|(line, text)| parse_row(line, text, cycle_col, t_col, &channel_cols, &columns))
        .collect::<Result<Vec<Row>, _>>()?;
    group_cycles(&rows, channels.len(), samples)
}

fn parse_row(
    line: usize,
    text: &str,
    cycle_col: usize,
    t_col: usize,
    channel_cols: &[usize],
    columns: &[String],
) -> Result<Row, String> {
    let cells: Vec<&str> = text.split(',').map(str::trim).collect();
    let number = |col: usize| -> Result<f64, String> {
        let cell = cells
            .get(col)
            .ok_or_else(|| format!("line {line} has no `{}` cell", columns[col]))?;
        let value: f64 = cell
            .parse()
            .map_err(|_| format!("line {line}: `{}` = {cell:?} is not a number", columns[col]))?;
        if value.is_finite() {
            Ok(value)
        } else {
            Err(format!(
                "line {line}: `{}` = {cell} is not finite",
                columns[col]
            ))
        }
    };
    let cycle = number(cycle_col)?;
    if cycle < 0.0 || cycle.fract() != 0.0 || cycle > u32::MAX as f64 {
        return Err(format!(
            "line {line}: cycle {cycle} is not a whole number >= 0"
        ));
    }
    Ok(Row {
        line,
        cycle: cycle as u64,
        t: number(t_col)?,
        values: channel_cols
            .iter()
            .map(|&c| number(c))
            .collect::<Result<_, _>>()?,
    })
}

fn group_cycles(rows: &[Row], n_channels: usize, samples: usize) -> Result<History, String> {
    let mut cycles: Vec<u64> = Vec::new();
    let mut signals = Vec::new();
    for group in rows.chunk_by(|a, b| a.cycle == b.cycle) {
        let (first, cycle) = (group[0].line, group[0].cycle);
        if let Some(&previous) = cycles.last() {
            if cycles.contains(&cycle) {
                return Err(format!(
                    "cycle {cycle} appears twice (again from line {first})"
                ));
            }
            if cycle < previous {
                return Err(format!(
                    "line {first}: cycle {cycle} comes after cycle {previous}: cycles must be in order"
                ));
            }
            if cycle > previous + 1 {
                return Err(format!(
                    "cycles {}..={} are missing (line {first} jumps from {previous} to {cycle})",
                    previous + 1,
                    cycle - 1
                ));
            }
        }
        if group.len() != samples {
            return Err(format!(
                "cycle {cycle} (from line {first}) has {} samples; the network reads {samples} per cycle",
                group.len()
            ));
        }
        if let Some(w) = group.windows(2).find(|w| w[1].t <= w[0].t) {
            return Err(format!(
                "line {}: t = {} does not follow t = {} (times must increase within a cycle)",
                w[1].line, w[1].t, w[0].t
            ));
        }
        cycles.push(cycle);
        for c in 0..n_channels {
            signals.extend(group.iter().map(|r| r.values[c]));
        }
    }
    if cycles.is_empty() {
        return Err("no data rows".into());
    }
    Ok(History { cycles, signals })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(cycles: &[u64], samples: usize) -> String {
        let mut text = String::from("cycle,t,current\n");
        for &c in cycles {
            for s in 0..samples {
                text += &format!(
                    "{c},{},{}\n",
                    0.005 * (s + 1) as f64,
                    c as f64 + s as f64 * 0.1
                );
            }
        }
        text
    }

    #[test]
    fn a_good_history_is_read_cycle_by_cycle() {
        let h = parse_csv(&csv(&[3, 4, 5], 4), &[Channel::I], 4).unwrap();
        assert_eq!(h.cycles, [3, 4, 5]);
        assert_eq!(h.signal_width(), 4);
        assert_eq!(h.signals[4..8], [4.0, 4.1, 4.2, 4.3]);
    }

    #[test]
    fn bad_histories_say_what_is_wrong() {
        let err = |text: &str| parse_csv(text, &[Channel::I], 4).unwrap_err();
        assert!(err(&csv(&[0, 1, 4], 4)).contains("cycles 2..=3 are missing"));
        assert!(err(&csv(&[0, 1, 0], 4)).contains("cycle 0 appears twice"));
        assert!(err(&csv(&[0, 1], 3)).contains("has 3 samples; the network reads 4"));
        assert!(err(&csv(&[1, 0], 4)).contains("must be in order"));
        assert!(err(&csv(&[0], 4).replace("0.1", "NaN")).contains("not finite"));
        assert!(err(&csv(&[0], 4).replace("0.1", "x")).contains("is not a number"));
        assert!(err("t,current\n0,1\n").contains("no `cycle` column"));
        assert!(err("cycle,t,speed\n0,0,1\n").contains("no column for channel"));
        assert!(err(&csv(&[0], 4).replace("0,0.01,", "0,0.001,")).contains("times must increase"));
        assert!(err("cycle,t,current\n").contains("no data rows"));
        assert!(err("cycle,t,current\n-1,0,0\n").contains("whole number"));
    }
}
