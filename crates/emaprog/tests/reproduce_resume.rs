//! `emaprog reproduce` killed (SIGKILL) three times — while generating a database, in the middle of
//! a training, while evaluating — and run again each time gives the statistics of an uninterrupted
//! run. A small complete-style study (all eight faults, point and window networks, sub-sampled
//! curvature) through the binary and the same code path as `--case complete`.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const STUDY: &str = r#"
case = "custom"
seed = 5
sampling = "point"

[design]
name = "eight"
faults = ["k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8"]
[[design.parts]]
kind = "grid"
levels = 2
[[design.parts]]
kind = "lhs"
count = 600

[training]
method = "lm"
hidden = [12]
seed = 0
val_fraction = 0.1
max_fail = 6
max_epochs = 25
curvature_samples = 300
jtj = "adaptive"

[window]
hidden = [6]
max_epochs = 10

[evaluation]
tests = 20
heldout = 200
seed = 1
noise_percent = [0.0, 1.0]
latency_repeats = 1
bound_points = 10
calibration_signals = 20
"#;

/// `emaprog reproduce --config CONFIG --out OUT`, its output discarded.
fn reproduce(config: &Path, out: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_emaprog"));
    command
        .args(["reproduce", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    command
}

fn start(config: &Path, out: &Path) -> (Child, mpsc::Receiver<String>) {
    let mut child = reproduce(config, out)
        .stderr(Stdio::piped())
        .spawn()
        .expect("emaprog starts");
    let stderr = child.stderr.take().expect("piped");
    let (lines, received) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if lines.send(line).is_err() {
                break;
            }
        }
    });
    (child, received)
}

/// Whether any model folder under `out` holds a training checkpoint.
fn checkpointed(out: &Path) -> bool {
    let Ok(models) = std::fs::read_dir(out.join("models")) else {
        return false;
    };
    models
        .flatten()
        .any(|m| m.path().join("checkpoint.json").is_file())
}

/// Runs the study and kills it with SIGKILL as soon as `moment` holds (given the latest stderr
/// line). Returns whether it was killed (false: it finished first).
fn kill_when(config: &Path, out: &Path, moment: &dyn Fn(&str) -> bool) -> bool {
    let (mut child, lines) = start(config, out);
    let deadline = Instant::now() + Duration::from_secs(600);
    let mut last = String::new();
    while Instant::now() < deadline {
        if let Ok(line) = lines.recv_timeout(Duration::from_millis(1)) {
            last = line;
        }
        if moment(&last) {
            child.kill().expect("SIGKILL");
            child.wait().expect("reaped");
            return true;
        }
        if let Some(status) = child.try_wait().expect("status") {
            assert!(status.success(), "the study failed: {last}");
            return false;
        }
    }
    panic!("the study did not reach its kill point in 10 minutes");
}

fn run_to_end(config: &Path, out: &Path) {
    let status = reproduce(config, out).status().expect("emaprog runs");
    assert!(status.success());
}

/// The statistics of every network, without what a rerun legitimately changes (times, paths,
/// whether a model was reused).
fn statistics(out: &Path) -> Value {
    let results: Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).expect("results.json"))
            .expect("JSON");
    let mut kept = serde_json::Map::new();
    for (label, net) in results.as_object().expect("an object") {
        let mut net = net.clone();
        let object = net.as_object_mut().expect("a network");
        for volatile in ["latency_us", "model_dir", "reused"] {
            object.remove(volatile);
        }
        if let Some(training) = object.get_mut("training").and_then(Value::as_object_mut) {
            training.remove("seconds");
        }
        kept.insert(label.clone(), net);
    }
    Value::Object(kept)
}

#[test]
fn a_study_killed_three_times_gives_the_uninterrupted_results() {
    let dir = tempfile::tempdir().unwrap();
    let config: PathBuf = dir.path().join("study.toml");
    std::fs::write(&config, STUDY).unwrap();
    let (straight, resumed) = (dir.path().join("straight"), dir.path().join("resumed"));
    run_to_end(&config, &straight);

    let generating = |line: &str| line.starts_with("==> database");
    let training = |_: &str| checkpointed(&resumed);
    let evaluating = |line: &str| line.starts_with("==> evaluating");
    let mut kills = 0;
    for moment in [&generating as &dyn Fn(&str) -> bool, &training, &evaluating] {
        kills += usize::from(kill_when(&config, &resumed, moment));
    }
    assert_eq!(kills, 3, "each run was killed before it finished");
    run_to_end(&config, &resumed);

    let (a, b) = (statistics(&straight), statistics(&resumed));
    assert_eq!(
        a.as_object().unwrap().keys().collect::<Vec<_>>(),
        ["12", "6-window"]
    );
    assert!(a["12"]["per_k"]["k8"]["rmse"].is_number());
    assert_eq!(a, b, "the resumed study's statistics differ");
}
