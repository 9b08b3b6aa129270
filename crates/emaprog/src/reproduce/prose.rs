//! The report's words: the trainer in prose, the paper's tables, and the sections of
//! `report.md` that frame each network's evaluation.

use super::{BOUND_NOISE_PERCENT, Case, DatabasePlan, NetworkRecord, StudyResults};
use crate::document::Document;
use crate::evaluate::PerK;
use crate::identifiability::Identifiability;
use crate::network::NoiseAugmentation;
use crate::report::num;
use ema_nn::{JtjForm, LmSolve, Method, TrainConfig};
use ema_sim::{Channel, MODEL_VERSION, Params};

/// The whole report: the summary, then `sections` (each network's evaluation), then the
/// provenance with the exact configuration.
pub(super) fn report(results: &StudyResults, sections: Document, config_text: &str) -> Document {
    let mut doc = Document::default();
    summary_section(&mut doc, results);
    doc.blocks.extend(sections.blocks);
    provenance_section(&mut doc, results, config_text);
    doc
}

/// How a network is trained, in the report's words, with the noisy copies it also trains on.
pub fn trainer_words(config: &TrainConfig, noise: Option<&NoiseAugmentation>) -> String {
    let mut words = vec![optimiser_words(config)];
    if let Some(noise) = noise {
        words.push(noise_words(noise));
    }
    words.join(", ")
}

/// The noisy copies, in the report's words.
fn noise_words(noise: &NoiseAugmentation) -> String {
    let times = |n: usize| match n {
        1 => "once".to_string(),
        n => format!("{n} times"),
    };
    // Each level once with its copies in all: a level may be listed more than once, and 0 %
    // stands for exact copies of the clean signals.
    let mut counted: Vec<(f64, usize)> = Vec::new();
    for &p in &noise.percents {
        match counted.iter_mut().find(|(level, _)| *level == p) {
            Some((_, n)) => *n += noise.copies,
            None => counted.push((p, noise.copies)),
        }
    }
    let plain = counted.iter().all(|&(p, n)| p > 0.0 && n == noise.copies);
    let copies = if plain {
        let levels: Vec<String> = counted.iter().map(|(p, _)| format!("{p} %")).collect();
        format!(
            "{} with noise at {}",
            times(noise.copies),
            levels.join(" and ")
        )
    } else {
        let parts: Vec<String> = counted
            .iter()
            .map(|&(p, n)| match p == 0.0 {
                true => format!("{} clean", times(n)),
                false => format!("{} with noise at {p} %", times(n)),
            })
            .collect();
        parts.join(", ")
    };
    format!(
        "every signal also {copies} of its RMS (seed {}{}){}",
        noise.seed,
        if noise.every_epoch {
            ", drawn afresh every epoch"
        } else {
            ""
        },
        if noise.level_input {
            ", the noise level one more input (0 on the clean signals)"
        } else {
            ""
        }
    )
}

/// The optimiser and its settings.
fn optimiser_words(config: &TrainConfig) -> String {
    let Method::Lm(lm) = &config.method else {
        return config.method.name().to_string();
    };
    let mut words = vec![match lm.jtj {
        JtjForm::Structured => "LM, JᵀJ in f64".to_string(),
        JtjForm::StructuredMixed => "LM, JᵀJ from f32 products".to_string(),
        JtjForm::Adaptive => "LM, JᵀJ in f32 while mu swamps its rounding, else f64".to_string(),
        JtjForm::Textbook => "LM, textbook JᵀJ".to_string(),
    }];
    words.push(match lm.curvature_samples {
        None => "curvature from every signal (trainlm)".to_string(),
        Some(m) => format!("curvature from {m} random signals an epoch"),
    });
    if let LmSolve::Pcg { tolerance, .. } = lm.solve {
        words.push(format!(
            "one Cholesky an epoch, further damping trials by CG to {tolerance:e}"
        ));
    }
    if lm.weight_decay > 0.0 {
        words.push(format!("L2 penalty λ = {}", lm.weight_decay));
    }
    if let Some(fraction) = config.input_pca {
        words.push(format!(
            "inputs on their principal axes of at least {fraction:e} of the variance (processpca)"
        ));
    }
    if let Some(scales) = &config.error_scales {
        let scales: Vec<String> = scales.iter().map(|s| format!("{s}")).collect();
        words.push(format!(
            "each k's error in units of its scale ({})",
            scales.join(" / ")
        ));
    }
    words.join(", ")
}

/// The paper's Table 1 (simple case), max |error| per k over its 100 tests.
const PAPER_TABLE1: [(usize, [f64; 5]); 3] = [
    (40, [0.0027, 0.0332, 0.0032, 0.0044, 0.0036]),
    (60, [0.0042, 0.0226, 0.0026, 0.0037, 0.0041]),
    (80, [0.0039, 0.0116, 0.0019, 0.0037, 0.0063]),
];

/// The paper's Table 2 (complete case), max |error| per k over its 100 tests.
const PAPER_TABLE2: [(usize, [f64; 8]); 3] = [
    (
        50,
        [
            0.0082, 0.0236, 0.0084, 0.0092, 0.0103, 0.0210, 0.0146, 0.0222,
        ],
    ),
    (
        70,
        [
            0.0069, 0.0178, 0.0064, 0.0072, 0.0117, 0.0165, 0.0108, 0.0139,
        ],
    ),
    (
        90,
        [
            0.0079, 0.0195, 0.0063, 0.0074, 0.0079, 0.0174, 0.0108, 0.0089,
        ],
    ),
];

/// The paper's row for a network of this study, if it has one.
fn paper_row(case: Case, hidden: usize) -> Option<&'static [f64]> {
    fn row<const K: usize>(
        table: &'static [(usize, [f64; K])],
        hidden: usize,
    ) -> Option<&'static [f64]> {
        table
            .iter()
            .find(|(h, _)| *h == hidden)
            .map(|(_, row)| &row[..])
    }
    match case {
        Case::Simple => row(&PAPER_TABLE1, hidden),
        Case::Complete => row(&PAPER_TABLE2, hidden),
        Case::Custom => None,
    }
}

fn summary_section(doc: &mut Document, results: &StudyResults) {
    introduction(doc, results);
    doc.heading(
        2,
        "Max |error| per k over the test signals, next to the paper",
    );
    error_table(doc, results);
    signal_section(doc, results);
    bound_section(doc, results);
    doc.heading(2, "Computational cost");
    cost_table(doc, results);
    doc.heading(2, "Networks");
}

/// The title, what was trained and tested, and what the label suffixes mean.
fn introduction(doc: &mut Document, results: &StudyResults) {
    let c = &results.config;
    let case = match c.case {
        Case::Simple => "simple",
        Case::Complete => "complete",
        Case::Custom => "custom",
    };
    doc.heading(1, format!("emaprog reproduce — the {case} case"));
    let labels: Vec<String> = in_study_order(results)
        .iter()
        .map(|(label, _)| format!("N = {label}"))
        .collect();
    doc.paragraph(format!(
        "Monitoring model `{}` (parameter hash `{}`), {} sampling for the main networks, {} trained with {}; \
         {} test signals with k uniform in the design box, the same for every network. Error = estimated − true.",
        MODEL_VERSION,
        Params::default().hash(),
        c.sampling,
        labels.join(", "),
        c.training.method.label(),
        c.evaluation.tests
    ));
    let mut suffixes = Vec::new();
    if !c.window.hidden.is_empty() {
        suffixes.push(format!(
            "`-window`: trained on 5 ms window means (anti-aliased){}",
            topped_up_words(c.window.sobol)
        ));
    }
    if !c.window_noise.hidden.is_empty() {
        suffixes.push(format!(
            "`-window-noise`: trained on window means and noisy copies of them, for measured \
             signals{}",
            topped_up_words(c.window_noise.sobol)
        ));
    }
    if !c.topup.hidden.is_empty() {
        let rows = results
            .databases
            .get(&DatabasePlan::of(c.sampling).key())
            .map_or(String::new(), |db| format!(" ({} rows)", db.rows));
        suffixes.push(format!(
            "`-topup`: {} samples of the design{rows} topped up with {} Owen-scrambled Sobol points",
            c.sampling, c.topup.sobol
        ));
    }
    for entry in &c.signals {
        let (Some(name), Some(sampling)) = (&entry.name, entry.sampling) else {
            continue;
        };
        let channels = match entry.channels.is_empty() {
            true => "i".to_string(),
            false => Channel::join(&entry.channels),
        };
        let period = entry
            .dt_sample
            .map_or(String::new(), |dt| format!(", every {} ms", dt * 1e3));
        let topup = topped_up_words(entry.sobol);
        let copies = c
            .noise_of(entry)
            .map_or(String::new(), |n| format!(", {}", noise_words(&n)));
        suffixes.push(format!(
            "`-{name}`: {sampling} samples of {channels}{period}{topup}{copies}"
        ));
    }
    if !suffixes.is_empty() {
        doc.paragraph(format!("{}.", suffixes.join("; ")));
    }
}

/// ", the design topped up with N Sobol points", or nothing for the design as it is.
fn topped_up_words(sobol: u64) -> String {
    match sobol {
        0 => String::new(),
        n => format!(", the design topped up with {n} Sobol points"),
    }
}

/// Each network's max |error| per k, with the paper's row under each network of the main
/// database that the paper also trained.
fn error_table(doc: &mut Document, results: &StudyResults) {
    let c = &results.config;
    let names = k_names(results);
    let mut header = vec!["network".to_string()];
    header.extend(names.iter().cloned());
    let mut rows = Vec::new();
    for (label, net) in in_study_order(results) {
        let mut row = vec![format!("ours N = {label}")];
        row.extend(names.iter().map(|k| {
            net.evaluation
                .per_k
                .get(k)
                .map_or("–".into(), |s| num(s.max_abs))
        }));
        rows.push(row);
        if net.database == DatabasePlan::of(c.sampling).key()
            && let Some(paper) = paper_row(c.case, net.hidden)
        {
            let mut row = vec![format!("paper N = {}", net.hidden)];
            row.extend(paper.iter().map(|v| num(*v)));
            rows.push(row);
        }
    }
    doc.table(header, rows);
}

/// The time of every database, training and inference, and of the whole run.
fn cost_table(doc: &mut Document, results: &StudyResults) {
    let mut rows: Vec<Vec<String>> = results
        .databases
        .iter()
        .map(|(sampling, db)| {
            vec![
                format!("database ({sampling}, {} rows)", db.rows),
                // tests/kill_safety.rs masks this phrase as it masks a time.
                db.generation_seconds.map_or_else(
                    || "not recorded (its run was interrupted)".into(),
                    |seconds| format!("{seconds:.1} s"),
                ),
                if db.reused {
                    "reused".into()
                } else {
                    "generated".into()
                },
            ]
        })
        .collect();
    for (label, net) in in_study_order(results) {
        rows.extend(network_costs(label, net));
    }
    rows.push(vec![
        "this run, wall time".into(),
        format!("{:.1} s", results.seconds),
        String::new(),
    ]);
    doc.table(vec!["step".into(), "time".into(), "this run".into()], rows);
}

/// A network's rows of the cost table: its training, then its inference.
fn network_costs(label: &str, net: &NetworkRecord) -> [Vec<String>; 2] {
    [
        vec![
            format!(
                "training N = {label} ({}; {} epochs, best {}, stop: {:?})",
                net.trainer, net.training.epochs, net.training.best_epoch, net.training.stop_reason
            ),
            format!("{:.1} s", net.training.seconds),
            if net.reused {
                "reused".into()
            } else {
                "trained".into()
            },
        ],
        vec![
            format!("inference N = {label}, one signal, one thread"),
            format!(
                "median {:.2} µs, max {:.2} µs",
                net.evaluation.latency_us.median, net.evaluation.latency_us.max
            ),
            "measured".into(),
        ],
    ]
}

/// Each network's error next to the Cramér–Rao bound at the robustness noise levels.
fn bound_section(doc: &mut Document, results: &StudyResults) {
    let Some(first) = results.identifiability.values().next() else {
        return;
    };
    doc.heading(2, "Error against what the signal allows (Cramér–Rao bound)");
    doc.paragraph(format!(
        "At {} random fault vectors in the test box, the sensitivity of the sampled current to \
         each k (central differences, step {}), the Fisher information under white noise whose \
         std is the stated % of each signal's RMS, and the bound on the standard deviation of \
         any unbiased estimate of each k (median over the points; `run.json` holds the 90th \
         percentiles). The signal jumps where stick/slip and commutation instants cross sample \
         times, so the step is a resolution, not a limit to 0: {}. Each cell: the network's \
         error std over the test signals at that noise / the bound (ratio). Near 1×, the error \
         is the signal's limit; far above, the network's shortfall. Without noise the bound is \
         0 and the error is the network's alone.",
        first.settings.points,
        first.settings.step,
        results
            .identifiability
            .iter()
            .map(|(signal, b)| step_sensitivity(signal, b))
            .collect::<Vec<_>>()
            .join("; "),
    ));
    let folds: Vec<String> = results
        .identifiability
        .iter()
        .filter_map(|(signal, b)| fold_summary(signal, b))
        .collect();
    if !folds.is_empty() {
        doc.paragraph(format!(
            "Information is not learnability: a network interpolates between its database's \
             signals. How far the sampled current is from affine in each k between points a \
             grid spacing H = {} apart (the fold ratio ‖x(k+H) − 2x(k) + x(k−H)‖ / \
             ‖x(k+H) − x(k−H)‖, median over the same points; 0 for a signal affine in k, about \
             1.7 for one as rough as noise there): {}. The higher the fold, the less the \
             network can interpolate between neighbouring signals.",
            first.settings.fold_spacing,
            folds.join("; "),
        ));
    }
    for (label, net) in in_study_order(results) {
        if let Some(bound) = signal_bound(results, net) {
            bound_table(doc, label, net, bound);
        }
    }
}

/// The study's networks in the order it trains them (the configuration's: the paper's signal
/// first), not the labels' alphabetical one, so that every table lists them alike; a network
/// the configuration does not name (none, in a study's own results) comes last.
fn in_study_order(results: &StudyResults) -> Vec<(&str, &NetworkRecord)> {
    let planned: Vec<String> = results
        .config
        .networks()
        .into_iter()
        .map(|plan| plan.label)
        .collect();
    let position = |label: &str| planned.iter().position(|p| p == label);
    let mut nets: Vec<(&str, &NetworkRecord)> = results
        .networks
        .iter()
        .map(|(label, net)| (label.as_str(), net))
        .collect();
    // Stable: the unplanned keep their alphabetical order after the planned ones.
    nets.sort_by_key(|(label, _)| position(label).unwrap_or(usize::MAX));
    nets
}

/// The bounds of the signal a network reads (by sampling for a record that predates signals).
fn signal_bound<'a>(results: &'a StudyResults, net: &NetworkRecord) -> Option<&'a Identifiability> {
    let key = match net.signal.is_empty() {
        true => net.sampling.as_str(),
        false => net.signal.as_str(),
    };
    results.identifiability.get(key)
}

/// The signal study: for each network, the signal it reads, its input size and latency, its
/// max |error| over the test signals, its held-out RMSE and the Cramér–Rao bound of its signal,
/// per k, side by side. Only when the study has `[[signals]]` entries.
fn signal_section(doc: &mut Document, results: &StudyResults) {
    if results.config.signals.is_empty() {
        return;
    }
    doc.heading(2, "What each signal teaches");
    doc.paragraph(format!(
        "Each network's signal (sampling, channels, period), its inputs and median latency; then \
         per k its max |error| over the {} test signals, its RMSE over the {} held-out ones (both \
         noiseless) and the median Cramér–Rao bound of its signal at {BOUND_NOISE_PERCENT} % \
         noise (each channel's own RMS): how much of the signal's information the network uses.",
        results.config.evaluation.tests, results.config.evaluation.heldout
    ));
    let names = k_names(results);
    let mut header = vec![
        "network".to_string(),
        "signal".to_string(),
        "inputs".to_string(),
        "latency".to_string(),
        "measure".to_string(),
    ];
    header.extend(names.iter().cloned());
    let mut rows = Vec::new();
    let nets = in_study_order(results);
    for &(label, net) in &nets {
        let bound = signal_bound(results, net);
        let measures: [(&str, Vec<Option<f64>>); 3] = [
            (
                "max |error|, tests",
                by_k(&names, |k| net.evaluation.per_k.get(k).map(|s| s.max_abs)),
            ),
            (
                "RMSE, held out",
                by_k(&names, |k| net.evaluation.heldout.get(k).map(|s| s.rmse)),
            ),
            (
                "Cramér–Rao bound",
                by_k(&names, |k| {
                    bound.and_then(|b| b.crb_median_at(BOUND_NOISE_PERCENT, k))
                }),
            ),
        ];
        for (i, (measure, values)) in measures.into_iter().enumerate() {
            let mut row = match i {
                0 => vec![
                    format!("N = {label}"),
                    signal_words(net),
                    net.inputs.to_string(),
                    format!("{:.1} µs", net.evaluation.latency_us.median),
                ],
                _ => vec![String::new(); 4],
            };
            row.push(measure.to_string());
            row.extend(values.into_iter().map(|v| v.map_or("–".into(), num)));
            rows.push(row);
        }
    }
    doc.table(header, rows);
    if let Some(words) = signal_verdict(results, &names, &nets) {
        doc.paragraph(words);
    }
}

/// The study's conclusion: noiseless (held-out RMSE) and at its highest noise level (RMSE over
/// the test signals), which network errs least — the lowest geometric mean of its per-k errors
/// — on how many k it is the lowest, how far below the study's first network (the paper's
/// signal) it is, and what its signal costs in inputs and latency.
fn signal_verdict(
    results: &StudyResults,
    names: &[String],
    nets: &[(&str, &NetworkRecord)],
) -> Option<String> {
    let noiseless: Vec<Vec<f64>> = nets
        .iter()
        .map(|(_, net)| rmse_by_k(names, &net.evaluation.heldout))
        .collect();
    let mut words = vec![format!(
        "**Which signal to record.** Noiseless, {}",
        verdict_words(nets, &noiseless, "held-out RMSE")?
    )];
    let noisiest = nets
        .iter()
        .flat_map(|(_, net)| net.evaluation.robustness.iter().map(|l| l.percent_of_rms))
        .fold(0.0, f64::max);
    if noisiest > 0.0 {
        let noisy: Vec<Vec<f64>> = nets
            .iter()
            .map(|(_, net)| {
                net.evaluation
                    .robustness
                    .iter()
                    .find(|l| l.percent_of_rms == noisiest)
                    .map_or_else(Vec::new, |l| rmse_by_k(names, &l.per_k))
            })
            .collect();
        let measure = format!(
            "RMSE over the {} test signals",
            results.config.evaluation.tests
        );
        if let Some(noisy_words) = verdict_words(nets, &noisy, &measure) {
            words.push(format!("At {noisiest} % noise, {noisy_words}"));
        }
    }
    Some(words.join(" "))
}

/// The RMSE of each k in `names`, NaN where a k is missing (so that [`least_error`] refuses it).
fn rmse_by_k(names: &[String], per_k: &PerK) -> Vec<f64> {
    by_k(names, |k| per_k.get(k).map(|s| s.rmse))
        .into_iter()
        .map(|v| v.unwrap_or(f64::NAN))
        .collect()
}

/// One sentence of [`signal_verdict`] for one measure (`errors[i]`: network i's per k).
fn verdict_words(
    nets: &[(&str, &NetworkRecord)],
    errors: &[Vec<f64>],
    measure: &str,
) -> Option<String> {
    let least = least_error(errors)?;
    let k_count = errors[0].len();
    let (best_label, best) = &nets[least.network];
    let (first_label, first) = &nets[0];
    let comparison = match least.network {
        0 => "; it is the study's first network".to_string(),
        _ => format!(
            ", its geometric mean over k {:.1}× below N = {first_label}'s ({})",
            1.0 / least.against_first,
            cost_words(first)
        ),
    };
    Some(format!(
        "N = {best_label} ({}) has the lowest {measure} on {} of the {k_count} k{comparison}.",
        cost_words(best),
        least.lowest_on,
    ))
}

/// A network's signal and what it costs: `window i, 100 inputs, 1.6 µs a signal`.
fn cost_words(net: &NetworkRecord) -> String {
    format!(
        "{}, {} inputs, {:.1} µs a signal",
        signal_words(net),
        net.inputs,
        net.evaluation.latency_us.median
    )
}

/// Which of several networks errs least, by [`least_error`].
#[derive(Debug, PartialEq)]
struct LeastError {
    /// The index of the network with the lowest geometric mean of its per-k errors.
    network: usize,
    /// On how many k its error is the lowest of all.
    lowest_on: usize,
    /// Its geometric mean over the first network's.
    against_first: f64,
}

/// Of the networks' per-k errors (one row per network, the same k in each), the one with the
/// lowest geometric mean over k (a ratio that weighs every k alike, whatever its scale). `None`
/// with fewer than two networks or when any error is missing, zero or not finite, so that no
/// verdict rests on a network measured on fewer k.
fn least_error(errors: &[Vec<f64>]) -> Option<LeastError> {
    let k_count = errors.first()?.len();
    let measured =
        |row: &Vec<f64>| row.len() == k_count && row.iter().all(|&e| e.is_finite() && e > 0.0);
    if errors.len() < 2 || k_count == 0 || !errors.iter().all(measured) {
        return None;
    }
    let log_mean = |row: &Vec<f64>| row.iter().map(|e| e.ln()).sum::<f64>() / k_count as f64;
    let means: Vec<f64> = errors.iter().map(log_mean).collect();
    let network = (0..errors.len()).min_by(|&a, &b| means[a].total_cmp(&means[b]))?;
    let lowest_on = (0..k_count)
        .filter(|&k| errors.iter().all(|row| errors[network][k] <= row[k]))
        .count();
    Some(LeastError {
        network,
        lowest_on,
        against_first: (means[network] - means[0]).exp(),
    })
}

/// A network's signal in a few words: `window i_a,i_b,i_c`, `window i, 1 ms`.
fn signal_words(net: &NetworkRecord) -> String {
    let words = format!("{} {}", net.sampling, Channel::join(&net.channels));
    match net.dt_sample == Params::default().dt_sample {
        true => words,
        false => format!("{words}, {} ms", net.dt_sample * 1e3),
    }
}

/// `value` of each k in `names`.
fn by_k(names: &[String], value: impl Fn(&str) -> Option<f64>) -> Vec<Option<f64>> {
    names.iter().map(|k| value(k)).collect()
}

/// The names of the estimated faults (the first network's).
fn k_names(results: &StudyResults) -> Vec<String> {
    results
        .networks
        .values()
        .next()
        .map(|n| n.evaluation.k_names.clone())
        .unwrap_or_default()
}

/// One signal's fold ratio per k (`None` for an analysis recorded before it existed), named by
/// its key in `run.json`'s `identifiability` (two signals may share a sampling).
fn fold_summary(signal: &str, b: &Identifiability) -> Option<String> {
    if b.fold_median.is_empty() {
        return None;
    }
    let per_k: Vec<String> = b
        .fold_median
        .iter()
        .map(|(k, fold)| format!("{k} {fold:.2}"))
        .collect();
    Some(format!("`{signal}` {}", per_k.join(", ")))
}

/// How much the bound of one signal (named as in [`fold_summary`]) moves over the steps of its
/// step study.
fn step_sensitivity(signal: &str, b: &Identifiability) -> String {
    let (first, last) = (b.step_study.first(), b.step_study.last());
    let (ratio, k) = b.step_sensitivity().unwrap_or((f64::NAN, "–".into()));
    format!(
        "`{signal}`: between steps {} and {} the median bound of every k stays within a factor \
         {ratio:.2} (largest for {k})",
        first.map_or(f64::NAN, |s| s.step),
        last.map_or(f64::NAN, |s| s.step),
    )
}

/// One network's error std / bound per k at each non-zero noise level.
fn bound_table(doc: &mut Document, label: &str, net: &NetworkRecord, bound: &Identifiability) {
    let levels: Vec<_> = net
        .evaluation
        .robustness
        .iter()
        .filter(|l| l.percent_of_rms > 0.0)
        .collect();
    let mut header = vec![format!("N = {label}")];
    header.extend(
        levels
            .iter()
            .map(|l| format!("{} % noise", l.percent_of_rms)),
    );
    let rows = net
        .evaluation
        .k_names
        .iter()
        .map(|k| {
            let mut row = vec![k.clone()];
            row.extend(levels.iter().map(|l| {
                let std = l.per_k.get(k).map_or(f64::NAN, |s| s.std);
                let crb = bound.crb_median_at(l.percent_of_rms, k).unwrap_or(f64::NAN);
                format!("{} / {} ({:.1}×)", num(std), num(crb), std / crb)
            }));
            row
        })
        .collect();
    doc.table(header, rows);
}

fn provenance_section(doc: &mut Document, results: &StudyResults, config_text: &str) {
    doc.heading(2, "Provenance");
    let mut rows: Vec<Vec<String>> = results
        .provenance
        .iter()
        .map(|(k, v)| vec![k.clone(), v.clone()])
        .collect();
    for (sampling, db) in &results.databases {
        rows.push(vec![
            format!("database ({sampling})"),
            format!("{} (sha256 {})", db.path, db.sha256),
        ]);
    }
    doc.table(vec!["what".into(), "value".into()], rows);
    doc.paragraph("The exact configuration (also in `config.toml`):");
    doc.code(config_text);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_least_error_weighs_every_k_alike_and_counts_where_it_is_lowest() {
        // The second network is 10× lower than the first on k1 and 2× higher on k2: its
        // geometric mean is √0.2 of the first's. The third is the lowest on k2 alone.
        let errors = vec![vec![0.01, 0.001], vec![0.001, 0.002], vec![0.02, 0.0005]];
        let least = least_error(&errors).expect("every error measured");
        assert_eq!(least.network, 1);
        assert_eq!(least.lowest_on, 1);
        assert!((least.against_first - (0.2f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn no_verdict_rests_on_a_missing_or_zero_error() {
        assert_eq!(least_error(&[vec![0.01, 0.02]]), None);
        assert_eq!(least_error(&[vec![0.01, 0.02], vec![0.01, f64::NAN]]), None);
        assert_eq!(least_error(&[vec![0.01, 0.02], vec![0.0, 0.01]]), None);
        assert_eq!(least_error(&[vec![0.01, 0.02], vec![0.01]]), None);
    }

    #[test]
    fn the_papers_rows_have_one_value_per_k_of_their_case() {
        assert!(paper_row(Case::Simple, 40).is_some_and(|row| row.len() == 5));
        assert!(paper_row(Case::Complete, 90).is_some_and(|row| row.len() == 8));
        assert!(paper_row(Case::Custom, 40).is_none());
    }
}
