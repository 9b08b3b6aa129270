//! Behaviour of the training loop and the trainers.

mod common;

use std::ops::ControlFlow;

use common::{train_quietly, weight_bits};
use ema_nn::kernels::par;
use ema_nn::train::{Lm, LoopSetup, run_loop};
use ema_nn::{
    AdamParams, Dataset, LbfgsParams, LmParams, LmSolve, Method, ModelMeta, Network, RunOptions,
    Shape, StopReason, TrainConfig, train,
};

fn lm_config(hidden: usize, epochs: usize) -> TrainConfig {
    TrainConfig {
        hidden,
        max_epochs: epochs,
        threads: 2,
        chunk_size: 64,
        ..TrainConfig::default()
    }
}

#[test]
fn lm_decreases_training_error_on_every_accepted_step() {
    let data = common::latent_dataset(300, 20, 1);
    let out = train_quietly(&lm_config(6, 25), &data);
    assert!(!out.history.is_empty());
    for w in out.history.windows(2) {
        assert!(
            w[1].train_mse < w[0].train_mse,
            "{} !< {}",
            w[1].train_mse,
            w[0].train_mse
        );
    }
    for r in &out.history {
        assert!(r.mu.is_some() && r.jtj_gflops.is_some() && r.grad_norm.is_finite());
    }
}

#[test]
fn curvature_from_every_signal_is_plain_lm_bit_for_bit() {
    let data = common::latent_dataset(300, 20, 1);
    let plain = train_quietly(&lm_config(6, 8), &data);
    let n_train = 285; // 95 % of 300
    for m in [n_train, n_train + 1, 10_000] {
        let mut c = lm_config(6, 8);
        c.method = Method::Lm(LmParams {
            curvature_samples: Some(m),
            ..LmParams::default()
        });
        let out = train_quietly(&c, &data);
        assert_eq!(weight_bits(&out), weight_bits(&plain), "M = {m}");
        assert!(
            out.history
                .iter()
                .all(|r| r.curvature_samples == Some(n_train))
        );
    }
}

#[test]
fn subsampled_lm_learns_in_both_forms_and_logs_its_subset() {
    // P = 6·21 + 5·7 = 161: 60 signals × 5 outputs are solved in the primal form, 20 in the dual.
    let data = common::latent_dataset(600, 20, 1);
    let plain = train_quietly(&lm_config(6, 15), &data);
    for m in [60, 20] {
        let mut c = lm_config(6, 15);
        c.method = Method::Lm(LmParams {
            curvature_samples: Some(m),
            jtj: ema_nn::JtjForm::Adaptive,
            ..LmParams::default()
        });
        let out = train_quietly(&c, &data);
        for w in out.history.windows(2) {
            assert!(w[1].train_mse < w[0].train_mse, "M = {m}");
        }
        assert!(out.history.iter().all(|r| r.curvature_samples == Some(m)));
        let first = out.history[0].train_mse;
        let last = out.history.last().unwrap().train_mse;
        assert!(last < 0.1 * first, "M = {m}: {first} -> {last}");
        // With a full-rank curvature (M·K ≥ P), within a small factor of full-curvature LM after
        // the same number of epochs; a rank-deficient one learns more slowly (measured: 10×).
        if m * 5 >= 161 {
            assert!(
                last < 5.0 * plain.history.last().unwrap().train_mse,
                "M = {m}: {last}"
            );
        }
    }
}

#[test]
fn conjugate_gradients_with_a_fresh_exact_factor_follow_trainlm() {
    // Refreshed every epoch from every signal, the preconditioner is the first trial's exact
    // factor; the later trials converge to 1e-10. The trajectory is trainlm's up to rounding.
    let data = common::latent_dataset(300, 20, 1);
    let plain = train_quietly(&lm_config(6, 10), &data);
    let mut c = lm_config(6, 10);
    c.method = Method::Lm(LmParams {
        solve: LmSolve::Pcg {
            tolerance: 1e-10,
            max_iterations: 200,
        },
        ..LmParams::default()
    });
    let cg = train_quietly(&c, &data);
    assert_eq!(cg.history.len(), plain.history.len());
    for (a, b) in cg.history.iter().zip(&plain.history) {
        assert_eq!(a.mu, b.mu, "epoch {}", a.epoch);
        let gap = (a.train_mse - b.train_mse).abs() / b.train_mse;
        assert!(
            gap < 1e-7,
            "epoch {}: {} vs {}",
            a.epoch,
            a.train_mse,
            b.train_mse
        );
        assert!(a.cg_iterations.is_some_and(|n| n >= 1));
    }
    assert!(plain.history.iter().all(|r| r.cg_iterations.is_none()));
}

#[test]
fn a_loose_tolerance_still_learns_with_one_factorisation_per_epoch() {
    let data = common::latent_dataset(600, 20, 1);
    let mut c = lm_config(6, 20);
    c.method = Method::Lm(LmParams {
        solve: LmSolve::Pcg {
            tolerance: 1e-2,
            max_iterations: 60,
        },
        ..LmParams::default()
    });
    let out = train_quietly(&c, &data);
    for w in out.history.windows(2) {
        assert!(w[1].train_mse < w[0].train_mse);
    }
    let first = out.history[0].train_mse;
    let last = out.history.last().unwrap().train_mse;
    assert!(last < 0.1 * first, "{first} -> {last}");
    let plain = train_quietly(&lm_config(6, 20), &data);
    assert!(last < 2.0 * plain.history.last().unwrap().train_mse);
    assert!(
        out.history
            .iter()
            .all(|r| r.cg_iterations.is_some_and(|n| n >= 1))
    );
}

#[test]
fn stops_at_max_epochs() {
    let data = common::latent_dataset(200, 10, 2);
    let mut c = lm_config(4, 3);
    c.val_fraction = 0.0;
    let out = train_quietly(&c, &data);
    assert_eq!(out.summary.stop_reason, StopReason::MaxEpochs);
    assert_eq!(out.summary.epochs, 3);
    assert_eq!(out.history.len(), 3);
}

#[test]
fn stops_on_min_grad() {
    let data = common::latent_dataset(200, 10, 3);
    let mut c = lm_config(4, 100);
    c.method = Method::Lm(LmParams {
        min_grad: 1e3,
        ..LmParams::default()
    });
    let out = train_quietly(&c, &data);
    assert_eq!(out.summary.stop_reason, StopReason::MinGrad);
    assert_eq!(out.summary.epochs, 0);
}

#[test]
fn stops_on_mu_max() {
    // A network that can interpolate 6 samples exactly: LM drives the error to round-off, then
    // every step fails and mu climbs past mu_max.
    let data = common::latent_dataset(6, 3, 4);
    let mut c = lm_config(6, 1000);
    c.val_fraction = 0.0;
    c.method = Method::Lm(LmParams {
        min_grad: 0.0,
        mu_max: 1e3,
        ..LmParams::default()
    });
    let out = train_quietly(&c, &data);
    assert_eq!(out.summary.stop_reason, StopReason::MuMax);
    assert!(out.summary.epochs < 1000);
}

/// Validation targets that disagree with training: early stopping must fire, and the returned
/// weights must be the best-validation ones.
#[test]
fn early_stopping_returns_best_validation_weights() {
    let train_set = common::latent_dataset(200, 10, 5);
    let val_targets: Vec<f64> = train_set.targets().iter().map(|t| 0.5 - 0.8 * t).collect();
    let val_set = Dataset::new(train_set.inputs().to_vec(), val_targets, 10, 5).unwrap();
    let shape = Shape::new(10, 5, 5).unwrap();
    let init = Network::nguyen_widrow(shape, 1).unwrap();
    let mut config = lm_config(5, 200);
    config.max_fail = 4;
    let fp = "test";
    let setup = LoopSetup {
        shape,
        train: &train_set,
        redraw: None,
        validation: Some(&val_set),
        init_params: init.params(),
        config: &config,
        data_fingerprint: fp,
    };
    let mut lm = Lm::new(LmParams::default());
    let out = run_loop(&mut lm, setup, &RunOptions::default(), &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(out.summary.stop_reason, StopReason::ValidationFail);
    let last = out.history.last().unwrap();
    assert_eq!(last.val_fail, 4);
    let best = Network::from_params(shape, out.best_params.clone()).unwrap();
    let y = best.forward_batch(val_set.inputs(), 1).unwrap();
    let best_val = y
        .iter()
        .zip(val_set.targets())
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / y.len() as f64;
    // The same weights' validation MSE, summed in another order (whole batch, one thread).
    let recorded = out.summary.val_mse.unwrap();
    assert!(
        (best_val - recorded).abs() <= 1e-12 * recorded,
        "{best_val} vs {recorded}"
    );
    let min_logged = out
        .history
        .iter()
        .filter_map(|r| r.val_mse)
        .fold(f64::INFINITY, f64::min);
    assert!(recorded <= min_logged);
    assert_ne!(out.best_params, out.last_params);
    if out.summary.best_epoch > 0 {
        assert_eq!(
            out.history[out.summary.best_epoch - 1].val_mse,
            Some(recorded)
        );
    }
}

#[test]
fn same_seed_same_threads_same_weights() {
    let data = common::latent_dataset(300, 12, 6);
    for method in [
        Method::Lm(LmParams::default()),
        Method::Adam(AdamParams::default()),
        Method::Lbfgs(LbfgsParams::default()),
    ] {
        let mut c = lm_config(5, 6);
        c.method = method;
        let a = train_quietly(&c, &data);
        let b = train_quietly(&c, &data);
        assert_eq!(weight_bits(&a), weight_bits(&b));
        c.seed = 99;
        let d = train_quietly(&c, &data);
        assert_ne!(weight_bits(&a), weight_bits(&d));
    }
}

/// Best linear least-squares fit `t ≈ A·[x; 1]` (normal equations, tiny ridge), its MSE on `val`.
fn linear_fit_mse(train: &Dataset, val: &Dataset) -> f64 {
    let (n_in, k) = (train.n_inputs(), train.n_outputs());
    let q = n_in + 1;
    let mut ata = vec![0.0; q * q];
    let mut atb = vec![0.0; q * k];
    for s in 0..train.n_samples() {
        let mut xt = train.input(s).to_vec();
        xt.push(1.0);
        for a in 0..q {
            for b in 0..q {
                ata[a * q + b] += xt[a] * xt[b];
            }
            for o in 0..k {
                atb[a * k + o] += xt[a] * train.target(s)[o];
            }
        }
    }
    let tr: f64 = (0..q).map(|a| ata[a * q + a]).sum::<f64>() / q as f64;
    for a in 0..q {
        ata[a * q + a] += 1e-10 * tr;
    }
    // Cholesky solve, column by column.
    let mut l = vec![0.0; q * q];
    for i in 0..q {
        for j in 0..=i {
            let mut s = ata[i * q + j];
            for m in 0..j {
                s -= l[i * q + m] * l[j * q + m];
            }
            l[i * q + j] = if i == j { s.sqrt() } else { s / l[j * q + j] };
        }
    }
    let mut coef = vec![0.0; q * k];
    for o in 0..k {
        let mut z = vec![0.0; q];
        for i in 0..q {
            let mut s = atb[i * k + o];
            for m in 0..i {
                s -= l[i * q + m] * z[m];
            }
            z[i] = s / l[i * q + i];
        }
        for i in (0..q).rev() {
            let mut s = z[i];
            for m in i + 1..q {
                s -= l[m * q + i] * coef[m * k + o];
            }
            coef[i * k + o] = s / l[i * q + i];
        }
    }
    let mut sse = 0.0;
    for s in 0..val.n_samples() {
        for o in 0..k {
            let mut y = coef[n_in * k + o];
            for (i, x) in val.input(s).iter().enumerate() {
                y += coef[i * k + o] * x;
            }
            sse += (y - val.target(s)[o]).powi(2);
        }
    }
    sse / (val.n_samples() * k) as f64
}

#[test]
fn lm_beats_linear_least_squares_by_100x() {
    let data = common::latent_dataset(800, 100, 7);
    let held_out = common::latent_dataset(200, 100, 8);
    let mut c = lm_config(12, 60);
    c.chunk_size = 256;
    let out = train_quietly(&c, &data);
    let pred = out.model.predict_batch(held_out.inputs(), 2).unwrap();
    let nn_mse = pred
        .iter()
        .zip(held_out.targets())
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / pred.len() as f64;
    let lin = linear_fit_mse(&data, &held_out);
    eprintln!(
        "nn {nn_mse:e}, linear {lin:e}, epochs {}, stop {:?}",
        out.summary.epochs, out.summary.stop_reason
    );
    assert!(nn_mse * 100.0 <= lin, "nn {nn_mse:e} vs linear {lin:e}");
}

#[test]
fn first_order_trainers_learn() {
    let data = common::latent_dataset(400, 20, 9);
    for method in [
        Method::Adam(AdamParams {
            lr: 3e-3,
            batch_size: 32,
            ..AdamParams::default()
        }),
        Method::Lbfgs(LbfgsParams::default()),
    ] {
        let mut c = lm_config(8, 60);
        c.method = method;
        c.max_fail = 60;
        let out = train_quietly(&c, &data);
        let first = out.history.first().unwrap().train_mse;
        assert!(
            out.summary.train_mse < 0.2 * first,
            "{} vs {first}",
            out.summary.train_mse
        );
    }
}

#[test]
fn invalid_hyperparameters_are_rejected_with_names() {
    let data = common::latent_dataset(20, 4, 1);
    let mut c = lm_config(3, 5);
    c.method = Method::Lm(LmParams {
        mu_inc: 0.5,
        ..LmParams::default()
    });
    let err = train(
        &c,
        &data,
        ModelMeta::default(),
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err();
    assert!(err.to_string().contains("mu_inc"), "{err}");
    for (solve, name) in [
        (
            LmSolve::Pcg {
                tolerance: 0.0,
                max_iterations: 10,
            },
            "solve.tolerance",
        ),
        (
            LmSolve::Pcg {
                tolerance: 1e-2,
                max_iterations: 0,
            },
            "solve.max_iterations",
        ),
    ] {
        let mut c = lm_config(3, 5);
        c.method = Method::Lm(LmParams {
            solve,
            ..LmParams::default()
        });
        assert!(go_err(&c, &data).contains(name), "{name}");
    }
    let mut c = lm_config(0, 5);
    c.val_fraction = 0.05;
    assert!(go_err(&c, &data).contains("hidden"));
    let mut c = lm_config(3, 5);
    c.val_fraction = 0.9;
    assert!(go_err(&c, &data).contains("val_fraction"));
    let _ = par(1);
}

fn go_err(c: &TrainConfig, data: &Dataset) -> String {
    train(
        c,
        data,
        ModelMeta::default(),
        &RunOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err()
    .to_string()
}

#[test]
fn weight_decay_shrinks_the_weights_and_zero_is_plain_lm() {
    let data = common::latent_dataset(300, 20, 11);
    let with_decay = |weight_decay: f64| {
        let mut c = lm_config(8, 15);
        c.val_fraction = 0.0;
        c.method = Method::Lm(LmParams {
            weight_decay,
            ..LmParams::default()
        });
        train_quietly(&c, &data)
    };
    let norm = |out: &ema_nn::TrainOutput| {
        out.model
            .network
            .params()
            .iter()
            .map(|w| w * w)
            .sum::<f64>()
    };
    let plain = train_quietly(
        &TrainConfig {
            val_fraction: 0.0,
            ..lm_config(8, 15)
        },
        &data,
    );
    let zero = with_decay(0.0);
    assert_eq!(zero.model.network.params(), plain.model.network.params());
    let decayed = with_decay(1.0);
    assert!(
        norm(&decayed) < 0.9 * norm(&plain),
        "‖w‖² {} with decay vs {} without",
        norm(&decayed),
        norm(&plain)
    );
    assert!(decayed.summary.train_mse >= plain.summary.train_mse);
}

#[test]
fn input_pca_trains_on_fewer_inputs_and_saves_a_network_on_the_raw_ones() {
    // 20 inputs that are smooth functions of two latent variables: a handful of principal axes
    // carry nearly all their variance.
    let data = common::latent_dataset(300, 20, 4);
    let plain = train_quietly(&lm_config(6, 15), &data);
    let config = TrainConfig {
        input_pca: Some(1e-4),
        ..lm_config(6, 15)
    };
    let reduced = train_quietly(&config, &data);
    let info = reduced.model.training.as_ref().unwrap().input_pca.clone();
    let info = info.expect("the model records its input processing");
    assert!(info.components < 20 && info.components >= 2, "{info:?}");
    assert_eq!(info.of_inputs, 20);
    assert!(info.kept_variance > 0.999 && info.kept_variance <= 1.0 + 1e-12);
    // Saved on the raw inputs, so it predicts from raw signals like any model…
    assert_eq!(reduced.model.network.shape().n_in, 20);
    // …and it learned about as well as the plain network on the same raw data.
    let raw_mse = |model: &ema_nn::Model| {
        let y = model.predict_batch(data.inputs(), 1).unwrap();
        y.iter()
            .zip(data.targets())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            / y.len() as f64
    };
    let (mse, mse_plain) = (raw_mse(&reduced.model), raw_mse(&plain.model));
    assert!(mse < 3.0 * mse_plain, "PCA {mse} against plain {mse_plain}");
    let first = reduced.history.first().unwrap().train_mse;
    assert!(reduced.history.last().unwrap().train_mse < 0.1 * first);
    // A fraction outside (0, 1) is refused by name.
    let bad = TrainConfig {
        input_pca: Some(1.0),
        ..lm_config(6, 1)
    };
    let err = go_err(&bad, &data);
    assert!(err.contains("input_pca"), "{err}");
}

#[test]
fn balanced_errors_trade_the_other_outputs_for_the_one_given_a_small_scale() {
    // Three neurons cannot fit five targets: where the capacity goes is the trainer's choice.
    let data = common::latent_dataset(400, 20, 2);
    let rmse_per_output = |model: &ema_nn::Model| {
        let y = model.predict_batch(data.inputs(), 1).unwrap();
        let mut sums = [0.0; 5];
        for (row, t) in y.chunks_exact(5).zip(data.targets().chunks_exact(5)) {
            for j in 0..5 {
                sums[j] += (row[j] - t[j]).powi(2);
            }
        }
        sums.map(|s| (s / data.n_samples() as f64).sqrt())
    };
    let plain = train_quietly(&lm_config(3, 30), &data);
    let config = TrainConfig {
        error_scales: Some(vec![1.0, 1.0, 1.0, 1.0, 0.01]),
        ..lm_config(3, 30)
    };
    let balanced = train_quietly(&config, &data);
    let (p, b) = (
        rmse_per_output(&plain.model),
        rmse_per_output(&balanced.model),
    );
    // Saved as an ordinary model of the raw targets: its errors are in their units, the one
    // weighed most is fitted better and the others pay for it.
    assert!(b[4] < 0.5 * p[4], "balanced {b:?} against plain {p:?}");
    assert!(b[..4].iter().sum::<f64>() > p[..4].iter().sum::<f64>());
    let recorded = &balanced.model.training.as_ref().unwrap().config;
    assert_eq!(recorded.error_scales, config.error_scales);
    // One scale per output, each finite and positive.
    for bad in [vec![1.0; 4], vec![1.0, 1.0, 1.0, 1.0, 0.0], vec![]] {
        let config = TrainConfig {
            error_scales: Some(bad.clone()),
            ..lm_config(3, 1)
        };
        let err = go_err(&config, &data);
        assert!(err.contains("error_scales"), "{bad:?}: {err}");
    }
}
