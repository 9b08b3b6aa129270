//! `emaprog train`: a network on a database file.

use anyhow::{Context, Result, bail};
use ema_nn::{EpochRecord, JtjForm, LmParams, LmSolve, Method, MethodKind, SolveKind, TrainConfig};
use emaprog::network::NoiseAugmentation;
use emaprog::training::{open_database, train_with_noise};
use std::io::IsTerminal;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `emaprog train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The training database (written by `emaprog dataset generate`).
    #[arg(long, value_name = "PATH.parquet")]
    data: PathBuf,
    /// Hidden neurons N.
    #[arg(long)]
    hidden: usize,
    /// Optimiser.
    #[arg(long, value_enum, default_value = "lm")]
    method: MethodKind,
    /// Output folder: model.safetensors, model.json, train.log.jsonl, checkpoint.json.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Seed of the initialisation and the 95/5 split.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Maximum epochs (trainlm: 1000).
    #[arg(long)]
    epochs: Option<usize>,
    /// Wall-clock limit, s (the run stops resumably when it is exceeded).
    #[arg(long)]
    time_limit: Option<f64>,
    /// Validation fraction.
    #[arg(long, default_value_t = 0.05)]
    val_fraction: f64,
    /// Consecutive validation increases that stop training (trainlm: 6).
    #[arg(long, default_value_t = 6)]
    max_fail: usize,
    /// LM only: L2 penalty λ on the weights (minimises SSE + λ‖w‖²); 0 is plain trainlm.
    #[arg(long, default_value_t = 0.0)]
    weight_decay: f64,
    /// LM only: how JᵀJ is accumulated (adaptive: f32 only where the damping swamps its
    /// rounding, so it never stalls; structured: all f64) [default: adaptive].
    #[arg(long, value_enum)]
    jtj: Option<JtjForm>,
    /// LM only: build JᵀJ each epoch from this many randomly drawn training signals (the
    /// gradient and the step's acceptance still use all) [default: all, plain trainlm].
    #[arg(long, value_name = "M")]
    curvature_samples: Option<usize>,
    /// LM only: how each damped step is solved [default: cholesky, plain trainlm].
    #[arg(long, value_enum)]
    solve: Option<SolveKind>,
    /// With --solve pcg: relative residual that ends a solve.
    #[arg(long, requires = "solve")]
    cg_tolerance: Option<f64>,
    /// With --solve pcg: products per solve at most.
    #[arg(long, requires = "solve")]
    cg_max_iterations: Option<usize>,
    /// Train on the principal components of the scaled inputs that carry at least this
    /// fraction of their variance (MATLAB's processpca); the model is saved on the raw inputs
    /// [default: none, the inputs as they are].
    #[arg(long, value_name = "FRACTION")]
    input_pca: Option<f64>,
    /// Balanced output errors: one scale per fault, in the database's order (k1,k2,...),
    /// comma-separated; training minimises the sum of each error squared over its scale squared
    /// instead of weighing every fault by its range. E.g. the Cramér–Rao RMS of `emaprog
    /// identifiability --noise P`, so that each k counts in units of what its signal allows.
    #[arg(long, value_name = "S,...")]
    error_scales: Option<String>,
    /// Also train on noisy copies of every signal at these levels, % of each channel's RMS,
    /// comma-separated (the model records them). A level of 0 weighs the clean signals once
    /// more per copy instead (no rows added); list it as often as they should weigh.
    #[arg(long, value_name = "P,...")]
    noise_percent: Option<String>,
    /// With --noise-percent: noisy copies per level.
    #[arg(long, default_value_t = 1, requires = "noise_percent")]
    noise_copies: usize,
    /// With --noise-percent: draw the training signals' copies afresh every epoch instead of
    /// once (the validation signals' copies are drawn once either way).
    #[arg(long, requires = "noise_percent")]
    noise_every_epoch: bool,
    /// With --noise-percent: give the network the noise level (%) as one more input, 0 on the
    /// clean signals, so that one network suits noiseless and noisy signals alike; it then
    /// answers at the level a user declares (`identify --noise-percent P`).
    #[arg(long, requires = "noise_percent")]
    noise_level_input: bool,
    /// Continue an interrupted run from its checkpoint.
    #[arg(long)]
    resume: bool,
}

/// The LM solve `--solve` and its `--cg-*` settings ask for.
fn solve(args: &Args) -> Result<LmSolve> {
    let LmSolve::Pcg {
        tolerance,
        max_iterations,
    } = LmSolve::PCG
    else {
        unreachable!("LmSolve::PCG is the CG solve")
    };
    match args.solve {
        None | Some(SolveKind::Cholesky) => {
            if args.cg_tolerance.is_some() || args.cg_max_iterations.is_some() {
                bail!("--cg-tolerance and --cg-max-iterations need --solve pcg");
            }
            Ok(LmSolve::Cholesky)
        }
        Some(SolveKind::Pcg) => Ok(LmSolve::Pcg {
            tolerance: args.cg_tolerance.unwrap_or(tolerance),
            max_iterations: args.cg_max_iterations.unwrap_or(max_iterations),
        }),
    }
}

/// The per-fault error scales of `--error-scales`.
fn error_scales(args: &Args) -> Result<Option<Vec<f64>>> {
    let Some(list) = &args.error_scales else {
        return Ok(None);
    };
    let scales = super::parse_numbers("--error-scales", list)?;
    if let Some(s) = scales.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        bail!("--error-scales {list:?}: {s} is not a finite scale > 0");
    }
    Ok(Some(scales))
}

/// The noisy copies `--noise-percent` and `--noise-copies` ask for (seeded by `--seed`).
fn noise_augmentation(args: &Args) -> Result<Option<NoiseAugmentation>> {
    let Some(list) = &args.noise_percent else {
        return Ok(None);
    };
    let noise = NoiseAugmentation {
        percents: super::parse_numbers("--noise-percent", list)?,
        copies: args.noise_copies,
        seed: args.seed,
        every_epoch: args.noise_every_epoch,
        level_input: args.noise_level_input,
    };
    noise.validate().context("--noise-percent/--noise-copies")?;
    Ok(Some(noise))
}

/// Runs `emaprog train`.
pub fn run(args: Args) -> Result<()> {
    if args.hidden == 0 {
        bail!("--hidden must be at least 1");
    }
    if args.curvature_samples == Some(0) {
        bail!("--curvature-samples must be at least 1 signal (leave it out for all of them)");
    }
    let defaults = TrainConfig::default();
    let config = TrainConfig {
        hidden: args.hidden,
        seed: args.seed,
        val_fraction: args.val_fraction,
        max_fail: args.max_fail,
        max_epochs: args.epochs.unwrap_or(defaults.max_epochs),
        time_limit_s: args.time_limit,
        input_pca: args.input_pca,
        error_scales: error_scales(&args)?,
        method: match args.method.with_defaults() {
            Method::Lm(lm) => Method::Lm(LmParams {
                weight_decay: args.weight_decay,
                jtj: args.jtj.unwrap_or(JtjForm::Adaptive),
                curvature_samples: args.curvature_samples,
                solve: solve(&args)?,
                ..lm
            }),
            other if args.weight_decay != 0.0 => bail!(
                "--weight-decay applies to --method lm only, not {}",
                other.name()
            ),
            other if args.jtj.is_some() => {
                bail!("--jtj applies to --method lm only, not {}", other.name())
            }
            other if args.solve.is_some() => {
                bail!("--solve applies to --method lm only, not {}", other.name())
            }
            other if args.curvature_samples.is_some() => {
                bail!(
                    "--curvature-samples applies to --method lm only, not {}",
                    other.name()
                )
            }
            other => other,
        },
        ..defaults
    };
    eprintln!(
        "train N = {} with {} on {} (up to {} epochs) -> {}",
        config.hidden,
        config.method.name(),
        args.data.display(),
        config.max_epochs,
        args.out.display()
    );
    let noise = noise_augmentation(&args)?;
    let mut show = EpochDisplay::new(config.max_epochs);
    let output = open_database(&args.data)
        .and_then(|(dataset, sha256)| {
            let observer = &mut |r: &EpochRecord| show.update(r);
            train_with_noise(
                &dataset,
                &sha256,
                &config,
                noise.as_ref(),
                &args.out,
                args.resume,
                observer,
            )
        })
        .with_context(|| format!("training on {}", args.data.display()))?;
    show.finish();
    let s = &output.summary;
    println!(
        "{}: {} epochs ({} best), train MSE {:.3e}, validation MSE {}, stopped: {:?}, {:.1} s{} -> {}",
        s.method,
        s.epochs,
        s.best_epoch,
        s.train_mse,
        s.val_mse.map_or("-".to_string(), |v| format!("{v:.3e}")),
        s.stop_reason,
        s.seconds,
        if output.resumed { " (resumed)" } else { "" },
        args.out.display()
    );
    Ok(())
}

/// A progress bar over epochs on a terminal, a plain line every 10 s otherwise.
pub struct EpochDisplay {
    bar: Option<indicatif::ProgressBar>,
    last_line: Instant,
    max_epochs: usize,
    /// Seconds and count of the epochs shown, for the estimate of the time left.
    seen: (f64, usize),
}

impl EpochDisplay {
    /// A display for up to `max_epochs` epochs.
    pub fn new(max_epochs: usize) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(max_epochs as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} epoch {pos}/{len} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        });
        Self {
            bar,
            last_line: Instant::now(),
            max_epochs,
            seen: (0.0, 0),
        }
    }

    /// The time the remaining epochs take at the mean pace so far: an upper bound, since
    /// validation may stop the run sooner.
    fn time_left(&mut self, r: &EpochRecord) -> String {
        self.seen = (self.seen.0 + r.seconds, self.seen.1 + 1);
        let left =
            self.max_epochs.saturating_sub(r.epoch) as f64 * self.seen.0 / self.seen.1 as f64;
        let whole = left.round() as u64;
        format!(
            "at most {}h{:02}m{:02}s left",
            whole / 3600,
            whole / 60 % 60,
            whole % 60
        )
    }

    /// Shows one epoch; never stops the run.
    pub fn update(&mut self, r: &EpochRecord) -> ControlFlow<()> {
        let left = self.time_left(r);
        let message = format!(
            "train {:.3e} val {} mu {} |g| {:.2e} {:.2} s/epoch{}{}{}, {left}",
            r.train_mse,
            r.val_mse.map_or("-".into(), |v| format!("{v:.3e}")),
            r.mu.map_or("-".into(), |m| format!("{m:.0e}")),
            r.grad_norm,
            r.seconds,
            r.jtj_gflops
                .map_or(String::new(), |g| format!(" JtJ {g:.0} GFLOP/s")),
            match r.jtj_f32 {
                Some(true) => " f32",
                Some(false) => " f64",
                None => "",
            },
            r.cg_iterations
                .map_or(String::new(), |n| format!(" CG {n}"))
        );
        if let Some(bar) = &self.bar {
            bar.set_position(r.epoch as u64);
            bar.set_message(message);
        } else if self.last_line.elapsed().as_secs_f64() >= 10.0 {
            self.last_line = Instant::now();
            eprintln!("epoch {}: {message}", r.epoch);
        }
        ControlFlow::Continue(())
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
