//! Tables, figures and files of an evaluation: the pieces shared by `emaprog evaluate` and the
//! report of `emaprog reproduce`.

use crate::calibration::{IntervalCheck, RELIABILITY_LEVELS};
use crate::document::Document;
use crate::evaluate::{Evaluation, PerK, PhaseBin, PhaseReading, ResimulationTraces};
use crate::model_based::Comparison;
use crate::plot::{Chart, Mark, PlotError, Series};
use crate::prognosis::calibration::RulCalibration;
use crate::prognosis::growth::{CurvaturePrior, RelativeSpread};
use crate::prognosis::{ScenarioEvaluation, cone_chart};
use crate::reproduce::PrognosisSection;
use crate::scenario::GrowthLaw;
use crate::stats::ErrorStats;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Errors while writing evaluation files.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A chart could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// Writes `contents` to `path` atomically and durably, creating its folder if needed.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<(), ReportError> {
    let io = |source| ReportError::Io {
        path: path.display().to_string(),
        source,
    };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    ema_nn::durable::write_atomic(path, contents).map_err(io)
}

/// Writes `doc` to `dir` as `report.md` and, titled `title`, as `report.html`.
pub fn write_report(doc: &Document, dir: &Path, title: &str) -> Result<(), ReportError> {
    write_atomic(&dir.join("report.md"), doc.to_markdown().as_bytes())?;
    write_atomic(&dir.join("report.html"), doc.to_html(title).as_bytes())
}

/// Adds the table of model-based methods next to the network on the same test signals (accuracy
/// per k, simulations and time per identification) and writes it as `tables/comparison.json`.
pub fn write_comparison(
    doc: &mut Document,
    evaluation: &Evaluation,
    comparisons: &[Comparison],
    out: &Path,
) -> Result<(), ReportError> {
    doc.heading(2, "Comparison of methods on the same test signals");
    let mut header = vec!["method".to_string(), "cases".into()];
    header.extend(
        evaluation
            .k_names
            .iter()
            .flat_map(|k| [format!("{k} max |err|"), format!("{k} RMSE")]),
    );
    header.extend([
        "simulations / id".to_string(),
        "s / id".into(),
        "time vs net".into(),
    ]);
    let net_seconds = evaluation.latency_us.median * 1e-6;
    let rows = comparisons
        .iter()
        .flat_map(|c| [&c.baseline, &c.method])
        .map(|r| {
            let mut row = vec![r.method.clone(), r.cases.to_string()];
            row.extend(r.per_k.values().flat_map(|s| [num(s.max_abs), num(s.rmse)]));
            row.extend([
                format!("{:.0}", r.simulations_per_case),
                format!("{:.3e}", r.seconds_per_case),
                format!("{:.0}×", r.seconds_per_case / net_seconds.max(1e-12)),
            ]);
            row
        })
        .collect();
    doc.table(header, rows);
    let json = serde_json::to_vec_pretty(comparisons).expect("a comparison always serialises");
    write_atomic(&out.join("tables/comparison.json"), &json)
}

/// A number for a table: 4 significant digits, scientific where small.
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.2e}")
    } else {
        format!("{v:.5}")
    }
}

/// The paper's Table 1 layout for one network: k, mean, std, min, max, plus max |error| and RMSE.
pub fn table1(per_k: &PerK) -> (Vec<String>, Vec<Vec<String>>) {
    let header = ["k", "mean", "std", "min", "max", "max |error|", "RMSE"]
        .map(String::from)
        .to_vec();
    let rows = per_k
        .iter()
        .map(|(k, s)| {
            vec![
                k.clone(),
                num(s.mean),
                num(s.std),
                num(s.min),
                num(s.max),
                num(s.max_abs),
                num(s.rmse),
            ]
        })
        .collect();
    (header, rows)
}

/// Per-k statistics as CSV (one row per k).
pub fn per_k_csv(per_k: &PerK) -> String {
    let mut out = String::from("k,count,mean,std,min,max,max_abs,rmse\n");
    for (k, s) in per_k {
        let _ = writeln!(
            out,
            "{k},{},{},{},{},{},{},{}",
            s.count, s.mean, s.std, s.min, s.max, s.max_abs, s.rmse
        );
    }
    out
}

/// Robustness as CSV: one row per (noise level, k).
pub fn robustness_csv(evaluation: &Evaluation) -> String {
    let mut out = String::from("noise_percent_of_rms,k,mean,std,max_abs,rmse\n");
    for level in &evaluation.robustness {
        for (k, s) in &level.per_k {
            let _ = writeln!(
                out,
                "{},{k},{},{},{},{}",
                level.percent_of_rms, s.mean, s.std, s.max_abs, s.rmse
            );
        }
    }
    out
}

/// The re-simulation chart: true and estimated currents, fine and sampled (the paper's Figs. 3–8).
pub fn resimulation_chart(evaluation: &Evaluation, traces: &ResimulationTraces) -> Chart {
    let r = &evaluation.resimulation;
    Chart {
        title: format!(
            "Re-simulation of test case {} (worst {}, error {:+.4})",
            r.case, r.worst_k, r.error
        ),
        x_label: "t [s]".into(),
        y_label: "current [A]".into(),
        series: vec![
            Series::new(
                "TestMM fine (true k)",
                &traces.fine.0.t,
                &traces.fine.0.current,
                Mark::Line,
            ),
            Series::new(
                "TestANN fine (estimated k)",
                &traces.fine.1.t,
                &traces.fine.1.current,
                Mark::Line,
            ),
            Series::new("TestMM sampled", &traces.t, &traces.coarse.0, Mark::Dots),
            Series::new("TestANN sampled", &traces.t, &traces.coarse.1, Mark::Dots),
        ],
    }
}

/// The difference of the two re-simulated currents.
pub fn difference_chart(evaluation: &Evaluation, traces: &ResimulationTraces) -> Chart {
    let fine: Vec<f64> = traces
        .fine
        .0
        .current
        .iter()
        .zip(&traces.fine.1.current)
        .map(|(a, b)| a - b)
        .collect();
    let coarse: Vec<f64> = traces
        .coarse
        .0
        .iter()
        .zip(&traces.coarse.1)
        .map(|(a, b)| a - b)
        .collect();
    Chart {
        title: format!(
            "TestMM − TestANN, case {} (RMS {:.4} A sampled, {:.4} A fine)",
            evaluation.resimulation.case,
            evaluation.resimulation.rms_difference_coarse,
            evaluation.resimulation.rms_difference_fine
        ),
        x_label: "t [s]".into(),
        y_label: "current difference [A]".into(),
        series: vec![
            Series::new("fine", &traces.fine.0.t, &fine, Mark::Line),
            Series::new("sampled", &traces.t, &coarse, Mark::LineWithDots),
        ],
    }
}

/// Max |error| per k against the noise level.
pub fn robustness_chart(evaluation: &Evaluation) -> Chart {
    let levels: Vec<f64> = evaluation
        .robustness
        .iter()
        .map(|l| l.percent_of_rms)
        .collect();
    let series = evaluation
        .k_names
        .iter()
        .map(|k| {
            let max_abs: Vec<f64> = evaluation
                .robustness
                .iter()
                .map(|l| l.per_k.get(k).map_or(f64::NAN, |s| s.max_abs))
                .collect();
            Series::new(k.clone(), &levels, &max_abs, Mark::LineWithDots)
        })
        .collect();
    Chart {
        title: "Robustness: max |error| over the test set vs measurement noise".into(),
        x_label: "noise standard deviation [% of signal RMS]".into(),
        y_label: "max |error|".into(),
        series,
    }
}

/// Writes an evaluation's tables (CSV, JSON, Markdown) and figures (SVG) under `dir`, named
/// with `label`, and appends its section to `doc` (figure paths relative to `doc_root`).
pub fn write_evaluation(
    doc: &mut Document,
    label: &str,
    evaluation: &Evaluation,
    traces: &ResimulationTraces,
    dir: &Path,
    doc_root: &Path,
) -> Result<(), ReportError> {
    let stem = label.replace([' ', '=', '/'], "_");
    let tables = dir.join("tables");
    let figures = dir.join("figures");
    write_atomic(
        &tables.join(format!("{stem}_test.csv")),
        per_k_csv(&evaluation.per_k).as_bytes(),
    )?;
    write_atomic(
        &tables.join(format!("{stem}_heldout.csv")),
        per_k_csv(&evaluation.heldout).as_bytes(),
    )?;
    write_atomic(
        &tables.join(format!("{stem}_robustness.csv")),
        robustness_csv(evaluation).as_bytes(),
    )?;
    let json = serde_json::to_vec_pretty(evaluation).expect("an evaluation always serialises");
    write_atomic(&tables.join(format!("{stem}_evaluation.json")), &json)?;

    let c = &evaluation.config;
    doc.heading(
        3,
        format!(
            "{label}: {} test signals (k uniform in {}, seed {})",
            c.tests,
            evaluation.test_box.describe(),
            c.seed
        ),
    );
    let (header, rows) = table1(&evaluation.per_k);
    doc.table(header, rows);
    if !evaluation.heldout.is_empty() {
        doc.paragraph(format!(
            "Held-out set of {} signals (same box, another seed stream):",
            c.heldout
        ));
        let (header, rows) = table1(&evaluation.heldout);
        doc.table(header, rows);
    }
    if let Some(phase) = &evaluation.phase {
        phase_reading(doc, phase);
    }
    let r = &evaluation.resimulation;
    doc.paragraph(format!(
        "Re-simulation of the worst case (test {}, {} error {:+.5}): RMS difference of the signals {:.4} A sampled \
         ({:.2} % of the signal's RMS), {:.4} A on the fine trace.",
        r.case,
        r.worst_k,
        r.error,
        r.rms_difference_coarse,
        100.0 * r.rms_difference_coarse / r.rms_true_coarse.max(1e-12),
        r.rms_difference_fine
    ));
    for (name, chart, caption) in [
        (
            "resimulation",
            resimulation_chart(evaluation, traces),
            "TestMM (true k) and TestANN (estimated k) currents",
        ),
        (
            "difference",
            difference_chart(evaluation, traces),
            "Difference of the re-simulated currents",
        ),
        (
            "robustness",
            robustness_chart(evaluation),
            "Max |error| per k vs measurement noise",
        ),
    ] {
        let path = figures.join(format!("{stem}_{name}.svg"));
        add_figure(doc, &chart, &path, doc_root, format!("{label}: {caption}"))?;
    }
    let mut header = vec!["noise [% RMS]".to_string()];
    header.extend(evaluation.k_names.iter().map(|k| format!("{k} max |err|")));
    let rows = evaluation
        .robustness
        .iter()
        .map(|l| {
            let mut row = vec![format!("{}", l.percent_of_rms)];
            row.extend(
                evaluation
                    .k_names
                    .iter()
                    .map(|k| l.per_k.get(k).map_or("–".into(), |s| num(s.max_abs))),
            );
            row
        })
        .collect();
    doc.table(header, rows);
    let lat = &evaluation.latency_us;
    doc.paragraph(format!(
        "Latency of one estimate on one thread: median {:.2} µs, max {:.2} µs ({} calls).",
        lat.median,
        lat.max,
        c.tests * c.latency_repeats.max(1)
    ));
    Ok(())
}

/// How to read k7: its wrapped error where the eccentricity is large, and by k6.
fn phase_reading(doc: &mut Document, phase: &PhaseReading) {
    let stats = |s: &Option<ErrorStats>| {
        s.map_or("no such signal".to_string(), |s| {
            format!(
                "max |error| {}, RMSE {} over {} signals",
                num(s.max_abs),
                num(s.rmse),
                s.count
            )
        })
    };
    doc.paragraph(format!(
        "k7, the eccentricity phase, is an angle: its errors above are the shortest way round the \
         circle (k7 = 0 and 1 are the same machine). Where the eccentricity is large (k6 ≥ {}): \
         tests {}; held-out {}.",
        phase.k6_at_least,
        stats(&phase.tests),
        stats(&phase.heldout)
    ));
    let rows = phase
        .heldout_by_k6
        .iter()
        .map(|bin| {
            let (count, rmse, max_abs) = bin.stats.map_or(
                ("0".to_string(), "–".to_string(), "–".to_string()),
                |s| (s.count.to_string(), num(s.rmse), num(s.max_abs)),
            );
            vec![
                format!("[{:.2}, {:.2}]", bin.from, bin.to),
                count,
                rmse,
                max_abs,
            ]
        })
        .collect();
    doc.table(
        ["true k6", "held-out signals", "k7 RMSE", "k7 max |error|"]
            .map(String::from)
            .to_vec(),
        rows,
    );
    let rmse = |bin: Option<&PhaseBin>| bin.and_then(|b| b.stats).map_or(f64::NAN, |s| s.rmse);
    let (small, large) = (
        rmse(phase.heldout_by_k6.first()),
        rmse(phase.heldout_by_k6.last()),
    );
    let trend = if small > large {
        format!(
            "so its error grows as k6 falls: RMSE {} in the lowest k6 bin against {} in the \
             highest ({:.1}×)",
            num(small),
            num(large),
            small / large
        )
    } else {
        format!(
            "yet over this box its error does not grow as k6 falls (RMSE {} in the lowest k6 bin, \
             {} in the highest)",
            num(small),
            num(large)
        )
    };
    doc.paragraph(format!(
        "Reading k7: the phase of a small eccentricity changes the current little, {trend}. \
         Read k7 together with k6 and trust it where k6 is large; as k6 goes to 0 the phase \
         stops meaning anything and its estimate says nothing about the machine."
    ));
}

/// Writes a network's interval check (`tables/<label>_intervals.csv`, the reliability diagram
/// `figures/<label>_reliability.svg`) and appends its table and figure to `doc`.
pub fn write_intervals(
    doc: &mut Document,
    label: &str,
    check: &IntervalCheck,
    dir: &Path,
    doc_root: &Path,
) -> Result<(), ReportError> {
    let stem = label.replace([' ', '=', '/'], "_");
    let mut csv = String::from("noise_percent,k,coverage,mean_width,rmse\n");
    for c in &check.noise_levels {
        for (o, k) in check.faults.iter().enumerate() {
            csv.push_str(&format!(
                "{},{k},{},{},{}\n",
                c.noise_percent, c.coverage[o], c.mean_width[o], c.rmse[o]
            ));
        }
    }
    write_atomic(
        &dir.join("tables").join(format!("{stem}_intervals.csv")),
        csv.as_bytes(),
    )?;
    doc.paragraph(format!(
        "{:.0} % intervals of `identify` (split conformal, calibrated on {} fresh simulations per \
         noise level, `calibration.json` in the model folder), checked on the {} held-out signals \
         with the same noise: coverage / mean width per k.",
        100.0 * check.level,
        check.calibration_signals,
        check.signals
    ));
    let mut header = vec!["noise [% RMS]".to_string()];
    header.extend(check.faults.iter().cloned());
    let rows = check
        .noise_levels
        .iter()
        .map(|c| {
            let mut row = vec![format!("{}", c.noise_percent)];
            row.extend(
                (0..check.faults.len())
                    .map(|o| format!("{:.1} % / {}", 100.0 * c.coverage[o], num(c.mean_width[o]))),
            );
            row
        })
        .collect();
    doc.table(header, rows);
    let path = dir.join("figures").join(format!("{stem}_reliability.svg"));
    add_figure(
        doc,
        &reliability_chart(check),
        &path,
        doc_root,
        format!("{label}: reliability of the intervals (coverage against the nominal level)"),
    )
}

/// The study's prognosis section: per growth law, the α-λ accuracy, RUL interval coverage and
/// relative accuracy at each λ and the median prognostic horizon (also
/// `tables/prognosis.csv`), and each law's α-λ cone.
pub fn write_prognosis(
    doc: &mut Document,
    section: &PrognosisSection,
    evaluations: &[(GrowthLaw, PathBuf, ScenarioEvaluation)],
    calibration: Option<&RulCalibration>,
    dir: &Path,
    doc_root: &Path,
) -> Result<(), ReportError> {
    let Some((_, _, first)) = evaluations.first() else {
        return Ok(());
    };
    let settings = &first.settings;
    let lambdas: Vec<String> = settings.lambdas.iter().map(|l| l.to_string()).collect();
    let mut csv = String::from(
        "law,lambda,alpha_lambda_accuracy,interval_coverage,relative_accuracy,no_crossing_predicted,mean_interval_width,scored,median_horizon_fraction\n",
    );
    for (law, _, e) in evaluations {
        for m in &e.per_lambda {
            csv.push_str(&format!(
                "{law},{},{},{},{},{},{},{},{}\n",
                m.lambda,
                m.alpha_lambda_accuracy,
                m.interval_coverage,
                m.relative_accuracy,
                m.no_crossing_predicted,
                m.mean_interval_width,
                e.scored,
                e.median_horizon_fraction
            ));
        }
    }
    write_atomic(&dir.join("tables").join("prognosis.csv"), csv.as_bytes())?;
    doc.heading(2, "Prognosis: remaining useful life of degrading actuators");
    doc.paragraph(format!(
        "N = {} tracks {} actuators × {} flight cycles per growth law whose faults grow from \
         U(0.25, 0.35) to the threshold {} (seed {}, {} % noise; the scenario files are in \
         `scenarios/`, as `emaprog scenario generate` writes them), identifying k at every cycle \
         and predicting the cycle at which the first fault crosses the threshold, as `emaprog \
         prognose --evaluate` does. At λ = {} of each actuator's life: α-λ accuracy (median RUL \
         within ±{} of the truth), coverage of the {:.0} % RUL interval and relative accuracy; \
         the prognostic horizon is the fraction of the life from which every prediction stays \
         in the cone.",
        section.network,
        section.scenarios,
        section.cycles,
        settings.prognosis.threshold,
        section.seed,
        section.noise_percent,
        lambdas.join(" / "),
        settings.alpha,
        100.0 * settings.prognosis.level,
    ));
    let joined = |e: &ScenarioEvaluation, value: fn(&crate::prognosis::LambdaMetrics) -> f64| {
        e.per_lambda
            .iter()
            .map(|m| format!("{:.2}", value(m)))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    let header = [
        "growth law".to_string(),
        "scored".to_string(),
        format!("α-λ accuracy at λ = {}", lambdas.join(" / ")),
        "RUL interval coverage".to_string(),
        "mean interval width, cycles".to_string(),
        "relative accuracy".to_string(),
        "median horizon".to_string(),
    ];
    let rows = evaluations
        .iter()
        .map(|(law, _, e)| {
            vec![
                law.to_string(),
                format!("{} of {}", e.scored, e.scenarios),
                joined(e, |m| m.alpha_lambda_accuracy),
                joined(e, |m| m.interval_coverage),
                e.per_lambda
                    .iter()
                    .map(|m| format!("{:.0}", m.mean_interval_width))
                    .collect::<Vec<_>>()
                    .join(" / "),
                joined(e, |m| m.relative_accuracy),
                format!("{:.2}", e.median_horizon_fraction),
            ]
        })
        .collect();
    doc.table(header.to_vec(), rows);
    doc.paragraph(match calibration {
        Some(c) => format!(
            "Calibrated on as many scenarios per law under another seed \
             (`scenarios/LAW-calibration.parquet`; the model folder's `rul_calibration.json`): \
             each estimate is corrected by the network's mean error at that estimate on their \
             cycles before the end of life; the tracks are fitted with the {} (of the {} tried, \
             the one whose predictions on those scenarios were most often within ±{} of the true \
             RUL: {:.2}, against {:.2} with the weak prior); then each side's half-width h of the \
             RUL intervals becomes √(h² + s²) with s = {} (median: the median RUL; history: the \
             cycles tracked so far; of the {} spreads tried, the one whose intervals cover each law at \
             each λ most evenly: within {:.2} of the level, \
             against {:.2} with the tracker's spread alone) and they are stretched ×{:.2} about their \
             median, the split-conformal stretch at which they cover the truth on those \
             scenarios' {} predictions (the tracker's own intervals covered {:.0} %).",
            c.curvature_prior,
            c.curvature_priors_tried.len(),
            settings.alpha,
            c.accuracy_of(c.curvature_prior),
            c.accuracy_of(CurvaturePrior::Weak),
            c.relative_spread,
            c.relative_spreads_tried.len(),
            c.coverage_gap_of(c.relative_spread),
            c.coverage_gap_of(RelativeSpread::NONE),
            c.scale,
            c.predictions,
            100.0 * c.raw_coverage
        ),
        None => "The estimates are not corrected and the RUL intervals are the tracker's own, \
                 not calibrated: the calibration scenarios scored too few predictions for the \
                 level (more or longer scenarios calibrate them)."
            .to_string(),
    });
    for (law, _, e) in evaluations {
        let path = dir
            .join("figures")
            .join(format!("prognosis_cone_{law}.svg"));
        let caption = format!("{law} growth: the α-λ cone of every scored actuator's predictions");
        add_figure(doc, &cone_chart(e), &path, doc_root, caption)?;
    }
    Ok(())
}

/// Writes `chart` as SVG to `path` and appends it to `doc` (its path relative to `doc_root`).
fn add_figure(
    doc: &mut Document,
    chart: &Chart,
    path: &Path,
    doc_root: &Path,
    caption: String,
) -> Result<(), ReportError> {
    let svg = chart.to_svg_string()?;
    write_atomic(path, svg.as_bytes())?;
    let relative = path
        .strip_prefix(doc_root)
        .unwrap_or(path)
        .display()
        .to_string();
    doc.figure(relative, svg, caption);
    Ok(())
}

/// Coverage against nominal level per k, at the largest calibrated noise, with the diagonal.
pub fn reliability_chart(check: &IntervalCheck) -> Chart {
    let nominal = RELIABILITY_LEVELS.to_vec();
    let noisiest = check.noise_levels.last();
    let mut series: Vec<Series> = check
        .faults
        .iter()
        .enumerate()
        .map(|(o, k)| {
            let covered: Vec<f64> = noisiest.map_or(Vec::new(), |c| {
                c.reliability.iter().map(|row| row[o]).collect()
            });
            Series::new(k.clone(), &nominal, &covered, Mark::LineWithDots)
        })
        .collect();
    series.push(Series::new("ideal", &[0.0, 1.0], &[0.0, 1.0], Mark::Line));
    let noise = noisiest.map_or(0.0, |c| c.noise_percent);
    Chart {
        title: format!("Reliability of the intervals at {noise} % noise"),
        x_label: "nominal level".into(),
        y_label: "observed coverage on held-out signals".into(),
        series,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_and_csv_hold_every_k() {
        let s = ErrorStats::of(&[-0.01, 0.02]).unwrap();
        let per_k: PerK = [("k1".to_string(), s), ("k2".to_string(), s)]
            .into_iter()
            .collect();
        let (header, rows) = table1(&per_k);
        assert_eq!(header[0], "k");
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1][0], "k2");
        assert_eq!(rows[0][5], "0.02000");
        let csv = per_k_csv(&per_k);
        assert_eq!(csv.lines().count(), 3);
        assert!(csv.lines().nth(1).unwrap().starts_with("k1,2,0.005,"));
    }

    #[test]
    fn numbers_are_readable() {
        assert_eq!(num(0.012345), "0.01235");
        assert_eq!(num(0.00012), "1.20e-4");
        assert_eq!(num(f64::NAN), "–");
        assert_eq!(num(0.0), "0.00000");
    }

    #[test]
    fn atomic_write_replaces_whole_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a/b.txt");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert!(!dir.path().join("a/b.txt.tmp").exists());
    }
}
