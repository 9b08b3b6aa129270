//! Degradation scenarios: actuators whose faults grow flight cycle after flight cycle along a known
//! law, one simulated signal per cycle, so prognosis algorithms can be tested on known truth.
//!
//! # Draws (seeded; stream = scenario number)
//! For every scenario and every listed fault: a starting level `k0 ~ U(0.25, 0.35)`, the cycle at
//! which the fault reaches 0.7 (the paper's "act" zone) `T ~ U(0.5, 1.0) × cycles`, and for the
//! power law an exponent `p ~ U(1.5, 2.5)`. The level at cycle c (clamped to 1) is
//! - linear: `k0 + (0.7 − k0) · c/T`,
//! - exponential: `k0 · (0.7/k0)^(c/T)`,
//! - power: `k0 + (0.7 − k0) · (c/T)^p`.
//!
//! Faults not listed stay at their nominal levels. Measurement noise is Gaussian with standard
//! deviation `noise_percent` % of each channel's RMS over the signal, seeded per row.
//!
//! # File (format `emaprog-scenarios-1`)
//! Parquet, long format, one row per (scenario, cycle) in that order: `scenario` (uint64),
//! `cycle` (uint64, from 0), the true `k1`..`k8`, then the signal columns named as in a database
//! ([`crate::dataset::signal_column_names`]). Key-value metadata: `emaprog.format`,
//! `emaprog.scenario_spec` (this module's [`ScenarioSpec`] as JSON), `emaprog.model_version`,
//! `emaprog.params_hash`, `emaprog.code_version`.

use crate::dataset::signal_column_names;
use crate::parquet_guard::decoding;
use crate::provenance::CODE_VERSION;
use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, UInt64Type};
use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use ema_sim::{
    Channel, Command, FaultVector, K_NAMES, K_NOMINAL, MODEL_VERSION, N_FAULTS, Params, Sampling,
    SimError, Simulator, add_measurement_noise, rms,
};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// The file format this module writes and reads.
pub const FORMAT: &str = "emaprog-scenarios-1";

/// The level every fault's law passes at its drawn crossing cycle.
pub const CROSSING_LEVEL: f64 = 0.7;
/// Range of the starting levels.
pub const START_RANGE: (f64, f64) = (0.25, 0.35);
/// Range of the crossing cycle, as a fraction of the scenario's cycles.
pub const CROSSING_FRACTION: (f64, f64) = (0.5, 1.0);
/// Range of the power law's exponent.
pub const POWER_EXPONENT: (f64, f64) = (1.5, 2.5);

/// Most rows a scenario file may hold (scenarios × cycles): generation and reading hold every
/// signal in memory (800 MB at this limit for 100-sample signals).
pub const MAX_ROWS: usize = 1_000_000;

/// How a fault grows from cycle to cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GrowthLaw {
    /// A constant rate.
    Linear,
    /// A rate proportional to the level.
    Exponential,
    /// A rate growing as a power of the cycle.
    Power,
}

impl GrowthLaw {
    /// Every law, in documentation order.
    pub const ALL: [GrowthLaw; 3] = [GrowthLaw::Linear, GrowthLaw::Exponential, GrowthLaw::Power];

    /// The law's name (as the CLI and the file spell it).
    pub fn as_str(self) -> &'static str {
        match self {
            GrowthLaw::Linear => "linear",
            GrowthLaw::Exponential => "exponential",
            GrowthLaw::Power => "power",
        }
    }
}

impl fmt::Display for GrowthLaw {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for GrowthLaw {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        GrowthLaw::ALL
            .into_iter()
            .find(|l| l.as_str() == s)
            .ok_or_else(|| {
                format!("unknown growth law {s:?}: allowed are linear, exponential, power")
            })
    }
}

/// Why scenarios cannot be generated, written or read.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// A setting out of range.
    #[error("{field} = {value}: {allowed}")]
    Field {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// The simulator refused its settings.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a scenario file this program can read.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

/// Everything that determines a scenario file, bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioSpec {
    /// The growing faults (0-based: k1 = 0).
    pub faults: Vec<usize>,
    /// Number of scenarios (actuators).
    pub scenarios: usize,
    /// Flight cycles per scenario.
    pub cycles: usize,
    /// The growth law of every fault.
    pub law: GrowthLaw,
    /// Seed of the draws and the noise.
    pub seed: u64,
    /// Measurement noise, % of each channel's RMS (0 for none).
    pub noise_percent: f64,
    /// The position command of every flight's test.
    pub command: Command,
    /// How each signal is sampled.
    pub sampling: Sampling,
    /// The recorded channels, in column order.
    pub channels: Vec<Channel>,
    /// The monitoring model's parameters.
    pub params: Params,
}

/// One fault's drawn growth in one scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FaultGrowth {
    /// The fault (0-based).
    pub fault: usize,
    /// Level at cycle 0.
    pub start: f64,
    /// Cycle (real-valued) at which the level reaches [`CROSSING_LEVEL`].
    pub crossing_cycle: f64,
    /// The power law's exponent (1 for the other laws).
    pub exponent: f64,
}

impl FaultGrowth {
    /// The level at `cycle` under `law`, at most 1.
    pub fn level(&self, law: GrowthLaw, cycle: f64) -> f64 {
        let x = cycle / self.crossing_cycle;
        let rise = CROSSING_LEVEL - self.start;
        let level = match law {
            GrowthLaw::Linear => self.start + rise * x,
            GrowthLaw::Exponential => self.start * (CROSSING_LEVEL / self.start).powf(x),
            GrowthLaw::Power => self.start + rise * x.powf(self.exponent),
        };
        level.min(1.0)
    }
}

/// Generated scenarios: the rows of a scenario file.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenarios {
    /// What produced them.
    pub spec: ScenarioSpec,
    /// The program that wrote them.
    pub code_version: String,
    /// Sample times of each channel's columns, s.
    pub sample_times: Vec<f64>,
    /// The true fault levels, one row per (scenario, cycle).
    pub k: Vec<[f64; N_FAULTS]>,
    /// The signals, row after row, each `channels × samples` values.
    pub signals: Vec<f64>,
}

impl ScenarioSpec {
    /// Checks the settings a user gives.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let field = |field, value: String, allowed: &str| {
            Err(ScenarioError::Field {
                field,
                value,
                allowed: allowed.to_string(),
            })
        };
        let distinct = self
            .faults
            .iter()
            .enumerate()
            .all(|(i, f)| *f < N_FAULTS && !self.faults[..i].contains(f));
        if self.faults.is_empty() || !distinct {
            return field(
                "faults",
                format!("{:?}", self.faults),
                "distinct faults from k1..k8, at least one",
            );
        }
        if self.scenarios == 0 {
            return field("scenarios", "0".into(), "at least 1");
        }
        if self.cycles < 2 {
            return field("cycles", self.cycles.to_string(), "at least 2");
        }
        if self.scenarios.saturating_mul(self.cycles) > MAX_ROWS {
            return field(
                "scenarios × cycles",
                format!("{} × {}", self.scenarios, self.cycles),
                &format!("at most {MAX_ROWS} rows"),
            );
        }
        if !(self.noise_percent.is_finite() && (0.0..=100.0).contains(&self.noise_percent)) {
            return field(
                "noise_percent",
                self.noise_percent.to_string(),
                "a percentage in [0, 100]",
            );
        }
        if self.channels.is_empty()
            || (1..self.channels.len()).any(|i| self.channels[..i].contains(&self.channels[i]))
        {
            return field(
                "channels",
                Channel::join(&self.channels),
                "distinct channels, at least one",
            );
        }
        Ok(())
    }

    /// The simulator of every flight's test.
    pub fn simulator(&self) -> Result<Simulator, ScenarioError> {
        Ok(Simulator::new(
            self.params.clone(),
            self.command.clone(),
            self.sampling,
        )?)
    }

    /// The drawn growth of every listed fault in `scenario` (a pure function of seed and number).
    pub fn growth(&self, scenario: usize) -> Vec<FaultGrowth> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(scenario as u64);
        let mut uniform = |(lo, hi): (f64, f64)| lo + (hi - lo) * rng.random::<f64>();
        self.faults
            .iter()
            .map(|&fault| {
                let start = uniform(START_RANGE);
                let crossing_cycle = uniform(CROSSING_FRACTION) * self.cycles as f64;
                let exponent = uniform(POWER_EXPONENT);
                FaultGrowth {
                    fault,
                    start,
                    crossing_cycle,
                    exponent: if self.law == GrowthLaw::Power {
                        exponent
                    } else {
                        1.0
                    },
                }
            })
            .collect()
    }

    /// The true fault levels of every row, (scenario, cycle) in order.
    pub fn true_levels(&self) -> Vec<[f64; N_FAULTS]> {
        (0..self.scenarios)
            .flat_map(|s| {
                let growth = self.growth(s);
                (0..self.cycles).map(move |c| {
                    let mut k = K_NOMINAL;
                    for g in &growth {
                        k[g.fault] = g.level(self.law, c as f64);
                    }
                    k
                })
            })
            .collect()
    }

    /// Simulates every row in parallel (the same bytes whatever the thread count); `done`
    /// counts finished rows for a progress bar.
    pub fn generate(&self, done: &AtomicU64) -> Result<Scenarios, ScenarioError> {
        self.validate()?;
        let sim = self.simulator()?;
        let k = self.true_levels();
        let samples = sim.n_samples();
        let width = samples * self.channels.len();
        let mut signals = vec![0.0; k.len() * width];
        let noise_seed = self.seed ^ 0x6e6f_6973_6520_7363;
        signals
            .par_chunks_mut(width)
            .zip(&k)
            .enumerate()
            .try_for_each(|(row, (out, levels))| {
                let faults = FaultVector::new(*levels).map_err(|e| ScenarioError::Field {
                    field: "k",
                    value: format!("{levels:?}"),
                    allowed: e.to_string(),
                })?;
                sim.run_channels_into(&faults, &self.channels, out);
                for (c, channel) in out.chunks_mut(samples).enumerate() {
                    let std = self.noise_percent / 100.0 * rms(channel);
                    let stream = (row * self.channels.len() + c) as u64;
                    add_measurement_noise(channel, std, noise_seed, stream);
                }
                done.fetch_add(1, Ordering::Relaxed);
                Ok::<(), ScenarioError>(())
            })?;
        Ok(Scenarios {
            spec: self.clone(),
            code_version: CODE_VERSION.to_string(),
            sample_times: sim.sample_times(),
            k,
            signals,
        })
    }
}

mod keys {
    pub const FORMAT: &str = "emaprog.format";
    pub const SPEC: &str = "emaprog.scenario_spec";
    pub const MODEL_VERSION: &str = "emaprog.model_version";
    pub const PARAMS_HASH: &str = "emaprog.params_hash";
    pub const CODE_VERSION: &str = "emaprog.code_version";
}

fn schema(spec: &ScenarioSpec, sample_times: &[f64]) -> SchemaRef {
    let mut fields = vec![
        Field::new("scenario", DataType::UInt64, false),
        Field::new("cycle", DataType::UInt64, false),
    ];
    fields.extend(
        K_NAMES
            .iter()
            .map(|k| Field::new(*k, DataType::Float64, false)),
    );
    fields.extend(
        signal_column_names(&spec.channels, sample_times, spec.sampling)
            .into_iter()
            .map(|name| Field::new(name, DataType::Float64, false)),
    );
    Arc::new(Schema::new(fields))
}

impl Scenarios {
    /// Values per signal: every channel's samples.
    pub fn signal_width(&self) -> usize {
        self.spec.channels.len()
            * self
                .spec
                .sampling
                .samples_per_channel(self.sample_times.len())
    }

    /// The signal of row `row`.
    pub fn signal(&self, row: usize) -> &[f64] {
        let w = self.signal_width();
        &self.signals[row * w..(row + 1) * w]
    }

    /// The rows of `scenario`: its cycles 0, 1, ….
    pub fn rows_of(&self, scenario: usize) -> std::ops::Range<usize> {
        scenario * self.spec.cycles..(scenario + 1) * self.spec.cycles
    }

    /// Writes the file durably (temp sibling, fsync, rename); the same scenarios give the same
    /// bytes.
    pub fn write(&self, path: &Path) -> Result<(), ScenarioError> {
        let bytes = self.to_parquet().map_err(|message| ScenarioError::Format {
            path: path.display().to_string(),
            message,
        })?;
        ema_nn::durable::write_atomic(path, &bytes).map_err(|source| ScenarioError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    fn to_parquet(&self) -> Result<Vec<u8>, String> {
        let schema = schema(&self.spec, &self.sample_times);
        let spec = serde_json::to_string(&self.spec).map_err(|e| e.to_string())?;
        let meta = [
            (keys::FORMAT, FORMAT.to_string()),
            (keys::SPEC, spec),
            (keys::MODEL_VERSION, MODEL_VERSION.to_string()),
            (keys::PARAMS_HASH, self.spec.params.hash()),
            (keys::CODE_VERSION, self.code_version.clone()),
        ];
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_max_row_group_row_count(Some(self.spec.cycles.max(1)))
            .set_created_by(format!("{CODE_VERSION} (parquet-rs)"))
            .set_key_value_metadata(Some(
                meta.into_iter()
                    .map(|(k, v)| parquet::file::metadata::KeyValue::new(k.to_string(), v))
                    .collect(),
            ))
            .build();
        let mut bytes = Vec::new();
        let mut writer = ArrowWriter::try_new(&mut bytes, schema.clone(), Some(props))
            .map_err(|e| e.to_string())?;
        for scenario in 0..self.spec.scenarios {
            let batch = self.batch(&schema, self.rows_of(scenario), scenario)?;
            writer.write(&batch).map_err(|e| e.to_string())?;
        }
        writer.close().map_err(|e| e.to_string())?;
        Ok(bytes)
    }

    fn batch(
        &self,
        schema: &SchemaRef,
        rows: std::ops::Range<usize>,
        scenario: usize,
    ) -> Result<RecordBatch, String> {
        let n = rows.len();
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![scenario as u64; n])),
            Arc::new(UInt64Array::from_iter_values(0..n as u64)),
        ];
        for f in 0..N_FAULTS {
            columns.push(Arc::new(Float64Array::from_iter_values(
                rows.clone().map(|r| self.k[r][f]),
            )));
        }
        for j in 0..self.signal_width() {
            columns.push(Arc::new(Float64Array::from_iter_values(
                rows.clone().map(|r| self.signal(r)[j]),
            )));
        }
        RecordBatch::try_new(schema.clone(), columns).map_err(|e| e.to_string())
    }

    /// Reads a scenario file, checking its format, its columns against its own spec and that
    /// every value is finite.
    pub fn read(path: &Path) -> Result<Self, ScenarioError> {
        let name = path.display().to_string();
        let format = |message: String| ScenarioError::Format {
            path: name.clone(),
            message,
        };
        let file = std::fs::File::open(path).map_err(|source| ScenarioError::Io {
            path: name.clone(),
            source,
        })?;
        decoding(|| read_table(file))
            .map_err(&format)?
            .map_err(&format)
    }
}

fn read_table(file: std::fs::File) -> Result<Scenarios, String> {
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| format!("not a Parquet file ({e})"))?;
    let kv: std::collections::BTreeMap<String, String> = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .filter_map(|p| Some((p.key.clone(), p.value.clone()?)))
                .collect()
        })
        .unwrap_or_default();
    let key = |k: &str| {
        kv.get(k)
            .ok_or_else(|| format!("no `{k}` key: not a scenario file (format {FORMAT})"))
    };
    if key(keys::FORMAT)? != FORMAT {
        return Err(format!(
            "format {:?}; this program reads {FORMAT}",
            key(keys::FORMAT)?
        ));
    }
    let spec: ScenarioSpec =
        serde_json::from_str(key(keys::SPEC)?).map_err(|e| format!("`{}`: {e}", keys::SPEC))?;
    spec.validate()
        .map_err(|e| format!("`{}`: {e}", keys::SPEC))?;
    let sim = spec
        .simulator()
        .map_err(|e| format!("`{}`: {e}", keys::SPEC))?;
    let sample_times = sim.sample_times();
    let expected = schema(&spec, &sample_times);
    let found = builder.schema();
    if found.fields() != expected.fields() {
        return Err(
            "its columns are not scenario, cycle, k1..k8 and the signal columns its spec implies"
                .into(),
        );
    }
    let rows = builder.metadata().file_metadata().num_rows();
    if rows != (spec.scenarios * spec.cycles) as i64 {
        return Err(format!(
            "{rows} rows; its spec says {} scenarios × {} cycles",
            spec.scenarios, spec.cycles
        ));
    }
    let width = spec.channels.len() * sample_times.len();
    let mut k = Vec::with_capacity(rows as usize);
    let mut signals = Vec::with_capacity(rows as usize * width);
    let reader = builder.build().map_err(|e| e.to_string())?;
    let mut row = 0usize;
    for batch in reader {
        let batch = batch.map_err(|e| e.to_string())?;
        let u64s = |c: usize| {
            batch
                .column(c)
                .as_primitive::<UInt64Type>()
                .values()
                .to_vec()
        };
        let (scenario, cycle) = (u64s(0), u64s(1));
        let f64s: Vec<&[f64]> = (2..batch.num_columns())
            .map(|c| {
                batch
                    .column(c)
                    .as_primitive::<Float64Type>()
                    .values()
                    .as_ref()
            })
            .collect();
        for r in 0..batch.num_rows() {
            let (s, c) = (row / spec.cycles, row % spec.cycles);
            if scenario[r] != s as u64 || cycle[r] != c as u64 {
                return Err(format!(
                    "row {row} is (scenario {}, cycle {}); expected ({s}, {c})",
                    scenario[r], cycle[r]
                ));
            }
            let values: Vec<f64> = f64s.iter().map(|col| col[r]).collect();
            if let Some(j) = values.iter().position(|v| !v.is_finite()) {
                return Err(format!(
                    "row {row}: column `{}` is not finite",
                    expected.field(j + 2).name()
                ));
            }
            let mut levels = [0.0; N_FAULTS];
            levels.copy_from_slice(&values[..N_FAULTS]);
            k.push(levels);
            signals.extend_from_slice(&values[N_FAULTS..]);
            row += 1;
        }
    }
    Ok(Scenarios {
        spec,
        code_version: key(keys::CODE_VERSION)?.clone(),
        sample_times,
        k,
        signals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(law: GrowthLaw) -> ScenarioSpec {
        ScenarioSpec {
            faults: vec![0, 1, 2],
            scenarios: 3,
            cycles: 40,
            law,
            seed: 7,
            noise_percent: 0.5,
            command: Command::step(),
            sampling: Sampling::Point,
            channels: vec![Channel::I],
            params: Params::default(),
        }
    }

    #[test]
    fn every_law_starts_at_its_draw_and_crosses_at_its_cycle() {
        for law in GrowthLaw::ALL {
            let s = spec(law);
            for g in s.growth(1) {
                assert!((START_RANGE.0..START_RANGE.1).contains(&g.start));
                assert!((g.level(law, 0.0) - g.start).abs() < 1e-12);
                assert!(
                    (g.level(law, g.crossing_cycle) - CROSSING_LEVEL).abs() < 1e-12,
                    "{law}"
                );
                let mid = g.level(law, 0.5 * g.crossing_cycle);
                assert!(
                    g.start < mid && mid < CROSSING_LEVEL,
                    "{law}: grows monotonically"
                );
            }
        }
    }

    #[test]
    fn scenarios_are_reproducible_and_round_trip_through_the_file() {
        let s = spec(GrowthLaw::Exponential);
        let done = AtomicU64::new(0);
        let a = s.generate(&done).unwrap();
        assert_eq!(done.load(Ordering::Relaxed), 120);
        let b = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| s.generate(&AtomicU64::new(0)).unwrap());
        assert_eq!(a, b, "the same whatever the thread count");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.parquet");
        a.write(&path).unwrap();
        let first = std::fs::read(&path).unwrap();
        assert_eq!(Scenarios::read(&path).unwrap(), a);
        b.write(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), first, "byte-identical files");
        // Unlisted faults stay nominal; listed ones follow their law.
        assert_eq!(a.k[5][5], K_NOMINAL[5]);
        assert_eq!(a.k[41][0], s.growth(1)[0].level(s.law, 1.0));
    }

    #[test]
    fn bad_settings_and_files_are_refused_by_name() {
        let mut s = spec(GrowthLaw::Linear);
        s.cycles = 1;
        assert!(s.validate().unwrap_err().to_string().contains("cycles = 1"));
        let mut s = spec(GrowthLaw::Linear);
        s.faults = vec![0, 0];
        assert!(s.validate().unwrap_err().to_string().contains("faults"));
        let mut s = spec(GrowthLaw::Linear);
        s.noise_percent = -1.0;
        assert!(
            s.validate()
                .unwrap_err()
                .to_string()
                .contains("noise_percent = -1")
        );
        assert!(
            "quadratic"
                .parse::<GrowthLaw>()
                .unwrap_err()
                .contains("linear, exponential, power")
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("junk.parquet");
        std::fs::write(&path, b"not parquet").unwrap();
        assert!(
            Scenarios::read(&path)
                .unwrap_err()
                .to_string()
                .contains("not a Parquet file")
        );
    }
}
