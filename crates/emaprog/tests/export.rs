//! `emaprog export` computes what `emaprog identify` does, on 1,000 signals: the C header
//! compiled with gcc (`-std=c99 -Wall -Wextra -Werror -O2`, libm alone) and a small driver, and
//! the Rust file compiled against ema-infer offline in a scratch cargo project, f64 and f32. (The
//! ONNX export is checked with onnxruntime by `python/tests/test_export_onnx.py`.)

use ema_sim::FaultVector;
use emaprog::evaluate::Estimator;
use emaprog::export::Layers;
use emaprog::network::Network;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Signals compared per format.
const SIGNALS: usize = 1000;

/// Runs `command`, which must succeed.
fn checked(command: &mut Command) -> Output {
    let out = command.output().expect("the program runs");
    assert!(
        out.status.success(),
        "{command:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn emaprog(args: &[&str]) -> Output {
    checked(Command::new(env!("CARGO_BIN_EXE_emaprog")).args(args))
}

/// Runs `command` with `stdin` as its input; its stdout.
fn run_with_input(command: &mut Command, stdin: &Path) -> String {
    let out = checked(command.stdin(std::fs::File::open(stdin).unwrap()));
    String::from_utf8(out.stdout).unwrap()
}

struct Fixture {
    dir: PathBuf,
    model: PathBuf,
    net: Network,
    /// Row-major, `SIGNALS × n_in`.
    signals: Vec<f64>,
    /// `emaprog identify`'s estimates, row-major `SIGNALS × n_out`.
    reference: Vec<f64>,
    /// The signals as text, one sample a line (`{:e}`: parsed back to the same bits).
    signals_file: PathBuf,
}

/// A k1..k3 network trained by the command line, and 1,000 simulated signals with k1..k3 drawn
/// over [0.2, 0.8] (beyond the training box at the edges), every tenth scaled by 1.1 (beyond the
/// training signals), with `emaprog identify`'s estimate of each.
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        // Under the target folder, replaced on every run.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("export-test");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let design = dir.join("design.toml");
        std::fs::write(
            &design,
            "faults = [\"k1\", \"k2\", \"k3\"]\n[[parts]]\nkind = \"lhs\"\ncount = 120\n",
        )
        .unwrap();
        let data = dir.join("db.parquet");
        let model = dir.join("model");
        let path = |p: &Path| p.to_str().unwrap().to_string();
        emaprog(&[
            "dataset",
            "generate",
            "--design",
            &path(&design),
            "--out",
            &path(&data),
        ]);
        emaprog(&[
            "train",
            "--data",
            &path(&data),
            "--hidden",
            "10",
            "--epochs",
            "8",
            "--out",
            &path(&model),
        ]);
        let net = Network::load(&model).unwrap();
        let sim = net.simulator().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(16);
        let faults: Vec<FaultVector> = (0..SIGNALS)
            .map(|_| {
                let levels: Vec<f64> = (0..3).map(|_| rng.random_range(0.2..0.8)).collect();
                FaultVector::with_levels(&[0, 1, 2], &levels).unwrap()
            })
            .collect();
        let n_in = sim.n_samples();
        let mut signals = vec![0.0; SIGNALS * n_in];
        sim.run_batch_into(&faults, &mut signals);
        for signal in signals.chunks_exact_mut(n_in).step_by(10) {
            signal.iter_mut().for_each(|v| *v *= 1.1);
        }
        let reference: Vec<f64> = signals
            .chunks_exact(n_in)
            .flat_map(|s| net.estimate(s).unwrap())
            .collect();
        let mut text = String::new();
        for v in &signals {
            writeln!(text, "{v:e}").unwrap();
        }
        let signals_file = dir.join("signals.txt");
        std::fs::write(&signals_file, text).unwrap();
        Fixture {
            dir,
            model,
            net,
            signals,
            reference,
            signals_file,
        }
    })
}

/// The command line's identify equals the library's estimate the reference was built with, to
/// the bit, on a few of the signals.
#[test]
fn the_reference_is_what_emaprog_identify_prints() {
    let f = fixture();
    let n_in = f.net.model.network.shape().n_in;
    let names = f.net.fault_names();
    for r in [0, 10, 517] {
        let csv = f.dir.join(format!("signal{r}.csv"));
        let rows: String = f.signals[r * n_in..(r + 1) * n_in]
            .iter()
            .map(|v| format!("{v:e}\n"))
            .collect();
        std::fs::write(&csv, format!("current\n{rows}")).unwrap();
        let out = emaprog(&[
            "identify",
            "--model",
            f.model.to_str().unwrap(),
            "--signal",
            csv.to_str().unwrap(),
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for (o, name) in names.iter().enumerate() {
            let got = v["k"][name].as_f64().unwrap();
            assert_eq!(
                got.to_bits(),
                f.reference[r * names.len() + o].to_bits(),
                "{name}"
            );
        }
    }
}

/// Max |a − b| over two equal-length lists.
fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn numbers(text: &str) -> Vec<f64> {
    text.split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect()
}

/// The test driver: `weights` prints every constant, `errors` the return codes of bad calls,
/// otherwise one line `rc k...` per signal read from stdin.
const C_DRIVER: &str = r#"#include <stdio.h>
#include <string.h>
#include "model.h"

static void print(const double *v, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        printf("%.17g\n", v[i]);
    }
}

int main(int argc, char **argv)
{
    double s[EMAPROG_N_INPUTS], k[EMAPROG_N_OUTPUTS] = {0.0};
    size_t i;
    if (argc > 1 && strcmp(argv[1], "weights") == 0) {
        print(emaprog_input_offset, EMAPROG_N_INPUTS);
        print(emaprog_input_gain, EMAPROG_N_INPUTS);
        print(&emaprog_w1[0][0], EMAPROG_N_HIDDEN * EMAPROG_N_INPUTS);
        print(emaprog_b1, EMAPROG_N_HIDDEN);
        print(&emaprog_w2[0][0], EMAPROG_N_OUTPUTS * EMAPROG_N_HIDDEN);
        print(emaprog_b2, EMAPROG_N_OUTPUTS);
        print(emaprog_output_offset, EMAPROG_N_OUTPUTS);
        print(emaprog_output_gain, EMAPROG_N_OUTPUTS);
        return 0;
    }
    if (argc > 1 && strcmp(argv[1], "errors") == 0) {
        for (i = 0; i < EMAPROG_N_INPUTS; i++) {
            s[i] = 1.0;
        }
        k[0] = 42.0;
        printf("%d\n", emaprog_predict(s, EMAPROG_N_INPUTS - 1, k, EMAPROG_N_OUTPUTS));
        printf("%d\n", emaprog_predict(s, EMAPROG_N_INPUTS, k, EMAPROG_N_OUTPUTS + 1));
        printf("%d\n", emaprog_predict(NULL, EMAPROG_N_INPUTS, k, EMAPROG_N_OUTPUTS));
        printf("%d\n", emaprog_predict(s, EMAPROG_N_INPUTS, NULL, EMAPROG_N_OUTPUTS));
        s[3] = NAN;
        printf("%d\n", emaprog_predict(s, EMAPROG_N_INPUTS, k, EMAPROG_N_OUTPUTS));
        s[3] = -INFINITY;
        printf("%d\n", emaprog_predict(s, EMAPROG_N_INPUTS, k, EMAPROG_N_OUTPUTS));
        printf("%.17g\n", k[0]);
        printf("%s\n", emaprog_output_names[EMAPROG_N_OUTPUTS - 1]);
        return 0;
    }
    for (;;) {
        int rc;
        for (i = 0; i < EMAPROG_N_INPUTS; i++) {
            if (scanf("%lf", &s[i]) != 1) {
                return 0;
            }
        }
        rc = emaprog_predict(s, EMAPROG_N_INPUTS, k, EMAPROG_N_OUTPUTS);
        printf("%d", rc);
        for (i = 0; i < EMAPROG_N_OUTPUTS; i++) {
            printf(" %.17g", k[i]);
        }
        printf("\n");
    }
}
"#;

/// Every constant in the order the C driver's `weights` mode prints them.
fn all_constants(layers: &Layers) -> Vec<f64> {
    [
        &layers.input_offset,
        &layers.input_gain,
        &layers.w1,
        &layers.b1,
        &layers.w2,
        &layers.b2,
        &layers.output_offset,
        &layers.output_gain,
    ]
    .into_iter()
    .flatten()
    .copied()
    .collect()
}

#[test]
fn the_c_export_compiles_warning_free_and_agrees_with_identify() {
    let f = fixture();
    let dir = f.dir.join("c");
    std::fs::create_dir_all(&dir).unwrap();
    let header = dir.join("model.h");
    emaprog(&[
        "export",
        "--model",
        f.model.to_str().unwrap(),
        "--format",
        "c",
        "--out",
        header.to_str().unwrap(),
    ]);
    std::fs::write(dir.join("driver.c"), C_DRIVER).unwrap();
    let compile = Command::new("gcc")
        .current_dir(&dir)
        .args([
            "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "driver.c", "-o", "driver", "-lm",
        ])
        .output()
        .expect("gcc runs");
    assert!(
        compile.status.success() && compile.stderr.is_empty(),
        "gcc: {}",
        String::from_utf8_lossy(&compile.stderr)
    );
    let driver = dir.join("driver");

    // The constants parse back to the model's bits.
    let weights = numbers(&run_with_input(
        Command::new(&driver).arg("weights"),
        &f.signals_file,
    ));
    let want = all_constants(&Layers::of(&f.net.model));
    assert_eq!(weights.len(), want.len());
    for (i, (got, want)) in weights.iter().zip(&want).enumerate() {
        assert_eq!(
            got.to_bits(),
            want.to_bits(),
            "constant {i}: {got} vs {want}"
        );
    }

    // Bad calls get their codes and leave k_out alone.
    let errors = run_with_input(Command::new(&driver).arg("errors"), &f.signals_file);
    let lines: Vec<&str> = errors.lines().collect();
    assert_eq!(lines, ["-1", "-2", "-5", "-5", "-3", "-3", "42", "k3"]);

    // 1,000 signals: return code 0 and identify's k to 1e-12.
    let out = run_with_input(&mut Command::new(&driver), &f.signals_file);
    let n_out = f.net.model.network.shape().n_out;
    let mut k = Vec::new();
    for line in out.lines() {
        let fields = numbers(line);
        assert_eq!(fields[0], 0.0, "return code in {line:?}");
        k.extend_from_slice(&fields[1..=n_out]);
    }
    assert_eq!(k.len(), SIGNALS * n_out);
    let diff = max_diff(&k, &f.reference);
    eprintln!("C export vs emaprog identify on {SIGNALS} signals: max |diff| = {diff:e}");
    assert!(diff <= 1e-12, "max |diff| {diff:e}");
}

/// The check program: prints the f64 export's constants and output names, then per signal the
/// f64 and the f32 estimates, then the error codes of a short and a NaN signal.
const RUST_MAIN: &str = r#"mod model32;
mod model64;

use std::io::Read;

fn main() {
    let w = &model64::WEIGHTS;
    let constants = [
        &w.input_offset[..],
        &w.input_gain[..],
        w.w1.as_flattened(),
        &w.b1[..],
        w.w2.as_flattened(),
        &w.b2[..],
        &w.output_offset[..],
        &w.output_gain[..],
    ]
    .concat();
    println!("{}", constants.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" "));
    println!("{}", model64::OUTPUT_NAMES.join(","));
    let mut text = String::new();
    std::io::stdin().read_to_string(&mut text).unwrap();
    let values: Vec<f64> = text.split_whitespace().map(|v| v.parse().unwrap()).collect();
    for signal in values.chunks_exact(model64::N_INPUTS) {
        let s: [f64; model64::N_INPUTS] = signal.try_into().unwrap();
        let k = model64::NETWORK.predict(&s).unwrap();
        let k32 = model32::NETWORK.predict(&s.map(|v| v as f32)).unwrap();
        let all: Vec<String> = k.iter().map(|v| format!("{v:e}")).chain(k32.iter().map(|v| format!("{v:e}"))).collect();
        println!("{}", all.join(" "));
    }
    let mut out = [0.0; model64::N_OUTPUTS];
    let short = model64::NETWORK.predict_slice(&values[..model64::N_INPUTS - 1], &mut out);
    let mut nan = [1.0; model64::N_INPUTS];
    nan[7] = f64::NAN;
    let nan = model64::NETWORK.predict(&nan);
    println!("{} {}", short.unwrap_err().code(), nan.unwrap_err().code());
}
"#;

#[test]
fn the_rust_export_builds_against_ema_infer_and_agrees_with_identify() {
    let f = fixture();
    let manifest_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    // A scratch project of its own (not a member of this workspace), kept between runs so that
    // ema-infer and libm are compiled once.
    let project = Path::new(env!("CARGO_TARGET_TMPDIR")).join("export-rust-check");
    std::fs::create_dir_all(project.join("src")).unwrap();
    let infer = manifest_dir.join("../ema-infer");
    std::fs::write(
        project.join("Cargo.toml"),
        format!(
            "[package]\nname = \"export-rust-check\"\nversion = \"0.0.0\"\nedition = \"2024\"\npublish = false\n\n\
             [dependencies]\nema-infer = {{ path = {infer:?} }}\n\n[workspace]\n"
        ),
    )
    .unwrap();
    // The repository's lock file pins libm to the version the workspace builds with.
    std::fs::copy(
        manifest_dir.join("../../Cargo.lock"),
        project.join("Cargo.lock"),
    )
    .unwrap();
    std::fs::write(project.join("src/main.rs"), RUST_MAIN).unwrap();
    for (file, float) in [("model64.rs", "f64"), ("model32.rs", "f32")] {
        emaprog(&[
            "export",
            "--model",
            f.model.to_str().unwrap(),
            "--format",
            "rust",
            "--float",
            float,
            "--out",
            project.join("src").join(file).to_str().unwrap(),
        ]);
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = run_with_input(
        Command::new(cargo)
            .args(["run", "--offline", "--quiet", "--manifest-path"])
            .arg(project.join("Cargo.toml"))
            .arg("--target-dir")
            .arg(project.join("target")),
        &f.signals_file,
    );
    let mut lines = out.lines();
    let constants = numbers(lines.next().unwrap());
    let want = all_constants(&Layers::of(&f.net.model));
    assert_eq!(constants.len(), want.len());
    assert!(
        constants
            .iter()
            .zip(&want)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    assert_eq!(lines.next().unwrap(), f.net.model.output_names.join(","));

    let n_out = f.net.model.network.shape().n_out;
    let (mut k64, mut k32) = (Vec::new(), Vec::new());
    let mut codes = "";
    for line in lines {
        let fields = numbers(line);
        if fields.len() == 2 {
            codes = line;
            break;
        }
        k64.extend_from_slice(&fields[..n_out]);
        k32.extend_from_slice(&fields[n_out..]);
    }
    assert_eq!(codes, "-1 -3");
    assert_eq!(k64.len(), SIGNALS * n_out);
    let (d64, d32) = (max_diff(&k64, &f.reference), max_diff(&k32, &f.reference));
    eprintln!(
        "Rust export vs emaprog identify on {SIGNALS} signals: max |diff| = {d64:e} (f64), {d32:e} (f32)"
    );
    assert!(d64 <= 1e-12, "f64: max |diff| {d64:e}");
    assert!(d32 <= 1e-5, "f32: max |diff| {d32:e}");
}

#[test]
fn an_export_is_reproducible_and_refuses_what_it_cannot_write() {
    let f = fixture();
    let model = f.model.to_str().unwrap();
    for format in ["c", "rust", "onnx"] {
        let a = f.dir.join(format!("a.{format}"));
        let b = f.dir.join(format!("b.{format}"));
        for path in [&a, &b] {
            emaprog(&[
                "export",
                "--model",
                model,
                "--format",
                format,
                "--out",
                path.to_str().unwrap(),
            ]);
        }
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{format}"
        );
    }
    let refuse = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_emaprog"))
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let out = f.dir.join("x.h");
    let out = out.to_str().unwrap();
    let message = refuse(&[
        "export", "--model", model, "--format", "c", "--float", "f32", "--out", out,
    ]);
    assert!(message.contains("only the Rust export"), "{message}");
    let message = refuse(&[
        "export",
        "--model",
        "/nonexistent",
        "--format",
        "c",
        "--out",
        out,
    ]);
    assert!(message.contains("/nonexistent"), "{message}");
    let message = refuse(&["export", "--model", model, "--format", "java", "--out", out]);
    assert!(message.contains("java"), "{message}");
}
