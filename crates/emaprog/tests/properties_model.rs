//! Property tests of model folders (`--model`): `model.json` and `model.safetensors` as
//! `ema_nn::Model::load` reads them, and the data identity `emaprog::network::Network::load`
//! checks on top. Damaged sidecars (with the weights' SHA-256 recomputed or not), damaged
//! weights, rewritten safetensors headers and arbitrary bytes never make a loader panic; a model
//! that loads predicts; every refusal names the model's file and what in it is wrong.
//!
//! Cases: `Model::load` 4,000 sidecar edits + 2,000 weight-byte edits + 2,000 header edits +
//! 2,000 arbitrary files = 10,000; `Network::load` 5,000 data-identity edits + 3,000 parameter
//! values + 2,000 sidecar edits = 10,000.

mod prop_support;

use ema_nn::model::{SIDECAR_FILE, WEIGHTS_FILE};
use ema_nn::{MinMaxScaler, Model, ModelMeta, NnError, RunOptions, Shape, TrainConfig, train};
use ema_sim::{Channel, Command, MODEL_VERSION, Params, Sampling};
use emaprog::doe::DesignFile;
use emaprog::evaluate::Estimator;
use emaprog::network::{DataIdentity, NetError, Network};
use prop_support::{
    Edit, JsonEdit, apply_json, config, damaged, edit, json_edit, json_value, quotes_a_name,
    scratch, shown,
};
use proptest::prelude::*;
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The two files of a model folder.
#[derive(Clone)]
struct Files {
    sidecar: Value,
    weights: Vec<u8>,
}

fn sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Writes a model folder (a fresh one per call) and returns it.
fn write(sidecar: &[u8], weights: &[u8]) -> PathBuf {
    let dir = scratch("model");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(SIDECAR_FILE), sidecar).unwrap();
    std::fs::write(dir.join(WEIGHTS_FILE), weights).unwrap();
    dir
}

fn read(dir: &Path) -> Files {
    Files {
        sidecar: serde_json::from_slice(&std::fs::read(dir.join(SIDECAR_FILE)).unwrap()).unwrap(),
        weights: std::fs::read(dir.join(WEIGHTS_FILE)).unwrap(),
    }
}

/// A 6-3-2 network trained for a few epochs by `ema_nn::train` (its sidecar holds the training
/// configuration and summary), saved once.
fn trained() -> &'static Files {
    static FILES: OnceLock<Files> = OnceLock::new();
    FILES.get_or_init(|| {
        let n = 40;
        let inputs: Vec<f64> = (0..n * 6).map(|i| ((i * 37 % 101) as f64).sin()).collect();
        let targets: Vec<f64> = (0..n * 2)
            .map(|i| 0.3 + 0.4 * ((i * 13 % 17) as f64 / 17.0))
            .collect();
        let data = ema_nn::Dataset::new(inputs, targets, 6, 2).unwrap();
        let config = TrainConfig {
            hidden: 3,
            max_epochs: 3,
            threads: 1,
            ..TrainConfig::default()
        };
        let meta = ModelMeta {
            output_names: vec!["k1".into(), "k3".into()],
            data_identity: json!({"model_version": "test", "rows": n}),
        };
        let model = train(&config, &data, meta, &RunOptions::default(), &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap()
        .model;
        let dir = scratch("trained");
        model.save(&dir).unwrap();
        Model::load(&dir).unwrap();
        read(&dir)
    })
}

/// A network as `emaprog train` writes one: k1 and k3 over their own boxes, 100 samples of each
/// of `channels`, with its data identity. Built directly (no simulation), saved once per channel
/// list.
fn emaprog_model(two_channels: bool) -> &'static Files {
    static ONE: OnceLock<Files> = OnceLock::new();
    static TWO: OnceLock<Files> = OnceLock::new();
    let cell = if two_channels { &TWO } else { &ONE };
    cell.get_or_init(|| {
        let channels = if two_channels {
            vec![Channel::I, Channel::IA]
        } else {
            vec![Channel::I]
        };
        let params = Params::default();
        let n_in = params.n_samples() * channels.len();
        let design = DesignFile::from_toml(
            "faults = [\"k1\", \"k3\"]\nlo = [0.25, 0.3]\nhi = [0.75, 0.7]\n[[parts]]\nkind = \"lhs\"\ncount = 20\n",
            "test",
        )
        .unwrap()
        .design()
        .unwrap();
        let identity = DataIdentity {
            model_version: MODEL_VERSION.to_string(),
            params_hash: params.hash(),
            params,
            command: Command::step(),
            sampling: Sampling::Point,
            channels,
            design: serde_json::from_str(&design.to_json()).unwrap(),
            faults: vec!["k1".into(), "k3".into()],
            lo: vec![0.25, 0.3],
            hi: vec![0.75, 0.7],
            seed: 0,
            rows: 20,
            dataset_sha256: "0".repeat(64),
            code_version: "properties".into(),
            noise_augmentation: None,
        };
        let rows = 20;
        let signals: Vec<f64> = (0..rows * n_in).map(|i| ((i % 97) as f64 * 0.3).cos()).collect();
        let targets: Vec<f64> = (0..rows)
            .flat_map(|r| [0.25 + 0.5 * r as f64 / 19.0, 0.3 + 0.4 * r as f64 / 19.0])
            .collect();
        let model = Model {
            network: ema_nn::Network::nguyen_widrow(Shape::new(n_in, 2, 2).unwrap(), 5).unwrap(),
            input_scaler: MinMaxScaler::fit(&signals, n_in).unwrap(),
            target_scaler: MinMaxScaler::fit(&targets, 2).unwrap(),
            output_names: vec!["k1".into(), "k3".into()],
            data_identity: serde_json::to_value(&identity).unwrap(),
            training: None,
        };
        let dir = scratch("emaprog-model");
        model.save(&dir).unwrap();
        Network::load(&dir).unwrap();
        read(&dir)
    })
}

/// The checks of a model refusal: it names a file of the folder, and for a field, the field.
fn check_model_refusal(e: &NnError, dir: &Path) -> Result<(), TestCaseError> {
    let message = e.to_string();
    prop_assert!(
        message.contains(&shown(dir)),
        "refusal does not name the model's file: {message}"
    );
    match e {
        NnError::CorruptModel { reason, .. } => {
            prop_assert!(!reason.trim().is_empty(), "{message}")
        }
        NnError::ChecksumMismatch {
            expected, actual, ..
        } => prop_assert!(expected != actual, "{message}"),
        NnError::UnsupportedFormat { .. } | NnError::Io { .. } | NnError::Json { .. } => {}
        other => prop_assert!(false, "unexpected kind of refusal: {other:?}"),
    }
    Ok(())
}

/// Loads `dir` with `Model::load`: a loaded model predicts an answer per output for a signal of
/// its length; a refusal passes [`check_model_refusal`].
fn check_model_load(dir: &Path) -> Result<Option<Model>, TestCaseError> {
    match Model::load(dir) {
        Ok(model) => {
            let s = model.network.shape();
            let y = model
                .predict(&vec![0.5; s.n_in])
                .map_err(|e| TestCaseError::fail(format!("a loaded model cannot predict: {e}")))?;
            prop_assert_eq!(y.len(), s.n_out);
            prop_assert_eq!(model.output_names.len(), s.n_out);
            Ok(Some(model))
        }
        Err(e) => {
            check_model_refusal(&e, dir)?;
            Ok(None)
        }
    }
}

/// Serialises a sidecar; with `rehash`, first records the weights' real SHA-256 in it (so that
/// the checks behind the checksum are reached).
fn sidecar_bytes(sidecar: &mut Value, weights: &[u8], rehash: bool) -> Vec<u8> {
    if rehash && let Some(o) = sidecar.as_object_mut() {
        o.insert("weights_sha256".into(), json!(sha256(weights)));
    }
    serde_json::to_vec_pretty(sidecar).unwrap()
}

/// A safetensors file split into its JSON header and its data.
fn split_safetensors(bytes: &[u8]) -> (Value, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (header, bytes[8 + n..].to_vec())
}

fn join_safetensors(header: &Value, data: &[u8], pad: bool) -> Vec<u8> {
    let mut h = serde_json::to_vec(header).unwrap();
    if pad {
        // safetensors pads the header with spaces to a multiple of 8 bytes.
        while !h.len().is_multiple_of(8) {
            h.push(b' ');
        }
    }
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

proptest! {
    #![proptest_config(config(4_000))]

    /// Sidecars with up to three edits anywhere (format, sizes, scalings, names, training
    /// record), the weights' checksum recomputed or not.
    #[test]
    fn damaged_sidecars_load_or_are_refused_by_name(
        edits in prop::collection::vec(json_edit(4), 1..=3),
        rehash in any::<bool>(),
    ) {
        let files = trained();
        let mut sidecar = files.sidecar.clone();
        for e in &edits {
            apply_json(&mut sidecar, e);
        }
        let dir = write(&sidecar_bytes(&mut sidecar, &files.weights, rehash), &files.weights);
        check_model_load(&dir)?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// Weights with damaged bytes (header length, header, data), the checksum recomputed (so that
    /// the safetensors checks run) or not.
    #[test]
    fn damaged_weights_are_refused_by_name(
        edits in prop::collection::vec(edit(Just("{}".to_string())), 1..=3),
        data_flip in prop::option::of((any::<prop::sample::Index>(), 1..=255u8)),
        rehash in prop::bool::weighted(0.8),
    ) {
        let files = trained();
        let mut weights = damaged(&files.weights, &edits);
        if let Some((i, mask)) = data_flip
            && !weights.is_empty()
        {
            // Damage inside the tensor data more often: NaN, infinities and huge weights.
            let at = weights.len() - 1 - i.index(weights.len().min(200));
            weights[at] ^= mask;
        }
        let mut sidecar = files.sidecar.clone();
        let dir = write(&sidecar_bytes(&mut sidecar, &weights, rehash), &weights);
        check_model_load(&dir)?;
    }

    /// Safetensors headers rewritten field by field (dtypes, shapes, offsets, names, metadata),
    /// with a correct length prefix and checksum, so that every check behind them runs.
    #[test]
    fn rewritten_weight_headers_are_refused_by_name(
        edits in prop::collection::vec(json_edit(3), 1..=3),
        pad in any::<bool>(),
    ) {
        let files = trained();
        let (mut header, data) = split_safetensors(&files.weights);
        for e in &edits {
            apply_json(&mut header, e);
        }
        let weights = join_safetensors(&header, &data, pad);
        let mut sidecar = files.sidecar.clone();
        let dir = write(&sidecar_bytes(&mut sidecar, &weights, true), &weights);
        check_model_load(&dir)?;
    }

    /// Arbitrary bytes or JSON in either file (the other one valid).
    #[test]
    fn arbitrary_model_files_are_refused_by_name(
        sidecar in prop_oneof![
            json_value().prop_map(|v| serde_json::to_vec(&v).unwrap()),
            prop::collection::vec(any::<u8>(), 0..200),
            Just(Vec::new()),
        ],
        weights in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..200),
            (0u64..400, prop::collection::vec(any::<u8>(), 0..100)).prop_map(|(n, rest)| {
                let mut b = n.to_le_bytes().to_vec();
                b.extend(rest);
                b
            }),
        ],
        which in 0..3u8,
    ) {
        let files = trained();
        let mut valid = files.sidecar.clone();
        let valid_sidecar = sidecar_bytes(&mut valid, &weights, true);
        let dir = match which {
            0 => write(&sidecar, &files.weights),
            1 => write(&valid_sidecar, &weights),
            _ => write(&sidecar, &weights),
        };
        check_model_load(&dir)?;
    }
}

/// The checks of a network refusal: it names the model folder, and the field or value wrong.
fn check_network_refusal(e: &NetError, dir: &Path) -> Result<(), TestCaseError> {
    let message = e.to_string();
    match e {
        NetError::Model(e) => return check_model_refusal(e, dir),
        NetError::Identity { message: why, .. } => prop_assert!(
            quotes_a_name(why) || why.contains("data identity"),
            "an identity refusal names no field: {message}"
        ),
        NetError::ModelVersion { found, .. } => prop_assert!(found != MODEL_VERSION),
        NetError::Simulator { .. } => {}
        NetError::NoiseLevel { .. } | NetError::NoNoiseLevel { .. } => {
            prop_assert!(false, "loading a model asks for no noise level: {message}")
        }
    }
    prop_assert!(
        message.contains(&shown(dir)),
        "refusal does not name the model folder: {message}"
    );
    Ok(())
}

/// Loads `dir` with `Network::load`: a loaded network's input is its channels' samples, it
/// answers a signal of that length with one estimate per fault, has its training box and builds
/// its simulator; a refusal passes [`check_network_refusal`].
fn check_network_load(dir: &Path) -> Result<(), TestCaseError> {
    let net = match Network::load(dir) {
        Ok(net) => net,
        Err(e) => return check_network_refusal(&e, dir),
    };
    let n_in = net.signal_width();
    prop_assert_eq!(n_in, net.channels().len() * net.identity.params.n_samples());
    let faults = net.fault_names();
    prop_assert_eq!(faults.len(), net.model.network.shape().n_out);
    let estimate = net
        .at_noise_level(0.0)
        .map_err(|e| TestCaseError::fail(format!("no noiseless network: {e}")))?
        .estimate(&vec![0.1; n_in])
        .map_err(|e| TestCaseError::fail(format!("a loaded network cannot estimate: {e}")))?;
    prop_assert_eq!(estimate.len(), faults.len());
    let training_box = net.training_box();
    prop_assert_eq!(training_box.indices().len(), faults.len());
    if let Err(e) = net.simulator() {
        prop_assert!(false, "a loaded network has no simulator: {e}");
    }
    Ok(())
}

/// An edit of the sidecar, under `data_identity` or anywhere.
#[derive(Debug, Clone)]
enum SidecarEdit {
    Identity(JsonEdit),
    Anywhere(JsonEdit),
}

impl SidecarEdit {
    fn apply(&self, sidecar: &mut Value) {
        match self {
            SidecarEdit::Identity(e) => {
                if let Some(id) = sidecar.get_mut("data_identity") {
                    apply_json(id, e);
                }
            }
            SidecarEdit::Anywhere(e) => {
                apply_json(sidecar, e);
            }
        }
    }
}

/// The `data_identity.params_hash` of a sidecar set to the hash of its parameters, when they
/// parse.
fn rehash_params(sidecar: &mut Value) {
    let Some(id) = sidecar.get_mut("data_identity") else {
        return;
    };
    if let Some(params) = id
        .get("params")
        .and_then(|p| serde_json::from_value::<Params>(p.clone()).ok())
    {
        id["params_hash"] = json!(params.hash());
    }
}

proptest! {
    #![proptest_config(config(5_000))]

    /// Data identities with up to three edits (versions, parameters, command, sampling,
    /// channels, design, faults, boxes), the parameter hash recomputed or not.
    #[test]
    fn damaged_data_identities_load_or_are_refused_by_name(
        edits in prop::collection::vec(
            prop_oneof![
                4 => json_edit(3).prop_map(SidecarEdit::Identity),
                1 => json_edit(2).prop_map(SidecarEdit::Anywhere),
            ],
            1..=3,
        ),
        two_channels in any::<bool>(),
        rehash in prop::bool::weighted(0.7),
    ) {
        let files = emaprog_model(two_channels);
        let mut sidecar = files.sidecar.clone();
        for e in &edits {
            e.apply(&mut sidecar);
        }
        if rehash {
            rehash_params(&mut sidecar);
        }
        let dir = write(&serde_json::to_vec(&sidecar).unwrap(), &files.weights);
        check_network_load(&dir)?;
    }
}

fn params_keys() -> Vec<String> {
    let Value::Object(o) = serde_json::to_value(Params::default()).unwrap() else {
        unreachable!()
    };
    o.keys().cloned().collect()
}

proptest! {
    #![proptest_config(config(3_000))]

    /// One simulator parameter set to an awkward value (zero, negative, tiny, huge, a sample
    /// count past `usize`), with a matching hash so that every check behind it runs.
    #[test]
    fn every_parameter_value_is_checked(
        key in prop::sample::select(params_keys()),
        value in prop_oneof![
            prop::sample::select(vec![
                json!(0.0), json!(-1.0), json!(1e-300), json!(1e300), json!(1e308), json!(5e16),
                json!(1e17), json!(9.3e16), json!(1e19), json!(2.5), json!(1.0), json!(0.25),
                json!(1e-5), json!(5e-3), json!(0.1), json!(true), json!("1"), Value::Null,
            ]),
            json_value(),
        ],
        also_dt_sample in prop::option::weighted(0.3, prop::sample::select(vec![1e-5, 1e-3, 5e-3, 1e-2, 1e-310])),
        two_channels in any::<bool>(),
        rehash in prop::bool::weighted(0.9),
    ) {
        let files = emaprog_model(two_channels);
        let mut sidecar = files.sidecar.clone();
        sidecar["data_identity"]["params"][&key] = value;
        if let Some(dt) = also_dt_sample {
            sidecar["data_identity"]["params"]["dt_sample"] = json!(dt);
        }
        if rehash {
            rehash_params(&mut sidecar);
        }
        let dir = write(&serde_json::to_vec(&sidecar).unwrap(), &files.weights);
        check_network_load(&dir)?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// The emaprog sidecar edited anywhere (output names, scalings, sizes too), and its weights
    /// damaged now and then.
    #[test]
    fn damaged_network_folders_load_or_are_refused_by_name(
        edits in prop::collection::vec(json_edit(4), 1..=3),
        weight_edit in prop::option::weighted(0.2, edit(Just(String::new()))),
        two_channels in any::<bool>(),
    ) {
        let files = emaprog_model(two_channels);
        let mut sidecar = files.sidecar.clone();
        for e in &edits {
            apply_json(&mut sidecar, e);
        }
        let weights = match &weight_edit {
            Some(e) => damaged(&files.weights, std::slice::from_ref::<Edit>(e)),
            None => files.weights.clone(),
        };
        let dir = write(&sidecar_bytes(&mut sidecar, &weights, true), &weights);
        check_network_load(&dir)?;
    }
}
