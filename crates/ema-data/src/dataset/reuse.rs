//! Rows copied from another database instead of simulated.
//!
//! Each row is one simulation of its fault vector, and what else makes the signal (model
//! version, parameters, command, sampling, channels) is in the metadata. A chunk of this run
//! whose every row another database of the same signals and chunk size holds, at the same index
//! with exactly this run's design point, was simulated there in the same batches: its rows are
//! the rows this run would simulate. A design topped up with new points (grid + LHS, then
//! Sobol) thus re-simulates only the new ones, and the file it ends with is the same bytes.
//!
//! Copied chunks go into the spool in the format simulated chunks are saved in, so everything
//! after (resume, assembly) is unchanged.

use super::generate::{Chunk, chunk_path, file_len, save_chunk};
use super::table::for_each_batch;
use super::verify::{Manifest, sha256_file};
use super::{DatasetError, Metadata, keys};
use crate::doe::Sampler;
use ema_sim::N_FAULTS;
use std::collections::BTreeMap;
use std::path::Path;

/// A finished database whose rows a run may copy: checked whole against its manifest (size
/// and SHA-256), and of the same signals as the run.
pub(super) struct Source<'a> {
    path: &'a Path,
    manifest: Manifest,
}

impl<'a> Source<'a> {
    /// Checks `path` as a source of rows for the run of metadata `meta`.
    pub(super) fn open(path: &'a Path, meta: &Metadata) -> Result<Self, DatasetError> {
        let manifest = Manifest::read(path)?;
        let (bytes, sha256) = sha256_file(path)?;
        let source = Self { path, manifest };
        if bytes != source.manifest.bytes || sha256 != source.manifest.sha256 {
            return Err(source.refuse(format!(
                "the file ({bytes} bytes, SHA-256 {sha256}) is not the one its manifest records \
                 ({} bytes, {}): it is unfinished, damaged or was modified",
                source.manifest.bytes, source.manifest.sha256
            )));
        }
        let theirs = Metadata::from_map(&source.manifest.metadata, &path.display().to_string())?;
        same_signals(&theirs, meta).map_err(|m| source.refuse(m))?;
        Ok(source)
    }

    fn refuse(&self, message: String) -> DatasetError {
        DatasetError::Reuse {
            path: self.path.display().to_string(),
            message,
        }
    }

    /// Copies into `spool` every chunk of `chunks` whose rows the source holds for this run's
    /// design points (`sampler`) and that the spool does not hold yet; returns how many.
    pub(super) fn copy_chunks(
        &self,
        meta: &Metadata,
        sampler: &Sampler,
        chunks: &[Chunk],
        spool: &Path,
    ) -> Result<u64, DatasetError> {
        let Some(first) = chunks.first() else {
            return Ok(0);
        };
        let n = meta.signal_width();
        let mut filling: Option<Filling> = None;
        let mut copied = 0;
        let mut expected = [0.0; N_FAULTS];
        for_each_batch(self.path, |file_meta, batch| {
            if file_meta.to_map() != self.manifest.metadata {
                return Err(self.refuse("the file's metadata differs from its manifest's".into()));
            }
            for (r, &index) in batch.index.iter().enumerate() {
                if !(meta.index_start..meta.index_end).contains(&index) {
                    continue;
                }
                let chunk = &chunks[(index / meta.chunk_rows - first.id) as usize];
                if filling.as_ref().is_none_or(|f| f.chunk.id != chunk.id) {
                    if let Some(done) = filling.take() {
                        copied += done.save(spool, n)?;
                    }
                    filling = Some(Filling::new(chunk, n));
                }
                let f = filling.as_mut().expect("set just above");
                sampler.point_into(index, &mut expected)?;
                let k = &batch.k[r * N_FAULTS..(r + 1) * N_FAULTS];
                let same_point = k
                    .iter()
                    .zip(&expected)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                if same_point && index == f.chunk.start + f.rows {
                    f.push(&batch.signals[r * n..(r + 1) * n]);
                } else {
                    f.broken = true;
                }
            }
            Ok(())
        })?;
        if let Some(done) = filling {
            copied += done.save(spool, n)?;
        }
        Ok(copied)
    }
}

/// What makes a row's signal for a given fault vector, and how rows are cut into the
/// simulator's batches: the metadata two databases must share for rows to move between them.
const SIGNAL_KEYS: [&str; 8] = [
    keys::FORMAT,
    keys::MODEL_VERSION,
    keys::PARAMS_HASH,
    keys::PARAMS,
    keys::COMMAND_JSON,
    keys::SAMPLING,
    keys::CHANNELS,
    keys::CHUNK_ROWS,
];

/// Whether rows of a database with metadata `theirs` are rows of `ours`.
fn same_signals(theirs: &Metadata, ours: &Metadata) -> Result<(), String> {
    let (theirs, ours) = (theirs.to_map(), ours.to_map());
    let value = |map: &BTreeMap<String, String>, key: &str| {
        map.get(key)
            .map_or("none".to_string(), |v| format!("{v:?}"))
    };
    match SIGNAL_KEYS
        .iter()
        .find(|&&key| theirs.get(key) != ours.get(key))
    {
        None => Ok(()),
        Some(key) => Err(format!(
            "its {key} is {}, this run's {}; only a database of the same signals can be reused",
            value(&theirs, key),
            value(&ours, key)
        )),
    }
}

/// The chunk being gathered: its rows so far, in index order.
struct Filling<'a> {
    chunk: &'a Chunk,
    signals: Vec<f64>,
    rows: u64,
    /// A row of it is missing, out of order or another design point: it is simulated instead.
    broken: bool,
}

impl<'a> Filling<'a> {
    fn new(chunk: &'a Chunk, n: usize) -> Self {
        Self {
            chunk,
            signals: Vec::with_capacity((chunk.end - chunk.start) as usize * n),
            rows: 0,
            broken: false,
        }
    }

    fn push(&mut self, row: &[f64]) {
        self.signals.extend_from_slice(row);
        self.rows += 1;
    }

    /// Saves the chunk if every row was found and the spool lacks it; 1 if saved.
    fn save(self, spool: &Path, n: usize) -> Result<u64, DatasetError> {
        let complete = !self.broken && self.rows == self.chunk.end - self.chunk.start;
        let path = chunk_path(spool, self.chunk);
        if !complete || file_len(&path) == Some(self.chunk.saved_len(n)) {
            return Ok(0);
        }
        save_chunk(&path, &self.signals)?;
        Ok(1)
    }
}
