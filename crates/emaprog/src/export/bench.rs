//! The C export's latency on this machine: a network of the embedded study's shape exported,
//! compiled with the system's C compiler and timed per signal by a small driver.

use super::{About, ExportError, Float, Format, export};
use crate::provenance::{CODE_VERSION, cpu_model};
use ema_nn::{MinMaxScaler, Model, Shape};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

/// What to time.
#[derive(Clone, Debug, PartialEq)]
pub struct CBenchConfig {
    /// Signal samples I.
    pub n_in: usize,
    /// Hidden neurons H.
    pub n_hidden: usize,
    /// Outputs O.
    pub n_out: usize,
    /// Different signals per pass.
    pub signals: usize,
    /// Timed passes over them (the best and the median are reported).
    pub passes: usize,
    /// The C compiler.
    pub cc: String,
    /// Its flags (the export is C99; `-Wall -Wextra -Werror` are added).
    pub flags: Vec<String>,
    /// Seed of the synthetic weights and signals.
    pub seed: u64,
}

impl Default for CBenchConfig {
    fn default() -> Self {
        Self {
            n_in: 100,
            n_hidden: 80,
            n_out: 5,
            signals: 1000,
            passes: 20,
            cc: "gcc".into(),
            flags: vec!["-std=c99".into(), "-O2".into()],
            seed: 1,
        }
    }
}

/// What the benchmark measured.
#[derive(Clone, Debug, Serialize)]
pub struct CBench {
    /// `export-c`.
    pub benchmark: &'static str,
    /// This program.
    pub code_version: &'static str,
    /// The machine's CPU.
    pub cpu: String,
    /// The compiler's first line of `--version`.
    pub compiler: String,
    /// The flags it compiled with.
    pub flags: Vec<String>,
    /// Network shape.
    pub n_inputs: usize,
    /// Hidden neurons.
    pub n_hidden: usize,
    /// Outputs.
    pub n_outputs: usize,
    /// Multiply-adds per signal.
    pub multiply_adds: usize,
    /// tanh per signal.
    pub tanh: usize,
    /// Bytes of the pass's stack buffers (the count, not a measurement).
    pub buffer_bytes: usize,
    /// Stack of one call, bytes, from the compiler's `-fstack-usage` report: the frames of the
    /// calling function and of every `emaprog_*` function summed, which no call chain exceeds
    /// (libm's tanh aside).
    pub stack_bytes: Option<u64>,
    /// Best pass, ns per signal (one thread, one call per signal).
    pub ns_per_signal: f64,
    /// Median pass, ns per signal.
    pub ns_per_signal_median: f64,
    /// Signals per pass.
    pub signals: usize,
    /// Passes.
    pub passes: usize,
}

/// The timing driver: one call per signal through a function the compiler may not inline, as
/// flight code would call it.
const DRIVER: &str = r#"#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "model.h"

__attribute__((noinline)) int predict_one(const double *signal, double *k)
{
    return emaprog_predict(signal, EMAPROG_N_INPUTS, k, EMAPROG_N_OUTPUTS);
}

int main(int argc, char **argv)
{
    long m, passes, p, s;
    size_t i;
    double *signals, k[EMAPROG_N_OUTPUTS], checksum = 0.0;
    if (argc != 3) {
        return 2;
    }
    m = atol(argv[1]);
    passes = atol(argv[2]);
    signals = malloc(sizeof(double) * EMAPROG_N_INPUTS * (size_t)m);
    if (signals == NULL) {
        return 3;
    }
    for (i = 0; i < EMAPROG_N_INPUTS * (size_t)m; i++) {
        if (scanf("%lf", &signals[i]) != 1) {
            return 4;
        }
    }
    printf("{\"ns_per_signal\": [");
    for (p = 0; p < passes; p++) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (s = 0; s < m; s++) {
            if (predict_one(signals + (size_t)s * EMAPROG_N_INPUTS, k) != EMAPROG_OK) {
                return 5;
            }
            checksum += k[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%s%.3f", p ? ", " : "",
               ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)m);
    }
    printf("], \"checksum\": %.17g}\n", checksum);
    free(signals);
    return 0;
}
"#;

/// A model of the configured shape: Nguyen–Widrow weights (the magnitudes training starts
/// from), an input box spanning ±3 around 2 A, outputs over [0.25, 0.75].
fn synthetic_model(config: &CBenchConfig) -> Result<Model, ExportError> {
    let shape = Shape::new(config.n_in, config.n_hidden, config.n_out)?;
    let corners: Vec<f64> = [-1.0, 5.0]
        .iter()
        .flat_map(|&v| std::iter::repeat_n(v, config.n_in))
        .collect();
    let targets: Vec<f64> = [0.25, 0.75]
        .iter()
        .flat_map(|&v| std::iter::repeat_n(v, config.n_out))
        .collect();
    Ok(Model {
        network: ema_nn::Network::nguyen_widrow(shape, config.seed)?,
        input_scaler: MinMaxScaler::fit(&corners, config.n_in)?,
        target_scaler: MinMaxScaler::fit(&targets, config.n_out)?,
        output_names: (1..=config.n_out).map(|o| format!("y{o}")).collect(),
        data_identity: serde_json::Value::Null,
        training: None,
    })
}

fn run(command: &mut Command, what: &str) -> Result<Vec<u8>, ExportError> {
    let out = command.output().map_err(|source| ExportError::Io {
        path: what.to_string(),
        source,
    })?;
    if !out.status.success() {
        return Err(ExportError::Tool {
            program: what.to_string(),
            message: format!("{}: {}", out.status, String::from_utf8_lossy(&out.stderr)),
        });
    }
    Ok(out.stdout)
}

/// The summed frames of `caller` and every `emaprog_*` function in a `-fstack-usage` report
/// (lines `file:line:col:name\tbytes\tkind`; GCC names clones `emaprog_predict.constprop`).
fn stack_bytes(report: &str, caller: &str) -> Option<u64> {
    let frames: Vec<u64> = report
        .lines()
        .filter_map(|line| {
            let mut fields = line.split('\t');
            let name = fields.next()?.rsplit(':').next()?;
            let ours = name == caller || name.starts_with("emaprog_");
            ours.then(|| fields.next()?.trim().parse().ok())?
        })
        .collect();
    (!frames.is_empty()).then(|| frames.iter().sum())
}

/// Exports a synthetic network of the configured shape to C, compiles it with a timing driver in
/// `dir` and times `passes` passes over `signals` random signals.
pub fn c_latency(config: &CBenchConfig, dir: &Path) -> Result<CBench, ExportError> {
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| ExportError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let model = synthetic_model(config)?;
    let about = About {
        lines: vec![format!(
            "synthetic network for timing (seed {})",
            config.seed
        )],
    };
    let header = export(&model, &about, Format::C, Float::F64)?;
    let (header_path, driver_path) = (dir.join("model.h"), dir.join("driver.c"));
    std::fs::write(&header_path, header).map_err(io(&header_path))?;
    std::fs::write(&driver_path, DRIVER).map_err(io(&driver_path))?;
    let binary = dir.join("driver");
    run(
        Command::new(&config.cc)
            .current_dir(dir)
            .args(&config.flags)
            .args([
                "-Wall",
                "-Wextra",
                "-Werror",
                "-fstack-usage",
                "driver.c",
                "-o",
            ])
            .arg(&binary)
            .arg("-lm"),
        &config.cc,
    )?;
    let version = run(Command::new(&config.cc).arg("--version"), &config.cc)?;
    let stack = std::fs::read_to_string(dir.join("driver.su"))
        .ok()
        .and_then(|report| stack_bytes(&report, "predict_one"));

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut signals = String::new();
    for _ in 0..config.signals.max(1) * config.n_in {
        let _ = writeln!(signals, "{:e}", rng.random_range(-1.0..5.0));
    }
    let signals_path = dir.join("signals.txt");
    std::fs::write(&signals_path, signals).map_err(io(&signals_path))?;
    let stdin = std::fs::File::open(&signals_path).map_err(io(&signals_path))?;
    let out = run(
        Command::new(&binary)
            .arg(config.signals.max(1).to_string())
            .arg(config.passes.max(1).to_string())
            .stdin(stdin),
        "the timing driver",
    )?;
    let parsed: serde_json::Value =
        serde_json::from_slice(&out).map_err(|e| ExportError::Tool {
            program: "the timing driver".into(),
            message: format!("its output is not JSON: {e}"),
        })?;
    let mut passes: Vec<f64> = parsed["ns_per_signal"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    passes.sort_by(f64::total_cmp);
    let cost = super::Layers::of(&model).cost(8);
    Ok(CBench {
        benchmark: "export-c",
        code_version: CODE_VERSION,
        cpu: cpu_model(),
        compiler: String::from_utf8_lossy(&version)
            .lines()
            .next()
            .unwrap_or("")
            .to_string(),
        flags: config.flags.clone(),
        n_inputs: config.n_in,
        n_hidden: config.n_hidden,
        n_outputs: config.n_out,
        multiply_adds: cost.multiply_adds,
        tanh: cost.tanh,
        buffer_bytes: cost.buffer_bytes,
        stack_bytes: stack,
        ns_per_signal: passes.first().copied().unwrap_or(f64::NAN),
        ns_per_signal_median: passes.get(passes.len() / 2).copied().unwrap_or(f64::NAN),
        signals: config.signals.max(1),
        passes: passes.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stack_usage_reports_sum_the_call_chain() {
        let report = "model.h:311:19:emaprog_predict.constprop\t1024\tstatic\n\
                      model.h:295:22:emaprog_dot_\t24\tstatic\n\
                      driver.c:7:31:predict_one\t8\tstatic\n\
                      driver.c:12:5:main\t96\tdynamic,bounded\n";
        assert_eq!(stack_bytes(report, "predict_one"), Some(1056));
        assert_eq!(
            stack_bytes("driver.c:12:5:main\t96\tstatic\n", "predict_one"),
            None
        );
    }
}
