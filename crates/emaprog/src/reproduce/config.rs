//! The study's configuration: the TOML schema with its defaults, its validation, the embedded
//! studies, and the plan of databases and networks it implies.

use super::ReproduceError;
use crate::dataset::{DatasetSpec, Preset};
use crate::doe::{Design, DesignFile};
use crate::network::NoiseAugmentation;
use crate::scenario::GrowthLaw;
use ema_nn::{JtjForm, LmParams, Method, MethodKind, SolveKind, TrainConfig};
use ema_sim::{Channel, Params, Sampling};
use serde::{Deserialize, Serialize};

/// The embedded default configuration (the paper's simple case).
pub const DEFAULT_CONFIG: &str = include_str!("../../configs/reproduce-simple.toml");
/// The embedded configuration of `--case complete` (the paper's Table 2).
pub const COMPLETE_CONFIG: &str = include_str!("../../configs/reproduce-complete.toml");
/// The signal study of the simple case (`--case signals`; `configs/signals-simple.toml`).
pub const SIGNALS_CONFIG: &str = include_str!("../../configs/signals-simple.toml");
/// The signal study of the complete case (`--case signals-complete`).
pub const SIGNALS_COMPLETE_CONFIG: &str = include_str!("../../configs/signals-complete.toml");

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
    /// Train on the principal components carrying at least this fraction of the scaled inputs'
    /// variance (MATLAB's processpca) [default: none, the inputs as they are].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_pca: Option<f64>,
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

/// `[window]`, `[window_noise]`, `[topup]` or one `[[signals]]` entry: networks beside the
/// paper's, each section with its own training settings. `[window]` trains on 5 ms window
/// means; `[window_noise]` on window means and noisy copies of them, for measured signals (both
/// on the design topped up with `sobol` Sobol points if they name any); `[topup]` on the main
/// sampling of the design topped up with `sobol` Sobol points, to show what more data buys;
/// each `[[signals]]` entry on the signal it names (sampling, channels, sample period), so that
/// one study compares what each signal a controller has can teach.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ExtraSection {
    /// `[[signals]]` only: the entry's name, the suffix of its networks' labels (`80-hall`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// `[[signals]]` only: the sampling of its signals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling: Option<Sampling>,
    /// `[[signals]]` only: the channels, concatenated in this order [default: `["i"]`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub channels: Vec<Channel>,
    /// `[[signals]]` only: the sample (or window) period, s, a multiple of the simulation step
    /// [default: the model's 5 ms].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dt_sample: Option<f64>,
    /// Hidden sizes (empty: none).
    pub hidden: Vec<usize>,
    /// Owen-scrambled Sobol points appended to the design (at least 1 in `[topup]`; 0, the
    /// default, elsewhere: the design as it is).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub sobol: u64,
    /// `[window_noise]` and `[[signals]]` only: noise levels of the noisy copies, % of the
    /// signal's RMS.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub noise_percent: Vec<f64>,
    /// `[window_noise]` and `[[signals]]` only: noisy copies of every signal per level
    /// [default: 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_copies: Option<usize>,
    /// `[window_noise]` and `[[signals]]` only: draw the training signals' copies afresh every
    /// epoch [default: false, drawn once].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_every_epoch: Option<bool>,
    /// `[window_noise]` and `[[signals]]` only: the network reads the noise level as one more
    /// input [default: false, the signal alone].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_level_input: Option<bool>,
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
    /// Their principal-component input processing [default: training.input_pca]; `0` for
    /// none where `[training]` sets one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_pca: Option<f64>,
    /// Balanced output errors (`emaprog train --error-scales`): one scale per fault of the
    /// case, in k order [default: none, every fault weighed by its range].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_scales: Option<Vec<f64>>,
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
    /// Simulated signals per noise level of each network's interval calibration (0: none),
    /// checked on the held-out signals.
    #[serde(default = "default_calibration_signals")]
    pub calibration_signals: usize,
}

fn default_bound_points() -> usize {
    BOUND_POINTS
}

/// The embedded studies' count: a configuration without the key calibrates as they do.
fn default_calibration_signals() -> usize {
    STUDY_CALIBRATION_SIGNALS
}

/// Calibration signals per noise level of the embedded studies (fewer than `emaprog
/// calibrate`'s default, for the study's time).
pub const STUDY_CALIBRATION_SIGNALS: usize = 2000;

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
    /// Extra window-mean networks trained on noisy copies too.
    #[serde(default)]
    pub window_noise: ExtraSection,
    /// Extra networks on the topped-up design.
    #[serde(default)]
    pub topup: ExtraSection,
    /// The signal study: networks on other signals, one entry per signal set.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub signals: Vec<ExtraSection>,
    /// Evaluation.
    pub evaluation: EvaluationSection,
    /// The prognosis of seeded degradation scenarios (none without the section).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prognosis: Option<PrognosisSection>,
}

/// `[prognosis]`: one of the study's networks tracks seeded degradation scenarios
/// (`emaprog scenario generate`) and predicts their remaining useful life, scored as
/// `emaprog prognose --evaluate` does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrognosisSection {
    /// The network's label (`"80-window"`, `"40"`, …).
    pub network: String,
    /// Scenarios per growth law.
    pub scenarios: usize,
    /// Flight cycles per scenario.
    pub cycles: usize,
    /// The growth laws, one scenario file each.
    pub laws: Vec<GrowthLaw>,
    /// Measurement noise, % of the signal's RMS.
    pub noise_percent: f64,
    /// Seed of the scenarios' draws and noise.
    pub seed: u64,
}

/// Fewest cycles of a prognosis scenario: the first prediction comes after
/// [`crate::prognosis::EvaluationSettings`]'s 10 cycles of history.
pub const MIN_PROGNOSIS_CYCLES: usize = 20;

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

    /// The signal study of the simple case.
    pub fn embedded_signals() -> Self {
        Self::from_toml(SIGNALS_CONFIG, "embedded signal study")
            .expect("the embedded configuration is valid")
    }

    /// The signal study of the complete case.
    pub fn embedded_signals_complete() -> Self {
        Self::from_toml(SIGNALS_COMPLETE_CONFIG, "embedded complete signal study")
            .expect("the embedded configuration is valid")
    }

    fn validate(&self, origin: &str) -> Result<(), ReproduceError> {
        self.check().map_err(|message| ReproduceError::Config {
            origin: origin.into(),
            message,
        })
    }

    /// The first problem of the configuration, in the order a reader meets the sections.
    fn check(&self) -> Result<(), String> {
        self.check_design()?;
        self.check_signals()?;
        self.check_hidden()?;
        self.check_sobol()?;
        self.check_noise()?;
        self.check_weight_decays()?;
        self.check_lm_forms()?;
        self.check_curvature()?;
        self.check_error_scales()?;
        self.check_epochs()?;
        self.check_evaluation()?;
        self.check_plans()?;
        self.check_prognosis()
    }

    fn check_prognosis(&self) -> Result<(), String> {
        let Some(p) = &self.prognosis else {
            return Ok(());
        };
        let labels: Vec<String> = self.networks().into_iter().map(|n| n.label).collect();
        if !labels.contains(&p.network) {
            return Err(format!(
                "prognosis.network = {:?} is not one of the study's networks ({})",
                p.network,
                labels.join(", ")
            ));
        }
        if p.scenarios == 0 {
            return Err("prognosis.scenarios = 0: at least 1".into());
        }
        if p.cycles < MIN_PROGNOSIS_CYCLES {
            return Err(format!(
                "prognosis.cycles = {}: at least {MIN_PROGNOSIS_CYCLES}",
                p.cycles
            ));
        }
        if p.laws.is_empty() {
            return Err(
                "prognosis.laws is empty: name at least one of linear, exponential, power".into(),
            );
        }
        if !(p.noise_percent.is_finite() && p.noise_percent >= 0.0) {
            return Err(format!(
                "prognosis.noise_percent = {}: must be finite and >= 0",
                p.noise_percent
            ));
        }
        Ok(())
    }

    /// The sections beside `[training]` whose signal is fixed, by name.
    fn fixed_signal_sections(&self) -> [(&'static str, &ExtraSection); 3] {
        [
            ("window", &self.window),
            ("window_noise", &self.window_noise),
            ("topup", &self.topup),
        ]
    }

    /// The sections beside `[training]`, by name (`signals "hall"` for a `[[signals]]` entry).
    fn extras(&self) -> Vec<(String, &ExtraSection)> {
        let fixed = self
            .fixed_signal_sections()
            .map(|(name, section)| (name.to_string(), section));
        let signals = self.signals.iter().enumerate().map(|(i, entry)| {
            let name = match &entry.name {
                Some(name) => format!("signals {name:?}"),
                None => format!("signals[{i}]"),
            };
            (name, entry)
        });
        fixed.into_iter().chain(signals).collect()
    }

    /// Only `[[signals]]` entries choose their signal, and each names it completely.
    fn check_signals(&self) -> Result<(), String> {
        for (name, section) in self.fixed_signal_sections() {
            if section.name.is_some()
                || section.sampling.is_some()
                || !section.channels.is_empty()
                || section.dt_sample.is_some()
            {
                return Err(format!(
                    "{name}.name/sampling/channels/dt_sample: only [[signals]] entries choose \
                     their signal"
                ));
            }
        }
        let mut names = Vec::new();
        for (i, entry) in self.signals.iter().enumerate() {
            let Some(name) = &entry.name else {
                return Err(format!(
                    "signals[{i}] has no name: name it (letters, digits, '_', '.'; it ends its \
                     networks' labels, as in 80-hall)"
                ));
            };
            let allowed = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '.';
            if name.is_empty() || !name.chars().all(allowed) {
                return Err(format!(
                    "signals name {name:?}: use letters, digits, '_' and '.' only"
                ));
            }
            if names.contains(&name) {
                return Err(format!("signals name {name:?} is used twice"));
            }
            names.push(name);
            let what = format!("signals {name:?}");
            if entry.sampling.is_none() {
                return Err(format!(
                    "{what} has no sampling: one of {}",
                    Sampling::ALL.map(Sampling::as_str).join(", ")
                ));
            }
            if entry.hidden.is_empty() {
                return Err(format!(
                    "{what}.hidden is empty: name at least one hidden size"
                ));
            }
            if let Some(c) = entry
                .channels
                .iter()
                .enumerate()
                .find_map(|(j, c)| entry.channels[..j].contains(c).then_some(c))
            {
                return Err(format!("{what}.channels lists {} twice", c.name()));
            }
            if let Some(dt_sample) = entry.dt_sample {
                let params = Params {
                    dt_sample,
                    ..Params::default()
                };
                params
                    .validate()
                    .map_err(|e| format!("{what}.dt_sample = {dt_sample}: {e}"))?;
            }
        }
        Ok(())
    }

    fn check_design(&self) -> Result<(), String> {
        if self.case == Case::Custom && self.design.is_none() {
            return Err("case = \"custom\" needs a [design] table (the design-file schema)".into());
        }
        if self.case != Case::Custom && self.design.is_some() {
            return Err(format!(
                "[design] is only allowed with case = \"custom\" (case is {:?})",
                self.case
            ));
        }
        Ok(())
    }

    fn check_hidden(&self) -> Result<(), String> {
        let extras = self.extras();
        let hidden: Vec<usize> = self
            .training
            .hidden
            .iter()
            .chain(extras.iter().flat_map(|(_, x)| &x.hidden))
            .copied()
            .collect();
        if hidden.is_empty() {
            return Err(
                "training.hidden (or window.hidden, window_noise.hidden, topup.hidden) must name at \
                 least one hidden size"
                    .into(),
            );
        }
        if let Some(h) = hidden.iter().find(|&&h| h == 0) {
            return Err(format!("hidden size {h} is not allowed: at least 1"));
        }
        Ok(())
    }

    fn check_sobol(&self) -> Result<(), String> {
        if !self.topup.hidden.is_empty() && self.topup.sobol == 0 {
            return Err("topup.sobol = 0: a topped-up design needs at least 1 Sobol point".into());
        }
        Ok(())
    }

    /// Noisy copies in `[window_noise]` and `[[signals]]` only, where they are checked as the
    /// trainer checks them.
    fn check_noise(&self) -> Result<(), String> {
        for (name, section) in [("window", &self.window), ("topup", &self.topup)] {
            if !section.noise_percent.is_empty()
                || section.noise_copies.is_some()
                || section.noise_every_epoch.is_some()
                || section.noise_level_input.is_some()
            {
                return Err(format!(
                    "{name}.noise_percent/noise_copies/noise_every_epoch/noise_level_input: only \
                     [window_noise] and [[signals]] entries train on noisy copies"
                ));
            }
        }
        if !self.window_noise.hidden.is_empty() && self.window_noise.noise_percent.is_empty() {
            return Err(
                "window_noise.noise_percent is empty: name the noise levels (% of the signal's \
                 RMS) of its noisy copies"
                    .into(),
            );
        }
        // [window] and [topup] have no copies (refused above), so only their absence is checked.
        for (name, section) in self.extras() {
            if section.hidden.is_empty() {
                continue;
            }
            if let Some(noise) = self.noise_of(section) {
                noise
                    .validate()
                    .map_err(|e| format!("{name}.noise_percent/noise_copies: {e}"))?;
            } else if section.noise_copies.is_some()
                || section.noise_every_epoch.is_some()
                || section.noise_level_input.is_some()
            {
                return Err(format!(
                    "{name}.noise_copies/noise_every_epoch/noise_level_input without \
                     noise_percent: name the noise levels of the copies"
                ));
            }
        }
        Ok(())
    }

    /// The noisy copies a section's networks train on, seeded by `[training]`'s seed.
    pub(super) fn noise_of(&self, section: &ExtraSection) -> Option<NoiseAugmentation> {
        (!section.noise_percent.is_empty()).then(|| NoiseAugmentation {
            percents: section.noise_percent.clone(),
            copies: section.noise_copies.unwrap_or(1),
            seed: self.training.seed,
            every_epoch: section.noise_every_epoch.unwrap_or(false),
            level_input: section.noise_level_input.unwrap_or(false),
        })
    }

    fn check_weight_decays(&self) -> Result<(), String> {
        let t = &self.training;
        let decays = self
            .extras()
            .into_iter()
            .map(|(name, x)| (name, x.weight_decay));
        for (name, decay) in [("training".to_string(), Some(t.weight_decay))]
            .into_iter()
            .chain(decays)
        {
            let Some(decay) = decay else { continue };
            if !(decay.is_finite() && decay >= 0.0) {
                return Err(format!(
                    "{name}.weight_decay = {decay}: must be finite and >= 0"
                ));
            }
            if decay != 0.0 && t.method != MethodKind::Lm {
                return Err(format!(
                    "{name}.weight_decay = {decay} applies to method = \"lm\" only"
                ));
            }
        }
        Ok(())
    }

    /// `jtj` and `solve`, which only LM reads, left at their defaults for the other methods.
    fn check_lm_forms(&self) -> Result<(), String> {
        let t = &self.training;
        if t.method == MethodKind::Lm {
            return Ok(());
        }
        let extras = self.extras();
        let mut forms = extras.iter().filter_map(|(_, x)| x.jtj).chain([t.jtj]);
        if forms.any(|f| f != JtjForm::default()) {
            return Err(
                "jtj applies to method = \"lm\" only (leave it out or set \"structured\")".into(),
            );
        }
        let mut solves = extras.iter().filter_map(|(_, x)| x.solve).chain([t.solve]);
        if solves.any(|s| s != SolveKind::Cholesky) {
            return Err("solve applies to method = \"lm\" only (leave it out)".into());
        }
        Ok(())
    }

    fn check_curvature(&self) -> Result<(), String> {
        let t = &self.training;
        let curvatures = [("training".to_string(), t.curvature_samples)]
            .into_iter()
            .chain(
                self.extras()
                    .into_iter()
                    .map(|(name, x)| (name, x.curvature_samples)),
            );
        for (name, curvature) in curvatures {
            match curvature.map(CurvatureSamples::count) {
                Some(Some(0)) => {
                    return Err(format!(
                        "{name}.curvature_samples = 0: at least 1 signal, or \"all\""
                    ));
                }
                Some(Some(_)) if t.method != MethodKind::Lm => {
                    return Err(format!(
                        "{name}.curvature_samples applies to method = \"lm\" only"
                    ));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// One finite, positive scale per fault of the case.
    fn check_error_scales(&self) -> Result<(), String> {
        let faults = self
            .design()
            .map(|d| d.faults().len())
            .map_err(|e| e.to_string())?;
        for (name, section) in self.extras() {
            let Some(scales) = &section.error_scales else {
                continue;
            };
            if scales.len() != faults {
                return Err(format!(
                    "{name}.error_scales has {} scales: one per fault of the case ({faults})",
                    scales.len()
                ));
            }
            if let Some(s) = scales.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
                return Err(format!(
                    "{name}.error_scales: {s} is not a finite scale > 0"
                ));
            }
        }
        Ok(())
    }

    fn check_epochs(&self) -> Result<(), String> {
        let extras = self.extras();
        if self.training.max_epochs == 0 {
            return Err("training.max_epochs must be at least 1".into());
        }
        if let Some((name, _)) = extras.iter().find(|(_, x)| x.max_epochs == Some(0)) {
            return Err(format!("{name}.max_epochs must be at least 1"));
        }
        Ok(())
    }

    fn check_evaluation(&self) -> Result<(), String> {
        if self.evaluation.tests == 0 {
            return Err("evaluation.tests must be at least 1".into());
        }
        if let Some(v) = self
            .evaluation
            .noise_percent
            .iter()
            .find(|v| !(v.is_finite() && **v >= 0.0))
        {
            return Err(format!(
                "evaluation.noise_percent {v}: levels must be finite and >= 0"
            ));
        }
        Ok(())
    }

    /// Every run the study plans, checked as the trainer will check it, so that a bad
    /// `val_fraction` or `max_fail` is refused now, not after the databases are built.
    fn check_plans(&self) -> Result<(), String> {
        let plans = self.networks();
        for (i, plan) in plans.iter().enumerate() {
            if let Err(e) = self.train_config(plan).validate() {
                return Err(format!("the network {} of [training]: {e}", plan.label));
            }
            let earlier = &plans[..i];
            if earlier.iter().any(|p| p.label == plan.label) {
                return Err(format!(
                    "two networks are labelled {}: rename the [[signals]] entry",
                    plan.label
                ));
            }
            let key = plan.database.key();
            if earlier
                .iter()
                .any(|p| p.database.key() == key && p.database != plan.database)
            {
                return Err(format!(
                    "two different databases would be {key}: give the sections topping up \
                     that signal the same sobol"
                ));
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

    /// The trainer's configuration of one planned network.
    pub(super) fn train_config(&self, plan: &NetworkPlan) -> TrainConfig {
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
            input_pca: plan.input_pca,
            error_scales: plan.error_scales.clone(),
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
        let window = |section: &ExtraSection| DatabasePlan {
            topup_sobol: section.sobol,
            ..DatabasePlan::of(Sampling::Window)
        };
        plans.extend(self.plans(&self.window, "-window", window(&self.window)));
        let window_noise = window(&self.window_noise);
        plans.extend(self.plans(&self.window_noise, "-window-noise", window_noise));
        plans.extend(self.plans(&self.topup, "-topup", topped_up));
        for entry in &self.signals {
            let (Some(name), Some(sampling)) = (&entry.name, entry.sampling) else {
                continue; // refused by the validation
            };
            let database = DatabasePlan {
                sampling,
                channels: match entry.channels.is_empty() {
                    true => vec![Channel::I],
                    false => entry.channels.clone(),
                },
                dt_sample: entry.dt_sample,
                topup_sobol: entry.sobol,
            };
            plans.extend(self.plans(entry, &format!("-{name}"), database));
        }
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
                database: database.clone(),
                weight_decay: section.weight_decay.unwrap_or(t.weight_decay),
                max_epochs: section.max_epochs.unwrap_or(t.max_epochs),
                jtj: section.jtj.unwrap_or(t.jtj),
                curvature_samples: section
                    .curvature_samples
                    .or(t.curvature_samples)
                    .and_then(CurvatureSamples::count),
                solve: section.solve.unwrap_or(t.solve),
                input_pca: section
                    .input_pca
                    .or(t.input_pca)
                    .filter(|&fraction| fraction != 0.0),
                noise: self.noise_of(section),
                error_scales: section.error_scales.clone(),
            })
            .collect()
    }
}

/// The database a network trains on: the study's design, or the design topped up, simulated
/// into the signal it names.
#[derive(Debug, Clone, PartialEq)]
pub struct DatabasePlan {
    /// Sampling of its signals.
    pub sampling: Sampling,
    /// Its channels, concatenated in this order.
    pub channels: Vec<Channel>,
    /// Its sample period, s (`None`: the model's default).
    pub dt_sample: Option<f64>,
    /// Sobol points appended to the design (0: the design as it is).
    pub topup_sobol: u64,
}

impl DatabasePlan {
    /// The study's design at `sampling`, the current `i` alone at the default period.
    pub fn of(sampling: Sampling) -> Self {
        Self {
            sampling,
            channels: vec![Channel::I],
            dt_sample: None,
            topup_sobol: 0,
        }
    }

    /// Its signal's key: the sampling, then the channels unless `i` alone (`hall-i+omega_m`),
    /// then the period unless the default (`window-i-1ms`). Networks of one signal are tested
    /// on the same signals.
    pub fn signal_key(&self) -> String {
        let mut key = self.sampling.as_str().to_string();
        if self.channels != [Channel::I] {
            let names: Vec<&str> = self.channels.iter().map(|c| c.name()).collect();
            key.push_str(&format!("-{}", names.join("+")));
        }
        if let Some(dt) = self.dt_sample {
            key.push_str(&format!("-{}ms", dt * 1e3));
        }
        key
    }

    /// Its key in `run.json`'s `databases`: the signal's key, with `-topup` for a topped-up
    /// design.
    pub fn key(&self) -> String {
        match self.topup_sobol {
            0 => self.signal_key(),
            _ => format!("{}-topup", self.signal_key()),
        }
    }

    /// The simulator parameters of its signals.
    pub fn params(&self) -> Params {
        let defaults = Params::default();
        Params {
            dt_sample: self.dt_sample.unwrap_or(defaults.dt_sample),
            ..defaults
        }
    }

    /// The design it simulates.
    pub(super) fn design(&self, design: &Design) -> Result<Design, ReproduceError> {
        Ok(match self.topup_sobol {
            0 => design.clone(),
            n => design.topped_up(n)?,
        })
    }
}

/// One network of a study.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkPlan {
    /// Its key in `results.json`: the hidden size, with `-window` for window-mean networks,
    /// `-window-noise` for those also trained on noisy copies and `-topup` for those on the
    /// topped-up design.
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
    /// The principal-component input processing (`None`: the inputs as they are).
    pub input_pca: Option<f64>,
    /// The noisy copies of its signals it also trains on (`None`: the clean signals only).
    pub noise: Option<NoiseAugmentation>,
    /// Its balanced output errors' scales (`None`: every fault weighed by its range).
    pub error_scales: Option<Vec<f64>>,
}

/// The noise of the identifiability analysis, % of the signal's RMS.
pub const BOUND_NOISE_PERCENT: f64 = 1.0;
/// Its random fault vectors unless `[evaluation] bound_points` says otherwise.
pub const BOUND_POINTS: usize = 200;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reproduce::trainer_words;
    use ema_nn::LmSolve;
    use ema_sim::Channel;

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
        assert_eq!(
            labels,
            ["40", "60", "80", "80-window", "80-window-noise", "80-topup"]
        );
        // The paper's networks are plain trainlm; the window ones have their own penalty and cap.
        let decays: Vec<f64> = plans.iter().map(|n| n.weight_decay).collect();
        assert_eq!(decays, [0.0, 0.0, 0.0, 3e-3, 3e-3, 0.0]);
        let epochs: Vec<usize> = plans.iter().map(|n| n.max_epochs).collect();
        assert_eq!(epochs, [40, 40, 40, 100, 150, 25]);
        let jtj: Vec<JtjForm> = plans.iter().map(|n| n.jtj).collect();
        use JtjForm::{Adaptive, Structured, StructuredMixed};
        assert_eq!(
            jtj,
            [
                StructuredMixed,
                StructuredMixed,
                StructuredMixed,
                Structured,
                Adaptive,
                StructuredMixed
            ]
        );
        let keys: Vec<String> = plans.iter().map(|n| n.database.key()).collect();
        assert_eq!(
            keys,
            [
                "point",
                "point",
                "point",
                "window",
                "window-topup",
                "point-topup"
            ]
        );
        // The noise network is tested on the window network's signals, its errors balanced.
        assert_eq!(plans[4].database.signal_key(), "window");
        let scales: Vec<Option<usize>> = plans
            .iter()
            .map(|n| n.error_scales.as_ref().map(Vec::len))
            .collect();
        assert_eq!(scales, [None, None, None, None, Some(5), None]);
        let curvature: Vec<Option<usize>> = plans.iter().map(|n| n.curvature_samples).collect();
        assert_eq!(curvature, [None, None, None, None, Some(16_384), None]);
        // Only the noise network trains on noisy copies: 4 per level, seeded by the training.
        let noise = NoiseAugmentation {
            percents: vec![0.5, 1.0],
            copies: 4,
            seed: c.training.seed,
            every_epoch: false,
            level_input: false,
        };
        let noises: Vec<Option<&NoiseAugmentation>> =
            plans.iter().map(|n| n.noise.as_ref()).collect();
        assert_eq!(noises, [None, None, None, None, Some(&noise), None]);
        for (plan, sobol) in [(&plans[4], 65_536), (&plans[5], 16_384)] {
            let topped = plan.database.design(&c.design().unwrap()).unwrap();
            assert_eq!(topped.len(), 6_125 + sobol);
        }
    }

    #[test]
    fn noisy_copies_belong_to_window_noise_and_are_checked_as_the_trainer_checks_them() {
        let c = ReproduceConfig::embedded();
        let plan = &c.networks()[4];
        let words = trainer_words(&c.train_config(plan), plan.noise.as_ref());
        assert!(
            words.contains("every signal also 4 times with noise at 0.5 % and 1 % of its RMS"),
            "{words}"
        );
        for (from, to, complaint) in [
            (
                "[window]\n",
                "[window]\nnoise_percent = [1.0]\n",
                "window.noise_percent/noise_copies/noise_every_epoch/noise_level_input: only",
            ),
            (
                "[window]\n",
                "[window]\nnoise_every_epoch = true\n",
                "window.noise_percent/noise_copies/noise_every_epoch/noise_level_input: only",
            ),
            (
                "[topup]\n",
                "[topup]\nnoise_copies = 2\n",
                "topup.noise_percent/noise_copies/noise_every_epoch/noise_level_input: only",
            ),
            (
                "noise_percent = [0.5, 1.0]",
                "noise_percent = []",
                "window_noise.noise_percent is empty",
            ),
            (
                "noise_percent = [0.5, 1.0]",
                "noise_percent = [0.5, -1.0]",
                "window_noise.noise_percent/noise_copies: noise levels [0.5, -1.0]",
            ),
            (
                "noise_copies = 4",
                "noise_copies = 0",
                "window_noise.noise_percent/noise_copies: 0 copies",
            ),
        ] {
            assert!(DEFAULT_CONFIG.contains(from), "{from}");
            let bad = DEFAULT_CONFIG.replacen(from, to, 1);
            assert!(refusal(&bad).contains(complaint), "{to}: {}", refusal(&bad));
        }
        // Without networks the section's levels are not needed.
        let none = DEFAULT_CONFIG
            .replace(
                "hidden = [80]\nsobol = 65536\nnoise_percent = [0.5, 1.0]\n",
                "hidden = []\n",
            )
            .replace("network = \"80-window-noise\"", "network = \"80-window\"");
        let c = ReproduceConfig::from_toml(&none, "t").unwrap();
        assert!(c.networks().iter().all(|n| n.noise.is_none()));
        // The level input goes with the copies, into the plan and the report's words.
        let with_level = DEFAULT_CONFIG.replacen(
            "noise_percent = [0.5, 1.0]\n",
            "noise_percent = [0.5, 1.0]\nnoise_level_input = true\n",
            1,
        );
        let c = ReproduceConfig::from_toml(&with_level, "t").unwrap();
        let plan = &c.networks()[4];
        assert!(plan.noise.as_ref().is_some_and(|n| n.level_input));
        let words = trainer_words(&c.train_config(plan), plan.noise.as_ref());
        assert!(words.contains("the noise level one more input"), "{words}");
        // Clean copies (level 0, listed as often as they should weigh) are counted in words.
        let weighted = with_level.replacen(
            "noise_percent = [0.5, 1.0]",
            "noise_percent = [0.0, 0.0, 0.5, 1.0]",
            1,
        );
        let c = ReproduceConfig::from_toml(&weighted, "t").unwrap();
        let plan = &c.networks()[4];
        let words = trainer_words(&c.train_config(plan), plan.noise.as_ref());
        assert!(
            words.contains(
                "every signal also 8 times clean, 4 times with noise at 0.5 %, 4 times with noise at 1 % of its RMS"
            ),
            "{words}"
        );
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
    }

    #[test]
    fn the_complete_signal_study_has_the_simple_ones_signals_at_the_papers_size() {
        let simple = ReproduceConfig::embedded_signals().networks();
        let c = ReproduceConfig::embedded_signals_complete();
        let plans = c.networks();
        // The same networks; the complete study trains its cheapest entries first.
        let labels = |p: &[NetworkPlan]| -> Vec<String> {
            let mut labels: Vec<String> = p
                .iter()
                .map(|n| format!("{} {}", n.label, n.database.signal_key()))
                .collect();
            labels.sort();
            labels
        };
        assert_eq!(labels(&plans), labels(&simple));
        assert_eq!(c.case, Case::Complete);
        let plan = |label: &str| plans.iter().find(|n| n.label == label).unwrap();
        let topped = plan("80-hall_topup").database.design(&c.design().unwrap());
        assert_eq!(topped.unwrap().len(), 790_625 + 262_144);
        // At 751,094 training signals the curvature is sub-sampled for every network.
        assert!(plans.iter().all(|n| n.curvature_samples == Some(16_384)
            && n.jtj == JtjForm::Adaptive
            && n.weight_decay == 3e-3
            && n.max_epochs == 100));
        let noise = plan("80-hall_noise").noise.as_ref().unwrap();
        assert_eq!(
            (noise.percents.as_slice(), noise.copies),
            (&[0.5, 1.0][..], 1)
        );
    }

    #[test]
    fn the_signal_study_trains_one_network_per_signal_alike() {
        let c = ReproduceConfig::embedded_signals();
        let plans = c.networks();
        let labels: Vec<&str> = plans.iter().map(|n| n.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "80",
                "80-window",
                "80-abc",
                "80-abc_rms",
                "80-omega",
                "80-1ms",
                "80-hall",
                "80-hall_topup",
                "80-hall_noise",
                "80-point_topup",
                "80-window_topup",
                "80-abc_topup",
                "80-abc_rms_topup",
                "80-omega_topup",
                "80-1ms_topup"
            ]
        );
        let signals: Vec<String> = plans.iter().map(|n| n.database.signal_key()).collect();
        assert_eq!(
            signals,
            [
                "point",
                "window",
                "window-i_a+i_b+i_c",
                "window_rms-i_a+i_b+i_c",
                "window-i+omega_m",
                "window-1ms",
                "hall-i+omega_m",
                "hall-i+omega_m",
                "hall-i+omega_m",
                "point",
                "window",
                "window-i_a+i_b+i_c",
                "window_rms-i_a+i_b+i_c",
                "window-i+omega_m",
                "window-1ms"
            ]
        );
        // The noise network shares the hall database; the topped-up one has its own.
        let keys: Vec<String> = plans.iter().map(|n| n.database.key()).collect();
        assert_eq!(keys[6], keys[8]);
        assert_eq!(keys[7], "hall-i+omega_m-topup");
        assert_eq!(plans[5].database.params().dt_sample, 0.001);
        assert_eq!(plans[6].database.params(), Params::default());
        let topped = plans[7].database.design(&c.design().unwrap()).unwrap();
        assert_eq!(topped.len(), 6_125 + 16_384);
        // Every network is trained alike but for its inputs' processing and the noise one.
        assert!(
            plans
                .iter()
                .all(|n| n.weight_decay == 3e-3 && n.max_epochs == 60)
        );
        assert!(
            plans[..8]
                .iter()
                .all(|n| n.jtj == JtjForm::Structured && n.noise.is_none())
        );
        assert_eq!(plans[2].input_pca, Some(1e-4));
        assert_eq!(plans[6].input_pca, None);
        // Every other signal topped up too, each with its own database and inputs' processing,
        // trained alike.
        for (plain, topped) in (0..6).zip(9..15) {
            let (p, t) = (&plans[plain], &plans[topped]);
            assert_eq!(t.database.key(), format!("{}-topup", p.database.key()));
            assert_eq!(
                t.database.design(&c.design().unwrap()).unwrap().len(),
                22_509
            );
            assert_eq!(t.input_pca, p.input_pca);
            assert_eq!(
                (t.curvature_samples, t.solve, t.jtj, t.noise.is_none()),
                (None, SolveKind::Pcg, JtjForm::Structured, true)
            );
        }
        let noise = plans[8].noise.as_ref().unwrap();
        assert_eq!(
            (noise.percents.as_slice(), noise.copies),
            (&[0.5, 1.0][..], 4)
        );
        // What it was understood as, written to config.toml, reads back the same.
        let text = toml::to_string_pretty(&c).unwrap();
        assert_eq!(ReproduceConfig::from_toml(&text, "written").unwrap(), c);
    }

    #[test]
    fn a_signal_entry_names_its_signal_and_only_entries_do() {
        let entry = "[[signals]]\nname = \"hall\"\nsampling = \"hall\"\nchannels = [\"i\", \"omega_m\"]\nhidden = [80]\n";
        // The entry goes before [evaluation], whose keys would otherwise fall into it.
        let study =
            |entry: &str| DEFAULT_CONFIG.replace("[evaluation]", &format!("{entry}\n[evaluation]"));
        let c = ReproduceConfig::from_toml(&study(entry), "t").unwrap();
        let hall = c.networks().pop().unwrap();
        assert_eq!(hall.label, "80-hall");
        assert_eq!(hall.database.channels, [Channel::I, Channel::OmegaM]);
        for (from, to, complaint) in [
            ("name = \"hall\"\n", "", "signals[0] has no name"),
            (
                "name = \"hall\"",
                "name = \"h all\"",
                "signals name \"h all\": use letters",
            ),
            (
                "sampling = \"hall\"\n",
                "",
                "signals \"hall\" has no sampling: one of point",
            ),
            (
                "hidden = [80]",
                "hidden = []",
                "signals \"hall\".hidden is empty",
            ),
            (
                "\"omega_m\"]",
                "\"omega_m\", \"i\"]",
                "signals \"hall\".channels lists i twice",
            ),
            (
                "hidden = [80]",
                "hidden = [80]\ndt_sample = 0.0013",
                "signals \"hall\".dt_sample = 0.0013",
            ),
            (
                "hidden = [80]",
                "hidden = [80]\nnoise_copies = 2",
                "signals \"hall\".noise_copies/noise_every_epoch/noise_level_input without",
            ),
            (
                "name = \"hall\"",
                "name = \"window\"",
                "two networks are labelled 80-window",
            ),
        ] {
            assert!(entry.contains(from), "{from}");
            let bad = study(&entry.replacen(from, to, 1));
            assert!(refusal(&bad).contains(complaint), "{to}: {}", refusal(&bad));
        }
        let twice = study(&format!("{entry}\n{entry}"));
        assert!(refusal(&twice).contains("signals name \"hall\" is used twice"));
        let bad = DEFAULT_CONFIG.replace("[window]\n", "[window]\nchannels = [\"i_a\"]\n");
        assert!(
            refusal(&bad).contains("window.name/sampling/channels/dt_sample: only [[signals]]")
        );
        // Two topped-up databases of one signal would share a file name.
        let topped = entry.replace("hidden = [80]", "hidden = [80]\nsobol = 64");
        let other = topped
            .replace("\"hall\"\ns", "\"hall2\"\ns")
            .replace("sobol = 64", "sobol = 32");
        let bad = study(&format!("{topped}\n{other}"));
        assert!(
            refusal(&bad).contains("two different databases would be hall-i+omega_m-topup"),
            "{}",
            refusal(&bad)
        );
    }

    #[test]
    fn curvature_samples_is_a_count_or_all_and_sections_inherit_it() {
        let text = DEFAULT_CONFIG
            .replace("[window]\n", "[window]\ncurvature_samples = \"all\"\n")
            .replace("jtj = \"structured_mixed\"", "curvature_samples = 2048");
        let c = ReproduceConfig::from_toml(&text, "t").unwrap();
        let m: Vec<Option<usize>> = c.networks().iter().map(|n| n.curvature_samples).collect();
        assert_eq!(
            m,
            [
                Some(2048),
                Some(2048),
                Some(2048),
                None,
                Some(16_384),
                Some(2048)
            ]
        );
        let Method::Lm(lm) = c.train_config(&c.networks()[0]).method else {
            panic!("lm")
        };
        assert_eq!(lm.curvature_samples, Some(2048));
        assert!(
            trainer_words(&c.train_config(&c.networks()[0]), None).contains("2048 random signals")
        );
    }

    #[test]
    fn the_prognosis_section_names_one_of_the_studys_networks() {
        let p = ReproduceConfig::embedded().prognosis.unwrap();
        assert_eq!(p.network, "80-window-noise");
        assert_eq!(p.laws.len(), 3);
        for (from, to, complaint) in [
            (
                "network = \"80-window-noise\"",
                "network = \"90\"",
                "not one of the study's networks",
            ),
            (
                "scenarios = 50 ",
                "scenarios = 0 ",
                "prognosis.scenarios = 0",
            ),
            ("cycles = 200 ", "cycles = 5 ", "prognosis.cycles = 5"),
            (
                "laws = [\"linear\", \"exponential\", \"power\"]",
                "laws = []",
                "prognosis.laws is empty",
            ),
            (
                "noise_percent = 0.5 ",
                "noise_percent = -1.0 ",
                "prognosis.noise_percent = -1",
            ),
        ] {
            assert!(DEFAULT_CONFIG.contains(from), "{from}");
            let bad = DEFAULT_CONFIG.replace(from, to);
            assert!(refusal(&bad).contains(complaint), "{to}: {}", refusal(&bad));
        }
        let without = &DEFAULT_CONFIG[..DEFAULT_CONFIG.find("[prognosis]").unwrap()];
        assert!(
            ReproduceConfig::from_toml(without, "t")
                .unwrap()
                .prognosis
                .is_none()
        );
    }

    #[test]
    fn the_solve_is_chosen_per_section() {
        // The embedded study solves the window network's steps by CG, the others by Cholesky.
        let c = ReproduceConfig::from_toml(DEFAULT_CONFIG, "t").unwrap();
        let solves: Vec<SolveKind> = c.networks().iter().map(|n| n.solve).collect();
        use SolveKind::{Cholesky, Pcg};
        assert_eq!(
            solves,
            [Cholesky, Cholesky, Cholesky, Pcg, Cholesky, Cholesky]
        );
        let window = c.train_config(&c.networks()[3]);
        let Method::Lm(lm) = &window.method else {
            panic!("lm")
        };
        assert_eq!(lm.solve, LmSolve::PCG);
        assert!(trainer_words(&window, None).contains("further damping trials by CG"));
        let bad = DEFAULT_CONFIG
            .replace("method = \"lm\"", "method = \"adam\"")
            .replace("jtj = \"structured_mixed\"", "solve = \"pcg\"")
            .replace("jtj = \"structured\"", "")
            .replace("jtj = \"adaptive\"", "")
            .replace("weight_decay = 3e-3", "");
        assert!(
            refusal(&bad).contains("solve applies to method"),
            "{}",
            refusal(&bad)
        );
    }

    #[test]
    fn error_scales_reach_their_sections_networks_one_per_fault() {
        let scales = "error_scales = [0.002, 0.003, 0.013, 0.01, 0.013]\n";
        let c = ReproduceConfig::from_toml(
            &DEFAULT_CONFIG.replace("[window]\n", &format!("[window]\n{scales}")),
            "t",
        )
        .unwrap();
        for plan in c.networks() {
            let expected = match plan.label.as_str() {
                "80-window" => Some(vec![0.002, 0.003, 0.013, 0.01, 0.013]),
                "80-window-noise" => c.window_noise.error_scales.clone(),
                _ => None,
            };
            let label = &plan.label;
            assert_eq!(c.train_config(&plan).error_scales, expected, "{label}");
        }
        let four = "error_scales = [0.002, 0.003, 0.013, 0.01]\n";
        let bad = DEFAULT_CONFIG.replace("[window]\n", &format!("[window]\n{four}"));
        assert!(
            refusal(&bad)
                .contains("window.error_scales has 4 scales: one per fault of the case (5)"),
            "{}",
            refusal(&bad)
        );
        let negative = "error_scales = [0.002, -0.003, 0.013, 0.01, 0.013]\n";
        let bad = DEFAULT_CONFIG.replace("[topup]\n", &format!("[topup]\n{negative}"));
        assert!(refusal(&bad).contains("topup.error_scales: -0.003 is not a finite scale > 0"));
    }

    #[test]
    fn the_window_sections_may_top_the_design_up() {
        // The embedded noise network trains on the topped-up window means.
        let c = ReproduceConfig::embedded();
        let plans = c.networks();
        let database = |plans: &[NetworkPlan], label: &str| {
            let plan = plans.iter().find(|p| p.label == label).unwrap();
            (plan.database.key(), plan.database.signal_key())
        };
        // Tested on the same signals as the window network, trained on a database of its own.
        assert_eq!(
            database(&plans, "80-window"),
            ("window".into(), "window".into())
        );
        assert_eq!(
            database(&plans, "80-window-noise"),
            ("window-topup".into(), "window".into())
        );
        // [window] may top up too: with the same points the two share the database, with
        // others they are refused.
        let same = DEFAULT_CONFIG.replace("[window]\n", "[window]\nsobol = 65536\n");
        let plans = ReproduceConfig::from_toml(&same, "t").unwrap().networks();
        assert_eq!(database(&plans, "80-window").0, "window-topup");
        let other = DEFAULT_CONFIG.replace("[window]\n", "[window]\nsobol = 32\n");
        assert!(refusal(&other).contains("two different databases would be window-topup"));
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
            .replace("jtj = \"structured\"", "")
            .replace("jtj = \"adaptive\"", "")
            .replace("solve = \"pcg\"", "");
        assert!(refusal(&bad).contains("training.curvature_samples applies to method"));
        let bad = DEFAULT_CONFIG.replace("val_fraction = 0.05", "val_fraction = 0.9");
        assert!(refusal(&bad).contains("val_fraction"), "{}", refusal(&bad));
        let bad = DEFAULT_CONFIG.replace("tests = 100", "tests = 100\ntypo = 1");
        assert!(refusal(&bad).contains("typo"));
    }
}
