//! A network that reads the measurement noise level as its last input (`train
//! --noise-level-input`): it answers only at a declared level, the level folds into its first
//! layer exactly, and every command that runs it takes the level where a user gives it.

use ema_nn::{LmParams, Method, TrainConfig};
use ema_sim::{FaultVector, Simulator};
use emaprog::dataset::{self, DatasetSpec, GenerateOptions, GenerateOutcome};
use emaprog::doe::DesignFile;
use emaprog::evaluate::Estimator;
use emaprog::network::{NetError, Network, NoiseAugmentation};
use emaprog::training::{TrainError, open_database, train_with_noise};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn noise(level_input: bool) -> NoiseAugmentation {
    NoiseAugmentation {
        percents: vec![0.5, 1.0],
        copies: 1,
        seed: 4,
        every_epoch: false,
        level_input,
    }
}

fn config() -> TrainConfig {
    TrainConfig {
        hidden: 4,
        max_epochs: 3,
        method: Method::Lm(LmParams::default()),
        ..TrainConfig::default()
    }
}

/// A k1..k3 database of 120 signals and a network trained on it with noisy copies at 0.5 % and
/// 1 % and the level as an input, once for all tests of this file.
fn fixture() -> &'static (PathBuf, PathBuf) {
    static DIRS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    DIRS.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("noise-level-input-test");
        let _ = std::fs::remove_dir_all(&root);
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
        let (dataset, sha) = open_database(&data).unwrap();
        let model = root.join("model");
        train_with_noise(
            &dataset,
            &sha,
            &config(),
            Some(&noise(true)),
            &model,
            false,
            &mut |_| ControlFlow::Continue(()),
        )
        .unwrap();
        (data, model)
    })
}

fn signal() -> Vec<f64> {
    let k = FaultVector::with_levels(&[0, 1, 2], &[0.3, 0.5, 0.62]).unwrap();
    Simulator::nominal().run(&k).current
}

fn emaprog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args)
        .output()
        .expect("emaprog runs")
}

/// `out`, which must be a success (the test fails with its stderr otherwise).
fn succeeded(out: Output) -> Output {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn the_declared_level_folds_into_the_first_layer() {
    let net = Network::load(&fixture().1).unwrap();
    let samples = signal();
    assert!(net.reads_noise_level());
    assert_eq!(net.signal_width(), samples.len());
    assert_eq!(net.model.network.shape().n_in, samples.len() + 1);
    // Without a level it does not answer, and says what to declare.
    let refused = net.estimate(&samples).unwrap_err().to_string();
    assert!(
        refused.contains("--noise-percent") && refused.contains("0, 0.5, 1 %"),
        "{refused}"
    );
    for percent in [0.0, 0.3, 1.0] {
        let at = net.at_noise_level(percent).unwrap();
        assert_eq!(at.answering_noise_level(), Some(percent));
        let folded = at.estimate(&samples).unwrap();
        let with_level = net
            .model
            .predict(&[samples.as_slice(), &[percent]].concat())
            .unwrap();
        for (a, b) in folded.iter().zip(&with_level) {
            assert!((a - b).abs() < 1e-12, "{percent} %: {a} vs {b}");
        }
    }
    // Above the highest trained level it answers as at that level, the last it has seen.
    assert_eq!(
        net.at_noise_level(3.0).unwrap().estimate(&samples).unwrap(),
        net.at_noise_level(1.0).unwrap().estimate(&samples).unwrap()
    );
    assert!(matches!(
        net.at_noise_level(-0.5),
        Err(NetError::NoiseLevel { .. })
    ));
    assert!(matches!(
        net.at_declared_noise(None),
        Err(NetError::NoNoiseLevel { .. })
    ));
    // The batch path folds alike.
    let batch = net
        .at_noise_level(0.5)
        .unwrap()
        .estimate_batch(&[samples.clone(), samples.clone()].concat(), samples.len())
        .unwrap();
    let one = net.at_noise_level(0.5).unwrap().estimate(&samples).unwrap();
    for (a, b) in batch[..3].iter().zip(&one) {
        assert!((a - b).abs() < 1e-12);
    }
}

#[test]
fn a_level_input_with_input_pca_is_refused() {
    let (data, _) = fixture();
    let (dataset, sha) = open_database(data).unwrap();
    let out = data.parent().unwrap().join("pca-refused");
    let error = train_with_noise(
        &dataset,
        &sha,
        &TrainConfig {
            input_pca: Some(1e-6),
            ..config()
        },
        Some(&noise(true)),
        &out,
        false,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err();
    assert!(matches!(error, TrainError::Augmentation { .. }), "{error}");
    assert!(error.to_string().contains("input PCA"), "{error}");
}

#[test]
fn identify_evaluate_and_export_take_the_declared_level() {
    let model = fixture().1.to_str().unwrap();
    let dir = fixture().1.parent().unwrap();
    let csv = dir.join("signal.csv");
    let body: String = signal().iter().map(|v| format!("{v}\n")).collect();
    std::fs::write(&csv, format!("current\n{body}")).unwrap();
    let csv = csv.to_str().unwrap();
    let identify = |extra: &[&str]| {
        emaprog(
            &[
                &["identify", "--model", model, "--signal", csv, "--json"],
                extra,
            ]
            .concat(),
        )
    };
    let refused = identify(&[]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("--noise-percent"), "{stderr}");
    let answer = succeeded(identify(&["--noise-percent", "0.5"]));
    let v: serde_json::Value = serde_json::from_slice(&answer.stdout).unwrap();
    let expected = Network::load(&fixture().1)
        .unwrap()
        .at_noise_level(0.5)
        .unwrap()
        .estimate(&signal())
        .unwrap();
    for (name, e) in ["k1", "k2", "k3"].iter().zip(&expected) {
        assert!((v["k"][name].as_f64().unwrap() - e).abs() < 1e-12, "{name}");
    }
    // evaluate answers every noise level at that level.
    succeeded(emaprog(&[
        "evaluate",
        "--model",
        model,
        "--tests",
        "20",
        "--heldout",
        "0",
        "--noise",
        "0,1",
        "--json",
    ]));
    // export folds the level, and asks for one.
    let c = dir.join("net.h");
    let export = |extra: &[&str]| {
        let base = ["export", "--model", model, "--format", "c", "--out"];
        emaprog(&[&base[..], &[c.to_str().unwrap()], extra].concat())
    };
    let refused = export(&[]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--noise-percent"));
    let written = succeeded(export(&["--noise-percent", "1", "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&written.stdout).unwrap();
    assert_eq!(v["n_inputs"].as_u64().unwrap() as usize, signal().len());
    let header = std::fs::read_to_string(&c).unwrap();
    assert!(
        header.contains("answers signals with 1 % noise"),
        "{header:.400}"
    );
}

#[test]
fn prognose_answers_at_a_scenario_files_own_level_or_the_declared_one() {
    let model = fixture().1.to_str().unwrap();
    let dir = fixture().1.parent().unwrap();
    let scenarios = dir.join("scenario.parquet");
    succeeded(emaprog(&[
        "scenario",
        "generate",
        "--faults",
        "k1,k2,k3",
        "--cycles",
        "40",
        "--scenarios",
        "1",
        "--noise-percent",
        "0.5",
        "--seed",
        "2",
        "--out",
        scenarios.to_str().unwrap(),
    ]));
    let prognose = |extra: &[&str]| {
        let base = ["prognose", "--model", model, "--history"];
        emaprog(&[&base[..], &[scenarios.to_str().unwrap(), "--json"], extra].concat())
    };
    let own = succeeded(prognose(&[]));
    let declared = prognose(&["--noise-percent", "0.5"]);
    let k_now = |out: &Output| {
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["per_k"]["k1"]["k_now"].as_f64().unwrap()
    };
    assert_eq!(k_now(&own), k_now(&declared));
    assert_ne!(k_now(&own), k_now(&prognose(&["--noise-percent", "0"])));
    let refused = prognose(&["--noise-percent", "-1"]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("noise level -1 %"), "{stderr}");
}
