//! Extra training rows made from the clean ones — noisy copies of the signals, say — either
//! drawn once or drawn afresh every epoch.
//!
//! The trainer splits the clean rows into training and validation first and makes the extra
//! rows of each side from that side's rows alone, so a validation signal never has a copy among
//! the training rows (a split of the augmented rows would let validation see its own signals
//! with other noise, and early stopping would not notice over-fitting to them).

use crate::data::Dataset;
use crate::error::Result;

/// A source of extra rows made from a dataset's rows.
pub trait Augment: Sync + std::fmt::Debug {
    /// The extra rows, in raw (unscaled) units, made from the rows `rows` of `data`, in the
    /// draw `draw`. They must depend only on `(rows, draw)` and the augmentation itself, not on
    /// the thread count, so that runs and resumes repeat.
    fn extra_rows(&self, data: &Dataset, rows: &[usize], draw: u64) -> Result<Dataset>;

    /// Whether every epoch trains on a draw of its own (epoch `e`, 0-based, on draw `e`)
    /// rather than all of them on draw 0. Validation always uses draw 0.
    fn redraws_every_epoch(&self) -> bool;

    /// What identifies the augmentation in checkpoints: a resume with other extra rows is
    /// refused.
    fn identity(&self) -> String;

    /// How many times each clean row counts (1: once). An augmentation that would add exact
    /// copies of the clean rows says so here instead, and the trainer weighs the clean rows by
    /// it: the same training as with the copies, without their rows.
    fn clean_weight(&self) -> f64 {
        1.0
    }
}

/// The first `keep` rows of `first` followed by every row of `second` (the same widths), with
/// their weights when either has any.
pub(crate) fn join(first: &Dataset, keep: usize, second: &Dataset) -> Result<Dataset> {
    let (inputs, targets) = (keep * first.n_inputs(), keep * first.n_outputs());
    let mut x = Vec::with_capacity(inputs + second.inputs().len());
    x.extend_from_slice(&first.inputs()[..inputs]);
    x.extend_from_slice(second.inputs());
    let mut y = Vec::with_capacity(targets + second.targets().len());
    y.extend_from_slice(&first.targets()[..targets]);
    y.extend_from_slice(second.targets());
    let weights = (first.weights().is_some() || second.weights().is_some()).then(|| {
        let kept = (0..keep).map(|r| first.weight(r));
        kept.chain((0..second.n_samples()).map(|r| second.weight(r)))
            .collect()
    });
    Dataset::new(x, y, first.n_inputs(), first.n_outputs())?.with_weights(weights)
}
