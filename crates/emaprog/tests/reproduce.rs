//! `emaprog reproduce` on a small custom study: every artefact is written, the report holds the
//! tables and figures, and a second run reuses the databases and models.

use emaprog::reproduce::{ReproduceConfig, Silent, reproduce};

/// A custom design of 49 signals over k1, k2: the start of each study below.
const SMALL_DESIGN: &str = r#"
case = "custom"
seed = 3
sampling = "point"

[design]
name = "small"
faults = ["k1", "k2"]
[[design.parts]]
kind = "grid"
levels = 3
[[design.parts]]
kind = "lhs"
count = 40
"#;

/// The study of the paper's signal with every section beside it.
const SMALL: &str = r#"
[training]
method = "lm"
hidden = [3]
seed = 0
val_fraction = 0.1
max_fail = 6
max_epochs = 4

[window]
hidden = [3]

[window_noise]
hidden = [3]
noise_percent = [1.0]

[evaluation]
tests = 10
heldout = 20
seed = 1
noise_percent = [0.0, 1.0]
latency_repeats = 2
calibration_signals = 50

[prognosis]
network = "3-window-noise"
scenarios = 4
cycles = 30
laws = ["linear", "power"]
noise_percent = 0.5
seed = 2
"#;

#[test]
fn a_small_study_writes_every_artefact_and_reuses_them() {
    let config = ReproduceConfig::from_toml(&format!("{SMALL_DESIGN}{SMALL}"), "test").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    let first = reproduce(&config, out, &mut Silent).unwrap();
    let labels = ["3", "3-window", "3-window-noise"];
    assert_eq!(first.networks.keys().collect::<Vec<_>>(), labels);
    assert!(first.databases.values().all(|d| !d.reused && d.rows == 49));
    assert!(
        first
            .networks
            .values()
            .all(|n| !n.reused && n.training.epochs <= 4)
    );

    for file in [
        "report.md",
        "report.html",
        "results.json",
        "run.json",
        "config.toml",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "Max |error| per k",
        "Computational cost",
        "N=3-window",
        "N=3-window-noise",
        "`-window-noise`: trained on window means and noisy copies",
        "every signal also once with noise at 1 % of its RMS",
        "| k1 |",
        "Provenance",
        "figures/N_3_resimulation.svg",
        "90 % intervals of `identify`",
        "figures/N_3_reliability.svg",
        "Information is not learnability",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }
    // The fold ratio of every sampling, per k.
    let folds = md
        .lines()
        .find(|l| l.starts_with("Information is not learnability"))
        .unwrap();
    assert!(folds.contains("`point` k1 ") && folds.contains("`window` k1 "));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("<table>"));
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    for key in labels {
        let per_k = &results[key]["per_k"];
        for k in ["k1", "k2"] {
            for field in ["mean", "std", "min", "max", "max_abs", "rmse"] {
                assert!(
                    per_k[k][field].is_number(),
                    "results.json {key}.per_k.{k}.{field}"
                );
            }
        }
    }
    for key in labels {
        // Calibrated on 50 signals, checked on the 20 held-out ones at each noise level.
        let intervals = &results[key]["intervals"];
        assert_eq!(intervals["signals"], 20);
        let levels = intervals["noise_levels"].as_array().unwrap();
        assert_eq!(levels.len(), 2);
        for level in levels {
            for c in level["coverage"].as_array().unwrap() {
                assert!((0.0..=1.0).contains(&c.as_f64().unwrap()));
            }
        }
    }
    assert!(out.join("models").read_dir().unwrap().all(|d| {
        let dir = d.unwrap().path();
        !dir.join("model.json").is_file() || dir.join("calibration.json").is_file()
    }));
    assert!(out.join("tables/N_3_test.csv").is_file());
    check_prognosis(out, &md);
    assert!(out.join("figures/N_3-window_robustness.svg").is_file());
    let config_back: ReproduceConfig = ReproduceConfig::from_toml(
        &std::fs::read_to_string(out.join("config.toml")).unwrap(),
        "written",
    )
    .unwrap();
    assert_eq!(config_back, config);

    // The same configuration again: nothing is regenerated or retrained, the numbers are the same.
    let second = reproduce(&config, out, &mut Silent).unwrap();
    assert!(second.databases.values().all(|d| d.reused));
    assert!(second.networks.values().all(|n| n.reused));
    assert!(first.prognosis.values().all(|p| !p.scenarios_reused));
    assert!(second.prognosis.values().all(|p| p.scenarios_reused));
    for (label, net) in &first.networks {
        let again = &second.networks[label];
        assert_eq!(net.evaluation.per_k, again.evaluation.per_k, "N = {label}");
        assert_eq!(net.training.epochs, again.training.epochs);
    }
    let scores = |r: &emaprog::reproduce::StudyResults| {
        let per_lambda: Vec<_> = r.prognosis.values().map(|p| &p.per_lambda).collect();
        serde_json::to_value(per_lambda).unwrap()
    };
    assert_eq!(
        scores(&first),
        scores(&second),
        "seeded scenarios score the same"
    );

    // Another training setting or other noisy copies are another model; the rest is reused.
    let mut changed = config.clone();
    changed.window.max_epochs = Some(2);
    changed.window_noise.noise_percent = vec![2.0];
    let third = reproduce(&changed, out, &mut Silent).unwrap();
    assert!(third.databases.values().all(|d| d.reused));
    let reused: Vec<bool> = labels.iter().map(|l| third.networks[*l].reused).collect();
    assert_eq!(reused, [true, false, false]);
    check_noise_identity(out);
}

/// The noise-trained network's folders record the noisy copies each was trained on.
fn check_noise_identity(out: &std::path::Path) {
    let mut levels: Vec<f64> = out
        .join("models")
        .read_dir()
        .unwrap()
        .map(|d| d.unwrap().path().join("model.json"))
        .filter(|p| p.is_file())
        .filter_map(|p| {
            let model: serde_json::Value =
                serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
            let noise = &model["data_identity"]["noise_augmentation"];
            noise
                .is_object()
                .then(|| noise["percents"][0].as_f64().unwrap())
        })
        .collect();
    levels.sort_by(f64::total_cmp);
    assert_eq!(levels, [1.0, 2.0]);
}

/// The `[prognosis]` section's scenario files, table, cones and scores.
fn check_prognosis(out: &std::path::Path, md: &str) {
    for needle in [
        "Prognosis: remaining useful life",
        "figures/prognosis_cone_linear.svg",
        "figures/prognosis_cone_power.svg",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    let prognosis = run["prognosis"].as_object().unwrap();
    assert_eq!(prognosis.keys().collect::<Vec<_>>(), ["linear", "power"]);
    for (law, record) in prognosis {
        assert_eq!(record["network"], "3-window-noise");
        assert_eq!(record["scenarios"], 4);
        assert!(record["scored"].as_u64().unwrap() <= 4);
        let file = out.join("scenarios").join(format!("{law}.parquet"));
        assert!(file.is_file(), "{law}: no scenario file");
        let lambdas = record["per_lambda"].as_array().unwrap();
        assert_eq!(lambdas.len(), 3);
        for m in lambdas {
            for key in ["alpha_lambda_accuracy", "interval_coverage"] {
                let value = m[key].as_f64().unwrap();
                assert!((0.0..=1.0).contains(&value), "{law} {key} = {value}");
            }
        }
        // The study calibrated the network, so its systematic error widens the RUL draws.
        assert_eq!(record["systematic_std"].as_array().unwrap().len(), 2);
    }
    let csv = std::fs::read_to_string(out.join("tables/prognosis.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 3, "{csv}");
    // The RUL intervals were calibrated on as many scenarios per law under another seed, and the
    // stretch went into the window network's folder.
    let calibrations: Vec<serde_json::Value> = out
        .join("models")
        .read_dir()
        .unwrap()
        .map(|d| d.unwrap().path().join("rul_calibration.json"))
        .filter(|p| p.is_file())
        .map(|p| serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap())
        .collect();
    assert_eq!(calibrations.len(), 1, "one network tracks the scenarios");
    let calibration = &calibrations[0];
    let sources = calibration["sources"].as_array().unwrap();
    assert_eq!(sources.len(), 2);
    for (source, law) in sources.iter().zip(["linear", "power"]) {
        assert_eq!(source["law"], law);
        assert_ne!(source["seed"], 2, "the scored scenarios' seed");
        assert!(
            out.join(format!("scenarios/{law}-calibration.parquet"))
                .is_file()
        );
    }
    for record in prognosis.values() {
        assert_eq!(record["interval_scale"], calibration["scale"]);
        assert_eq!(record["relative_spread"], calibration["relative_spread"]);
    }
    assert!(
        !calibration["estimate_correction"]["per_k"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    for needle in [
        "each estimate is corrected",
        "becomes √(h² + s²)",
        "they are stretched",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }
}

/// A study of other signals than the paper's: every `[[signals]]` entry trains on its own
/// database, is tested on signals of its own, and sits in the report's signal table next to the
/// Cramér–Rao bound of its signal.
const SIGNALS: &str = r#"
[training]
method = "lm"
hidden = []
seed = 0
val_fraction = 0.1
max_fail = 6
max_epochs = 2

[[signals]]
name = "ab"
sampling = "window"
channels = ["i_a", "i_b"]
dt_sample = 0.01
hidden = [3]
input_pca = 1e-3

[[signals]]
name = "hall"
sampling = "hall"
channels = ["i", "omega_m"]
sobol = 8
hidden = [2]
noise_percent = [1.0]

[evaluation]
tests = 5
heldout = 10
seed = 1
noise_percent = [0.0, 1.0]
latency_repeats = 2
bound_points = 6
calibration_signals = 0
"#;

#[test]
fn a_signal_study_trains_and_tests_each_network_on_its_own_signal() {
    let config = ReproduceConfig::from_toml(&format!("{SMALL_DESIGN}{SIGNALS}"), "test").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    let results = reproduce(&config, out, &mut Silent).unwrap();
    assert_eq!(
        results.networks.keys().collect::<Vec<_>>(),
        ["2-hall", "3-ab"]
    );
    let keys: Vec<&String> = results.databases.keys().collect();
    assert_eq!(keys, ["hall-i+omega_m-topup", "window-i_a+i_b-10ms"]);
    assert_eq!(results.databases["hall-i+omega_m-topup"].rows, 49 + 8);
    let (ab, hall) = (&results.networks["3-ab"], &results.networks["2-hall"]);
    // 2 channels × 50 windows of 10 ms; 2 channels × 28 commutation intervals.
    assert_eq!((ab.inputs, hall.inputs), (100, 56));
    assert_eq!(ab.dt_sample, 0.01);
    assert_eq!(ab.signal, "window-i_a+i_b-10ms");
    assert_eq!(hall.channels.len(), 2);
    // Each signal has its own bounds, computed on its own channels.
    let bounds: Vec<&String> = results.identifiability.keys().collect();
    assert_eq!(bounds, ["hall-i+omega_m", "window-i_a+i_b-10ms"]);
    let ab_bound = &results.identifiability["window-i_a+i_b-10ms"];
    assert_eq!(ab_bound.settings.channels.len(), 2);
    assert!(
        ab_bound
            .crb_median
            .values()
            .all(|b| b.is_finite() && *b > 0.0)
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "What each signal teaches",
        "`-ab`: window samples of i_a,i_b, every 10 ms",
        "`-hall`: hall samples of i,omega_m, the design topped up with 8 Sobol points, every \
         signal also once with noise at 1 % of its RMS (seed 0)",
        "| N = 3-ab | window i_a,i_b, 10 ms | 100 |",
        "| Cramér–Rao bound |",
        // Each signal's bound study by its own key, not by a sampling two signals may share.
        "`window-i_a+i_b-10ms`: between steps",
        // The conclusion names a network, noiseless and at the study's highest noise.
        "**Which signal to record.** Noiseless, N = ",
        "At 1 % noise, N = ",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }
    // Every table follows the configuration (ab, then hall), not the labels' order.
    let section = &md[md.find("What each signal teaches").unwrap()..];
    let row = |label: &str| section.find(&format!("| N = {label} |")).unwrap();
    assert!(row("3-ab") < row("2-hall"));
    let first = |a: &str, b: &str| md.find(a).unwrap() < md.find(b).unwrap();
    assert!(first("| ours N = 3-ab |", "| ours N = 2-hall |"));
    assert!(first("| training N = 3-ab (", "| training N = 2-hall ("));
    assert!(md.contains("N = 3-ab, N = 2-hall trained with"));
    // The models record their channels and period; the noise network its copies.
    let models: Vec<serde_json::Value> = out
        .join("models")
        .read_dir()
        .unwrap()
        .map(|d| d.unwrap().path().join("model.json"))
        .filter(|p| p.is_file())
        .map(|p| serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap())
        .collect();
    assert_eq!(models.len(), 2);
    let identities: Vec<&serde_json::Value> = models.iter().map(|m| &m["data_identity"]).collect();
    assert!(
        identities
            .iter()
            .any(|id| id["channels"] == serde_json::json!(["i_a", "i_b"]))
    );
    assert!(
        identities
            .iter()
            .any(|id| id["noise_augmentation"].is_object())
    );
    let config_back = ReproduceConfig::from_toml(
        &std::fs::read_to_string(out.join("config.toml")).unwrap(),
        "written",
    )
    .unwrap();
    assert_eq!(config_back, config);
}

#[test]
fn print_config_prints_the_embedded_study_and_refuses_a_config_file() {
    let emaprog = env!("CARGO_BIN_EXE_emaprog");
    let printed = std::process::Command::new(emaprog)
        .args(["reproduce", "--case", "signals-complete", "--print-config"])
        .output()
        .unwrap();
    assert!(printed.status.success());
    assert_eq!(
        String::from_utf8(printed.stdout).unwrap(),
        emaprog::reproduce::SIGNALS_COMPLETE_CONFIG
    );
    // With a file it printed the embedded simple study, which is not the one the file runs.
    let refused = std::process::Command::new(emaprog)
        .args(["reproduce", "--config", "study.toml", "--print-config"])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(refused.stdout.is_empty());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("--print-config") && err.contains("--config"),
        "{err}"
    );
}
