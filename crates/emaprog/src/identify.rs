//! Identification of k from one measured signal — by the network or by a model-based fit — and
//! the report of it: the object `emaprog identify --json` prints and the Python binding's
//! `Model.identify` returns, built here once for both.

use crate::calibration::{Calibration, CalibrationError, Intervals, check_level};
use crate::evaluate::{EstimateError, Estimator, call_times_us};
use crate::fault_box::{BoxError, FaultBox};
use crate::health::Zone;
use crate::model_based::{IdentifyError, IdentifyMethod, ModelBasedEstimator, RefineParams};
use crate::network::{NetError, Network};
use crate::signal::{SignalError, SignalSpec, read_signal};
use crate::stats::Spread;
use crate::warnings::{Warning, estimate_warnings, input_warnings};
use ema_sim::{Channel, K_NAMES, K_NOMINAL, MODEL_VERSION, Simulator};
use serde_json::{Map, Value, json};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// The box a model-based fit searches when neither the caller nor a network gives one.
pub const DEFAULT_BOX: (f64, f64) = (0.25, 0.75);

/// How to identify: the settings of `emaprog identify`, with its defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyOptions {
    /// The network, a metaheuristic over the simulator, or the network refined by LM on k.
    pub method: IdentifyMethod,
    /// Faults a model-based fit searches (0-based, k1 = 0) [default: the network's, else all].
    pub faults: Option<Vec<usize>>,
    /// One search interval for every fault [default: the network's training box, each fault
    /// with its own interval; without a network, [`DEFAULT_BOX`]].
    pub search_box: Option<(f64, f64)>,
    /// Simulations allowed per fit [default: [`IdentifyMethod::default_budget`]].
    pub budget: Option<usize>,
    /// Seed of the metaheuristics and of the refinement's restarts.
    pub seed: u64,
    /// net+refine keeps its fit only if the RMS residual is at most this fraction of the
    /// signal's RMS [default: [`RefineParams::fit_tolerance_for_noise`] of `noise_percent`].
    pub fit_tolerance: Option<f64>,
    /// Calls of the network whose median time is the reported latency.
    pub latency_repeats: usize,
    /// Central probability of the network's intervals.
    pub level: f64,
    /// The signal's measurement noise, % of its RMS, the intervals are for [default: the
    /// calibration's smallest level].
    pub noise_percent: Option<f64>,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            method: IdentifyMethod::Net,
            faults: None,
            search_box: None,
            budget: None,
            seed: 0,
            fit_tolerance: None,
            latency_repeats: 1000,
            level: 0.9,
            noise_percent: None,
        }
    }
}

/// Why no identification could be made.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyFailure {
    /// A method that needs the network, asked without one.
    #[error("method {method} needs a trained network")]
    NeedsNetwork {
        /// The method's name.
        method: &'static str,
    },
    /// A model-based fit asked of a network that reads other channels than the pair current.
    #[error(
        "method {method}: model-based identification fits the pair current i alone, and this network reads {channels}"
    )]
    OtherChannels {
        /// The method's name.
        method: &'static str,
        /// The network's channels.
        channels: String,
    },
    /// The network's training parameters no longer build a simulator.
    #[error(transparent)]
    Network(#[from] NetError),
    /// A bad search box.
    #[error("search box: {0}")]
    Box(#[from] BoxError),
    /// The signal file could not be read or does not fit the network.
    #[error(transparent)]
    Signal(#[from] SignalError),
    /// A signal of the wrong length.
    #[error("the signal has {got} samples; this network reads {expected} ({channels})")]
    SignalLength {
        /// Samples given.
        got: usize,
        /// Samples the network reads.
        expected: usize,
        /// The channels they are made of.
        channels: String,
    },
    /// A sample that is NaN or infinite.
    #[error("sample {index} of the signal is not finite ({value})")]
    NotFinite {
        /// 0-based index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The network refused the signal.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// The model-based fit could not run.
    #[error(transparent)]
    ModelBased(#[from] IdentifyError),
    /// The intervals could not be made at the level or noise asked for.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
}

/// The identification set up once: the simulator the signal must come from, the faults and the
/// box a fit searches. Identifies any number of signals.
pub struct Identifier<'a> {
    /// The network, at the declared noise level if it reads the level.
    network: Option<Cow<'a, Network>>,
    calibration: Option<&'a Calibration>,
    options: IdentifyOptions,
    sim: Simulator,
    indices: Vec<usize>,
    search_box: FaultBox,
}

impl<'a> Identifier<'a> {
    /// Checks `options` against the network (or its absence).
    pub fn new(
        network: Option<&'a Network>,
        options: IdentifyOptions,
    ) -> Result<Self, IdentifyFailure> {
        let method = options.method;
        if matches!(method, IdentifyMethod::Net | IdentifyMethod::NetRefine) && network.is_none() {
            return Err(IdentifyFailure::NeedsNetwork {
                method: method.as_str(),
            });
        }
        let sim = match network {
            Some(net) => net.simulator()?,
            None => Simulator::nominal(),
        };
        let indices = match (&options.faults, network) {
            (Some(list), _) => list.clone(),
            (None, Some(net)) => net.fault_indices().to_vec(),
            (None, None) => (0..K_NAMES.len()).collect(),
        };
        let trained = network.and_then(|net| net.training_box().restricted_to(&indices));
        let search_box = match (options.search_box, trained) {
            (Some((lo, hi)), _) => FaultBox::uniform(&indices, lo, hi)?,
            (None, Some(trained)) => trained,
            (None, None) => FaultBox::uniform(&indices, DEFAULT_BOX.0, DEFAULT_BOX.1)?,
        };
        let channels = network.map_or(&[Channel::I][..], |n| n.channels());
        if channels != [Channel::I] && method != IdentifyMethod::Net {
            return Err(IdentifyFailure::OtherChannels {
                method: method.as_str(),
                channels: Channel::join(channels),
            });
        }
        check_level(options.level)?;
        let network = network
            .map(|net| net.at_declared_noise(options.noise_percent.or(net.answering_noise_level())))
            .transpose()?;
        Ok(Self {
            network,
            calibration: None,
            options,
            sim,
            indices,
            search_box,
        })
    }

    /// Gives the network's estimates intervals from `calibration` (made for its weights).
    pub fn with_calibration(mut self, calibration: Option<&'a Calibration>) -> Self {
        self.calibration = calibration;
        self
    }

    /// The channels the signal must hold, in order.
    pub fn channels(&self) -> &[Channel] {
        self.network
            .as_deref()
            .map_or(&[Channel::I][..], |n| n.channels())
    }

    /// What a signal file must look like: its samples, their period and sampling, and the
    /// declarations (model, command, sampling, channels) it may make.
    pub fn signal_spec(&self) -> SignalSpec {
        SignalSpec {
            samples: self.sim.n_samples(),
            period: self.sim.params().dt_sample,
            sampling: self.sim.sampling(),
            identity: expected_declarations(&self.sim, self.channels()),
        }
    }

    /// Reads a signal file (CSV or Parquet, samples or a fine trace) and resamples it the way
    /// the network's training data was: the signal [`Self::identify`] takes.
    pub fn read_signal(&self, path: &Path) -> Result<Vec<f64>, IdentifyFailure> {
        let raw = read_signal(path, self.channels())?;
        Ok(raw.resample(&self.signal_spec(), path)?)
    }

    /// Identifies k from `signal` (every channel's samples, channel after channel).
    pub fn identify(&self, signal: &[f64]) -> Result<Report, IdentifyFailure> {
        let expected = self.sim.n_samples() * self.channels().len();
        if signal.len() != expected {
            return Err(IdentifyFailure::SignalLength {
                got: signal.len(),
                expected,
                channels: Channel::join(self.channels()),
            });
        }
        if let Some((index, &value)) = signal.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(IdentifyFailure::NotFinite { index, value });
        }
        let options = &self.options;
        let start = Instant::now();
        let (k, simulations, latency_us) = match (options.method, self.network.as_deref()) {
            (IdentifyMethod::Net, Some(net)) => {
                let k = net.estimate(signal)?;
                let latency = median_latency_us(net, signal, options.latency_repeats);
                (k, None, latency)
            }
            (method, network) => {
                let estimator = ModelBasedEstimator::for_method(
                    method,
                    &self.sim,
                    self.search_box.clone(),
                    options.budget.unwrap_or(method.default_budget()),
                    options.seed,
                    network.map(|n| n as &dyn Estimator),
                    RefineParams {
                        fit_tolerance: options.fit_tolerance.unwrap_or_else(|| {
                            RefineParams::fit_tolerance_for_noise(
                                options.noise_percent.unwrap_or(0.0),
                            )
                        }),
                        ..RefineParams::default()
                    },
                )
                .ok_or(IdentifyFailure::NeedsNetwork {
                    method: method.as_str(),
                })?;
                let found = estimator.identify(signal)?;
                (found.k, Some(found.simulations), found.seconds * 1e6)
            }
        };
        let seconds = start.elapsed().as_secs_f64();
        let names: Vec<&'static str> = match (options.method, self.network.as_deref()) {
            (IdentifyMethod::Net, Some(net)) => net.fault_names(),
            _ => self.indices.iter().map(|&i| K_NAMES[i]).collect(),
        };
        let mut warnings = Vec::new();
        if let Some(net) = self.network.as_deref() {
            warnings.extend(input_warnings(net, signal));
            // The training box applies where the answer is the network's own.
            let training_box = (options.method == IdentifyMethod::Net).then(|| net.training_box());
            warnings.extend(estimate_warnings(&names, &k, training_box.as_ref()));
        } else {
            warnings.extend(estimate_warnings(&names, &k, None));
        }
        let intervals = match options.method {
            IdentifyMethod::Net => self.intervals(&k, &mut warnings)?,
            _ => None,
        };
        Ok(Report {
            method: options.method,
            names,
            k,
            intervals,
            simulations,
            latency_us,
            seconds,
            warnings,
        })
    }
}

impl Identifier<'_> {
    /// The calibrated intervals of the network's estimates `k`, withdrawn from calibration
    /// (`calibrated: false`) when `warnings` already say the signal or the estimate lies outside
    /// what the network was trained on; a warning when there is no calibration or the noise
    /// lies outside it.
    fn intervals(
        &self,
        k: &[f64],
        warnings: &mut Vec<Warning>,
    ) -> Result<Option<Intervals>, IdentifyFailure> {
        let Some(calibration) = self.calibration else {
            warnings.push(Warning::NotCalibrated);
            return Ok(None);
        };
        let mut intervals =
            calibration.intervals(k, self.options.level, self.options.noise_percent)?;
        if !intervals.calibrated {
            warnings.push(Warning::NoiseOutsideCalibration {
                noise_percent: intervals.noise_percent,
                calibrated: calibration.noise_levels(),
            });
        }
        intervals.calibrated &= warnings.is_empty();
        Ok(Some(intervals))
    }
}

/// One identification: k with its health zones, its cost and the reasons not to trust it.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// How k was identified.
    pub method: IdentifyMethod,
    /// The identified faults, in output order.
    pub names: Vec<&'static str>,
    /// Their estimates, one per name.
    pub k: Vec<f64>,
    /// The network's calibrated intervals (`None` without a calibration, or for a fit).
    pub intervals: Option<Intervals>,
    /// Simulations the model-based fit ran (`None` for the network).
    pub simulations: Option<usize>,
    /// The network's median time per estimate (on this thread), or the fit's time, µs.
    pub latency_us: f64,
    /// Wall time of the whole identification, latency measurement included, s.
    pub seconds: f64,
    /// Estimates outside [0, 1] or the training box; samples outside the training range.
    pub warnings: Vec<Warning>,
}

impl Report {
    /// The health zone of each estimate.
    pub fn zones(&self) -> Vec<Zone> {
        self.k.iter().map(|&k| Zone::of(k)).collect()
    }

    /// The object `emaprog identify --json` prints: `method`, `k` and `zone` (by fault name),
    /// `latency_us`, `seconds`, `nominal_others` (whether the faults not identified were taken
    /// as nominal), `warnings`; for the network, its intervals (`interval`, `std`, `level`,
    /// `noise_percent`, `calibrated`); for a model-based fit, `simulations`.
    pub fn to_json(&self) -> Value {
        let mut k = Map::new();
        let mut zones = Map::new();
        for ((name, value), zone) in self.names.iter().zip(&self.k).zip(self.zones()) {
            k.insert(name.to_string(), json!(value));
            zones.insert(name.to_string(), json!(zone.as_str()));
        }
        let mut out = json!({
            "method": self.method.as_str(),
            "k": Value::Object(k),
            "zone": Value::Object(zones),
            "latency_us": self.latency_us,
            "seconds": self.seconds,
            "nominal_others": self.names.len() < K_NOMINAL.len(),
            "warnings": self.warnings.iter().map(Warning::to_json).collect::<Vec<_>>(),
        });
        if let Some(s) = self.simulations {
            out["simulations"] = json!(s);
        }
        if self.method == IdentifyMethod::Net {
            self.add_intervals(&mut out);
        }
        out
    }

    /// `interval` (each k name to `{"lo", "hi"}`), `std`, `level`, `noise_percent` and
    /// `calibrated`; `interval` and `std` null without a calibration.
    fn add_intervals(&self, out: &mut Value) {
        let Some(iv) = &self.intervals else {
            out["interval"] = Value::Null;
            out["std"] = Value::Null;
            return;
        };
        let mut interval = Map::new();
        let mut std = Map::new();
        for (o, name) in self.names.iter().enumerate() {
            interval.insert(name.to_string(), json!({"lo": iv.lo[o], "hi": iv.hi[o]}));
            std.insert(name.to_string(), json!(iv.std[o]));
        }
        out["interval"] = Value::Object(interval);
        out["std"] = Value::Object(std);
        out["level"] = json!(iv.level);
        out["noise_percent"] = json!(iv.noise_percent);
        out["calibrated"] = json!(iv.calibrated);
    }
}

/// The declarations a signal file may make, under the names CSV comments and Parquet metadata use.
fn expected_declarations(sim: &Simulator, channels: &[Channel]) -> BTreeMap<String, String> {
    let mut identity = BTreeMap::new();
    for (keys, value) in [
        (["channels", "emaprog.channels"], Channel::join(channels)),
        (
            ["model", "emaprog.model_version"],
            MODEL_VERSION.to_string(),
        ),
        (["command", "emaprog.command"], sim.command().label()),
        (
            ["sampling", "emaprog.sampling"],
            sim.sampling().as_str().to_string(),
        ),
    ] {
        for key in keys {
            identity.insert(key.to_string(), value.clone());
        }
    }
    identity
}

/// Median latency of `repeats` calls of the estimate on this thread, µs.
fn median_latency_us(estimator: &dyn Estimator, signal: &[f64], repeats: usize) -> f64 {
    let times = call_times_us(estimator, signal, repeats);
    Spread::of(&times).map_or(f64::NAN, |s| s.median)
}
