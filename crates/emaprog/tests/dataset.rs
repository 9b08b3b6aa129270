//! Behaviour of training-database generation: determinism across threads and shards, resume,
//! verification, the reader, and the CLI.

use ema_sim::{FaultVector, Sampling, Simulator};
use emaprog::dataset::{
    self, Dataset, DatasetError, DatasetSpec, GenerateOptions, GenerateOutcome, Shard,
    manifest_path, spool_path,
};
use emaprog::doe::{Design, Part, PartKind, Scramble};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// 9 grid + 40 LHS + 16 Sobol + 10 random = 75 simulations over k1, k2, k6; 16-row chunks.
fn small_spec() -> DatasetSpec {
    let design = Design::new(
        "small",
        vec![0, 1, 5],
        vec![0.25; 3],
        vec![0.75; 3],
        vec![
            Part::Grid {
                levels: vec![3, 3, 1],
            },
            Part::Lhs { count: 40 },
            Part::Sobol {
                count: 16,
                scramble: Scramble::Owen,
            },
            Part::Random { count: 10 },
        ],
    )
    .unwrap();
    let mut spec = DatasetSpec::new(design);
    spec.seed = 11;
    spec.chunk_rows = 16;
    spec
}

fn opts(threads: usize) -> GenerateOptions {
    GenerateOptions {
        threads,
        ..GenerateOptions::default()
    }
}

fn complete(outcome: GenerateOutcome) -> dataset::GenerateReport {
    match outcome {
        GenerateOutcome::Complete(r) => r,
        other => panic!("not complete: {other:?}"),
    }
}

fn gen_file(spec: &DatasetSpec, path: &Path, options: &GenerateOptions) -> Vec<u8> {
    complete(dataset::generate(spec, path, options).unwrap());
    std::fs::read(path).unwrap()
}

#[test]
fn bytes_do_not_depend_on_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let one = gen_file(&spec, &dir.path().join("one.parquet"), &opts(1));
    let two = gen_file(&spec, &dir.path().join("two.parquet"), &opts(2));
    assert_eq!(one, two);
    // Rayon pools built by the caller give the same result too.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let three = pool.install(|| gen_file(&spec, &dir.path().join("three.parquet"), &opts(0)));
    assert_eq!(one, three);
    // The manifests agree as well, except for nothing: they hold no time stamps.
    let m1 = std::fs::read_to_string(manifest_path(&dir.path().join("one.parquet"))).unwrap();
    let m2 = std::fs::read_to_string(manifest_path(&dir.path().join("two.parquet"))).unwrap();
    assert_eq!(
        m1.replace("one.parquet", "x"),
        m2.replace("two.parquet", "x")
    );
    // A different seed changes the random parts.
    let mut other = spec.clone();
    other.seed = 12;
    assert_ne!(
        one,
        gen_file(&other, &dir.path().join("seed12.parquet"), &opts(2))
    );
}

#[test]
fn merged_shards_equal_a_single_run() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let full = gen_file(&spec, &dir.path().join("full.parquet"), &opts(2));
    let mut shards = Vec::new();
    // 75 rows in 4 shards: 18, 19, 19, 19 rows, boundaries off the 16-row chunks.
    for i in [2u32, 0, 3, 1] {
        let path = dir.path().join(format!("shard{i}.parquet"));
        let options = GenerateOptions {
            shard: Some(Shard::new(i, 4).unwrap()),
            ..opts(1 + i as usize % 2)
        };
        complete(dataset::generate(&spec, &path, &options).unwrap());
        dataset::verify(&path).unwrap();
        shards.push(path);
    }
    let merged = dir.path().join("merged.parquet");
    let report = dataset::merge(&merged, &shards, false).unwrap();
    assert_eq!(report.rows, 75);
    assert_eq!(std::fs::read(&merged).unwrap(), full);
    let manifest =
        |name: &str| std::fs::read_to_string(manifest_path(&dir.path().join(name))).unwrap();
    assert_eq!(
        manifest("merged.parquet"),
        manifest("full.parquet").replace("full.parquet", "merged.parquet")
    );

    // Missing and foreign shards are refused.
    let err = dataset::merge(&dir.path().join("m2.parquet"), &shards[..3], false).unwrap_err();
    assert!(err.to_string().contains("missing"), "{err}");
    let mut other = spec.clone();
    other.seed = 99;
    let foreign = dir.path().join("foreign.parquet");
    let options = GenerateOptions {
        shard: Some(Shard::new(1, 4).unwrap()),
        ..opts(2)
    };
    complete(dataset::generate(&other, &foreign, &options).unwrap());
    let mut mixed = shards.clone();
    mixed[3] = foreign;
    let err = dataset::merge(&dir.path().join("m3.parquet"), &mixed, false).unwrap_err();
    assert!(err.to_string().contains("emaprog.seed"), "{err}");
}

#[test]
fn an_interrupted_run_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let reference = gen_file(&spec, &dir.path().join("reference.parquet"), &opts(2));

    let out = dir.path().join("resumed.parquet");
    let stop_after = |n| GenerateOptions {
        max_chunks: Some(n),
        ..opts(2)
    };
    match dataset::generate(&spec, &out, &stop_after(2)).unwrap() {
        GenerateOutcome::Interrupted {
            chunks_done,
            chunks_total,
            spool,
        } => {
            assert_eq!((chunks_done, chunks_total), (2, 5));
            assert_eq!(spool, spool_path(&out));
        }
        other => panic!("{other:?}"),
    }
    assert!(!out.exists(), "no file under the final name before the end");
    assert!(spool_path(&out).exists());

    // A cancelled run stops before simulating anything more.
    let cancelled = GenerateOptions {
        cancel: Some(Arc::new(AtomicBool::new(true))),
        ..opts(1)
    };
    assert!(matches!(
        dataset::generate(&spec, &out, &cancelled).unwrap(),
        GenerateOutcome::Interrupted { chunks_done: 2, .. }
    ));

    // A resume with other settings is refused, naming the setting.
    let mut other = spec.clone();
    other.sampling = Sampling::Window;
    let err = dataset::generate(&other, &out, &opts(2)).unwrap_err();
    assert!(matches!(err, DatasetError::Spool { .. }), "{err}");
    assert!(err.to_string().contains("emaprog.sampling"), "{err}");

    // Simulate one more chunk on one thread, then finish on two.
    assert!(matches!(
        dataset::generate(
            &spec,
            &out,
            &GenerateOptions {
                max_chunks: Some(1),
                ..opts(1)
            }
        )
        .unwrap(),
        GenerateOutcome::Interrupted { chunks_done: 3, .. }
    ));
    // The spool keeps the seconds its three chunks took over both calls; the end reports them.
    let recorded = spool_seconds(&out).expect("the spool records its simulation time");
    assert!(recorded.is_finite() && recorded > 0.0, "{recorded}");
    let report = complete(dataset::generate(&spec, &out, &opts(2)).unwrap());
    assert_eq!((report.chunks_reused, report.chunks_computed), (3, 2));
    assert_eq!(report.earlier_simulate_seconds, Some(recorded));
    assert_eq!(std::fs::read(&out).unwrap(), reference);
    assert!(
        !spool_path(&out).exists(),
        "the spool is removed at the end"
    );
    dataset::verify(&out).unwrap();

    // Rerunning a finished run does nothing; a different run refuses to overwrite.
    let again = complete(dataset::generate(&spec, &out, &opts(2)).unwrap());
    assert!(again.up_to_date);
    let mut seed = spec.clone();
    seed.seed = 5;
    assert!(matches!(
        dataset::generate(&seed, &out, &opts(2)).unwrap_err(),
        DatasetError::Exists { .. }
    ));
    let forced = GenerateOptions {
        force: true,
        ..opts(2)
    };
    assert!(!complete(dataset::generate(&seed, &out, &forced).unwrap()).up_to_date);
}

/// Generates `spec` into `out` but stops after `chunks` chunks, leaving its spool.
fn interrupt_after(spec: &DatasetSpec, out: &Path, chunks: u64) {
    let options = GenerateOptions {
        max_chunks: Some(chunks),
        ..opts(2)
    };
    assert!(matches!(
        dataset::generate(spec, out, &options).unwrap(),
        GenerateOutcome::Interrupted { .. }
    ));
}

/// The seconds a generation's spool records for the chunks in it.
fn spool_seconds(out: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(spool_path(out).join("simulated_seconds")).ok()?;
    text.trim().parse().ok()
}

#[test]
fn the_time_of_a_resumed_generation_is_unknown_only_without_its_record() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let fresh =
        complete(dataset::generate(&spec, &dir.path().join("fresh.parquet"), &opts(2)).unwrap());
    assert_eq!(fresh.earlier_simulate_seconds, Some(0.0));
    // A spool without the record, as a build before it left them: the earlier time is unknown.
    let out = dir.path().join("old-spool.parquet");
    interrupt_after(&spec, &out, 2);
    std::fs::remove_file(spool_path(&out).join("simulated_seconds")).unwrap();
    let report = complete(dataset::generate(&spec, &out, &opts(2)).unwrap());
    assert_eq!(report.chunks_reused, 2);
    assert_eq!(report.earlier_simulate_seconds, None);
}

#[test]
fn a_damaged_spool_chunk_is_recomputed() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let reference = gen_file(&spec, &dir.path().join("reference.parquet"), &opts(2));
    let out = dir.path().join("damaged.parquet");
    interrupt_after(&spec, &out, 3);
    let chunk = spool_path(&out).join("chunk-000000001.f64");
    let mut bytes = std::fs::read(&chunk).unwrap();
    bytes[100] ^= 0x40;
    std::fs::write(&chunk, bytes).unwrap();
    complete(dataset::generate(&spec, &out, &opts(2)).unwrap());
    assert_eq!(std::fs::read(&out).unwrap(), reference);
}

/// `small_spec`'s design without its Sobol and random parts: its first 49 points.
fn base_of_small_spec() -> DatasetSpec {
    let mut spec = small_spec();
    let d = &spec.design;
    spec.design = Design::new(
        "small-base",
        d.faults().to_vec(),
        d.lo().to_vec(),
        d.hi().to_vec(),
        d.parts()[..2].to_vec(),
    )
    .unwrap();
    spec
}

#[test]
fn a_topped_up_design_copies_the_rows_it_shares_and_ends_with_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let fresh = gen_file(&spec, &dir.path().join("fresh.parquet"), &opts(2));
    let base = dir.path().join("base.parquet");
    gen_file(&base_of_small_spec(), &base, &opts(2));

    // 49 shared points: chunks 0..48 of 16 rows are copied, 48..64 (one shared row) and 64..75
    // are simulated.
    let out = dir.path().join("reused.parquet");
    let reusing = GenerateOptions {
        reuse: Some(base.clone()),
        ..opts(1)
    };
    let report = complete(dataset::generate(&spec, &out, &reusing).unwrap());
    assert_eq!((report.chunks_copied, report.chunks_computed), (3, 2));
    assert_eq!(report.chunks_reused, 0);
    assert_eq!(std::fs::read(&out).unwrap(), fresh);

    // Another seed draws other LHS points, so only rows of the grid would match: no chunk is
    // whole, nothing is copied, and the output is still the design's.
    let mut reseeded = base_of_small_spec();
    reseeded.seed = 12;
    let other_points = dir.path().join("other-points.parquet");
    gen_file(&reseeded, &other_points, &opts(2));
    let out = dir.path().join("not-copied.parquet");
    let options = GenerateOptions {
        reuse: Some(other_points),
        ..opts(2)
    };
    let report = complete(dataset::generate(&spec, &out, &options).unwrap());
    assert_eq!((report.chunks_copied, report.chunks_computed), (0, 5));
    assert_eq!(std::fs::read(&out).unwrap(), fresh);

    // A resumed run keeps its own chunks and copies the rest.
    let out = dir.path().join("resumed.parquet");
    let first_two = GenerateOptions {
        max_chunks: Some(2),
        ..opts(2)
    };
    assert!(matches!(
        dataset::generate(&spec, &out, &first_two).unwrap(),
        GenerateOutcome::Interrupted { .. }
    ));
    let report = complete(dataset::generate(&spec, &out, &reusing).unwrap());
    assert_eq!(
        (
            report.chunks_reused,
            report.chunks_copied,
            report.chunks_computed
        ),
        (2, 1, 2)
    );
    assert_eq!(std::fs::read(&out).unwrap(), fresh);
}

#[test]
fn rows_of_other_signals_or_of_a_damaged_file_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_spec();
    let attempt = |reuse: &Path, name: &str| {
        let options = GenerateOptions {
            reuse: Some(reuse.to_path_buf()),
            ..opts(2)
        };
        let err = dataset::generate(&spec, &dir.path().join(name), &options).unwrap_err();
        assert!(matches!(err, DatasetError::Reuse { .. }), "{err}");
        err.to_string()
    };
    let mut windows = base_of_small_spec();
    windows.sampling = Sampling::Window;
    let window_base = dir.path().join("window-base.parquet");
    gen_file(&windows, &window_base, &opts(2));
    let message = attempt(&window_base, "a.parquet");
    assert!(message.contains("emaprog.sampling"), "{message}");
    assert!(message.contains("window-base.parquet"), "{message}");

    let mut longer_period = base_of_small_spec();
    longer_period.params.dt_sample = 0.01;
    let coarse = dir.path().join("coarse.parquet");
    gen_file(&longer_period, &coarse, &opts(2));
    let message = attempt(&coarse, "b.parquet");
    assert!(message.contains("emaprog.params_hash"), "{message}");

    let base = dir.path().join("base.parquet");
    let bytes = gen_file(&base_of_small_spec(), &base, &opts(2));
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x01;
    std::fs::write(&base, flipped).unwrap();
    let message = attempt(&base, "c.parquet");
    assert!(
        message.contains("not the one its manifest records"),
        "{message}"
    );
    // A refused run writes nothing, not even its resume directory.
    assert!(!dir.path().join("c.parquet").exists());
    assert!(!spool_path(&dir.path().join("c.parquet")).exists());
}

fn copy_with_manifest(from: &Path, to: &Path) {
    std::fs::copy(from, to).unwrap();
    std::fs::copy(manifest_path(from), manifest_path(to)).unwrap();
}

#[test]
fn verify_catches_flipped_bytes_and_truncation() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.parquet");
    let bytes = gen_file(&small_spec(), &good, &opts(2));
    let report = dataset::verify(&good).unwrap();
    assert_eq!(report.rows, 75);

    let flipped = dir.path().join("flipped.parquet");
    copy_with_manifest(&good, &flipped);
    let mut b = bytes.clone();
    b[bytes.len() / 2] ^= 0x01;
    std::fs::write(&flipped, &b).unwrap();
    let err = dataset::verify(&flipped).unwrap_err();
    assert!(matches!(err, DatasetError::Checksum { .. }), "{err}");
    assert!(err.to_string().contains("corrupted"), "{err}");

    let truncated = dir.path().join("truncated.parquet");
    copy_with_manifest(&good, &truncated);
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    let err = dataset::verify(&truncated).unwrap_err();
    assert!(matches!(err, DatasetError::Size { .. }), "{err}");
    assert!(err.to_string().contains("truncated"), "{err}");
    // Readers refuse the truncated file too (its footer is gone).
    assert!(Dataset::open(&truncated).is_err());

    let orphan = dir.path().join("orphan.parquet");
    std::fs::copy(&good, &orphan).unwrap();
    let err = dataset::verify(&orphan).unwrap_err();
    assert!(matches!(err, DatasetError::Manifest { .. }), "{err}");

    // A consistent file and manifest whose content is not the design's is caught too.
    let mut forged = small_spec();
    forged.chunk_rows = 16;
    let forged_path = dir.path().join("forged.parquet");
    gen_file(&forged, &forged_path, &opts(2));
    let mut manifest: dataset::Manifest =
        serde_json::from_str(&std::fs::read_to_string(manifest_path(&forged_path)).unwrap())
            .unwrap();
    manifest.metadata.insert("emaprog.seed".into(), "12".into());
    std::fs::write(manifest_path(&forged_path), manifest.to_json()).unwrap();
    let err = dataset::verify(&forged_path).unwrap_err();
    assert!(err.to_string().contains("emaprog.seed"), "{err}");
}

#[test]
fn the_reader_returns_the_design_and_the_simulations() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("read.parquet");
    let spec = small_spec();
    gen_file(&spec, &path, &opts(2));
    let data = Dataset::open(&path).unwrap();
    assert_eq!(data.rows(), 75);
    assert_eq!(data.n_samples(), 100);
    assert_eq!(data.chosen_faults(), &[0, 1, 5]);
    assert_eq!(data.signals().len(), 75 * 100);
    assert_eq!(data.k_all().len(), 75 * 8);
    let chosen = data.k_chosen();
    assert_eq!(chosen.len(), 75 * 3);
    let meta = data.metadata();
    assert_eq!(meta.model_version, ema_sim::MODEL_VERSION);
    assert_eq!(meta.params_hash, ema_sim::Params::default().hash());
    assert_eq!(meta.seed, 11);
    assert_eq!(meta.design, spec.design);
    assert_eq!(meta.code_version, emaprog::provenance::CODE_VERSION);
    assert_eq!(data.parts()[0], PartKind::Grid);
    assert_eq!(data.parts()[74], PartKind::Random);
    let sampler = spec.design.sampler(spec.seed);
    let sim = Simulator::nominal();
    for r in [0usize, 9, 30, 50, 74] {
        let p = sampler.point(r as u64).unwrap();
        assert_eq!(&data.k_all()[r * 8..(r + 1) * 8], p.k.values());
        assert_eq!(
            &chosen[r * 3..(r + 1) * 3],
            &[p.k.values()[0], p.k.values()[1], p.k.values()[5]]
        );
        assert_eq!(data.signal(r), sim.run(&p.k).current.as_slice(), "row {r}");
    }
    // Unchosen faults stay nominal.
    assert_eq!(data.k_all()[7], FaultVector::NOMINAL.values()[7]);
    let info = dataset::read_info(&path).unwrap();
    assert_eq!((info.rows, info.row_groups), (75, 5));
}

fn emaprog(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn cli_generates_inspects_and_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let design = dir.path().join("design.toml");
    std::fs::write(
        &design,
        "name = \"cli\"\nfaults = [\"k2\", \"k8\"]\nseed = 3\nsampling = \"window\"\n\
         [[parts]]\nkind = \"grid\"\nlevels = [4, 2]\n[[parts]]\nkind = \"sobol\"\ncount = 32\nscramble = \"shift\"\n",
    )
    .unwrap();
    let out: PathBuf = dir.path().join("cli.parquet");
    let o = emaprog(&[
        "dataset",
        "generate",
        "--design",
        s(&design),
        "--out",
        s(&out),
        "--threads",
        "2",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = emaprog(&["dataset", "info", s(&out), "--json"]);
    assert!(o.status.success());
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(info["rows"], 40);
    assert_eq!(info["metadata"]["emaprog.sampling"], "window");
    assert_eq!(info["metadata"]["emaprog.seed"], "3");
    let o = emaprog(&["dataset", "info", s(&out)]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("k2, k8"));
    let o = emaprog(&["dataset", "verify", s(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // The same design with 10 LHS points more, in chunks of 8 rows: the first 40 rows are
    // copied from the 40-row database of the same chunk size, the other 10 simulated.
    let generate_in_eights = |design: &Path, out: &Path, extra: &[&str]| {
        let mut args = vec![
            "dataset",
            "generate",
            "--design",
            s(design),
            "--out",
            s(out),
        ];
        args.extend(["--chunk-rows", "8", "--json"]);
        args.extend(extra);
        let o = emaprog(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let base = dir.path().join("base.parquet");
    generate_in_eights(&design, &base, &[]);
    let longer = dir.path().join("longer.toml");
    let text = std::fs::read_to_string(&design).unwrap();
    std::fs::write(&longer, text + "[[parts]]\nkind = \"lhs\"\ncount = 10\n").unwrap();
    let report = generate_in_eights(
        &longer,
        &dir.path().join("longer.parquet"),
        &["--reuse", s(&base)],
    );
    assert_eq!(report["rows"], 50);
    assert_eq!(report["chunks_copied"], 5);
    assert_eq!(report["chunks_computed"], 2);
    assert_eq!(report["simulated_rows"], 10);

    let mut bytes = std::fs::read(&out).unwrap();
    bytes[200] ^= 0xff;
    std::fs::write(&out, bytes).unwrap();
    let o = emaprog(&["dataset", "verify", s(&out)]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("SHA-256"));

    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "faults = [\"k1\"]\n[[parts]]\nkind = \"lhs\"\ncounts = 5\n",
    )
    .unwrap();
    let o = emaprog(&[
        "dataset",
        "generate",
        "--design",
        s(&bad),
        "--out",
        s(&dir.path().join("x.parquet")),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("counts"), "{err}");
    let o = emaprog(&[
        "dataset",
        "generate",
        "--preset",
        "simple",
        "--out",
        "x.parquet",
        "--shard",
        "4/4",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("0 ≤ I < N"));
}

#[test]
fn the_shipped_window_topup_design_is_the_simple_design_topped_up() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/design-topup-window.toml");
    let file = emaprog::doe::DesignFile::read(&path).unwrap();
    let design = file.design().unwrap();
    let topped = Design::simple().topped_up(16_384).unwrap();
    assert_eq!(design.len(), 22_509);
    assert_eq!(design.parts(), topped.parts());
    assert_eq!(
        (design.faults(), design.lo(), design.hi()),
        (topped.faults(), topped.lo(), topped.hi())
    );
}
