//! JᵀJ (structured vs textbook), the gradient, and the LM linear solve.

mod common;

use ema_nn::kernels::par;
use ema_nn::{JtjForm, JtjWorkspace, Network, Shape};

fn sse(net: &Network, data: &ema_nn::Dataset) -> f64 {
    let y = net.forward_batch(data.inputs(), 1).unwrap();
    y.iter()
        .zip(data.targets())
        .map(|(a, b)| (a - b) * (a - b))
        .sum()
}

#[test]
fn structured_matches_textbook() {
    for (n_in, hidden, n_out, n, chunk) in [(7, 5, 3, 53, 16), (4, 3, 1, 20, 7), (12, 6, 5, 40, 64)]
    {
        let data = common::random_dataset(n, n_in, n_out, 3);
        let shape = Shape::new(n_in, hidden, n_out).unwrap();
        let net = Network::nguyen_widrow(shape, 11).unwrap();
        let p = shape.n_params();
        let mut a = JtjWorkspace::new(shape, JtjForm::Structured, chunk);
        let mut b = JtjWorkspace::new(shape, JtjForm::Textbook, chunk);
        let sa = a.build(JtjForm::Structured, net.params(), &data, par(2));
        let sb = b.build(JtjForm::Textbook, net.params(), &data, par(2));
        assert!((sa.sse - sb.sse).abs() <= 1e-12 * sb.sse);
        let mut max_diff = 0.0f64;
        let mut max_val = 0.0f64;
        for c in 0..p {
            for r in c..p {
                max_diff = max_diff.max((a.jtj[c * p + r] - b.jtj[c * p + r]).abs());
                max_val = max_val.max(b.jtj[c * p + r].abs());
            }
        }
        assert!(
            max_diff <= 1e-10 * max_val,
            "JᵀJ rel diff {}",
            max_diff / max_val
        );
        let gmax = b.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        for (x, y) in a.grad.iter().zip(&b.grad) {
            assert!((x - y).abs() <= 1e-10 * gmax);
        }
        // The textbook form does K× the structured form's flops and more.
        assert!(sb.flops > sa.flops);
    }
}

#[test]
fn structured_is_independent_of_chunking_and_threads() {
    let data = common::random_dataset(45, 6, 2, 5);
    let shape = Shape::new(6, 4, 2).unwrap();
    let net = Network::nguyen_widrow(shape, 2).unwrap();
    let mut a = JtjWorkspace::new(shape, JtjForm::Structured, 45);
    let mut b = JtjWorkspace::new(shape, JtjForm::Structured, 4);
    a.build(JtjForm::Structured, net.params(), &data, par(1));
    b.build(JtjForm::Structured, net.params(), &data, par(2));
    let m = a.jtj.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (x, y) in a.jtj.iter().zip(&b.jtj) {
        assert!((x - y).abs() <= 1e-12 * m);
    }
}

#[test]
fn a_reused_workspace_starts_each_build_afresh() {
    // The f64 form keeps its sums between builds; an earlier build, f32 or f64, must not leak
    // into the next one.
    let data = common::random_dataset(40, 6, 3, 9);
    let shape = Shape::new(6, 5, 3).unwrap();
    let first = Network::nguyen_widrow(shape, 3).unwrap();
    let second = Network::nguyen_widrow(shape, 4).unwrap();
    let mut fresh = JtjWorkspace::new(shape, JtjForm::Adaptive, 16);
    fresh.build(JtjForm::Structured, second.params(), &data, par(2));
    let mut reused = JtjWorkspace::new(shape, JtjForm::Adaptive, 16);
    reused.build(JtjForm::Structured, first.params(), &data, par(2));
    reused.build(JtjForm::StructuredMixed, first.params(), &data, par(2));
    reused.build(JtjForm::Structured, second.params(), &data, par(2));
    assert_eq!(fresh.jtj, reused.jtj);
}

#[test]
fn gradient_matches_finite_differences() {
    let data = common::random_dataset(30, 5, 3, 8);
    let shape = Shape::new(5, 4, 3).unwrap();
    let net = Network::nguyen_widrow(shape, 4).unwrap();
    let mut ws = JtjWorkspace::new(shape, JtjForm::Structured, 8);
    let stats = ws.build(JtjForm::Structured, net.params(), &data, par(1));
    assert!((stats.sse - sse(&net, &data)).abs() < 1e-12 * stats.sse);
    let h = 1e-6;
    for i in 0..shape.n_params() {
        let mut p = net.params().to_vec();
        p[i] += h;
        let plus = sse(&Network::from_params(shape, p.clone()).unwrap(), &data);
        p[i] -= 2.0 * h;
        let minus = sse(&Network::from_params(shape, p).unwrap(), &data);
        // grad = Jᵀe is the gradient of ½·SSE.
        let fd = 0.25 * (plus - minus) / h;
        assert!(
            (fd - ws.grad[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
            "param {i}: fd {fd} vs {}",
            ws.grad[i]
        );
    }
}

#[test]
fn jacobian_products_match_finite_differences() {
    // Diagonal of JᵀJ = Σ (∂y/∂θ_i)², checked against finite differences of the outputs.
    let data = common::random_dataset(10, 3, 2, 1);
    let shape = Shape::new(3, 3, 2).unwrap();
    let net = Network::nguyen_widrow(shape, 9).unwrap();
    let p = shape.n_params();
    let mut ws = JtjWorkspace::new(shape, JtjForm::Structured, 3);
    ws.build(JtjForm::Structured, net.params(), &data, par(1));
    let h = 1e-6;
    for i in 0..p {
        let mut q = net.params().to_vec();
        q[i] += h;
        let yp = Network::from_params(shape, q.clone())
            .unwrap()
            .forward_batch(data.inputs(), 1)
            .unwrap();
        q[i] -= 2.0 * h;
        let ym = Network::from_params(shape, q)
            .unwrap()
            .forward_batch(data.inputs(), 1)
            .unwrap();
        let d: f64 = yp
            .iter()
            .zip(&ym)
            .map(|(a, b)| ((a - b) / (2.0 * h)).powi(2))
            .sum();
        assert!(
            (d - ws.jtj[i * p + i]).abs() <= 1e-6 * (1.0 + d),
            "diag {i}"
        );
    }
}

#[test]
fn mixed_precision_structured_is_close() {
    let data = common::random_dataset(60, 9, 3, 4);
    let shape = Shape::new(9, 6, 3).unwrap();
    let net = Network::nguyen_widrow(shape, 5).unwrap();
    let p = shape.n_params();
    let mut a = JtjWorkspace::new(shape, JtjForm::StructuredMixed, 16);
    let mut b = JtjWorkspace::new(shape, JtjForm::Textbook, 16);
    a.build(JtjForm::StructuredMixed, net.params(), &data, par(2));
    b.build(JtjForm::Textbook, net.params(), &data, par(2));
    let m = b.jtj.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for c in 0..p {
        for r in c..p {
            assert!((a.jtj[c * p + r] - b.jtj[c * p + r]).abs() <= 1e-5 * m);
        }
    }
    assert_eq!(a.grad.len(), b.grad.len());
}

#[test]
fn the_f32_rounding_estimate_tracks_the_true_error() {
    // The adaptive precision rule trusts f32 JᵀJ only where mu is 10× this estimate: check it
    // against the spectral norm of J32 − J64 (hidden block, power iteration).
    let data = common::random_dataset(3000, 100, 4, 8);
    let shape = Shape::new(100, 20, 4).unwrap();
    let net = Network::nguyen_widrow(shape, 2).unwrap();
    let (p, ph) = (shape.n_params(), shape.n_hidden_params());
    let mut exact = JtjWorkspace::new(shape, JtjForm::Structured, 1024);
    let mut rounded = JtjWorkspace::new(shape, JtjForm::StructuredMixed, 1024);
    let stats = exact.build(JtjForm::Structured, net.params(), &data, par(2));
    let mixed = rounded.build(JtjForm::StructuredMixed, net.params(), &data, par(2));
    assert_eq!(
        stats.f32_rounding, mixed.f32_rounding,
        "the estimate is form-independent"
    );
    let diff = |r: usize, c: usize| {
        let (r, c) = if r >= c { (r, c) } else { (c, r) };
        rounded.jtj[c * p + r] - exact.jtj[c * p + r]
    };
    let mut v: Vec<f64> = (0..ph).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect();
    let mut norm = 0.0;
    for _ in 0..40 {
        let len = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= len);
        v = (0..ph)
            .map(|r| (0..ph).map(|c| diff(r, c) * v[c]).sum())
            .collect();
        norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    }
    // Never below half the true norm (mu ≥ 10× the estimate then still swamps the rounding 5×).
    // It is conservative on uniform random inputs (8.6× here) and close on the simple case's
    // databases (1.0–1.4×, `examples/jtj_rounding.rs`).
    let ratio = stats.f32_rounding / norm;
    assert!((0.5..=20.0).contains(&ratio), "estimate / true = {ratio}");
}
