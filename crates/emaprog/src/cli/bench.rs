//! `emaprog bench`: benchmark programs that print what they measured and on which machine.

use anyhow::Result;
use ema_sim::bench::{SimBenchReport, sim_bench};
use emaprog::provenance::{CODE_VERSION, cpu_model};
use serde::Serialize;

/// Which benchmark to run.
#[derive(clap::Subcommand, Debug)]
pub enum Bench {
    /// Simulator speed: ns per integration step on one thread (scalar and lane-batched),
    /// simulations per second on all cores (batched).
    Sim {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Simulations in the all-cores batch.
        #[arg(long, default_value_t = 400)]
        batch: usize,
    },
    /// One Levenberg–Marquardt epoch: on the simple case's shape (6,125 × 100 → 5, N = 80) with
    /// the structured and the textbook JᵀJ in the same run, or with `--case complete` one
    /// sub-sampled epoch on the complete case's (790,625 × 100 → 8, N = 90; synthetic data).
    Lm {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Which case's shape.
        #[arg(long, value_enum, default_value = "simple")]
        case: BenchCase,
        /// Hidden neurons [default: 80 simple, 90 complete].
        #[arg(long)]
        hidden: Option<usize>,
        /// Skip the (slow) textbook epoch (simple case).
        #[arg(long)]
        no_textbook: bool,
        /// Complete case: signals of the sub-sampled JᵀJ.
        #[arg(long, default_value_t = ema_nn::bench::COMPLETE_CURVATURE_SAMPLES)]
        curvature_samples: usize,
    },
}

/// The shapes `bench lm` measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchCase {
    /// 6,125 × 100 → 5.
    Simple,
    /// 790,625 × 100 → 8.
    Complete,
}

/// What `bench sim` prints: the measurement tagged with its name, the code and the machine.
#[derive(Serialize)]
struct SimBench {
    benchmark: &'static str,
    code_version: &'static str,
    cpu: String,
    #[serde(flatten)]
    report: SimBenchReport,
}

/// Runs a benchmark.
pub fn run(bench: Bench) -> Result<()> {
    match bench {
        Bench::Sim { json, batch } => sim(json, batch),
        Bench::Lm {
            json,
            case: BenchCase::Simple,
            hidden,
            no_textbook,
            ..
        } => lm(json, hidden.unwrap_or(80), !no_textbook),
        Bench::Lm {
            json,
            case: BenchCase::Complete,
            hidden,
            curvature_samples,
            ..
        } => lm_complete(json, hidden.unwrap_or(90), curvature_samples),
    }
}

fn sim(json: bool, batch: usize) -> Result<()> {
    let result = SimBench {
        benchmark: "sim",
        code_version: CODE_VERSION,
        cpu: cpu_model(),
        report: sim_bench(batch)?,
    };
    if json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        let r = &result.report;
        println!("simulator on {} ({} threads)", result.cpu, r.threads);
        println!(
            "  one thread : {:.2} ns/step (median {:.2}), {:.3} ms per 0.5 s simulation",
            r.ns_per_step, r.ns_per_step_median, r.ms_per_simulation_one_thread
        );
        println!(
            "  one thread, batched lanes: {:.2} ns/step (median {:.2})",
            r.batched_ns_per_step, r.batched_ns_per_step_median
        );
        println!("  all threads: {:.0} simulations/s", r.sims_per_s);
    }
    Ok(())
}

fn lm(json: bool, hidden: usize, textbook: bool) -> Result<()> {
    let config = ema_nn::bench::BenchConfig {
        hidden,
        textbook,
        ..ema_nn::bench::BenchConfig::default()
    };
    if !json {
        eprintln!(
            "one LM epoch: {} samples x {} inputs -> {} outputs, N = {hidden}{} ...",
            config.n_samples,
            config.n_inputs,
            config.n_outputs,
            if textbook {
                ", structured and textbook JtJ"
            } else {
                ""
            }
        );
    }
    let report = ema_nn::bench::lm_epoch_bench(&config)?;
    let mut value = lm_json(&report, "lm")?;
    let jtj_speedup = report.textbook_jtj_s.map(|t| t / report.structured_jtj_s);
    value["jtj_speedup"] = jtj_speedup.into();
    if json {
        println!("{value}");
    } else {
        print_lm_header(report.threads, report.n_params);
        println!(
            "  structured: {:.2} s/epoch (JtJ {:.2} s, {:.1} GFLOP/s, {} solves)",
            report.structured_epoch_s,
            report.structured_jtj_s,
            report.structured_gflops,
            report.structured_trials
        );
        println!(
            "  mixed f32/f64: {:.2} s/epoch ({:.1} GFLOP/s)",
            report.mixed_epoch_s, report.mixed_gflops
        );
        if let (Some(t), Some(g), Some(x)) = (
            report.textbook_epoch_s,
            report.textbook_gflops,
            report.epoch_speedup,
        ) {
            let kernel = jtj_speedup.unwrap_or(f64::NAN);
            println!(
                "  textbook: {t:.2} s/epoch ({g:.1} GFLOP/s); structured epoch {x:.1}x faster, JtJ kernel {kernel:.1}x faster"
            );
        }
    }
    Ok(())
}

/// A benchmark report as JSON, tagged with its name, the CPU and the code version.
fn lm_json(report: &impl serde::Serialize, benchmark: &str) -> Result<serde_json::Value> {
    let mut value = serde_json::to_value(report)?;
    value["benchmark"] = benchmark.into();
    value["cpu"] = cpu_model().into();
    value["code_version"] = CODE_VERSION.into();
    Ok(value)
}

fn print_lm_header(threads: usize, n_params: usize) {
    println!(
        "LM epoch on {} ({threads} threads), P = {n_params} parameters",
        cpu_model()
    );
}

fn lm_complete(json: bool, hidden: usize, curvature_samples: usize) -> Result<()> {
    let config = ema_nn::bench::CompleteBenchConfig {
        hidden,
        curvature_samples,
        ..ema_nn::bench::CompleteBenchConfig::default()
    };
    if !json {
        eprintln!(
            "one sub-sampled LM epoch: {} synthetic signals x {} inputs -> {} outputs, N = {hidden}, \
             JtJ from {curvature_samples} signals ...",
            config.n_samples, config.n_inputs, config.n_outputs
        );
    }
    let report = ema_nn::bench::complete_epoch_bench(&config)?;
    let value = lm_json(&report, "lm-complete")?;
    if json {
        println!("{value}");
    } else {
        print_lm_header(report.threads, report.n_params);
        println!(
            "  sub-sampled epoch: {:.1} s (curvature from {} signals + gradient on all: {:.1} s, \
             JtJ {:.0} GFLOP/s in {}, {} solves)",
            report.subsampled_epoch_s,
            report.curvature_samples,
            report.curvature_build_s,
            report.jtj_gflops,
            if report.jtj_f32 { "f32" } else { "f64" },
            report.trials
        );
        println!(
            "  one gradient pass over all {} signals: {:.2} s; peak memory {:.0} MB",
            config.n_samples, report.gradient_pass_s, report.peak_rss_mb
        );
    }
    Ok(())
}
