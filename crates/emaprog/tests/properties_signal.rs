//! Property tests of the measured-signal reader (`emaprog identify --signal`): CSV and Parquet
//! files, valid, damaged or arbitrary, never make `read_signal` or `RawSignal::resample` panic,
//! an accepted signal is what the file holds, and every refusal names the file and what in it is
//! wrong (a column, a row, the header, the declaration).
//!
//! Cases: 4,000 damaged CSV files, 2,000 single bad cells, 1,500 arbitrary byte strings, 1,500
//! generated and 1,500 damaged Parquet files, 2,000 fine traces resampled: 12,500 in all.

mod prop_support;

use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, Int64Array, StringArray};
use arrow_schema::{DataType, Field, Schema};
use ema_sim::{Channel, Sampling};
use emaprog::signal::{RawSignal, SignalError, SignalSpec, column_names, read_signal};
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use prop_support::{Edit, config, damaged, edit, flip_pages, quotes_a_name, scratch, shown};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// The spec of the paper's networks: 100 samples every 5 ms.
fn spec(sampling: Sampling, identity: &[(&str, &str)]) -> SignalSpec {
    SignalSpec {
        samples: 100,
        period: 5e-3,
        sampling,
        identity: identity
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
    }
}

fn sampling() -> impl Strategy<Value = Sampling> {
    prop::sample::select(vec![Sampling::Point, Sampling::Window, Sampling::WindowRms])
}

/// Deterministic values for a column: `seed` picks the pattern, `scale` the magnitude.
fn column_values(seed: u64, scale: f64, n: usize) -> Vec<f64> {
    let mut x = seed | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            ((x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale
        })
        .collect()
}

/// A CSV signal file as a user writes one.
#[derive(Debug, Clone)]
struct Csv {
    /// The channels the model reads, in its order.
    asked: Vec<Channel>,
    /// Column names of the header, in file order.
    header: Vec<String>,
    /// Rows of cells (as text), in header order.
    rows: Vec<Vec<String>>,
    /// `# key = value` lines before the header.
    declarations: Vec<String>,
}

impl Csv {
    fn text(&self) -> String {
        let mut text: String = self.declarations.iter().map(|d| d.clone() + "\n").collect();
        text += &self.header.join(",");
        text.push('\n');
        for row in &self.rows {
            text += &row.join(",");
            text.push('\n');
        }
        text
    }
}

prop_compose! {
    /// A well-formed CSV: the asked channels under one of their names (any case), maybe extra
    /// columns and a `t` column, 0..=201 rows (mostly 100, or a fine trace over 0..0.5 s).
    fn csv()(
        asked in prop::sample::subsequence(Channel::ALL.to_vec(), 1..=3).prop_shuffle(),
        alias in any::<prop::sample::Index>(),
        upper in any::<bool>(),
        extra in prop::sample::subsequence(vec!["voltage", "t_ms", "note"], 0..=2),
        t in prop::option::weighted(0.3, prop::sample::select(vec!["t", "t_s", "T"])),
        rows in prop_oneof![4 => Just(100usize), 1 => 0..4usize, 1 => 98..103usize, 1 => Just(201usize)],
        dt in prop::sample::select(vec![2.5e-3, 5e-3, 1e-3, 0.0, -2.5e-3]),
        t0 in prop::sample::select(vec![0.0, 2.5e-3, 5e-3, 0.02]),
        seed in any::<u64>(),
        scale in prop::sample::select(vec![1.0, 20.0, 1e-300, 1e150, 1e300]),
        order in any::<prop::sample::Index>(),
        declarations in prop::collection::vec(
            (
                prop::sample::select(vec!["model", "Model", "command", "sampling", "note", ""]),
                prop::sample::select(vec![" = ", ": ", "=", " "]),
                prop::sample::select(vec!["mm-1", "mm-0", "step(0.1)", "point", "window", ""]),
            ),
            0..3,
        ),
    ) -> Csv {
        let mut header: Vec<String> = asked
            .iter()
            .map(|&c| {
                let name = alias.get(column_names(c)).to_string();
                if upper { name.to_uppercase() } else { name }
            })
            .chain(extra.iter().map(|s| s.to_string()))
            .chain(t.map(str::to_string))
            .collect();
        let width = header.len();
        let mut columns: Vec<Vec<String>> = (0..width)
            .map(|c| {
                column_values(seed.wrapping_add(c as u64), scale, rows)
                    .into_iter()
                    .map(|v| v.to_string())
                    .collect()
            })
            .collect();
        if t.is_some() {
            columns[width - 1] = (0..rows).map(|r| (t0 + r as f64 * dt).to_string()).collect();
        }
        // Rotate the columns so that the channel columns are not always first.
        let shift = order.index(width);
        header.rotate_left(shift);
        columns.rotate_left(shift);
        let rows = (0..rows).map(|r| columns.iter().map(|c| c[r].clone()).collect()).collect();
        let declarations = declarations
            .into_iter()
            .map(|(k, sep, v)| format!("# {k}{sep}{v}"))
            .collect();
        Csv { asked, header, rows, declarations }
    }
}

/// Cell contents that are no number, or no finite one.
fn bad_cell() -> impl Strategy<Value = (String, bool)> {
    prop_oneof![
        prop::sample::select(vec![
            "abc", "1.2.3", "--1", "0x1F", "1e", "e5", "∞", "1 2", "\"1\"", "1;2", "NULL", "-",
        ])
        .prop_map(|s| (s.to_string(), false)),
        prop::sample::select(vec![
            "NaN",
            "nan",
            "inf",
            "-inf",
            "+inf",
            "infinity",
            "-Infinity",
            "1e309",
            "-1e400",
        ])
        .prop_map(|s| (s.to_string(), true)),
    ]
}

/// The checks every refusal of a signal must pass: it names the file, and a concrete thing in it.
fn check_refusal(
    e: &SignalError,
    path: &Path,
    raw: Option<&RawSignal>,
    spec: &SignalSpec,
) -> Result<(), TestCaseError> {
    let message = e.to_string();
    prop_assert!(
        message.contains(&shown(path)),
        "refusal does not name the file: {message}"
    );
    match e {
        SignalError::Io { source, .. } => {
            prop_assert!(!source.to_string().is_empty(), "{message}");
        }
        SignalError::Format { message: what, .. } => prop_assert!(
            quotes_a_name(what) || what.contains("header") || what.contains("Parquet"),
            "a format refusal names no column, row or header: {message}"
        ),
        SignalError::NotFinite { column, value, .. } => {
            prop_assert!(!value.is_finite(), "{message}");
            prop_assert!(
                Channel::ALL.iter().any(|c| c.name() == column) || column == "t",
                "{message}"
            );
        }
        SignalError::WrongLength { got, samples, .. } => {
            prop_assert!(got != samples, "{message}");
            prop_assert!(raw.is_some_and(|r| r.t.is_none()), "{message}");
        }
        SignalError::Mismatch {
            key,
            found,
            expected,
            ..
        } => {
            prop_assert_eq!(spec.identity.get(key), Some(expected), "{}", message);
            prop_assert_eq!(
                raw.and_then(|r| r.declared.get(key)),
                Some(found),
                "{}",
                message
            );
            prop_assert!(found != expected, "{message}");
        }
    }
    Ok(())
}

/// Reads `path` for `asked`, resamples what is accepted, and checks both answers.
fn read_and_resample(
    path: &Path,
    asked: &[Channel],
    spec: &SignalSpec,
) -> Result<Option<Vec<f64>>, TestCaseError> {
    let raw = match read_signal(path, asked) {
        Ok(raw) => raw,
        Err(e) => {
            check_refusal(&e, path, None, spec)?;
            return Ok(None);
        }
    };
    let order: Vec<Channel> = raw.channels.iter().map(|(c, _)| *c).collect();
    prop_assert_eq!(&order, asked, "channels not in the model's order");
    let n = raw.channels[0].1.len();
    for (c, values) in &raw.channels {
        prop_assert!(!values.is_empty(), "{c}: an accepted column is empty");
        prop_assert_eq!(values.len(), n, "columns of different lengths");
        prop_assert!(values.iter().all(|v| v.is_finite()), "{c}: non-finite");
    }
    if let Some(t) = &raw.t {
        prop_assert_eq!(t.len(), n);
        prop_assert!(t.iter().all(|v| v.is_finite()));
    }
    match raw.resample(spec, path) {
        Ok(x) => {
            prop_assert_eq!(x.len(), asked.len() * spec.samples);
            if raw.t.is_none() {
                // Without times, the samples pass through unchanged.
                let all: Vec<f64> = raw.channels.iter().flat_map(|(_, v)| v.clone()).collect();
                prop_assert_eq!(&x, &all);
            }
            let bounded = raw
                .channels
                .iter()
                .all(|(_, v)| v.iter().all(|x| x.abs() <= 1e100));
            if bounded {
                prop_assert!(
                    x.iter().all(|v| v.is_finite()),
                    "finite samples resampled to a non-finite input"
                );
            }
            Ok(Some(x))
        }
        Err(e) => {
            check_refusal(&e, path, Some(&raw), spec)?;
            Ok(None)
        }
    }
}

fn csv_edit() -> impl Strategy<Value = Edit> {
    edit(prop_oneof![
        Just("# model = mm-0".to_string()),
        Just("current".to_string()),
        Just(",,,".to_string()),
        "[-+.,0-9eE a-z]{0,12}",
    ])
}

proptest! {
    #![proptest_config(config(4_000))]

    /// Well-formed files with up to three damaging edits.
    #[test]
    fn damaged_csv_files_are_read_or_refused_by_name(
        file in csv(),
        edits in prop::collection::vec(csv_edit(), 0..=3),
        sampling in sampling(),
        declared in prop::sample::subsequence(
            vec![("model", "mm-1"), ("command", "step(0.1)"), ("sampling", "point")],
            0..=3,
        ),
    ) {
        let path = scratch("signal.csv");
        std::fs::write(&path, damaged(file.text().as_bytes(), &edits)).unwrap();
        read_and_resample(&path, &file.asked, &spec(sampling, &declared))?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// One bad cell in an otherwise valid file: refused, naming the row (or sample index) and
    /// the channel's column.
    #[test]
    fn a_bad_cell_is_refused_naming_its_row_and_column(
        file in csv(),
        rows in 1..120usize,
        row in any::<prop::sample::Index>(),
        which in any::<prop::sample::Index>(),
        (cell, parses) in bad_cell(),
    ) {
        // Plain cells everywhere, so that the bad one is the only problem in the file.
        let mut file = Csv {
            rows: vec![vec!["0.5".to_string(); file.header.len()]; rows],
            declarations: Vec::new(),
            ..file
        };
        let channel = *which.get(&file.asked);
        let lowered: Vec<String> = file.header.iter().map(|h| h.to_ascii_lowercase()).collect();
        let col = lowered.iter().position(|h| column_names(channel).contains(&h.as_str())).unwrap();
        let r = row.index(file.rows.len());
        file.rows[r][col] = cell.clone();
        let path = scratch("cell.csv");
        std::fs::write(&path, file.text()).unwrap();
        let e = read_signal(&path, &file.asked).expect_err("a bad cell was accepted");
        let message = e.to_string();
        prop_assert!(message.contains(&shown(&path)), "{message}");
        prop_assert!(message.contains(&format!("`{channel}`")), "column not named: {message}");
        match e {
            SignalError::Format { .. } => {
                prop_assert!(!parses, "{message}");
                prop_assert!(message.contains(&format!("data row {}", r + 1)), "row not named: {message}");
                prop_assert!(message.contains(&format!("{:?}", cell.trim())), "value not shown: {message}");
            }
            SignalError::NotFinite { index, .. } => {
                prop_assert!(parses, "{message}");
                prop_assert_eq!(index, r, "{}", message);
            }
            other => prop_assert!(false, "unexpected refusal {other:?}"),
        }
    }
}

proptest! {
    #![proptest_config(config(1_500))]

    /// Arbitrary bytes, text and CSV-like junk under a `.csv` or `.txt` name.
    #[test]
    fn arbitrary_bytes_are_refused_by_name(
        bytes in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..400),
            "\\PC{0,300}".prop_map(String::into_bytes),
            "(current|i|t|i_a|#)?[-+.,0-9eEna\n #=:]{0,300}".prop_map(String::into_bytes),
        ],
        asked in prop::sample::subsequence(Channel::ALL.to_vec(), 1..=2),
        name in prop::sample::select(vec!["junk.csv", "junk.txt", "junk"]),
    ) {
        let path = scratch(name);
        std::fs::write(&path, &bytes).unwrap();
        read_and_resample(&path, &asked, &spec(Sampling::Point, &[("model", "mm-1")]))?;
    }
}

/// The Arrow type of a generated Parquet column.
#[derive(Debug, Clone, Copy)]
enum Kind {
    F64,
    F64Nulls,
    F64NaN,
    F32,
    I64,
    Utf8,
    Bool,
}

fn column(kind: Kind, seed: u64, rows: usize) -> (DataType, ArrayRef) {
    let v = column_values(seed, 10.0, rows);
    match kind {
        Kind::F64 => (DataType::Float64, Arc::new(Float64Array::from(v))),
        Kind::F64Nulls => (
            DataType::Float64,
            Arc::new(Float64Array::from_iter(
                v.iter()
                    .enumerate()
                    .map(|(i, &x)| (i % 7 != 3).then_some(x)),
            )),
        ),
        Kind::F64NaN => {
            let mut v = v;
            if let Some(x) = v.get_mut(rows / 2) {
                *x = f64::NAN;
            }
            (DataType::Float64, Arc::new(Float64Array::from(v)))
        }
        Kind::F32 => (
            DataType::Float32,
            Arc::new(Float32Array::from_iter_values(v.iter().map(|&x| x as f32))),
        ),
        Kind::I64 => (
            DataType::Int64,
            Arc::new(Int64Array::from_iter_values(v.iter().map(|&x| x as i64))),
        ),
        Kind::Utf8 => (
            DataType::Utf8,
            Arc::new(StringArray::from_iter_values(
                v.iter().map(|x| x.to_string()),
            )),
        ),
        Kind::Bool => (
            DataType::Boolean,
            Arc::new(BooleanArray::from_iter(v.iter().map(|&x| Some(x > 0.0)))),
        ),
    }
}

/// Writes a Parquet file with these columns, `rows` rows in row groups of `group` rows and the
/// key-value metadata.
fn write_parquet(
    path: &Path,
    columns: &[(String, Kind)],
    rows: usize,
    group: usize,
    kv: &[(String, Option<String>)],
) {
    let (fields, arrays): (Vec<Field>, Vec<ArrayRef>) = columns
        .iter()
        .enumerate()
        .map(|(i, (name, kind))| {
            let (ty, array) = column(*kind, i as u64 + 1, rows);
            (Field::new(name, ty, true), array)
        })
        .unzip();
    let schema = Arc::new(Schema::new(fields));
    let props = WriterProperties::builder()
        .set_max_row_group_row_count(Some(group.max(1)))
        .set_key_value_metadata(Some(
            kv.iter()
                .map(|(k, v)| KeyValue {
                    key: k.clone(),
                    value: v.clone(),
                })
                .collect(),
        ))
        .build();
    let file = std::fs::File::create(path).unwrap();
    let mut writer = ArrowWriter::try_new(file, schema.clone(), Some(props)).unwrap();
    if !columns.is_empty() {
        let batch = arrow_array::RecordBatch::try_new(schema, arrays).unwrap();
        writer.write(&batch).unwrap();
    }
    writer.close().unwrap();
}

/// A valid 100-sample, two-channel Parquet signal, written once.
fn valid_parquet() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let path = scratch("valid.parquet");
        let columns = [
            ("current".to_string(), Kind::F64),
            ("i_a".to_string(), Kind::F64),
        ];
        let kv = [("model".to_string(), Some("mm-1".to_string()))];
        write_parquet(&path, &columns, 100, 40, &kv);
        let bytes = std::fs::read(&path).unwrap();
        let raw = read_signal(&path, &[Channel::I, Channel::IA]).unwrap();
        raw.resample(&spec(Sampling::Point, &[("model", "mm-1")]), &path)
            .unwrap();
        bytes
    })
}

fn parquet_columns() -> impl Strategy<Value = Vec<(String, Kind)>> {
    let name = prop::sample::select(vec![
        "current", "i", "i_a", "i_b", "theta_u", "t", "T", "t_s", "x", "Current",
    ]);
    let kind = prop_oneof![
        6 => Just(Kind::F64),
        1 => Just(Kind::F64Nulls),
        1 => Just(Kind::F64NaN),
        1 => Just(Kind::F32),
        1 => Just(Kind::I64),
        1 => Just(Kind::Utf8),
        1 => Just(Kind::Bool),
    ];
    prop::collection::vec((name.prop_map(String::from), kind), 0..5)
}

proptest! {
    #![proptest_config(config(1_500))]

    /// Parquet files with any mix of column names and types, nulls, NaN, row groups and
    /// declarations.
    #[test]
    fn generated_parquet_files_are_read_or_refused_by_name(
        columns in parquet_columns(),
        rows in prop_oneof![3 => Just(100usize), 1 => 0..5usize, 1 => 99..102usize],
        group in prop_oneof![Just(1000usize), 1..40usize],
        kv in prop::collection::vec(
            (
                prop::sample::select(vec!["model", "MODEL", "sampling", "command", "other"]).prop_map(String::from),
                prop::option::of(prop::sample::select(vec!["mm-1", "mm-0", "point", "window", ""]).prop_map(String::from)),
            ),
            0..3,
        ),
        asked in prop::sample::subsequence(vec![Channel::I, Channel::IA, Channel::IB], 1..=2),
        sampling in sampling(),
    ) {
        let path = scratch("signal.parquet");
        write_parquet(&path, &columns, rows, group, &kv);
        let spec = spec(sampling, &[("model", "mm-1"), ("sampling", "point")]);
        read_and_resample(&path, &asked, &spec)?;
    }

    /// A valid Parquet signal with damaged bytes: anywhere, or only inside the pages.
    #[test]
    fn damaged_parquet_files_are_refused_by_name(
        edits in prop::collection::vec(edit(Just(String::new())), 0..=3),
        page_flips in prop::collection::vec((any::<prop::sample::Index>(), 1..=255u8), 0..=3),
        tail_flip in prop::option::of((0..64usize, 1..=255u8)),
    ) {
        let mut bytes = valid_parquet().to_vec();
        flip_pages(&mut bytes, &page_flips);
        let mut bytes = damaged(&bytes, &edits);
        // The footer (metadata and its length) lies in the last bytes: damage it more often.
        if let Some((back, mask)) = tail_flip
            && back < bytes.len()
        {
            let at = bytes.len() - 1 - back;
            bytes[at] ^= mask;
        }
        let path = scratch("damaged.parquet");
        std::fs::write(&path, &bytes).unwrap();
        read_and_resample(&path, &[Channel::I, Channel::IA], &spec(Sampling::Point, &[("model", "mm-1")]))?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// Fine traces with arbitrary (possibly unordered, short or sparse) times, resampled for specs
    /// of any length and period: the answer lies within the trace's range (point and window
    /// sampling interpolate or average; RMS lies within [0, max |i|]), or the refusal names `t`.
    #[test]
    fn fine_traces_resample_within_their_range_or_name_t(
        steps in prop_oneof![
            // Dense traces, traces sparser than the period, and irregular ones (repeated or
            // decreasing times, long gaps).
            prop::collection::vec(1e-4..2.5e-3f64, 1..300),
            prop::collection::vec(2e-3..3e-2f64, 1..60),
            prop::collection::vec(
                prop_oneof![8 => 1e-5..5e-3f64, 1 => Just(0.0), 1 => -1e-3..0.0f64, 1 => 0.01..0.2f64],
                1..300,
            ),
        ],
        t0 in prop_oneof![Just(0.0), 0.0..0.01f64, -0.01..0.0f64],
        seed in any::<u64>(),
        samples in prop_oneof![Just(100usize), 1..20usize],
        period in prop::sample::select(vec![5e-3, 1e-3, 2e-3, 0.1]),
        sampling in sampling(),
    ) {
        let mut t = Vec::with_capacity(steps.len());
        let mut at = t0;
        for s in &steps {
            at += s;
            t.push(at);
        }
        let i = column_values(seed, 30.0, t.len());
        let body: String = t.iter().zip(&i).map(|(t, i)| format!("{t},{i}\n")).collect();
        let path = scratch("fine.csv");
        std::fs::write(&path, format!("t,current\n{body}")).unwrap();
        let spec = SignalSpec { samples, period, sampling, identity: BTreeMap::new() };
        let Some(x) = read_and_resample(&path, &[Channel::I], &spec)? else {
            let message = read_signal(&path, &[Channel::I])
                .and_then(|raw| raw.resample(&spec, &path))
                .unwrap_err()
                .to_string();
            prop_assert!(message.contains("`t`"), "{message}");
            return Ok(());
        };
        let (lo, hi) = i.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        let tol = 1e-9 * (1.0 + lo.abs().max(hi.abs()));
        let (lo, hi) = match sampling {
            Sampling::WindowRms => (0.0, lo.abs().max(hi.abs())),
            _ => (lo, hi),
        };
        for v in &x {
            prop_assert!(*v >= lo - tol && *v <= hi + tol, "{v} outside [{lo}, {hi}]");
        }
    }
}
