//! Shared pieces of the property tests (`properties_*.rs`): edits that damage a valid file the
//! way truncated downloads, bad copies and hand edits do, and the awkward values a user can type.

#![allow(dead_code)] // each test binary uses its own part of this module

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngSeed};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A proptest configuration with exactly `cases` cases, shrinking bounded so that a failure is
/// reported within seconds, and no regression files written into the source tree. The cases are
/// the same on every run (a fixed seed), so that CI is repeatable; set `PROPTEST_RNG_SEED` to
/// draw others.
pub fn config(cases: u32) -> Config {
    let defaults = Config::default();
    let rng_seed = match std::env::var_os("PROPTEST_RNG_SEED") {
        Some(_) => defaults.rng_seed,
        None => RngSeed::Fixed(0x5EED_0EA0),
    };
    Config {
        cases,
        max_shrink_iters: 2_000,
        failure_persistence: None,
        rng_seed,
        ..defaults
    }
}

/// A fresh file path under one temporary folder per test binary (each proptest function gets its
/// own name, so that tests running in parallel never share a file).
pub fn scratch(name: &str) -> PathBuf {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = DIR.get_or_init(|| tempfile::tempdir().expect("a temporary folder"));
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    dir.path().join(format!("{n}-{name}"))
}

/// One damaging edit of a text or binary file.
#[derive(Debug, Clone)]
pub enum Edit {
    /// Remove a line.
    DeleteLine(Index),
    /// Repeat a line right after itself.
    DuplicateLine(Index),
    /// Exchange two lines.
    SwapLines(Index, Index),
    /// Put a line of text before a line.
    InsertLine(Index, String),
    /// Cut the file at a byte.
    Truncate(Index),
    /// XOR one byte with a non-zero mask.
    FlipByte(Index, u8),
    /// Insert bytes at a position.
    InsertBytes(Index, Vec<u8>),
    /// Overwrite bytes from a position.
    Overwrite(Index, Vec<u8>),
}

/// Any [`Edit`]; inserted lines are drawn from `line`.
pub fn edit(line: impl Strategy<Value = String> + 'static) -> impl Strategy<Value = Edit> {
    prop_oneof![
        3 => any::<Index>().prop_map(Edit::DeleteLine),
        2 => any::<Index>().prop_map(Edit::DuplicateLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Edit::SwapLines(a, b)),
        2 => (any::<Index>(), line).prop_map(|(a, l)| Edit::InsertLine(a, l)),
        2 => any::<Index>().prop_map(Edit::Truncate),
        3 => (any::<Index>(), 1..=255u8).prop_map(|(a, m)| Edit::FlipByte(a, m)),
        1 => (any::<Index>(), prop::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(a, b)| Edit::InsertBytes(a, b)),
        1 => (any::<Index>(), prop::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(a, b)| Edit::Overwrite(a, b)),
    ]
}

/// Applies `edit` to `bytes`.
pub fn apply(bytes: &mut Vec<u8>, edit: &Edit) {
    let lines = |bytes: &[u8]| -> Vec<Vec<u8>> {
        bytes
            .split_inclusive(|&b| b == b'\n')
            .map(<[u8]>::to_vec)
            .collect()
    };
    match edit {
        Edit::DeleteLine(i) | Edit::DuplicateLine(i) => {
            let mut l = lines(bytes);
            if l.is_empty() {
                return;
            }
            let at = i.index(l.len());
            if matches!(edit, Edit::DeleteLine(_)) {
                l.remove(at);
            } else {
                let mut copy = l[at].clone();
                if copy.last() != Some(&b'\n') {
                    copy.push(b'\n');
                }
                l.insert(at, copy);
            }
            *bytes = l.concat();
        }
        Edit::SwapLines(a, b) => {
            let mut l = lines(bytes);
            if l.is_empty() {
                return;
            }
            let last = l.len() - 1;
            if l[last].last() != Some(&b'\n') {
                l[last].push(b'\n');
            }
            let (a, b) = (a.index(l.len()), b.index(l.len()));
            l.swap(a, b);
            *bytes = l.concat();
        }
        Edit::InsertLine(i, text) => {
            let mut l = lines(bytes);
            let at = i.index(l.len() + 1);
            l.insert(at, format!("{text}\n").into_bytes());
            *bytes = l.concat();
        }
        Edit::Truncate(i) => {
            let at = i.index(bytes.len() + 1);
            bytes.truncate(at);
        }
        Edit::FlipByte(i, mask) => {
            if !bytes.is_empty() {
                let at = i.index(bytes.len());
                bytes[at] ^= mask;
            }
        }
        Edit::InsertBytes(i, new) => {
            let at = i.index(bytes.len() + 1);
            bytes.splice(at..at, new.iter().copied());
        }
        Edit::Overwrite(i, new) => {
            let at = i.index(bytes.len() + 1);
            let end = (at + new.len()).min(bytes.len());
            bytes.splice(at..end, new.iter().copied());
        }
    }
}

/// Numbers a user may type where a number belongs: out-of-range integers, overflowing and
/// subnormal floats, negative zero, signs, exponents.
pub fn awkward_number() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "0",
            "-0",
            "1",
            "-1",
            "0.0",
            "-0.0",
            "0.5",
            "1.5",
            "2",
            "3",
            "100",
            "1e308",
            "-1e308",
            "1e309",
            "1e-320",
            "5e-324",
            "4294967296",
            "4294967297",
            "9223372036854775807",
            "9223372036854775808",
            "18446744073709551615",
            "18446744073709551616",
            "-9223372036854775809",
            "1099511627777",
        ])
        .prop_map(String::from),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<u32>().prop_map(|v| v.to_string()),
        any::<f64>()
            .prop_filter("finite", |v| v.is_finite())
            .prop_map(|v| format!("{v:e}")),
        (0.0..1.0f64).prop_map(|v| v.to_string()),
    ]
}

/// A TOML value of any type, awkward ones included (NaN, infinities, huge integers, empty and
/// nested arrays, inline tables, dates).
pub fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => awkward_number(),
        2 => prop::sample::select(vec![
            "nan", "+nan", "-nan", "inf", "+inf", "-inf", "true", "false", "\"\"", "[]", "{}",
            "[[]]", "[1, \"a\"]", "[0.1, nan]", "[inf]", "[-1]", "{ a = 1 }",
            "1979-05-27T07:32:00Z", "0x7f", "0o17", "0b101", "1_000", "\"all\"", "\"k1\"",
            "[\"k1\", \"k1\"]", "[\"k9\"]", "[\"k1\", \"k2\", \"k3\", \"k4\", \"k5\", \"k6\", \"k7\", \"k8\"]",
            "\"lm\"", "\"adam\"", "\"lbfgs\"", "\"point\"", "\"window\"", "\"window_rms\"",
            "\"step\"", "\"sine\"", "\"custom\"", "\"simple\"", "\"complete\"", "\"structured\"",
            "\"structured_mixed\"", "\"adaptive\"", "\"pcg\"", "\"cholesky\"", "\"owen\"",
            "\"grid\"", "\"lhs\"", "\"sobol\"", "\"random\"",
        ])
        .prop_map(String::from),
        1 => "\"[ -~]{0,12}\"".prop_map(|s| s.replace('\\', "/")),
        1 => prop::collection::vec(awkward_number(), 0..5)
            .prop_map(|v| format!("[{}]", v.join(", "))),
    ]
}

/// The line `line` with its value (after the first `=`) replaced by `value`; lines without a
/// `=` are returned as they are.
pub fn replace_value(line: &str, value: &str) -> String {
    match line.split_once('=') {
        Some((key, _)) => format!("{key}= {value}"),
        None => line.to_string(),
    }
}

/// Applies the edits to `text` (bytes may become invalid UTF-8).
pub fn damaged(text: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut bytes = text.to_vec();
    for e in edits {
        apply(&mut bytes, e);
    }
    bytes
}

/// Whether `message` quotes a name in backticks (`` `field` ``), the way every refusal of this
/// project names a column, field or key.
pub fn quotes_a_name(message: &str) -> bool {
    let parts: Vec<&str> = message.split('`').collect();
    (1..parts.len().saturating_sub(1))
        .step_by(2)
        .any(|i| !parts[i].trim().is_empty())
}

/// `path` as refusals print it.
pub fn shown(path: &Path) -> String {
    path.display().to_string()
}

/// One edit of a JSON document, at the node reached by following `walk` from the root (each
/// index picks a child of an object or array; the walk stops early at a leaf).
#[derive(Debug, Clone)]
pub struct JsonEdit {
    /// Children to follow from the root.
    pub walk: Vec<Index>,
    /// What to do there.
    pub op: JsonOp,
}

/// What a [`JsonEdit`] does to its node.
#[derive(Debug, Clone)]
pub enum JsonOp {
    /// Replace the node by another value of any type.
    Replace(serde_json::Value),
    /// Remove the node from its object or array.
    Remove,
    /// A small change of the same type: a number nudged, negated, scaled, made fractional; a
    /// string shortened or extended; an array emptied or grown.
    Tweak(u8),
    /// Add a key to an object node (or the object above a leaf).
    AddKey(String, serde_json::Value),
}

/// JSON values a damaged or hand-edited file may hold where another belongs.
pub fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::{Value, json};
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(|v| json!(v)),
        any::<u64>().prop_map(|v| json!(v)),
        any::<f64>()
            .prop_filter("finite", |v| v.is_finite())
            .prop_map(|v| json!(v)),
        prop::sample::select(vec![
            json!(0),
            json!(-1),
            json!(1),
            json!(2),
            json!(0.5),
            json!(-0.0),
            json!(1e308),
            json!(-1e308),
            json!(5e-324),
            json!(4294967296u64),
            json!(18446744073709551615u64),
            json!(""),
            json!("k1"),
            json!("k9"),
            json!("i"),
            json!("F32"),
            json!("F64"),
            json!("tanh"),
            json!("mm-0"),
            json!("../model.safetensors"),
            json!([]),
            json!({}),
        ]),
        "[ -~]{0,10}".prop_map(Value::String),
    ];
    leaf.prop_recursive(2, 8, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::btree_map("[a-z_]{1,8}", inner, 0..3)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Any [`JsonEdit`] reaching up to `depth` levels down.
pub fn json_edit(depth: usize) -> impl Strategy<Value = JsonEdit> {
    let op = prop_oneof![
        3 => json_value().prop_map(JsonOp::Replace),
        2 => Just(JsonOp::Remove),
        4 => any::<u8>().prop_map(JsonOp::Tweak),
        1 => ("[a-z_]{1,10}", json_value()).prop_map(|(k, v)| JsonOp::AddKey(k, v)),
    ];
    (prop::collection::vec(any::<Index>(), 0..=depth), op)
        .prop_map(|(walk, op)| JsonEdit { walk, op })
}

fn tweak(value: &mut serde_json::Value, how: u8) {
    use serde_json::{Value, json};
    match value {
        Value::Number(n) => {
            let x = n.as_f64().unwrap_or(0.0);
            let i = n.as_i64().unwrap_or(0);
            *value = match how % 9 {
                0 => json!(i.wrapping_add(1)),
                1 => json!(i.wrapping_sub(1)),
                2 => json!(-x),
                3 => json!(x * 2.0),
                4 => json!(x * 1e300),
                5 => json!(x + 0.5),
                6 => json!(0),
                7 => json!(x * (1.0 + 1e-9)),
                _ => json!(x.to_string()),
            };
        }
        Value::String(s) => match how % 4 {
            0 => s.clear(),
            1 => s.push('x'),
            2 => {
                s.pop();
            }
            _ => *s = s.to_uppercase(),
        },
        Value::Array(a) => match how % 3 {
            0 => a.clear(),
            1 => {
                if let Some(last) = a.last().cloned() {
                    a.push(last);
                }
            }
            _ => {
                a.pop();
            }
        },
        Value::Bool(b) => *b = !*b,
        Value::Null => *value = json!(0),
        Value::Object(o) => {
            if how.is_multiple_of(2) {
                o.clear();
            } else if let Some(k) = o.keys().next().cloned() {
                let v = o.remove(&k).unwrap();
                o.insert(format!("{k}_"), v);
            }
        }
    }
}

/// Applies `edit` to `root`; returns the keys and indices of the edited node, from the root.
pub fn apply_json(root: &mut serde_json::Value, edit: &JsonEdit) -> Vec<String> {
    use serde_json::Value;
    let mut path: Vec<String> = Vec::new();
    let mut node = &mut *root;
    for step in &edit.walk {
        let key = match node {
            Value::Object(o) if !o.is_empty() => o.keys().nth(step.index(o.len())).unwrap().clone(),
            Value::Array(a) if !a.is_empty() => step.index(a.len()).to_string(),
            _ => break,
        };
        path.push(key);
        node = match node {
            Value::Object(o) => o.get_mut(path.last().unwrap()).unwrap(),
            Value::Array(a) => &mut a[path.last().unwrap().parse::<usize>().unwrap()],
            _ => unreachable!(),
        };
    }
    match &edit.op {
        JsonOp::Replace(v) => *node = v.clone(),
        JsonOp::Tweak(how) => tweak(node, *how),
        JsonOp::AddKey(k, v) => {
            if let Value::Object(o) = node {
                o.insert(k.clone(), v.clone());
            }
        }
        JsonOp::Remove => {
            if let Some(last) = path.last().cloned() {
                let parent = path[..path.len() - 1]
                    .iter()
                    .fold(&mut *root, |n, k| match n {
                        Value::Object(o) => o.get_mut(k).unwrap(),
                        Value::Array(a) => &mut a[k.parse::<usize>().unwrap()],
                        _ => unreachable!(),
                    });
                match parent {
                    Value::Object(o) => {
                        o.remove(&last);
                    }
                    Value::Array(a) => {
                        a.remove(last.parse::<usize>().unwrap());
                    }
                    _ => {}
                }
            }
        }
    }
    path
}

/// XORs bytes of a Parquet file's pages (between the leading magic and the footer), where the
/// column decoders rather than the footer parser meet them. `flips` are (position, mask) pairs.
pub fn flip_pages(bytes: &mut [u8], flips: &[(Index, u8)]) {
    let n = bytes.len();
    if n < 12 {
        return;
    }
    let footer = u32::from_le_bytes(bytes[n - 8..n - 4].try_into().unwrap()) as usize;
    let end = n.saturating_sub(8 + footer);
    if end <= 4 {
        return;
    }
    for (at, mask) in flips {
        bytes[4 + at.index(end - 4)] ^= mask;
    }
}
