//! Datasets (row-major samples) and the seeded train/validation split.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::error::{NnError, Result, check_finite, invalid};

/// A regression dataset: `n_samples` rows of `n_inputs` inputs and `n_outputs` targets, both
/// row-major, all finite; optionally a weight per row.
///
/// A row of weight `w` counts in every sum of squared errors, gradient and curvature as `w`
/// copies of it would, so an integer weight trains exactly as duplicated rows do, without their
/// memory and passes.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    inputs: Vec<f64>,
    targets: Vec<f64>,
    n_samples: usize,
    n_inputs: usize,
    n_outputs: usize,
    /// `None`: every row weighs 1.
    weights: Option<Vec<f64>>,
}

impl Dataset {
    /// Builds a dataset, checking lengths (`inputs.len() == n·n_inputs`,
    /// `targets.len() == n·n_outputs`, the same `n ≥ 1`) and finiteness.
    pub fn new(
        inputs: Vec<f64>,
        targets: Vec<f64>,
        n_inputs: usize,
        n_outputs: usize,
    ) -> Result<Self> {
        if n_inputs == 0 {
            return Err(invalid("n_inputs", n_inputs, "at least 1"));
        }
        if n_outputs == 0 {
            return Err(invalid("n_outputs", n_outputs, "at least 1"));
        }
        if inputs.is_empty() || !inputs.len().is_multiple_of(n_inputs) {
            return Err(NnError::ShapeMismatch {
                what: "inputs (a non-empty multiple of n_inputs)".into(),
                expected: n_inputs,
                got: inputs.len(),
            });
        }
        let n_samples = inputs.len() / n_inputs;
        if targets.len() != n_samples * n_outputs {
            return Err(NnError::ShapeMismatch {
                what: "targets (n_samples · n_outputs)".into(),
                expected: n_samples * n_outputs,
                got: targets.len(),
            });
        }
        check_finite("inputs", &inputs)?;
        check_finite("targets", &targets)?;
        Ok(Self {
            inputs,
            targets,
            n_samples,
            n_inputs,
            n_outputs,
            weights: None,
        })
    }

    /// The same rows with a weight each (`weights.len() == n_samples`, every weight finite and
    /// positive); `None` makes every row weigh 1 again.
    pub fn with_weights(mut self, weights: Option<Vec<f64>>) -> Result<Self> {
        if let Some(w) = &weights {
            if w.len() != self.n_samples {
                return Err(NnError::ShapeMismatch {
                    what: "row weights (one per sample)".into(),
                    expected: self.n_samples,
                    got: w.len(),
                });
            }
            if let Some(bad) = w.iter().find(|w| !(w.is_finite() && **w > 0.0)) {
                return Err(invalid("row weight", bad, "finite and positive"));
            }
        }
        self.weights = weights;
        Ok(self)
    }

    /// The row weights; `None` when every row weighs 1.
    pub fn weights(&self) -> Option<&[f64]> {
        self.weights.as_deref()
    }

    /// The weight of sample `i` (1 without weights).
    pub fn weight(&self, i: usize) -> f64 {
        self.weights.as_ref().map_or(1.0, |w| w[i])
    }

    /// The sum of the row weights (`n_samples` without weights): the number of rows the
    /// weighted set stands for, which normalises its mean squared error.
    pub fn total_weight(&self) -> f64 {
        match &self.weights {
            Some(w) => w.iter().sum(),
            None => self.n_samples as f64,
        }
    }

    /// Number of samples.
    pub fn n_samples(&self) -> usize {
        self.n_samples
    }
    /// Inputs per sample.
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }
    /// Targets per sample.
    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }
    /// Row-major inputs.
    pub fn inputs(&self) -> &[f64] {
        &self.inputs
    }
    /// Row-major targets.
    pub fn targets(&self) -> &[f64] {
        &self.targets
    }
    /// Inputs of sample `i`.
    pub fn input(&self, i: usize) -> &[f64] {
        &self.inputs[i * self.n_inputs..(i + 1) * self.n_inputs]
    }
    /// Targets of sample `i`.
    pub fn target(&self, i: usize) -> &[f64] {
        &self.targets[i * self.n_outputs..(i + 1) * self.n_outputs]
    }

    /// A new dataset holding the given rows, in that order.
    pub fn select(&self, rows: &[usize]) -> Self {
        let mut inputs = Vec::with_capacity(rows.len() * self.n_inputs);
        let mut targets = Vec::with_capacity(rows.len() * self.n_outputs);
        for &r in rows {
            inputs.extend_from_slice(self.input(r));
            targets.extend_from_slice(self.target(r));
        }
        Self {
            inputs,
            targets,
            n_samples: rows.len(),
            n_inputs: self.n_inputs,
            n_outputs: self.n_outputs,
            weights: self
                .weights
                .as_ref()
                .map(|w| rows.iter().map(|&r| w[r]).collect()),
        }
    }

    /// SHA-256 of the shapes and of every value's bits (hex), the row weights' too when there
    /// are any, identifying the data in checkpoints.
    pub fn fingerprint(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        for n in [self.n_samples, self.n_inputs, self.n_outputs] {
            h.update((n as u64).to_le_bytes());
        }
        for v in self.inputs.iter().chain(&self.targets) {
            h.update(v.to_bits().to_le_bytes());
        }
        if let Some(weights) = &self.weights {
            h.update(b"weights");
            for w in weights {
                h.update(w.to_bits().to_le_bytes());
            }
        }
        hex(&h.finalize())
    }
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Row indices of a train/validation split.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Split {
    /// Training rows, in shuffled order.
    pub train: Vec<usize>,
    /// Validation rows, in shuffled order.
    pub validation: Vec<usize>,
}

/// Random split like MATLAB `dividerand`: `round(val_fraction·n)` validation rows (at least one
/// when `val_fraction > 0` and `n ≥ 2`), the rest for training; ChaCha8 seeded by `seed`
/// (stream 1). `val_fraction` must lie in [0, 0.5].
pub fn split(n_samples: usize, val_fraction: f64, seed: u64) -> Result<Split> {
    if !(0.0..=0.5).contains(&val_fraction) {
        return Err(invalid(
            "val_fraction",
            val_fraction,
            "a fraction in [0, 0.5]",
        ));
    }
    if n_samples == 0 {
        return Err(invalid("n_samples", n_samples, "at least 1"));
    }
    let mut idx: Vec<usize> = (0..n_samples).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(crate::STREAM_SPLIT);
    idx.shuffle(&mut rng);
    let mut n_val = (val_fraction * n_samples as f64).round() as usize;
    if val_fraction > 0.0 && n_samples >= 2 {
        n_val = n_val.max(1);
    }
    n_val = n_val.min(n_samples - 1);
    let validation = idx[..n_val].to_vec();
    let train = idx[n_val..].to_vec();
    Ok(Split { train, validation })
}
