//! Parallel, resumable generation.
//!
//! The shard's index range is cut into chunks aligned on multiples of `chunk_rows`. Each chunk
//! is simulated on the rayon pool and saved atomically to `PATH.partial/` as raw little-endian
//! f64 currents followed by their SHA-256. When every chunk exists the Parquet file is
//! assembled from them in index order (streaming, one row group at a time), renamed into
//! place with its manifest, and the spool is removed. A run interrupted at any point and
//! restarted with the same arguments reuses the finished chunks and ends with the same bytes.
//! Chunks that another database of the same signals already holds can be copied into the spool
//! first ([`GenerateOptions::reuse`], `reuse.rs`).

use super::table::{TableWriter, hex};
use super::verify::Manifest;
use super::{DatasetError, DatasetSpec, Metadata, Shard};
use ema_sim::{Channel, FaultVector, Simulator};
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// Simulations done and to do, shared with a progress display (which polls it; the workers
/// only bump the counter).
#[derive(Debug, Default)]
pub struct Progress {
    done: AtomicU64,
    total: AtomicU64,
    reused: AtomicU64,
}

impl Progress {
    /// A zeroed counter.
    pub fn new() -> Self {
        Self::default()
    }

    /// Rows finished so far (reused ones included).
    pub fn done(&self) -> u64 {
        self.done.load(Ordering::Relaxed)
    }

    /// Rows in this run (the shard's).
    pub fn total(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }

    /// Rows taken from an earlier, interrupted run.
    pub fn reused(&self) -> u64 {
        self.reused.load(Ordering::Relaxed)
    }
}

/// How to run a generation (nothing here changes the output bytes).
#[derive(Debug, Clone, Default)]
pub struct GenerateOptions {
    /// Worker threads; 0 = all cores.
    pub threads: usize,
    /// Which slice of the design to write.
    pub shard: Option<Shard>,
    /// Stop after computing this many new chunks (tests, time-boxed jobs); resume later.
    pub max_chunks: Option<u64>,
    /// Set to stop after the chunk in flight; resume later.
    pub cancel: Option<Arc<AtomicBool>>,
    /// Counter for a progress display.
    pub progress: Option<Arc<Progress>>,
    /// Overwrite an existing output that is not this run's.
    pub force: bool,
    /// A finished database of the same signals whose rows are copied wherever it holds this
    /// run's design point at the same index, instead of simulated (a topped-up design then
    /// simulates only its new points); the output is the same bytes either way.
    pub reuse: Option<PathBuf>,
}

/// A finished generation.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateReport {
    /// The file written.
    pub path: PathBuf,
    /// Rows in it.
    pub rows: u64,
    /// Its size.
    pub bytes: u64,
    /// Its SHA-256.
    pub sha256: String,
    /// Chunks simulated in this call.
    pub chunks_computed: u64,
    /// Chunks reused from an interrupted run.
    pub chunks_reused: u64,
    /// Chunks copied from the `reuse` database.
    pub chunks_copied: u64,
    /// Wall time simulating, s.
    pub simulate_seconds: f64,
    /// Wall time earlier, interrupted calls spent simulating the chunks this one resumed from
    /// (`chunks_reused`), as they recorded it in the spool, s: 0 for a fresh start, `None` for
    /// a spool that holds no such record (one of a build before it was kept). The chunk in
    /// flight when a call was killed is lost, and its time with it.
    pub earlier_simulate_seconds: Option<f64>,
    /// Wall time assembling the Parquet file, s.
    pub write_seconds: f64,
    /// The output already existed with this run's manifest; nothing was done.
    pub up_to_date: bool,
}

/// How a generation call ended.
#[derive(Debug, Clone, PartialEq)]
pub enum GenerateOutcome {
    /// The file and its manifest are in place.
    Complete(GenerateReport),
    /// Stopped early (cancel flag or `max_chunks`); the finished chunks are kept in `spool`.
    Interrupted {
        /// Chunks finished (this call and earlier ones).
        chunks_done: u64,
        /// Chunks in the run.
        chunks_total: u64,
        /// The resume directory.
        spool: PathBuf,
    },
}

/// `path` with `suffix` appended to its file name.
pub(crate) fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(suffix);
    path.with_file_name(name)
}

/// The resume directory of an output: `PATH.partial/`.
pub fn spool_path(out: &Path) -> PathBuf {
    sibling(out, ".partial")
}

/// Writes `bytes` to `path` atomically and durably.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    ema_nn::durable::write_atomic(path, bytes).map_err(|e| DatasetError::io(path, e))
}

/// Simulations per work item inside a chunk (a multiple of the simulator's lane count, 4).
const BATCH: usize = 64;

pub(super) struct Chunk {
    pub(super) id: u64,
    pub(super) start: u64,
    pub(super) end: u64,
}

impl Chunk {
    /// Bytes of its spool file: `n` values a row, then the SHA-256.
    pub(super) fn saved_len(&self, n: usize) -> u64 {
        (self.end - self.start) * n as u64 * 8 + 32
    }
}

fn chunks(meta: &Metadata) -> Vec<Chunk> {
    let c = meta.chunk_rows;
    let mut out = Vec::new();
    let mut start = meta.index_start;
    while start < meta.index_end {
        let end = ((start / c + 1) * c).min(meta.index_end);
        out.push(Chunk {
            id: start / c,
            start,
            end,
        });
        start = end;
    }
    out
}

/// The spool's record of the seconds spent simulating the chunks saved in it, over every call.
const SPOOL_SECONDS: &str = "simulated_seconds";

pub(super) fn chunk_path(spool: &Path, chunk: &Chunk) -> PathBuf {
    spool.join(format!("chunk-{:09}.f64", chunk.id))
}

/// Generates the database `spec` describes (or one shard of it) into `out`.
pub fn generate(
    spec: &DatasetSpec,
    out: &Path,
    options: &GenerateOptions,
) -> Result<GenerateOutcome, DatasetError> {
    let shard = options.shard.unwrap_or(Shard::FULL);
    let meta = spec.metadata(shard)?;
    let sim = spec.simulator()?;
    let n = meta.signal_width();
    let identity =
        serde_json::to_string_pretty(&meta.to_map()).expect("metadata always serialises");
    let spool = spool_path(out);
    let progress = options.progress.clone().unwrap_or_default();
    progress.total.store(meta.rows(), Ordering::Relaxed);

    if out.exists() {
        match Manifest::read(out) {
            Ok(m) if m.metadata == meta.to_map() && file_len(out) == Some(m.bytes) => {
                // This run's database is already in place. A spool beside it is the leftover of
                // a run killed after writing the manifest, perhaps halfway through removing the
                // spool (its identity.json already gone, which the spool check below would
                // refuse): finish the removal rather than redo the work or fail.
                if spool.exists() {
                    std::fs::remove_dir_all(&spool).map_err(|e| DatasetError::io(&spool, e))?;
                }
                progress.done.store(meta.rows(), Ordering::Relaxed);
                progress.reused.store(meta.rows(), Ordering::Relaxed);
                return Ok(GenerateOutcome::Complete(GenerateReport {
                    path: out.to_path_buf(),
                    rows: m.rows,
                    bytes: m.bytes,
                    sha256: m.sha256,
                    chunks_computed: 0,
                    chunks_reused: 0,
                    chunks_copied: 0,
                    simulate_seconds: 0.0,
                    earlier_simulate_seconds: Some(0.0),
                    write_seconds: 0.0,
                    up_to_date: true,
                }));
            }
            // An interrupted run continues from its spool (checked against its identity below).
            _ if spool.exists() => {}
            Ok(_) if !options.force => {
                return Err(DatasetError::Exists {
                    path: out.display().to_string(),
                    message: "its manifest records different settings".into(),
                });
            }
            Err(e) if !options.force => {
                return Err(DatasetError::Exists {
                    path: out.display().to_string(),
                    message: e.to_string(),
                });
            }
            _ => {}
        }
    }

    // Checked before anything is written, so that a refused source leaves nothing behind.
    let source = options
        .reuse
        .as_deref()
        .map(|path| super::reuse::Source::open(path, &meta))
        .transpose()?;
    let identity_path = spool.join("identity.json");
    if spool.exists() {
        let previous = std::fs::read_to_string(&identity_path).unwrap_or_default();
        if previous != identity {
            let message = describe_difference(&previous, &meta);
            return Err(DatasetError::Spool {
                path: spool.display().to_string(),
                message,
            });
        }
    } else {
        // The spool appears with its identity or not at all: made beside it, then renamed, so
        // that a run killed at any moment leaves no spool without identity.json behind.
        let fresh = sibling(&spool, ".new");
        if fresh.exists() {
            std::fs::remove_dir_all(&fresh).map_err(|e| DatasetError::io(&fresh, e))?;
        }
        std::fs::create_dir_all(&fresh).map_err(|e| DatasetError::io(&fresh, e))?;
        write_atomic(&fresh.join("identity.json"), identity.as_bytes())?;
        write_atomic(&fresh.join(SPOOL_SECONDS), b"0\n")?;
        ema_nn::durable::rename_durably(&fresh, &spool).map_err(|e| DatasetError::io(&spool, e))?;
    }

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| DatasetError::Field {
            field: "threads",
            value: options.threads.to_string(),
            allowed: format!("a thread pool that can start ({e})"),
        })?;
    let sampler = meta.design.sampler(meta.seed);
    let all = chunks(&meta);
    let copied = match &source {
        Some(source) => source.copy_chunks(&meta, &sampler, &all, &spool)?,
        None => 0,
    };
    // Every spool starts with the record at 0; one without it (made by a build before the
    // record was kept) has an unknown time, which stays unknown (NaN) through later calls.
    let seconds_path = spool.join(SPOOL_SECONDS);
    let recorded_seconds = std::fs::read_to_string(&seconds_path)
        .ok()
        .and_then(|text| text.trim().parse::<f64>().ok())
        .unwrap_or(f64::NAN);
    let t0 = Instant::now();
    let (mut computed, mut reused) = (0u64, 0u64);
    for chunk in &all {
        let rows = chunk.end - chunk.start;
        let path = chunk_path(&spool, chunk);
        if file_len(&path) == Some(chunk.saved_len(n)) {
            reused += 1;
            progress.done.fetch_add(rows, Ordering::Relaxed);
            progress.reused.fetch_add(rows, Ordering::Relaxed);
            continue;
        }
        let cancelled = options
            .cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Relaxed));
        if cancelled || options.max_chunks.is_some_and(|m| computed >= m) {
            return Ok(GenerateOutcome::Interrupted {
                chunks_done: computed + reused,
                chunks_total: all.len() as u64,
                spool,
            });
        }
        let signals = simulate(&sim, &spec.channels, &sampler, chunk, &pool, &progress)?;
        save_chunk(&path, &signals)?;
        computed += 1;
        // After the chunk, so the record never counts a chunk the spool lacks.
        let spent = recorded_seconds + t0.elapsed().as_secs_f64();
        write_atomic(&seconds_path, format!("{spent}\n").as_bytes())?;
    }
    let simulate_seconds = t0.elapsed().as_secs_f64();
    let resumed = reused - copied;
    let earlier_simulate_seconds = if resumed == 0 {
        Some(0.0)
    } else {
        Some(recorded_seconds).filter(|s| s.is_finite())
    };

    let t1 = Instant::now();
    let mut writer = TableWriter::create(out, &meta)?;
    for chunk in &all {
        let path = chunk_path(&spool, chunk);
        let signals = match read_chunk(&path, ((chunk.end - chunk.start) as usize) * n) {
            Some(signals) => signals,
            // A chunk damaged on disk since it was written: simulate it again.
            None => simulate(
                &sim,
                &spec.channels,
                &sampler,
                chunk,
                &pool,
                &Progress::new(),
            )?,
        };
        writer.push(chunk.start, &signals)?;
    }
    let digest = writer.finish()?;
    std::fs::remove_dir_all(&spool).map_err(|e| DatasetError::io(&spool, e))?;
    Ok(GenerateOutcome::Complete(GenerateReport {
        path: out.to_path_buf(),
        rows: meta.rows(),
        bytes: digest.bytes,
        sha256: digest.sha256,
        chunks_computed: computed,
        chunks_reused: resumed,
        chunks_copied: copied,
        simulate_seconds,
        earlier_simulate_seconds,
        write_seconds: t1.elapsed().as_secs_f64(),
        up_to_date: false,
    }))
}

pub(super) fn file_len(path: &Path) -> Option<u64> {
    std::fs::metadata(path).ok().map(|m| m.len())
}

/// Saves a chunk's signals to the spool: the values little-endian, then their SHA-256.
pub(super) fn save_chunk(path: &Path, signals: &[f64]) -> Result<(), DatasetError> {
    let mut bytes = Vec::with_capacity(signals.len() * 8 + 32);
    for v in signals {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let digest = Sha256::digest(&bytes);
    bytes.extend_from_slice(&digest);
    write_atomic(path, &bytes)
}

fn simulate(
    sim: &Simulator,
    channels: &[Channel],
    sampler: &crate::doe::Sampler,
    chunk: &Chunk,
    pool: &rayon::ThreadPool,
    progress: &Progress,
) -> Result<Vec<f64>, DatasetError> {
    let n = channels.len() * sim.n_samples();
    let ks = (chunk.start..chunk.end)
        .map(|i| sampler.point(i).map(|p| p.k))
        .collect::<Result<Vec<FaultVector>, _>>()?;
    let mut signals = vec![0.0; ks.len() * n];
    // Small batches through the simulator's own (lane-batched, ordered) batch driver; the
    // counter moves once per batch, and there is no barrier between batches.
    pool.install(|| {
        signals
            .par_chunks_mut(BATCH * n)
            .zip(ks.par_chunks(BATCH))
            .for_each(|(out, ks)| {
                sim.run_channels_batch_into(ks, channels, out);
                progress.done.fetch_add(ks.len() as u64, Ordering::Relaxed);
            });
    });
    if let Some(bad) = signals.iter().position(|v| !v.is_finite()) {
        let r = bad / n;
        return Err(DatasetError::NonFinite {
            index: chunk.start + r as u64,
            k: ks[r].to_string(),
        });
    }
    Ok(signals)
}

fn read_chunk(path: &Path, values: usize) -> Option<Vec<f64>> {
    let bytes = std::fs::read(path).ok()?;
    if bytes.len() != values * 8 + 32 {
        return None;
    }
    let (payload, digest) = bytes.split_at(values * 8);
    if hex(&Sha256::digest(payload)) != hex(digest) {
        return None;
    }
    Some(
        payload
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("8-byte chunks")))
            .collect(),
    )
}

fn describe_difference(previous: &str, meta: &Metadata) -> String {
    let Ok(old) = serde_json::from_str::<std::collections::BTreeMap<String, String>>(previous)
    else {
        return "its identity.json is missing or unreadable".into();
    };
    let new = meta.to_map();
    for (key, value) in new
        .iter()
        .filter(|(k, _)| k.as_str() != super::keys::COLUMNS)
    {
        match old.get(key) {
            Some(v) if v == value => {}
            Some(v) => return format!("{key}: it has {v:?}, this run {value:?}"),
            None => return format!("{key}: missing there"),
        }
    }
    "unknown difference".into()
}
