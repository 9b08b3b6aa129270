//! LM's sub-sampled Gauss–Newton matrix in its dual form.
//!
//! For M signals and K outputs, the Jacobian `J` of the subset has MK rows. When `MK < P`, the
//! damped step `(f·JᵀJ + ν·I)·δ = b` (f = n/M scales the subset to the full set) is solved
//! through the MK × MK Gram matrix `G = J·Jᵀ` by the Woodbury identity:
//! `δ = (b − Jᵀu) / ν` with `(G + (ν/f)·I)·u = J·b`. It is the same step as the primal solve,
//! at the cost of a Gram matrix (≈ M²·N·K² flop) and a Cholesky of size MK instead of a JᵀJ
//! (M·(101·N)²) and a Cholesky of size P.
//!
//! The structure of one tanh layer with linear outputs gives `G` without forming `J`:
//! `G[(o,s),(o',s')] = (x̃_s·x̃_s')·Σ_j W2[o,j]·d_sj·W2[o',j]·d_s'j + δ_oo'·(h̃_s·h̃_s')`.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatRef, Par};

use crate::data::Dataset;
use crate::kernels::{ChunkBuf, Rows, cm, cm_mut, scatter_grad, w2aug};
use crate::network::Shape;

/// The subset's activations and its Gram matrix, at one parameter vector.
#[derive(Debug)]
pub struct GramWorkspace {
    shape: Shape,
    m: usize,
    buf: ChunkBuf,
    /// `G`, column-major `MK × MK`, lower triangle; rows and columns ordered `(o, s)` → `o·M + s`.
    pub gram: Vec<f64>,
    gx: Vec<f64>,
    hh: Vec<f64>,
    scaled: Vec<f64>,
    block: Vec<f64>,
    v: Vec<f64>,
    gh: Vec<f64>,
    go: Vec<f64>,
}

impl GramWorkspace {
    /// Buffers for subsets of `m` signals.
    pub fn new(shape: Shape, m: usize) -> Self {
        let (n, k) = (shape.n_hidden, shape.n_out);
        Self {
            shape,
            m,
            buf: ChunkBuf::new(shape, m),
            gram: vec![0.0; (m * k) * (m * k)],
            gx: vec![0.0; m * m],
            hh: vec![0.0; m * m],
            scaled: vec![0.0; k * m * n],
            block: vec![0.0; m * m],
            v: vec![0.0; m * n],
            gh: vec![0.0; shape.n_hidden_params()],
            go: vec![0.0; k * (n + 1)],
        }
    }

    /// Size MK of the dual system.
    pub fn dim(&self) -> usize {
        self.m * self.shape.n_out
    }

    /// Runs the subset `rows` (exactly `m` of them) forward at `params` and builds `G`.
    /// Returns the flop count of the products.
    pub(crate) fn build(
        &mut self,
        params: &[f64],
        data: &Dataset,
        rows: &[usize],
        par: Par,
    ) -> f64 {
        let s = self.shape;
        let (n_in, n, k, m) = (s.n_in, s.n_hidden, s.n_out, self.m);
        assert_eq!(
            rows.len(),
            m,
            "the Gram workspace was sized for {m} signals"
        );
        self.buf
            .forward(s, params, data, Rows::Drawn(rows), 0, m, true, par);
        self.buf.backward(s, params, m, par);
        let xt = cm(&self.buf.xt, m, n_in + 1);
        let ht = cm(&self.buf.ht, m, n + 1);
        matmul(
            cm_mut(&mut self.gx, m, m),
            Accum::Replace,
            xt,
            xt.transpose(),
            1.0,
            par,
        );
        matmul(
            cm_mut(&mut self.hh, m, m),
            Accum::Replace,
            ht,
            ht.transpose(),
            1.0,
            par,
        );
        // E_o = D with column j scaled by W2[o, j].
        let w2 = w2aug(s, params);
        for o in 0..k {
            for j in 0..n {
                let w = w2[(o, j)];
                let dst = &mut self.scaled[(o * n + j) * m..(o * n + j + 1) * m];
                for (e, d) in dst.iter_mut().zip(&self.buf.d[j * m..(j + 1) * m]) {
                    *e = w * d;
                }
            }
        }
        // Lower triangle only (what the Cholesky reads): column (o, r), rows (o', c) with o' ≥ o.
        let mk = m * k;
        for o in 0..k {
            for op in o..k {
                let eo = cm(&self.scaled[o * n * m..(o + 1) * n * m], m, n);
                let eop = cm(&self.scaled[op * n * m..(op + 1) * n * m], m, n);
                matmul(
                    cm_mut(&mut self.block, m, m),
                    Accum::Replace,
                    eop,
                    eo.transpose(),
                    1.0,
                    par,
                );
                for r in 0..m {
                    let first = if o == op { r } else { 0 };
                    let col = &mut self.gram[(o * m + r) * mk + op * m..][..m];
                    let (b, g, h) = (
                        &self.block[r * m..(r + 1) * m],
                        &self.gx[r * m..(r + 1) * m],
                        &self.hh[r * m..(r + 1) * m],
                    );
                    for c in first..m {
                        col[c] = b[c] * g[c] + if o == op { h[c] } else { 0.0 };
                    }
                }
            }
        }
        let (m, n, k, ni) = (m as f64, n as f64, k as f64, (n_in + 1) as f64);
        2.0 * m * m * (ni + n + 1.0) + k * (k + 1.0) * m * m * n
    }

    /// `J·b` for a vector `b` in the flat parameter layout, into `out` (length MK, `o·M + s`).
    pub(crate) fn jvp(&mut self, b: &[f64], out: &mut [f64], par: Par) {
        let s = self.shape;
        let (n_in, n, k, m) = (s.n_in, s.n_hidden, s.n_out, self.m);
        let b1 = MatRef::from_row_major_slice(&b[..s.n_hidden_params()], n, n_in + 1);
        let b2 = MatRef::from_row_major_slice(&b[s.n_hidden_params()..], k, n + 1);
        // V = X̃·b1ᵀ (M × N): the directional derivative of each hidden pre-activation.
        matmul(
            cm_mut(&mut self.v, m, n),
            Accum::Replace,
            cm(&self.buf.xt, m, n_in + 1),
            b1.transpose(),
            1.0,
            par,
        );
        // Output part H̃·b2ᵀ straight into `out`, then the hidden part on top.
        matmul(
            cm_mut(out, m, k),
            Accum::Replace,
            cm(&self.buf.ht, m, n + 1),
            b2.transpose(),
            1.0,
            par,
        );
        for o in 0..k {
            let col = &mut out[o * m..(o + 1) * m];
            for j in 0..n {
                let e = &self.scaled[(o * n + j) * m..(o * n + j + 1) * m];
                let v = &self.v[j * m..(j + 1) * m];
                for ((y, e), v) in col.iter_mut().zip(e).zip(v) {
                    *y += e * v;
                }
            }
        }
    }

    /// `Jᵀu` for `u` of length MK (`o·M + s`), into `out` in the flat parameter layout; `params`
    /// must be those of [`GramWorkspace::build`].
    pub(crate) fn vjp(&mut self, params: &[f64], u: &[f64], out: &mut [f64], par: Par) {
        let s = self.shape;
        let m = self.m;
        // Backpropagating u as if it were the errors gives exactly Jᵀu (the gradient's form).
        self.buf.y[..m * s.n_out].copy_from_slice(u);
        self.buf.backward(s, params, m, par);
        self.gh.fill(0.0);
        self.go.fill(0.0);
        self.buf.add_grad(s, m, &mut self.gh, &mut self.go, par);
        scatter_grad(s, &self.gh, &self.go, out);
    }
}
