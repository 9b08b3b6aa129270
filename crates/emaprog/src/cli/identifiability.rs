//! `emaprog identifiability`: the Cramér–Rao bound of each k, so an error can be read against
//! what the signal allows.

use anyhow::Result;
use ema_sim::{Channel, Command, K_NAMES, Simulator};
use emaprog::identifiability::{
    Channels, DEFAULT_FOLD_SPACING, DEFAULT_STEP, Identifiability, Settings, analyse,
};
use emaprog::report::num;

/// Arguments of `emaprog identifiability`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The faults considered, comma-separated (the rest stay nominal).
    #[arg(
        long,
        value_name = "k1,k2,...",
        default_value = "k1,k2,k3,k4,k5,k6,k7,k8"
    )]
    faults: String,
    #[command(flatten)]
    signal: super::SignalArgs,
    /// Measurement noise, standard deviation in % of each channel's RMS in each signal.
    #[arg(long, value_name = "PERCENT", default_value_t = 1.0)]
    noise: f64,
    /// Random fault vectors, uniform in the box.
    #[arg(long, default_value_t = 200)]
    points: usize,
    /// Seed of the fault vectors.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Central difference step in k (the analysis also reports 1/4..4 times it).
    #[arg(long, default_value_t = DEFAULT_STEP)]
    step: f64,
    /// Spacing in k of the fold ratio, how far from affine the signal is between grid points
    /// that far apart (default: the paper's 5-level grid over [0.25, 0.75]).
    #[arg(long, value_name = "H", default_value_t = DEFAULT_FOLD_SPACING)]
    fold_spacing: f64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `emaprog identifiability`.
pub fn run(args: Args) -> Result<()> {
    let faults = super::parse_faults(&args.faults)?;
    let sampling = args.signal.sampling;
    let channels = args.signal.channels()?;
    let settings = Settings {
        noise_percent: args.noise,
        points: args.points,
        seed: args.seed,
        step: args.step,
        fold_spacing: args.fold_spacing,
        channels: channels.clone(),
        ..Settings::new(faults, sampling)
    };
    let sim = Simulator::new(args.signal.params(), Command::step(), sampling)?;
    let model = Channels {
        sim: &sim,
        channels: &channels,
    };
    let result = analyse(&model, &settings)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        print_table(&result);
    }
    Ok(())
}

fn print_table(result: &Identifiability) {
    let s = &result.settings;
    println!(
        "Cramér–Rao bound on the std of each k: {} points in {}^{}, channels {}, {} sampling, noise {} % of each channel's RMS, step {}",
        s.points,
        s.points_box()
            .map_or_else(|e| e.to_string(), |b| b.describe()),
        s.faults.len(),
        Channel::join(&s.channels),
        s.sampling,
        s.noise_percent,
        s.step
    );
    print!(
        "{:<4} {:>10} {:>10} {:>10} {:>12}",
        "k", "median", "p90", "RMS", "∂signal/∂k"
    );
    for step in &result.step_study {
        print!(" {:>10}", format!("h={}", step.step));
    }
    println!(" {:>10}", format!("fold@{}", s.fold_spacing));
    for &i in &s.faults {
        let k = K_NAMES[i];
        print!(
            "{k:<4} {:>10} {:>10} {:>10} {:>12}",
            num(result.crb_median[k]),
            num(result.crb_p90[k]),
            num(result.crb_rms[k]),
            num(result.sensitivity_median[k])
        );
        for step in &result.step_study {
            print!(" {:>10}", num(step.crb_median[k]));
        }
        println!(" {:>10}", num(result.fold_median[k]));
    }
    if result.singular_points > 0 {
        println!(
            "{} of {} points have a singular Fisher information (unbounded there).",
            result.singular_points, s.points
        );
    }
    println!(
        "fold@H: median of ‖x(k+H) − 2x(k) + x(k−H)‖ / ‖x(k+H) − x(k−H)‖, 0 for a signal affine in k, \
         about 1.7 for one as rough as noise between grid points H apart."
    );
}
