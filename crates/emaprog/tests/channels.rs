//! Several output channels through the pipeline: databases, a network trained on them,
//! evaluation and identification, and `--channels i` as today's single-current files.

use ema_nn::{LmParams, Method, TrainConfig};
use ema_sim::{Channel, FaultVector, Sampling};
use emaprog::dataset::{self, Dataset, DatasetSpec, GenerateOptions, GenerateOutcome};
use emaprog::doe::DesignFile;
use emaprog::training::train_on_file;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const DESIGN: &str = "faults = [\"k1\", \"k3\"]\n[[parts]]\nkind = \"lhs\"\ncount = 60\n";

fn spec(channels: &[Channel]) -> DatasetSpec {
    let design = DesignFile::from_toml(DESIGN, "test")
        .unwrap()
        .design()
        .unwrap();
    let mut spec = DatasetSpec::new(design);
    spec.channels = channels.to_vec();
    spec.sampling = Sampling::Window;
    spec
}

fn generate(spec: &DatasetSpec, path: &Path) {
    let outcome = dataset::generate(spec, path, &GenerateOptions::default()).unwrap();
    assert!(matches!(outcome, GenerateOutcome::Complete(_)));
}

/// A 3-neuron network trained for 2 LM epochs on `data`, in `dir/model`, and loaded.
fn train_small(data: &Path, dir: &Path) -> (PathBuf, emaprog::network::Network) {
    let config = TrainConfig {
        hidden: 3,
        max_epochs: 2,
        method: Method::Lm(LmParams::default()),
        ..TrainConfig::default()
    };
    let model = dir.join("model");
    train_on_file(data, &config, &model, false, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let net = emaprog::network::Network::load(&model).unwrap();
    (model, net)
}

fn emaprog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args)
        .output()
        .expect("emaprog runs")
}

/// `emaprog identify --model MODEL --signal SIGNAL --json`.
fn identify_json(model: &Path, signal: &Path) -> Output {
    emaprog(&[
        "identify",
        "--model",
        model.to_str().unwrap(),
        "--signal",
        signal.to_str().unwrap(),
        "--json",
    ])
}

#[test]
fn a_database_holds_each_channel_under_its_own_columns() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("phases.parquet");
    let channels = [Channel::IA, Channel::IB, Channel::OmegaM];
    let spec = spec(&channels);
    generate(&spec, &path);
    dataset::verify(&path).unwrap();
    let data = Dataset::open(&path).unwrap();
    assert_eq!(data.channels(), channels);
    assert_eq!((data.n_samples(), data.signal_width()), (100, 300));
    let sim = spec.simulator().unwrap();
    let sampler = spec.design.sampler(spec.seed);
    for r in [0usize, 17, 59] {
        let k = sampler.point(r as u64).unwrap().k;
        let mut want = vec![0.0; 300];
        sim.run_channels_into(&k, &channels, &mut want);
        assert_eq!(data.signal(r), want.as_slice(), "row {r}");
    }
    // Columns by name: pandas' df.filter(regex="^i_a_") selects one channel.
    let file = std::fs::File::open(&path).unwrap();
    let reader =
        parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    let names: Vec<String> = reader
        .schema()
        .fields()
        .iter()
        .map(|f| f.name().clone())
        .collect();
    assert_eq!(names[10], "i_a_005ms");
    assert_eq!(names[10 + 99], "i_a_500ms");
    assert_eq!(names[10 + 100], "i_b_005ms");
    assert_eq!(names[10 + 299], "omega_m_500ms");
    let info = dataset::read_info(&path).unwrap();
    assert_eq!(info.metadata["emaprog.channels"], "i_a,i_b,omega_m");
    assert_eq!(info.channels, ["i_a", "i_b", "omega_m"]);
}

#[test]
fn the_i_channel_alone_writes_todays_files() {
    let dir = tempfile::tempdir().unwrap();
    let design = dir.path().join("d.toml");
    std::fs::write(&design, DESIGN).unwrap();
    let plain = dir.path().join("plain.parquet");
    let explicit = dir.path().join("explicit.parquet");
    for (out, extra) in [(&plain, &[][..]), (&explicit, &["--channels", "i"][..])] {
        let args = [
            &["dataset", "generate", "--design", design.to_str().unwrap()][..],
            &["--out", out.to_str().unwrap(), "--json"],
            extra,
        ]
        .concat();
        let run = emaprog(&args);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
    }
    assert_eq!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&explicit).unwrap()
    );
    // No channel key and today's column names: files written before channels read the same.
    let info = dataset::read_info(&plain).unwrap();
    assert!(!info.metadata.contains_key("emaprog.channels"));
    assert_eq!(Dataset::open(&plain).unwrap().channels(), [Channel::I]);
    let bad = emaprog(&[
        "dataset",
        "generate",
        "--design",
        design.to_str().unwrap(),
        "--out",
        dir.path().join("bad.parquet").to_str().unwrap(),
        "--channels",
        "i,i_q",
    ]);
    assert!(!bad.status.success());
    let message = String::from_utf8_lossy(&bad.stderr);
    assert!(message.contains("unknown channel \"i_q\""), "{message}");
}

#[test]
fn a_network_on_several_channels_records_them_and_refuses_signals_without_them() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("two.parquet");
    let channels = [Channel::I, Channel::OmegaM];
    generate(&spec(&channels), &data);
    let (model, net) = train_small(&data, dir.path());
    assert_eq!(net.channels(), channels);
    assert_eq!(net.model.network.shape().n_in, 200);

    // Evaluation simulates both channels for its test signals.
    let eval = emaprog(&[
        "evaluate",
        "--model",
        model.to_str().unwrap(),
        "--tests",
        "5",
        "--heldout",
        "0",
        "--noise",
        "0,1",
        "--json",
    ]);
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );

    // identify: both columns, in any order, give an answer; the current alone is refused.
    let sim = net.simulator().unwrap();
    let k = FaultVector::with_levels(&[0, 2], &[0.4, 0.6]).unwrap();
    let mut samples = vec![0.0; 200];
    sim.run_channels_into(&k, &channels, &mut samples);
    let rows: String = (0..100)
        .map(|s| format!("{},{}\n", samples[100 + s], samples[s]))
        .collect();
    let both = dir.path().join("both.csv");
    std::fs::write(&both, format!("omega_m,current\n{rows}")).unwrap();
    let args = |signal: &Path| {
        vec![
            "identify".to_string(),
            "--model".into(),
            model.display().to_string(),
            "--signal".into(),
            signal.display().to_string(),
            "--json".into(),
        ]
    };
    let run = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args(&both))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let answer: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let direct = net.model.predict(&samples).unwrap();
    assert_eq!(answer["k"]["k1"].as_f64().unwrap(), direct[0]);
    let current_only = dir.path().join("current.csv");
    let rows: String = (0..100).map(|s| format!("{}\n", samples[s])).collect();
    std::fs::write(&current_only, format!("current\n{rows}")).unwrap();
    let refused = Command::new(env!("CARGO_BIN_EXE_emaprog"))
        .args(args(&current_only))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let message = String::from_utf8_lossy(&refused.stderr);
    assert!(message.contains("no `omega_m` column"), "{message}");
    assert!(message.contains("the channels i,omega_m"), "{message}");
}

#[test]
fn identify_resamples_a_fine_trace_at_the_models_own_period() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("coarse.parquet");
    let mut coarse = spec(&[Channel::I]);
    coarse.params.dt_sample = 0.01;
    generate(&coarse, &data);
    let (model, net) = train_small(&data, dir.path());
    assert_eq!(net.model.network.shape().n_in, 50);
    let sim = net.simulator().unwrap();
    let k = FaultVector::with_levels(&[0, 2], &[0.4, 0.6]).unwrap();
    let (samples, fine) = sim.run_fine(&k);
    let trace: String = fine
        .t
        .iter()
        .zip(&fine.current)
        .map(|(t, i)| format!("{t},{i}\n"))
        .collect();
    let signal = dir.path().join("fine.csv");
    std::fs::write(&signal, format!("t,current\n{trace}")).unwrap();
    let out = identify_json(&model, &signal);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let answer: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let direct = net.model.predict(&samples.current).unwrap();
    for (o, k) in ["k1", "k3"].iter().enumerate() {
        let got = answer["k"][k].as_f64().unwrap();
        assert!(
            (got - direct[o]).abs() < 1e-9,
            "{k}: {got} vs {}",
            direct[o]
        );
    }
}

#[test]
fn a_hall_network_reads_interval_means_and_refuses_what_it_cannot_resample() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("hall.parquet");
    let channels = [Channel::I, Channel::OmegaM];
    let mut spec = spec(&channels);
    spec.sampling = Sampling::WindowHall;
    generate(&spec, &data);
    let table = Dataset::open(&data).unwrap();
    assert_eq!((table.n_samples(), table.signal_width()), (128, 256));
    let names = dataset::signal_column_names(&channels, table.sample_times(), Sampling::WindowHall);
    assert_eq!(
        [
            &names[99],
            &names[100],
            &names[127],
            &names[128],
            &names[255]
        ],
        [
            "i_500ms",
            "i_hall01",
            "i_hall28",
            "omega_m_005ms",
            "omega_m_hall28"
        ]
    );
    let (model, net) = train_small(&data, dir.path());
    assert_eq!(net.model.network.shape().n_in, 256);

    let sim = net.simulator().unwrap();
    let k = FaultVector::with_levels(&[0, 2], &[0.4, 0.6]).unwrap();
    let mut samples = vec![0.0; 256];
    sim.run_channels_into(&k, &channels, &mut samples);
    let identify = |rows: &str, name: &str| {
        let signal = dir.path().join(name);
        std::fs::write(&signal, rows).unwrap();
        identify_json(&model, &signal)
    };
    let rows: String = (0..128)
        .map(|s| format!("{},{}\n", samples[s], samples[128 + s]))
        .collect();
    let run = identify(&format!("i,omega_m\n{rows}"), "both.csv");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let answer: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(
        answer["k"]["k3"].as_f64().unwrap(),
        net.model.predict(&samples).unwrap()[1]
    );

    // The window means alone are not the model's signal; nor is a fine trace.
    let windows: String = (0..100)
        .map(|s| format!("{},{}\n", samples[s], samples[128 + s]))
        .collect();
    let short = identify(&format!("i,omega_m\n{windows}"), "short.csv");
    let message = String::from_utf8_lossy(&short.stderr);
    assert!(!short.status.success());
    assert!(
        message.contains("allowed are 128 samples: 100 window means"),
        "{message}"
    );
    let (_, fine) = sim.run_fine(&k);
    let trace: String = (0..fine.t.len())
        .map(|s| format!("{},{},{}\n", fine.t[s], fine.current[s], fine.omega_m[s]))
        .collect();
    let refused = identify(&format!("t,i,omega_m\n{trace}"), "fine.csv");
    let message = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(message.contains("window_hall sampling"), "{message}");
}
