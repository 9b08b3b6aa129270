//! `import emaprog`: the simulator, the training databases and the trained networks from Python.
//!
//! Everything here is conversion: each function calls the library path the `emaprog` command
//! line calls (`emaprog::simulation`, `emaprog::dataset::Dataset`, `ema_nn::Model::predict_batch`,
//! `emaprog::identify`), so the two give the same numbers. Bad input raises `ValueError` with
//! the library's message; nothing panics on it.

use clap::ValueEnum;
use ema_sim::{Channel, CommandKind, FaultVector, Sampling, fault_index};
use emaprog::calibration::Calibration;
use emaprog::dataset::{Dataset, signal_column_names};
use emaprog::identify::{Identifier, IdentifyOptions};
use emaprog::model_based::IdentifyMethod;
use emaprog::network::Network;
use emaprog::simulation::{Request, simulate as run_simulation};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use std::path::PathBuf;
use std::time::Instant;

/// A `ValueError` carrying the error and each of its causes, each once.
fn value_error(error: impl std::error::Error + 'static) -> PyErr {
    PyValueError::new_err(emaprog::errors::error_chain(&error))
}

/// A name the command line accepts for `T` (`window-rms`), or the library's own spelling
/// (`window_rms`).
fn parse_name<T: ValueEnum>(what: &str, text: &str) -> PyResult<T> {
    T::from_str(text, false)
        .or_else(|_| T::from_str(&text.replace('_', "-"), false))
        .map_err(|_| {
            let names: Vec<String> = T::value_variants()
                .iter()
                .filter_map(|v| v.to_possible_value())
                .map(|v| v.get_name().to_string())
                .collect();
            PyValueError::new_err(format!("{what} {text:?}: allowed are {}", names.join(", ")))
        })
}

/// `k` as eight levels k1..k8, or as a dict of some faults by name (the others nominal).
fn fault_vector(k: &Bound<'_, PyAny>) -> PyResult<FaultVector> {
    if let Ok(named) = k.cast::<PyDict>() {
        let mut indices = Vec::new();
        let mut levels = Vec::new();
        for (name, level) in named.iter() {
            let name: String = name
                .extract()
                .map_err(|_| PyValueError::new_err("k: the keys of a dict are names k1..k8"))?;
            indices.push(fault_index(&name).map_err(value_error)?);
            levels.push(level.extract::<f64>().map_err(|_| {
                PyValueError::new_err(format!("k: {name} = {level}: not a number"))
            })?);
        }
        return FaultVector::with_levels(&indices, &levels).map_err(value_error);
    }
    let values: Vec<f64> = k.extract().map_err(|_| {
        PyValueError::new_err(
            "k: give the eight levels k1..k8 as a sequence of numbers, or a dict of some of them \
             by name ({'k1': 0.3}; the others nominal)",
        )
    })?;
    FaultVector::from_slice(&values).map_err(value_error)
}

/// `channels` as a comma-separated string or a sequence of names.
fn channel_list(channels: &Bound<'_, PyAny>) -> PyResult<Vec<Channel>> {
    if let Ok(text) = channels.cast::<PyString>() {
        return Channel::parse_list(&text.to_cow()?).map_err(value_error);
    }
    let names: Vec<String> = channels.extract().map_err(|_| {
        PyValueError::new_err("channels: give names such as [\"i_a\", \"i_b\"] or \"i_a,i_b\"")
    })?;
    names
        .iter()
        .map(|name| name.parse::<Channel>().map_err(value_error))
        .collect()
}

/// The samples of one simulation: the pair current, or one row per channel when `channels` is
/// given.
///
/// `k` is the eight fault levels k1..k8 in [0, 1] or a dict of some of them (`{"k1": 0.3}`,
/// the others nominal); `command` `step` or `sine`; `sampling` `point`, `window` or
/// `window-rms`; `channels` names among `i`, `i_a`, `i_b`, `i_c`, `theta_u`, `omega_m`;
/// `dt_sample` the sample period in s; `noise` Gaussian noise on the current channels, A.
/// Returns a 1-D array (samples) without `channels`, else a 2-D array (channels × samples).
#[pyfunction]
#[pyo3(signature = (k, command="step", sampling="point", channels=None, dt_sample=None, noise=0.0, seed=0))]
#[allow(clippy::too_many_arguments)]
fn simulate<'py>(
    py: Python<'py>,
    k: &Bound<'py, PyAny>,
    command: &str,
    sampling: &str,
    channels: Option<&Bound<'py, PyAny>>,
    dt_sample: Option<f64>,
    noise: f64,
    seed: u64,
) -> PyResult<Bound<'py, PyAny>> {
    let request = Request {
        k: fault_vector(k)?,
        command: parse_name::<CommandKind>("command", command)?.command(),
        sampling: parse_name::<Sampling>("sampling", sampling)?,
        channels: channels.map_or(Ok(vec![Channel::I]), channel_list)?,
        dt_sample,
        noise,
        seed,
    };
    let simulation = py
        .detach(|| run_simulation(&request))
        .map_err(value_error)?;
    let samples = PyArray1::from_vec(py, simulation.samples);
    Ok(match channels {
        None => samples.into_any(),
        Some(_) => samples
            .reshape([simulation.channels.len(), simulation.sim.n_samples()])?
            .into_any(),
    })
}

/// Reads a training database written by `emaprog dataset generate`: `(X, Y, meta)`.
///
/// `X` is rows × signal width (every channel's samples, channel after channel; A for the
/// currents), `Y` rows × the design's faults (the network's targets), `meta` a dict with
/// `faults` (Y's columns), `channels`, `columns` (X's column names), `sample_times` (s),
/// `index` (each row's design index) and `metadata` (the file's `emaprog.*` key-value pairs).
#[pyfunction]
fn read_dataset<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let data = py.detach(|| Dataset::open(&path)).map_err(value_error)?;
    let rows = data.rows();
    let x = PyArray1::from_slice(py, data.signals()).reshape([rows, data.signal_width()])?;
    let faults = data.chosen_faults();
    let y = PyArray1::from_vec(py, data.k_chosen()).reshape([rows, faults.len()])?;
    let meta = PyDict::new(py);
    let names: Vec<&str> = faults.iter().map(|&f| ema_sim::K_NAMES[f]).collect();
    meta.set_item("faults", names)?;
    let channels: Vec<&str> = data.channels().iter().map(|c| c.name()).collect();
    meta.set_item("channels", channels)?;
    meta.set_item(
        "columns",
        signal_column_names(
            data.channels(),
            data.sample_times(),
            data.metadata().sampling,
        ),
    )?;
    meta.set_item("sample_times", data.sample_times().to_vec())?;
    meta.set_item("index", PyArray1::from_slice(py, data.index()))?;
    meta.set_item("metadata", data.metadata().to_map())?;
    Ok((x, y, meta).into_pyobject(py)?.into_any())
}

/// A trained network (a folder written by `emaprog train` or `emaprog reproduce`).
#[pyclass(frozen, module = "emaprog")]
struct Model {
    network: Network,
    /// The folder's `calibration.json`, when it has one.
    calibration: Option<Calibration>,
}

/// `x` as a C-contiguous float64 array (the same object when it is one already).
fn contiguous_f64<'py>(x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let py = x.py();
    let numpy = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", numpy.getattr("float64")?)?;
    let array = numpy
        .getattr("ascontiguousarray")?
        .call((x,), Some(&kwargs))
        .map_err(|e| PyValueError::new_err(format!("not an array of numbers: {e}")))?;
    Ok(array.cast_into::<PyArrayDyn<f64>>()?)
}

impl Model {
    /// The signals of `x` checked against the network's input width: (rows, array).
    fn signals<'py>(
        &self,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<(usize, Bound<'py, PyArrayDyn<f64>>)> {
        let array = contiguous_f64(x)?;
        let width = self.network.signal_width();
        match *array.shape() {
            [rows, w] if w == width => Ok((rows, array)),
            [_, w] => Err(PyValueError::new_err(format!(
                "X has {w} columns; this network reads {width} ({} × {} samples)",
                Channel::join(self.network.channels()),
                width / self.network.channels().len().max(1)
            ))),
            ref shape => Err(PyValueError::new_err(format!(
                "X must be a 2-D array (signals × {width}); got shape {shape:?} (one signal: X[None, :])"
            ))),
        }
    }
}

#[pymethods]
impl Model {
    /// Loads and checks a model folder (`model.json` + `model.safetensors`). A network trained
    /// with `--noise-level-input` answers at `noise_percent` (% of each channel's RMS), which
    /// `predict` then needs.
    #[staticmethod]
    #[pyo3(signature = (dir, noise_percent=None))]
    fn load(py: Python<'_>, dir: PathBuf, noise_percent: Option<f64>) -> PyResult<Self> {
        let (network, calibration) = py.detach(|| {
            let network = Network::load(&dir).map_err(value_error)?;
            let calibration = Calibration::load(&dir, &network).map_err(value_error)?;
            let network = match noise_percent {
                Some(percent) => network
                    .at_noise_level(percent)
                    .map_err(value_error)?
                    .into_owned(),
                None => network,
            };
            Ok::<_, PyErr>((network, calibration))
        })?;
        Ok(Self {
            network,
            calibration,
        })
    }

    /// k for each row of `X` (signals × inputs, raw units as in the database): a 2-D array
    /// (signals × faults). Batched (the Rust batch path), on `threads` threads (0: all), with the
    /// GIL released.
    #[pyo3(signature = (x, threads=0))]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (rows, array) = self.signals(x)?;
        let readonly = array.readonly();
        let signals = readonly.as_slice().map_err(value_error)?;
        let model = self.network.answering_model().map_err(value_error)?;
        let k = py
            .detach(|| model.predict_batch(signals, threads))
            .map_err(value_error)?;
        let outputs = self.network.model.output_names.len();
        Ok(PyArray1::from_vec(py, k)
            .reshape([rows, outputs])?
            .into_any())
    }

    /// Wall time of each of `repeats` calls of the Rust batch path on `X` (what `predict` calls,
    /// timed inside Rust without the conversion), s: the reference of `bench/bench_predict.py`.
    #[pyo3(signature = (x, repeats=5, threads=0))]
    fn rust_predict_seconds(
        &self,
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        repeats: usize,
        threads: usize,
    ) -> PyResult<Vec<f64>> {
        let (_, array) = self.signals(x)?;
        let readonly = array.readonly();
        let signals = readonly.as_slice().map_err(value_error)?;
        let model = self.network.answering_model().map_err(value_error)?;
        py.detach(|| {
            (0..repeats.max(1))
                .map(|_| {
                    let start = Instant::now();
                    let k = model.predict_batch(std::hint::black_box(signals), threads)?;
                    std::hint::black_box(k);
                    Ok(start.elapsed().as_secs_f64())
                })
                .collect::<Result<Vec<f64>, ema_nn::NnError>>()
        })
        .map_err(value_error)
    }

    /// k and the health zones for one signal: the same dict as `emaprog identify --json`.
    ///
    /// `signal` is a 1-D array (every channel's samples, channel after channel) or the path of
    /// a signal file (CSV or Parquet, samples or a fine trace, read as `identify --signal`
    /// reads it). `method` is `net`, `de`, `pso` or `net+refine`; `faults`, `box` (lo, hi),
    /// `budget`, `seed` and `fit_tolerance` are `identify`'s options, and so are `level` and
    /// `noise_percent`: the network's intervals, from the model folder's `calibration.json`
    /// (`emaprog calibrate`).
    #[pyo3(signature = (signal, method="net", faults=None, r#box=None, budget=None, seed=0, fit_tolerance=None, latency_repeats=1000, level=0.9, noise_percent=None))]
    #[allow(clippy::too_many_arguments)]
    fn identify<'py>(
        &self,
        py: Python<'py>,
        signal: &Bound<'py, PyAny>,
        method: &str,
        faults: Option<Vec<String>>,
        r#box: Option<(f64, f64)>,
        budget: Option<usize>,
        seed: u64,
        fit_tolerance: Option<f64>,
        latency_repeats: usize,
        level: f64,
        noise_percent: Option<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let options = IdentifyOptions {
            method: parse_name::<IdentifyMethod>("method", method)?,
            faults: faults
                .map(|names| names.iter().map(|n| fault_index(n)).collect())
                .transpose()
                .map_err(value_error)?,
            search_box: r#box,
            budget,
            seed,
            fit_tolerance,
            latency_repeats,
            level,
            noise_percent,
        };
        let identifier = Identifier::new(Some(&self.network), options)
            .map_err(value_error)?
            .with_calibration(self.calibration.as_ref());
        let samples: Vec<f64> =
            if signal.is_instance_of::<PyString>() || signal.hasattr("__fspath__")? {
                let path: PathBuf = signal.extract()?;
                py.detach(|| identifier.read_signal(&path))
                    .map_err(value_error)?
            } else {
                let array = contiguous_f64(signal)?;
                if array.ndim() != 1 {
                    return Err(PyValueError::new_err(format!(
                        "signal must be a 1-D array or a file path; got shape {:?}",
                        array.shape()
                    )));
                }
                array.readonly().as_slice().map_err(value_error)?.to_vec()
            };
        let report = py
            .detach(|| identifier.identify(&samples))
            .map_err(value_error)?;
        let json = py.import("json")?;
        json.call_method1("loads", (report.to_json().to_string(),))
    }

    /// Names of the estimated faults, in output order (the columns of `predict`).
    #[getter]
    fn output_names(&self) -> Vec<String> {
        self.network.model.output_names.clone()
    }

    /// Inputs per signal (channels × samples).
    #[getter]
    fn n_inputs(&self) -> usize {
        self.network.signal_width()
    }

    /// The channels of each input signal, in order.
    #[getter]
    fn channels(&self) -> Vec<&'static str> {
        self.network.channels().iter().map(|c| c.name()).collect()
    }

    /// The sampling of the training signals (`point`, `window`, `window_rms`).
    #[getter]
    fn sampling(&self) -> &'static str {
        self.network.identity.sampling.as_str()
    }

    fn __repr__(&self) -> String {
        let s = self.network.model.network.shape();
        format!(
            "Model({} → {} hidden → {}, channels {}, {} sampling)",
            s.n_in,
            s.n_hidden,
            self.network.model.output_names.join(","),
            Channel::join(self.network.channels()),
            self.network.identity.sampling
        )
    }
}

/// The machine's CPU model, as the benchmarks record it.
#[pyfunction]
fn cpu_model() -> String {
    emaprog::provenance::cpu_model()
}

/// The `emaprog` Python module.
#[pymodule(name = "emaprog")]
fn emaprog_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(read_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(cpu_model, m)?)?;
    m.add_class::<Model>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("code_version", emaprog::provenance::CODE_VERSION)?;
    Ok(())
}
