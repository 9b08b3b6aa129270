//! One module per subcommand: argument parsing and printing only; the work lives in the library.

pub mod bench;
pub mod calibrate;
pub mod dataset;
pub mod evaluate;
pub mod export;
pub mod identifiability;
pub mod identify;
pub mod prognose;
pub mod reproduce;
pub mod scenario;
pub mod simulate;
pub mod train;

use anyhow::Context;
use ema_sim::{Channel, Params, Sampling, fault_index};

/// How a simulated signal is recorded, for the commands that simulate their own signals.
#[derive(clap::Args, Debug)]
pub struct SignalArgs {
    /// Sampling of the signal.
    #[arg(long, value_enum, default_value = "point")]
    pub sampling: Sampling,
    /// The channels of the signal, comma-separated: i, i_a, i_b, i_c, theta_u, omega_m.
    #[arg(long, value_name = "CH,...", default_value = "i")]
    channels: String,
    /// Sample period, s (a whole multiple of the 10 µs step that divides the 0.5 s horizon)
    /// [default: 0.005].
    #[arg(long, value_name = "S")]
    dt_sample: Option<f64>,
}

impl SignalArgs {
    /// The channels asked for.
    pub fn channels(&self) -> anyhow::Result<Vec<Channel>> {
        Channel::parse_list(&self.channels).context("--channels")
    }

    /// The default parameters at the sample period asked for.
    pub fn params(&self) -> Params {
        Params {
            dt_sample: self.dt_sample.unwrap_or(Params::default().dt_sample),
            ..Params::default()
        }
    }
}

/// The numbers of a comma-separated list given to `flag` (`--noise-percent 0.5,1`).
pub fn parse_numbers(flag: &str, list: &str) -> anyhow::Result<Vec<f64>> {
    list.split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("{flag} {list:?} must be numbers separated by commas"))
}

/// The 0-based faults of a `--faults k1,k2,...` list.
pub fn parse_faults(list: &str) -> anyhow::Result<Vec<usize>> {
    list.split(',')
        .map(fault_index)
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("--faults {list:?}"))
}
