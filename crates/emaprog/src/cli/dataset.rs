//! `emaprog dataset`: generate, merge, info, verify.

use anyhow::{Context, Result, bail};
use ema_sim::{Channel, CommandKind, Sampling};
use emaprog::dataset::{
    self, DatasetSpec, GenerateOptions, GenerateOutcome, Preset, Progress, Shard, read_info,
};
use emaprog::doe::DesignFile;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Dataset subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Dataset {
    /// Simulate a design of experiments into a Parquet training database (resumable).
    Generate(GenerateArgs),
    /// Join shard files into the file a single run would have written.
    Merge(MergeArgs),
    /// Print a database's rows, design and metadata.
    Info(InfoArgs),
    /// Check a database against its manifest and its design; non-zero exit on any problem.
    Verify(VerifyArgs),
}

/// The paper's databases.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum PresetArg {
    /// k1..k5: 5^5 grid + 3,000 LHS = 6,125 simulations.
    Simple,
    /// k1..k8: 5^8 grid + 400,000 LHS = 790,625 simulations.
    Complete,
}

/// Arguments of `emaprog dataset generate`.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// One of the paper's designs.
    #[arg(
        long,
        value_enum,
        required_unless_present = "design",
        conflicts_with = "design"
    )]
    preset: Option<PresetArg>,
    /// A design file (TOML; see the README for the schema).
    #[arg(long, value_name = "FILE.toml")]
    design: Option<PathBuf>,
    /// The Parquet file to write (with PATH.manifest.json beside it; PATH.partial/ while running).
    #[arg(long, value_name = "PATH.parquet")]
    out: PathBuf,
    /// Output sampling [default: the design file's, else point].
    #[arg(long, value_enum)]
    sampling: Option<Sampling>,
    /// Output channels, comma-separated, in column order: i (the pair current), i_a, i_b, i_c
    /// (phase currents), theta_u (output angle), omega_m (motor speed) [default: i].
    #[arg(long, value_name = "CH,...")]
    channels: Option<String>,
    /// Sample period, s: a whole multiple of the 10 µs step that divides the 0.5 s horizon
    /// [default: 0.005, 100 samples per channel].
    #[arg(long, value_name = "S")]
    dt_sample: Option<f64>,
    /// Position command [default: the design file's, else step].
    #[arg(long, value_enum)]
    command: Option<CommandKind>,
    /// Seed of the random design parts [default: the design file's, else 0].
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads (0 = all cores); never changes the output.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Write only shard I of N (0-based), for array jobs; join with `dataset merge`.
    #[arg(long, value_name = "I/N")]
    shard: Option<Shard>,
    /// Stop after simulating this many chunks; rerun the same command to continue.
    #[arg(long, value_name = "N")]
    max_chunks: Option<u64>,
    /// A finished database of the same signals (sampling, channels, period, command) whose
    /// rows are copied wherever it holds this design's point at the same index, instead of
    /// simulated: a design topped up with new points then simulates only those. The output is
    /// the same bytes as without it.
    #[arg(long, value_name = "FILE.parquet")]
    reuse: Option<PathBuf>,
    /// Rows per chunk and Parquet row group (part of the file's identity).
    #[arg(long, default_value_t = dataset::DEFAULT_CHUNK_ROWS, hide = true)]
    chunk_rows: u64,
    /// Overwrite an existing output that another run wrote.
    #[arg(long)]
    force: bool,
    /// Print the result as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `emaprog dataset merge`.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// The merged file to write.
    #[arg(long, value_name = "PATH.parquet")]
    out: PathBuf,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
    /// The shard files, in any order.
    #[arg(required = true, value_name = "SHARD")]
    shards: Vec<PathBuf>,
}

/// Arguments of `emaprog dataset info`.
#[derive(clap::Args, Debug)]
pub struct InfoArgs {
    /// The database file.
    path: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `emaprog dataset verify`.
#[derive(clap::Args, Debug)]
pub struct VerifyArgs {
    /// The database file.
    path: PathBuf,
}

/// Runs a dataset subcommand.
pub fn run(dataset: Dataset) -> Result<()> {
    match dataset {
        Dataset::Generate(args) => generate(args),
        Dataset::Merge(args) => {
            let report = dataset::merge(&args.out, &args.shards, args.force)?;
            println!(
                "merged {} shards into {}: {} rows, {} bytes, sha256 {}",
                report.shards, report.path, report.rows, report.bytes, report.sha256
            );
            Ok(())
        }
        Dataset::Info(args) => info(args),
        Dataset::Verify(args) => {
            let report = dataset::verify(&args.path)
                .with_context(|| format!("verify {} failed", args.path.display()))?;
            println!(
                "ok: {}: {} rows, {} bytes, sha256 {}",
                report.path, report.rows, report.bytes, report.sha256
            );
            Ok(())
        }
    }
}

fn spec(args: &GenerateArgs) -> Result<DatasetSpec> {
    let mut spec = match (args.preset, &args.design) {
        (Some(PresetArg::Simple), None) => DatasetSpec::preset(Preset::Simple),
        (Some(PresetArg::Complete), None) => DatasetSpec::preset(Preset::Complete),
        (None, Some(path)) => {
            let file = DesignFile::read(path)?;
            let mut spec = DatasetSpec::new(file.design()?);
            spec.seed = file.seed.unwrap_or(0);
            if let Some(c) = file.command {
                spec.command = c.command();
            }
            if let Some(s) = file.sampling {
                spec.sampling = s;
            }
            spec
        }
        _ => bail!("give exactly one of --preset and --design"),
    };
    if let Some(seed) = args.seed {
        spec.seed = seed;
    }
    if let Some(s) = args.sampling {
        spec.sampling = s;
    }
    if let Some(list) = &args.channels {
        spec.channels = Channel::parse_list(list).context("--channels")?;
    }
    if let Some(dt_sample) = args.dt_sample {
        spec.params.dt_sample = dt_sample;
    }
    if let Some(c) = args.command {
        spec.command = c.command();
    }
    spec.chunk_rows = args.chunk_rows;
    Ok(spec)
}

fn generate(args: GenerateArgs) -> Result<()> {
    let spec = spec(&args)?;
    let progress = Arc::new(Progress::new());
    let options = GenerateOptions {
        threads: args.threads,
        shard: args.shard,
        max_chunks: args.max_chunks,
        cancel: None,
        progress: Some(progress.clone()),
        force: args.force,
        reuse: args.reuse.clone(),
    };
    let threads = if args.threads == 0 {
        rayon::current_num_threads()
    } else {
        args.threads
    };
    if !args.json {
        eprintln!(
            "generate {} ({} points, shard {}) with {} threads, {}, channels {}, {} sampling every {} ms, seed {} -> {}",
            spec.design.name(),
            spec.design.len(),
            args.shard.unwrap_or(Shard::FULL),
            threads,
            spec.command.label(),
            Channel::join(&spec.channels),
            spec.sampling,
            spec.params.dt_sample * 1e3,
            spec.seed,
            args.out.display()
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    let ticker = {
        let (progress, stop) = (progress.clone(), stop.clone());
        let quiet = args.json;
        std::thread::spawn(move || show_progress(&progress, &stop, quiet))
    };
    let t0 = Instant::now();
    let outcome = dataset::generate(&spec, &args.out, &options);
    stop.store(true, Ordering::Relaxed);
    let _ = ticker.join();
    let seconds = t0.elapsed().as_secs_f64();
    match outcome? {
        GenerateOutcome::Complete(report) => {
            let computed_rows = progress.done() - progress.reused();
            let rate = if report.simulate_seconds > 0.0 {
                computed_rows as f64 / report.simulate_seconds
            } else {
                0.0
            };
            if args.json {
                let json = serde_json::json!({
                    "path": report.path.display().to_string(),
                    "rows": report.rows,
                    "bytes": report.bytes,
                    "sha256": report.sha256,
                    "up_to_date": report.up_to_date,
                    "chunks_computed": report.chunks_computed,
                    "chunks_reused": report.chunks_reused,
                    "chunks_copied": report.chunks_copied,
                    "simulated_rows": computed_rows,
                    "simulate_seconds": report.simulate_seconds,
                    "earlier_simulate_seconds": report.earlier_simulate_seconds,
                    "write_seconds": report.write_seconds,
                    "total_seconds": seconds,
                    "rows_per_second": rate,
                    "threads": threads,
                    "cpu": emaprog::provenance::cpu_model(),
                });
                println!("{json}");
            } else if report.up_to_date {
                println!(
                    "{} is already complete ({} rows, sha256 {})",
                    report.path.display(),
                    report.rows,
                    report.sha256
                );
            } else {
                println!(
                    "wrote {}: {} rows, {:.1} MB, sha256 {} ({} chunks simulated at {:.0} rows/s, {} reused, {} copied; {:.1} s simulating, {:.1} s writing, {:.1} s total)",
                    report.path.display(),
                    report.rows,
                    report.bytes as f64 / 1e6,
                    report.sha256,
                    report.chunks_computed,
                    rate,
                    report.chunks_reused,
                    report.chunks_copied,
                    report.simulate_seconds,
                    report.write_seconds,
                    seconds
                );
            }
            Ok(())
        }
        GenerateOutcome::Interrupted {
            chunks_done,
            chunks_total,
            spool,
        } => {
            println!(
                "stopped after {chunks_done} of {chunks_total} chunks; finished chunks are kept in {}; rerun the same command to continue",
                spool.display()
            );
            Ok(())
        }
    }
}

/// Draws a progress bar on a terminal, or prints a plain line every 10 s otherwise, from the
/// shared counter (the workers never touch the display).
pub fn show_progress(progress: &Progress, stop: &AtomicBool, quiet: bool) {
    if quiet {
        return;
    }
    let terminal = std::io::stderr().is_terminal();
    let bar = terminal.then(|| {
        let bar = indicatif::ProgressBar::new(progress.total());
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40.cyan/blue}] {human_pos}/{human_len} sims {per_sec} ETA {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    });
    let mut last_print = Instant::now();
    // The rate counts only rows simulated by this run, from the first one on: rows resumed from
    // a spool or copied from another database arrive in bursts and would inflate it.
    let mut first_simulated = None;
    let mut last_reused = 0;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(200));
        let (done, total, reused) = (progress.done(), progress.total(), progress.reused());
        let simulated = done.saturating_sub(reused);
        if simulated > 0 {
            first_simulated.get_or_insert_with(Instant::now);
        }
        if let Some(bar) = &bar {
            bar.set_length(total);
            bar.set_position(done);
            if reused != last_reused {
                // Record the jump, then restart the bar's rate estimate after it.
                bar.tick();
                bar.reset_eta();
            }
        } else if last_print.elapsed() >= Duration::from_secs(10) && total > 0 {
            last_print = Instant::now();
            let percent = 100.0 * done as f64 / total as f64;
            match first_simulated.map(|t| t.elapsed().as_secs_f64()) {
                Some(seconds) if seconds > 0.0 => {
                    let rate = simulated as f64 / seconds;
                    let eta = total.saturating_sub(done) as f64 / rate;
                    eprintln!(
                        "progress: {done}/{total} simulations ({percent:.1} %), {rate:.0}/s, ETA {eta:.0} s"
                    );
                }
                _ => eprintln!("progress: {done}/{total} simulations ({percent:.1} %)"),
            }
        }
        last_reused = reused;
    }
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
}

fn info(args: InfoArgs) -> Result<()> {
    let info = read_info(&args.path)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
        return Ok(());
    }
    let m = |key: &str| info.metadata.get(key).map_or("?", |s| s.as_str());
    let parts: Vec<String> = info.parts.iter().map(|(k, n)| format!("{k} {n}")).collect();
    println!(
        "file        {} ({:.1} MB, {} row groups)",
        info.path,
        info.bytes as f64 / 1e6,
        info.row_groups
    );
    println!(
        "rows        {} (shard {}, indices {}..{} of {})",
        info.rows,
        m(dataset::keys::SHARD),
        m(dataset::keys::INDEX_START),
        m(dataset::keys::INDEX_END),
        m(dataset::keys::DESIGN_ROWS)
    );
    println!("faults      {}", info.faults.join(", "));
    println!("parts       {}", parts.join(" + "));
    println!("design      {}", m(dataset::keys::DESIGN));
    println!("command     {}", m(dataset::keys::COMMAND));
    println!(
        "sampling    {} ({} samples per channel)",
        m(dataset::keys::SAMPLING),
        info.n_samples
    );
    println!("channels    {}", info.channels.join(", "));
    println!("seed        {}", m(dataset::keys::SEED));
    println!(
        "model       {} (parameter hash {})",
        m(dataset::keys::MODEL_VERSION),
        m(dataset::keys::PARAMS_HASH)
    );
    println!("code        {}", m(dataset::keys::CODE_VERSION));
    println!(
        "manifest    {}",
        if info.has_manifest {
            "present"
        } else {
            "missing"
        }
    );
    Ok(())
}
