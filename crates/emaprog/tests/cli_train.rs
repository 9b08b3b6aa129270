//! `emaprog train` from the outside: options that belong to LM are refused for other methods,
//! by name, before any data is read; a folder another run writes into is refused.

use std::process::Command;

fn refusal(extra: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args([
            "train",
            "--data",
            "missing.parquet",
            "--hidden",
            "4",
            "--out",
        ])
        .arg(dir.path().join("model"))
        .args(extra)
        .output()
        .expect("emaprog runs");
    assert!(!out.status.success());
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn lm_options_are_refused_for_other_methods() {
    let err = refusal(&["--method", "adam", "--weight-decay", "0.1"]);
    assert!(
        err.contains("--weight-decay applies to --method lm only"),
        "{err}"
    );
    let err = refusal(&["--method", "lbfgs", "--jtj", "structured-mixed"]);
    assert!(err.contains("--jtj applies to --method lm only"), "{err}");
    let err = refusal(&["--method", "adam", "--curvature-samples", "100"]);
    assert!(
        err.contains("--curvature-samples applies to --method lm only"),
        "{err}"
    );
    let err = refusal(&["--curvature-samples", "0"]);
    assert!(
        err.contains("--curvature-samples must be at least 1"),
        "{err}"
    );
}

#[test]
fn number_lists_are_refused_by_flag_and_value() {
    let err = refusal(&["--noise-percent", "0.5,x"]);
    assert!(
        err.contains("--noise-percent \"0.5,x\" must be numbers separated by commas"),
        "{err}"
    );
    let err = refusal(&["--error-scales", "0.002,a"]);
    assert!(
        err.contains("--error-scales \"0.002,a\" must be numbers separated by commas"),
        "{err}"
    );
    let err = refusal(&["--error-scales", "0.002,-1"]);
    assert!(err.contains("-1 is not a finite scale > 0"), "{err}");
}

#[test]
fn a_missing_database_is_named() {
    let err = refusal(&["--jtj", "structured-mixed"]);
    assert!(err.contains("missing.parquet"), "{err}");
}

#[test]
fn a_folder_another_run_writes_into_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("small.parquet");
    let design = dir.path().join("small.toml");
    std::fs::write(
        &design,
        "faults = [\"k1\", \"k3\"]\n[[parts]]\nkind = \"lhs\"\ncount = 30\n",
    )
    .unwrap();
    let generated = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(["dataset", "generate", "--design"])
        .arg(&design)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(generated.status.success(), "{generated:?}");
    let model = dir.path().join("model");
    let study = dir.path().join("study");
    // Another run holds both folders (this test process, through the same lock).
    let _held = emaprog::folder_lock::FolderLock::acquire(&model).unwrap();
    let _study = emaprog::folder_lock::FolderLock::acquire(&study).unwrap();
    let train = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(["train", "--hidden", "2", "--epochs", "1", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(&model)
        .output()
        .unwrap();
    let reproduce = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(["reproduce", "--out"])
        .arg(&study)
        .output()
        .unwrap();
    for (what, out) in [("train", train), ("reproduce", reproduce)] {
        assert!(!out.status.success(), "{what}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("is in use by another emaprog run"),
            "{what}: {err}"
        );
    }
    // Nothing was written beside the lock.
    let written: Vec<_> = std::fs::read_dir(&model).unwrap().flatten().collect();
    assert_eq!(written.len(), 1, "{written:?}");
    assert!(!study.join("config.toml").exists());
}
