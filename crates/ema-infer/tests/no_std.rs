//! ema-infer needs neither std nor alloc and has no panicking path: `tests/probe/lib.rs`, a
//! `no_std` static library with its own panic handler and no allocator that instantiates the
//! forward pass at the embedded study's shapes, builds (release, `panic = "abort"`, offline, in
//! a scratch project of its own), and its object code calls no panic function.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Names of core's panicking entry points (bounds checks, unwrap, slicing, arithmetic, `panic!`).
const PANIC_SYMBOLS: [&str; 4] = ["panic", "_failed", "_fail", "assert"];

/// Writes the probe's scratch project and builds it; returns the probe's object file.
fn build_probe() -> PathBuf {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ema-infer-probe");
    std::fs::create_dir_all(&root).unwrap();
    let manifest = format!(
        "[package]\nname = \"ema-infer-probe\"\nversion = \"0.0.0\"\nedition = \"2024\"\npublish = false\n\n\
         [lib]\npath = {lib:?}\ncrate-type = [\"staticlib\"]\n\n\
         [dependencies]\nema-infer = {{ path = {dep:?} }}\n\n\
         [profile.release]\npanic = \"abort\"\ncodegen-units = 1\n\n\
         # Not a member of the repository's workspace.\n[workspace]\n",
        lib = crate_dir.join("tests/probe/lib.rs"),
        dep = crate_dir,
    );
    std::fs::write(root.join("Cargo.toml"), manifest).unwrap();
    // The repository's lock file pins libm to the version the workspace builds with.
    std::fs::copy(crate_dir.join("../../Cargo.lock"), root.join("Cargo.lock")).unwrap();
    let object = root.join("probe.o");
    let _ = std::fs::remove_file(&object);
    // A build cargo considers fresh would not run rustc, and so not write the object again.
    let _ = std::fs::remove_dir_all(root.join("target"));
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "rustc",
            "--offline",
            "--release",
            "--lib",
            "--manifest-path",
        ])
        .arg(root.join("Cargo.toml"))
        .arg("--target-dir")
        .arg(root.join("target"))
        .arg("--")
        .arg(format!("--emit=link,obj={}", object.display()))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "the no_std probe does not build:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    object
}

fn contains(haystack: &[u8], needle: &str) -> bool {
    haystack
        .windows(needle.len())
        .any(|w| w.eq_ignore_ascii_case(needle.as_bytes()))
}

#[test]
fn the_forward_pass_links_without_std_or_alloc_and_calls_no_panic() {
    let object = std::fs::read(build_probe()).unwrap();
    // Not vacuous: the instantiations are in the object, calling libm's tanh and tanhf.
    for needle in ["4tanh", "5tanhf"] {
        assert!(
            contains(&object, needle),
            "the probe's object lacks {needle}"
        );
    }
    for needle in PANIC_SYMBOLS {
        assert!(
            !contains(&object, needle),
            "the forward pass has a panicking path: its object names `{needle}`"
        );
    }
}

#[test]
fn the_crate_declares_no_std_and_denies_panics() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    assert!(lib.contains("\n#![no_std]\n"));
    for lint in [
        "clippy::panic",
        "clippy::unwrap_used",
        "clippy::expect_used",
        "clippy::indexing_slicing",
    ] {
        assert!(
            lib.contains(&format!("    {lint},\n")),
            "{lint} is not denied"
        );
    }
    assert!(!lib.contains("extern crate alloc"));
}
