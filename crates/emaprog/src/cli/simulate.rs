//! `emaprog simulate`: one fault vector through the monitoring model.

use anyhow::{Context, Result, anyhow};
use ema_sim::{Channel, CommandKind, FaultVector, FineTrace, MODEL_VERSION, Sampling};
use emaprog::simulation::{
    Request, SimulateError, Simulation, fine_and_coarse_chart, fine_csv, read_series, simulate,
};
use serde_json::json;
use std::path::{Path, PathBuf};

/// Arguments of `emaprog simulate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The eight fault levels k1..k8, comma-separated, each in [0, 1]
    /// (nominal: 0,0,0,0,0,0,0.5,0.5).
    #[arg(long, value_name = "K1,...,K8", allow_hyphen_values = true)]
    k: String,
    /// Position command.
    #[arg(long, value_enum, default_value = "step")]
    command: CommandKind,
    /// A CSV of position demands (header `t,position`, s and rad) instead of --command.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "command")]
    series: Option<PathBuf>,
    /// Output resampling: point samples (the paper's), window means (anti-aliased), window RMS,
    /// commutation-interval means (hall) or window means then interval means (window-hall).
    #[arg(long, value_enum, default_value = "point")]
    sampling: Sampling,
    /// Output channels, comma-separated: i (the pair current), i_a, i_b, i_c (phase currents),
    /// theta_u (output angle), omega_m (motor speed).
    #[arg(long, default_value = "i", value_name = "CH,...")]
    channels: String,
    /// Sample period, s: a whole multiple of the 10 µs step that divides the 0.5 s horizon.
    #[arg(long, value_name = "S")]
    dt_sample: Option<f64>,
    /// Write the fine trace (every integration step) to this CSV file.
    #[arg(long, value_name = "FILE.csv")]
    fine: Option<PathBuf>,
    /// Draw the fine and the sampled current to this chart (.svg or .png).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// Gaussian measurement noise added to the samples of every current channel, standard
    /// deviation in A.
    #[arg(long, default_value_t = 0.0)]
    noise: f64,
    /// Seed of the measurement noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the samples to this CSV file: the format `identify --signal` reads (`t` unless
    /// the sampling has commutation intervals, one column per channel, and `#` lines declaring
    /// the model, command and sampling, which identify checks against the network's).
    #[arg(long, value_name = "FILE.csv")]
    csv: Option<PathBuf>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// Parses `--k`: exactly eight comma-separated numbers, validated by [`FaultVector`].
pub fn parse_k(text: &str) -> Result<FaultVector> {
    let values = text
        .split(',')
        .enumerate()
        .map(|(i, part)| {
            part.trim()
                .parse::<f64>()
                .with_context(|| format!("--k: k{} = {:?} is not a number", i + 1, part.trim()))
        })
        .collect::<Result<Vec<f64>>>()?;
    FaultVector::from_slice(&values).with_context(|| format!("--k {text:?}"))
}

/// Runs `emaprog simulate`.
pub fn run(args: Args) -> Result<()> {
    let request = Request {
        k: parse_k(&args.k)?,
        command: match &args.series {
            Some(path) => read_series(path)?,
            None => args.command.command(),
        },
        sampling: args.sampling,
        channels: Channel::parse_list(&args.channels).context("--channels")?,
        dt_sample: args.dt_sample,
        noise: args.noise,
        seed: args.seed,
    };
    let simulation = simulate(&request).map_err(|error| match error {
        SimulateError::Noise(noise) => {
            anyhow!("--noise {noise} must be a finite standard deviation >= 0 A")
        }
        error => error.into(),
    })?;
    let (k, sim) = (&request.k, &simulation.sim);
    let t = sim.sample_times();
    if args.fine.is_some() || args.plot.is_some() {
        // The fine trace and the chart show the pair current: the printed one (noise included)
        // where it is printed alone, else the noiseless one of the fine run.
        let (signal, fine) = sim.run_fine(k);
        let coarse = match simulation.channels.as_slice() {
            [Channel::I] => simulation.channel(0),
            _ => &signal.current,
        };
        if let Some(path) = &args.fine {
            write_fine_csv(path, &fine)?;
        }
        if let Some(path) = &args.plot {
            // The per-window samples only: the Hall ones have no fixed time.
            fine_and_coarse_chart(k, sim, &fine, &t, &coarse[..t.len()]).save(path)?;
        }
    }
    if let Some(path) = &args.csv {
        write_samples_csv(path, &simulation)?;
    }
    if simulation.channels != [Channel::I] {
        print_channels(args.json, k, &simulation, &t);
        return Ok(());
    }
    let current = simulation.channel(0);
    if args.json {
        let out = json!({
            "model": MODEL_VERSION,
            "params_hash": sim.params().hash(),
            "command": sim.command().label(),
            "sampling": sim.sampling().as_str(),
            "k": k.values(),
            "t": t,
            "current": current,
            "theta_u_final": simulation.theta_u_final,
        });
        println!("{}", with_hall_intervals(out, sim));
    } else {
        println!(
            "# model {MODEL_VERSION}, command {}, sampling {}, k = [{k}]",
            sim.command(),
            sim.sampling()
        );
        println!("{:>8} {:>12}", "t [s]", "current [A]");
        for (label, i) in sample_labels(sim).iter().zip(current) {
            println!("{label:>8} {i:>12.6}");
        }
        println!("# theta_u(end) = {:.6} rad", simulation.theta_u_final);
    }
    Ok(())
}

/// `simulate` with channels other than `i` alone: a table with one column per channel, or JSON
/// with one array per channel under `channels`.
fn print_channels(json: bool, k: &FaultVector, simulation: &Simulation, t: &[f64]) {
    let (sim, channels) = (&simulation.sim, &simulation.channels);
    if json {
        let map: serde_json::Map<String, serde_json::Value> = channels
            .iter()
            .enumerate()
            .map(|(c, ch)| (ch.name().to_string(), json!(simulation.channel(c))))
            .collect();
        let out = json!({
            "model": MODEL_VERSION,
            "params_hash": sim.params().hash(),
            "command": sim.command().label(),
            "sampling": sim.sampling().as_str(),
            "dt_sample": sim.params().dt_sample,
            "k": k.values(),
            "t": t,
            "channels": map,
            "theta_u_final": simulation.theta_u_final,
        });
        println!("{}", with_hall_intervals(out, sim));
        return;
    }
    println!(
        "# model {MODEL_VERSION}, command {}, sampling {}, k = [{k}]",
        sim.command(),
        sim.sampling()
    );
    let header: Vec<String> = channels
        .iter()
        .map(|c| format!("{:>14}", format!("{} [{}]", c.name(), c.unit())))
        .collect();
    println!("{:>8} {}", "t [s]", header.join(" "));
    for (s, label) in sample_labels(sim).iter().enumerate() {
        let row: Vec<String> = (0..channels.len())
            .map(|c| format!("{:>14.6}", simulation.channel(c)[s]))
            .collect();
        println!("{label:>8} {}", row.join(" "));
    }
    println!("# theta_u(end) = {:.6} rad", simulation.theta_u_final);
}

/// The JSON answer, with `hall_intervals` (the interval means that follow the `t` samples in
/// each array) for the Hall samplings.
fn with_hall_intervals(mut out: serde_json::Value, sim: &ema_sim::Simulator) -> serde_json::Value {
    let intervals = sim.sampling().hall_intervals();
    if intervals > 0 {
        out["hall_intervals"] = json!(intervals);
    }
    out
}

/// The first column of the printed table: each per-window sample's time in s, then `hall01` …
/// for the commutation-interval means.
fn sample_labels(sim: &ema_sim::Simulator) -> Vec<String> {
    let times = sim.sample_times().into_iter().map(|t| format!("{t:.3}"));
    let intervals = (1..=sim.sampling().hall_intervals()).map(|m| format!("hall{m:02}"));
    times.chain(intervals).collect()
}

/// Writes the samples as the signal file `identify` reads, durably. Values are written in full
/// (shortest round-trip form), so the file holds exactly what was simulated.
fn write_samples_csv(path: &Path, simulation: &Simulation) -> Result<()> {
    let sim = &simulation.sim;
    // The commutation-interval means have no time; identify refuses `t` for those models.
    let t = (sim.sampling().hall_intervals() == 0).then(|| sim.sample_times());
    let mut text = format!(
        "# model = {MODEL_VERSION}\n# command = {}\n# sampling = {}\n",
        sim.command().label(),
        sim.sampling().as_str()
    );
    let names = simulation.channels.iter().map(|c| c.name());
    let header: Vec<&str> = t.iter().map(|_| "t").chain(names).collect();
    text.push_str(&header.join(","));
    text.push('\n');
    let samples = simulation.channel(0).len();
    for s in 0..samples {
        let times = t.iter().map(|t| t[s].to_string());
        let values = (0..simulation.channels.len()).map(|c| simulation.channel(c)[s].to_string());
        text.push_str(&times.chain(values).collect::<Vec<_>>().join(","));
        text.push('\n');
    }
    ema_nn::durable::write_atomic(path, text.as_bytes())
        .with_context(|| format!("--csv {}", path.display()))
}

/// Writes every step of the fine trace as CSV, durably.
fn write_fine_csv(path: &Path, fine: &FineTrace) -> Result<()> {
    ema_nn::durable::write_atomic(path, fine_csv(fine).as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}
