//! Measured signals from files: CSV or Parquet, one column per channel (`current` or `i`, `i_a`,
//! …), 100 samples at 5 ms or a fine trace that is resampled the way the network's training data
//! was.

use crate::parquet_guard::decoding;
use arrow_array::{Array, Float64Array, RecordBatchReader};
use ema_sim::{Channel, Sampling};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::BTreeMap;
use std::path::Path;

/// Why a signal file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SignalError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file's layout is wrong.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A sample is NaN or infinite.
    #[error("{path}: sample {index} of column `{column}` is not finite ({value})")]
    NotFinite {
        /// The file.
        path: String,
        /// Column name.
        column: String,
        /// 0-based sample index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A signal with a number of samples that is neither the output length nor a fine trace.
    #[error("{path}: {got} samples without a `t` column; allowed are {allowed}")]
    WrongLength {
        /// The file.
        path: String,
        /// Samples found.
        got: usize,
        /// Samples expected.
        samples: usize,
        /// What the model reads, in words.
        allowed: String,
    },
    /// The file declares a model version, command or sampling other than the network's.
    #[error(
        "{path} declares {key} = {found:?}, but the model was trained for {key} = {expected:?}"
    )]
    Mismatch {
        /// The file.
        path: String,
        /// The declared property.
        key: String,
        /// What the file says.
        found: String,
        /// What the model needs.
        expected: String,
    },
}

/// A signal as read from a file, before resampling.
#[derive(Debug, Clone, PartialEq)]
pub struct RawSignal {
    /// Times, s (when the file has a `t` column).
    pub t: Option<Vec<f64>>,
    /// The channels asked for, in that order, each as its column holds it.
    pub channels: Vec<(Channel, Vec<f64>)>,
    /// `key = value` declarations: CSV `# key = value` comment lines, Parquet key-value metadata.
    pub declared: BTreeMap<String, String>,
}

/// The column names a channel may have in a file: its own name, and for `i` also `current`
/// (`current_a`), the name single-channel files have always used.
pub fn column_names(channel: Channel) -> &'static [&'static str] {
    match channel {
        Channel::I => &["current", "current_a", "i"],
        Channel::IA => &["i_a"],
        Channel::IB => &["i_b"],
        Channel::IC => &["i_c"],
        Channel::ThetaU => &["theta_u"],
        Channel::OmegaM => &["omega_m"],
    }
}

/// The message for a file that lacks a channel's column.
fn missing(channel: Channel, channels: &[Channel], found: &str) -> String {
    let wanted = match channel {
        Channel::I => "`current` (or `i`)".to_string(),
        other => format!("`{other}`"),
    };
    format!(
        "no {wanted} column in {found}; the model reads the channels {}",
        Channel::join(channels)
    )
}

/// Reads a CSV (a column per channel in `channels`, optional `t`; `#` lines may declare
/// `model`, `command`, `sampling`) or, by extension `.parquet`, a Parquet file with the same
/// columns.
pub fn read_signal(path: &Path, channels: &[Channel]) -> Result<RawSignal, SignalError> {
    let name = path.display().to_string();
    let is_parquet = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("parquet"));
    let signal = if is_parquet {
        read_parquet(path, &name, channels)?
    } else {
        read_csv(path, &name, channels)?
    };
    let columns = signal
        .channels
        .iter()
        .map(|(c, values)| (c.name(), values))
        .chain(signal.t.iter().map(|t| ("t", t)));
    for (column, values) in columns {
        if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(SignalError::NotFinite {
                path: name,
                column: column.to_string(),
                index,
                value,
            });
        }
        if values.is_empty() {
            return Err(SignalError::Format {
                path: name,
                message: format!("the `{column}` column holds no samples"),
            });
        }
    }
    Ok(signal)
}

fn read_csv(path: &Path, name: &str, channels: &[Channel]) -> Result<RawSignal, SignalError> {
    let text = std::fs::read_to_string(path).map_err(|source| SignalError::Io {
        path: name.into(),
        source,
    })?;
    let format = |message: String| SignalError::Format {
        path: name.into(),
        message,
    };
    let mut declared = BTreeMap::new();
    let mut rows = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if let Some(comment) = line.strip_prefix('#') {
            if let Some((key, value)) = comment.split_once(['=', ':']) {
                declared.insert(key.trim().to_ascii_lowercase(), value.trim().to_string());
            }
        } else if !line.is_empty() {
            rows.push(line);
        }
    }
    let Some((header, data)) = rows.split_first() else {
        return Err(format(
            "no header row: the first row must name the columns (`current` or the channels, optionally `t`)".into(),
        ));
    };
    let columns: Vec<String> = header
        .split(',')
        .map(|c| c.trim().trim_matches('"').to_ascii_lowercase())
        .collect();
    let find = |wanted: &[&str]| columns.iter().position(|c| wanted.contains(&c.as_str()));
    let wanted = channels
        .iter()
        .map(|&c| {
            find(column_names(c))
                .ok_or_else(|| format(missing(c, channels, &format!("the header {header:?}"))))
        })
        .collect::<Result<Vec<usize>, _>>()?;
    let t_col = find(&["t", "t_s"]);
    let mut values: Vec<Vec<f64>> = vec![Vec::with_capacity(data.len()); channels.len()];
    let mut t = t_col.map(|_| Vec::with_capacity(data.len()));
    for (row, line) in data.iter().enumerate() {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |col: usize, column: &str| -> Result<f64, SignalError> {
            let text = cells
                .get(col)
                .ok_or_else(|| format(format!("data row {} has no `{column}` cell", row + 1)))?;
            text.parse::<f64>().map_err(|_| {
                format(format!(
                    "data row {}: `{column}` = {text:?} is not a number",
                    row + 1
                ))
            })
        };
        for ((&col, channel), column) in wanted.iter().zip(channels).zip(&mut values) {
            column.push(cell(col, channel.name())?);
        }
        if let (Some(col), Some(t)) = (t_col, t.as_mut()) {
            t.push(cell(col, "t")?);
        }
    }
    Ok(RawSignal {
        t,
        channels: channels.iter().copied().zip(values).collect(),
        declared,
    })
}

fn read_parquet(path: &Path, name: &str, channels: &[Channel]) -> Result<RawSignal, SignalError> {
    let format = |message: String| SignalError::Format {
        path: name.into(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|source| SignalError::Io {
        path: name.into(),
        source,
    })?;
    let builder = decoding(|| ParquetRecordBatchReaderBuilder::try_new(file))
        .map_err(format)?
        .map_err(|e| format(format!("not a Parquet file: {e}")))?;
    let declared: BTreeMap<String, String> = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .filter_map(|e| Some((e.key.to_ascii_lowercase(), e.value.clone()?)))
                .collect()
        })
        .unwrap_or_default();
    let mut reader = decoding(|| builder.build())
        .map_err(format)?
        .map_err(|e| format(format!("cannot decode the Parquet file: {e}")))?;
    let schema = reader.schema();
    let wanted = channels
        .iter()
        .map(|&c| {
            column_names(c)
                .iter()
                .find_map(|n| schema.index_of(n).ok())
                .ok_or_else(|| format(missing(c, channels, "the file (Float64 columns)")))
        })
        .collect::<Result<Vec<usize>, _>>()?;
    let t_col = schema.index_of("t").ok();
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); channels.len()];
    let mut t = t_col.map(|_| Vec::new());
    while let Some(batch) = decoding(|| reader.next()).map_err(format)? {
        let batch = batch.map_err(|e| format(format!("cannot decode the Parquet data: {e}")))?;
        let column = |index: usize, label: &str| -> Result<Vec<f64>, SignalError> {
            let array = batch
                .column(index)
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| format(format!("column `{label}` must be Float64")))?;
            if array.null_count() > 0 {
                return Err(format(format!("column `{label}` has missing values")));
            }
            Ok(array.values().to_vec())
        };
        for ((&col, channel), values) in wanted.iter().zip(channels).zip(&mut values) {
            values.extend(column(col, channel.name())?);
        }
        if let (Some(col), Some(t)) = (t_col, t.as_mut()) {
            t.extend(column(col, "t")?);
        }
    }
    Ok(RawSignal {
        t,
        channels: channels.iter().copied().zip(values).collect(),
        declared,
    })
}

/// What the network's inputs must look like.
#[derive(Debug, Clone)]
pub struct SignalSpec {
    /// Samples per channel (100).
    pub samples: usize,
    /// Output sampling period, s (5e-3).
    pub period: f64,
    /// How the training data resampled the fine trace.
    pub sampling: Sampling,
    /// Expected declarations (`model`, `command`, `sampling`): a file that declares another value
    /// is refused; a file that declares nothing is accepted.
    pub identity: BTreeMap<String, String>,
}

impl SignalSpec {
    /// What a signal file may hold, in words, for error messages.
    fn allowed(&self) -> String {
        let (samples, period_ms) = (self.samples, self.period * 1e3);
        let intervals = self.sampling.hall_intervals();
        match self.sampling {
            Sampling::Hall => format!(
                "{samples} samples: the means over the first {intervals} commutation intervals"
            ),
            Sampling::WindowHall => format!(
                "{samples} samples: {} window means, one per {period_ms} ms, then the means over the first {intervals} commutation intervals",
                samples - intervals
            ),
            _ => format!(
                "{samples} samples (one per {period_ms} ms) or a fine trace with a `t` column in s"
            ),
        }
    }
}

impl RawSignal {
    /// The network input: each channel's samples as they are, or its fine trace resampled at
    /// t_n = n · period (linear interpolation for point sampling, the mean or the RMS over each
    /// window for window sampling), channel after channel.
    pub fn resample(&self, spec: &SignalSpec, path: &Path) -> Result<Vec<f64>, SignalError> {
        let name = path.display().to_string();
        for (key, expected) in &spec.identity {
            if let Some(found) = self.declared.get(key)
                && found != expected
            {
                return Err(SignalError::Mismatch {
                    path: name,
                    key: key.clone(),
                    found: found.clone(),
                    expected: expected.clone(),
                });
            }
        }
        let mut input = Vec::with_capacity(self.channels.len() * spec.samples);
        for (_, values) in &self.channels {
            input.extend(self.resample_one(values, spec, &name)?);
        }
        Ok(input)
    }

    fn resample_one(
        &self,
        values: &[f64],
        spec: &SignalSpec,
        name: &str,
    ) -> Result<Vec<f64>, SignalError> {
        let name = name.to_string();
        let Some(t) = &self.t else {
            if values.len() == spec.samples {
                return Ok(values.to_vec());
            }
            return Err(SignalError::WrongLength {
                path: name,
                got: values.len(),
                samples: spec.samples,
                allowed: spec.allowed(),
            });
        };
        if spec.sampling.hall_intervals() > 0 {
            return Err(SignalError::Format {
                path: name,
                message: format!(
                    "the model reads {} sampling: {} samples per channel, as its training data holds them \
                     (a fine trace with a `t` column cannot be resampled without the Hall sensors' edges)",
                    spec.sampling, spec.samples
                ),
            });
        }
        if t.windows(2).any(|w| w[1] <= w[0]) {
            return Err(SignalError::Format {
                path: name,
                message: "the `t` column must increase strictly".into(),
            });
        }
        let horizon = spec.period * spec.samples as f64;
        let tolerance = 1e-9 * horizon;
        if t[0] > spec.period + tolerance || t[t.len() - 1] < horizon - tolerance {
            return Err(SignalError::Format {
                path: name,
                message: format!(
                    "`t` spans {} s .. {} s; it must cover {} s .. {horizon} s",
                    t[0],
                    t[t.len() - 1],
                    spec.period
                ),
            });
        }
        let samples = (1..=spec.samples).map(|n| n as f64 * spec.period);
        // Samples already at the model's instants (as `simulate --csv` writes them) pass through
        // as they are, rather than through an interpolation that would round them.
        if t.len() == spec.samples
            && t.iter()
                .zip(samples.clone())
                .all(|(&ti, tn)| (ti - tn).abs() <= tolerance)
        {
            return Ok(values.to_vec());
        }
        Ok(match spec.sampling {
            Sampling::Point => samples.map(|tn| interpolate(t, values, tn)).collect(),
            Sampling::Hall | Sampling::WindowHall => unreachable!("refused above"),
            Sampling::Window | Sampling::WindowRms => samples
                .map(|tn| {
                    let (from, to) = (tn - spec.period + tolerance, tn + tolerance);
                    let window: Vec<f64> = t
                        .iter()
                        .zip(values)
                        .filter(|&(&ti, _)| ti > from && ti <= to)
                        .map(|(_, &i)| i)
                        .collect();
                    let n = window.len() as f64;
                    match spec.sampling {
                        // A window that holds no sample (a trace sparser than the period) takes
                        // the interpolated value: an RMS takes its magnitude, never a sign.
                        Sampling::WindowRms if window.is_empty() => {
                            interpolate(t, values, tn).abs()
                        }
                        _ if window.is_empty() => interpolate(t, values, tn),
                        Sampling::WindowRms => {
                            (window.iter().map(|i| i * i).sum::<f64>() / n).sqrt()
                        }
                        _ => window.iter().sum::<f64>() / n,
                    }
                })
                .collect(),
        })
    }
}

fn interpolate(t: &[f64], y: &[f64], at: f64) -> f64 {
    let after = t.partition_point(|&ti| ti < at);
    if after == 0 {
        return y[0];
    }
    if after == t.len() {
        return y[t.len() - 1];
    }
    let (t0, t1) = (t[after - 1], t[after]);
    y[after - 1] + (y[after] - y[after - 1]) * (at - t0) / (t1 - t0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn spec(sampling: Sampling) -> SignalSpec {
        let identity = [("model".to_string(), "mm-1".to_string())]
            .into_iter()
            .collect();
        SignalSpec {
            samples: 100,
            period: 5e-3,
            sampling,
            identity,
        }
    }

    fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> std::path::PathBuf {
        let path = dir.path().join(name);
        std::fs::File::create(&path)
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
        path
    }

    #[test]
    fn hundred_samples_pass_through() {
        let dir = tempfile::tempdir().unwrap();
        let body: String = (0..100).map(|i| format!("{}\n", i as f64 * 0.1)).collect();
        let path = write(&dir, "s.csv", &format!("# model = mm-1\ncurrent\n{body}"));
        let raw = read_signal(&path, &[Channel::I]).unwrap();
        assert_eq!(raw.declared["model"], "mm-1");
        let x = raw.resample(&spec(Sampling::Point), &path).unwrap();
        assert_eq!(x.len(), 100);
        assert_eq!(x[99], 9.9);
    }

    #[test]
    fn channels_are_read_by_name_in_the_models_order() {
        let dir = tempfile::tempdir().unwrap();
        let body: String = (0..100)
            .map(|i| format!("{},{},{}\n", i, -(i as f64), 2 * i))
            .collect();
        let path = write(&dir, "three.csv", &format!("i_b,I_A,current\n{body}"));
        let channels = [Channel::IA, Channel::IB, Channel::I];
        let raw = read_signal(&path, &channels).unwrap();
        let x = raw.resample(&spec(Sampling::Point), &path).unwrap();
        assert_eq!(x.len(), 300);
        assert_eq!((x[1], x[101], x[201]), (-1.0, 1.0, 2.0));
        let lacking = read_signal(&path, &[Channel::IA, Channel::IC]).unwrap_err();
        let message = lacking.to_string();
        assert!(message.contains("no `i_c` column"), "{message}");
        assert!(message.contains("the channels i_a,i_c"), "{message}");
    }

    #[test]
    fn fine_traces_are_resampled() {
        let dir = tempfile::tempdir().unwrap();
        // i(t) = t on a 10 µs grid: point samples are t_n, window means t_n − 2.495 ms.
        let body: String = (1..=50_000)
            .map(|s| format!("{},{}\n", s as f64 * 1e-5, s as f64 * 1e-5))
            .collect();
        let path = write(&dir, "fine.csv", &format!("t,current\n{body}"));
        let raw = read_signal(&path, &[Channel::I]).unwrap();
        let point = raw.resample(&spec(Sampling::Point), &path).unwrap();
        assert!((point[0] - 0.005).abs() < 1e-12 && (point[99] - 0.5).abs() < 1e-12);
        let window = raw.resample(&spec(Sampling::Window), &path).unwrap();
        assert!(
            (window[0] - (0.005 - 0.002495)).abs() < 1e-9,
            "{}",
            window[0]
        );
    }

    #[test]
    fn bad_signals_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let short = write(&dir, "short.csv", "current\n1\n2\n");
        let raw = read_signal(&short, &[Channel::I]).unwrap();
        assert!(matches!(
            raw.resample(&spec(Sampling::Point), &short),
            Err(SignalError::WrongLength { got: 2, .. })
        ));
        let nan = write(&dir, "nan.csv", "current\n1\nNaN\n");
        assert!(matches!(
            read_signal(&nan, &[Channel::I]),
            Err(SignalError::NotFinite { index: 1, .. })
        ));
        let text = write(&dir, "text.csv", "current\n1\nabc\n");
        assert!(matches!(
            read_signal(&text, &[Channel::I]),
            Err(SignalError::Format { .. })
        ));
        let no_column = write(&dir, "col.csv", "voltage\n1\n");
        assert!(
            read_signal(&no_column, &[Channel::I])
                .unwrap_err()
                .to_string()
                .contains("`current`")
        );
        let body: String = (0..100).map(|_| "1\n").collect();
        let other = write(
            &dir,
            "other.csv",
            &format!("# model = mm-0\ncurrent\n{body}"),
        );
        let raw = read_signal(&other, &[Channel::I]).unwrap();
        assert!(matches!(
            raw.resample(&spec(Sampling::Point), &other),
            Err(SignalError::Mismatch { .. })
        ));
        assert!(matches!(
            read_signal(&dir.path().join("missing.csv"), &[Channel::I]),
            Err(SignalError::Io { .. })
        ));
    }
}
