//! `emaprog identify`: the real-time use — a measured current signal in, k and health zones out.

use anyhow::{Context, Result, anyhow, bail};
use ema_sim::fault_index;
use emaprog::calibration::Calibration;
use emaprog::identify::{Identifier, IdentifyFailure, IdentifyOptions, Report};
use emaprog::model_based::IdentifyMethod;
use emaprog::network::Network;
use std::path::PathBuf;

/// Arguments of `emaprog identify`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The trained network (folder written by `emaprog train` or `reproduce`).
    #[arg(long, value_name = "DIR")]
    model: Option<PathBuf>,
    /// The measured signal: CSV with a column per channel the model reads (`current` or `i`
    /// for the pair current, `i_a`, `omega_m`, …) and optionally `t` (s), or Parquet.
    #[arg(long, value_name = "FILE")]
    signal: PathBuf,
    /// How to identify.
    #[arg(long, value_enum, default_value = "net")]
    method: IdentifyMethod,
    /// Faults searched by de/pso (default: the model's, else k1..k8), comma-separated.
    #[arg(long, value_name = "k1,k2,...")]
    faults: Option<String>,
    /// Search box of de/pso/refine, the same for every fault [default: the model's training
    /// box, each fault with its own interval; without a model, 0.25,0.75].
    #[arg(long, value_name = "LO,HI", allow_hyphen_values = true)]
    r#box: Option<String>,
    /// Simulations allowed per identification [default: 4000 for de/pso, 300 for net+refine].
    #[arg(long)]
    budget: Option<usize>,
    /// Seed of de/pso and of the restarts of net+refine.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// net+refine keeps its fit only if the RMS residual is at most this fraction of the
    /// signal's RMS [default: 1e-3, or 1.25 × --noise-percent / 100 where that is larger].
    #[arg(long)]
    fit_tolerance: Option<f64>,
    /// Central probability of the network's intervals (from the model's calibration.json,
    /// written by `emaprog calibrate`).
    #[arg(long, default_value_t = 0.9)]
    level: f64,
    /// The signal's measurement noise, % of its RMS, that the intervals are for [default: the
    /// calibration's smallest level].
    #[arg(long, value_name = "P")]
    noise_percent: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn parse_box(text: &str) -> Result<(f64, f64)> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [lo, hi] = parts.as_slice() else {
        bail!("--box {text:?}: give two numbers LO,HI")
    };
    let lo: f64 = lo
        .parse()
        .with_context(|| format!("--box: {lo:?} is not a number"))?;
    let hi: f64 = hi
        .parse()
        .with_context(|| format!("--box: {hi:?} is not a number"))?;
    if !(0.0 <= lo && lo < hi && hi <= 1.0) {
        bail!("--box {lo},{hi}: need 0 <= LO < HI <= 1");
    }
    Ok((lo, hi))
}

/// Runs `emaprog identify`.
pub fn run(args: Args) -> Result<()> {
    let network = match &args.model {
        Some(dir) => Some(Network::load(dir)?),
        None => None,
    };
    let calibration = match (&args.model, &network) {
        (Some(dir), Some(network)) => Calibration::load(dir, network)?,
        _ => None,
    };
    let options = IdentifyOptions {
        method: args.method,
        faults: match &args.faults {
            Some(list) => Some(list.split(',').map(fault_index).collect::<Result<_, _>>()?),
            None => None,
        },
        search_box: args.r#box.as_deref().map(parse_box).transpose()?,
        budget: args.budget,
        seed: args.seed,
        fit_tolerance: args.fit_tolerance,
        level: args.level,
        noise_percent: args.noise_percent,
        ..IdentifyOptions::default()
    };
    let latency_repeats = options.latency_repeats;
    let identifier = Identifier::new(network.as_ref(), options).map_err(|error| match error {
        IdentifyFailure::NeedsNetwork { method } => {
            anyhow!("--method {method} needs --model DIR")
        }
        error => error.into(),
    })?;
    let identifier = identifier.with_calibration(calibration.as_ref());
    let signal = identifier.read_signal(&args.signal)?;
    let report = identifier.identify(&signal)?;
    if args.json {
        println!("{}", report.to_json());
        return Ok(());
    }
    print_estimates(&report);
    match report.simulations {
        None => println!(
            "latency {:.2} µs per estimate (median of {} calls, one thread)",
            report.latency_us, latency_repeats
        ),
        Some(s) => println!("{s} simulations in {:.3} s", report.seconds),
    }
    for warning in &report.warnings {
        eprintln!("warning: {warning}");
    }
    Ok(())
}

/// One line per fault: the estimate, its interval when the model is calibrated, its zone.
fn print_estimates(report: &Report) {
    let Some(iv) = &report.intervals else {
        println!("{:<4} {:>9}  zone", "k", "estimate");
        for ((name, value), zone) in report.names.iter().zip(&report.k).zip(report.zones()) {
            println!("{name:<4} {value:>9.5}  {}", zone.as_str());
        }
        return;
    };
    let label = format!("{:.0} % interval", 100.0 * iv.level);
    println!("{:<4} {:>9}  {label:<21}  zone", "k", "estimate");
    for (o, (name, zone)) in report.names.iter().zip(report.zones()).enumerate() {
        println!(
            "{name:<4} {:>9.5}  [{:>8.5}, {:>8.5}]   {}",
            report.k[o],
            iv.lo[o],
            iv.hi[o],
            zone.as_str()
        );
    }
    let trust = if iv.calibrated {
        "calibrated"
    } else {
        "NOT calibrated (see the warnings)"
    };
    println!("intervals for {} % noise: {trust}", iv.noise_percent);
}
