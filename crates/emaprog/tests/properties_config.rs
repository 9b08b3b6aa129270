//! Property tests of the configuration files a user writes: design TOML (`--design`) and the
//! study configuration of `emaprog reproduce --config`. Generated, damaged and arbitrary texts
//! never make the parsers panic; an accepted design samples points inside its box; and every
//! refusal names the file and the field (or the line) that is wrong.
//!
//! Cases: design files 4,000 generated + 4,000 damaged + 2,000 arbitrary = 10,000; study
//! configurations 3,000 damaged + 3,000 single values + 2,000 over a generated custom design +
//! 2,000 arbitrary = 10,000.

mod prop_support;

use emaprog::doe::{DesignError, DesignFile};
use emaprog::reproduce::{
    COMPLETE_CONFIG, DEFAULT_CONFIG, ReproduceConfig, ReproduceError, SIGNALS_COMPLETE_CONFIG,
    SIGNALS_CONFIG,
};
use prop_support::{
    awkward_number, config, damaged, edit, quotes_a_name, replace_value, toml_value,
};
use proptest::prelude::*;
use proptest::sample::Index;

const ORIGIN: &str = "study-under-test.toml";

/// Every key of the design-file schema.
const DESIGN_KEYS: [&str; 12] = [
    "name", "faults", "lo", "hi", "seed", "command", "sampling", "parts", "kind", "count",
    "levels", "scramble",
];

/// A design file close to the one the documentation shows.
const GOOD_DESIGN: &str = r#"name = "k1-k2-k6"
faults = ["k1", "k2", "k6"]
lo = 0.25
hi = [0.75, 0.6, 0.75]
seed = 7
command = "sine"
sampling = "window"

[[parts]]
kind = "grid"
levels = [2, 3, 1]

[[parts]]
kind = "lhs"
count = 30

[[parts]]
kind = "sobol"
count = 16
scramble = "owen"

[[parts]]
kind = "random"
count = 5
"#;

/// The checks of a design refusal: it names the file (parse errors, with the line) or a field
/// of the schema, with the value and what is allowed.
fn check_design_refusal(e: &DesignError) -> Result<(), TestCaseError> {
    let message = e.to_string();
    match e {
        DesignError::Parse { path, message: why } => {
            prop_assert_eq!(path, ORIGIN);
            prop_assert!(message.contains(ORIGIN), "{}", message);
            prop_assert!(
                why.contains("line ") || quotes_a_name(why),
                "a parse refusal names neither a line nor a field: {message}"
            );
        }
        DesignError::Field {
            field,
            value,
            allowed,
        } => {
            let root = field.split(['[', '.']).next().unwrap_or_default();
            prop_assert!(DESIGN_KEYS.contains(&root), "unknown field in: {message}");
            prop_assert!(!value.is_empty() && !allowed.is_empty(), "{message}");
            prop_assert!(message.contains(&format!("`{field}`")), "{message}");
        }
        other => prop_assert!(false, "unexpected refusal of a design text: {other}"),
    }
    Ok(())
}

/// Parses `text` as a design file; an accepted design must sample its first and last points
/// inside its box and refuse the point past its end; a refusal must pass
/// [`check_design_refusal`].
fn check_design_text(text: &str) -> Result<(), TestCaseError> {
    let design = match DesignFile::from_toml(text, ORIGIN).and_then(|f| f.design()) {
        Ok(design) => design,
        Err(e) => return check_design_refusal(&e),
    };
    prop_assert!(!design.is_empty());
    prop_assert_eq!(design.lo().len(), design.faults().len());
    let sampler = design.sampler(3);
    let last = design.len() - 1;
    for index in [0, last / 2, last] {
        let point = sampler
            .point(index)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        for (d, &f) in design.faults().iter().enumerate() {
            let k = point.k.values()[f];
            prop_assert!(
                design.lo()[d] <= k && k <= design.hi()[d],
                "point {index}: k{} = {k} outside [{}, {}]",
                f + 1,
                design.lo()[d],
                design.hi()[d]
            );
        }
    }
    let past = sampler
        .point(design.len())
        .expect_err("a point past the end");
    prop_assert!(past.to_string().contains(&design.len().to_string()));
    // The JSON written into database metadata reads back as the same design.
    let back = emaprog::doe::Design::from_json(&design.to_json())
        .map_err(|e| TestCaseError::fail(format!("round trip: {e}")))?;
    prop_assert_eq!(back, design);
    Ok(())
}

fn quoted(words: Vec<&'static str>) -> impl Strategy<Value = String> {
    prop::sample::select(words).prop_map(|w| format!("{w:?}"))
}

/// A count: mostly small and valid, sometimes anything a user may type.
fn count() -> impl Strategy<Value = String> {
    prop_oneof![
        20 => (1..40u64).prop_map(|v| v.to_string()),
        1 => awkward_number(),
        1 => toml_value(),
    ]
}

/// A bound in `range` mostly (in [0, 1]), sometimes anything.
fn bound(range: std::ops::RangeInclusive<f64>) -> impl Strategy<Value = String> {
    prop_oneof![
        20 => range.prop_map(|v| format!("{v:?}")),
        2 => (0.0..=1.0f64).prop_map(|v| format!("{v:?}")),
        1 => awkward_number(),
        1 => toml_value(),
    ]
}

/// `key = value` per fault: a scalar or an array of some length.
fn per_fault(one: BoxedStrategy<String>) -> impl Strategy<Value = String> {
    prop_oneof![
        3 => one.clone(),
        1 => prop::collection::vec(one, 0..5).prop_map(|v| format!("[{}]", v.join(", "))),
    ]
}

/// Mostly one of `valid` (quoted), now and then one of `invalid` or any TOML value.
fn word(valid: Vec<&'static str>, invalid: Vec<&'static str>) -> impl Strategy<Value = String> {
    prop_oneof![
        30 => quoted(valid),
        1 => quoted(invalid),
        1 => toml_value(),
    ]
}

prop_compose! {
    /// A `[[parts]]` table with the fields its kind needs, now and then one missing or one
    /// that belongs to another kind.
    fn part()(
        kind in prop_oneof![30 => 0..4usize, 1 => Just(4usize)],
        bad_kind in prop_oneof![quoted(vec!["cube", "Grid", ""]), toml_value()],
        count in count(),
        levels in per_fault(prop_oneof![
            20 => (1..6u32).prop_map(|v| v.to_string()),
            1 => Just("0".to_string()),
            1 => awkward_number(),
        ].boxed()),
        scramble in prop::option::of(word(vec!["none", "shift", "owen"], vec!["full"])),
        omit in prop::bool::weighted(0.05),
        stray in prop::option::weighted(0.05, 0..3usize),
        unknown in prop::bool::weighted(0.02),
    ) -> String {
        let kind_name = ["\"grid\"", "\"lhs\"", "\"sobol\"", "\"random\""]
            .get(kind)
            .map_or(bad_kind, |k| k.to_string());
        let mut fields: Vec<(&str, String)> = Vec::new();
        match kind {
            0 => fields.push(("levels", levels.clone())),
            2 => {
                fields.push(("count", count.clone()));
                if let Some(s) = &scramble {
                    fields.push(("scramble", s.clone()));
                }
            }
            _ => fields.push(("count", count.clone())),
        }
        if omit {
            fields.remove(0);
        }
        if let Some(which) = stray {
            let extra = [("count", count), ("levels", levels), ("scramble", "\"owen\"".to_string())];
            let (key, value) = extra[which].clone();
            if !fields.iter().any(|(k, _)| *k == key) {
                fields.push((key, value));
            }
        }
        if unknown {
            fields.push(("cunt", "4".into()));
        }
        let mut text = format!("[[parts]]\nkind = {kind_name}\n");
        for (key, value) in fields {
            text += &format!("{key} = {value}\n");
        }
        text
    }
}

prop_compose! {
    /// A design file with every field present or not, mostly valid values, sometimes not.
    fn design_text()(
        name in prop::option::weighted(0.5, word(
            vec!["custom", "k1-k2_k6.v2", "a"],
            vec!["", "a b", "é", "x/y", "........................................................................"],
        )),
        faults in prop_oneof![
            30 => prop::sample::subsequence(vec!["k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8"], 1..=5)
                .prop_shuffle()
                .prop_map(|v| format!("{v:?}")),
            2 => prop::collection::vec(
                prop_oneof![
                    4 => quoted(vec!["k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8"]),
                    1 => quoted(vec!["k9", "k0", "K1", "", " k1", "k1\u{0}"]),
                ],
                0..6,
            ).prop_map(|v| format!("[{}]", v.join(", "))),
            1 => toml_value(),
        ],
        lo in prop::option::weighted(0.5, per_fault(bound(0.0..=0.5).boxed())),
        hi in prop::option::weighted(0.5, per_fault(bound(0.5..=1.0).boxed())),
        seed in prop::option::weighted(0.3, prop_oneof![10 => any::<u64>().prop_map(|v| v.to_string()), 1 => awkward_number()]),
        command in prop::option::weighted(0.3, word(vec!["step", "sine"], vec!["ramp"])),
        sampling in prop::option::weighted(0.3, word(vec!["point", "window", "window_rms"], vec!["mean"])),
        parts in prop::collection::vec(part(), 1..4),
        no_parts in prop::bool::weighted(0.03),
        unknown in prop::option::weighted(0.02, Just("levl = 3")),
    ) -> String {
        let mut text = String::new();
        for (key, value) in [
            ("name", name),
            ("faults", Some(faults)),
            ("lo", lo),
            ("hi", hi),
            ("seed", seed),
            ("command", command),
            ("sampling", sampling),
        ] {
            if let Some(v) = value {
                text += &format!("{key} = {v}\n");
            }
        }
        if let Some(u) = unknown {
            text += u;
            text.push('\n');
        }
        if !no_parts {
            for p in parts {
                text += &p;
            }
        }
        text
    }
}

/// An edit of a TOML text: a value replaced by any TOML value, or a damaging edit.
#[derive(Debug, Clone)]
enum TomlEdit {
    Value(Index, String),
    Other(prop_support::Edit),
}

fn toml_edit() -> impl Strategy<Value = TomlEdit> {
    prop_oneof![
        3 => (any::<Index>(), toml_value()).prop_map(|(i, v)| TomlEdit::Value(i, v)),
        2 => edit(prop_oneof![
            Just("typo = 1".to_string()),
            Just("[extra]".to_string()),
            Just("[[parts]]".to_string()),
            Just("seed = 1".to_string()),
            "[a-z_]{1,12} = [-0-9.e]{1,6}",
        ])
        .prop_map(TomlEdit::Other),
    ]
}

/// `text` with `edits` applied (the result may not be UTF-8: then it is read lossily, as a
/// user's editor would show it).
fn edited(text: &str, edits: &[TomlEdit]) -> String {
    let mut text = text.to_string();
    for e in edits {
        match e {
            TomlEdit::Value(i, v) => {
                let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
                let keyed: Vec<usize> = (0..lines.len())
                    .filter(|&l| lines[l].contains('='))
                    .collect();
                if keyed.is_empty() {
                    continue;
                }
                let l = *i.get(&keyed);
                lines[l] = replace_value(&lines[l], v);
                text = lines.join("\n") + "\n";
            }
            TomlEdit::Other(e) => {
                text = String::from_utf8_lossy(&damaged(text.as_bytes(), std::slice::from_ref(e)))
                    .into_owned();
            }
        }
    }
    text
}

proptest! {
    #![proptest_config(config(4_000))]

    /// Design files assembled from any mix of valid and invalid fields.
    #[test]
    fn generated_design_files_sample_their_box_or_name_the_field(text in design_text()) {
        check_design_text(&text)?;
    }

    /// The documented design with up to three edits.
    #[test]
    fn damaged_design_files_sample_their_box_or_name_the_field(
        edits in prop::collection::vec(toml_edit(), 1..=3),
    ) {
        check_design_text(&edited(GOOD_DESIGN, &edits))?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// Arbitrary text.
    #[test]
    fn arbitrary_text_is_refused_as_a_design_by_line(
        text in prop_oneof!["\\PC{0,200}", "([a-z\\[\\]]{1,8} = [-0-9a-z\"\\[\\],. ]{0,12}\n){0,8}"],
    ) {
        check_design_text(&text)?;
    }
}

/// Every key of the study-configuration schema (the design's included).
const STUDY_KEYS: [&str; 38] = [
    "case",
    "design",
    "seed",
    "sampling",
    "training",
    "method",
    "hidden",
    "val_fraction",
    "max_fail",
    "max_epochs",
    "weight_decay",
    "jtj",
    "curvature_samples",
    "solve",
    "window",
    "window_noise",
    "noise_copies",
    "noise_every_epoch",
    "topup",
    "sobol",
    "signals",
    "name",
    "channels",
    "dt_sample",
    "input_pca",
    "error_scales",
    "evaluation",
    "tests",
    "heldout",
    "noise_percent",
    "latency_repeats",
    "bound_points",
    "parts",
    "prognosis",
    "network",
    "scenarios",
    "cycles",
    "laws",
];

/// Parses `text` as a study configuration; an accepted one has networks that can be planned
/// (and a design, or a design refusal that names its field); a refusal names the file and a key
/// or a line.
fn check_study_text(text: &str) -> Result<(), TestCaseError> {
    let config = match ReproduceConfig::from_toml(text, ORIGIN) {
        Ok(config) => config,
        Err(ReproduceError::Config { origin, message }) => {
            prop_assert_eq!(origin, ORIGIN);
            prop_assert!(
                message.contains("line ")
                    || quotes_a_name(&message)
                    || STUDY_KEYS
                        .iter()
                        .chain(&DESIGN_KEYS)
                        .any(|k| message.contains(k)),
                "a configuration refusal names no key and no line: {message}"
            );
            return Ok(());
        }
        Err(other) => {
            prop_assert!(false, "unexpected refusal of a configuration text: {other}");
            unreachable!()
        }
    };
    let plans = config.networks();
    prop_assert!(!plans.is_empty(), "an accepted study trains no network");
    for plan in &plans {
        prop_assert!(plan.hidden >= 1 && plan.max_epochs >= 1, "{plan:?}");
        prop_assert!(
            plan.weight_decay.is_finite() && plan.weight_decay >= 0.0,
            "{plan:?}"
        );
    }
    prop_assert!(config.evaluation.tests >= 1);
    prop_assert!(
        config
            .evaluation
            .noise_percent
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
    );
    if let Some(file) = &config.design {
        // The [design] table is checked when the study starts: the refusal names its field.
        match file.design() {
            Ok(design) => prop_assert!(!design.is_empty()),
            Err(e) => check_design_refusal(&e)?,
        }
    }
    Ok(())
}

/// The embedded simple study as a custom study over `design` (a `[design]` table).
fn custom_study(design: &str) -> String {
    let mut text = DEFAULT_CONFIG.replace("case = \"simple\"", "case = \"custom\"");
    text += "\n[design]\n";
    // The design's array of tables becomes `[[design.parts]]`.
    text += &design.replace("[[parts]]", "[[design.parts]]");
    text
}

proptest! {
    #![proptest_config(config(3_000))]

    /// The embedded simple and complete studies and the shipped signal studies with up to three
    /// edits.
    #[test]
    fn damaged_studies_plan_their_networks_or_name_the_key(
        base in prop::sample::select(vec![
            DEFAULT_CONFIG,
            COMPLETE_CONFIG,
            SIGNALS_CONFIG,
            SIGNALS_COMPLETE_CONFIG,
        ]),
        edits in prop::collection::vec(toml_edit(), 1..=3),
    ) {
        check_study_text(&edited(base, &edits))?;
    }

    /// One value of the embedded study replaced by each awkward value in turn.
    #[test]
    fn every_value_of_the_study_is_checked(
        line in any::<Index>(),
        value in prop_oneof![3 => awkward_number(), 1 => toml_value()],
    ) {
        check_study_text(&edited(DEFAULT_CONFIG, &[TomlEdit::Value(line, value)]))?;
    }
}

proptest! {
    #![proptest_config(config(2_000))]

    /// Custom studies over generated designs.
    #[test]
    fn custom_studies_over_generated_designs(design in design_text()) {
        check_study_text(&custom_study(&design))?;
    }

    /// Arbitrary text.
    #[test]
    fn arbitrary_text_is_refused_as_a_study_by_line(
        text in prop_oneof!["\\PC{0,200}", "(\\[[a-z]{1,10}\\]\n)?([a-z_]{1,14} = [-0-9a-z\"\\[\\],. ]{0,12}\n){0,8}"],
    ) {
        check_study_text(&text)?;
    }
}
