//! `emaprog reproduce`: database → training of every hidden size → evaluation → report, as one
//! repeatable study. Everything it makes is named by a hash of what it depends on, so a second run
//! with the same configuration reuses the databases and models instead of recomputing them.
//!
//! Its parts: `config` (the TOML schema, its validation and the plan of databases and networks),
//! `cache` (the names that make a rerun reuse), `run` (the steps) and `prose` (the report's
//! words).

mod cache;
mod config;
mod prose;
mod run;

pub use config::{
    AllSignals, BOUND_NOISE_PERCENT, BOUND_POINTS, COMPLETE_CONFIG, Case, CurvatureSamples,
    DEFAULT_CONFIG, DatabasePlan, EvaluationSection, ExtraSection, MIN_PROGNOSIS_CYCLES,
    NetworkPlan, PrognosisSection, ReproduceConfig, SIGNALS_COMPLETE_CONFIG, SIGNALS_CONFIG,
    TrainingSection,
};
pub use prose::trainer_words;

use crate::calibration::{CalibrationError, IntervalCheck};
use crate::dataset::{DatasetError, Progress};
use crate::doe::DesignError;
use crate::evaluate::{EstimateError, Evaluation};
use crate::folder_lock::{FolderLock, LockError};
use crate::identifiability::{Identifiability, IdentifiabilityError};
use crate::network::{NetError, current_only};
use crate::prognosis::growth::{CurvaturePrior, RelativeSpread};
use crate::prognosis::{LambdaMetrics, PrognosisError};
use crate::report::ReportError;
use crate::scenario::ScenarioError;
use crate::training::TrainError;
use ema_nn::{EpochRecord, HistorySummary};
use ema_sim::{Channel, Params, Sampling};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Runs the study into `out` and writes `report.md`, `report.html`, `results.json`, `run.json`,
/// the tables, figures, models, logs and `config.toml`.
pub fn reproduce(
    config: &ReproduceConfig,
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<StudyResults, ReproduceError> {
    let clock = Instant::now();
    // Held for the whole study: a second study on `out` is refused meanwhile.
    let _lock = FolderLock::acquire(out)?;
    let config_text = run::write_config(config, out)?;
    let design = config.design()?;
    let plans = config.networks();
    let (databases, trained) = run::networks(config, &design, &plans, out, reporter)?;
    let mut evaluator = run::Evaluator::new(config, &design);
    let mut networks = BTreeMap::new();
    for net in &trained {
        let record = evaluator.network(net, out, reporter)?;
        networks.insert(net.label().to_string(), record);
    }
    let prognosis = run::prognosis(config, &trained, out, &mut evaluator.sections, reporter)?;
    let results = StudyResults {
        config: config.clone(),
        provenance: run::provenance(),
        databases,
        networks,
        identifiability: evaluator.bounds,
        prognosis,
        seconds: clock.elapsed().as_secs_f64(),
    };
    run::write_results(&results, evaluator.sections, &config_text, out)?;
    Ok(results)
}

/// Why a study could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReproduceError {
    /// The configuration is malformed.
    #[error("configuration {origin}: {message}")]
    Config {
        /// Where it came from.
        origin: String,
        /// What is wrong.
        message: String,
    },
    /// The design is malformed.
    #[error(transparent)]
    Design(#[from] DesignError),
    /// Database generation or reading failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Training failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A model could not be used.
    #[error(transparent)]
    Net(#[from] NetError),
    /// The report could not be written.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// The identifiability analysis refused its settings.
    #[error(transparent)]
    Identifiability(#[from] IdentifiabilityError),
    /// A network gave no estimate on a test signal.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// A network's intervals could not be calibrated.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The prognosis scenarios could not be simulated or written.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The prognosis of the scenarios failed.
    #[error(transparent)]
    Prognosis(#[from] PrognosisError),
    /// The output folder could not be made, or another study is writing into it.
    #[error(transparent)]
    Folder(#[from] LockError),
    /// The run was interrupted before a database was complete.
    #[error("database generation was interrupted; run the same command again to continue")]
    Interrupted,
}

/// Hooks for progress on the terminal (the library prints nothing itself).
pub trait Reporter: Send {
    /// A new stage begins.
    fn stage(&mut self, message: &str);
    /// A database is being generated; the returned guard stops the display when dropped.
    fn generating(&mut self, progress: Arc<Progress>) -> Box<dyn FnOnce()>;
    /// One training epoch finished.
    fn epoch(&mut self, label: &str, record: &EpochRecord, max_epochs: usize);
}

/// A reporter that shows nothing (tests, `--quiet`).
pub struct Silent;

impl Reporter for Silent {
    fn stage(&mut self, _: &str) {}
    fn generating(&mut self, _: Arc<Progress>) -> Box<dyn FnOnce()> {
        Box::new(|| {})
    }
    fn epoch(&mut self, _: &str, _: &EpochRecord, _: usize) {}
}

/// A database of the study.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DatabaseRecord {
    /// The file.
    pub path: String,
    /// Rows.
    pub rows: u64,
    /// SHA-256.
    pub sha256: String,
    /// Seconds it took to generate (when it was generated; kept across reuse). `None` (null in
    /// `results.json`): lost, the run that finished it was killed before it wrote them down.
    pub generation_seconds: Option<f64>,
    /// Whether this run reused it.
    pub reused: bool,
}

/// A network of the study: its training and its evaluation.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NetworkRecord {
    /// Hidden neurons.
    pub hidden: usize,
    /// Sampling of its signals.
    pub sampling: Sampling,
    /// The channels of its signals, concatenated in this order.
    #[serde(default = "current_only")]
    pub channels: Vec<Channel>,
    /// The sample (or window) period of its signals, s.
    #[serde(default = "default_dt_sample")]
    pub dt_sample: f64,
    /// Inputs of the network (channels × samples).
    #[serde(default)]
    pub inputs: usize,
    /// Its signal: a key of [`StudyResults::identifiability`], shared by the networks tested on
    /// the same signals.
    #[serde(default)]
    pub signal: String,
    /// Its training database: a key of [`StudyResults::databases`].
    pub database: String,
    /// The model folder.
    pub model_dir: String,
    /// The trainer, in words (method, JᵀJ precision, curvature subset, penalty).
    #[serde(default)]
    pub trainer: String,
    /// How training went.
    pub training: HistorySummary,
    /// Whether this run reused the model.
    pub reused: bool,
    /// Its calibrated intervals checked on the held-out signals (none with
    /// `calibration_signals = 0`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intervals: Option<IntervalCheck>,
    /// The evaluation (the object `emaprog evaluate --json` prints).
    #[serde(flatten)]
    pub evaluation: Evaluation,
}

impl NetworkRecord {
    /// The k with the largest max |error| over the test signals, and that error.
    pub fn worst_k(&self) -> Option<(&str, f64)> {
        self.evaluation
            .per_k
            .iter()
            .max_by(|a, b| a.1.max_abs.total_cmp(&b.1.max_abs))
            .map(|(k, s)| (k.as_str(), s.max_abs))
    }
}

/// One growth law's scenarios of the `[prognosis]` section, scored as `emaprog prognose
/// --evaluate` scores them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PrognosisRecord {
    /// The network's label.
    pub network: String,
    /// The scenario file (Parquet, `emaprog scenario generate`'s format).
    pub scenario_file: String,
    /// Scenarios in it.
    pub scenarios: usize,
    /// Scenarios scored (a fault crossed the threshold after the first prediction).
    pub scored: usize,
    /// α-λ accuracy, relative accuracy and RUL interval coverage at each λ.
    pub per_lambda: Vec<LambdaMetrics>,
    /// Median prognostic horizon, fraction of the end of life.
    pub median_horizon_fraction: f64,
    /// The network's calibrated RMS error at 0 % noise per k, which widens the RUL intervals
    /// (`None`: no calibration).
    pub systematic_std: Option<Vec<f64>>,
    /// The stretch of the RUL intervals about their median, learnt on the calibration scenarios
    /// (`scenarios/LAW-calibration.parquet`).
    #[serde(default = "unit_scale")]
    pub interval_scale: f64,
    /// The spread added in quadrature to each side of the intervals before the stretch, chosen
    /// on the calibration scenarios.
    #[serde(default)]
    pub relative_spread: RelativeSpread,
    /// The tracks' curvature prior, chosen on the calibration scenarios.
    #[serde(default)]
    pub curvature_prior: CurvaturePrior,
    /// Whether the scored scenario file was an earlier run's of the same spec, read instead of
    /// simulated again.
    #[serde(default)]
    pub scenarios_reused: bool,
}

fn unit_scale() -> f64 {
    1.0
}

/// The period of a record written before networks recorded theirs: the model's default.
fn default_dt_sample() -> f64 {
    Params::default().dt_sample
}

/// What a study produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudyResults {
    /// The configuration used.
    pub config: ReproduceConfig,
    /// Program and model versions, machine.
    pub provenance: BTreeMap<String, String>,
    /// Databases by [`DatabasePlan::key`].
    pub databases: BTreeMap<String, DatabaseRecord>,
    /// Networks by label (`"40"`, `"80-window"`, ...).
    pub networks: BTreeMap<String, NetworkRecord>,
    /// The Cramér–Rao bound of each k by signal ([`DatabasePlan::signal_key`]), at [`BOUND_NOISE_PERCENT`] (it scales with
    /// the noise), over `[evaluation] bound_points` points of the test box.
    #[serde(default)]
    pub identifiability: BTreeMap<String, Identifiability>,
    /// The `[prognosis]` section's scores by growth law (empty without it).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub prognosis: BTreeMap<String, PrognosisRecord>,
    /// Wall time of this run, s.
    pub seconds: f64,
}
