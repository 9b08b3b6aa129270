//! Property tests of database files and their manifests as `Dataset::open`, `read_info`,
//! `Manifest::read` and `verify` read them: damaged bytes, rewritten metadata and columns (with a
//! manifest that matches the new bytes, a stale one or none), edited manifests and arbitrary
//! bytes never make a reader panic; a file `verify` accepts opens with consistent contents; every
//! refusal names the file and the key, column, row or manifest field that is wrong.
//!
//! Cases: 2,500 damaged files + 4,500 rewritten files + 2,000 edited manifests + 1,000 arbitrary
//! files = 10,000, each read by all four entry points.

mod prop_support;

use arrow_array::{
    Array, ArrayRef, Float32Array, Float64Array, RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use ema_sim::{Channel, Command, Params, Sampling};
use emaprog::dataset::{
    self, Dataset, DatasetError, DatasetSpec, GenerateOptions, GenerateOutcome, Manifest, Shard,
    manifest_path, read_info, verify,
};
use emaprog::doe::{Design, Part, Scramble};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use prop_support::{
    JsonEdit, apply_json, awkward_number, config, damaged, edit, flip_pages, json_edit, json_value,
    quotes_a_name, scratch, shown,
};
use proptest::prelude::*;
use proptest::sample::Index;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// A valid database: its bytes, its manifest, and its content as read back.
struct Valid {
    bytes: Vec<u8>,
    manifest: Manifest,
    batches: Vec<RecordBatch>,
    metadata: BTreeMap<String, String>,
}

/// Two small databases, generated once: (0) k1, k2 on `i` alone, point samples of a step, 5
/// rows in row groups of 2; (1) shard 1/2 of k3, k6 on `i` and `theta_u`, window means of a
/// sine. Short horizons keep the files a few kB.
fn valid(which: usize) -> &'static Valid {
    static FILES: OnceLock<[Valid; 2]> = OnceLock::new();
    &FILES.get_or_init(|| {
        let short = |horizon: f64| Params {
            horizon,
            ..Params::default()
        };
        let a = DatasetSpec {
            seed: 3,
            params: short(0.05),
            chunk_rows: 2,
            ..DatasetSpec::new(
                Design::new(
                    "a",
                    vec![0, 1],
                    vec![0.25; 2],
                    vec![0.75; 2],
                    vec![Part::Grid { levels: vec![2, 1] }, Part::Lhs { count: 3 }],
                )
                .unwrap(),
            )
        };
        let b = DatasetSpec {
            seed: 9,
            command: Command::sine(),
            sampling: Sampling::Window,
            channels: vec![Channel::I, Channel::ThetaU],
            params: short(0.02),
            chunk_rows: 4,
            ..DatasetSpec::new(
                Design::new(
                    "b",
                    vec![2, 5],
                    vec![0.2, 0.3],
                    vec![0.8, 0.6],
                    vec![
                        Part::Sobol {
                            count: 4,
                            scramble: Scramble::Owen,
                        },
                        Part::Random { count: 4 },
                    ],
                )
                .unwrap(),
            )
        };
        let make = |spec: &DatasetSpec, shard: Option<Shard>| {
            let path = scratch("valid.parquet");
            let options = GenerateOptions {
                threads: 1,
                shard,
                ..GenerateOptions::default()
            };
            let outcome = dataset::generate(spec, &path, &options).unwrap();
            assert!(matches!(outcome, GenerateOutcome::Complete(_)));
            verify(&path).unwrap();
            let file = std::fs::File::open(&path).unwrap();
            let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
            let metadata = builder
                .metadata()
                .file_metadata()
                .key_value_metadata()
                .unwrap()
                .iter()
                .filter(|kv| kv.key.starts_with("emaprog."))
                .map(|kv| (kv.key.clone(), kv.value.clone().unwrap()))
                .collect();
            let batches = builder
                .with_batch_size(1024)
                .build()
                .unwrap()
                .map(Result::unwrap)
                .collect();
            Valid {
                bytes: std::fs::read(&path).unwrap(),
                manifest: Manifest::read(&path).unwrap(),
                batches,
                metadata,
            }
        };
        [make(&a, None), make(&b, Some(Shard::new(1, 2).unwrap()))]
    })[which]
}

fn sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// What lies beside a database file.
#[derive(Debug, Clone)]
enum ManifestKind {
    /// A manifest that matches the bytes and metadata.
    Fresh,
    /// The original file's manifest.
    Stale,
    /// None.
    Missing,
    /// A fresh manifest with edits.
    Edited(Vec<JsonEdit>),
}

fn manifest_kind() -> impl Strategy<Value = ManifestKind> {
    prop_oneof![
        5 => Just(ManifestKind::Fresh),
        1 => Just(ManifestKind::Stale),
        1 => Just(ManifestKind::Missing),
        1 => prop::collection::vec(json_edit(3), 1..=2).prop_map(ManifestKind::Edited),
    ]
}

/// Writes `bytes` as a database file (a fresh path per call) and the manifest `kind` beside it.
fn write(
    bytes: &[u8],
    metadata: &BTreeMap<String, String>,
    base: &Valid,
    kind: &ManifestKind,
) -> PathBuf {
    let path = scratch("db.parquet");
    std::fs::write(&path, bytes).unwrap();
    let rows = |m: &BTreeMap<String, String>| -> Option<u64> {
        let start: u64 = m.get("emaprog.index_start")?.parse().ok()?;
        m.get("emaprog.index_end")?
            .parse::<u64>()
            .ok()?
            .checked_sub(start)
    };
    let fresh = || Manifest {
        file: path.file_name().unwrap().to_string_lossy().into_owned(),
        rows: rows(metadata).unwrap_or(base.manifest.rows),
        bytes: bytes.len() as u64,
        sha256: sha256(bytes),
        metadata: metadata.clone(),
        ..base.manifest.clone()
    };
    let text = match kind {
        ManifestKind::Fresh => fresh().to_json(),
        ManifestKind::Stale => base.manifest.to_json(),
        ManifestKind::Missing => return path,
        ManifestKind::Edited(edits) => {
            let mut value = serde_json::to_value(fresh()).unwrap();
            for e in edits {
                apply_json(&mut value, e);
            }
            serde_json::to_string_pretty(&value).unwrap()
        }
    };
    std::fs::write(manifest_path(&path), text).unwrap();
    path
}

/// The checks of a database refusal: it names the file, and the key, column, row or manifest
/// problem.
fn check_refusal(e: &DatasetError, path: &Path) -> Result<(), TestCaseError> {
    let message = e.to_string();
    prop_assert!(
        message.contains(&shown(path)),
        "refusal does not name the file: {message}"
    );
    match e {
        DatasetError::Io { .. } | DatasetError::Parquet { .. } => {}
        DatasetError::Metadata {
            key, message: why, ..
        } => {
            prop_assert!(key.starts_with("emaprog."), "{message}");
            prop_assert!(!why.trim().is_empty(), "{message}");
        }
        DatasetError::Schema { message: why, .. } => prop_assert!(
            why.contains("column"),
            "a schema refusal names no column: {message}"
        ),
        DatasetError::Manifest { message: why, .. } => prop_assert!(
            why.contains("manifest") || quotes_a_name(why) || why.contains("rows"),
            "a manifest refusal says nothing of what differs: {message}"
        ),
        DatasetError::Size {
            expected, actual, ..
        } => prop_assert!(expected != actual),
        DatasetError::Checksum {
            expected, actual, ..
        } => prop_assert!(expected != actual),
        DatasetError::Row { message: why, .. } => prop_assert!(
            quotes_a_name(why) || why.starts_with('k') || why.contains("signal value"),
            "{message}"
        ),
        other => prop_assert!(false, "unexpected kind of refusal: {other:?}"),
    }
    Ok(())
}

/// Reads `path` with all four entry points and checks each answer, and that they agree: what
/// `verify` accepts, `Dataset::open`, `read_info` and `Manifest::read` accept too.
fn check_all(path: &Path) -> Result<(), TestCaseError> {
    let opened = Dataset::open(path);
    match &opened {
        Ok(d) => {
            let meta = d.metadata();
            let rows = d.rows();
            prop_assert_eq!(rows as u64, meta.rows());
            prop_assert_eq!(d.index().len(), rows);
            prop_assert_eq!(d.parts().len(), rows);
            prop_assert_eq!(d.k_all().len(), rows * 8);
            prop_assert_eq!(d.signals().len(), rows * d.signal_width());
            prop_assert_eq!(d.signal_width(), d.channels().len() * d.n_samples());
            prop_assert_eq!(d.k_chosen().len(), rows * d.chosen_faults().len());
            if rows > 0 {
                prop_assert_eq!(d.signal(rows - 1).len(), d.signal_width());
            }
        }
        Err(e) => check_refusal(e, path)?,
    }
    let info = read_info(path);
    match &info {
        Ok(info) => {
            prop_assert_eq!(&info.path, &shown(path));
            prop_assert!(!info.channels.is_empty() && info.n_samples > 0);
        }
        Err(e) => check_refusal(e, path)?,
    }
    let manifest = Manifest::read(path);
    if let Err(e) = &manifest {
        check_refusal(e, path)?;
    }
    match verify(path) {
        Ok(report) => {
            prop_assert!(manifest.is_ok(), "verified without a manifest");
            let Ok(d) = &opened else {
                prop_assert!(false, "verified but does not open: {:?}", opened.err());
                unreachable!()
            };
            prop_assert_eq!(report.rows, d.rows() as u64);
            prop_assert!(info.is_ok(), "verified but no info");
            prop_assert!(
                d.signals().iter().all(|v| v.is_finite()),
                "verified with a non-finite signal"
            );
        }
        Err(e) => check_refusal(&e, path)?,
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(2_500))]

    /// Valid files with damaged bytes: anywhere (magic, footer, footer length, offsets shifted)
    /// or only inside the pages, where the column decoders meet them.
    #[test]
    fn damaged_database_files_are_refused_by_name(
        which in 0..2usize,
        edits in prop::collection::vec(edit(Just(String::new())), 0..=2),
        page_flips in prop::collection::vec((any::<Index>(), 1..=255u8), 0..=3),
        tail_flip in prop::option::of((0..256usize, 1..=255u8)),
        manifest in manifest_kind(),
    ) {
        let base = valid(which);
        let mut bytes = base.bytes.clone();
        flip_pages(&mut bytes, &page_flips);
        let mut bytes = damaged(&bytes, &edits);
        // The footer (schema, metadata, row counts) is in the last bytes: damage it more often.
        if let Some((back, mask)) = tail_flip
            && back < bytes.len()
        {
            let at = bytes.len() - 1 - back;
            bytes[at] ^= mask;
        }
        let path = write(&bytes, &base.metadata, base, &manifest);
        check_all(&path)?;
    }
}

/// An edit of the `emaprog.*` key-value metadata.
#[derive(Debug, Clone)]
enum MetaEdit {
    /// Remove a key.
    Remove(Index),
    /// Replace a value by other text.
    Replace(Index, String),
    /// Edit a JSON value (`params`, `command_json`, `design`) in place.
    Json(Index, JsonEdit),
    /// Add a key.
    Add(String, String),
}

fn meta_text() -> impl Strategy<Value = String> {
    prop_oneof![
        awkward_number(),
        prop::sample::select(vec![
            "",
            "0/1",
            "1/2",
            "0/2",
            "2/2",
            "0/0",
            "point",
            "window",
            "i",
            "i,i",
            "theta_u,i",
            "i,theta_u",
            "emaprog-dataset-0",
            "mm-0",
            "{}",
            "[]",
            "null",
            "step(0.1)",
        ])
        .prop_map(String::from),
        json_value().prop_map(|v| v.to_string()),
        "[ -~]{0,16}",
    ]
}

fn meta_edit() -> impl Strategy<Value = MetaEdit> {
    prop_oneof![
        1 => any::<Index>().prop_map(MetaEdit::Remove),
        3 => (any::<Index>(), meta_text()).prop_map(|(i, v)| MetaEdit::Replace(i, v)),
        4 => (any::<Index>(), json_edit(3)).prop_map(|(i, e)| MetaEdit::Json(i, e)),
        1 => (
            prop::sample::select(vec!["emaprog.channels", "emaprog.extra", "other.key"]).prop_map(String::from),
            meta_text(),
        ).prop_map(|(k, v)| MetaEdit::Add(k, v)),
    ]
}

fn apply_meta(map: &mut BTreeMap<String, String>, edit: &MetaEdit) {
    let key =
        |i: &Index, map: &BTreeMap<String, String>| map.keys().nth(i.index(map.len())).cloned();
    match edit {
        MetaEdit::Remove(i) if !map.is_empty() => {
            let k = key(i, map).unwrap();
            map.remove(&k);
        }
        MetaEdit::Replace(i, v) if !map.is_empty() => {
            let k = key(i, map).unwrap();
            map.insert(k, v.clone());
        }
        MetaEdit::Json(i, e) => {
            let json_keys: Vec<&str> = ["emaprog.params", "emaprog.command_json", "emaprog.design"]
                .into_iter()
                .filter(|k| map.contains_key(*k))
                .collect();
            if json_keys.is_empty() {
                return;
            }
            let k = *i.get(&json_keys);
            if let Ok(mut value) = serde_json::from_str::<serde_json::Value>(&map[k]) {
                apply_json(&mut value, e);
                map.insert(k.to_string(), value.to_string());
            }
        }
        MetaEdit::Add(k, v) => {
            map.insert(k.clone(), v.clone());
        }
        _ => {}
    }
}

/// An edit of the table itself.
#[derive(Debug, Clone)]
enum ColumnEdit {
    /// Rename a column.
    Rename(Index, String),
    /// Drop a column.
    Drop(Index),
    /// Change one value of a column (the kind of change follows the column's type).
    Value(Index, Index, u8),
    /// Make a value null.
    Null(Index, Index),
    /// Store a column as another type.
    Cast(Index, bool),
    /// Remove the last row.
    DropRow,
}

fn column_edit() -> impl Strategy<Value = ColumnEdit> {
    prop_oneof![
        1 => (any::<Index>(), prop::sample::select(vec!["k9", "index", "i_005ms", "part", "x", ""]).prop_map(String::from))
            .prop_map(|(i, n)| ColumnEdit::Rename(i, n)),
        1 => any::<Index>().prop_map(ColumnEdit::Drop),
        4 => (any::<Index>(), any::<Index>(), any::<u8>()).prop_map(|(c, r, h)| ColumnEdit::Value(c, r, h)),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(c, r)| ColumnEdit::Null(c, r)),
        1 => (any::<Index>(), any::<bool>()).prop_map(|(c, s)| ColumnEdit::Cast(c, s)),
        1 => Just(ColumnEdit::DropRow),
    ]
}

/// The columns of `batches` joined into one set of (field, array) pairs.
fn columns(batches: &[RecordBatch]) -> Vec<(Field, ArrayRef)> {
    let schema = batches[0].schema();
    (0..schema.fields().len())
        .map(|c| {
            let parts: Vec<&dyn Array> = batches.iter().map(|b| b.column(c).as_ref()).collect();
            let joined = arrow_select_concat(&parts);
            (schema.field(c).clone().with_nullable(true), joined)
        })
        .collect()
}

/// Concatenates arrays of one of the dataset's types.
fn arrow_select_concat(parts: &[&dyn Array]) -> ArrayRef {
    match parts[0].data_type() {
        DataType::UInt64 => {
            Arc::new(UInt64Array::from_iter(parts.iter().flat_map(|a| {
                a.as_any().downcast_ref::<UInt64Array>().unwrap().iter()
            })))
        }
        DataType::Utf8 => Arc::new(StringArray::from_iter(parts.iter().flat_map(|a| {
            a.as_any()
                .downcast_ref::<StringArray>()
                .unwrap()
                .iter()
                .map(|s| s.map(str::to_string))
                .collect::<Vec<_>>()
        }))),
        DataType::Float64 => {
            Arc::new(Float64Array::from_iter(parts.iter().flat_map(|a| {
                a.as_any().downcast_ref::<Float64Array>().unwrap().iter()
            })))
        }
        other => panic!("unexpected column type {other}"),
    }
}

fn edit_value(array: &ArrayRef, row: usize, how: u8) -> ArrayRef {
    if let Some(a) = array.as_any().downcast_ref::<Float64Array>() {
        let mut v: Vec<Option<f64>> = a.iter().collect();
        v[row] = v[row].map(|x| match how % 6 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => 1e300,
            3 => -x,
            4 => f64::from_bits(x.to_bits() ^ 1),
            _ => x + 1.0,
        });
        Arc::new(Float64Array::from(v))
    } else if let Some(a) = array.as_any().downcast_ref::<UInt64Array>() {
        let mut v: Vec<Option<u64>> = a.iter().collect();
        v[row] = v[row].map(|x| match how % 3 {
            0 => x + 1,
            1 => x.wrapping_sub(1),
            _ => u64::MAX,
        });
        Arc::new(UInt64Array::from(v))
    } else if let Some(a) = array.as_any().downcast_ref::<StringArray>() {
        let mut v: Vec<Option<String>> = a.iter().map(|s| s.map(str::to_string)).collect();
        v[row] = Some(["cube", "", "lhs", "grid", "random", "sobol"][how as usize % 6].to_string());
        Arc::new(StringArray::from(v))
    } else {
        // A column already cast to another type by an earlier edit.
        array.clone()
    }
}

fn apply_column(cols: &mut Vec<(Field, ArrayRef)>, edit: &ColumnEdit) {
    if cols.is_empty() {
        return;
    }
    let rows = cols[0].1.len();
    match edit {
        ColumnEdit::Rename(c, name) => {
            let c = c.index(cols.len());
            cols[c].0 = cols[c].0.clone().with_name(name.clone());
        }
        ColumnEdit::Drop(c) => {
            cols.remove(c.index(cols.len()));
        }
        ColumnEdit::Value(c, r, how) if rows > 0 => {
            let c = c.index(cols.len());
            cols[c].1 = edit_value(&cols[c].1, r.index(rows), *how);
        }
        ColumnEdit::Null(c, r) if rows > 0 => {
            let c = c.index(cols.len());
            let r = r.index(rows);
            let keep: arrow_array::BooleanArray = (0..rows).map(|i| Some(i != r)).collect();
            cols[c].1 = arrow_nullif(&cols[c].1, &keep);
        }
        ColumnEdit::Cast(c, to_f32) => {
            let c = c.index(cols.len());
            let values: Vec<String> = (0..rows).map(|r| arrow_value_text(&cols[c].1, r)).collect();
            let (ty, array): (DataType, ArrayRef) = if *to_f32 {
                (
                    DataType::Float32,
                    Arc::new(Float32Array::from_iter(
                        values.iter().map(|s| s.parse::<f32>().ok()),
                    )),
                )
            } else {
                (DataType::Utf8, Arc::new(StringArray::from(values)))
            };
            cols[c] = (cols[c].0.clone().with_data_type(ty), array);
        }
        ColumnEdit::DropRow if rows > 0 => {
            for (_, a) in cols.iter_mut() {
                *a = a.slice(0, rows - 1);
            }
        }
        _ => {}
    }
}

/// `array` with the rows where `keep` is false set to null.
fn arrow_nullif(array: &ArrayRef, keep: &arrow_array::BooleanArray) -> ArrayRef {
    let rows = array.len();
    let kept = |i: usize| keep.value(i);
    if let Some(a) = array.as_any().downcast_ref::<Float64Array>() {
        Arc::new(Float64Array::from_iter(
            (0..rows).map(|i| kept(i).then(|| a.value(i))),
        ))
    } else if let Some(a) = array.as_any().downcast_ref::<UInt64Array>() {
        Arc::new(UInt64Array::from_iter(
            (0..rows).map(|i| kept(i).then(|| a.value(i))),
        ))
    } else if let Some(a) = array.as_any().downcast_ref::<StringArray>() {
        Arc::new(StringArray::from_iter(
            (0..rows).map(|i| kept(i).then(|| a.value(i))),
        ))
    } else {
        array.clone()
    }
}

fn arrow_value_text(array: &ArrayRef, row: usize) -> String {
    if array.is_null(row) {
        return String::new();
    }
    if let Some(a) = array.as_any().downcast_ref::<Float64Array>() {
        a.value(row).to_string()
    } else if let Some(a) = array.as_any().downcast_ref::<UInt64Array>() {
        a.value(row).to_string()
    } else if let Some(a) = array.as_any().downcast_ref::<StringArray>() {
        a.value(row).to_string()
    } else if let Some(a) = array.as_any().downcast_ref::<Float32Array>() {
        a.value(row).to_string()
    } else {
        String::new()
    }
}

/// Writes `cols` with `metadata` as a Parquet file in row groups of `group` rows.
fn parquet_bytes(
    cols: &[(Field, ArrayRef)],
    metadata: &BTreeMap<String, String>,
    group: usize,
) -> Vec<u8> {
    let schema = Arc::new(Schema::new(
        cols.iter().map(|(f, _)| f.clone()).collect::<Vec<_>>(),
    ));
    let props = WriterProperties::builder()
        .set_max_row_group_row_count(Some(group.max(1)))
        .set_key_value_metadata(Some(
            metadata
                .iter()
                .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
                .collect(),
        ))
        .build();
    let mut out = Vec::new();
    let mut writer = ArrowWriter::try_new(&mut out, schema.clone(), Some(props)).unwrap();
    if !cols.is_empty() {
        let batch =
            RecordBatch::try_new(schema, cols.iter().map(|(_, a)| a.clone()).collect()).unwrap();
        writer.write(&batch).unwrap();
    }
    writer.close().unwrap();
    out
}

proptest! {
    #![proptest_config(config(4_500))]

    /// Files rewritten with edited metadata (parameters, command, design, shard, range, chunk
    /// size, channels, format) and edited columns (names, types, values, nulls, rows), beside a
    /// fresh, stale, edited or missing manifest.
    #[test]
    fn rewritten_database_files_are_read_or_refused_by_name(
        which in 0..2usize,
        meta_edits in prop::collection::vec(meta_edit(), 0..=2),
        column_edits in prop::collection::vec(column_edit(), 0..=2),
        group in prop_oneof![Just(None), (1..6usize).prop_map(Some)],
        manifest in manifest_kind(),
    ) {
        let base = valid(which);
        let mut metadata = base.metadata.clone();
        for e in &meta_edits {
            apply_meta(&mut metadata, e);
        }
        let mut cols = columns(&base.batches);
        for e in &column_edits {
            apply_column(&mut cols, e);
        }
        let chunk = base.metadata["emaprog.chunk_rows"].parse::<usize>().unwrap();
        let bytes = parquet_bytes(&cols, &metadata, group.unwrap_or(chunk));
        let path = write(&bytes, &metadata, base, &manifest);
        check_all(&path)?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// The valid files beside manifests with edited fields (format, file, rows, bytes, SHA-256,
    /// metadata).
    #[test]
    fn edited_manifests_are_refused_by_name(
        which in 0..2usize,
        edits in prop::collection::vec(json_edit(2), 1..=3),
    ) {
        let base = valid(which);
        let path = write(&base.bytes, &base.metadata, base, &ManifestKind::Edited(edits));
        check_all(&path)?;
    }
}

proptest! {
    #![proptest_config(config(1_000))]

    /// Arbitrary bytes as the database file and as its manifest.
    #[test]
    fn arbitrary_database_files_are_refused_by_name(
        file in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..300),
            prop::collection::vec(any::<u8>(), 0..300).prop_map(|mut b| {
                // A Parquet magic at both ends and a plausible footer length.
                let mut out = b"PAR1".to_vec();
                out.append(&mut b);
                out.extend((out.len() as u32 / 2).to_le_bytes());
                out.extend(b"PAR1");
                out
            }),
        ],
        manifest in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..200),
            json_value().prop_map(|v| serde_json::to_vec(&v).unwrap()),
        ],
        with_manifest in any::<bool>(),
    ) {
        let path = scratch("junk.parquet");
        std::fs::write(&path, &file).unwrap();
        if with_manifest {
            std::fs::write(manifest_path(&path), &manifest).unwrap();
        }
        check_all(&path)?;
    }
}
