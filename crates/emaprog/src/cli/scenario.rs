//! `emaprog scenario generate`: degradation scenarios with known truth.

use anyhow::Result;
use ema_sim::Command;
use emaprog::scenario::{GrowthLaw, ScenarioSpec};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// Scenario subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Scenario {
    /// Simulate actuators whose faults grow cycle after cycle, one signal per flight cycle.
    Generate(GenerateArgs),
}

/// Arguments of `emaprog scenario generate`.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// The growing faults, comma-separated (the rest stay nominal).
    #[arg(long, value_name = "k1,k2,...")]
    faults: String,
    /// Flight cycles per scenario.
    #[arg(long, default_value_t = 300)]
    cycles: usize,
    /// Number of scenarios.
    #[arg(long, default_value_t = 100)]
    scenarios: usize,
    /// Growth law of every fault: linear, exponential or power.
    #[arg(long, default_value = "linear")]
    law: GrowthLaw,
    /// Seed of the draws and the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Measurement noise, standard deviation in % of each channel's RMS in each signal.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    noise_percent: f64,
    /// How the signals are recorded (match the network's).
    #[command(flatten)]
    signal: super::SignalArgs,
    /// The Parquet file to write.
    #[arg(long, value_name = "FILE.parquet")]
    out: PathBuf,
}

/// Runs `emaprog scenario`.
pub fn run(scenario: Scenario) -> Result<()> {
    let Scenario::Generate(args) = scenario;
    let faults = super::parse_faults(&args.faults)?;
    let spec = ScenarioSpec {
        faults,
        scenarios: args.scenarios,
        cycles: args.cycles,
        law: args.law,
        seed: args.seed,
        noise_percent: args.noise_percent,
        command: Command::step(),
        sampling: args.signal.sampling,
        channels: args.signal.channels()?,
        params: args.signal.params(),
    };
    spec.validate()?;
    let done = AtomicU64::new(0);
    let stop = AtomicBool::new(false);
    let total = (spec.scenarios * spec.cycles) as u64;
    let scenarios = std::thread::scope(|scope| {
        scope.spawn(|| show_progress(&done, &stop, total));
        let result = spec.generate(&done);
        stop.store(true, Ordering::Relaxed);
        result
    })?;
    scenarios.write(&args.out)?;
    eprintln!(
        "wrote {}: {} scenarios × {} cycles ({} law, {} % noise, seed {})",
        args.out.display(),
        spec.scenarios,
        spec.cycles,
        spec.law,
        spec.noise_percent,
        spec.seed
    );
    Ok(())
}

/// A progress bar on a terminal, driven by the workers' counter.
fn show_progress(done: &AtomicU64, stop: &AtomicBool, total: u64) {
    if !std::io::stderr().is_terminal() {
        return;
    }
    let bar = indicatif::ProgressBar::new(total);
    while !stop.load(Ordering::Relaxed) {
        bar.set_position(done.load(Ordering::Relaxed));
        std::thread::sleep(Duration::from_millis(200));
    }
    bar.finish_and_clear();
}
