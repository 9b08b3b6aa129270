//! `emaprog calibrate`: the intervals of `identify` calibrated on fresh simulations at declared
//! noise levels, written into the model folder; `--check N` measures their coverage.

use anyhow::Result;
use emaprog::calibration::{
    Calibration, CalibrationConfig, IntervalCheck, calibrate, check_coverage,
};
use emaprog::network::Network;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `emaprog calibrate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The trained network (folder written by `emaprog train` or `reproduce`); the calibration
    /// goes into DIR/calibration.json.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// Noise levels to calibrate for, % of each channel's RMS, comma-separated.
    #[arg(long, value_name = "P,...", default_value = "0,0.5,1,2")]
    noise_percent: String,
    /// Simulated signals per noise level (k uniform in the training box).
    #[arg(long, default_value_t = CalibrationConfig::default().signals)]
    signals: usize,
    /// Seed of the calibration's fault draws and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Then measure the coverage of the intervals on this many further signals per level,
    /// simulated with another seed (0: no check).
    #[arg(long, value_name = "N", default_value_t = 0)]
    check: usize,
    /// Central probability of the checked intervals.
    #[arg(long, default_value_t = 0.9)]
    level: f64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `emaprog calibrate`.
pub fn run(args: Args) -> Result<()> {
    let network = Network::load(&args.model)?;
    let config = CalibrationConfig {
        signals: args.signals,
        noise_percent: super::parse_numbers("--noise-percent", &args.noise_percent)?,
        seed: args.seed,
    };
    let start = Instant::now();
    let calibration = calibrate(&network, &config)?;
    calibration.save(&args.model)?;
    let seconds = start.elapsed().as_secs_f64();
    let check = if args.check > 0 {
        // Another seed than the calibration's: fresh faults and fresh noise.
        let seed = args.seed.wrapping_add(1);
        Some(check_coverage(
            &network,
            &calibration,
            args.level,
            args.check,
            seed,
        )?)
    } else {
        None
    };
    if args.json {
        let out = json!({
            "calibration": Calibration::path(&args.model),
            "signals": calibration.signals,
            "seed": calibration.seed,
            "faults": calibration.faults,
            "levels": calibration.levels.iter().map(|l| json!({
                "noise_percent": l.noise_percent, "rmse": l.rmse, "bias": l.bias,
            })).collect::<Vec<_>>(),
            "check": check,
            "seconds": seconds,
        });
        println!("{out}");
        return Ok(());
    }
    println!(
        "calibrated {} on {} signals per level in {seconds:.1} s -> {}",
        args.model.display(),
        calibration.signals,
        Calibration::path(&args.model).display()
    );
    println!("{:>7}  {:<4} {:>9} {:>9}", "noise %", "k", "RMSE", "bias");
    for level in &calibration.levels {
        for (o, name) in calibration.faults.iter().enumerate() {
            println!(
                "{:>7}  {name:<4} {:>9.5} {:>9.5}",
                level.noise_percent, level.rmse[o], level.bias[o]
            );
        }
    }
    if let Some(check) = &check {
        print_check(check);
    }
    Ok(())
}

fn print_check(check: &IntervalCheck) {
    println!(
        "coverage of the {:.0} % intervals on {} fresh signals per level:",
        check.level * 100.0,
        check.signals
    );
    println!(
        "{:>7}  {:<4} {:>9} {:>11}",
        "noise %", "k", "coverage", "mean width"
    );
    for c in &check.noise_levels {
        for (o, name) in check.faults.iter().enumerate() {
            println!(
                "{:>7}  {name:<4} {:>8.1} % {:>11.5}",
                c.noise_percent,
                100.0 * c.coverage[o],
                c.mean_width[o]
            );
        }
    }
}
