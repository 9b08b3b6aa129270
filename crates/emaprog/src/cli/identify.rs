//! `emaprog identify`: the real-time use — a measured current signal in, k and health zones out.

use anyhow::{Context, Result, bail};
use ema_sim::{Channel, K_NAMES, K_NOMINAL, MODEL_VERSION, Simulator, fault_index};
use emaprog::evaluate::{Estimator, call_times_us};
use emaprog::fault_box::FaultBox;
use emaprog::health::Zone;
use emaprog::model_based::{IdentifyMethod, ModelBasedEstimator, RefineParams};
use emaprog::network::Network;
use emaprog::signal::{SignalSpec, read_signal};
use emaprog::stats::Spread;
use emaprog::warnings::{Warning, estimate_warnings, input_warnings};
use serde_json::{Map, Value, json};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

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
    /// signal's RMS (raise it above the measurement noise for noisy signals).
    #[arg(long, default_value_t = RefineParams::default().fit_tolerance)]
    fit_tolerance: f64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The box de/pso/refine search: `--box` for every fault, else the model's training box over
/// the searched faults, else the paper's [0.25, 0.75].
fn search_box(
    text: Option<&str>,
    indices: &[usize],
    network: Option<&Network>,
) -> Result<FaultBox> {
    let trained = network.and_then(|net| net.training_box().restricted_to(indices));
    let the_box = match (text, trained) {
        (Some(text), _) => {
            let (lo, hi) = parse_box(text)?;
            FaultBox::uniform(indices, lo, hi)?
        }
        (None, Some(trained)) => trained,
        (None, None) => FaultBox::uniform(indices, 0.25, 0.75)?,
    };
    Ok(the_box)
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

/// The declarations a signal file may make, under the names CSV comments and Parquet metadata use.
fn expected_declarations(sim: &Simulator, channels: &[Channel]) -> BTreeMap<String, String> {
    let mut identity = BTreeMap::new();
    for (keys, value) in [
        (["channels", "emaprog.channels"], Channel::join(channels)),
        (
            ["model", "emaprog.model_version"],
            MODEL_VERSION.to_string(),
        ),
        (["command", "emaprog.command"], sim.command().label()),
        (
            ["sampling", "emaprog.sampling"],
            sim.sampling().as_str().to_string(),
        ),
    ] {
        for key in keys {
            identity.insert(key.to_string(), value.clone());
        }
    }
    identity
}

/// Median latency of `repeats` calls of the estimate on this thread, µs.
fn median_latency_us(estimator: &dyn Estimator, signal: &[f64], repeats: usize) -> f64 {
    let times = call_times_us(estimator, signal, repeats);
    Spread::of(&times).map_or(f64::NAN, |s| s.median)
}

/// Runs `emaprog identify`.
pub fn run(args: Args) -> Result<()> {
    let network = match &args.model {
        Some(dir) => Some(Network::load(dir)?),
        None => None,
    };
    let sim = match &network {
        Some(net) => net.simulator()?,
        None => Simulator::nominal(),
    };
    let indices: Vec<usize> = match (&args.faults, &network) {
        (Some(list), _) => list.split(',').map(fault_index).collect::<Result<_, _>>()?,
        (None, Some(net)) => net.fault_indices().to_vec(),
        (None, None) => (0..K_NAMES.len()).collect(),
    };
    let search_box = search_box(args.r#box.as_deref(), &indices, network.as_ref())?;
    if matches!(args.method, IdentifyMethod::Net | IdentifyMethod::NetRefine) && network.is_none() {
        bail!("--method {} needs --model DIR", args.method.as_str());
    }
    let channels = network.as_ref().map_or(&[Channel::I][..], |n| n.channels());
    if channels != [Channel::I] && !matches!(args.method, IdentifyMethod::Net) {
        bail!(
            "--method {:?}: model-based identification fits the pair current i alone, and this network reads {}",
            args.method,
            Channel::join(channels)
        );
    }
    let spec = SignalSpec {
        samples: sim.n_samples(),
        period: sim.params().dt_sample,
        sampling: sim.sampling(),
        identity: expected_declarations(&sim, channels),
    };
    let raw = read_signal(&args.signal, channels)?;
    let signal = raw.resample(&spec, &args.signal)?;

    let start = Instant::now();
    let (k, simulations, latency_us): (Vec<f64>, Option<usize>, f64) = match (args.method, &network)
    {
        (IdentifyMethod::Net, Some(net)) => {
            let k = net.estimate(&signal)?;
            let latency = median_latency_us(net, &signal, 1000);
            (k, None, latency)
        }
        (method, _) => {
            let estimator = ModelBasedEstimator::for_method(
                method,
                &sim,
                search_box,
                args.budget.unwrap_or(method.default_budget()),
                args.seed,
                network.as_ref().map(|n| n as &dyn Estimator),
                RefineParams {
                    fit_tolerance: args.fit_tolerance,
                    ..RefineParams::default()
                },
            )
            .expect("a model-based method");
            let found = estimator.identify(&signal)?;
            let seconds = found.seconds;
            (found.k, Some(found.simulations), seconds * 1e6)
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let names: Vec<&str> = match (args.method, &network) {
        (IdentifyMethod::Net, Some(net)) => net.fault_names(),
        _ => indices.iter().map(|&i| K_NAMES[i]).collect(),
    };
    let mut warnings = Vec::new();
    if let Some(net) = &network {
        warnings.extend(input_warnings(net, &signal));
        // The training box applies where the answer is the network's own.
        let training_box = (args.method == IdentifyMethod::Net).then(|| net.training_box());
        warnings.extend(estimate_warnings(&names, &k, training_box.as_ref()));
    } else {
        warnings.extend(estimate_warnings(&names, &k, None));
    }
    let mut k_map = Map::new();
    let mut zones = Map::new();
    for (name, value) in names.iter().zip(&k) {
        k_map.insert(name.to_string(), json!(value));
        zones.insert(name.to_string(), json!(Zone::of(*value).as_str()));
    }
    if args.json {
        let mut out = json!({
            "method": args.method.as_str(),
            "k": Value::Object(k_map),
            "zone": Value::Object(zones),
            "latency_us": latency_us,
            "seconds": seconds,
            "nominal_others": names.len() < K_NOMINAL.len(),
            "warnings": warnings.iter().map(Warning::to_json).collect::<Vec<_>>(),
        });
        if let Some(s) = simulations {
            out["simulations"] = json!(s);
        }
        println!("{out}");
    } else {
        println!("{:<4} {:>9}  zone", "k", "estimate");
        for (name, value) in names.iter().zip(&k) {
            println!("{name:<4} {value:>9.5}  {}", Zone::of(*value).as_str());
        }
        match simulations {
            None => println!(
                "latency {latency_us:.2} µs per estimate (median of 1000 calls, one thread)"
            ),
            Some(s) => println!("{s} simulations in {seconds:.3} s"),
        }
        for warning in &warnings {
            eprintln!("warning: {warning}");
        }
    }
    Ok(())
}
