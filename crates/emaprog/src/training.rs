//! Training a network on a database file: the glue between the dataset reader and `ema-nn`,
//! shared by `emaprog train` and `emaprog reproduce`.

use crate::dataset::{Dataset, DatasetError, Manifest};
use crate::folder_lock::{FolderLock, LockError};
use crate::network::{DataIdentity, NoiseAugmentation};
use ema_nn::{EpochRecord, ModelMeta, NnError, RunOptions, TrainConfig, TrainOutput};
use ema_sim::K_NAMES;
use std::ops::ControlFlow;
use std::path::Path;

/// File names inside a model folder besides the model itself.
pub const LOG_FILE: &str = "train.log.jsonl";
/// The per-epoch checkpoint that `--resume` continues from.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";

/// Why training could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The database could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The trainer refused the data or the configuration, or failed.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// A noise augmentation out of range.
    #[error("{value}: {allowed}")]
    Augmentation {
        /// The levels and copies given.
        value: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// The output folder could not be made, or another run is writing into it.
    #[error(transparent)]
    Folder(#[from] LockError),
}

/// The identity of a database as a model records it.
pub fn data_identity(dataset: &Dataset, sha256: &str) -> DataIdentity {
    let meta = dataset.metadata();
    let faults = meta.design.faults();
    DataIdentity {
        model_version: meta.model_version.clone(),
        params_hash: meta.params_hash.clone(),
        params: meta.params.clone(),
        command: meta.command.clone(),
        sampling: meta.sampling,
        channels: meta.channels.clone(),
        design: serde_json::from_str(&meta.design.to_json()).unwrap_or(serde_json::Value::Null),
        faults: faults.iter().map(|&i| K_NAMES[i].to_string()).collect(),
        lo: meta.design.lo().to_vec(),
        hi: meta.design.hi().to_vec(),
        seed: meta.seed,
        rows: dataset.rows() as u64,
        dataset_sha256: sha256.to_string(),
        code_version: meta.code_version.clone(),
        noise_augmentation: None,
    }
}

/// Most noisy rows an augmentation may add per clean row (levels × copies).
pub const MAX_NOISY_COPIES: usize = 64;

impl NoiseAugmentation {
    /// Checks levels and copies.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad =
            |value: String, allowed: &'static str| Err(TrainError::Augmentation { value, allowed });
        if self.percents.iter().all(|p| *p == 0.0)
            || self
                .percents
                .iter()
                .any(|p| !(p.is_finite() && *p >= 0.0 && *p <= 100.0))
        {
            return bad(
                format!("noise levels {:?}", self.percents),
                "each a % in [0, 100], at least one above 0 (0: the clean signals count once more)",
            );
        }
        let noisy_rows_per_row = self.copies.checked_mul(self.percents.len());
        if self.copies == 0 || noisy_rows_per_row.is_none_or(|n| n > MAX_NOISY_COPIES) {
            return bad(
                format!("{} copies of {} levels", self.copies, self.percents.len()),
                "at least 1 copy, at most 64 noisy rows per clean row in all",
            );
        }
        Ok(())
    }
}

/// The noisy copies of a database's rows, as the trainer draws them ([`ema_nn::augment`]).
#[derive(Debug)]
pub struct NoisyCopies<'a> {
    /// Levels, copies, seed and whether every epoch draws afresh.
    pub noise: &'a NoiseAugmentation,
    /// Channels per signal, each `samples` long, one after the other (then the noise level, if
    /// the network reads it).
    pub channels: usize,
    /// Samples per channel.
    pub samples: usize,
}

impl ema_nn::augment::Augment for NoisyCopies<'_> {
    /// Level after level and copy after copy, every row of `rows` with Gaussian noise of that
    /// level's % of each channel's RMS. The noise of (level ℓ, copy c, dataset row r, channel h)
    /// in draw d is the stream (((d·levels + ℓ)·copies + c)·rows + r)·channels + h of the seed,
    /// so it is the same whatever the thread count or the split. Levels of 0 add no rows: they
    /// weigh the clean rows ([`Self::clean_weight`]).
    fn extra_rows(
        &self,
        data: &ema_nn::Dataset,
        rows: &[usize],
        draw: u64,
    ) -> ema_nn::Result<ema_nn::Dataset> {
        use rayon::prelude::*;
        let noise = self.noise;
        let (width, all_rows) = (data.n_inputs(), data.n_samples() as u64);
        let blocks = noise.percents.len() * noise.copies;
        // Level 0's copies would be the clean rows again: the trainer weighs those instead.
        let noisy_blocks: Vec<usize> = (0..blocks)
            .filter(|block| noise.percents[block / noise.copies] > 0.0)
            .collect();
        let mut inputs = vec![0.0; noisy_blocks.len() * rows.len() * width];
        inputs
            .par_chunks_mut(width)
            .enumerate()
            .for_each(|(i, noisy)| {
                let (block, r) = (noisy_blocks[i / rows.len()], rows[i % rows.len()]);
                let percent = noise.percents[block / noise.copies];
                noisy.copy_from_slice(data.input(r));
                let (signal, level) = noisy.split_at_mut(self.channels * self.samples);
                let row_stream = (draw * blocks as u64 + block as u64) * all_rows + r as u64;
                for (h, channel) in signal.chunks_mut(self.samples).enumerate() {
                    let std = percent / 100.0 * ema_sim::rms(channel);
                    let stream = row_stream * self.channels as u64 + h as u64;
                    ema_sim::add_measurement_noise(channel, std, noise.seed, stream);
                }
                // The level input, when the network has one (the clean rows carry 0).
                level.fill(percent);
            });
        let targets: Vec<f64> = noisy_blocks
            .iter()
            .flat_map(|_| rows.iter().flat_map(|&r| data.target(r)))
            .copied()
            .collect();
        ema_nn::Dataset::new(inputs, targets, width, data.n_outputs())
    }

    fn redraws_every_epoch(&self) -> bool {
        self.noise.every_epoch
    }

    fn identity(&self) -> String {
        serde_json::to_string(self.noise).unwrap_or_default()
    }

    /// Once, and once more for every copy at level 0.
    fn clean_weight(&self) -> f64 {
        let clean_levels = self.noise.percents.iter().filter(|p| **p == 0.0).count();
        (1 + clean_levels * self.noise.copies) as f64
    }
}

/// The network's input rows: the signals, each followed by a noise level of 0 when the network
/// reads the level (the noisy copies carry theirs).
fn network_inputs(signals: &[f64], width: usize, level_input: bool) -> Vec<f64> {
    if !level_input {
        return signals.to_vec();
    }
    signals
        .chunks(width)
        .flat_map(|signal| signal.iter().copied().chain([0.0]))
        .collect()
}

/// Trains `config` on the database at `data` and writes the model, its log and checkpoints to
/// `out`. `observer` sees every epoch (progress displays); it may stop the run.
pub fn train_on_file(
    data: &Path,
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput, TrainError> {
    let (dataset, sha256) = open_database(data)?;
    train_on_dataset(&dataset, &sha256, config, out, resume, observer)
}

/// A database and the SHA-256 its manifest records.
pub fn open_database(path: &Path) -> Result<(Dataset, String), TrainError> {
    Ok((Dataset::open(path)?, Manifest::read(path)?.sha256))
}

/// Like [`train_on_file`] with the database already in memory.
pub fn train_on_dataset(
    dataset: &Dataset,
    sha256: &str,
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput, TrainError> {
    train_with_noise(dataset, sha256, config, None, out, resume, observer)
}

/// Like [`train_on_dataset`], on the clean rows and the noisy copies `noise` adds (recorded in
/// the model's data identity).
pub fn train_with_noise(
    dataset: &Dataset,
    sha256: &str,
    config: &TrainConfig,
    noise: Option<&NoiseAugmentation>,
    out: &Path,
    resume: bool,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> Result<TrainOutput, TrainError> {
    // Held until the model is saved: a second run on `out` is refused meanwhile.
    let _lock = FolderLock::acquire(out)?;
    let mut identity = data_identity(dataset, sha256);
    let faults = dataset.chosen_faults().len();
    if let Some(noise) = noise {
        noise.validate()?;
        if noise.level_input && config.input_pca.is_some() {
            return Err(TrainError::Augmentation {
                value: "a noise-level input with input PCA".into(),
                allowed: "one or the other (the principal axes would mix the level into the signal)",
            });
        }
        identity.noise_augmentation = Some(noise.clone());
    }
    let level_input = noise.is_some_and(|noise| noise.level_input);
    let data = ema_nn::Dataset::new(
        network_inputs(dataset.signals(), dataset.signal_width(), level_input),
        dataset.k_chosen(),
        dataset.signal_width() + usize::from(level_input),
        faults,
    )?;
    let copies = noise.map(|noise| NoisyCopies {
        noise,
        channels: dataset.channels().len(),
        samples: dataset.n_samples(),
    });
    let meta = ModelMeta {
        output_names: identity.faults.clone(),
        data_identity: serde_json::to_value(&identity).unwrap_or(serde_json::Value::Null),
    };
    let options = RunOptions {
        log_path: Some(out.join(LOG_FILE)),
        checkpoint_path: Some(out.join(CHECKPOINT_FILE)),
        resume,
    };
    let augment = copies.as_ref().map(|c| c as &dyn ema_nn::augment::Augment);
    let output = ema_nn::train_augmented(config, &data, augment, meta, &options, observer)?;
    output.model.save(out)?;
    Ok(output)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noisy_copies_follow_their_rows_level_by_level_whatever_the_split_and_threads() {
        use ema_nn::augment::Augment;
        let samples = 400;
        let signals: Vec<f64> = (0..2 * samples)
            .map(|i| (i as f64 * 0.01).sin() + 2.0)
            .collect();
        let data = ema_nn::Dataset::new(signals.clone(), vec![0.1, 0.2], samples, 1).unwrap();
        let noise = NoiseAugmentation {
            percents: vec![1.0, 5.0],
            copies: 2,
            seed: 9,
            every_epoch: false,
            level_input: false,
        };
        noise.validate().unwrap();
        let copies = NoisyCopies {
            noise: &noise,
            channels: 1,
            samples,
        };
        let extra = copies.extra_rows(&data, &[0, 1], 0).unwrap();
        assert_eq!(extra.n_samples(), 8);
        assert_eq!(extra.targets(), [0.1, 0.2].repeat(4));
        // Row 0 of each block of two rows: level 1 % twice, then 5 % twice, each its own noise.
        let rms0 = ema_sim::rms(&signals[..samples]);
        for (row, percent) in [(0, 1.0), (2, 1.0), (4, 5.0), (6, 5.0)] {
            let noisy = extra.input(row);
            let std = (noisy
                .iter()
                .zip(&signals[..samples])
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / samples as f64)
                .sqrt();
            assert!(
                (std / (percent / 100.0 * rms0) - 1.0).abs() < 0.15,
                "row {row}: {std}"
            );
        }
        assert_ne!(extra.input(0), extra.input(2));
        // A row's copies do not depend on which other rows are asked for (the split) ...
        let row1 = copies.extra_rows(&data, &[1], 0).unwrap();
        for block in 0..4 {
            assert_eq!(row1.input(block), extra.input(2 * block + 1));
        }
        // ... nor on the threads; another draw is other noise.
        let single = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let again = single.install(|| copies.extra_rows(&data, &[0, 1], 0).unwrap());
        assert_eq!(again, extra);
        let redrawn = copies.extra_rows(&data, &[0, 1], 1).unwrap();
        assert_ne!(redrawn.input(0), extra.input(0));
    }

    #[test]
    fn a_level_input_carries_0_on_the_clean_rows_and_the_level_on_the_copies() {
        use ema_nn::augment::Augment;
        let samples = 50;
        let signal: Vec<f64> = (0..samples).map(|i| (i as f64 * 0.3).cos() + 3.0).collect();
        let rows = network_inputs(&[signal.clone(), signal.clone()].concat(), samples, true);
        assert_eq!(rows.len(), 2 * (samples + 1));
        assert_eq!(&rows[..samples], signal.as_slice());
        assert_eq!((rows[samples], rows[2 * samples + 1]), (0.0, 0.0));
        let data = ema_nn::Dataset::new(rows, vec![0.4, 0.6], samples + 1, 1).unwrap();
        let noise = NoiseAugmentation {
            percents: vec![0.5, 2.0],
            copies: 1,
            seed: 3,
            every_epoch: false,
            level_input: true,
        };
        let copies = NoisyCopies {
            noise: &noise,
            channels: 1,
            samples,
        };
        let extra = copies.extra_rows(&data, &[0, 1], 0).unwrap();
        for (row, percent) in [(0, 0.5), (1, 0.5), (2, 2.0), (3, 2.0)] {
            let (noisy, level) = extra.input(row).split_at(samples);
            assert_eq!(level, [percent], "row {row}");
            assert_ne!(noisy, signal.as_slice(), "row {row} has its noise");
        }
        // The level is not noise's to touch, and the signal's noise does not see the level: the
        // same copies as without the level input.
        let plain = ema_nn::Dataset::new(
            [signal.clone(), signal].concat(),
            vec![0.4, 0.6],
            samples,
            1,
        )
        .unwrap();
        let without = NoisyCopies {
            noise: &NoiseAugmentation {
                level_input: false,
                ..noise.clone()
            },
            channels: 1,
            samples,
        }
        .extra_rows(&plain, &[0, 1], 0)
        .unwrap();
        for row in 0..4 {
            assert_eq!(&extra.input(row)[..samples], without.input(row));
        }
        // Levels of 0 add no rows but weigh the clean ones: once more per copy.
        let weighing = NoiseAugmentation {
            percents: vec![0.0, 0.0, 2.0],
            ..noise.clone()
        };
        let weighed = NoisyCopies {
            noise: &weighing,
            channels: 1,
            samples,
        };
        let extra = weighed.extra_rows(&data, &[0, 1], 0).unwrap();
        assert_eq!(extra.n_samples(), 2 * noise.copies);
        assert_eq!(weighed.clean_weight(), (1 + 2 * noise.copies) as f64);
        for row in 0..extra.n_samples() {
            assert_eq!(extra.input(row)[samples], 2.0);
            assert_ne!(
                &extra.input(row)[..samples],
                &data.input(row % 2)[..samples]
            );
        }
    }

    #[test]
    fn an_augmentation_out_of_range_is_refused() {
        let bad = |percents: Vec<f64>, copies| {
            NoiseAugmentation {
                percents,
                copies,
                seed: 0,
                every_epoch: false,
                level_input: false,
            }
            .validate()
            .unwrap_err()
            .to_string()
        };
        assert!(bad(vec![], 1).contains("at least one above 0"));
        assert!(bad(vec![0.0, 0.0], 1).contains("at least one above 0"));
        assert!(bad(vec![-1.0], 1).contains("[0, 100]"));
        assert!(bad(vec![1.0], 0).contains("at least 1 copy"));
        assert!(bad(vec![1.0; 8], 9).contains("at most 64"));
        // A count whose product with the levels overflows is refused, not a panic.
        assert!(bad(vec![1.0; 2], usize::MAX).contains("at most 64"));
    }
}
