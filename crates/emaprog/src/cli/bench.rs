//! `emaprog bench`: benchmark programs that print what they measured and on which machine.

use anyhow::Result;
use ema_sim::bench::{SimBenchReport, sim_bench};
use emaprog::export::bench::{CBenchConfig, c_latency};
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
        #[command(flatten)]
        shape: CaseShape,
        /// Skip the (slow) textbook epoch (simple case).
        #[arg(long)]
        no_textbook: bool,
        /// Complete case: signals of the sub-sampled JᵀJ.
        #[arg(long, default_value_t = ema_nn::bench::COMPLETE_CURVATURE_SAMPLES)]
        curvature_samples: usize,
    },
    /// The exported C's latency per signal on one thread: a network of the simple case's shape
    /// (100 → 80 → 5) or with `--case complete` the complete case's (100 → 90 → 8), exported
    /// with `emaprog export --format c`, compiled with the C compiler and timed by a driver.
    C {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        shape: CaseShape,
        /// The C compiler.
        #[arg(long, default_value = "gcc")]
        cc: String,
        /// Its optimisation and standard flags, space-separated (-Wall -Wextra -Werror are added).
        #[arg(long, default_value = "-std=c99 -O2", allow_hyphen_values = true)]
        cflags: String,
        /// Different random signals per timed pass.
        #[arg(long, default_value_t = 1000)]
        signals: usize,
        /// Timed passes (best and median reported).
        #[arg(long, default_value_t = 20)]
        passes: usize,
    },
    /// In-process prediction latency per signal on one thread (`identify`'s network call): a
    /// synthetic network of `--inputs` → `--hidden` → `--outputs`, the forward pass on the widest
    /// vector unit the CPU has (AVX2) and on the baseline instructions, call by call in turn.
    Predict {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Inputs (samples of all channels).
        #[arg(long, default_value_t = 300)]
        inputs: usize,
        /// Hidden neurons.
        #[arg(long, default_value_t = 80)]
        hidden: usize,
        /// Outputs (fault levels).
        #[arg(long, default_value_t = 5)]
        outputs: usize,
        /// Timed calls of each variant (medians reported).
        #[arg(long, default_value_t = 20_000)]
        calls: usize,
    },
}

/// The case whose network shape a benchmark measures, and its hidden size.
#[derive(clap::Args, Debug)]
pub struct CaseShape {
    /// Which case's shape.
    #[arg(long, value_enum, default_value = "simple")]
    case: BenchCase,
    /// Hidden neurons [default: 80 simple, 90 complete].
    #[arg(long)]
    hidden: Option<usize>,
}

impl CaseShape {
    /// `--hidden`, else the case's.
    fn hidden(&self) -> usize {
        self.hidden.unwrap_or(match self.case {
            BenchCase::Simple => 80,
            BenchCase::Complete => 90,
        })
    }
}

/// The shapes `bench lm` and `bench c` measure.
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
            shape,
            no_textbook,
            curvature_samples,
        } => match shape.case {
            BenchCase::Simple => lm(json, shape.hidden(), !no_textbook),
            BenchCase::Complete => lm_complete(json, shape.hidden(), curvature_samples),
        },
        Bench::C {
            json,
            shape,
            cc,
            cflags,
            signals,
            passes,
        } => {
            let n_out = match shape.case {
                BenchCase::Simple => 5,
                BenchCase::Complete => 8,
            };
            let config = CBenchConfig {
                n_hidden: shape.hidden(),
                n_out,
                cc,
                flags: cflags.split_whitespace().map(str::to_string).collect(),
                signals,
                passes,
                ..CBenchConfig::default()
            };
            c(json, &config)
        }
        Bench::Predict {
            json,
            inputs,
            hidden,
            outputs,
            calls,
        } => predict(
            json,
            &ema_nn::bench::PredictBenchConfig {
                n_inputs: inputs,
                hidden,
                n_outputs: outputs,
                calls,
                ..ema_nn::bench::PredictBenchConfig::default()
            },
        ),
    }
}

fn predict(json: bool, config: &ema_nn::bench::PredictBenchConfig) -> Result<()> {
    let report = ema_nn::bench::predict_latency_bench(config)?;
    if json {
        println!("{}", lm_json(&report, "predict")?);
    } else {
        println!(
            "prediction, {} -> {} -> {}, one thread, on {} ({}; median of {} calls)",
            config.n_inputs,
            config.hidden,
            config.n_outputs,
            cpu_model(),
            report.vector_unit,
            config.calls
        );
        println!("  predict (scaling + forward): {:.2} us", report.predict_us);
        println!(
            "  forward pass: {:.2} us, baseline instructions {:.2} us ({:.2}x); its {} tanh alone {:.2} us",
            report.forward_us,
            report.forward_baseline_us,
            report.forward_speedup,
            config.hidden,
            report.tanh_us
        );
    }
    Ok(())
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

fn c(json: bool, config: &CBenchConfig) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("emaprog-bench-c-{}", std::process::id()));
    let result = c_latency(config, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let report = result?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "exported C, {} -> {} -> {}, on {} ({}, {})",
            report.n_inputs,
            report.n_hidden,
            report.n_outputs,
            report.cpu,
            report.compiler,
            report.flags.join(" ")
        );
        println!(
            "  {:.0} ns per signal (median {:.0}), one thread; {} multiply-adds, {} tanh",
            report.ns_per_signal, report.ns_per_signal_median, report.multiply_adds, report.tanh
        );
        let stack = report
            .stack_bytes
            .map_or("unknown".to_string(), |b| format!("{b} bytes"));
        println!(
            "  stack {stack} per call (-fstack-usage; of which buffers {} bytes)",
            report.buffer_bytes
        );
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
