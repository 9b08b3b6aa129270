//! `emaprog scenario generate` and `emaprog prognose` from the outside, on a small trained
//! network: the JSON contract, the evaluation's metrics and the bad-history paths.

use ema_nn::{LmParams, Method, TrainConfig};
use emaprog::dataset::{self, DatasetSpec, GenerateOptions, GenerateOutcome};
use emaprog::doe::DesignFile;
use emaprog::training::train_on_file;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// A k1..k2 network and a scenario file, made once for all tests of this file.
fn fixture() -> &'static (PathBuf, PathBuf) {
    static FIXTURE: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let root = std::env::temp_dir().join(format!("emaprog-prognose-test-{}", std::process::id()));
        let design = DesignFile::from_toml(
            "faults = [\"k1\", \"k2\"]\nlo = 0.2\nhi = 0.9\n[[parts]]\nkind = \"grid\"\nlevels = 6\n[[parts]]\nkind = \"lhs\"\ncount = 60\n",
            "test",
        )
        .unwrap()
        .design()
        .unwrap();
        let data = root.join("db.parquet");
        let outcome = dataset::generate(&DatasetSpec::new(design), &data, &GenerateOptions::default()).unwrap();
        assert!(matches!(outcome, GenerateOutcome::Complete(_)));
        let config = TrainConfig {
            hidden: 6,
            max_epochs: 30,
            method: Method::Lm(LmParams::default()),
            ..TrainConfig::default()
        };
        let model = root.join("model");
        train_on_file(&data, &config, &model, false, &mut |_| ControlFlow::Continue(())).unwrap();
        let scenarios = root.join("scenarios.parquet");
        let out = emaprog(&[
            "scenario", "generate", "--faults", "k1,k2", "--cycles", "60", "--scenarios", "4",
            "--law", "linear", "--seed", "3", "--noise-percent", "0.5", "--out",
            scenarios.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        (model, scenarios)
    })
}

fn emaprog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args)
        .output()
        .expect("emaprog runs")
}

/// Scenario `scenario` of the fixture's file written as a CSV history `cycle,t,current`, each
/// value passed through `edit(cycle, sample, value)`.
fn history_csv(scenario: usize, name: &str, edit: impl Fn(usize, usize, f64) -> f64) -> PathBuf {
    let scenarios = emaprog::scenario::Scenarios::read(&fixture().1).unwrap();
    let mut text = String::from("cycle,t,current\n");
    for (c, row) in scenarios.rows_of(scenario).enumerate() {
        let samples = scenarios.sample_times.iter().zip(scenarios.signal(row));
        for (s, (t, &value)) in samples.enumerate() {
            text += &format!("{c},{t},{:e}\n", edit(c, s, value));
        }
    }
    let path = fixture().0.parent().unwrap().join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn model() -> &'static str {
    fixture().0.to_str().unwrap()
}

fn json_of(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn prognose_answers_per_k_and_first_crossing() {
    let scenarios = fixture().1.to_str().unwrap();
    let out = emaprog(&[
        "prognose",
        "--model",
        model(),
        "--history",
        scenarios,
        "--scenario",
        "1",
        "--json",
    ]);
    let v = json_of(&out);
    assert_eq!(v["cycles"], 60);
    for k in ["k1", "k2"] {
        let f = &v["per_k"][k];
        assert!(f["k_now"].as_f64().unwrap().is_finite(), "{f}");
        assert!(
            f["rate"].as_f64().unwrap() > 0.0,
            "a growing fault has a positive rate: {f}"
        );
        let rul = &f["rul_cycles"];
        if !rul.is_null() {
            let (lo, median) = (rul["lo"].as_f64().unwrap(), rul["median"].as_f64().unwrap());
            assert!(
                lo <= median && rul["hi"].as_f64().is_none_or(|hi| median <= hi),
                "{rul}"
            );
        }
    }
    let first = &v["first"];
    assert!(
        ["k1", "k2"].contains(&first["k"].as_str().unwrap()),
        "{first}"
    );
    // The whole file without --scenario is refused with the choice to make.
    let out = emaprog(&["prognose", "--model", model(), "--history", scenarios]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("choose one with --scenario 0..3"));
}

#[test]
fn a_csv_history_gives_the_same_prognosis_as_its_scenario() {
    let dir = fixture().0.parent().unwrap();
    let csv = history_csv(2, "history.csv", |_, _, value| value);
    let plot = dir.join("tracks.svg");
    let from_csv = json_of(&emaprog(&[
        "prognose",
        "--model",
        model(),
        "--history",
        csv.to_str().unwrap(),
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]));
    let from_parquet = json_of(&emaprog(&[
        "prognose",
        "--model",
        model(),
        "--history",
        fixture().1.to_str().unwrap(),
        "--scenario",
        "2",
        "--json",
    ]));
    assert_eq!(from_csv["per_k"], from_parquet["per_k"]);
    assert!(
        std::fs::read_to_string(&plot)
            .unwrap()
            .contains("first crossing")
    );
}

#[test]
fn prognose_evaluates_a_scenario_file_the_fields_way() {
    let cone = fixture().0.parent().unwrap().join("cone.svg");
    let v = json_of(&emaprog(&[
        "prognose",
        "--model",
        model(),
        "--evaluate",
        fixture().1.to_str().unwrap(),
        "--plot",
        cone.to_str().unwrap(),
        "--json",
    ]));
    let svg = std::fs::read_to_string(&cone).unwrap();
    assert!(svg.contains("cone") && svg.contains("median predictions"));
    assert_eq!(v["scenarios"], 4);
    assert!(v["scored"].as_u64().unwrap() >= 1);
    let lambdas: Vec<f64> = v["per_lambda"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["lambda"].as_f64().unwrap())
        .collect();
    assert_eq!(lambdas, [0.25, 0.5, 0.75]);
    for m in v["per_lambda"].as_array().unwrap() {
        for key in ["alpha_lambda_accuracy", "interval_coverage"] {
            assert!((0.0..=1.0).contains(&m[key].as_f64().unwrap()), "{m}");
        }
    }
}

#[test]
fn a_calibration_stretches_the_intervals_until_they_cover_its_scenarios() {
    // A copy of the model, so that the other tests keep the tracker's own intervals.
    let root = fixture().0.parent().unwrap();
    let model = root.join("model-rul-calibrated");
    std::fs::create_dir_all(&model).unwrap();
    for entry in std::fs::read_dir(&fixture().0).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), model.join(entry.file_name())).unwrap();
    }
    let model = model.to_str().unwrap();
    let runs = root.join("calibration-scenarios.parquet");
    let out = emaprog(&[
        "scenario",
        "generate",
        "--faults",
        "k1,k2",
        "--cycles",
        "60",
        "--scenarios",
        "8",
        "--law",
        "exponential",
        "--seed",
        "11",
        "--noise-percent",
        "0.5",
        "--out",
        runs.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let runs = runs.to_str().unwrap();
    let learnt = json_of(&emaprog(&[
        "prognose",
        "--model",
        model,
        "--calibrate",
        runs,
        "--json",
    ]));
    let scale = learnt["scale"].as_f64().unwrap();
    assert!(scale.is_finite() && scale > 0.0, "{learnt}");
    assert_eq!(learnt["level"], 0.9);
    assert_eq!(learnt["sources"][0]["law"], "exponential");
    assert_eq!(learnt["sources"][0]["seed"], 11);
    assert!(Path::new(model).join("rul_calibration.json").is_file());
    // The estimate correction is learnt first, a table per fault of the network.
    let correction = &learnt["estimate_correction"];
    let faults = correction["per_k"].as_array().unwrap();
    assert!(!faults.is_empty(), "{correction}");
    for fault in faults {
        let bins = fault["estimate"].as_array().unwrap().len();
        assert_eq!(fault["mean_error"].as_array().unwrap().len(), bins);
    }
    let growing = &faults[0];
    assert_eq!(growing["k"], "k1");
    assert!(
        !growing["estimate"].as_array().unwrap().is_empty(),
        "k1 grows through the box, so its bins fill: {growing}"
    );
    // Then the curvature prior: the first of those tried with the best α-λ accuracy.
    let tried = learnt["curvature_priors_tried"].as_array().unwrap();
    assert_eq!(tried.len(), 10);
    assert_eq!(tried[0]["prior"], "weak");
    let accuracy = |t: &serde_json::Value| t["alpha_lambda_accuracy"].as_f64().unwrap();
    let top = tried.iter().map(accuracy).fold(f64::MIN, f64::max);
    let first_best = tried.iter().find(|t| accuracy(t) == top).unwrap();
    assert_eq!(learnt["curvature_prior"], first_best["prior"], "{learnt}");
    // Then the relative spread: the first of those tried whose stretched intervals cover the
    // law at each λ most evenly, with its own stretch.
    let spreads = learnt["relative_spreads_tried"].as_array().unwrap();
    assert_eq!(spreads.len(), 22);
    let none = serde_json::json!({"fraction": 0.0, "horizon_exponent": 0.0});
    assert_eq!(spreads[0]["relative_spread"], none);
    let gap = |t: &serde_json::Value| t["largest_coverage_gap"].as_f64().unwrap();
    let least = spreads.iter().map(gap).fold(f64::MAX, f64::min);
    let most_even = spreads.iter().find(|t| gap(t) == least).unwrap();
    assert_eq!(learnt["relative_spread"], most_even["relative_spread"]);
    assert_eq!(learnt["scale"], most_even["scale"]);

    // On the runs it was learnt from, the stretched intervals cover at least the level (the
    // conformal rank is ⌈(n + 1)·0.9⌉ of n), pooled over the three λ.
    let scored = json_of(&emaprog(&[
        "prognose",
        "--model",
        model,
        "--evaluate",
        runs,
        "--json",
    ]));
    assert_eq!(scored["settings"]["prognosis"]["interval_scale"], scale);
    assert_eq!(
        &scored["settings"]["prognosis"]["estimate_correction"],
        correction
    );
    assert_eq!(
        scored["settings"]["prognosis"]["curvature_prior"],
        learnt["curvature_prior"]
    );
    assert_eq!(
        scored["settings"]["prognosis"]["relative_spread"],
        learnt["relative_spread"]
    );
    let per_lambda = scored["per_lambda"].as_array().unwrap();
    let pooled = per_lambda
        .iter()
        .map(|m| m["interval_coverage"].as_f64().unwrap())
        .sum::<f64>()
        / per_lambda.len() as f64;
    assert_eq!(
        learnt["predictions"],
        3 * scored["scored"].as_u64().unwrap()
    );
    assert!(
        pooled >= 0.9,
        "pooled coverage {pooled} with the stretch ×{scale}"
    );

    // At another level the stretch does not apply, and the note says why.
    let other = emaprog(&[
        "prognose",
        "--model",
        model,
        "--evaluate",
        runs,
        "--level",
        "0.8",
        "--json",
    ]);
    assert!(
        String::from_utf8_lossy(&other.stderr).contains("learnt at threshold 0.7 and level 0.9")
    );
    let other = json_of(&other);
    assert_eq!(other["settings"]["prognosis"]["interval_scale"], 1.0);
    assert!(other["settings"]["prognosis"]["estimate_correction"].is_null());
    assert_eq!(other["settings"]["prognosis"]["curvature_prior"], "weak");
    assert_eq!(other["settings"]["prognosis"]["relative_spread"], none);
    let both = refusal(&[
        "prognose",
        "--model",
        model,
        "--calibrate",
        runs,
        "--history",
        runs,
    ]);
    assert!(both.contains("cannot be used with"), "{both}");

    // A calibration of an earlier format is refused by its format, not taken half-read.
    let file = Path::new(model).join("rul_calibration.json");
    let mut old = learnt.clone();
    old["format_version"] = 3.into();
    for field in ["relative_spread", "relative_spreads_tried"] {
        old.as_object_mut().unwrap().remove(field);
    }
    std::fs::write(&file, old.to_string()).unwrap();
    let stale = refusal(&["prognose", "--model", model, "--evaluate", runs]);
    assert!(
        stale.contains("format 3") && stale.contains("calibrate again"),
        "{stale}"
    );
}

fn refusal(args: &[&str]) -> String {
    let out = emaprog(args);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn bad_histories_and_settings_are_refused_clearly() {
    let dir = fixture().0.parent().unwrap();
    let write = |name: &str, text: &str| -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let rows = |cycle: u64, n: usize| -> String {
        (0..n)
            .map(|s| format!("{cycle},{},1.0\n", 0.005 * (s + 1) as f64))
            .collect()
    };
    let cases = [
        (
            format!(
                "cycle,t,current\n{}{}{}",
                rows(0, 100),
                rows(1, 100),
                rows(3, 100)
            ),
            "cycles 2..=2 are missing",
        ),
        (
            format!(
                "cycle,t,current\n{}{}{}",
                rows(0, 100),
                rows(1, 100),
                rows(0, 100)
            ),
            "cycle 0 appears twice",
        ),
        (
            format!("cycle,t,current\n{}{}", rows(0, 100), rows(1, 99)),
            "has 99 samples; the network reads 100",
        ),
        (
            format!(
                "cycle,t,current\n{}",
                rows(0, 100).replacen("1.0", "NaN", 1)
            ),
            "not finite",
        ),
        (
            format!("cycle,t,current\n{}{}", rows(0, 100), rows(1, 100)),
            "at least 3 cycles",
        ),
    ];
    for (i, (text, expected)) in cases.iter().enumerate() {
        let path = write(&format!("bad{i}.csv"), text);
        let message = refusal(&[
            "prognose",
            "--model",
            model(),
            "--history",
            path.to_str().unwrap(),
        ]);
        assert!(message.contains(expected), "case {i}: {message}");
    }
    // Settings and choices, each refused with what is wrong.
    let scenarios = fixture().1.to_str().unwrap();
    let with_history = format!("prognose --model {} --history {scenarios}", model());
    let cases = [
        (
            format!("{with_history} --scenario 0 --threshold 1.5"),
            "threshold = 1.5",
        ),
        (
            format!("{with_history} --scenario 9"),
            "scenario 9 does not exist",
        ),
        (
            "scenario generate --faults k1,k9 --out x.parquet".into(),
            "k9",
        ),
        (
            "scenario generate --faults k1 --law cubic --out x.parquet".into(),
            "linear, exponential, power",
        ),
    ];
    for (command, expected) in &cases {
        let args: Vec<&str> = command.split(' ').collect();
        let message = refusal(&args);
        assert!(message.contains(expected), "{command}: {message}");
    }
    let path: &Path = fixture().0.as_path();
    let message = refusal(&[
        "prognose",
        "--model",
        path.to_str().unwrap(),
        "--evaluate",
        path.join("model.json").to_str().unwrap(),
    ]);
    assert!(message.contains("not a Parquet file"), "{message}");
}

#[test]
fn a_cycle_unlike_the_training_signals_is_warned_of() {
    let csv = history_csv(0, "odd-history.csv", |cycle, sample, value| {
        if cycle == 5 && sample == 40 {
            1e308
        } else {
            value
        }
    });
    let out = emaprog(&[
        "prognose",
        "--model",
        model(),
        "--history",
        csv.to_str().unwrap(),
        "--json",
    ]);
    let v = json_of(&out);
    let input: Vec<&serde_json::Value> = v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|w| w["kind"] == "input_outside_training_range")
        .collect();
    assert_eq!(input.len(), 1, "{}", v["warnings"]);
    assert_eq!(input[0]["first_cycle"], 5);
    assert_eq!(input[0]["cycles"], 1);
    assert!(String::from_utf8_lossy(&out.stderr).contains("warning:"));
}
