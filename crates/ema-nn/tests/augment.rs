//! Training on extra rows made from the clean ones, drawn once or every epoch.

mod common;

use std::ops::ControlFlow;
use std::sync::Mutex;

use common::weight_bits;
use ema_nn::augment::Augment;
use ema_nn::{
    AdamParams, Dataset, EpochRecord, LbfgsParams, LmParams, Method, ModelMeta, RunOptions,
    TrainConfig, TrainOutput, train_augmented,
};

/// One copy of every row with a deterministic jitter of its own per (row, draw), recording
/// which rows and draws the trainer asked for.
#[derive(Debug)]
struct Jitter {
    every_epoch: bool,
    asked: Mutex<Vec<(Vec<usize>, u64)>>,
}

impl Jitter {
    fn new(every_epoch: bool) -> Self {
        Self {
            every_epoch,
            asked: Mutex::new(Vec::new()),
        }
    }
}

impl Augment for Jitter {
    fn extra_rows(&self, data: &Dataset, rows: &[usize], draw: u64) -> ema_nn::Result<Dataset> {
        self.asked.lock().unwrap().push((rows.to_vec(), draw));
        let mut inputs = Vec::new();
        let mut targets = Vec::new();
        for &r in rows {
            let phase = (r as f64) * 0.37 + (draw as f64) * 1.91;
            inputs.extend(
                data.input(r)
                    .iter()
                    .enumerate()
                    .map(|(j, x)| x + 0.02 * (phase + j as f64).sin()),
            );
            targets.extend_from_slice(data.target(r));
        }
        Dataset::new(inputs, targets, data.n_inputs(), data.n_outputs())
    }

    fn redraws_every_epoch(&self) -> bool {
        self.every_epoch
    }

    fn identity(&self) -> String {
        format!("jitter every_epoch={}", self.every_epoch)
    }
}

fn config(method: Method, epochs: usize) -> TrainConfig {
    TrainConfig {
        hidden: 5,
        max_epochs: epochs,
        max_fail: 100,
        threads: 2,
        chunk_size: 50,
        method,
        ..TrainConfig::default()
    }
}

fn run(
    config: &TrainConfig,
    data: &Dataset,
    augment: &Jitter,
    options: &RunOptions,
    observer: &mut (dyn FnMut(&EpochRecord) -> ControlFlow<()> + Send),
) -> ema_nn::Result<TrainOutput> {
    train_augmented(
        config,
        data,
        Some(augment),
        ModelMeta::default(),
        options,
        observer,
    )
}

#[test]
fn validation_signals_get_copies_of_their_own_and_redraws_follow_the_epochs() {
    let data = common::latent_dataset(200, 12, 3);
    let lm = Method::Lm(LmParams::default());
    let once = Jitter::new(false);
    let fixed = run(
        &config(lm.clone(), 4),
        &data,
        &once,
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    // Drawn once: the training rows, then the validation rows, both draw 0; the two sides are
    // disjoint and cover every row, so no validation signal has a copy in training.
    let asked = once.asked.lock().unwrap().clone();
    assert_eq!(asked.len(), 2, "{asked:?}");
    let (train_rows, validation_rows) = (&asked[0].0, &asked[1].0);
    assert!(asked.iter().all(|(_, draw)| *draw == 0));
    assert!(train_rows.iter().all(|r| !validation_rows.contains(r)));
    assert_eq!(train_rows.len() + validation_rows.len(), 200);

    let fresh = Jitter::new(true);
    let redrawn = run(
        &config(lm, 4),
        &data,
        &fresh,
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    // Every later epoch asks for the training rows again, in its own draw.
    let asked = fresh.asked.lock().unwrap().clone();
    let draws: Vec<u64> = asked.iter().map(|(_, d)| *d).collect();
    assert_eq!(draws, [0, 0, 1, 2, 3]);
    assert!(asked[2..].iter().all(|(rows, _)| rows == train_rows));
    assert_eq!(&asked[1].0, validation_rows);
    assert_eq!(redrawn.summary.epochs, 4);
    assert_ne!(weight_bits(&redrawn), weight_bits(&fixed));
}

#[test]
fn a_run_on_redrawn_rows_resumes_to_the_uninterrupted_weights() {
    let data = common::latent_dataset(250, 12, 3);
    let lm = Method::Lm(LmParams::default());
    for (method, input_pca) in [
        (lm.clone(), None),
        (lm, Some(0.999)),
        (
            Method::Lm(LmParams {
                curvature_samples: Some(40),
                ..LmParams::default()
            }),
            None,
        ),
        (Method::Adam(AdamParams::default()), None),
    ] {
        let config = TrainConfig {
            input_pca,
            ..config(method, 7)
        };
        let augment = Jitter::new(true);
        let straight = run(
            &config,
            &data,
            &augment,
            &RunOptions::default(),
            &mut |_| ControlFlow::Continue(()),
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let options = RunOptions {
            log_path: Some(dir.path().join("log.jsonl")),
            checkpoint_path: Some(dir.path().join("ckpt.json")),
            resume: true,
        };
        run(&config, &data, &augment, &options, &mut |r| {
            if r.epoch == 3 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
        let resumed = run(&config, &data, &augment, &options, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert!(resumed.resumed);
        assert_eq!(
            weight_bits(&resumed),
            weight_bits(&straight),
            "{}",
            config.method.name()
        );
        // Other extra rows are another run: its checkpoint is refused.
        let once = Jitter::new(false);
        let refused = run(&config, &data, &once, &options, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap_err()
        .to_string();
        assert!(
            refused.contains("configuration or training data differ"),
            "{refused}"
        );
    }
}

#[test]
fn lbfgs_refuses_rows_redrawn_every_epoch() {
    let data = common::latent_dataset(50, 4, 2);
    let config = config(Method::Lbfgs(LbfgsParams::default()), 3);
    let err = run(
        &config,
        &data,
        &Jitter::new(true),
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("lm or adam"), "{err}");
    // Drawn once, L-BFGS trains as on any data.
    run(
        &config,
        &data,
        &Jitter::new(false),
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
}
