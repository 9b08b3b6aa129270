//! LM's damped step by preconditioned conjugate gradients on the exact Gauss–Newton system.
//!
//! A Cholesky of the P × P damped JᵀJ costs as much as a JᵀJ itself (P = 8,485 at N = 80), and
//! trainlm pays for one per damping trial, every epoch. The product `JᵀJ·v` over every training
//! signal, by contrast, costs about two gradient passes ([`GaussNewton::apply`]), without
//! forming J. So the step `(JᵀJ + ν·I)·δ = b` is solved by conjugate gradients, preconditioned by
//! the Cholesky factor of a JᵀJ built at an earlier epoch (possibly from a subset of signals):
//! while the weights move little that factor stays close to the system's inverse and CG needs a
//! handful of products; when it needs more, LM builds and factorises a fresh JᵀJ. Built at the
//! current weights and damping from every signal, the factor is exact and CG ends after one
//! iteration with trainlm's step.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatRef, Par};

use crate::data::Dataset;
use crate::kernels::{ChunkBuf, Rows, cm, cm_mut, scatter_grad, w2aug};
use crate::network::Shape;

/// Every training signal's activations at one parameter vector, and `v ↦ JᵀJ·v` there.
#[derive(Debug)]
pub(crate) struct GaussNewton {
    shape: Shape,
    chunks: Vec<(usize, ChunkBuf)>,
    /// `D ∘ (X̃·b1ᵀ)` of one chunk, `c × N`.
    v: Vec<f64>,
    gh: Vec<f64>,
    go: Vec<f64>,
}

impl GaussNewton {
    /// Buffers for `n_rows` signals in chunks of `chunk`.
    pub(crate) fn new(shape: Shape, n_rows: usize, chunk: usize) -> Self {
        let chunk = chunk.clamp(1, n_rows.max(1));
        let chunks = (0..n_rows)
            .step_by(chunk)
            .map(|k0| {
                let c = chunk.min(n_rows - k0);
                (c, ChunkBuf::new(shape, c))
            })
            .collect();
        Self {
            shape,
            chunks,
            v: vec![0.0; chunk * shape.n_hidden],
            gh: vec![0.0; shape.n_hidden_params()],
            go: vec![0.0; shape.n_out * (shape.n_hidden + 1)],
        }
    }

    /// Runs every row of `data` forward at `params` and keeps the activations for
    /// [`GaussNewton::apply`]. Returns the SSE, and the gradient `Jᵀe` in `grad`.
    pub(crate) fn linearize(
        &mut self,
        params: &[f64],
        data: &Dataset,
        par: Par,
        grad: &mut [f64],
    ) -> f64 {
        let s = self.shape;
        self.gh.fill(0.0);
        self.go.fill(0.0);
        let mut sse = 0.0;
        let mut k0 = 0;
        for (c, buf) in &mut self.chunks {
            sse += buf.forward(s, params, data, Rows::All, k0, *c, true, par);
            buf.backward(s, params, *c, par);
            buf.add_grad(s, *c, &mut self.gh, &mut self.go, par);
            k0 += *c;
        }
        scatter_grad(s, &self.gh, &self.go, grad);
        sse
    }

    /// `out = JᵀJ·v` at the parameters of the last [`GaussNewton::linearize`] (`params`).
    pub(crate) fn apply(&mut self, params: &[f64], v: &[f64], out: &mut [f64], par: Par) {
        let s = self.shape;
        let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
        let v1 = MatRef::from_row_major_slice(&v[..s.n_hidden_params()], n, n_in + 1);
        let v2 = MatRef::from_row_major_slice(&v[s.n_hidden_params()..], k, n + 1);
        let w2 = w2aug(s, params).subcols(0, n);
        self.gh.fill(0.0);
        self.go.fill(0.0);
        for (c, buf) in &mut self.chunks {
            let c = *c;
            // J·v: the hidden pre-activations move by X̃·v1ᵀ, the hidden outputs by D ∘ that.
            let dz = cm_mut(&mut self.v, c, n);
            matmul(
                dz,
                Accum::Replace,
                cm(&buf.xt, c, n_in + 1),
                v1.transpose(),
                1.0,
                par,
            );
            for (x, d) in self.v[..c * n].iter_mut().zip(&buf.d[..c * n]) {
                *x *= d;
            }
            let jv = cm_mut(&mut buf.y, c, k);
            matmul(
                jv,
                Accum::Replace,
                cm(&buf.ht, c, n + 1),
                v2.transpose(),
                1.0,
                par,
            );
            let jv = cm_mut(&mut buf.y, c, k);
            matmul(jv, Accum::Add, cm(&self.v, c, n), w2.transpose(), 1.0, par);
            // Jᵀ(J·v): backpropagating J·v as if it were the errors.
            buf.backward(s, params, c, par);
            buf.add_grad(s, c, &mut self.gh, &mut self.go, par);
        }
        scatter_grad(s, &self.gh, &self.go, out);
    }
}

/// The vectors of one conjugate-gradient solve, kept between solves.
#[derive(Debug, Default)]
pub(crate) struct CgVectors {
    pub(crate) r: Vec<f64>,
    pub(crate) z: Vec<f64>,
    pub(crate) p: Vec<f64>,
    pub(crate) q: Vec<f64>,
}

/// How a conjugate-gradient solve ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CgReport {
    /// Products with the system matrix.
    pub(crate) iterations: usize,
    /// The residual's size relative to the right-hand side's at the end, both in the
    /// preconditioner's inverse norm: `√(rᵀM⁻¹r / bᵀM⁻¹b)`. With `M ≈ A` that is the error's
    /// relative size in the A-norm (the plain residual would overstate progress along
    /// directions of small curvature, where an ill-conditioned system's error hides).
    pub(crate) relative_residual: f64,
}

/// Solves `A·x = b` by preconditioned conjugate gradients from `x = 0`, stopping when the
/// relative residual ([`CgReport::relative_residual`]) is at most `tolerance` or after
/// `max_iterations` products. `apply(p, q)` sets
/// `q = A·p`; `precondition(z)` replaces `z` by `M⁻¹·z`. `A` and `M` must be symmetric positive
/// definite.
pub(crate) fn conjugate_gradients(
    mut apply: impl FnMut(&[f64], &mut [f64]),
    mut precondition: impl FnMut(&mut [f64]),
    b: &[f64],
    x: &mut Vec<f64>,
    tolerance: f64,
    max_iterations: usize,
    w: &mut CgVectors,
) -> CgReport {
    let dim = b.len();
    x.clear();
    x.resize(dim, 0.0);
    w.r.clear();
    w.r.extend_from_slice(b);
    w.q.resize(dim, 0.0);
    w.z.clone_from(&w.r);
    precondition(&mut w.z);
    w.p.clone_from(&w.z);
    let rz0 = dot(&w.r, &w.z);
    let mut rz = rz0;
    let mut report = CgReport {
        iterations: 0,
        relative_residual: if rz0 > 0.0 { 1.0 } else { 0.0 },
    };
    while rz > 0.0 && report.iterations < max_iterations {
        apply(&w.p, &mut w.q);
        report.iterations += 1;
        let curvature = dot(&w.p, &w.q);
        let positive = |x: f64| x > 0.0; // false for NaN too
        if !positive(curvature) || !positive(rz) {
            break; // breakdown (rounding): keep the iterate so far
        }
        let alpha = rz / curvature;
        for ((x, r), (p, q)) in x.iter_mut().zip(&mut w.r).zip(w.p.iter().zip(&w.q)) {
            *x += alpha * p;
            *r -= alpha * q;
        }
        w.z.clone_from(&w.r);
        precondition(&mut w.z);
        let rz_next = dot(&w.r, &w.z);
        report.relative_residual = (rz_next.max(0.0) / rz0).sqrt();
        if report.relative_residual <= tolerance {
            break;
        }
        let beta = rz_next / rz;
        rz = rz_next;
        for (p, z) in w.p.iter_mut().zip(&w.z) {
            *p = z + beta * *p;
        }
    }
    report
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{JtjForm, JtjWorkspace, par, sse_grad};
    use crate::network::Network;

    #[test]
    fn the_product_is_jtj_times_v() {
        let data = crate::bench::synthetic_dataset(230, 7, 3, 2).unwrap();
        let shape = Shape::new(7, 5, 3).unwrap();
        let net = Network::nguyen_widrow(shape, 4).unwrap();
        let p = shape.n_params();
        let mut gn = GaussNewton::new(shape, data.n_samples(), 64);
        let mut grad = vec![0.0; p];
        let sse = gn.linearize(net.params(), &data, par(1), &mut grad);
        let mut ws = JtjWorkspace::new(shape, JtjForm::Structured, 64);
        let stats = ws.build(JtjForm::Structured, net.params(), &data, par(1));
        assert!((sse - stats.sse).abs() <= 1e-12 * stats.sse);
        let mut reference_grad = vec![0.0; p];
        sse_grad(
            shape,
            net.params(),
            &data,
            Rows::All,
            50,
            par(1),
            &mut reference_grad,
        );
        for (a, b) in grad.iter().zip(&reference_grad) {
            assert!((a - b).abs() <= 1e-10 * b.abs().max(1.0));
        }
        let v: Vec<f64> = (0..p).map(|i| ((i * 37 % 11) as f64 - 5.0) / 7.0).collect();
        let mut out = vec![0.0; p];
        gn.apply(net.params(), &v, &mut out, par(2));
        // The lower triangle of the structured JᵀJ, symmetrised.
        let at = |r: usize, c: usize| {
            let (r, c) = if r >= c { (r, c) } else { (c, r) };
            ws.jtj[c * p + r]
        };
        for (r, got) in out.iter().enumerate() {
            let want: f64 = (0..p).map(|c| at(r, c) * v[c]).sum();
            let scale: f64 = (0..p).map(|c| (at(r, c) * v[c]).abs()).sum();
            assert!((got - want).abs() <= 1e-10 * scale.max(1e-300), "row {r}");
        }
    }

    #[test]
    fn conjugate_gradients_solve_spd_systems() {
        // A = tridiag(−1, 4, −1), b = 1: CG converges; an exact preconditioner takes one step.
        let n = 40;
        let apply = |p: &[f64], q: &mut [f64]| {
            for i in 0..n {
                let left = if i > 0 { p[i - 1] } else { 0.0 };
                let right = if i + 1 < n { p[i + 1] } else { 0.0 };
                q[i] = 4.0 * p[i] - left - right;
            }
        };
        let b = vec![1.0; n];
        let mut x = Vec::new();
        let mut w = CgVectors::default();
        let plain = conjugate_gradients(apply, |_| {}, &b, &mut x, 1e-12, 100, &mut w);
        assert!(plain.relative_residual <= 1e-12, "{plain:?}");
        assert!(plain.iterations > 1 && plain.iterations < n);
        let mut ax = vec![0.0; n];
        apply(&x, &mut ax);
        assert!(ax.iter().zip(&b).all(|(a, b)| (a - b).abs() < 1e-10));
        // Preconditioned by the exact inverse (the solution scaled back): one iteration.
        let solution = x.clone();
        let exact = |z: &mut [f64]| {
            // z is a multiple of b in the first call; M⁻¹·b = solution.
            let scale = z[0];
            z.iter_mut()
                .zip(&solution)
                .for_each(|(z, s)| *z = s * scale);
        };
        let one = conjugate_gradients(apply, exact, &b, &mut x, 1e-10, 100, &mut w);
        assert_eq!(one.iterations, 1);
        assert!(one.relative_residual <= 1e-10);
        // A cap on the iterations is honoured.
        let capped = conjugate_gradients(apply, |_| {}, &b, &mut x, 0.0, 3, &mut w);
        assert_eq!(capped.iterations, 3);
        assert!(capped.relative_residual > 0.0 && capped.relative_residual < 1.0);
    }
}
