//! `emaprog prognose`: a history of signals in, each fault's track and remaining useful life out;
//! or, with `--evaluate`, the field's metrics over a scenario file.

use anyhow::{Context, Result, bail};
use emaprog::calibration::Calibration;
use emaprog::history::History;
use emaprog::network::Network;
use emaprog::prognosis::calibration::RulCalibration;
use emaprog::prognosis::growth::CurvaturePrior;
use emaprog::prognosis::{self, EvaluationSettings, Prognosis, ScenarioEvaluation, Settings};
use emaprog::scenario::Scenarios;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Arguments of `emaprog prognose`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The model folder written by `emaprog train`.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// One actuator's history: CSV `cycle,t,current` (one signal per cycle) or a scenario file.
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present_any = ["evaluate", "calibrate"],
        conflicts_with_all = ["evaluate", "calibrate"]
    )]
    history: Option<PathBuf>,
    /// The scenario of a scenario file to read as the history.
    #[arg(long, value_name = "N")]
    scenario: Option<usize>,
    /// Score the predictions over every scenario of this file instead.
    #[arg(long, value_name = "SCENARIOS.parquet", conflicts_with = "calibrate")]
    evaluate: Option<PathBuf>,
    /// Learn the network's mean error by estimate and how far the RUL intervals must then be
    /// stretched to cover at --level from these scenario files (comma-separated; other seeds
    /// than the ones evaluated), and save both in the model folder as rul_calibration.json,
    /// which later prognoses apply.
    #[arg(long, value_name = "SCENARIOS.parquet,...", value_delimiter = ',', num_args = 1..)]
    calibrate: Vec<PathBuf>,
    /// The fault level whose crossing ends the useful life.
    #[arg(long, default_value_t = 0.7)]
    threshold: f64,
    /// Central probability of the RUL intervals.
    #[arg(long, default_value_t = 0.9)]
    level: f64,
    /// α of the α-λ accuracy and the prognostic horizon (with --evaluate).
    #[arg(long, default_value_t = 0.2)]
    alpha: f64,
    /// Draw the tracks and the predicted crossings (.svg or .png); with --evaluate, the α-λ
    /// cone of every scenario's predictions.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// The measurement noise of the history's signals, % of each channel's RMS: a network
    /// trained with --noise-level-input answers at it [default: a scenario file's own level].
    #[arg(long, value_name = "P")]
    noise_percent: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `emaprog prognose`.
pub fn run(args: Args) -> Result<()> {
    let network =
        Network::load(&args.model).with_context(|| format!("--model {}", args.model.display()))?;
    let calibration = Calibration::load(&args.model, &network)?;
    let systematic_std = calibration
        .as_ref()
        .and_then(|c| c.noiseless_rmse())
        .map(<[f64]>::to_vec);
    if systematic_std.is_none() {
        eprintln!(
            "note: the model has no calibration at 0 % noise, so the RUL intervals leave out the network's systematic error (emaprog calibrate --model DIR)"
        );
    }
    let mut settings = Settings {
        threshold: args.threshold,
        level: args.level,
        systematic_std,
        ..Settings::default()
    };
    if !args.calibrate.is_empty() {
        return calibrate(&args, &network, settings);
    }
    match RulCalibration::load(&args.model, &network)? {
        Some(c) if c.applies_to(args.threshold, args.level) => c.apply_to(&mut settings),
        Some(c) => eprintln!(
            "note: {} was learnt at threshold {} and level {}, so the estimates are not corrected and the RUL intervals are the tracker's own (uncalibrated)",
            RulCalibration::path(&args.model).display(),
            c.threshold,
            c.level
        ),
        None => eprintln!(
            "note: the model has no RUL calibration, so the RUL intervals are the tracker's own, which cover less than --level says (emaprog prognose --model DIR --calibrate SCENARIOS.parquet)"
        ),
    }
    if let Some(path) = &args.evaluate {
        check_alpha(args.alpha)?;
        let scenarios = Scenarios::read(path)?;
        let evaluation_settings = EvaluationSettings {
            prognosis: settings,
            alpha: args.alpha,
            ..EvaluationSettings::default()
        };
        let evaluation = prognosis::evaluate(&network, &scenarios, &evaluation_settings)?;
        if let Some(plot) = &args.plot {
            prognosis::cone_chart(&evaluation).save(plot)?;
        }
        print_evaluation(&evaluation, args.json)?;
        return Ok(());
    }
    let path = args.history.as_deref().context("--history is required")?;
    let (history, file_noise) = read_history(path, args.scenario, &network)?;
    let network = network
        .at_declared_noise(args.noise_percent.or(file_noise))
        .context("--noise-percent")?;
    let started = std::time::Instant::now();
    let result = prognosis::prognose(&network, &history, &settings)?;
    let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
    if let Some(plot) = &args.plot {
        prognosis::chart(&result).save(plot)?;
    }
    for w in &result.warnings {
        eprintln!(
            "warning: {} (cycle {}; {} cycles in all)",
            w.warning, w.first_cycle, w.cycles
        );
    }
    if args.json {
        let mut value = to_json(&result);
        value["elapsed_ms"] = json!(elapsed_ms);
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print_table(&result, elapsed_ms);
    }
    Ok(())
}

/// `--calibrate`: learns the stretch of the RUL intervals on the scenario files and saves it.
fn calibrate(args: &Args, network: &Network, settings: Settings) -> Result<()> {
    check_alpha(args.alpha)?;
    let files = args
        .calibrate
        .iter()
        .map(|path| Ok((Scenarios::read(path)?, path.display().to_string())))
        .collect::<Result<Vec<_>>>()?;
    let runs: Vec<(&Scenarios, String)> = files.iter().map(|(s, f)| (s, f.clone())).collect();
    let evaluation_settings = EvaluationSettings {
        prognosis: settings,
        alpha: args.alpha,
        ..EvaluationSettings::default()
    };
    let calibration = RulCalibration::learn(network, &runs, &evaluation_settings)?;
    calibration.save(&args.model)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&calibration)?);
    } else {
        println!(
            "tracks: {} (α-λ accuracy {:.3} on the runs; the weak prior {:.3})",
            calibration.curvature_prior,
            calibration.accuracy_of(calibration.curvature_prior),
            calibration.accuracy_of(CurvaturePrior::Weak)
        );
        println!(
            "RUL intervals at level {}: {} (of the {} spreads tried, the one that covers each law and λ most evenly), then stretched ×{:.3} about the median (learnt on {} predictions, which the tracker's own intervals covered in {:.1} %); saved to {}",
            calibration.level,
            calibration.relative_spread.widening(),
            calibration.relative_spreads_tried.len(),
            calibration.scale,
            calibration.predictions,
            100.0 * calibration.raw_coverage,
            RulCalibration::path(&args.model).display()
        );
    }
    Ok(())
}

/// α of the α-λ accuracy, which scoring and calibrating both use.
fn check_alpha(alpha: f64) -> Result<()> {
    if !(alpha > 0.0 && alpha < 1.0) {
        bail!("--alpha {alpha} must be in (0, 1)");
    }
    Ok(())
}

/// The history, and its noise level when a scenario file records one.
fn read_history(
    path: &Path,
    scenario: Option<usize>,
    network: &Network,
) -> Result<(History, Option<f64>)> {
    let is_parquet = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("parquet"));
    if !is_parquet {
        let id = &network.identity;
        let samples = id.sampling.samples_per_channel(id.params.n_samples());
        return Ok((History::read_csv(path, network.channels(), samples)?, None));
    }
    let scenarios = Scenarios::read(path)?;
    let chosen = match (scenario, scenarios.spec.scenarios) {
        (Some(s), _) => s,
        (None, 1) => 0,
        (None, n) => bail!(
            "{} holds {n} scenarios: choose one with --scenario 0..{}",
            path.display(),
            n - 1
        ),
    };
    Ok((
        History::from_scenarios(&scenarios, chosen)?,
        Some(scenarios.spec.noise_percent),
    ))
}

/// The JSON of a prognosis: `per_k` keyed by fault name, `first`, and the settings.
fn to_json(p: &Prognosis) -> Value {
    let per_k: serde_json::Map<String, Value> = p
        .per_k
        .iter()
        .map(|f| {
            let value = json!({
                "k_now": f.k_now,
                "rate": f.rate,
                "rul_cycles": f.rul_cycles,
                "sigma": f.sigma,
                "systematic_std": f.systematic_std,
                "curvature_probability": f.curvature_probability,
            });
            (f.k.to_string(), value)
        })
        .collect();
    json!({
        "cycles": p.cycles.len(),
        "last_cycle": p.cycles.last(),
        "settings": p.settings,
        "per_k": per_k,
        "first": p.first,
        "warnings": p.warnings.iter().map(|w| w.to_json()).collect::<Vec<_>>(),
    })
}

fn cycles(value: Option<f64>) -> String {
    value.map_or("—".into(), |v| format!("{v:.0}"))
}

fn print_table(p: &Prognosis, elapsed_ms: f64) {
    let level = (p.settings.level * 100.0).round();
    println!(
        "{} cycles up to cycle {}; threshold {}; RUL in cycles after the last, {level} % interval",
        p.cycles.len(),
        p.cycles.last().copied().unwrap_or(0),
        p.settings.threshold
    );
    println!(
        "{:<4} {:>8} {:>12} {:>10} {:>10} {:>10}",
        "k", "k_now", "rate/cycle", "RUL", "lo", "hi"
    );
    for f in &p.per_k {
        let rul = f.rul_cycles;
        println!(
            "{:<4} {:>8.4} {:>12.3e} {:>10} {:>10} {:>10}",
            f.k,
            f.k_now,
            f.rate,
            cycles(rul.and_then(|r| r.median)),
            cycles(rul.and_then(|r| r.lo)),
            cycles(rul.and_then(|r| r.hi)),
        );
    }
    match &p.first {
        Some(first) => println!(
            "first to cross: {} in {} cycles ({}–{})",
            first.k,
            cycles(first.rul_cycles.median),
            cycles(first.rul_cycles.lo),
            cycles(first.rul_cycles.hi)
        ),
        None => println!("no fault is predicted to cross within the horizon"),
    }
    if let Some(line) = calibration_line(&p.settings) {
        println!("{line}");
    }
    println!("({elapsed_ms:.1} ms)");
}

/// What the model's RUL calibration did to the prognosis, if it applied.
fn calibration_line(settings: &Settings) -> Option<String> {
    settings.estimate_correction.as_ref().map(|_| {
        format!(
            "calibrated by the model's rul_calibration.json: estimates corrected by the network's mean error, tracks with its {}, RUL intervals' {}, and stretched ×{:.3} about the median",
            settings.curvature_prior,
            settings.relative_spread.widening(),
            settings.interval_scale
        )
    })
}

fn print_evaluation(e: &ScenarioEvaluation, as_json: bool) -> Result<()> {
    if as_json {
        println!("{}", serde_json::to_string_pretty(e)?);
        return Ok(());
    }
    println!(
        "{} of {} scenarios scored (a fault crossed {} after the first prediction); α = {}",
        e.scored, e.scenarios, e.settings.prognosis.threshold, e.settings.alpha
    );
    println!(
        "{:>6} {:>10} {:>10} {:>10} {:>12} {:>12}",
        "λ", "α-λ acc.", "RA", "coverage", "mean width", "no crossing"
    );
    for m in &e.per_lambda {
        println!(
            "{:>6} {:>10.3} {:>10.3} {:>10.3} {:>12.1} {:>12}",
            m.lambda,
            m.alpha_lambda_accuracy,
            m.relative_accuracy,
            m.interval_coverage,
            m.mean_interval_width,
            m.no_crossing_predicted
        );
    }
    println!(
        "(RA: over the predictions of a crossing; no crossing: scenarios predicted not to cross within the horizon)"
    );
    println!(
        "median prognostic horizon: {:.3} of the end of life",
        e.median_horizon_fraction
    );
    if let Some(line) = calibration_line(&e.settings.prognosis) {
        println!("{line}");
    }
    Ok(())
}
