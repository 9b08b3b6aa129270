//! `emaprog train` from the outside: options that belong to LM are refused for other methods,
//! by name, before any data is read.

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
fn a_missing_database_is_named() {
    let err = refusal(&["--jtj", "structured-mixed"]);
    assert!(err.contains("missing.parquet"), "{err}");
}
