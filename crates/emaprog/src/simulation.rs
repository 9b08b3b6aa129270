//! One simulation as `emaprog simulate` and the Python binding's `simulate` run it: the command
//! series it reads, the channels it samples (with measurement noise on the currents), and the
//! fine trace it writes as CSV and draws next to the samples.

use crate::plot::{Chart, Mark, Series};
use ema_sim::{
    Channel, Command, CommandError, FaultVector, FineTrace, Params, Sampling, SimError, Simulator,
};
use std::fmt::Write as _;
use std::num::ParseFloatError;
use std::path::{Path, PathBuf};

/// What to simulate: the settings of `emaprog simulate`.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The fault levels k1..k8.
    pub k: FaultVector,
    /// The position command.
    pub command: Command,
    /// How the fine trace becomes the output samples.
    pub sampling: Sampling,
    /// The output channels, in order (each once, at least one).
    pub channels: Vec<Channel>,
    /// Sample period, s [default: the parameters' 5 ms].
    pub dt_sample: Option<f64>,
    /// Gaussian measurement noise on every current channel (unit A), standard deviation, A.
    pub noise: f64,
    /// Seed of the noise (channel c draws from stream c).
    pub seed: u64,
}

impl Request {
    /// The paper's signal of `k`: the pair current under the step command, point samples every
    /// 5 ms, no noise.
    pub fn new(k: FaultVector) -> Self {
        Self {
            k,
            command: Command::step(),
            sampling: Sampling::Point,
            channels: vec![Channel::I],
            dt_sample: None,
            noise: 0.0,
            seed: 0,
        }
    }
}

/// Why a simulation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// A noise level that is not a standard deviation.
    #[error("noise {0} must be a finite standard deviation >= 0 A")]
    Noise(f64),
    /// No channel, or one named twice.
    #[error("channels {0:?}: give one or more of i, i_a, i_b, i_c, theta_u, omega_m, each once")]
    Channels(String),
    /// Parameters (the sample period) the simulator refuses.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// A simulated signal.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The simulator that ran (parameters, command, sampling).
    pub sim: Simulator,
    /// The channels, in the order of [`Self::samples`].
    pub channels: Vec<Channel>,
    /// Every channel's samples, channel after channel (channels × [`Simulator::n_samples`]).
    pub samples: Vec<f64>,
    /// The output angle θ_U at the end of the run, rad.
    pub theta_u_final: f64,
}

impl Simulation {
    /// The samples of channel number `c` (in [`Self::channels`] order).
    pub fn channel(&self, c: usize) -> &[f64] {
        let n = self.sim.n_samples();
        &self.samples[c * n..(c + 1) * n]
    }
}

/// Simulates `request.k` and samples its channels, adding the noise to the current channels.
pub fn simulate(request: &Request) -> Result<Simulation, SimulateError> {
    if !(request.noise.is_finite() && request.noise >= 0.0) {
        return Err(SimulateError::Noise(request.noise));
    }
    let channels = &request.channels;
    if channels.is_empty() || (1..channels.len()).any(|c| channels[..c].contains(&channels[c])) {
        return Err(SimulateError::Channels(Channel::join(channels)));
    }
    let params = Params {
        dt_sample: request.dt_sample.unwrap_or(Params::default().dt_sample),
        ..Params::default()
    };
    let sim = Simulator::new(params, request.command.clone(), request.sampling)?;
    let n = sim.n_samples();
    let mut samples = vec![0.0; channels.len() * n];
    let theta_u_final = sim.run_channels_into(&request.k, channels, &mut samples);
    for (c, channel) in channels.iter().enumerate() {
        if channel.unit() == "A" {
            let values = &mut samples[c * n..(c + 1) * n];
            ema_sim::add_measurement_noise(values, request.noise, request.seed, c as u64);
        }
    }
    Ok(Simulation {
        sim,
        channels: channels.clone(),
        samples,
        theta_u_final,
    })
}

/// Why a command series file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SeriesError {
    /// The file could not be read.
    #[error("reading {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The header lacks `t` or `position`.
    #[error("{}: the header must name the columns `t` and `position`", path.display())]
    Header {
        /// The file.
        path: PathBuf,
    },
    /// A data row is shorter than the header's `t` or `position` column.
    #[error("{}: data row {row} is missing a column", path.display())]
    MissingCell {
        /// The file.
        path: PathBuf,
        /// 1-based data row (the header not counted).
        row: usize,
    },
    /// A cell of `t` or `position` is not a number.
    #[error("{}: data row {row} holds a non-number", path.display())]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// 1-based data row (the header not counted).
        row: usize,
        /// The cause.
        #[source]
        source: ParseFloatError,
    },
    /// The numbers do not make a command series.
    #[error("{}", path.display())]
    Command {
        /// The file.
        path: PathBuf,
        /// What is wrong with them.
        #[source]
        source: CommandError,
    },
}

/// Reads a `t,position` CSV (s and rad; other columns and blank lines ignored, the header's
/// names in any case) into a command series.
pub fn read_series(path: &Path) -> Result<Command, SeriesError> {
    let text = std::fs::read_to_string(path).map_err(|source| SeriesError::Read {
        path: path.into(),
        source,
    })?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(|h| h.trim().to_ascii_lowercase())
        .collect();
    let column = |name: &str| header.iter().position(|h| h == name);
    let (Some(t_col), Some(p_col)) = (column("t"), column("position")) else {
        return Err(SeriesError::Header { path: path.into() });
    };
    let (mut times, mut positions) = (Vec::new(), Vec::new());
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |col: usize| series_cell(&cells, col, path, i + 1);
        times.push(cell(t_col)?);
        positions.push(cell(p_col)?);
    }
    Command::series(times, positions).map_err(|source| SeriesError::Command {
        path: path.into(),
        source,
    })
}

/// The number in column `col` of data row `row` of the series file `path`.
fn series_cell(cells: &[&str], col: usize, path: &Path, row: usize) -> Result<f64, SeriesError> {
    let cell = cells.get(col).ok_or_else(|| SeriesError::MissingCell {
        path: path.into(),
        row,
    })?;
    cell.parse::<f64>()
        .map_err(|source| SeriesError::NotANumber {
            path: path.into(),
            row,
            source,
        })
}

/// The fine trace and the output samples on one chart, like the paper's Fig. 2.
pub fn fine_and_coarse_chart(
    k: &FaultVector,
    sim: &Simulator,
    fine: &FineTrace,
    t: &[f64],
    coarse: &[f64],
) -> Chart {
    Chart {
        title: format!("EMA current, k = [{k}] ({} sampling)", sim.sampling()),
        x_label: "t [s]".into(),
        y_label: "current [A]".into(),
        series: vec![
            Series::new(
                "fine (every 10 µs step)",
                &fine.t,
                &fine.current,
                Mark::Line,
            ),
            Series::new(
                format!("sampled every 5 ms ({})", sim.sampling()),
                t,
                coarse,
                Mark::LineWithDots,
            ),
        ],
    }
}

/// Every step of the fine trace as CSV (header row; SI units in the names).
pub fn fine_csv(fine: &FineTrace) -> String {
    let mut w = String::with_capacity(fine.t.len() * 160);
    w.push_str(
        "t_s,current_a,i_ref_a,voltage_v,theta_m_rad,omega_m_rad_s,theta_u_rad,omega_u_rad_s\n",
    );
    for s in 0..fine.t.len() {
        let _ = writeln!(
            w,
            "{},{},{},{},{},{},{},{}",
            fine.t[s],
            fine.current[s],
            fine.i_ref[s],
            fine.voltage[s],
            fine.theta_m[s],
            fine.omega_m[s],
            fine.theta_u[s],
            fine.omega_u[s]
        );
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series_of(text: &str) -> Result<Command, SeriesError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("series.csv");
        std::fs::write(&path, text).unwrap();
        read_series(&path)
    }

    #[test]
    fn a_series_file_names_its_bad_row() {
        assert!(series_of("T, Position\n0, 0\n\n0.1, 0.2\n").is_ok());
        let bad = series_of("t,position\n0,0\n0.1\n").unwrap_err();
        assert!(
            matches!(bad, SeriesError::MissingCell { row: 2, .. }),
            "{bad}"
        );
        let bad = series_of("t,position\n0,x\n").unwrap_err();
        assert!(bad.to_string().ends_with(": data row 1 holds a non-number"));
        let bad = series_of("time,position\n0,0\n").unwrap_err();
        assert!(matches!(bad, SeriesError::Header { .. }));
    }

    #[test]
    fn the_pair_current_is_the_simulators_and_bad_settings_are_refused() {
        let k = FaultVector::with_levels(&[0, 2], &[0.3, 0.6]).unwrap();
        let out = simulate(&Request::new(k)).unwrap();
        assert_eq!(out.samples, Simulator::nominal().run(&k).current);
        let refused = |edit: fn(&mut Request)| {
            let mut request = Request::new(k);
            edit(&mut request);
            simulate(&request).unwrap_err().to_string()
        };
        assert!(refused(|r| r.noise = -1.0).contains("noise -1"));
        assert!(refused(|r| r.channels.clear()).contains("one or more"));
        assert!(refused(|r| r.channels = vec![Channel::IA, Channel::IA]).contains("each once"));
        assert!(refused(|r| r.dt_sample = Some(0.003)).contains("dt_sample"));
    }
}
