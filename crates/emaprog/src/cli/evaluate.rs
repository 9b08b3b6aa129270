//! `emaprog evaluate`: the paper's test of a trained network (and of model-based methods).

use anyhow::{Result, bail};
use ema_sim::Channel;
use emaprog::document::Document;
use emaprog::evaluate::{EvalConfig, Evaluation, draw_sets, evaluate};
use emaprog::model_based::{
    CompareSettings, Comparison, IdentifyMethod, REFINE_BUDGET, RefineParams, SEARCH_BUDGET,
    compare_methods,
};
use emaprog::network::Network;
use emaprog::report::{table1, write_comparison, write_evaluation, write_report};
use std::path::{Path, PathBuf};

/// Arguments of `emaprog evaluate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The trained network.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// Test signals for the table.
    #[arg(long, default_value_t = 100)]
    tests: usize,
    /// Held-out signals for RMSE and max |error|.
    #[arg(long, default_value_t = 10_000)]
    heldout: usize,
    /// Seed of the test sets (the same seed gives the same signals for every network).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Noise levels of the robustness study, % of the signal RMS, comma-separated.
    #[arg(long, default_value = "0,0.5,1,2", value_delimiter = ',')]
    noise: Vec<f64>,
    /// Methods to compare, comma-separated (net always runs the full evaluation).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "net")]
    method: Vec<IdentifyMethod>,
    /// Test signals used for de/pso (each identification costs thousands of simulations).
    #[arg(long, default_value_t = 20)]
    search_tests: usize,
    /// Noise on the signals the comparison identifies (the fits and the network alike), % of
    /// the signal RMS, seeded by --seed: how close each comes to the Cramér–Rao bound.
    #[arg(long, default_value_t = 0.0, value_name = "PERCENT")]
    search_noise: f64,
    /// Simulations allowed per de/pso identification.
    #[arg(long, default_value_t = SEARCH_BUDGET)]
    budget: usize,
    /// Simulations allowed per net+refine identification.
    #[arg(long, default_value_t = REFINE_BUDGET)]
    refine_budget: usize,
    /// net+refine keeps its fit only if the residual RMS is at most this fraction of the
    /// signal's RMS [default: 1e-3, or 1.25 × --search-noise / 100 where that is larger].
    #[arg(long)]
    fit_tolerance: Option<f64>,
    /// Folder for tables, figures and report.md (default: MODEL/evaluation).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the evaluation as one JSON object.
    #[arg(long)]
    json: bool,
}

/// The noise stream of `--search-noise`, apart from the robustness study's.
const SEARCH_NOISE_STREAM: u64 = 0x7365_6172_6368;

/// Runs `emaprog evaluate`.
pub fn run(args: Args) -> Result<()> {
    if args.tests == 0 {
        bail!("--tests must be at least 1");
    }
    if let Some(bad) = args.noise.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
        bail!("--noise {bad}: levels are % of the signal RMS, finite and >= 0");
    }
    if !(args.search_noise.is_finite() && args.search_noise >= 0.0) {
        bail!(
            "--search-noise {}: the level is % of the signal RMS, finite and >= 0",
            args.search_noise
        );
    }
    let network = Network::load(&args.model)?;
    let sim = network.simulator()?;
    let training_box = network.training_box();
    let config = EvalConfig {
        tests: args.tests,
        heldout: args.heldout,
        seed: args.seed,
        noise_percent: args.noise.clone(),
        ..EvalConfig::default()
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.model.join("evaluation"));
    if !args.json {
        eprintln!(
            "simulating {} test and {} held-out signals ...",
            config.tests, config.heldout
        );
    }
    let sets = draw_sets(&sim, network.channels(), &training_box, &config);
    let (evaluation, traces) = evaluate(&network, &sim, &config, &sets)?;
    let tests = &sets.tests;

    let mut doc = Document::default();
    doc.heading(1, format!("Evaluation of {}", args.model.display()));
    write_evaluation(&mut doc, "net", &evaluation, &traces, &out, &out)?;

    let others: Vec<IdentifyMethod> = args
        .method
        .iter()
        .copied()
        .filter(|m| *m != IdentifyMethod::Net)
        .collect();
    if !others.is_empty() && network.channels() != [Channel::I] {
        bail!(
            "--method {:?}: model-based identification fits the pair current i alone, and this network reads {}",
            others,
            Channel::join(network.channels())
        );
    }
    let settings = CompareSettings {
        search_budget: args.budget,
        refine_budget: args.refine_budget,
        search_tests: args.search_tests,
        seed: args.seed,
        fit_tolerance: args
            .fit_tolerance
            .unwrap_or_else(|| RefineParams::fit_tolerance_for_noise(args.search_noise)),
    };
    let mut starting = |cases: usize, name: &str| {
        if !args.json {
            eprintln!("identifying {cases} test signals with {name} ...");
        }
    };
    // Its own stream, so the comparison's noise is not the robustness study's.
    let compared = tests.with_noise(args.search_noise, args.seed ^ SEARCH_NOISE_STREAM);
    let comparisons = compare_methods(
        &others,
        &*network.at_noise_level(args.search_noise)?,
        &sim,
        &training_box,
        &compared,
        &settings,
        &mut starting,
    )?;
    if !comparisons.is_empty() {
        write_comparison(&mut doc, &evaluation, &comparisons, &out)?;
        if args.search_noise > 0.0 {
            doc.paragraph(format!(
                "Every method above identified the test signals with white noise of {} % of the signal RMS added.",
                args.search_noise
            ));
        }
    }
    write_report(&doc, &out, "emaprog evaluation")?;
    print_results(&args, &evaluation, &comparisons, &out)
}

/// The evaluation as one JSON object (with the comparisons), or Table 1 and where the files are.
fn print_results(
    args: &Args,
    evaluation: &Evaluation,
    comparisons: &[Comparison],
    out: &Path,
) -> Result<()> {
    if args.json {
        let mut value = serde_json::to_value(evaluation)?;
        if !comparisons.is_empty() {
            value["comparison"] = serde_json::to_value(comparisons)?;
            value["comparison_noise_percent"] = args.search_noise.into();
        }
        println!("{value}");
    } else {
        println!("{} test signals, error = estimated − true:", args.tests);
        let (header, rows) = table1(&evaluation.per_k);
        println!("{}", header.join("\t"));
        for row in rows {
            println!("{}", row.join("\t"));
        }
        println!("tables, figures and report.md in {}", out.display());
    }
    Ok(())
}
