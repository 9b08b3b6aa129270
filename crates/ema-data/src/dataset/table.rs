//! The Parquet table: schema, the deterministic writer and the readers.

use super::{DatasetError, Metadata, verify::Manifest};
use crate::doe::{PartKind, Sampler};
use crate::parquet_guard::decoding;
use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, UInt64Type};
use arrow_array::{Array, ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use ema_sim::{Channel, K_NAMES, N_FAULTS, Sampling};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Columns before the current samples: `index`, `part`, `k1`..`k8`.
pub(crate) const FIXED_COLUMNS: usize = 2 + N_FAULTS;

/// Names of the signal columns, channel after channel, for these sample times (s) and
/// sampling: `<channel>_005ms` … `<channel>_500ms` (`i_005ms`, `i_a_005ms`, …) for whole
/// milliseconds, otherwise `<channel>_{µs:06}us`; then, for the Hall samplings,
/// `<channel>_hall01` … `<channel>_hall28`, one per commutation interval.
pub fn signal_column_names(
    channels: &[Channel],
    sample_times: &[f64],
    sampling: Sampling,
) -> Vec<String> {
    let whole_ms = sample_times
        .iter()
        .all(|t| ((t * 1e3) - (t * 1e3).round()).abs() < 1e-6);
    let intervals = 1..=sampling.hall_intervals();
    channels
        .iter()
        .flat_map(|c| {
            let times = sample_times.iter().map(move |t| {
                if whole_ms {
                    format!("{c}_{:03}ms", (t * 1e3).round() as u64)
                } else {
                    format!("{c}_{:06}us", (t * 1e6).round() as u64)
                }
            });
            times.chain(intervals.clone().map(move |m| format!("{c}_hall{m:02}")))
        })
        .collect()
}

/// The Arrow schema of a dataset with these channels and sample times.
pub(crate) fn schema(channels: &[Channel], sample_times: &[f64], sampling: Sampling) -> SchemaRef {
    let mut fields = vec![
        Field::new("index", DataType::UInt64, false),
        Field::new("part", DataType::Utf8, false),
    ];
    fields.extend(
        K_NAMES
            .iter()
            .map(|k| Field::new(*k, DataType::Float64, false)),
    );
    fields.extend(
        signal_column_names(channels, sample_times, sampling)
            .into_iter()
            .map(|name| Field::new(name, DataType::Float64, false)),
    );
    Arc::new(Schema::new(fields))
}

/// A file writer that hashes every byte it writes.
pub(crate) struct HashingFile {
    file: BufWriter<File>,
    hasher: Sha256,
    bytes: u64,
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

/// Size and digest of a finished file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Digested {
    pub(crate) bytes: u64,
    pub(crate) sha256: String,
}

/// Writes rows in index order into row groups aligned on multiples of `chunk_rows`; the k
/// and part columns come from the design, the currents from the caller. The same rows always
/// give the same bytes.
pub(crate) struct TableWriter {
    writer: ArrowWriter<HashingFile>,
    schema: SchemaRef,
    sampler: Sampler,
    meta: Metadata,
    n: usize,
    buf_start: u64,
    buf: Vec<f64>,
    tmp: PathBuf,
    path: PathBuf,
}

impl TableWriter {
    /// Starts `path` (written as `path.tmp` until [`Self::finish`]).
    pub(crate) fn create(path: &Path, meta: &Metadata) -> Result<Self, DatasetError> {
        let tmp = super::generate::sibling(path, ".tmp");
        let file = File::create(&tmp).map_err(|e| DatasetError::io(&tmp, e))?;
        let schema = schema(&meta.channels, &meta.sample_times, meta.sampling);
        let mut props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_max_row_group_row_count(Some(meta.chunk_rows as usize))
            .set_statistics_enabled(EnabledStatistics::Chunk)
            .set_dictionary_enabled(false)
            .set_column_dictionary_enabled(ColumnPath::from("part"), true)
            .set_key_value_metadata(Some(
                meta.to_key_values()
                    .into_iter()
                    .map(|(k, v)| KeyValue::new(k, v))
                    .collect(),
            ));
        props = props.set_created_by(format!("{} (parquet-rs)", crate::provenance::CODE_VERSION));
        let hashing = HashingFile {
            file: BufWriter::with_capacity(1 << 20, file),
            hasher: Sha256::new(),
            bytes: 0,
        };
        let writer =
            ArrowWriter::try_new(hashing, schema.clone(), Some(props.build())).map_err(|e| {
                DatasetError::Parquet {
                    path: tmp.display().to_string(),
                    message: e.to_string(),
                }
            })?;
        Ok(Self {
            writer,
            schema,
            sampler: meta.design.sampler(meta.seed),
            meta: meta.clone(),
            n: meta.signal_width(),
            buf_start: meta.index_start,
            buf: Vec::new(),
            tmp,
            path: path.to_path_buf(),
        })
    }

    fn next_index(&self) -> u64 {
        self.buf_start + (self.buf.len() / self.n) as u64
    }

    /// Appends the currents (row-major, rows × n_samples) of rows `start..`; `start` must be the
    /// next index expected.
    pub(crate) fn push(&mut self, start: u64, signals: &[f64]) -> Result<(), DatasetError> {
        let rows = (signals.len() / self.n) as u64;
        if start != self.next_index()
            || !signals.len().is_multiple_of(self.n)
            || start + rows > self.meta.index_end
        {
            return Err(DatasetError::Merge {
                message: format!(
                    "rows {start}..{} out of order: expected index {} (file range {}..{})",
                    start + rows,
                    self.next_index(),
                    self.meta.index_start,
                    self.meta.index_end
                ),
            });
        }
        self.buf.extend_from_slice(signals);
        loop {
            let c = self.meta.chunk_rows;
            let boundary = ((self.buf_start / c + 1) * c).min(self.meta.index_end);
            if self.next_index() < boundary {
                return Ok(());
            }
            let rows = (boundary - self.buf_start) as usize;
            let rest = self.buf.split_off(rows * self.n);
            let group = std::mem::replace(&mut self.buf, rest);
            self.write_group(self.buf_start, &group)?;
            self.buf_start = boundary;
            if boundary == self.meta.index_end {
                return Ok(());
            }
        }
    }

    fn write_group(&mut self, start: u64, signals: &[f64]) -> Result<(), DatasetError> {
        let rows = signals.len() / self.n;
        let mut k: Vec<Vec<f64>> = (0..N_FAULTS).map(|_| Vec::with_capacity(rows)).collect();
        let mut parts = Vec::with_capacity(rows);
        let mut values = [0.0; N_FAULTS];
        for index in start..start + rows as u64 {
            let part = self.sampler.point_into(index, &mut values)?;
            parts.push(part.as_str());
            for (col, v) in k.iter_mut().zip(values) {
                col.push(v);
            }
        }
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(FIXED_COLUMNS + self.n);
        columns.push(Arc::new(UInt64Array::from_iter_values(
            start..start + rows as u64,
        )));
        columns.push(Arc::new(StringArray::from(parts)));
        columns.extend(
            k.into_iter()
                .map(|col| Arc::new(Float64Array::from(col)) as ArrayRef),
        );
        for c in 0..self.n {
            let col: Float64Array = signals.iter().skip(c).step_by(self.n).copied().collect();
            columns.push(Arc::new(col));
        }
        let err = |e: String| DatasetError::Parquet {
            path: self.tmp.display().to_string(),
            message: e,
        };
        let batch =
            RecordBatch::try_new(self.schema.clone(), columns).map_err(|e| err(e.to_string()))?;
        self.writer.write(&batch).map_err(|e| err(e.to_string()))?;
        self.writer.flush().map_err(|e| err(e.to_string()))
    }

    /// Writes the footer, syncs, renames into place and writes the manifest beside it.
    pub(crate) fn finish(self) -> Result<Digested, DatasetError> {
        if self.next_index() != self.meta.index_end || !self.buf.is_empty() {
            return Err(DatasetError::Merge {
                message: format!(
                    "{}: rows end at {} but the file must end at {}",
                    self.path.display(),
                    self.next_index(),
                    self.meta.index_end
                ),
            });
        }
        let tmp = self.tmp.clone();
        let hashing = self
            .writer
            .into_inner()
            .map_err(|e| DatasetError::Parquet {
                path: tmp.display().to_string(),
                message: e.to_string(),
            })?;
        let HashingFile {
            file,
            hasher,
            bytes,
        } = hashing;
        let file = file
            .into_inner()
            .map_err(|e| DatasetError::io(&tmp, e.into_error()))?;
        file.sync_all().map_err(|e| DatasetError::io(&tmp, e))?;
        drop(file);
        let digest = Digested {
            bytes,
            sha256: hex(&hasher.finalize()),
        };
        ema_nn::durable::rename_durably(&tmp, &self.path)
            .map_err(|e| DatasetError::io(&self.path, e))?;
        let manifest = Manifest::new(&self.path, &self.meta, &digest);
        super::generate::write_atomic(
            &super::manifest_path(&self.path),
            manifest.to_json().as_bytes(),
        )?;
        Ok(digest)
    }
}

/// Lower-case hex of a digest.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn parquet_err(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Parquet {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// One decoded row group: its first index, parts, k (rows × 8) and currents (rows × n).
pub(crate) struct Batch {
    pub(crate) start: u64,
    pub(crate) index: Vec<u64>,
    pub(crate) parts: Vec<Option<PartKind>>,
    pub(crate) k: Vec<f64>,
    pub(crate) signals: Vec<f64>,
}

/// Opens `path`, checks the schema and metadata, and calls `f` with each row group in order.
pub(crate) fn for_each_batch(
    path: &Path,
    mut f: impl FnMut(&Metadata, Batch) -> Result<(), DatasetError>,
) -> Result<Metadata, DatasetError> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let builder = decoding(|| ParquetRecordBatchReaderBuilder::try_new(file))
        .map_err(|e| parquet_err(path, e))?
        .map_err(|e| parquet_err(path, e))?;
    let meta = file_metadata(
        path,
        builder.metadata().file_metadata().key_value_metadata(),
    )?;
    let expected = schema(&meta.channels, &meta.sample_times, meta.sampling);
    let found = builder.schema();
    let names = |s: &Schema| {
        s.fields()
            .iter()
            .map(|f| format!("{}:{}", f.name(), f.data_type()))
            .collect::<Vec<_>>()
    };
    if names(&expected) != names(found) {
        let (e, g) = (names(&expected), names(found));
        let first = e
            .iter()
            .zip(&g)
            .position(|(a, b)| a != b)
            .unwrap_or(e.len().min(g.len()));
        return Err(DatasetError::Schema {
            path: path.display().to_string(),
            message: format!(
                "{} columns, expected {}; first difference at column {first}: found {:?}, expected {:?}",
                g.len(),
                e.len(),
                g.get(first),
                e.get(first)
            ),
        });
    }
    let rows_in_file = builder.metadata().file_metadata().num_rows() as u64;
    if rows_in_file != meta.rows() {
        return Err(DatasetError::Metadata {
            path: path.display().to_string(),
            key: super::keys::INDEX_END.into(),
            message: format!(
                "the file holds {rows_in_file} rows but the metadata says {}",
                meta.rows()
            ),
        });
    }
    let mut reader = decoding(|| builder.with_batch_size(meta.chunk_rows as usize).build())
        .map_err(|e| parquet_err(path, e))?
        .map_err(|e| parquet_err(path, e))?;
    let n = meta.signal_width();
    let mut next = meta.index_start;
    while let Some(batch) = decoding(|| reader.next()).map_err(|e| parquet_err(path, e))? {
        let batch = batch.map_err(|e| parquet_err(path, e))?;
        if let Some(c) = batch.columns().iter().position(|c| c.null_count() > 0) {
            return Err(DatasetError::Schema {
                path: path.display().to_string(),
                message: format!("column {} holds nulls", expected.field(c).name()),
            });
        }
        let rows = batch.num_rows();
        let index = batch
            .column(0)
            .as_primitive::<UInt64Type>()
            .values()
            .to_vec();
        let parts = batch
            .column(1)
            .as_string::<i32>()
            .iter()
            .map(|s| s.and_then(PartKind::from_name))
            .collect();
        let mut k = vec![0.0; rows * N_FAULTS];
        for (j, col) in batch.columns()[2..FIXED_COLUMNS].iter().enumerate() {
            for (r, &v) in col
                .as_primitive::<Float64Type>()
                .values()
                .iter()
                .enumerate()
            {
                k[r * N_FAULTS + j] = v;
            }
        }
        let mut signals = vec![0.0; rows * n];
        for (c, col) in batch.columns()[FIXED_COLUMNS..].iter().enumerate() {
            for (r, &v) in col
                .as_primitive::<Float64Type>()
                .values()
                .iter()
                .enumerate()
            {
                signals[r * n + c] = v;
            }
        }
        let start = next;
        next += rows as u64;
        f(
            &meta,
            Batch {
                start,
                index,
                parts,
                k,
                signals,
            },
        )?;
    }
    Ok(meta)
}

fn file_metadata(path: &Path, kv: Option<&Vec<KeyValue>>) -> Result<Metadata, DatasetError> {
    let map: BTreeMap<String, String> = kv
        .into_iter()
        .flatten()
        .filter(|kv| kv.key.starts_with("emaprog."))
        .filter_map(|kv| kv.value.clone().map(|v| (kv.key.clone(), v)))
        .collect();
    Metadata::from_map(&map, &path.display().to_string())
}

/// A database in memory, as the trainer uses it.
#[derive(Debug, Clone)]
pub struct Dataset {
    meta: Metadata,
    index: Vec<u64>,
    parts: Vec<PartKind>,
    k: Vec<f64>,
    signals: Vec<f64>,
}

impl Dataset {
    /// Reads a whole database file (schema and metadata checked; use [`super::verify`] for the
    /// checksum and content checks).
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        let mut index = Vec::new();
        let mut parts = Vec::new();
        let mut k = Vec::new();
        let mut signals = Vec::new();
        let meta = for_each_batch(path, |meta, batch| {
            if index.is_empty() {
                let rows = meta.rows() as usize;
                index.reserve_exact(rows);
                parts.reserve_exact(rows);
                k.reserve_exact(rows * N_FAULTS);
                signals.reserve_exact(rows * meta.signal_width());
            }
            for (r, part) in batch.parts.iter().enumerate() {
                let Some(part) = part else {
                    return Err(DatasetError::Row {
                        path: path.display().to_string(),
                        index: batch.index[r],
                        message: "`part` is not one of grid, lhs, sobol, random".into(),
                    });
                };
                parts.push(*part);
            }
            index.extend_from_slice(&batch.index);
            k.extend_from_slice(&batch.k);
            signals.extend_from_slice(&batch.signals);
            Ok(())
        })?;
        Ok(Self {
            meta,
            index,
            parts,
            k,
            signals,
        })
    }

    /// The file's metadata (model version, parameter hash, command, sampling, design, seed,
    /// code version, shard).
    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// Number of rows (simulations).
    pub fn rows(&self) -> usize {
        self.index.len()
    }

    /// Samples per channel and row (100 for the default parameters).
    pub fn n_samples(&self) -> usize {
        self.meta.n_samples()
    }

    /// The channels, in column order.
    pub fn channels(&self) -> &[Channel] {
        &self.meta.channels
    }

    /// Signal values per row: every channel's samples (the trainer's input size).
    pub fn signal_width(&self) -> usize {
        self.meta.signal_width()
    }

    /// Sample times of each channel's columns, s.
    pub fn sample_times(&self) -> &[f64] {
        &self.meta.sample_times
    }

    /// Design index of each row.
    pub fn index(&self) -> &[u64] {
        &self.index
    }

    /// Design part of each row.
    pub fn parts(&self) -> &[PartKind] {
        &self.parts
    }

    /// The chosen faults (0-based, k1 = 0), the columns of [`Self::k_chosen`].
    pub fn chosen_faults(&self) -> &[usize] {
        self.meta.design.faults()
    }

    /// All eight fault levels, row-major (rows × 8).
    pub fn k_all(&self) -> &[f64] {
        &self.k
    }

    /// The chosen faults' levels, row-major (rows × chosen), the trainer's targets.
    pub fn k_chosen(&self) -> Vec<f64> {
        let faults = self.chosen_faults();
        self.k
            .chunks_exact(N_FAULTS)
            .flat_map(|row| faults.iter().map(move |&f| row[f]))
            .collect()
    }

    /// The signals, row-major (rows × signal width; each row channel after channel): the
    /// trainer's inputs.
    pub fn signals(&self) -> &[f64] {
        &self.signals
    }

    /// Row `r`'s signals.
    pub fn signal(&self, r: usize) -> &[f64] {
        let n = self.signal_width();
        &self.signals[r * n..(r + 1) * n]
    }
}

/// What `emaprog dataset info` prints.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetInfo {
    /// The file.
    pub path: String,
    /// Bytes on disk.
    pub bytes: u64,
    /// Rows per the Parquet footer.
    pub rows: u64,
    /// Row groups.
    pub row_groups: usize,
    /// Samples per channel.
    pub n_samples: usize,
    /// The channels, in column order.
    pub channels: Vec<String>,
    /// The `emaprog.*` metadata, by key.
    pub metadata: BTreeMap<String, String>,
    /// Points per design part, in order: (kind, count).
    pub parts: Vec<(String, u64)>,
    /// The chosen faults, by name.
    pub faults: Vec<String>,
    /// Whether `PATH.manifest.json` exists.
    pub has_manifest: bool,
}

/// Reads a file's footer: rows, row groups and metadata (fast; no data pages are read).
pub fn read_info(path: &Path) -> Result<DatasetInfo, DatasetError> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let bytes = file
        .metadata()
        .map_err(|e| DatasetError::io(path, e))?
        .len();
    let builder = decoding(|| ParquetRecordBatchReaderBuilder::try_new(file))
        .map_err(|e| parquet_err(path, e))?
        .map_err(|e| parquet_err(path, e))?;
    let pq = builder.metadata();
    let meta = file_metadata(path, pq.file_metadata().key_value_metadata())?;
    Ok(DatasetInfo {
        path: path.display().to_string(),
        bytes,
        rows: pq.file_metadata().num_rows() as u64,
        row_groups: pq.num_row_groups(),
        n_samples: meta.n_samples(),
        channels: meta.channels.iter().map(|c| c.name().to_string()).collect(),
        parts: meta
            .design
            .parts()
            .iter()
            .map(|p| (p.kind().as_str().to_string(), p.count()))
            .collect(),
        faults: meta
            .design
            .faults()
            .iter()
            .map(|&f| K_NAMES[f].to_string())
            .collect(),
        metadata: meta.to_map(),
        has_manifest: super::manifest_path(path).exists(),
    })
}
