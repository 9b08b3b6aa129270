//! A Kronecker-factored preconditioner of the Gauss–Newton system, built in one pass over the
//! signals' activations instead of a P × P JᵀJ and its Cholesky factor.
//!
//! JᵀJ of a one-hidden-layer network has two big diagonal blocks. The output block is exactly
//! `I_K ⊗ H̃ᵀH̃` (every output sees the same hidden activations). The hidden block is
//! `Σ_s M_s ⊗ x̃_s·x̃_sᵀ` with `M_s = D_s·W2ᵀW2·D_s`, a sum of Kronecker products; K-FAC
//! approximates it by one Kronecker product, whose eigenbasis `U ⊗ V` (U of `Σ_s M_s`, V of
//! `X̃ᵀX̃`) is cheap. Here, as in EK-FAC (George et al. 2018), the eigenvalues in that basis are
//! not the products of the factors' but the block's exact diagonal there,
//! `Σ_s ‖W2·D_s·u_a‖²·(v_bᵀx̃_s)²`, which one more pass computes. The damped inverse of the
//! approximation is then a rotation, a division and a rotation back, for any damping: the
//! preconditioner is built once an epoch and serves every damping trial. The hidden–output
//! coupling is left out; conjugate gradients on the exact system ([`super::pcg`]) make up for
//! what the approximation misses.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};

use crate::kernels::{cm, w2aug};
use crate::network::Shape;
use crate::train::pcg::GaussNewton;

/// The preconditioner at one linearisation point: apply with [`Kronecker::apply`].
#[derive(Debug)]
pub(crate) struct Kronecker {
    shape: Shape,
    /// Eigenvectors of `Σ_s M_s` (N × N).
    u: Mat<f64>,
    /// Eigenvectors of `X̃ᵀX̃` ((n_in + 1)²).
    v: Mat<f64>,
    /// The hidden block's diagonal in the basis `u_a ⊗ v_b`, N × (n_in + 1).
    diag: Mat<f64>,
    /// Eigenvectors and eigenvalues of `H̃ᵀH̃` ((N + 1)²): the output block's for every output.
    w: Mat<f64>,
    w_values: Vec<f64>,
}

impl Kronecker {
    /// Builds the preconditioner from the activations `gn` holds (its last linearisation, at
    /// `params`). `None` when an eigendecomposition fails (non-finite activations).
    pub(crate) fn build(shape: Shape, params: &[f64], gn: &GaussNewton, par: Par) -> Option<Self> {
        let (n_in, n, k) = (shape.n_in, shape.n_hidden, shape.n_out);
        let mut xtx = Mat::<f64>::zeros(n_in + 1, n_in + 1);
        let mut dtd = Mat::<f64>::zeros(n, n);
        let mut hth = Mat::<f64>::zeros(n + 1, n + 1);
        for (c, buf) in gn.chunks() {
            let xt = cm(&buf.xt, c, n_in + 1);
            let d = cm(&buf.d, c, n);
            let ht = cm(&buf.ht, c, n + 1);
            matmul(xtx.as_mut(), Accum::Add, xt.transpose(), xt, 1.0, par);
            matmul(dtd.as_mut(), Accum::Add, d.transpose(), d, 1.0, par);
            matmul(hth.as_mut(), Accum::Add, ht.transpose(), ht, 1.0, par);
        }
        let w2 = w2aug(shape, params).subcols(0, n);
        let a = w2.transpose() * w2;
        let neurons = Mat::from_fn(n, n, |i, j| a[(i, j)] * dtd[(i, j)]);
        let u = eigenvectors(neurons.as_ref())?.0;
        let v = eigenvectors(xtx.as_ref())?.0;
        let (w, w_values) = eigenvectors(hth.as_ref())?;
        // u scaled by each output's weights: D_s·diag(w2_o)·U's rows are W2_o·D_s·u_a's terms.
        let u_by_output: Vec<Mat<f64>> = (0..k)
            .map(|o| Mat::from_fn(n, n, |j, a| w2[(o, j)] * u[(j, a)]))
            .collect();
        let mut diag = Mat::<f64>::zeros(n, n_in + 1);
        for (c, buf) in gn.chunks() {
            let xt = cm(&buf.xt, c, n_in + 1);
            let d = cm(&buf.d, c, n);
            let mut r = xt * &v;
            r.as_mut()
                .col_iter_mut()
                .for_each(|col| col.iter_mut().for_each(|x| *x *= *x));
            let mut q = Mat::<f64>::zeros(c, n);
            for u_o in &u_by_output {
                let b = d * u_o;
                q.as_mut()
                    .col_iter_mut()
                    .zip(b.col_iter())
                    .for_each(|(q, b)| q.iter_mut().zip(b.iter()).for_each(|(q, b)| *q += b * b));
            }
            matmul(
                diag.as_mut(),
                Accum::Add,
                q.transpose(),
                r.as_ref(),
                1.0,
                par,
            );
        }
        Some(Self {
            shape,
            u,
            v,
            diag,
            w,
            w_values,
        })
    }

    /// Replaces `z` by the approximation's damped inverse times `z`, `(G̃ + nu·I)⁻¹·z`.
    pub(crate) fn apply(&self, z: &mut [f64], nu: f64) {
        let s = self.shape;
        let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
        let (hidden, output) = z.split_at_mut(s.n_hidden_params());
        let zh = MatRef::from_row_major_slice(hidden, n, n_in + 1);
        let mut t = self.u.transpose() * zh * &self.v;
        for b in 0..=n_in {
            for a in 0..n {
                t[(a, b)] /= self.diag[(a, b)] + nu;
            }
        }
        let back = &self.u * t * self.v.transpose();
        copy_into(
            back.as_ref(),
            MatMut::from_row_major_slice_mut(hidden, n, n_in + 1),
        );
        let zo = MatRef::from_row_major_slice(output, k, n + 1);
        let mut t = zo * &self.w;
        for (j, value) in self.w_values.iter().enumerate() {
            let scale = 1.0 / (value.max(0.0) + nu);
            t.col_mut(j).iter_mut().for_each(|x| *x *= scale);
        }
        let back = t * self.w.transpose();
        copy_into(
            back.as_ref(),
            MatMut::from_row_major_slice_mut(output, k, n + 1),
        );
    }
}

/// The eigenvectors (as columns) and eigenvalues of the symmetric `m`.
fn eigenvectors(m: MatRef<'_, f64>) -> Option<(Mat<f64>, Vec<f64>)> {
    let eigen = m.self_adjoint_eigen(Side::Lower).ok()?;
    let values = eigen.S().column_vector();
    let values: Vec<f64> = (0..m.nrows()).map(|i| values[i]).collect();
    values
        .iter()
        .all(|v| v.is_finite())
        .then(|| (eigen.U().to_owned(), values))
}

fn copy_into(from: MatRef<'_, f64>, mut to: MatMut<'_, f64>) {
    for j in 0..from.ncols() {
        for i in 0..from.nrows() {
            to[(i, j)] = from[(i, j)];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{JtjForm, JtjWorkspace, par};
    use crate::network::Network;

    /// The structured JᵀJ of `shape` at `net` on `data`, as a dense symmetric matrix.
    fn dense_jtj(shape: Shape, net: &Network, data: &crate::data::Dataset) -> Mat<f64> {
        let p = shape.n_params();
        let mut ws = JtjWorkspace::new(shape, JtjForm::Structured, 64);
        ws.build(JtjForm::Structured, net.params(), data, par(1));
        Mat::from_fn(p, p, |r, c| {
            let (r, c) = if r >= c { (r, c) } else { (c, r) };
            ws.jtj[c * p + r]
        })
    }

    #[test]
    fn the_preconditioner_inverts_its_blocks_diagonal_in_the_kronecker_basis() {
        let data = crate::bench::synthetic_dataset(300, 6, 3, 5).unwrap();
        let shape = Shape::new(6, 4, 3).unwrap();
        let net = Network::nguyen_widrow(shape, 2).unwrap();
        let p = shape.n_params();
        let nh = shape.n_hidden_params();
        let mut gn = GaussNewton::new(shape, data.n_samples(), 64);
        let mut grad = vec![0.0; p];
        gn.linearize(net.params(), &data, par(1), &mut grad);
        let pre = Kronecker::build(shape, net.params(), &gn, par(1)).unwrap();
        let jtj = dense_jtj(shape, &net, &data);
        let nu = 0.05;
        // The output block is exact: its inverse times the output block's own columns is I.
        for col in nh..p {
            let mut z: Vec<f64> = (0..p)
                .map(|r| if r >= nh { jtj[(r, col)] } else { 0.0 })
                .collect();
            z[col] += nu;
            pre.apply(&mut z, nu);
            for (r, got) in z.iter().enumerate().skip(nh) {
                let want = if r == col { 1.0 } else { 0.0 };
                assert!(
                    (got - want).abs() < 1e-9,
                    "output block ({r}, {col}): {got}"
                );
            }
        }
        // The hidden block's diagonal in the basis u_a ⊗ v_b is the exact JᵀJ's there, and the
        // preconditioner divides that basis vector by it (plus nu).
        let (n_in, n) = (shape.n_in, shape.n_hidden);
        for a in 0..n {
            for b in 0..=n_in {
                let mut e = vec![0.0; p];
                for j in 0..n {
                    for i in 0..=n_in {
                        e[j * (n_in + 1) + i] = pre.u[(j, a)] * pre.v[(i, b)];
                    }
                }
                let quad: f64 = (0..nh)
                    .map(|r| e[r] * (0..nh).map(|c| jtj[(r, c)] * e[c]).sum::<f64>())
                    .sum();
                let got = pre.diag[(a, b)];
                assert!(
                    (got - quad).abs() <= 1e-10 * quad.abs().max(1e-12),
                    "({a}, {b})"
                );
                let mut z = e.clone();
                pre.apply(&mut z, nu);
                for (zr, er) in z.iter().zip(&e) {
                    assert!((zr - er / (quad + nu)).abs() < 1e-9);
                }
            }
        }
    }
}
