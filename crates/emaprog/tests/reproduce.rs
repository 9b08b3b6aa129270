//! `emaprog reproduce` on a small custom study: every artefact is written, the report holds the
//! tables and figures, and a second run reuses the databases and models.

use emaprog::reproduce::{ReproduceConfig, Silent, reproduce};

const SMALL: &str = r#"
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

[training]
method = "lm"
hidden = [3]
seed = 0
val_fraction = 0.1
max_fail = 6
max_epochs = 4

[window]
hidden = [3]

[evaluation]
tests = 10
heldout = 20
seed = 1
noise_percent = [0.0, 1.0]
latency_repeats = 2
calibration_signals = 50
"#;

#[test]
fn a_small_study_writes_every_artefact_and_reuses_them() {
    let config = ReproduceConfig::from_toml(SMALL, "test").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    let first = reproduce(&config, out, &mut Silent).unwrap();
    assert_eq!(first.networks.keys().collect::<Vec<_>>(), ["3", "3-window"]);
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
        "| k1 |",
        "Provenance",
        "figures/N_3_resimulation.svg",
        "90 % intervals of `identify`",
        "figures/N_3_reliability.svg",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("<table>"));
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    for key in ["3", "3-window"] {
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
    for key in ["3", "3-window"] {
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
    for (label, net) in &first.networks {
        let again = &second.networks[label];
        assert_eq!(net.evaluation.per_k, again.evaluation.per_k, "N = {label}");
        assert_eq!(net.training.epochs, again.training.epochs);
    }

    // Another training setting is another model.
    let mut changed = config.clone();
    changed.training.max_epochs = 2;
    let third = reproduce(&changed, out, &mut Silent).unwrap();
    assert!(third.databases.values().all(|d| d.reused));
    assert!(third.networks.values().all(|n| !n.reused));
}
