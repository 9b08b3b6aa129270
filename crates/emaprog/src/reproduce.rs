//! `emaprog reproduce`: database → training of every hidden size → evaluation → report, as one
//! repeatable study. Everything it makes is named by a hash of what it depends on, so a second run
//! with the same configuration reuses the databases and models instead of recomputing them.

use crate::dataset::{
    self, DatasetError, DatasetSpec, GenerateOptions, GenerateOutcome, Preset, Progress,
};
use crate::document::Document;
use crate::doe::{Design, DesignError, DesignFile};
use crate::evaluate::{
    EstimateError, Estimator, EvalConfig, Evaluation, TestSets, draw_sets, evaluate,
};
use crate::fault_box::FaultBox;
use crate::identifiability::{self, Identifiability, IdentifiabilityError};
use crate::network::{NetError, Network};
use crate::provenance::{CODE_VERSION, cpu_model};
use crate::report::{ReportError, num, write_atomic, write_evaluation};
use crate::training::{TrainError, train_on_dataset};
use ema_nn::{
    EpochRecord, HistorySummary, JtjForm, LmParams, LmSolve, Method, MethodKind, SolveKind,
    TrainConfig,
};
use ema_sim::{MODEL_VERSION, Params, Sampling};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// The embedded default configuration (the paper's simple case).
pub const DEFAULT_CONFIG: &str = include_str!("../configs/reproduce-simple.toml");
/// The embedded configuration of `--case complete` (the paper's Table 2).
pub const COMPLETE_CONFIG: &str = include_str!("../configs/reproduce-complete.toml");

/// Which study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Case {
    /// k1..k5, 6,125 simulations.
    Simple,
    /// k1..k8, 790,625 simulations.
    Complete,
    /// The design given in `[design]`.
    Custom,
}

/// `[training]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSection {
    /// The optimiser.
    pub method: MethodKind,
    /// Hidden sizes trained on the main sampling.
    pub hidden: Vec<usize>,
    /// Seed of the initialisation and split.
    pub seed: u64,
    /// Validation fraction.
    pub val_fraction: f64,
    /// Consecutive validation increases that stop training.
    pub max_fail: usize,
    /// Epochs at most.
    pub max_epochs: usize,
    /// LM only: L2 penalty λ on the weights (SSE + λ‖w‖²); 0, the default, is plain trainlm.
    #[serde(default)]
    pub weight_decay: f64,
    /// LM only: how JᵀJ is accumulated [default: structured, all f64].
    #[serde(default)]
    pub jtj: JtjForm,
    /// LM only: signals JᵀJ is built from each epoch [default: all, plain trainlm].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curvature_samples: Option<CurvatureSamples>,
    /// LM only: how each damped step is solved [default: cholesky, plain trainlm].
    #[serde(default, skip_serializing_if = "is_cholesky")]
    pub solve: SolveKind,
}

fn is_cholesky(solve: &SolveKind) -> bool {
    *solve == SolveKind::Cholesky
}

/// `curvature_samples`: a number of signals, or `"all"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CurvatureSamples {
    /// Every training signal (plain trainlm).
    All(AllSignals),
    /// A fresh random subset of this many signals each epoch.
    Count(usize),
}

/// The word `"all"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AllSignals {
    /// Every signal.
    All,
}

impl CurvatureSamples {
    /// As [`LmParams::curvature_samples`]: `None` for every signal.
    pub fn count(self) -> Option<usize> {
        match self {
            CurvatureSamples::All(_) => None,
            CurvatureSamples::Count(m) => Some(m),
        }
    }
}

/// `[window]` or `[topup]`: networks beside the paper's, each section with its own training
/// settings. `[window]` trains on 5 ms window means; `[topup]` on the main sampling of the design
/// topped up with `sobol` Sobol points, to show what more data buys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ExtraSection {
    /// Hidden sizes (empty: none).
    pub hidden: Vec<usize>,
    /// `[topup]` only: Owen-scrambled Sobol points appended to the design (at least 1).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub sobol: u64,
    /// LM only: the L2 penalty of these networks [default: training.weight_decay].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_decay: Option<f64>,
    /// Epochs at most for these networks [default: training.max_epochs].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_epochs: Option<usize>,
    /// LM only: how these networks accumulate JᵀJ [default: training.jtj].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jtj: Option<JtjForm>,
    /// LM only: signals their JᵀJ is built from [default: training.curvature_samples].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curvature_samples: Option<CurvatureSamples>,
    /// LM only: how their damped steps are solved [default: training.solve].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solve: Option<SolveKind>,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// `[evaluation]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSection {
    /// Test signals of the table.
    pub tests: usize,
    /// Held-out signals.
    pub heldout: usize,
    /// Seed of the test sets.
    pub seed: u64,
    /// Noise levels, % of the signal RMS.
    pub noise_percent: Vec<f64>,
    /// Latency repetitions per test signal.
    pub latency_repeats: usize,
    /// Random fault vectors of the Cramér–Rao analysis per sampling (0: no analysis).
    #[serde(default = "default_bound_points")]
    pub bound_points: usize,
}

fn default_bound_points() -> usize {
    BOUND_POINTS
}

/// A whole study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReproduceConfig {
    /// Which study.
    pub case: Case,
    /// The design, for `case = "custom"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design: Option<DesignFile>,
    /// Seed of the design.
    pub seed: u64,
    /// Sampling of the main networks.
    pub sampling: Sampling,
    /// Training.
    pub training: TrainingSection,
    /// Extra window-mean networks.
    #[serde(default)]
    pub window: ExtraSection,
    /// Extra networks on the topped-up design.
    #[serde(default)]
    pub topup: ExtraSection,
    /// Evaluation.
    pub evaluation: EvaluationSection,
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
    /// The run was interrupted before a database was complete.
    #[error("database generation was interrupted; run the same command again to continue")]
    Interrupted,
}

impl ReproduceConfig {
    /// Parses and checks a configuration.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ReproduceError> {
        let config: Self = toml::from_str(text).map_err(|e| ReproduceError::Config {
            origin: origin.into(),
            message: e.to_string(),
        })?;
        config.validate(origin)?;
        Ok(config)
    }

    /// The embedded default.
    pub fn embedded() -> Self {
        Self::from_toml(DEFAULT_CONFIG, "embedded default")
            .expect("the embedded configuration is valid")
    }

    /// The embedded configuration of the complete case.
    pub fn embedded_complete() -> Self {
        Self::from_toml(COMPLETE_CONFIG, "embedded complete case")
            .expect("the embedded configuration is valid")
    }

    fn validate(&self, origin: &str) -> Result<(), ReproduceError> {
        let bad = |message: String| {
            Err(ReproduceError::Config {
                origin: origin.into(),
                message,
            })
        };
        if self.case == Case::Custom && self.design.is_none() {
            return bad("case = \"custom\" needs a [design] table (the design-file schema)".into());
        }
        if self.case != Case::Custom && self.design.is_some() {
            return bad(format!(
                "[design] is only allowed with case = \"custom\" (case is {:?})",
                self.case
            ));
        }
        let t = &self.training;
        let extras = [("window", &self.window), ("topup", &self.topup)];
        let mut hidden = t
            .hidden
            .iter()
            .chain(extras.iter().flat_map(|(_, x)| &x.hidden));
        if hidden.clone().next().is_none() {
            return bad(
                "training.hidden (or window.hidden, topup.hidden) must name at least one hidden size"
                    .into(),
            );
        }
        if let Some(h) = hidden.find(|&&h| h == 0) {
            return bad(format!("hidden size {h} is not allowed: at least 1"));
        }
        if self.window.sobol != 0 {
            return bad("window.sobol: only [topup] tops the design up".into());
        }
        if !self.topup.hidden.is_empty() && self.topup.sobol == 0 {
            return bad("topup.sobol = 0: a topped-up design needs at least 1 Sobol point".into());
        }
        let decays = extras.map(|(name, x)| (name, x.weight_decay));
        for (name, decay) in [("training", Some(t.weight_decay))]
            .into_iter()
            .chain(decays)
        {
            let Some(decay) = decay else { continue };
            if !(decay.is_finite() && decay >= 0.0) {
                return bad(format!(
                    "{name}.weight_decay = {decay}: must be finite and >= 0"
                ));
            }
            if decay != 0.0 && t.method != MethodKind::Lm {
                return bad(format!(
                    "{name}.weight_decay = {decay} applies to method = \"lm\" only"
                ));
            }
        }
        let mut forms = extras.iter().filter_map(|(_, x)| x.jtj).chain([t.jtj]);
        if t.method != MethodKind::Lm && forms.any(|f| f != JtjForm::default()) {
            return bad(
                "jtj applies to method = \"lm\" only (leave it out or set \"structured\")".into(),
            );
        }
        let mut solves = extras.iter().filter_map(|(_, x)| x.solve).chain([t.solve]);
        if t.method != MethodKind::Lm && solves.any(|s| s != SolveKind::Cholesky) {
            return bad("solve applies to method = \"lm\" only (leave it out)".into());
        }
        let curvatures = [("training", t.curvature_samples)]
            .into_iter()
            .chain(extras.map(|(name, x)| (name, x.curvature_samples)));
        for (name, curvature) in curvatures {
            match curvature.map(CurvatureSamples::count) {
                Some(Some(0)) => {
                    return bad(format!(
                        "{name}.curvature_samples = 0: at least 1 signal, or \"all\""
                    ));
                }
                Some(Some(_)) if t.method != MethodKind::Lm => {
                    return bad(format!(
                        "{name}.curvature_samples applies to method = \"lm\" only"
                    ));
                }
                _ => {}
            }
        }
        if t.max_epochs == 0 || extras.iter().any(|(_, x)| x.max_epochs == Some(0)) {
            return bad(
                "training.max_epochs, window.max_epochs and topup.max_epochs must be at least 1"
                    .into(),
            );
        }
        if self.evaluation.tests == 0 {
            return bad("evaluation.tests must be at least 1".into());
        }
        if let Some(v) = self
            .evaluation
            .noise_percent
            .iter()
            .find(|v| !(v.is_finite() && **v >= 0.0))
        {
            return bad(format!(
                "evaluation.noise_percent {v}: levels must be finite and >= 0"
            ));
        }
        // Every run the study plans, checked as the trainer will check it, so that a bad
        // `val_fraction` or `max_fail` is refused now, not after the databases are built.
        for plan in self.networks() {
            if let Err(e) = self.train_config(&plan).validate() {
                return bad(format!("the network {} of [training]: {e}", plan.label));
            }
        }
        Ok(())
    }

    /// The design of the study.
    pub fn design(&self) -> Result<Design, ReproduceError> {
        Ok(match (&self.case, &self.design) {
            (Case::Simple, _) => DatasetSpec::preset(Preset::Simple).design,
            (Case::Complete, _) => DatasetSpec::preset(Preset::Complete).design,
            (Case::Custom, Some(file)) => file.design()?,
            (Case::Custom, None) => unreachable!("validated: custom has a design"),
        })
    }

    fn train_config(&self, plan: &NetworkPlan) -> TrainConfig {
        let t = &self.training;
        TrainConfig {
            hidden: plan.hidden,
            seed: t.seed,
            val_fraction: t.val_fraction,
            max_epochs: plan.max_epochs,
            max_fail: t.max_fail,
            method: match t.method {
                MethodKind::Lm => Method::Lm(LmParams {
                    weight_decay: plan.weight_decay,
                    jtj: plan.jtj,
                    curvature_samples: plan.curvature_samples,
                    solve: plan.solve.with_defaults(),
                    ..LmParams::default()
                }),
                other => other.with_defaults(),
            },
            ..TrainConfig::default()
        }
    }

    /// The networks of the study, in training order.
    pub fn networks(&self) -> Vec<NetworkPlan> {
        let main = ExtraSection {
            hidden: self.training.hidden.clone(),
            ..ExtraSection::default()
        };
        let topped_up = DatabasePlan {
            topup_sobol: self.topup.sobol,
            ..DatabasePlan::of(self.sampling)
        };
        let mut plans = self.plans(&main, "", DatabasePlan::of(self.sampling));
        plans.extend(self.plans(&self.window, "-window", DatabasePlan::of(Sampling::Window)));
        plans.extend(self.plans(&self.topup, "-topup", topped_up));
        plans
    }

    /// The networks of one section, its settings falling back on `[training]`'s.
    fn plans(
        &self,
        section: &ExtraSection,
        suffix: &str,
        database: DatabasePlan,
    ) -> Vec<NetworkPlan> {
        let t = &self.training;
        section
            .hidden
            .iter()
            .map(|&hidden| NetworkPlan {
                label: format!("{hidden}{suffix}"),
                hidden,
                database,
                weight_decay: section.weight_decay.unwrap_or(t.weight_decay),
                max_epochs: section.max_epochs.unwrap_or(t.max_epochs),
                jtj: section.jtj.unwrap_or(t.jtj),
                curvature_samples: section
                    .curvature_samples
                    .or(t.curvature_samples)
                    .and_then(CurvatureSamples::count),
                solve: section.solve.unwrap_or(t.solve),
            })
            .collect()
    }
}

/// The database a network trains on: the study's design, or the design topped up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatabasePlan {
    /// Sampling of its signals.
    pub sampling: Sampling,
    /// Sobol points appended to the design (0: the design as it is).
    pub topup_sobol: u64,
}

impl DatabasePlan {
    /// The study's design at `sampling`.
    pub fn of(sampling: Sampling) -> Self {
        Self {
            sampling,
            topup_sobol: 0,
        }
    }

    /// Its key in `run.json`'s `databases`: the sampling, with `-topup` for a topped-up design.
    pub fn key(&self) -> String {
        match self.topup_sobol {
            0 => self.sampling.as_str().to_string(),
            _ => format!("{}-topup", self.sampling),
        }
    }

    /// The design it simulates.
    fn design(&self, design: &Design) -> Result<Design, ReproduceError> {
        Ok(match self.topup_sobol {
            0 => design.clone(),
            n => design.topped_up(n)?,
        })
    }
}

/// One network of a study.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkPlan {
    /// Its key in `results.json`: the hidden size, with `-window` for window-mean networks and
    /// `-topup` for those on the topped-up design.
    pub label: String,
    /// Hidden neurons.
    pub hidden: usize,
    /// Its training database.
    pub database: DatabasePlan,
    /// LM's L2 penalty λ.
    pub weight_decay: f64,
    /// Epochs at most.
    pub max_epochs: usize,
    /// LM's JᵀJ accumulation.
    pub jtj: JtjForm,
    /// LM's sub-sampled curvature (`None`: every signal).
    pub curvature_samples: Option<usize>,
    /// LM's solve of the damped step.
    pub solve: SolveKind,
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

/// The noise of the identifiability analysis, % of the signal's RMS.
pub const BOUND_NOISE_PERCENT: f64 = 1.0;
/// Its random fault vectors unless `[evaluation] bound_points` says otherwise.
pub const BOUND_POINTS: usize = 200;

/// A database of the study.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DatabaseRecord {
    /// The file.
    pub path: String,
    /// Rows.
    pub rows: u64,
    /// SHA-256.
    pub sha256: String,
    /// Seconds it took to generate (when it was generated; kept across reuse).
    pub generation_seconds: f64,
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
    /// The evaluation (the object `emaprog evaluate --json` prints).
    #[serde(flatten)]
    pub evaluation: Evaluation,
}

/// What a study produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudyResults {
    /// The configuration used.
    pub config: ReproduceConfig,
    /// Program and model versions, machine.
    pub provenance: BTreeMap<String, String>,
    /// Databases by sampling.
    pub databases: BTreeMap<String, DatabaseRecord>,
    /// Networks by label (`"40"`, `"80-window"`, ...).
    pub networks: BTreeMap<String, NetworkRecord>,
    /// The Cramér–Rao bound of each k by sampling, at [`BOUND_NOISE_PERCENT`] (it scales with
    /// the noise), over `[evaluation] bound_points` points of the test box.
    #[serde(default)]
    pub identifiability: BTreeMap<String, Identifiability>,
    /// Wall time of this run, s.
    pub seconds: f64,
}

fn short_hash(parts: &[&str]) -> String {
    let mut hasher = Sha256::new();
    for part in parts {
        hasher.update(part.as_bytes());
        hasher.update([0u8]);
    }
    hasher.finalize()[..6]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The database for `sampling`, generated unless an identical one is already complete.
fn database(
    config: &ReproduceConfig,
    design: &Design,
    sampling: Sampling,
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<DatabaseRecord, ReproduceError> {
    let spec = DatasetSpec {
        seed: config.seed,
        sampling,
        ..DatasetSpec::new(design.clone())
    };
    let identity = short_hash(&[
        MODEL_VERSION,
        &spec.params.hash(),
        &spec.command.label(),
        sampling.as_str(),
        &design.to_json(),
        &spec.seed.to_string(),
    ]);
    let path = out
        .join("data")
        .join(format!("{}-{sampling}-{identity}.parquet", design.name()));
    let timing_path = path.with_extension("timing.json");
    reporter.stage(&format!(
        "database {} ({} simulations, {sampling} sampling)",
        path.display(),
        design.len()
    ));
    let progress = Arc::new(Progress::new());
    let options = GenerateOptions {
        progress: Some(progress.clone()),
        ..GenerateOptions::default()
    };
    let clock = Instant::now();
    let stop_display = reporter.generating(progress);
    let outcome = dataset::generate(&spec, &path, &options);
    stop_display();
    let report = match outcome? {
        GenerateOutcome::Complete(report) => report,
        GenerateOutcome::Interrupted { .. } => return Err(ReproduceError::Interrupted),
    };
    let generation_seconds = if report.up_to_date {
        let recorded = std::fs::read_to_string(&timing_path)
            .ok()
            .and_then(|t| t.trim().parse().ok());
        match recorded {
            Some(seconds) => seconds,
            None => {
                // A run killed after the database was complete but before its time was
                // recorded: the time is lost. The file says so (NaN) rather than staying
                // missing, so the study's files are those of an uninterrupted run.
                let seconds = f64::NAN;
                write_atomic(&timing_path, format!("{seconds}\n").as_bytes())?;
                seconds
            }
        }
    } else {
        let seconds = clock.elapsed().as_secs_f64();
        write_atomic(&timing_path, format!("{seconds}\n").as_bytes())?;
        seconds
    };
    Ok(DatabaseRecord {
        path: path.display().to_string(),
        rows: report.rows,
        sha256: report.sha256,
        generation_seconds,
        reused: report.up_to_date,
    })
}

/// The trained network, loaded from its folder when an identical training already finished.
fn network(
    config: &ReproduceConfig,
    plan: &NetworkPlan,
    position: &str,
    database: &DatabaseRecord,
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<(Network, HistorySummary, bool, PathBuf), ReproduceError> {
    let label = plan.label.as_str();
    let train_config = config.train_config(plan);
    let config_json =
        serde_json::to_string(&train_config).expect("a training configuration always serialises");
    let identity = short_hash(&[&database.sha256, &config_json, CODE_VERSION]);
    let dir = out.join("models").join(format!("N{label}-{identity}"));
    if let Ok(net) = Network::load(&dir)
        && let Some(info) = &net.model.training
        && info.config == train_config
        && net.identity.dataset_sha256 == database.sha256
    {
        reporter.stage(&format!(
            "network {position} N = {label}: reusing {}",
            dir.display()
        ));
        let summary = info.summary.clone();
        return Ok((net, summary, true, dir));
    }
    reporter.stage(&format!(
        "network {position} N = {label}: training {} ({} epochs at most)",
        train_config.method.name(),
        train_config.max_epochs
    ));
    let dataset = dataset::Dataset::open(Path::new(&database.path))?;
    let mut observer = |record: &EpochRecord| {
        reporter.epoch(label, record, train_config.max_epochs);
        ControlFlow::Continue(())
    };
    // An interrupted training resumes from its checkpoint in the same folder.
    let output = train_on_dataset(
        &dataset,
        &database.sha256,
        &train_config,
        &dir,
        true,
        &mut observer,
    )?;
    let net = Network::load(&dir)?;
    Ok((net, output.summary, false, dir))
}

/// Runs the study into `out` and writes `report.md`, `report.html`, `results.json`, `run.json`,
/// the tables, figures, models, logs and `config.toml`.
pub fn reproduce(
    config: &ReproduceConfig,
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<StudyResults, ReproduceError> {
    let clock = Instant::now();
    let config_text = toml::to_string_pretty(config).map_err(|e| ReproduceError::Config {
        origin: "config".into(),
        message: e.to_string(),
    })?;
    write_atomic(&out.join("config.toml"), config_text.as_bytes())?;
    let design = config.design()?;
    let networks = config.networks();

    let mut databases = BTreeMap::new();
    for plan in networks.iter().map(|n| n.database) {
        if let Entry::Vacant(slot) = databases.entry(plan.key()) {
            slot.insert(database(
                config,
                &plan.design(&design)?,
                plan.sampling,
                out,
                reporter,
            )?);
        }
    }

    let mut trained = Vec::new();
    for (i, plan) in networks.iter().enumerate() {
        let db = &databases[&plan.database.key()];
        let position = format!("{}/{}", i + 1, networks.len());
        trained.push((plan, network(config, plan, &position, db, out, reporter)?));
    }

    let test_box = FaultBox::of_design(&design);
    let e = &config.evaluation;
    let eval_config = EvalConfig {
        tests: e.tests,
        heldout: e.heldout,
        seed: e.seed,
        noise_percent: e.noise_percent.clone(),
        latency_repeats: e.latency_repeats,
    };
    let mut sets: BTreeMap<&str, TestSets> = BTreeMap::new();
    let mut bounds = BTreeMap::new();
    let mut records = BTreeMap::new();
    let mut doc = Document::default();
    let mut sections = Document::default();
    for (plan, (net, summary, reused, dir)) in &trained {
        let (label, sampling) = (&plan.label, plan.database.sampling);
        let sim = net.simulator()?;
        if !sets.contains_key(sampling.as_str()) {
            reporter.stage(&format!(
                "simulating {} test and {} held-out signals ({sampling})",
                e.tests, e.heldout
            ));
            sets.insert(
                sampling.as_str(),
                draw_sets(&sim, net.channels(), &test_box, &eval_config),
            );
            if e.bound_points > 0 {
                reporter.stage(&format!(
                    "identifiability: Cramér–Rao bounds at {} points ({sampling})",
                    e.bound_points
                ));
                let settings = identifiability::Settings {
                    noise_percent: BOUND_NOISE_PERCENT,
                    points: e.bound_points,
                    seed: e.seed,
                    lo: test_box.lo().to_vec(),
                    hi: test_box.hi().to_vec(),
                    ..identifiability::Settings::new(net.fault_indices().to_vec(), sampling)
                };
                bounds.insert(
                    sampling.as_str().to_string(),
                    identifiability::analyse(&sim, &settings)?,
                );
            }
        }
        let drawn = &sets[sampling.as_str()];
        reporter.stage(&format!("evaluating N = {label}"));
        let (evaluation, traces) = evaluate(net, &sim, &eval_config, drawn)?;
        write_evaluation(
            &mut sections,
            &format!("N={label}"),
            &evaluation,
            &traces,
            out,
            out,
        )?;
        records.insert(
            label.clone(),
            NetworkRecord {
                hidden: plan.hidden,
                sampling,
                database: plan.database.key(),
                model_dir: dir.display().to_string(),
                trainer: trainer_words(&config.train_config(plan)),
                training: summary.clone(),
                reused: *reused,
                evaluation,
            },
        );
    }

    let provenance: BTreeMap<String, String> = [
        ("code_version", CODE_VERSION.to_string()),
        ("model_version", MODEL_VERSION.to_string()),
        ("params_hash", Params::default().hash()),
        ("cpu", cpu_model()),
        ("threads", rayon::current_num_threads().to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let results = StudyResults {
        config: config.clone(),
        provenance,
        databases,
        networks: records,
        identifiability: bounds,
        seconds: clock.elapsed().as_secs_f64(),
    };

    summary_section(&mut doc, &results);
    doc.blocks.extend(sections.blocks);
    provenance_section(&mut doc, &results, &config_text);
    write_atomic(&out.join("report.md"), doc.to_markdown().as_bytes())?;
    write_atomic(
        &out.join("report.html"),
        doc.to_html("emaprog reproduce").as_bytes(),
    )?;
    let by_hidden: BTreeMap<&String, &NetworkRecord> = results.networks.iter().collect();
    write_atomic(
        &out.join("results.json"),
        &serde_json::to_vec_pretty(&by_hidden).expect("results serialise"),
    )?;
    write_atomic(
        &out.join("run.json"),
        &serde_json::to_vec_pretty(&results).expect("results serialise"),
    )?;
    Ok(results)
}

/// How a network is trained, in the report's words.
pub fn trainer_words(config: &TrainConfig) -> String {
    let Method::Lm(lm) = &config.method else {
        return config.method.name().to_string();
    };
    let mut words = vec![match lm.jtj {
        JtjForm::Structured => "LM, JᵀJ in f64".to_string(),
        JtjForm::StructuredMixed => "LM, JᵀJ by f32 SYRK".to_string(),
        JtjForm::Adaptive => "LM, JᵀJ in f32 while mu swamps its rounding, else f64".to_string(),
        JtjForm::Textbook => "LM, textbook JᵀJ".to_string(),
    }];
    words.push(match lm.curvature_samples {
        None => "curvature from every signal (trainlm)".to_string(),
        Some(m) => format!("curvature from {m} random signals an epoch"),
    });
    if let LmSolve::Pcg { tolerance, .. } = lm.solve {
        words.push(format!(
            "one Cholesky an epoch, further damping trials by CG to {tolerance:e}"
        ));
    }
    if lm.weight_decay > 0.0 {
        words.push(format!("L2 penalty λ = {}", lm.weight_decay));
    }
    words.join(", ")
}

/// The paper's Table 1 (simple case), max |error| per k over its 100 tests.
const PAPER_TABLE1: [(usize, [f64; 5]); 3] = [
    (40, [0.0027, 0.0332, 0.0032, 0.0044, 0.0036]),
    (60, [0.0042, 0.0226, 0.0026, 0.0037, 0.0041]),
    (80, [0.0039, 0.0116, 0.0019, 0.0037, 0.0063]),
];

/// The paper's Table 2 (complete case), max |error| per k over its 100 tests.
const PAPER_TABLE2: [(usize, [f64; 8]); 3] = [
    (
        50,
        [
            0.0082, 0.0236, 0.0084, 0.0092, 0.0103, 0.0210, 0.0146, 0.0222,
        ],
    ),
    (
        70,
        [
            0.0069, 0.0178, 0.0064, 0.0072, 0.0117, 0.0165, 0.0108, 0.0139,
        ],
    ),
    (
        90,
        [
            0.0079, 0.0195, 0.0063, 0.0074, 0.0079, 0.0174, 0.0108, 0.0089,
        ],
    ),
];

/// The paper's row for a network of this study, if it has one.
fn paper_row(case: Case, hidden: usize) -> Option<&'static [f64]> {
    fn row<const K: usize>(
        table: &'static [(usize, [f64; K])],
        hidden: usize,
    ) -> Option<&'static [f64]> {
        table
            .iter()
            .find(|(h, _)| *h == hidden)
            .map(|(_, row)| &row[..])
    }
    match case {
        Case::Simple => row(&PAPER_TABLE1, hidden),
        Case::Complete => row(&PAPER_TABLE2, hidden),
        Case::Custom => None,
    }
}

fn summary_section(doc: &mut Document, results: &StudyResults) {
    let c = &results.config;
    let case = match c.case {
        Case::Simple => "simple",
        Case::Complete => "complete",
        Case::Custom => "custom",
    };
    doc.heading(1, format!("emaprog reproduce — the {case} case"));
    doc.paragraph(format!(
        "Monitoring model `{}` (parameter hash `{}`), {} sampling for the main networks, {} trained with {}; \
         {} test signals with k uniform in the design box, the same for every network. Error = estimated − true.",
        MODEL_VERSION,
        Params::default().hash(),
        c.sampling,
        results.networks.keys().map(|label| format!("N = {label}")).collect::<Vec<_>>().join(", "),
        c.training.method.label(),
        c.evaluation.tests
    ));
    let mut suffixes = Vec::new();
    if !c.window.hidden.is_empty() {
        suffixes.push("`-window`: trained on 5 ms window means (anti-aliased)".to_string());
    }
    if !c.topup.hidden.is_empty() {
        let rows = results
            .databases
            .get(&DatabasePlan::of(c.sampling).key())
            .map_or(String::new(), |db| format!(" ({} rows)", db.rows));
        suffixes.push(format!(
            "`-topup`: {} samples of the design{rows} topped up with {} Owen-scrambled Sobol points",
            c.sampling, c.topup.sobol
        ));
    }
    if !suffixes.is_empty() {
        doc.paragraph(format!("{}.", suffixes.join("; ")));
    }
    doc.heading(
        2,
        "Max |error| per k over the test signals, next to the paper",
    );
    let names: Vec<String> = results
        .networks
        .values()
        .next()
        .map(|n| n.evaluation.k_names.clone())
        .unwrap_or_default();
    let mut header = vec!["network".to_string()];
    header.extend(names.iter().cloned());
    let mut rows = Vec::new();
    for (label, net) in &results.networks {
        let mut row = vec![format!("ours N = {label}")];
        row.extend(names.iter().map(|k| {
            net.evaluation
                .per_k
                .get(k)
                .map_or("–".into(), |s| num(s.max_abs))
        }));
        rows.push(row);
        if net.database == DatabasePlan::of(c.sampling).key()
            && let Some(paper) = paper_row(c.case, net.hidden)
        {
            let mut row = vec![format!("paper N = {}", net.hidden)];
            row.extend(paper.iter().map(|v| num(*v)));
            rows.push(row);
        }
    }
    doc.table(header, rows);
    bound_section(doc, results);
    doc.heading(2, "Computational cost");
    let mut rows: Vec<Vec<String>> = results
        .databases
        .iter()
        .map(|(sampling, db)| {
            vec![
                format!("database ({sampling}, {} rows)", db.rows),
                format!("{:.1} s", db.generation_seconds),
                if db.reused {
                    "reused".into()
                } else {
                    "generated".into()
                },
            ]
        })
        .collect();
    for (label, net) in &results.networks {
        rows.push(vec![
            format!(
                "training N = {label} ({}; {} epochs, best {}, stop: {:?})",
                net.trainer, net.training.epochs, net.training.best_epoch, net.training.stop_reason
            ),
            format!("{:.1} s", net.training.seconds),
            if net.reused {
                "reused".into()
            } else {
                "trained".into()
            },
        ]);
        rows.push(vec![
            format!("inference N = {label}, one signal, one thread"),
            format!(
                "median {:.2} µs, max {:.2} µs",
                net.evaluation.latency_us.median, net.evaluation.latency_us.max
            ),
            "measured".into(),
        ]);
    }
    rows.push(vec![
        "this run, wall time".into(),
        format!("{:.1} s", results.seconds),
        String::new(),
    ]);
    doc.table(vec!["step".into(), "time".into(), "this run".into()], rows);
    doc.heading(2, "Networks");
}

/// Each network's error next to the Cramér–Rao bound at the robustness noise levels.
fn bound_section(doc: &mut Document, results: &StudyResults) {
    let Some(first) = results.identifiability.values().next() else {
        return;
    };
    doc.heading(2, "Error against what the signal allows (Cramér–Rao bound)");
    let steps = |b: &Identifiability| {
        let (first, last) = (b.step_study.first(), b.step_study.last());
        let (ratio, k) = b.step_sensitivity().unwrap_or((f64::NAN, "–".into()));
        format!(
            "{} sampling: between steps {} and {} the median bound of every k stays within a \
             factor {ratio:.2} (largest for {k})",
            b.settings.sampling,
            first.map_or(f64::NAN, |s| s.step),
            last.map_or(f64::NAN, |s| s.step),
        )
    };
    doc.paragraph(format!(
        "At {} random fault vectors in the test box, the sensitivity of the sampled current to \
         each k (central differences, step {}), the Fisher information under white noise whose \
         std is the stated % of each signal's RMS, and the bound on the standard deviation of \
         any unbiased estimate of each k (median over the points; `run.json` holds the 90th \
         percentiles). The signal jumps where stick/slip and commutation instants cross sample \
         times, so the step is a resolution, not a limit to 0: {}. Each cell: the network's \
         error std over the test signals at that noise / the bound (ratio). Near 1×, the error \
         is the signal's limit; far above, the network's shortfall. Without noise the bound is \
         0 and the error is the network's alone.",
        first.settings.points,
        first.settings.step,
        results
            .identifiability
            .values()
            .map(steps)
            .collect::<Vec<_>>()
            .join("; "),
    ));
    for (label, net) in &results.networks {
        let Some(bound) = results.identifiability.get(net.sampling.as_str()) else {
            continue;
        };
        let levels: Vec<_> = net
            .evaluation
            .robustness
            .iter()
            .filter(|l| l.percent_of_rms > 0.0)
            .collect();
        let mut header = vec![format!("N = {label}")];
        header.extend(
            levels
                .iter()
                .map(|l| format!("{} % noise", l.percent_of_rms)),
        );
        let rows = net
            .evaluation
            .k_names
            .iter()
            .map(|k| {
                let mut row = vec![k.clone()];
                row.extend(levels.iter().map(|l| {
                    let std = l.per_k.get(k).map_or(f64::NAN, |s| s.std);
                    let crb = bound.crb_median_at(l.percent_of_rms, k).unwrap_or(f64::NAN);
                    format!("{} / {} ({:.1}×)", num(std), num(crb), std / crb)
                }));
                row
            })
            .collect();
        doc.table(header, rows);
    }
}

fn provenance_section(doc: &mut Document, results: &StudyResults, config_text: &str) {
    doc.heading(2, "Provenance");
    let mut rows: Vec<Vec<String>> = results
        .provenance
        .iter()
        .map(|(k, v)| vec![k.clone(), v.clone()])
        .collect();
    for (sampling, db) in &results.databases {
        rows.push(vec![
            format!("database ({sampling})"),
            format!("{} (sha256 {})", db.path, db.sha256),
        ]);
    }
    doc.table(vec!["what".into(), "value".into()], rows);
    doc.paragraph("The exact configuration (also in `config.toml`):");
    doc.code(config_text);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_configuration_is_the_papers_simple_case() {
        let c = ReproduceConfig::embedded();
        assert_eq!(c.case, Case::Simple);
        assert_eq!(c.training.hidden, [40, 60, 80]);
        assert_eq!(c.training.method, MethodKind::Lm);
        assert_eq!(c.sampling, Sampling::Point);
        assert_eq!(c.window.hidden, [80]);
        assert_eq!(c.design().unwrap().len(), 6_125);
        let plans = c.networks();
        let labels: Vec<&str> = plans.iter().map(|n| n.label.as_str()).collect();
        assert_eq!(labels, ["40", "60", "80", "80-window", "80-topup"]);
        // The paper's networks are plain trainlm; the window one has its own penalty and cap.
        let decays: Vec<f64> = plans.iter().map(|n| n.weight_decay).collect();
        assert_eq!(decays, [0.0, 0.0, 0.0, 3e-3, 0.0]);
        let epochs: Vec<usize> = plans.iter().map(|n| n.max_epochs).collect();
        assert_eq!(epochs, [40, 40, 40, 100, 25]);
        // f32 JᵀJ everywhere but the window network, whose damping falls to where it matters.
        let mixed: Vec<bool> = plans
            .iter()
            .map(|n| n.jtj == JtjForm::StructuredMixed)
            .collect();
        assert_eq!(mixed, [true, true, true, false, true]);
        let keys: Vec<String> = plans.iter().map(|n| n.database.key()).collect();
        assert_eq!(keys, ["point", "point", "point", "window", "point-topup"]);
        assert!(plans.iter().all(|n| n.curvature_samples.is_none()));
        let topped = plans[4].database.design(&c.design().unwrap()).unwrap();
        assert_eq!(topped.len(), 6_125 + 16_384);
    }

    #[test]
    fn the_embedded_complete_configuration_is_the_papers_table2_study() {
        let c = ReproduceConfig::embedded_complete();
        assert_eq!(c.case, Case::Complete);
        assert_eq!(c.design().unwrap().len(), 790_625);
        assert_eq!(c.design().unwrap().faults(), [0, 1, 2, 3, 4, 5, 6, 7]);
        let plans = c.networks();
        let labels: Vec<&str> = plans.iter().map(|n| n.label.as_str()).collect();
        assert_eq!(labels, ["50", "70", "90", "90-window"]);
        let keys: Vec<String> = plans.iter().map(|n| n.database.key()).collect();
        assert_eq!(keys, ["point", "point", "point", "window"]);
        // Sub-sampled curvature and adaptive precision everywhere, no penalty: plain trainlm's
        // loop on a random 16,384 of the 751,094 training signals' curvature.
        assert!(plans.iter().all(|n| n.curvature_samples == Some(16_384)
            && n.jtj == JtjForm::Adaptive
            && n.weight_decay == 0.0));
        assert_eq!(c.evaluation.tests, 100);
        assert!(paper_row(Case::Complete, 90).is_some_and(|row| row.len() == 8));
    }

    #[test]
    fn curvature_samples_is_a_count_or_all_and_sections_inherit_it() {
        let text = DEFAULT_CONFIG
            .replace("[window]\n", "[window]\ncurvature_samples = \"all\"\n")
            .replace("jtj = \"structured_mixed\"", "curvature_samples = 2048");
        let c = ReproduceConfig::from_toml(&text, "t").unwrap();
        let m: Vec<Option<usize>> = c.networks().iter().map(|n| n.curvature_samples).collect();
        assert_eq!(m, [Some(2048), Some(2048), Some(2048), None, Some(2048)]);
        let Method::Lm(lm) = c.train_config(&c.networks()[0]).method else {
            panic!("lm")
        };
        assert_eq!(lm.curvature_samples, Some(2048));
        assert!(trainer_words(&c.train_config(&c.networks()[0])).contains("2048 random signals"));
    }

    #[test]
    fn the_solve_is_chosen_per_section() {
        let text = DEFAULT_CONFIG.replace("[window]\n", "[window]\nsolve = \"pcg\"\n");
        let c = ReproduceConfig::from_toml(&text, "t").unwrap();
        let solves: Vec<SolveKind> = c.networks().iter().map(|n| n.solve).collect();
        use SolveKind::{Cholesky, Pcg};
        assert_eq!(solves, [Cholesky, Cholesky, Cholesky, Pcg, Cholesky]);
        let window = c.train_config(&c.networks()[3]);
        let Method::Lm(lm) = &window.method else {
            panic!("lm")
        };
        assert_eq!(lm.solve, LmSolve::PCG);
        assert!(trainer_words(&window).contains("further damping trials by CG"));
        let bad = DEFAULT_CONFIG
            .replace("method = \"lm\"", "method = \"adam\"")
            .replace("jtj = \"structured_mixed\"", "solve = \"pcg\"")
            .replace("jtj = \"structured\"", "")
            .replace("weight_decay = 3e-3", "");
        assert!(
            refusal(&bad).contains("solve applies to method"),
            "{}",
            refusal(&bad)
        );
    }

    /// The error that `toml` is refused with.
    fn refusal(toml: &str) -> String {
        ReproduceConfig::from_toml(toml, "t")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_configurations_name_the_problem() {
        let bad = DEFAULT_CONFIG.replace("hidden = [40, 60, 80]", "hidden = [0]");
        assert!(refusal(&bad).contains("hidden size 0"));
        let bad = DEFAULT_CONFIG.replace("case = \"simple\"", "case = \"custom\"");
        assert!(refusal(&bad).contains("[design]"));
        let bad = DEFAULT_CONFIG
            .replace("method = \"lm\"", "method = \"adam\"")
            .replace("weight_decay = 0.0", "weight_decay = 0.1");
        assert!(refusal(&bad).contains("weight_decay"));
        let bad = DEFAULT_CONFIG.replace("weight_decay = 3e-3", "weight_decay = -1.0");
        assert!(refusal(&bad).contains("window.weight_decay = -1"));
        let bad = DEFAULT_CONFIG.replace("[window]\n", "[window]\nsobol = 8\n");
        assert!(refusal(&bad).contains("window.sobol"));
        let bad = DEFAULT_CONFIG.replace("sobol = 16384", "sobol = 0");
        assert!(refusal(&bad).contains("topup.sobol = 0"));
        let bad = DEFAULT_CONFIG
            .replace("method = \"lm\"", "method = \"lbfgs\"")
            .replace("weight_decay = 3e-3", "weight_decay = 0.0");
        assert!(refusal(&bad).contains("jtj applies to method = \"lm\" only"));
        let bad = DEFAULT_CONFIG.replace("max_epochs = 25", "max_epochs = 0");
        assert!(refusal(&bad).contains("topup.max_epochs"));
        let bad = DEFAULT_CONFIG.replace("[topup]\n", "[topup]\ncurvature_samples = 0\n");
        assert!(refusal(&bad).contains("topup.curvature_samples = 0"));
        let bad = DEFAULT_CONFIG
            .replace("method = \"lm\"", "method = \"adam\"")
            .replace("weight_decay = 3e-3", "weight_decay = 0.0")
            .replace("jtj = \"structured_mixed\"", "curvature_samples = 512")
            .replace("jtj = \"structured\"", "");
        assert!(refusal(&bad).contains("training.curvature_samples applies to method"));
        let bad = DEFAULT_CONFIG.replace("val_fraction = 0.05", "val_fraction = 0.9");
        assert!(refusal(&bad).contains("val_fraction"), "{}", refusal(&bad));
        let bad = DEFAULT_CONFIG.replace("tests = 100", "tests = 100\ntypo = 1");
        assert!(refusal(&bad).contains("typo"));
    }
}
