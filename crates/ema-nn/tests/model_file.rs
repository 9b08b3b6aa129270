//! Model files: bit-exact round trip and rejection of damaged files.

mod common;

use std::ops::ControlFlow;
use std::path::Path;

use ema_nn::model::{SIDECAR_FILE, WEIGHTS_FILE};
use ema_nn::{Model, ModelMeta, NnError, PredictScratch, RunOptions, TrainConfig, predict, train};

fn trained() -> Model {
    let data = common::latent_dataset(120, 8, 2);
    let config = TrainConfig {
        hidden: 4,
        max_epochs: 5,
        threads: 1,
        ..TrainConfig::default()
    };
    let meta = ModelMeta {
        output_names: (1..=5).map(|i| format!("k{i}")).collect(),
        data_identity: serde_json::json!({"model_version": "test", "param_hash": "abc", "design": "grid+lhs"}),
    };
    train(&config, &data, meta, &RunOptions::default(), &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap()
    .model
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in [WEIGHTS_FILE, SIDECAR_FILE] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
}

#[test]
fn round_trip_is_bit_exact() {
    let model = trained();
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let back = Model::load(dir.path()).unwrap();
    assert_eq!(back, model);
    let bits = |m: &Model| {
        m.network
            .params()
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&back), bits(&model));
    for (a, b) in back.input_scaler.gain.iter().zip(&model.input_scaler.gain) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
    assert_eq!(back.output_names[0], "k1");
    assert_eq!(back.data_identity["design"], "grid+lhs");
    let s = common::latent_dataset(3, 8, 9);
    let p1 = predict(&model, s.input(0)).unwrap();
    let mut scratch = PredictScratch::new(&back);
    let mut p2 = vec![0.0; 5];
    back.predict_into(s.input(0), &mut scratch, &mut p2)
        .unwrap();
    assert_eq!(p1, p2);
    assert!(matches!(
        predict(&model, &[0.0; 7]),
        Err(NnError::ShapeMismatch { .. })
    ));
    let batch = model.predict_batch(s.inputs(), 1).unwrap();
    for (a, b) in batch[..5].iter().zip(&p1) {
        assert!((a - b).abs() < 1e-12);
    }
}

#[test]
fn a_fixed_last_input_folds_into_the_first_layer() {
    let model = trained();
    let signals = common::latent_dataset(20, 8, 4);
    for value in [-0.3, 0.0, 0.7, 2.5] {
        let folded = model.with_last_input_fixed(value).unwrap();
        assert_eq!(folded.network.shape().n_in, 7);
        assert_eq!(folded.input_scaler.len(), 7);
        assert!(folded.validate().is_ok());
        for r in 0..signals.n_samples() {
            let mut full = signals.input(r).to_vec();
            *full.last_mut().unwrap() = value;
            let (a, b) = (
                model.predict(&full).unwrap(),
                folded.predict(&full[..7]).unwrap(),
            );
            for (a, b) in a.iter().zip(&b) {
                assert!(
                    (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
                    "{value}: {a} vs {b}"
                );
            }
        }
    }
    assert!(model.with_last_input_fixed(f64::NAN).is_err());
    let one_input = model
        .with_last_input_fixed(0.0)
        .and_then(|m| (0..5).try_fold(m, |m, _| m.with_last_input_fixed(0.0)))
        .unwrap();
    assert_eq!(one_input.network.shape().n_in, 2);
    let last = one_input.with_last_input_fixed(0.0).unwrap();
    assert!(matches!(
        last.with_last_input_fixed(0.0),
        Err(NnError::BadField { .. })
    ));
}

#[test]
fn damaged_files_are_rejected() {
    let model = trained();
    let good = tempfile::tempdir().unwrap();
    model.save(good.path()).unwrap();
    let weights = std::fs::read(good.path().join(WEIGHTS_FILE)).unwrap();
    let sidecar = std::fs::read_to_string(good.path().join(SIDECAR_FILE)).unwrap();

    // One flipped bit in the weights.
    let d = tempfile::tempdir().unwrap();
    copy_dir(good.path(), d.path());
    let mut w = weights.clone();
    let n = w.len();
    w[n - 3] ^= 0x10;
    std::fs::write(d.path().join(WEIGHTS_FILE), &w).unwrap();
    assert!(matches!(
        Model::load(d.path()),
        Err(NnError::ChecksumMismatch { .. })
    ));

    // Truncated weights.
    std::fs::write(d.path().join(WEIGHTS_FILE), &weights[..weights.len() / 2]).unwrap();
    assert!(matches!(
        Model::load(d.path()),
        Err(NnError::ChecksumMismatch { .. })
    ));

    // Truncated sidecar.
    copy_dir(good.path(), d.path());
    std::fs::write(d.path().join(SIDECAR_FILE), &sidecar[..sidecar.len() / 2]).unwrap();
    assert!(matches!(Model::load(d.path()), Err(NnError::Json { .. })));

    // Missing weights.
    copy_dir(good.path(), d.path());
    std::fs::remove_file(d.path().join(WEIGHTS_FILE)).unwrap();
    assert!(matches!(Model::load(d.path()), Err(NnError::Io { .. })));

    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v: serde_json::Value = serde_json::from_str(&sidecar).unwrap();
        f(&mut v);
        copy_dir(good.path(), d.path());
        std::fs::write(d.path().join(SIDECAR_FILE), serde_json::to_vec(&v).unwrap()).unwrap();
        Model::load(d.path())
    };
    // Sizes that do not match the tensors.
    assert!(matches!(
        edit(&|v| v["n_hidden"] = 5.into()),
        Err(NnError::CorruptModel { .. })
    ));
    // Future format version.
    assert!(matches!(
        edit(&|v| v["format_version"] = 99.into()),
        Err(NnError::UnsupportedFormat { .. })
    ));
    // Scaler of the wrong length.
    assert!(matches!(
        edit(&|v| {
            v["input_scaling"]["gain"].as_array_mut().unwrap().pop();
        }),
        Err(NnError::CorruptModel { .. })
    ));
    // Wrong number of output names.
    assert!(matches!(
        edit(&|v| {
            v["output_names"].as_array_mut().unwrap().pop();
        }),
        Err(NnError::CorruptModel { .. })
    ));
    // Weights of another model, with a matching checksum: the shapes give it away.
    let other = tempfile::tempdir().unwrap();
    let mut m2 = model.clone();
    m2.network = ema_nn::Network::nguyen_widrow(ema_nn::Shape::new(8, 6, 5).unwrap(), 1).unwrap();
    m2.save(other.path()).unwrap();
    let w2 = std::fs::read(other.path().join(WEIGHTS_FILE)).unwrap();
    let sha: String = {
        use sha2::Digest;
        sha2::Sha256::digest(&w2)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    copy_dir(good.path(), d.path());
    std::fs::write(d.path().join(WEIGHTS_FILE), &w2).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&sidecar).unwrap();
    v["weights_sha256"] = sha.into();
    std::fs::write(d.path().join(SIDECAR_FILE), serde_json::to_vec(&v).unwrap()).unwrap();
    let err = Model::load(d.path()).unwrap_err();
    assert!(matches!(err, NnError::CorruptModel { .. }), "{err}");
    assert!(err.to_string().contains("shape"), "{err}");
}
