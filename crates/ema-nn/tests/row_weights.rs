//! Row weights: a row of weight w trains as w copies of it would.

mod common;

use common::train_quietly;

use std::ops::ControlFlow;

use ema_nn::augment::Augment;
use ema_nn::kernels::par;
use ema_nn::{
    Dataset, JtjForm, JtjWorkspace, LbfgsParams, LmParams, LmSolve, Method, ModelMeta, Network,
    RunOptions, Shape, TrainConfig, TrainOutput, train_augmented,
};

/// Row `r` of `data` repeated `weights[r]` times.
fn duplicated(data: &Dataset, weights: &[usize]) -> Dataset {
    let rows: Vec<usize> = (0..data.n_samples())
        .flat_map(|r| std::iter::repeat_n(r, weights[r]))
        .collect();
    data.select(&rows)
}

fn weighted(data: &Dataset, weights: &[usize]) -> Dataset {
    let w = weights.iter().map(|&w| w as f64).collect();
    data.clone().with_weights(Some(w)).unwrap()
}

fn max_relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    diff / scale
}

#[test]
fn weighted_rows_build_the_jtj_gradient_and_error_of_their_copies() {
    let data = common::random_dataset(37, 6, 3, 4);
    let weights: Vec<usize> = (0..37).map(|r| 1 + r % 4).collect();
    let (copies, weighed) = (duplicated(&data, &weights), weighted(&data, &weights));
    assert_eq!(weighed.total_weight(), copies.n_samples() as f64);
    let shape = Shape::new(6, 5, 3).unwrap();
    let net = Network::nguyen_widrow(shape, 2).unwrap();
    for form in [JtjForm::Structured, JtjForm::Textbook] {
        let mut a = JtjWorkspace::new(shape, form, 16);
        let mut b = JtjWorkspace::new(shape, form, 16);
        let sa = a.build(form, net.params(), &weighed, par(2));
        let sb = b.build(form, net.params(), &copies, par(2));
        assert!((sa.sse - sb.sse).abs() <= 1e-12 * sb.sse, "{form:?}");
        assert!(
            max_relative_difference(&a.grad, &b.grad) <= 1e-12,
            "{form:?}"
        );
        let p = shape.n_params();
        let lower = |m: &[f64]| -> Vec<f64> {
            (0..p)
                .flat_map(|c| (c..p).map(move |r| (c, r)))
                .map(|(c, r)| m[c * p + r])
                .collect()
        };
        let diff = max_relative_difference(&lower(&a.jtj), &lower(&b.jtj));
        assert!(diff <= 1e-12, "{form:?}: JᵀJ relative difference {diff}");
    }
}

fn no_validation(method: Method, epochs: usize) -> TrainConfig {
    TrainConfig {
        hidden: 6,
        max_epochs: epochs,
        val_fraction: 0.0,
        threads: 2,
        chunk_size: 32,
        method,
        ..TrainConfig::default()
    }
}

fn assert_same_training(a: &TrainOutput, b: &TrainOutput, what: &str) {
    assert_eq!(a.history.len(), b.history.len(), "{what}");
    for (x, y) in a.history.iter().zip(&b.history) {
        let close = |u: f64, v: f64| (u - v).abs() <= 1e-7 * v.abs();
        assert!(close(x.train_mse, y.train_mse), "{what}: {x:?} / {y:?}");
        if let (Some(u), Some(v)) = (x.val_mse, y.val_mse) {
            assert!(close(u, v), "{what}: {x:?} / {y:?}");
        }
    }
    let diff = max_relative_difference(a.model.network.params(), b.model.network.params());
    assert!(diff <= 1e-6, "{what}: weights differ by {diff}");
}

#[test]
fn training_on_weighted_rows_follows_training_on_their_copies() {
    let data = common::latent_dataset(60, 8, 5);
    let weights: Vec<usize> = (0..60).map(|r| 1 + (r * 7) % 3).collect();
    let (copies, weighed) = (duplicated(&data, &weights), weighted(&data, &weights));
    let pcg = LmParams {
        solve: LmSolve::PCG,
        ..LmParams::default()
    };
    let decay = LmParams {
        weight_decay: 1e-2,
        ..LmParams::default()
    };
    for (what, method) in [
        ("lm", Method::Lm(LmParams::default())),
        ("lm, pcg", Method::Lm(pcg)),
        ("lm, weight decay", Method::Lm(decay)),
        ("lbfgs", Method::Lbfgs(LbfgsParams::default())),
    ] {
        let config = no_validation(method, 5);
        assert_same_training(
            &train_quietly(&config, &weighed),
            &train_quietly(&config, &copies),
            what,
        );
    }
}

/// Deterministic jittered copies of the rows, after `clean_copies` exact copies of them — or,
/// with `weigh`, with the clean rows weighed by those copies instead.
#[derive(Debug)]
struct CleanAndJittered {
    clean_copies: usize,
    weigh: bool,
}

impl Augment for CleanAndJittered {
    fn extra_rows(&self, data: &Dataset, rows: &[usize], _draw: u64) -> ema_nn::Result<Dataset> {
        let exact = if self.weigh { 0 } else { self.clean_copies };
        let (mut inputs, mut targets) = (Vec::new(), Vec::new());
        for _ in 0..exact {
            for &r in rows {
                inputs.extend_from_slice(data.input(r));
                targets.extend_from_slice(data.target(r));
            }
        }
        for &r in rows {
            let phase = r as f64 * 0.61;
            let jitter = |(j, x): (usize, &f64)| x + 0.03 * (phase + j as f64).sin();
            inputs.extend(data.input(r).iter().enumerate().map(jitter));
            targets.extend_from_slice(data.target(r));
        }
        Dataset::new(inputs, targets, data.n_inputs(), data.n_outputs())
    }

    fn redraws_every_epoch(&self) -> bool {
        false
    }

    fn identity(&self) -> String {
        format!("clean {} weigh {}", self.clean_copies, self.weigh)
    }

    fn clean_weight(&self) -> f64 {
        if self.weigh {
            (1 + self.clean_copies) as f64
        } else {
            1.0
        }
    }
}

#[test]
fn an_augmentation_that_weighs_the_clean_rows_trains_as_one_that_copies_them() {
    let data = common::latent_dataset(120, 10, 8);
    for input_pca in [None, Some(0.999)] {
        let config = TrainConfig {
            val_fraction: 0.2,
            max_fail: 100,
            input_pca,
            ..no_validation(Method::Lm(LmParams::default()), 6)
        };
        let run = |weigh| {
            let augment = CleanAndJittered {
                clean_copies: 3,
                weigh,
            };
            train_augmented(
                &config,
                &data,
                Some(&augment),
                ModelMeta::default(),
                &RunOptions::default(),
                &mut |_| ControlFlow::Continue(()),
            )
            .unwrap()
        };
        let (weighed, copied) = (run(true), run(false));
        assert!(weighed.history.iter().all(|r| r.val_mse.is_some()));
        assert_same_training(&weighed, &copied, &format!("input_pca {input_pca:?}"));
    }
}

#[test]
fn bad_row_weights_are_refused_and_weights_change_the_fingerprint() {
    let data = common::random_dataset(4, 2, 1, 1);
    for (weights, says) in [
        (vec![1.0; 3], "row weights"),
        (vec![1.0, 0.0, 1.0, 1.0], "finite and positive"),
        (vec![1.0, f64::NAN, 1.0, 1.0], "finite and positive"),
        (vec![1.0, -2.0, 1.0, 1.0], "finite and positive"),
    ] {
        let err = data.clone().with_weights(Some(weights)).unwrap_err();
        assert!(err.to_string().contains(says), "{err}");
    }
    let weighed = data.clone().with_weights(Some(vec![2.0; 4])).unwrap();
    assert_ne!(weighed.fingerprint(), data.fingerprint());
    let unweighed = weighed.with_weights(None).unwrap();
    assert_eq!(unweighed.fingerprint(), data.fingerprint());
}
