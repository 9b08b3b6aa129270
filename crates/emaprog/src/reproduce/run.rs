//! The study's steps: the databases, the networks, their evaluation on shared test signals, and
//! the files that hold the results.

use super::PrognosisRecord;
use super::cache::{database_path, finished_model, generation_seconds, model_dir};
use super::{
    BOUND_NOISE_PERCENT, DatabasePlan, DatabaseRecord, NetworkPlan, NetworkRecord, Reporter,
    ReproduceConfig, ReproduceError, StudyResults, prose, trainer_words,
};
use crate::calibration::{Calibration, CalibrationConfig, IntervalCheck, calibrate, check_on};
use crate::dataset::{self, DatasetSpec, GenerateOptions, GenerateOutcome, Progress};
use crate::document::Document;
use crate::doe::Design;
use crate::evaluate::{Estimator, EvalConfig, TestSet, TestSets, draw_sets, evaluate};
use crate::fault_box::FaultBox;
use crate::identifiability::{self, Channels, Identifiability};
use crate::network::Network;
use crate::prognosis::calibration::RulCalibration;
use crate::prognosis::{self, EvaluationSettings, PrognosisError, Settings};
use crate::provenance::{CODE_VERSION, cpu_model};
use crate::report::{
    write_atomic, write_evaluation, write_intervals, write_prognosis, write_report,
};
use crate::scenario::{ScenarioError, ScenarioSpec, Scenarios};
use crate::training::train_with_noise;
use ema_nn::{EpochRecord, HistorySummary};
use ema_sim::{MODEL_VERSION, Params, Simulator};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::Instant;

/// Central probability of the intervals the study checks (`identify`'s default).
const INTERVAL_LEVEL: f64 = 0.9;

/// A network ready for evaluation.
pub(super) struct Trained<'a> {
    plan: &'a NetworkPlan,
    net: Network,
    summary: HistorySummary,
    /// Whether an earlier run had already trained it.
    reused: bool,
    dir: PathBuf,
}

impl Trained<'_> {
    /// Its label (`"40"`, `"80-window"`, ...).
    pub(super) fn label(&self) -> &str {
        &self.plan.label
    }
}

/// Writes the configuration as it was understood to `out/config.toml` and returns its text.
pub(super) fn write_config(config: &ReproduceConfig, out: &Path) -> Result<String, ReproduceError> {
    let config_text = toml::to_string_pretty(config).map_err(|e| ReproduceError::Config {
        origin: "config".into(),
        message: e.to_string(),
    })?;
    write_atomic(&out.join("config.toml"), config_text.as_bytes())?;
    Ok(config_text)
}

/// The database of `plan`'s signal, generated unless an identical one is already complete;
/// rows that `base` (a database of the same signal) holds are copied from it, not simulated.
fn database(
    config: &ReproduceConfig,
    design: &Design,
    plan: &DatabasePlan,
    base: Option<&DatabaseRecord>,
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<DatabaseRecord, ReproduceError> {
    let spec = DatasetSpec {
        seed: config.seed,
        sampling: plan.sampling,
        channels: plan.channels.clone(),
        params: plan.params(),
        ..DatasetSpec::new(design.clone())
    };
    let path = database_path(out, &spec);
    reporter.stage(&format!(
        "database {} ({} simulations, {} signals)",
        path.display(),
        design.len(),
        plan.signal_key()
    ));
    let progress = Arc::new(Progress::new());
    let options = GenerateOptions {
        progress: Some(progress.clone()),
        reuse: base.map(|db| PathBuf::from(&db.path)),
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
    if let Some(base) = base.filter(|_| report.chunks_copied > 0) {
        reporter.stage(&format!(
            "{} chunks of {} rows copied from {}, not simulated",
            report.chunks_copied, spec.chunk_rows, base.path
        ));
    }
    let timing_path = path.with_extension("timing.json");
    // This call's time, and what earlier, interrupted calls spent simulating its chunks.
    let elapsed = report
        .earlier_simulate_seconds
        .map(|earlier| earlier + clock.elapsed().as_secs_f64());
    let generation_seconds = generation_seconds(&timing_path, report.up_to_date, elapsed)?;
    Ok(DatabaseRecord {
        path: path.display().to_string(),
        rows: report.rows,
        sha256: report.sha256,
        generation_seconds,
        reused: report.up_to_date,
    })
}

/// Every network of the study, in training order, and the databases they train on. Each
/// database is made (or found complete) just before the first network that trains on it, so that
/// an interrupted study of many signals leaves finished networks behind, not only databases.
pub(super) fn networks<'a>(
    config: &ReproduceConfig,
    design: &Design,
    plans: &'a [NetworkPlan],
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<(BTreeMap<String, DatabaseRecord>, Vec<Trained<'a>>), ReproduceError> {
    let mut databases = BTreeMap::new();
    let mut trained = Vec::new();
    for (i, plan) in plans.iter().enumerate() {
        let key = plan.database.key();
        if !databases.contains_key(&key) {
            let db_design = plan.database.design(design)?;
            // A topped-up design begins with the study's design: the rows of that database,
            // when the study has made it, are copied instead of simulated again.
            let base = match plan.database.topup_sobol {
                0 => None,
                _ => databases.get(&plan.database.signal_key()),
            };
            let record = database(config, &db_design, &plan.database, base, out, reporter)?;
            databases.insert(key.clone(), record);
        }
        let position = format!("{}/{}", i + 1, plans.len());
        trained.push(network(
            config,
            plan,
            &position,
            &databases[&key],
            out,
            reporter,
        )?);
    }
    Ok((databases, trained))
}

/// The trained network, loaded from its folder when an identical training already finished.
fn network<'a>(
    config: &ReproduceConfig,
    plan: &'a NetworkPlan,
    position: &str,
    database: &DatabaseRecord,
    out: &Path,
    reporter: &mut dyn Reporter,
) -> Result<Trained<'a>, ReproduceError> {
    let label = plan.label.as_str();
    let train_config = config.train_config(plan);
    let noise = plan.noise.as_ref();
    let dir = model_dir(out, label, &database.sha256, &train_config, noise);
    if let Some((net, summary)) = finished_model(&dir, &train_config, &database.sha256, noise) {
        reporter.stage(&format!(
            "network {position} N = {label}: reusing {}",
            dir.display()
        ));
        return Ok(Trained {
            plan,
            net,
            summary,
            reused: true,
            dir,
        });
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
    let output = train_with_noise(
        &dataset,
        &database.sha256,
        &train_config,
        noise,
        &dir,
        true,
        &mut observer,
    )?;
    Ok(Trained {
        plan,
        net: Network::load(&dir)?,
        summary: output.summary,
        reused: false,
        dir,
    })
}

/// The evaluation of every network on test signals drawn once per signal (sampling, channels
/// and period), so that networks of one signal are compared on the same signals.
pub(super) struct Evaluator<'a> {
    config: &'a ReproduceConfig,
    eval_config: EvalConfig,
    test_box: FaultBox,
    sets: BTreeMap<String, TestSets>,
    /// The Cramér–Rao bounds of each signal, by [`DatabasePlan::signal_key`] (none with
    /// `bound_points = 0`).
    pub(super) bounds: BTreeMap<String, Identifiability>,
    /// Each network's section of the report, in training order.
    pub(super) sections: Document,
}

impl<'a> Evaluator<'a> {
    /// An evaluation in the design's box, with the settings of `[evaluation]`.
    pub(super) fn new(config: &'a ReproduceConfig, design: &Design) -> Self {
        let e = &config.evaluation;
        Self {
            config,
            eval_config: EvalConfig {
                tests: e.tests,
                heldout: e.heldout,
                seed: e.seed,
                noise_percent: e.noise_percent.clone(),
                latency_repeats: e.latency_repeats,
            },
            test_box: FaultBox::of_design(design),
            sets: BTreeMap::new(),
            bounds: BTreeMap::new(),
            sections: Document::default(),
        }
    }

    /// Evaluates one network, writes its tables and figures into `out` and its section of the
    /// report.
    pub(super) fn network(
        &mut self,
        trained: &Trained<'_>,
        out: &Path,
        reporter: &mut dyn Reporter,
    ) -> Result<NetworkRecord, ReproduceError> {
        let Trained { plan, net, .. } = trained;
        let (label, signal) = (&plan.label, plan.database.signal_key());
        let sim = net.simulator()?;
        self.draw(net, &sim, &signal, reporter)?;
        let drawn = &self.sets[&signal];
        reporter.stage(&format!("evaluating N = {label}"));
        let (evaluation, traces) = evaluate(net, &sim, &self.eval_config, drawn)?;
        let title = format!("N={label}");
        write_evaluation(&mut self.sections, &title, &evaluation, &traces, out, out)?;
        let intervals = self.calibrate(trained, &drawn.heldout, reporter)?;
        if let Some(check) = &intervals {
            write_intervals(&mut self.sections, &title, check, out, out)?;
        }
        Ok(NetworkRecord {
            hidden: plan.hidden,
            sampling: plan.database.sampling,
            channels: net.channels().to_vec(),
            dt_sample: net.identity.params.dt_sample,
            inputs: net.model.network.shape().n_in,
            signal,
            database: plan.database.key(),
            model_dir: trained.dir.display().to_string(),
            trainer: trainer_words(&self.config.train_config(plan), plan.noise.as_ref()),
            training: trained.summary.clone(),
            reused: trained.reused,
            intervals,
            evaluation,
        })
    }

    /// Calibrates the network's intervals into its folder (fresh simulations at the
    /// evaluation's noise levels) and checks them on the held-out signals.
    fn calibrate(
        &self,
        trained: &Trained<'_>,
        heldout: &TestSet,
        reporter: &mut dyn Reporter,
    ) -> Result<Option<IntervalCheck>, ReproduceError> {
        let e = &self.config.evaluation;
        if e.calibration_signals == 0 {
            return Ok(None);
        }
        reporter.stage(&format!(
            "calibrating the intervals of N = {} on {} signals per noise level",
            trained.plan.label, e.calibration_signals
        ));
        let config = CalibrationConfig {
            signals: e.calibration_signals,
            noise_percent: e.noise_percent.clone(),
            seed: e.seed,
        };
        let calibration = calibrate(&trained.net, &config)?;
        calibration.save(&trained.dir)?;
        let check = check_on(&trained.net, &calibration, heldout, INTERVAL_LEVEL, e.seed)?;
        Ok(Some(check))
    }

    /// The test signals of `signal`, and its bounds, unless an earlier network drew them.
    fn draw(
        &mut self,
        net: &Network,
        sim: &Simulator,
        signal: &str,
        reporter: &mut dyn Reporter,
    ) -> Result<(), ReproduceError> {
        if self.sets.contains_key(signal) {
            return Ok(());
        }
        let e = &self.config.evaluation;
        reporter.stage(&format!(
            "simulating {} test and {} held-out signals ({signal})",
            e.tests, e.heldout
        ));
        let sets = draw_sets(sim, net.channels(), &self.test_box, &self.eval_config);
        self.sets.insert(signal.to_string(), sets);
        if e.bound_points == 0 {
            return Ok(());
        }
        reporter.stage(&format!(
            "identifiability: Cramér–Rao bounds at {} points ({signal})",
            e.bound_points
        ));
        let settings = identifiability::Settings {
            noise_percent: BOUND_NOISE_PERCENT,
            points: e.bound_points,
            seed: e.seed,
            lo: self.test_box.lo().to_vec(),
            hi: self.test_box.hi().to_vec(),
            channels: net.channels().to_vec(),
            ..identifiability::Settings::new(net.fault_indices().to_vec(), sim.sampling())
        };
        let channels = Channels {
            sim,
            channels: net.channels(),
        };
        let bound = identifiability::analyse(&channels, &settings)?;
        self.bounds.insert(signal.to_string(), bound);
        Ok(())
    }
}

/// The `[prognosis]` section: its network tracks seeded degradation scenarios of every growth
/// law (written to `out/scenarios/LAW.parquet` for `emaprog prognose --evaluate`) and predicts
/// their remaining useful life, scored and written into the report. Empty without the section.
pub(super) fn prognosis(
    config: &ReproduceConfig,
    trained: &[Trained<'_>],
    out: &Path,
    doc: &mut Document,
    reporter: &mut dyn Reporter,
) -> Result<BTreeMap<String, PrognosisRecord>, ReproduceError> {
    let Some(section) = &config.prognosis else {
        return Ok(BTreeMap::new());
    };
    let chosen = trained
        .iter()
        .find(|t| t.label() == section.network)
        .expect("validated: the prognosis network is one of the study's");
    let net = &chosen.net;
    // The network's own error at 0 % noise widens the RUL intervals, as in `emaprog prognose`.
    let systematic_std = Calibration::load(&chosen.dir, net)?
        .as_ref()
        .and_then(|c| c.noiseless_rmse())
        .map(<[f64]>::to_vec);
    let mut settings = EvaluationSettings {
        prognosis: Settings {
            systematic_std: systematic_std.clone(),
            ..Settings::default()
        },
        ..EvaluationSettings::default()
    };
    let folder = out.join("scenarios");
    std::fs::create_dir_all(&folder).map_err(|source| ScenarioError::Io {
        path: folder.display().to_string(),
        source,
    })?;
    // Each law's runs under the study's seed are scored; as many under another seed calibrate
    // the RUL intervals first (`emaprog prognose --calibrate`), and the stretch goes into the
    // model folder with the network.
    let mut runs = Vec::new();
    for seed in [calibration_seed(section.seed), section.seed] {
        for &law in &section.laws {
            let spec = ScenarioSpec {
                faults: net.fault_indices().to_vec(),
                scenarios: section.scenarios,
                cycles: section.cycles,
                law,
                seed,
                noise_percent: section.noise_percent,
                command: net.identity.command.clone(),
                sampling: net.identity.sampling,
                channels: net.channels().to_vec(),
                params: net.identity.params.clone(),
            };
            let suffix = if seed == section.seed {
                ""
            } else {
                "-calibration"
            };
            let path = folder.join(format!("{law}{suffix}.parquet"));
            let what = format!(
                "prognosis: {} {law} scenarios × {} cycles at {} % noise (seed {seed}), N = {}",
                spec.scenarios, spec.cycles, spec.noise_percent, section.network
            );
            // An earlier run's file of the same spec is the same simulation: read, not redone.
            let earlier = Scenarios::read(&path).ok().filter(|s| s.spec == spec);
            let reused = earlier.is_some();
            let scenarios = match earlier {
                Some(scenarios) => {
                    reporter.stage(&format!("{what}: reusing {}", path.display()));
                    scenarios
                }
                None => {
                    reporter.stage(&what);
                    let scenarios = spec.generate(&AtomicU64::new(0))?;
                    scenarios.write(&path)?;
                    scenarios
                }
            };
            runs.push((law, path, scenarios, reused));
        }
    }
    let (calibrating, scored) = runs.split_at(section.laws.len());
    let calibration_runs: Vec<(&Scenarios, String)> = calibrating
        .iter()
        .map(|(_, path, s, _)| (s, path.display().to_string()))
        .collect();
    // A small study may score too few predictions for the level: its intervals stay the
    // tracker's own, and the report says so.
    let calibration = match RulCalibration::learn(net, &calibration_runs, &settings) {
        Ok(calibration) => Some(calibration),
        Err(PrognosisError::TooFewToCalibrate { .. }) => None,
        Err(e) => return Err(e.into()),
    };
    if let Some(c) = &calibration {
        c.save(&chosen.dir)?;
        c.apply_to(&mut settings.prognosis);
    }
    let evaluations = scored
        .iter()
        .map(|(law, path, scenarios, _)| {
            Ok((
                *law,
                path.clone(),
                prognosis::evaluate(net, scenarios, &settings)?,
            ))
        })
        .collect::<Result<Vec<_>, ReproduceError>>()?;
    write_prognosis(doc, section, &evaluations, calibration.as_ref(), out, out)?;
    Ok(evaluations
        .into_iter()
        .zip(scored)
        .map(|((law, path, e), &(_, _, _, reused))| {
            let record = PrognosisRecord {
                network: section.network.clone(),
                scenario_file: path.display().to_string(),
                scenarios: e.scenarios,
                scored: e.scored,
                per_lambda: e.per_lambda,
                median_horizon_fraction: e.median_horizon_fraction,
                systematic_std: systematic_std.clone(),
                interval_scale: settings.prognosis.interval_scale,
                relative_spread: settings.prognosis.relative_spread,
                curvature_prior: settings.prognosis.curvature_prior,
                scenarios_reused: reused,
            };
            (law.to_string(), record)
        })
        .collect())
}

/// The seed of the scenarios that calibrate the RUL intervals: another stream than the scored
/// scenarios' seed (and than any nearby seed a user would choose for them).
pub(super) fn calibration_seed(seed: u64) -> u64 {
    seed ^ 0xca11_b4a7_e000_0000
}

/// The program, model and machine the study ran with.
pub(super) fn provenance() -> BTreeMap<String, String> {
    [
        ("code_version", CODE_VERSION.to_string()),
        ("model_version", MODEL_VERSION.to_string()),
        ("params_hash", Params::default().hash()),
        ("cpu", cpu_model()),
        ("threads", rayon::current_num_threads().to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// Writes `report.md`, `report.html`, `results.json` (the networks by label) and `run.json`
/// (everything).
pub(super) fn write_results(
    results: &StudyResults,
    sections: Document,
    config_text: &str,
    out: &Path,
) -> Result<(), ReproduceError> {
    let doc = prose::report(results, sections, config_text);
    write_report(&doc, out, "emaprog reproduce")?;
    let by_hidden: BTreeMap<&String, &NetworkRecord> = results.networks.iter().collect();
    write_atomic(
        &out.join("results.json"),
        &serde_json::to_vec_pretty(&by_hidden).expect("results serialise"),
    )?;
    write_atomic(
        &out.join("run.json"),
        &serde_json::to_vec_pretty(&results).expect("results serialise"),
    )?;
    Ok(())
}
