//! `emaprog simulate`: one fault vector through the monitoring model.

use anyhow::{Context, Result, anyhow, bail};
use ema_sim::{
    Channel, Command, CommandKind, FaultVector, FineTrace, MODEL_VERSION, Sampling, Simulator,
};
use emaprog::plot::{Chart, Mark, Series};
use emaprog::simulate::{Request, SimulateError, Simulation, simulate};
use serde_json::json;
use std::io::Write;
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
    /// Output resampling: point samples (the paper's), window means (anti-aliased) or window RMS.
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

/// Reads a `t,position` CSV into a command series.
fn read_series(path: &Path) -> Result<Command> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(|h| h.trim().to_ascii_lowercase())
        .collect();
    let column = |name: &str| header.iter().position(|h| h == name);
    let (Some(t_col), Some(p_col)) = (column("t"), column("position")) else {
        bail!(
            "{}: the header must name the columns `t` and `position`",
            path.display()
        );
    };
    let (mut times, mut positions) = (Vec::new(), Vec::new());
    for (row, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |col: usize| -> Result<f64> {
            cells
                .get(col)
                .with_context(|| {
                    format!(
                        "{}: data row {} is missing a column",
                        path.display(),
                        row + 1
                    )
                })?
                .parse::<f64>()
                .with_context(|| {
                    format!(
                        "{}: data row {} holds a non-number",
                        path.display(),
                        row + 1
                    )
                })
        };
        times.push(cell(t_col)?);
        positions.push(cell(p_col)?);
    }
    Command::series(times, positions).with_context(|| format!("{}", path.display()))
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
            fine_and_coarse_chart(k, sim, &fine, &t, coarse).save(path)?;
        }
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
        println!("{out}");
    } else {
        println!(
            "# model {MODEL_VERSION}, command {}, sampling {}, k = [{k}]",
            sim.command(),
            sim.sampling()
        );
        println!("{:>8} {:>12}", "t [s]", "current [A]");
        for (t, i) in t.iter().zip(current) {
            println!("{t:>8.3} {i:>12.6}");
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
        println!("{out}");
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
    for (s, t) in t.iter().enumerate() {
        let row: Vec<String> = (0..channels.len())
            .map(|c| format!("{:>14.6}", simulation.channel(c)[s]))
            .collect();
        println!("{t:>8.3} {}", row.join(" "));
    }
    println!("# theta_u(end) = {:.6} rad", simulation.theta_u_final);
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

/// Writes every step of the fine trace as CSV (header row; SI units in the names).
pub fn write_fine_csv(path: &Path, fine: &FineTrace) -> Result<()> {
    let mut w = Vec::with_capacity(fine.t.len() * 160);
    writeln!(
        w,
        "t_s,current_a,i_ref_a,voltage_v,theta_m_rad,omega_m_rad_s,theta_u_rad,omega_u_rad_s"
    )?;
    for s in 0..fine.t.len() {
        writeln!(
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
        )?;
    }
    ema_nn::durable::write_atomic(path, &w).with_context(|| format!("writing {}", path.display()))
}
