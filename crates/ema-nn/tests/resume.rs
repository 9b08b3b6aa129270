//! Checkpoints, logs and resume.

mod common;

use std::ops::ControlFlow;

use common::weight_bits;
use ema_nn::{
    AdamParams, EpochRecord, LbfgsParams, LmParams, LmSolve, Method, ModelMeta, RunOptions,
    StopReason, TrainConfig, train,
};

#[test]
fn resumed_run_matches_uninterrupted_run() {
    let data = common::latent_dataset(250, 12, 3);
    // P = 5·13 + 5·6 = 95: curvature from 40 signals (200 rows) is solved in the primal form,
    // from 15 (75 rows) in the dual one.
    let subsampled = |m| {
        Method::Lm(LmParams {
            curvature_samples: Some(m),
            jtj: ema_nn::JtjForm::Adaptive,
            ..LmParams::default()
        })
    };
    let conjugate_gradients = |m| {
        Method::Lm(LmParams {
            curvature_samples: m,
            solve: LmSolve::PCG,
            ..LmParams::default()
        })
    };
    for method in [
        Method::Lm(LmParams::default()),
        subsampled(40),
        subsampled(15),
        conjugate_gradients(None),
        conjugate_gradients(Some(40)),
        Method::Adam(AdamParams::default()),
        Method::Lbfgs(LbfgsParams::default()),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let config = TrainConfig {
            hidden: 5,
            max_epochs: 8,
            max_fail: 100,
            threads: 2,
            chunk_size: 50,
            method,
            ..TrainConfig::default()
        };
        let straight = train(
            &config,
            &data,
            ModelMeta::default(),
            &RunOptions::default(),
            &mut |_| ControlFlow::Continue(()),
        )
        .unwrap();
        let opts = RunOptions {
            log_path: Some(dir.path().join("log.jsonl")),
            checkpoint_path: Some(dir.path().join("ckpt.json")),
            resume: true,
        };
        // First session: interrupted after epoch 3.
        let first = train(
            &config,
            &data,
            ModelMeta::default(),
            &opts,
            &mut |r: &EpochRecord| {
                if r.epoch == 3 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            },
        )
        .unwrap();
        assert_eq!(first.summary.stop_reason, StopReason::Interrupted);
        assert!(!first.resumed);
        let second = train(&config, &data, ModelMeta::default(), &opts, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert!(second.resumed);
        assert_eq!(second.summary.epochs, straight.summary.epochs);
        assert_eq!(
            weight_bits(&second),
            weight_bits(&straight),
            "{}",
            config.method.name()
        );
        assert_eq!(second.summary.train_mse, straight.summary.train_mse);
        // The log holds every epoch exactly once.
        let log = std::fs::read_to_string(dir.path().join("log.jsonl")).unwrap();
        let epochs: Vec<usize> = log
            .lines()
            .map(|l| serde_json::from_str::<EpochRecord>(l).unwrap().epoch)
            .collect();
        assert_eq!(epochs, (1..=straight.summary.epochs).collect::<Vec<_>>());
        assert_eq!(second.history.len(), straight.history.len());
        for (a, b) in second.history.iter().zip(&straight.history) {
            assert_eq!(a.train_mse, b.train_mse);
            assert_eq!(a.val_mse, b.val_mse);
        }
    }
}

#[test]
fn checkpoint_of_another_run_is_rejected() {
    let data = common::latent_dataset(100, 6, 3);
    let dir = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        log_path: None,
        checkpoint_path: Some(dir.path().join("ckpt.json")),
        resume: true,
    };
    let config = TrainConfig {
        hidden: 3,
        max_epochs: 2,
        threads: 1,
        ..TrainConfig::default()
    };
    train(&config, &data, ModelMeta::default(), &opts, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let other = TrainConfig {
        seed: 5,
        ..config.clone()
    };
    let err = train(&other, &data, ModelMeta::default(), &opts, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap_err();
    assert!(
        matches!(err, ema_nn::NnError::CheckpointMismatch { .. }),
        "{err}"
    );
    // Garbage checkpoint: a clear JSON error, not a panic.
    std::fs::write(dir.path().join("ckpt.json"), b"{ not json").unwrap();
    let err = train(&config, &data, ModelMeta::default(), &opts, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap_err();
    assert!(matches!(err, ema_nn::NnError::Json { .. }), "{err}");
    // More epochs on resume is allowed.
    let opts2 = RunOptions {
        resume: false,
        ..opts.clone()
    };
    train(&config, &data, ModelMeta::default(), &opts2, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let longer = TrainConfig {
        max_epochs: 4,
        ..config
    };
    let out = train(&longer, &data, ModelMeta::default(), &opts, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert!(out.resumed);
    assert!(out.summary.epochs >= 2);
}

#[test]
fn resuming_adam_with_another_epoch_count_is_refused() {
    // The cosine schedule's rate at epoch e depends on max_epochs: continuing a run with another
    // count would silently follow another schedule.
    let data = common::latent_dataset(100, 6, 3);
    let dir = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        log_path: None,
        checkpoint_path: Some(dir.path().join("ckpt.json")),
        resume: true,
    };
    let config = TrainConfig {
        hidden: 3,
        max_epochs: 2,
        threads: 1,
        method: Method::Adam(AdamParams::default()),
        ..TrainConfig::default()
    };
    let run = |config: &TrainConfig| {
        train(config, &data, ModelMeta::default(), &opts, &mut |_| {
            ControlFlow::Continue(())
        })
    };
    run(&config).unwrap();
    let longer = TrainConfig {
        max_epochs: 4,
        ..config.clone()
    };
    let err = run(&longer).unwrap_err();
    assert!(
        matches!(err, ema_nn::NnError::CheckpointMismatch { .. })
            && err.to_string().contains("max_epochs"),
        "{err}"
    );
    assert!(run(&config).unwrap().resumed);
}

#[test]
fn the_thread_count_bounds_the_whole_training() {
    let data = common::latent_dataset(100, 6, 3);
    for threads in [1, 2] {
        let config = TrainConfig {
            hidden: 3,
            max_epochs: 2,
            threads,
            ..TrainConfig::default()
        };
        let mut seen = Vec::new();
        train(
            &config,
            &data,
            ModelMeta::default(),
            &RunOptions::default(),
            &mut |_| {
                seen.push(rayon::current_num_threads());
                ControlFlow::Continue(())
            },
        )
        .unwrap();
        assert!(
            !seen.is_empty() && seen.iter().all(|&n| n == threads),
            "{seen:?}"
        );
    }
}

#[test]
fn a_finished_run_resumed_ends_where_it_ended() {
    // A run killed after its last checkpoint but before its model was written is rerun with
    // resume: it must end as the uninterrupted run did, with the same epochs and reason, also
    // when the trainer's own rule stopped it after a step (Adam's min_grad) and when validation
    // stopped it at the very last epoch.
    let data = common::latent_dataset(100, 6, 3);
    let run = |config: &TrainConfig, resume: bool, dir: &std::path::Path| {
        let opts = RunOptions {
            log_path: Some(dir.join("log.jsonl")),
            checkpoint_path: Some(dir.join("ckpt.json")),
            resume,
        };
        train(config, &data, ModelMeta::default(), &opts, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap()
    };
    let adam = TrainConfig {
        hidden: 3,
        max_epochs: 5,
        threads: 1,
        method: Method::Adam(AdamParams {
            min_grad: 1e9,
            ..AdamParams::default()
        }),
        ..TrainConfig::default()
    };
    // Validation stops a fast constant-rate Adam; then the same run with exactly that many
    // epochs stops on validation at its last epoch.
    let noisy = TrainConfig {
        hidden: 3,
        max_epochs: 200,
        max_fail: 1,
        threads: 1,
        method: Method::Adam(AdamParams {
            lr: 0.05,
            schedule: ema_nn::LrSchedule::Constant,
            ..AdamParams::default()
        }),
        ..TrainConfig::default()
    };
    let probe = run(&noisy, false, tempfile::tempdir().unwrap().path());
    assert_eq!(probe.summary.stop_reason, StopReason::ValidationFail);
    let last_epoch = TrainConfig {
        max_epochs: probe.summary.epochs,
        ..noisy
    };
    for (config, reason, epochs) in [
        (adam, StopReason::MinGrad, 1),
        (last_epoch, StopReason::ValidationFail, probe.summary.epochs),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let straight = run(&config, false, dir.path());
        assert_eq!(straight.summary.stop_reason, reason);
        assert_eq!(straight.summary.epochs, epochs);
        let again = run(&config, true, dir.path());
        assert!(again.resumed);
        assert_eq!(again.summary.stop_reason, reason);
        assert_eq!(again.summary.epochs, epochs);
        assert_eq!(again.summary.best_epoch, straight.summary.best_epoch);
        assert_eq!(
            again.model.network.params(),
            straight.model.network.params()
        );
        assert_eq!(again.history, straight.history);
    }
}
