//! `emaprog simulate` from the outside: the JSON contract, plots, fine traces and bad input.

use std::process::Command;

fn emaprog(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args)
        .output()
        .expect("emaprog runs")
}

#[test]
fn json_output_has_the_documented_fields() {
    let out = emaprog(&["simulate", "--k", "0,0,0,0,0,0,0.5,0.5", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["model"], "mm-1");
    assert_eq!(v["k"].as_array().unwrap().len(), 8);
    let t = v["t"].as_array().unwrap();
    let current = v["current"].as_array().unwrap();
    assert_eq!((t.len(), current.len()), (100, 100));
    assert!((t[0].as_f64().unwrap() - 0.005).abs() < 1e-12);
    assert!((current[0].as_f64().unwrap() - 8.0183).abs() < 1e-4);
    assert!((v["theta_u_final"].as_f64().unwrap() - 0.101273).abs() < 1e-6);
}

#[test]
fn plot_and_fine_trace_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let svg = dir.path().join("nominal.svg");
    let csv = dir.path().join("fine.csv");
    let out = emaprog(&[
        "simulate",
        "--k",
        "0.5,0.5,0.5,0,0,0.3,0.5,0.5",
        "--sampling",
        "window",
        "--plot",
        svg.to_str().unwrap(),
        "--fine",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    let fine = std::fs::read_to_string(&csv).unwrap();
    let mut lines = fine.lines();
    assert!(lines.next().unwrap().starts_with("t_s,current_a,i_ref_a"));
    assert_eq!(lines.count(), 50_000);
}

#[test]
fn missing_or_malformed_k_is_a_clear_error() {
    for (args, needle) in [
        (vec!["simulate"], "--k"),
        (vec!["simulate", "--k", "0,0,0"], "8 components"),
        (vec!["simulate", "--k", "0,0,0,0,0,0,0.5,abc"], "k8"),
        (vec!["simulate", "--k", "0,0,1.5,0,0,0,0.5,0.5"], "k3 = 1.5"),
        (vec!["simulate", "--k", "-1,0,0,0,0,0,0.5,0.5"], "k1 = -1"),
        (
            vec!["simulate", "--k", "0,0,0,0,0,0,0.5,0.5", "--noise", "-1"],
            "--noise -1 must be",
        ),
        (
            vec!["simulate", "--k", "0,0,0,0,0,0,0.5,0.5", "--plot", "x.jpg"],
            ".svg or .png",
        ),
    ] {
        let out = emaprog(&args);
        assert!(!out.status.success(), "{args:?} should fail");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}

#[test]
fn each_cause_of_an_error_is_printed_once() {
    let out = emaprog(&[
        "simulate",
        "--k",
        "0,0,0,0,0,0,0.5,0.5",
        "--series",
        "/nonexistent.csv",
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.matches("os error 2").count(), 1, "{stderr}");
}

#[test]
fn a_reader_that_goes_away_ends_the_run_quietly() {
    use std::io::Read;
    // 50,000 rows: far more than a pipe holds, so the writer meets the closed pipe.
    let mut child = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args([
            "simulate",
            "--k",
            "0,0,0,0,0,0,0.5,0.5",
            "--dt-sample",
            "0.00001",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("emaprog runs");
    let mut first = [0u8; 16];
    child.stdout.take().unwrap().read_exact(&mut first).unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
}
