//! Benchmarks of one Levenberg–Marquardt epoch: structured vs textbook JᵀJ on the simple case's
//! shape, and the sub-sampled epoch on the complete case's shape.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::data::Dataset;
use crate::error::{Result, invalid};
use crate::kernels::{JtjForm, Rows, par, sse_grad};
use crate::network::{Network, Shape};
use crate::train::{EpochContext, Lm, LmParams, Trainer};

/// Sizes of the benchmark (defaults: the paper's simple case at N = 80).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BenchConfig {
    /// Training samples (6,125).
    pub n_samples: usize,
    /// Inputs per sample (100).
    pub n_inputs: usize,
    /// Outputs (5).
    pub n_outputs: usize,
    /// Hidden neurons (80).
    pub hidden: usize,
    /// Threads (0 = all).
    pub threads: usize,
    /// Samples per chunk (1024; the textbook form uses `chunk_size / n_outputs` samples, i.e. the
    /// same number of Jacobian rows).
    pub chunk_size: usize,
    /// Seed of the synthetic data and the initial weights.
    pub seed: u64,
    /// Also time the textbook JᵀJ (slow: about K× the structured cost).
    pub textbook: bool,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            n_samples: 6125,
            n_inputs: 100,
            n_outputs: 5,
            hidden: 80,
            threads: 0,
            chunk_size: 1024,
            seed: 0,
            textbook: true,
        }
    }
}

/// Timings of one LM epoch (JᵀJ + Jᵀe build, Cholesky solve(s), trial evaluation(s)).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// The configuration measured.
    pub config: BenchConfig,
    /// Number of network parameters P.
    pub n_params: usize,
    /// Threads actually used by rayon.
    pub threads: usize,
    /// Seconds of one structured LM epoch.
    pub structured_epoch_s: f64,
    /// Seconds of the structured JᵀJ build within it.
    pub structured_jtj_s: f64,
    /// Achieved GFLOP/s of the structured JᵀJ kernel.
    pub structured_gflops: f64,
    /// Cholesky solves (mu trials) in the structured epoch.
    pub structured_trials: usize,
    /// Seconds of one structured LM epoch with the f32 variant ([`JtjForm::StructuredMixed`]).
    pub mixed_epoch_s: f64,
    /// Achieved GFLOP/s of the mixed-precision structured JᵀJ kernel.
    pub mixed_gflops: f64,
    /// Seconds of one textbook LM epoch (`None` if not run).
    pub textbook_epoch_s: Option<f64>,
    /// Seconds of the textbook JᵀJ build within it.
    pub textbook_jtj_s: Option<f64>,
    /// Achieved GFLOP/s of the textbook JᵀJ kernel.
    pub textbook_gflops: Option<f64>,
    /// Cholesky solves in the textbook epoch.
    pub textbook_trials: Option<usize>,
    /// `textbook_epoch_s / structured_epoch_s`.
    pub epoch_speedup: Option<f64>,
    /// Largest |difference| between the parameters after the structured and the textbook epoch.
    pub max_param_diff: Option<f64>,
}

/// Synthetic regression data with `n_inputs` inputs in [-1, 1] and smooth targets
/// (sines of random projections), seeded.
pub fn synthetic_dataset(
    n_samples: usize,
    n_inputs: usize,
    n_outputs: usize,
    seed: u64,
) -> Result<Dataset> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let proj: Vec<f64> = (0..n_outputs * n_inputs)
        .map(|_| rng.random_range(-1.0..1.0) / (n_inputs as f64).sqrt())
        .collect();
    let mut x = Vec::with_capacity(n_samples * n_inputs);
    let mut t = Vec::with_capacity(n_samples * n_outputs);
    for _ in 0..n_samples {
        let row: Vec<f64> = (0..n_inputs).map(|_| rng.random_range(-1.0..1.0)).collect();
        for o in 0..n_outputs {
            let a: f64 = row
                .iter()
                .zip(&proj[o * n_inputs..(o + 1) * n_inputs])
                .map(|(a, b)| a * b)
                .sum();
            t.push((2.0 * a).sin());
        }
        x.extend(row);
    }
    Dataset::new(x, t, n_inputs, n_outputs)
}

/// A benchmark's synthetic data, initial network and parallelism.
struct Problem {
    shape: Shape,
    data: Dataset,
    init: Network,
    par: faer::Par,
    chunk: usize,
    seed: u64,
}

impl Problem {
    /// `[samples, inputs, outputs, hidden]`, checked.
    fn new(sizes: [usize; 4], chunk: usize, threads: usize, seed: u64) -> Result<Self> {
        let [n_samples, n_inputs, n_outputs, hidden] = sizes;
        if n_samples == 0 {
            return Err(invalid("n_samples", n_samples, "at least 1"));
        }
        if chunk == 0 {
            return Err(invalid("chunk_size", chunk, "at least 1"));
        }
        let shape = Shape::new(n_inputs, hidden, n_outputs)?;
        Ok(Self {
            shape,
            data: synthetic_dataset(n_samples, n_inputs, n_outputs, seed)?,
            init: Network::nguyen_widrow(shape, seed)?,
            par: par(threads),
            chunk,
            seed,
        })
    }

    /// The context of a first epoch on all of the data.
    fn context(&self) -> EpochContext<'_> {
        EpochContext {
            shape: self.shape,
            train: &self.data,
            epoch: 0,
            max_epochs: 1,
            seed: self.seed,
            par: self.par,
            chunk: self.chunk,
        }
    }
}

/// Times one LM epoch on synthetic data with the structured and (optionally) the textbook JᵀJ,
/// from the same initial weights.
pub fn lm_epoch_bench(config: &BenchConfig) -> Result<BenchReport> {
    let problem = Problem::new(
        [
            config.n_samples,
            config.n_inputs,
            config.n_outputs,
            config.hidden,
        ],
        config.chunk_size,
        config.threads,
        config.seed,
    )?;
    let (shape, init, par) = (problem.shape, &problem.init, problem.par);
    let ctx = problem.context();
    let run = |form: JtjForm| -> Result<(f64, f64, f64, usize, Vec<f64>)> {
        let mut lm = Lm::new(LmParams {
            jtj: form,
            ..LmParams::default()
        });
        let mut state = lm.init(&ctx, init.params())?;
        let mut params = init.params().to_vec();
        let t0 = Instant::now();
        lm.next_epoch(&ctx, &mut params, &mut state)?;
        let epoch_s = t0.elapsed().as_secs_f64();
        let stats = lm.last_jtj.unwrap_or(crate::kernels::JtjStats {
            sse: 0.0,
            flops: 0.0,
            seconds: 0.0,
            f32_rounding: 0.0,
        });
        Ok((
            epoch_s,
            stats.seconds,
            stats.gflops(),
            lm.last_trials,
            params,
        ))
    };
    let (s_epoch, s_jtj, s_gf, s_trials, s_params) = run(JtjForm::Structured)?;
    let (m_epoch, _, m_gf, _, _) = run(JtjForm::StructuredMixed)?;
    let mut report = BenchReport {
        config: config.clone(),
        n_params: shape.n_params(),
        threads: threads_used(par, config.threads),
        structured_epoch_s: s_epoch,
        structured_jtj_s: s_jtj,
        structured_gflops: s_gf,
        structured_trials: s_trials,
        mixed_epoch_s: m_epoch,
        mixed_gflops: m_gf,
        textbook_epoch_s: None,
        textbook_jtj_s: None,
        textbook_gflops: None,
        textbook_trials: None,
        epoch_speedup: None,
        max_param_diff: None,
    };
    if config.textbook {
        let (t_epoch, t_jtj, t_gf, t_trials, t_params) = run(JtjForm::Textbook)?;
        report.textbook_epoch_s = Some(t_epoch);
        report.textbook_jtj_s = Some(t_jtj);
        report.textbook_gflops = Some(t_gf);
        report.textbook_trials = Some(t_trials);
        report.epoch_speedup = Some(t_epoch / s_epoch);
        report.max_param_diff = Some(
            s_params
                .iter()
                .zip(&t_params)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max),
        );
    }
    Ok(report)
}

/// Signals whose curvature a complete-case LM epoch builds by default (`bench lm --case
/// complete`, the complete study): about 1.7 × the hidden layer's 9,090 weights at N = 90.
pub const COMPLETE_CURVATURE_SAMPLES: usize = 16_384;

/// Sizes of the complete-case benchmark (defaults: 790,625 × 100 → 8, N = 90).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CompleteBenchConfig {
    /// Training signals (790,625).
    pub n_samples: usize,
    /// Inputs per signal (100).
    pub n_inputs: usize,
    /// Outputs (8).
    pub n_outputs: usize,
    /// Hidden neurons (90).
    pub hidden: usize,
    /// Signals of the sub-sampled JᵀJ ([`COMPLETE_CURVATURE_SAMPLES`]).
    pub curvature_samples: usize,
    /// The JᵀJ form (adaptive: f64 in a first epoch, which has no previous JᵀJ to judge by).
    pub jtj: JtjForm,
    /// Threads (0 = all).
    pub threads: usize,
    /// Samples per chunk (1024).
    pub chunk_size: usize,
    /// Seed of the synthetic data, the initial weights and the subset.
    pub seed: u64,
}

impl Default for CompleteBenchConfig {
    fn default() -> Self {
        Self {
            n_samples: 790_625,
            n_inputs: 100,
            n_outputs: 8,
            hidden: 90,
            curvature_samples: COMPLETE_CURVATURE_SAMPLES,
            jtj: JtjForm::Adaptive,
            threads: 0,
            chunk_size: 1024,
            seed: 0,
        }
    }
}

/// What one sub-sampled LM epoch on the complete case's shape cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompleteBenchReport {
    /// The configuration measured.
    pub config: CompleteBenchConfig,
    /// Number of network parameters P.
    pub n_params: usize,
    /// Threads rayon used.
    pub threads: usize,
    /// Seconds of the whole sub-sampled epoch: JᵀJ on the subset, gradient and SSE on every
    /// signal, every Cholesky solve and trial evaluation.
    pub subsampled_epoch_s: f64,
    /// Signals JᵀJ was built from.
    pub curvature_samples: usize,
    /// Seconds of the curvature build within the epoch (subset JᵀJ plus full gradient).
    pub curvature_build_s: f64,
    /// Achieved GFLOP/s of the JᵀJ products.
    pub jtj_gflops: f64,
    /// Whether the epoch accumulated JᵀJ's big block in f32.
    pub jtj_f32: bool,
    /// Cholesky solves (mu trials) in the epoch.
    pub trials: usize,
    /// Seconds of one forward/backward pass (SSE and gradient) over every signal.
    pub gradient_pass_s: f64,
    /// Peak resident memory of the process so far, MB (Linux `VmHWM`; 0 where unknown).
    pub peak_rss_mb: f64,
}

/// Peak resident set size of this process in MB (`VmHWM` of `/proc/self/status`; 0 elsewhere).
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|status| {
            status
                .lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Times one sub-sampled LM epoch and one full gradient pass on synthetic data of the complete
/// case's shape.
pub fn complete_epoch_bench(config: &CompleteBenchConfig) -> Result<CompleteBenchReport> {
    if config.curvature_samples == 0 {
        return Err(invalid(
            "curvature_samples",
            config.curvature_samples,
            "at least 1",
        ));
    }
    let problem = Problem::new(
        [
            config.n_samples,
            config.n_inputs,
            config.n_outputs,
            config.hidden,
        ],
        config.chunk_size,
        config.threads,
        config.seed,
    )?;
    let (shape, init, par, data) = (problem.shape, &problem.init, problem.par, &problem.data);
    let ctx = problem.context();
    let mut grad = vec![0.0; shape.n_params()];
    let t0 = Instant::now();
    sse_grad(
        shape,
        init.params(),
        data,
        Rows::All,
        config.chunk_size,
        par,
        &mut grad,
    );
    let gradient_pass_s = t0.elapsed().as_secs_f64();

    let mut lm = Lm::new(LmParams {
        jtj: config.jtj,
        curvature_samples: Some(config.curvature_samples),
        ..LmParams::default()
    });
    let mut state = lm.init(&ctx, init.params())?;
    let mut params = init.params().to_vec();
    let t0 = Instant::now();
    let outcome = lm.next_epoch(&ctx, &mut params, &mut state)?;
    let subsampled_epoch_s = t0.elapsed().as_secs_f64();
    let stats = lm.last_jtj;
    Ok(CompleteBenchReport {
        config: config.clone(),
        n_params: shape.n_params(),
        threads: threads_used(par, config.threads),
        subsampled_epoch_s,
        curvature_samples: outcome.curvature_samples.unwrap_or(config.n_samples),
        curvature_build_s: stats.map_or(0.0, |s| s.seconds),
        jtj_gflops: stats.map_or(0.0, |s| s.gflops()),
        jtj_f32: outcome.jtj_f32.unwrap_or(false),
        trials: lm.last_trials,
        gradient_pass_s,
        peak_rss_mb: peak_rss_mb(),
    })
}

/// Threads a kernel parallelism actually uses.
fn threads_used(par: faer::Par, requested: usize) -> usize {
    match par {
        faer::Par::Seq => 1,
        _ => rayon::current_num_threads().min(if requested == 0 {
            usize::MAX
        } else {
            requested
        }),
    }
}

/// Shape and length of the prediction-latency benchmark (defaults: the richer-signals issue's
/// 300-input network, N = 80, five outputs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PredictBenchConfig {
    /// Inputs (300).
    pub n_inputs: usize,
    /// Hidden neurons (80).
    pub hidden: usize,
    /// Outputs (5).
    pub n_outputs: usize,
    /// Timed calls of each variant (20,000), interleaved.
    pub calls: usize,
    /// Seed of the synthetic weights, scalings and signal.
    pub seed: u64,
}

impl Default for PredictBenchConfig {
    fn default() -> Self {
        Self {
            n_inputs: 300,
            hidden: 80,
            n_outputs: 5,
            calls: 20_000,
            seed: 0,
        }
    }
}

/// Median latencies of single-signal prediction on one thread, µs per call.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictBenchReport {
    /// The configuration measured.
    pub config: PredictBenchConfig,
    /// The vector unit the dispatched pass ran on (`"avx2"` or `"baseline"`).
    pub vector_unit: String,
    /// `Model::predict_into` (the call `emaprog identify` times): input scaling, the dispatched
    /// forward pass, output scaling.
    pub predict_us: f64,
    /// The dispatched forward pass alone.
    pub forward_us: f64,
    /// The same pass on the baseline target's instructions (the reference).
    pub forward_baseline_us: f64,
    /// `forward_baseline_us / forward_us`.
    pub forward_speedup: f64,
    /// The `hidden` tanh of one pass alone, as the dispatched pass runs them (on its own
    /// arguments).
    pub tanh_us: f64,
}

/// Times single-signal prediction on a synthetic model: the dispatched and the baseline forward
/// pass and the whole `predict_into`, call by call in turn (so that a change of machine speed
/// during the run hits all alike), and reports each median.
pub fn predict_latency_bench(config: &PredictBenchConfig) -> Result<PredictBenchReport> {
    if config.calls == 0 {
        return Err(invalid("calls", 0, "at least 1"));
    }
    let shape = Shape::new(config.n_inputs, config.hidden, config.n_outputs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut uniform =
        |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let model = crate::Model {
        network: Network::nguyen_widrow(shape, config.seed)?,
        input_scaler: crate::MinMaxScaler::fit(&uniform(8 * shape.n_in), shape.n_in)?,
        target_scaler: crate::MinMaxScaler::fit(&uniform(8 * shape.n_out), shape.n_out)?,
        output_names: (1..=shape.n_out).map(|k| format!("k{k}")).collect(),
        data_identity: serde_json::Value::Null,
        training: None,
    };
    let signal = uniform(shape.n_in);
    let x = model.input_scaler.transform(&signal);
    let params = model.network.params();
    let stride = shape.n_in + 1;
    let pre_activations: Vec<f64> = params
        .chunks_exact(stride)
        .take(shape.n_hidden)
        .map(|row| ema_infer::dot(&row[..shape.n_in], &x) + row[shape.n_in])
        .collect();
    let mut scratch = crate::PredictScratch::new(&model);
    let (mut hidden, mut out) = (vec![0.0; shape.n_hidden], vec![0.0; shape.n_out]);
    let mut k = vec![0.0; shape.n_out];
    let mut times = [(); 4].map(|()| Vec::with_capacity(config.calls));
    for _ in 0..config.calls {
        let start = Instant::now();
        model.predict_into(&signal, &mut scratch, &mut k)?;
        times[0].push(start.elapsed());
        let start = Instant::now();
        crate::forward::forward(shape, params, &x, &mut hidden, &mut out);
        times[1].push(start.elapsed());
        let start = Instant::now();
        crate::forward::forward_scalar(shape, params, &x, &mut hidden, &mut out);
        times[2].push(start.elapsed());
        let start = Instant::now();
        hidden.copy_from_slice(std::hint::black_box(&pre_activations));
        crate::forward::tanh_layer(&mut hidden);
        times[3].push(start.elapsed());
        std::hint::black_box((&k, &out));
    }
    let [predict_us, forward_us, forward_baseline_us, tanh_us] = times.map(|mut t| {
        t.sort_unstable();
        t.get(t.len() / 2)
            .map_or(f64::NAN, |d| d.as_secs_f64() * 1e6)
    });
    Ok(PredictBenchReport {
        config: config.clone(),
        vector_unit: crate::forward::vector_unit().to_string(),
        predict_us,
        forward_us,
        forward_baseline_us,
        forward_speedup: forward_baseline_us / forward_us,
        tanh_us,
    })
}
