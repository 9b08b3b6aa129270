//! `emaprog identify` and `emaprog evaluate` from the outside, on a small trained network:
//! the JSON contract and every bad-input path.

use ema_nn::{LmParams, Method, TrainConfig};
use ema_sim::{FaultVector, Simulator};
use emaprog::dataset::{self, DatasetSpec, GenerateOptions, GenerateOutcome};
use emaprog::doe::DesignFile;
use emaprog::training::train_on_file;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// A k1..k3 network trained once for all tests of this file.
fn model_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root =
            std::env::temp_dir().join(format!("emaprog-identify-test-{}", std::process::id()));
        let design = DesignFile::from_toml(
            "faults = [\"k1\", \"k2\", \"k3\"]\n[[parts]]\nkind = \"lhs\"\ncount = 120\n",
            "test",
        )
        .unwrap()
        .design()
        .unwrap();
        let data = root.join("db.parquet");
        let outcome = dataset::generate(
            &DatasetSpec::new(design),
            &data,
            &GenerateOptions::default(),
        )
        .unwrap();
        assert!(matches!(outcome, GenerateOutcome::Complete(_)));
        let config = TrainConfig {
            hidden: 4,
            max_epochs: 3,
            method: Method::Lm(LmParams::default()),
            ..TrainConfig::default()
        };
        let model = root.join("model");
        train_on_file(&data, &config, &model, false, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        model
    })
}

fn emaprog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args)
        .output()
        .expect("emaprog runs")
}

fn write_signal(name: &str, header: &str, rows: impl Iterator<Item = String>) -> PathBuf {
    let path = model_dir().parent().unwrap().join(name);
    let body: String = rows.map(|r| r + "\n").collect();
    std::fs::write(&path, format!("{header}\n{body}")).unwrap();
    path
}

/// `emaprog identify --json` on `signal` with the test network and `extra` arguments; the parsed
/// answer.
fn identify_json(signal: &Path, extra: &[&str]) -> serde_json::Value {
    let base = [
        "identify",
        "--model",
        model_dir().to_str().unwrap(),
        "--signal",
        signal.to_str().unwrap(),
        "--json",
    ];
    success_json(&emaprog(&[&base[..], extra].concat()))
}

/// The `kind` of every warning of an identify answer.
fn warning_kinds(v: &serde_json::Value) -> Vec<&str> {
    v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["kind"].as_str().unwrap())
        .collect()
}

/// The JSON a successful run printed (the test fails with its stderr otherwise).
fn success_json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn simulated_signal() -> Vec<f64> {
    let k = FaultVector::with_levels(&[0, 1, 2], &[0.3, 0.5, 0.72]).unwrap();
    Simulator::nominal().run(&k).current
}

#[test]
fn identify_answers_with_k_zones_and_latency() {
    let signal = write_signal(
        "good.csv",
        "# model = mm-1\ncurrent",
        simulated_signal().into_iter().map(|v| v.to_string()),
    );
    let v = identify_json(&signal, &[]);
    for k in ["k1", "k2", "k3"] {
        let estimate = v["k"][k].as_f64().unwrap();
        assert!(estimate.is_finite());
        let zone = v["zone"][k].as_str().unwrap();
        assert_eq!(zone, emaprog::health::Zone::of(estimate).as_str());
    }
    assert!(v["latency_us"].as_f64().unwrap() > 0.0);
    // Without a calibration there are no intervals, and the answer says why.
    assert!(v["interval"].is_null() && v["std"].is_null());
    let kinds = warning_kinds(&v);
    assert_eq!(kinds, ["not_calibrated"]);
}

/// `emaprog simulate --csv` of the test signal's fault vector with `sampling`: the file.
fn simulated_csv(name: &str, sampling: &str) -> PathBuf {
    let path = model_dir().parent().unwrap().join(name);
    let k = "0.3,0.5,0.72,0,0,0,0.5,0.5";
    let csv = path.to_str().unwrap();
    let out = emaprog(&["simulate", "--k", k, "--sampling", sampling, "--csv", csv]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    path
}

#[test]
fn simulate_writes_a_signal_file_that_identify_reads_as_the_same_signal() {
    let path = simulated_csv("simulated.csv", "point");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with("# model = mm-1\n# command = step(0.1)\n# sampling = point\nt,i\n"));
    let values: Vec<f64> = text
        .lines()
        .skip(4)
        .map(|row| row.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(values, simulated_signal());
    let by_hand = write_signal(
        "by_hand.csv",
        "current",
        simulated_signal().into_iter().map(|v| v.to_string()),
    );
    assert_eq!(
        identify_json(&path, &[])["k"],
        identify_json(&by_hand, &[])["k"]
    );
    // A window-mean signal declares its sampling, so this point-sample network refuses it.
    let window = simulated_csv("window.csv", "window");
    let model = model_dir().to_str().unwrap();
    let refused = emaprog(&[
        "identify",
        "--model",
        model,
        "--signal",
        window.to_str().unwrap(),
    ]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("sampling"));
}

/// A copy of the test network's weights in a folder of its own.
fn model_copy(name: &str) -> PathBuf {
    let dir = model_dir().parent().unwrap().join(name);
    std::fs::create_dir_all(&dir).unwrap();
    for file in ["model.json", "model.safetensors"] {
        std::fs::copy(model_dir().join(file), dir.join(file)).unwrap();
    }
    dir
}

#[test]
fn calibrated_intervals_cover_fresh_signals_and_say_when_they_are_not_calibrated() {
    let model = model_copy("calibrated");
    let out = emaprog(&[
        "calibrate",
        "--model",
        model.to_str().unwrap(),
        "--noise-percent",
        "1,0",
        "--signals",
        "300",
        "--check",
        "600",
        "--json",
    ]);
    let v = success_json(&out);
    let levels = v["check"]["noise_levels"].as_array().unwrap();
    assert_eq!(levels.len(), 2);
    assert_eq!(levels[0]["noise_percent"], 0.0, "levels sorted by noise");
    for level in levels {
        for (o, coverage) in level["coverage"].as_array().unwrap().iter().enumerate() {
            // 90 % nominal; 300 calibration and 600 check signals put 4 standard deviations
            // of the observed coverage at about ±0.1.
            let c = coverage.as_f64().unwrap();
            assert!((0.8..=0.99).contains(&c), "k{}: coverage {c}", o + 1);
        }
        // Reliability: coverage grows with the nominal level.
        let rows = level["reliability"].as_array().unwrap();
        let first = rows[0][0].as_f64().unwrap();
        let last = rows[rows.len() - 1][0].as_f64().unwrap();
        assert!(first < last, "reliability {first} .. {last}");
    }
    let signal = write_signal(
        "calibrated.csv",
        "current",
        simulated_signal().into_iter().map(|v| v.to_string()),
    );
    let identify = |extra: &[&str]| {
        let base = ["identify", "--model", model.to_str().unwrap()];
        let signal = ["--signal", signal.to_str().unwrap(), "--json"];
        success_json(&emaprog(&[&base[..], &signal, extra].concat()))
    };
    let half = |v: &serde_json::Value, k: &str| {
        v["interval"][k]["hi"].as_f64().unwrap() - v["k"][k].as_f64().unwrap()
    };
    let quiet = identify(&["--noise-percent", "0.5"]);
    assert_eq!(quiet["calibrated"], true);
    assert_eq!(quiet["warnings"].as_array().unwrap().len(), 0);
    for k in ["k1", "k2", "k3"] {
        let (lo, hi) = (
            quiet["interval"][k]["lo"].as_f64().unwrap(),
            quiet["interval"][k]["hi"].as_f64().unwrap(),
        );
        let estimate = quiet["k"][k].as_f64().unwrap();
        assert!(lo < estimate && estimate < hi, "{k}: {lo} {estimate} {hi}");
        assert!(quiet["std"][k].as_f64().unwrap() > 0.0);
    }
    // A wider level, a wider interval; noise past the calibrated levels is flagged.
    assert!(
        half(&identify(&["--level", "0.95"]), "k1") > half(&identify(&["--level", "0.5"]), "k1")
    );
    let loud = identify(&["--noise-percent", "3"]);
    assert_eq!(loud["calibrated"], false);
    assert_eq!(loud["warnings"][0]["kind"], "noise_outside_calibration");
    // A level the calibration cannot give, and a calibration of other weights, are refused.
    let refused = emaprog(&[
        "identify",
        "--model",
        model.to_str().unwrap(),
        "--signal",
        signal.to_str().unwrap(),
        "--level",
        "0.999",
    ]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("calibrate on more signals"));
    let other = model_copy("recalibrated");
    let mut calibration: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("calibration.json")).unwrap()).unwrap();
    calibration["weights_sha256"] = "0".repeat(64).into();
    std::fs::write(
        other.join("calibration.json"),
        serde_json::to_vec(&calibration).unwrap(),
    )
    .unwrap();
    let stale = emaprog(&[
        "identify",
        "--model",
        other.to_str().unwrap(),
        "--signal",
        signal.to_str().unwrap(),
    ]);
    assert!(!stale.status.success());
    assert!(
        String::from_utf8_lossy(&stale.stderr).contains("made for other weights"),
        "{}",
        String::from_utf8_lossy(&stale.stderr)
    );
}

#[test]
fn identify_resamples_a_fine_trace() {
    let (_, fine) = Simulator::nominal()
        .run_fine(&FaultVector::with_levels(&[0, 1, 2], &[0.3, 0.5, 0.72]).unwrap());
    let rows = fine
        .t
        .iter()
        .zip(&fine.current)
        .map(|(t, i)| format!("{t},{i}"));
    let signal = write_signal("fine.csv", "t,current", rows);
    let coarse = write_signal(
        "coarse.csv",
        "current",
        simulated_signal().into_iter().map(|v| v.to_string()),
    );
    let (a, b) = (identify_json(&signal, &[]), identify_json(&coarse, &[]));
    for k in ["k1", "k2", "k3"] {
        let (x, y) = (a["k"][k].as_f64().unwrap(), b["k"][k].as_f64().unwrap());
        assert!((x - y).abs() < 1e-9, "{k}: fine-trace {x} vs samples {y}");
    }
}

#[test]
fn identify_rejects_bad_input_clearly() {
    let model = model_dir().to_str().unwrap().to_string();
    let good = simulated_signal();
    let short = write_signal(
        "short.csv",
        "current",
        good[..60].iter().map(|v| v.to_string()),
    );
    let nan = write_signal(
        "nan.csv",
        "current",
        good.iter()
            .enumerate()
            .map(|(i, v)| if i == 7 { "NaN".into() } else { v.to_string() }),
    );
    let other_model = write_signal(
        "mm0.csv",
        "# model = mm-0\ncurrent",
        good.iter().map(|v| v.to_string()),
    );
    let other_command = write_signal(
        "sine.csv",
        "# command = sine(0.05,4)\ncurrent",
        good.iter().map(|v| v.to_string()),
    );
    let no_column = write_signal("nocol.csv", "voltage", good.iter().map(|v| v.to_string()));
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--signal".into(), short.display().to_string()],
            "60 samples",
        ),
        (
            vec!["--signal".into(), nan.display().to_string()],
            "not finite",
        ),
        (
            vec!["--signal".into(), other_model.display().to_string()],
            "mm-0",
        ),
        (
            vec!["--signal".into(), other_command.display().to_string()],
            "sine",
        ),
        (
            vec!["--signal".into(), no_column.display().to_string()],
            "`current`",
        ),
        (
            vec!["--signal".into(), "/nonexistent/signal.csv".into()],
            "cannot read",
        ),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["identify".to_string(), "--model".into(), model.clone()];
        args.extend(extra);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = emaprog(&refs);
        assert!(!out.status.success(), "{args:?} should fail");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    let good_file = write_signal("ok.csv", "current", good.iter().map(|v| v.to_string()));
    let out = emaprog(&["identify", "--signal", good_file.to_str().unwrap()]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--model"));
    let out = emaprog(&[
        "identify",
        "--model",
        "/nonexistent",
        "--signal",
        good_file.to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("/nonexistent"));
    let out = emaprog(&[
        "identify",
        "--model",
        &model,
        "--signal",
        good_file.to_str().unwrap(),
        "--method",
        "de",
        "--box",
        "0.8,0.2",
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--box"));
}

#[test]
fn evaluate_prints_the_per_k_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = emaprog(&[
        "evaluate",
        "--model",
        model_dir().to_str().unwrap(),
        "--tests",
        "8",
        "--heldout",
        "16",
        "--noise",
        "0,1",
        "--out",
        dir.path().to_str().unwrap(),
        "--json",
    ]);
    let v = success_json(&out);
    for k in ["k1", "k2", "k3"] {
        for field in ["mean", "std", "min", "max", "max_abs", "rmse"] {
            assert!(v["per_k"][k][field].is_number(), "per_k.{k}.{field}");
        }
    }
    assert_eq!(v["robustness"].as_array().unwrap().len(), 2);
    assert!(
        dir.path().join("report.md").is_file()
            && dir.path().join("figures/net_resimulation.svg").is_file()
    );
}

#[test]
fn evaluate_compares_the_methods_on_noisy_signals_when_asked() {
    let model = model_dir();
    let compare = |noise: &str| {
        let dir = tempfile::tempdir().unwrap();
        let out = emaprog(&[
            "evaluate",
            "--model",
            model.to_str().unwrap(),
            "--tests",
            "4",
            "--heldout",
            "0",
            "--noise",
            "0",
            "--method",
            "net+refine",
            "--search-noise",
            noise,
            "--out",
            dir.path().to_str().unwrap(),
            "--json",
        ]);
        success_json(&out)
    };
    let (clean, noisy) = (compare("0"), compare("1"));
    assert_eq!(noisy["comparison_noise_percent"], 1.0);
    // The network's answers in the comparison are on the noisy signals, its evaluation's not.
    let baseline_k1 = |v: &serde_json::Value| {
        v["comparison"][0]["baseline"]["per_k"]["k1"]["rmse"]
            .as_f64()
            .unwrap()
    };
    let evaluated_k1 = clean["per_k"]["k1"]["rmse"].as_f64().unwrap();
    assert!((baseline_k1(&clean) - evaluated_k1).abs() <= 1e-12 * evaluated_k1);
    assert_eq!(noisy["per_k"], clean["per_k"]);
    assert!((baseline_k1(&noisy) - baseline_k1(&clean)).abs() > 1e-6);
    let bad = emaprog(&[
        "evaluate",
        "--model",
        model.to_str().unwrap(),
        "--search-noise=-1",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--search-noise"));
}

#[test]
fn net_refine_keeps_to_its_default_budget_and_box() {
    let signal = write_signal(
        "refine.csv",
        "current",
        simulated_signal().into_iter().map(|v| v.to_string()),
    );
    let v = identify_json(&signal, &["--method", "net+refine"]);
    let simulations = v["simulations"].as_u64().unwrap();
    assert!(
        (1..=300).contains(&simulations),
        "{simulations} simulations"
    );
    for k in ["k1", "k2", "k3"] {
        assert!((0.25..=0.75).contains(&v["k"][k].as_f64().unwrap()));
    }
    let model = model_dir().to_str().unwrap();
    let signal = signal.to_str().unwrap();
    let bad = emaprog(&[
        "identify",
        "--model",
        model,
        "--signal",
        signal,
        "--method",
        "net+refine",
        "--fit-tolerance=-1",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("fit_tolerance"));
}

/// A copy of the test network with `edit` applied to its `model.json`.
fn tampered_model(name: &str, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let dir = model_dir()
        .parent()
        .unwrap()
        .join(format!("tampered-{name}"));
    std::fs::create_dir_all(&dir).unwrap();
    for file in ["model.json", "model.safetensors"] {
        std::fs::copy(model_dir().join(file), dir.join(file)).unwrap();
    }
    let path = dir.join("model.json");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    edit(&mut json);
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    dir
}

#[test]
fn a_model_file_that_cannot_be_right_is_refused_by_field() {
    let signal = write_signal(
        "tamper.csv",
        "current",
        simulated_signal().into_iter().map(|v| v.to_string()),
    );
    type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "inverted-box",
            Box::new(|j| {
                let t = &mut j["target_scaling"];
                let (lo, hi) = (t["x_min"][0].clone(), t["x_max"][0].clone());
                (t["x_min"][0], t["x_max"][0]) = (hi, lo);
            }),
            "`target_scaling.x_min[0]`",
        ),
        (
            "null-gain",
            Box::new(|j| j["input_scaling"]["gain"][3] = serde_json::Value::Null),
            "`input_scaling.gain[3]`",
        ),
        (
            "gain-off-its-box",
            Box::new(|j| {
                let g = j["input_scaling"]["gain"][3].as_f64().unwrap();
                j["input_scaling"]["gain"][3] = (2.0 * g).into();
            }),
            "`input_scaling.gain[3]`",
        ),
        (
            "short-x-min",
            Box::new(|j| {
                j["input_scaling"]["x_min"].as_array_mut().unwrap().pop();
            }),
            "`input_scaling.x_min`",
        ),
        (
            "short-scaling",
            Box::new(|j| {
                for field in ["x_min", "x_max", "x_offset", "gain"] {
                    j["input_scaling"][field].as_array_mut().unwrap().pop();
                }
            }),
            "`n_inputs`",
        ),
        (
            "other-outputs",
            Box::new(|j| j["output_names"][2] = "k4".into()),
            "`output_names`",
        ),
        (
            "inverted-design-box",
            Box::new(|j| j["data_identity"]["lo"][1] = 0.9.into()),
            "`data_identity.lo/hi`",
        ),
        (
            "edited-params",
            Box::new(|j| j["data_identity"]["params"]["dt_sample"] = 0.01.into()),
            "`data_identity.params_hash`",
        ),
        (
            "no-params",
            Box::new(|j| {
                j["data_identity"].as_object_mut().unwrap().remove("params");
            }),
            "`data_identity`: missing field `params`",
        ),
    ];
    for (name, edit, needle) in cases {
        let model = tampered_model(name, edit);
        let out = emaprog(&[
            "identify",
            "--model",
            model.to_str().unwrap(),
            "--signal",
            signal.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: accepted");
        assert!(out.stdout.is_empty(), "{name}: printed an answer");
        assert!(stderr.contains(needle), "{name}: {stderr}");
    }
}

#[test]
fn a_signal_unlike_the_training_signals_gets_a_warning() {
    let mut samples = simulated_signal();
    let ordinary = write_signal(
        "ordinary.csv",
        "current",
        samples.iter().map(|v| v.to_string()),
    );
    let v = identify_json(&ordinary, &[]);
    let kinds = warning_kinds(&v);
    assert!(
        !kinds.contains(&"input_outside_training_range"),
        "{kinds:?}"
    );

    samples[50] = 1e308;
    let extreme = write_signal(
        "extreme.csv",
        "current",
        samples.iter().map(|v| v.to_string()),
    );
    let v = identify_json(&extreme, &[]);
    let warnings = v["warnings"].as_array().unwrap();
    let input = warnings
        .iter()
        .find(|w| w["kind"] == "input_outside_training_range")
        .expect("the 1e308 A sample is flagged");
    assert_eq!(
        (input["samples"].as_u64(), input["worst_sample"].as_u64()),
        (Some(1), Some(50))
    );
    // Whatever the network answers, an estimate outside [0, 1] is flagged and zoned so.
    for (k, estimate) in v["k"].as_object().unwrap() {
        let estimate = estimate.as_f64().unwrap();
        let outside = !(0.0..=1.0).contains(&estimate);
        let flagged = warnings
            .iter()
            .any(|w| w["kind"] == "estimate_out_of_range" && w["k"] == k.as_str());
        assert_eq!(outside, flagged, "{k} = {estimate}");
        assert_eq!(outside, v["zone"][k] == "out_of_range", "{k} = {estimate}");
    }
    let out = emaprog(&[
        "identify",
        "--model",
        model_dir().to_str().unwrap(),
        "--signal",
        extreme.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.contains("warning: 1 sample(s) of i"),
        "{stderr}"
    );
}
