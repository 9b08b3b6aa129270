//! `emaprog reproduce`: the paper's study in one command.

use crate::cli::dataset::show_progress;
use crate::cli::train::EpochDisplay;
use anyhow::{Context, Result};
use ema_nn::EpochRecord;
use emaprog::dataset::Progress;
use emaprog::reproduce::{
    COMPLETE_CONFIG, DEFAULT_CONFIG, Reporter, ReproduceConfig, SIGNALS_COMPLETE_CONFIG,
    SIGNALS_CONFIG, reproduce,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Arguments of `emaprog reproduce`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which embedded study: the paper's simple case (the default), its complete case, or the
    /// signal study of either (`configs/signals-simple.toml`, `configs/signals-complete.toml`).
    #[arg(long, value_enum, default_value = "simple", conflicts_with = "config")]
    case: CaseArg,
    /// A configuration file instead of an embedded study (print one with --print-config).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Results folder; re-running into the same folder reuses its databases and models.
    #[arg(long, value_name = "DIR", default_value = "results")]
    out: PathBuf,
    /// Print the embedded configuration of --case and exit (a --config file is already text:
    /// the two together are refused, rather than printing a study that would not run).
    #[arg(long, conflicts_with = "config")]
    print_config: bool,
}

/// `--case` choices.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum CaseArg {
    /// k1..k5, 6,125 simulations, N = 40, 60, 80.
    Simple,
    /// k1..k8, 790,625 simulations, N = 50, 70, 90 (point) and 90 (window means).
    Complete,
    /// k1..k5, N = 80 on each of nine signals (phase currents, motor speed, 1 ms windows,
    /// commutation intervals), side by side with their Cramér–Rao bounds.
    Signals,
    /// k1..k8, 790,625 simulations, N = 80 on each of the same nine signals (hours).
    SignalsComplete,
}

impl CaseArg {
    fn embedded(self) -> (&'static str, ReproduceConfig) {
        match self {
            CaseArg::Simple => (DEFAULT_CONFIG, ReproduceConfig::embedded()),
            CaseArg::Complete => (COMPLETE_CONFIG, ReproduceConfig::embedded_complete()),
            CaseArg::Signals => (SIGNALS_CONFIG, ReproduceConfig::embedded_signals()),
            CaseArg::SignalsComplete => (
                SIGNALS_COMPLETE_CONFIG,
                ReproduceConfig::embedded_signals_complete(),
            ),
        }
    }
}

struct Terminal {
    display: Option<(String, EpochDisplay)>,
}

impl Reporter for Terminal {
    fn stage(&mut self, message: &str) {
        if let Some((_, display)) = self.display.take() {
            display.finish();
        }
        eprintln!("==> {message}");
    }

    fn generating(&mut self, progress: Arc<Progress>) -> Box<dyn FnOnce()> {
        let stop = Arc::new(AtomicBool::new(false));
        let ticker = {
            let stop = stop.clone();
            std::thread::spawn(move || show_progress(&progress, &stop, false))
        };
        Box::new(move || {
            stop.store(true, Ordering::Relaxed);
            let _ = ticker.join();
        })
    }

    fn epoch(&mut self, label: &str, record: &EpochRecord, max_epochs: usize) {
        if self.display.as_ref().is_none_or(|(l, _)| l != label) {
            self.display = Some((label.to_string(), EpochDisplay::new(max_epochs)));
        }
        if let Some((_, display)) = self.display.as_mut() {
            let _ = display.update(record);
        }
    }
}

/// Runs `emaprog reproduce`.
pub fn run(args: Args) -> Result<()> {
    let (text, embedded) = args.case.embedded();
    if args.print_config {
        print!("{text}");
        return Ok(());
    }
    let config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            ReproduceConfig::from_toml(&text, &path.display().to_string())?
        }
        None => embedded,
    };
    let mut terminal = Terminal { display: None };
    let results = reproduce(&config, &args.out, &mut terminal)?;
    terminal.stage(&format!("done in {:.1} s", results.seconds));
    println!("report: {}", args.out.join("report.md").display());
    println!("        {}", args.out.join("report.html").display());
    println!("results: {}", args.out.join("results.json").display());
    for (label, net) in &results.networks {
        if let Some((k, max_abs)) = net.worst_k() {
            println!(
                "N = {label}: worst max |error| {max_abs:.4} on {k} ({} epochs, {:.0} s training)",
                net.training.epochs, net.training.seconds
            );
        }
    }
    for (law, p) in &results.prognosis {
        let at = |m: &emaprog::prognosis::LambdaMetrics| {
            format!(
                "{:.2} / {:.2}",
                m.alpha_lambda_accuracy, m.interval_coverage
            )
        };
        let per_lambda: Vec<String> = p
            .per_lambda
            .iter()
            .map(|m| format!("λ = {}: {}", m.lambda, at(m)))
            .collect();
        println!(
            "prognosis by N = {}, {law} growth ({} of {} scored), α-λ accuracy / RUL coverage at {} ({}, stretched ×{:.2})",
            p.network,
            p.scored,
            p.scenarios,
            per_lambda.join(", "),
            p.relative_spread.widening(),
            p.interval_scale
        );
    }
    Ok(())
}
