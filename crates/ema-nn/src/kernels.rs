//! Chunked, parallel kernels on the flat parameter layout: forward passes, squared errors,
//! gradients, and the Gauss–Newton matrix JᵀJ in the structured and the textbook form.
//!
//! Every kernel walks the samples in chunks (bounded memory: the Jacobian is never built in
//! full) in a fixed order, with faer's own parallelism inside each product, so the result is
//! deterministic for a given thread count.

use std::time::Instant;

use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::Dataset;
use crate::network::Shape;
use crate::pairs::PairProducts;

/// Longest run of products the f32 product sums in f32 before adding into f64 (faer's depth
/// blocking, measured: the rounding error stops growing with the chunk beyond it).
pub const F32_RUN_DEPTH: usize = 512;

/// faer parallelism for a thread count (0 = all of rayon's threads, 1 = sequential).
pub fn par(threads: usize) -> Par {
    match threads {
        1 => Par::Seq,
        0 => Par::rayon(0),
        n => Par::rayon(n),
    }
}

/// Which JᵀJ algorithm to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum JtjForm {
    /// All f64: `(W2ᵀW2 ⊗ 1) ∘ ZᵀZ` plus block-diagonal output blocks, `ZᵀZ` by one GEMM of
    /// pair products over samples (the `pairs` module).
    #[default]
    Structured,
    /// One Jacobian row per (sample, output), accumulated by SYRK over chunks (the reference).
    #[cfg_attr(feature = "clap", value(skip))]
    Textbook,
    /// The structured form with the hidden–hidden product of each chunk in f32, accumulated into
    /// f64 (faster; JᵀJ relative error ~1e-6, gradient and errors stay f64).
    StructuredMixed,
    /// Chosen by LM each epoch: the f32 form while the damping mu swamps its rounding, all
    /// f64 below (never stalls); outside LM, the all-f64 structured form.
    Adaptive,
}

impl JtjForm {
    /// Whether the hidden–hidden product runs in f32.
    pub fn is_f32(self) -> bool {
        self == JtjForm::StructuredMixed
    }
}

pub(crate) fn cm(s: &[f64], nrows: usize, ncols: usize) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(&s[..nrows * ncols], nrows, ncols)
}

pub(crate) fn cm_mut(s: &mut [f64], nrows: usize, ncols: usize) -> MatMut<'_, f64> {
    MatMut::from_column_major_slice_mut(&mut s[..nrows * ncols], nrows, ncols)
}

/// `[W1 | b1]` as an `N × (n_in + 1)` view of the flat parameters.
pub(crate) fn w1aug(s: Shape, p: &[f64]) -> MatRef<'_, f64> {
    MatRef::from_row_major_slice(&p[..s.n_hidden_params()], s.n_hidden, s.n_in + 1)
}

/// `[W2 | b2]` as a `K × (N + 1)` view of the flat parameters.
pub(crate) fn w2aug(s: Shape, p: &[f64]) -> MatRef<'_, f64> {
    MatRef::from_row_major_slice(&p[s.n_hidden_params()..], s.n_out, s.n_hidden + 1)
}

/// Which rows of a dataset a pass visits.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Rows<'a> {
    /// All rows in order.
    All,
    /// The listed rows, in that order.
    Index(&'a [usize]),
    /// The listed rows, in that order, drawn in proportion to their weights: each counts once,
    /// whatever its weight.
    Drawn(&'a [usize]),
}

impl Rows<'_> {
    fn len(&self, data: &Dataset) -> usize {
        match self {
            Rows::All => data.n_samples(),
            Rows::Index(ix) | Rows::Drawn(ix) => ix.len(),
        }
    }
    fn get(&self, k: usize) -> usize {
        match self {
            Rows::All => k,
            Rows::Index(ix) | Rows::Drawn(ix) => ix[k],
        }
    }
}

/// Per-chunk buffers, column-major, sized once for `cap` samples.
#[derive(Debug, Default)]
pub(crate) struct ChunkBuf {
    /// Inputs with the bias column, `c × (n_in + 1)`.
    pub(crate) xt: Vec<f64>,
    /// Hidden activations with the bias column, `c × (N + 1)`.
    pub(crate) ht: Vec<f64>,
    /// Errors (or outputs), `c × K`.
    pub(crate) y: Vec<f64>,
    /// `1 − h²`, `c × N`.
    pub(crate) d: Vec<f64>,
    delta: Vec<f64>,
    /// `√w` of each row of a weighted dataset.
    roots: Vec<f64>,
}

impl ChunkBuf {
    pub(crate) fn new(s: Shape, cap: usize) -> Self {
        Self {
            xt: vec![0.0; cap * (s.n_in + 1)],
            ht: vec![0.0; cap * (s.n_hidden + 1)],
            y: vec![0.0; cap * s.n_out],
            d: vec![0.0; cap * s.n_hidden],
            delta: vec![0.0; cap * s.n_hidden],
            roots: vec![0.0; cap],
        }
    }

    /// Loads rows `[k0, k0 + c)` of the selection, runs the forward pass, leaves
    /// `ht = [tanh(X̃ W1augᵀ), 1]`, `d = 1 − h²` and `y = errors (output − target)` (or outputs
    /// when `targets == false`). Returns the sum of squared errors.
    ///
    /// On a weighted dataset (with `targets`, rows not [`Rows::Drawn`]) the rows of `xt`, `ht`
    /// and `y` are then multiplied by `√w`: every Jacobian row and error the later passes form
    /// from them carries `√w`, so sums of squared errors, gradients and JᵀJ weigh each row by
    /// `w`.
    // Internal hot-path helper: the arguments are the chunk's coordinates, not a config.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &mut self,
        s: Shape,
        p: &[f64],
        data: &Dataset,
        rows: Rows<'_>,
        k0: usize,
        c: usize,
        targets: bool,
        par: Par,
    ) -> f64 {
        let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
        for i in 0..n_in {
            let col = &mut self.xt[i * c..(i + 1) * c];
            for (r, v) in col.iter_mut().enumerate() {
                *v = data.inputs()[rows.get(k0 + r) * n_in + i];
            }
        }
        self.xt[n_in * c..(n_in + 1) * c].fill(1.0);
        let xt = cm(&self.xt, c, n_in + 1);
        {
            let h = cm_mut(&mut self.ht, c, n + 1);
            let (h, _) = h.split_at_col_mut(n);
            matmul(h, Accum::Replace, xt, w1aug(s, p).transpose(), 1.0, par);
        }
        for v in self.ht[..n * c].iter_mut() {
            *v = v.tanh();
        }
        self.ht[n * c..(n + 1) * c].fill(1.0);
        for (d, h) in self.d[..n * c].iter_mut().zip(&self.ht[..n * c]) {
            *d = 1.0 - h * h;
        }
        matmul(
            cm_mut(&mut self.y, c, k),
            Accum::Replace,
            cm(&self.ht, c, n + 1),
            w2aug(s, p).transpose(),
            1.0,
            par,
        );
        if !targets {
            return 0.0;
        }
        for o in 0..k {
            let col = &mut self.y[o * c..(o + 1) * c];
            for (r, v) in col.iter_mut().enumerate() {
                *v -= data.targets()[rows.get(k0 + r) * k + o];
            }
        }
        if data.weights().is_some() && !matches!(rows, Rows::Drawn(_)) {
            self.weigh_rows(s, data, rows, k0, c);
        }
        self.y[..k * c].iter().map(|v| v * v).sum()
    }

    /// Multiplies row `r` of `xt`, `ht` and `y` by `√w` of its dataset row.
    fn weigh_rows(&mut self, s: Shape, data: &Dataset, rows: Rows<'_>, k0: usize, c: usize) {
        let roots = &mut self.roots[..c];
        for (r, root) in roots.iter_mut().enumerate() {
            *root = data.weight(rows.get(k0 + r)).sqrt();
        }
        let (xt, ht, y) = (
            &mut self.xt[..(s.n_in + 1) * c],
            &mut self.ht[..(s.n_hidden + 1) * c],
            &mut self.y[..s.n_out * c],
        );
        for col in xt
            .chunks_mut(c)
            .chain(ht.chunks_mut(c))
            .chain(y.chunks_mut(c))
        {
            col.iter_mut().zip(&*roots).for_each(|(v, root)| *v *= root);
        }
    }

    /// From errors `y` (and `d` of the forward pass), fills `delta = d ∘ (E·W2)`.
    pub(crate) fn backward(&mut self, s: Shape, p: &[f64], c: usize, par: Par) {
        let n = s.n_hidden;
        let w2 = w2aug(s, p).subcols(0, n);
        matmul(
            cm_mut(&mut self.delta, c, n),
            Accum::Replace,
            cm(&self.y, c, s.n_out),
            w2,
            1.0,
            par,
        );
        for (g, d) in self.delta[..n * c].iter_mut().zip(&self.d[..n * c]) {
            *g *= d;
        }
    }

    /// Adds this chunk's gradient `Jᵀe` into `gh` (N × (n_in+1), column-major) and
    /// `go` (K × (N+1), column-major).
    pub(crate) fn add_grad(&self, s: Shape, c: usize, gh: &mut [f64], go: &mut [f64], par: Par) {
        let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
        matmul(
            cm_mut(gh, n, n_in + 1),
            Accum::Add,
            cm(&self.delta, c, n).transpose(),
            cm(&self.xt, c, n_in + 1),
            1.0,
            par,
        );
        matmul(
            cm_mut(go, k, n + 1),
            Accum::Add,
            cm(&self.y, c, k).transpose(),
            cm(&self.ht, c, n + 1),
            1.0,
            par,
        );
    }
}

/// Copies the column-major gradient blocks into the flat parameter layout.
pub(crate) fn scatter_grad(s: Shape, gh: &[f64], go: &[f64], grad: &mut [f64]) {
    let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
    for j in 0..n {
        for i in 0..=n_in {
            grad[j * (n_in + 1) + i] = gh[i * n + j];
        }
    }
    let base = s.n_hidden_params();
    for o in 0..k {
        for jj in 0..=n {
            grad[base + o * (n + 1) + jj] = go[jj * k + o];
        }
    }
}

/// Forward pass over a row-major input matrix, writing row-major outputs.
pub(crate) fn forward_batch(s: Shape, p: &[f64], inputs: &[f64], out: &mut [f64], par: Par) {
    let n_rows = inputs.len() / s.n_in;
    if n_rows == 0 {
        return;
    }
    // A dataset view without targets: reuse the chunk machinery.
    let data = match Dataset::new(inputs.to_vec(), vec![0.0; n_rows], s.n_in, 1) {
        Ok(d) => d,
        Err(_) => {
            // Non-finite inputs: fall back to the scalar path, which propagates NaN honestly.
            let mut h = vec![0.0; s.n_hidden];
            for (x, y) in inputs
                .chunks_exact(s.n_in)
                .zip(out.chunks_exact_mut(s.n_out))
            {
                crate::forward::forward(s, p, x, &mut h, y);
            }
            return;
        }
    };
    let cap = 1024.min(n_rows);
    let mut buf = ChunkBuf::new(s, cap);
    let mut k0 = 0;
    while k0 < n_rows {
        let c = cap.min(n_rows - k0);
        buf.forward(s, p, &data, Rows::All, k0, c, false, par);
        for r in 0..c {
            for o in 0..s.n_out {
                out[(k0 + r) * s.n_out + o] = buf.y[o * c + r];
            }
        }
        k0 += c;
    }
}

/// Sum of squared errors over the selected rows (scaled units).
pub(crate) fn sse(
    s: Shape,
    p: &[f64],
    data: &Dataset,
    rows: Rows<'_>,
    chunk: usize,
    par: Par,
) -> f64 {
    let n_rows = rows.len(data);
    if n_rows == 0 {
        return 0.0;
    }
    let cap = chunk.min(n_rows).max(1);
    let mut buf = ChunkBuf::new(s, cap);
    let mut total = 0.0;
    let mut k0 = 0;
    while k0 < n_rows {
        let c = cap.min(n_rows - k0);
        total += buf.forward(s, p, data, rows, k0, c, true, par);
        k0 += c;
    }
    total
}

/// Mean squared error over all samples and outputs of `data` (scaled units), as `mse` in MATLAB
/// (of weighted rows, the weighted mean).
pub(crate) fn mse(s: Shape, p: &[f64], data: &Dataset, chunk: usize, par: Par) -> f64 {
    if data.n_samples() == 0 {
        return f64::NAN;
    }
    sse(s, p, data, Rows::All, chunk, par) / residual_count(data)
}

/// How many residuals `data` stands for: samples (their weights' sum) times outputs, the
/// denominator of its mean squared error.
pub(crate) fn residual_count(data: &Dataset) -> f64 {
    data.total_weight() * data.n_outputs() as f64
}

/// Sum of squared errors and `grad = Jᵀe` (the gradient of ½·SSE) over the selected rows.
pub(crate) fn sse_grad(
    s: Shape,
    p: &[f64],
    data: &Dataset,
    rows: Rows<'_>,
    chunk: usize,
    par: Par,
    grad: &mut [f64],
) -> f64 {
    let n_rows = rows.len(data);
    grad.fill(0.0);
    if n_rows == 0 {
        return 0.0;
    }
    let cap = chunk.min(n_rows).max(1);
    let mut buf = ChunkBuf::new(s, cap);
    let mut gh = vec![0.0; s.n_hidden_params()];
    let mut go = vec![0.0; s.n_out * (s.n_hidden + 1)];
    let mut total = 0.0;
    let mut k0 = 0;
    while k0 < n_rows {
        let c = cap.min(n_rows - k0);
        total += buf.forward(s, p, data, rows, k0, c, true, par);
        buf.backward(s, p, c, par);
        buf.add_grad(s, c, &mut gh, &mut go, par);
        k0 += c;
    }
    scatter_grad(s, &gh, &go, grad);
    total
}

/// Timing and size of one JᵀJ build.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JtjStats {
    /// Sum of squared errors at the evaluated parameters (scaled units).
    pub sse: f64,
    /// Floating-point operations in the JᵀJ products (multiply and add counted separately).
    pub flops: f64,
    /// Wall-clock seconds of the whole build (forward, gradient and JᵀJ).
    pub seconds: f64,
    /// Estimated spectral norm of the error that accumulating JᵀJ's hidden–hidden block in f32
    /// makes (or would make): see [`JtjWorkspace::f32_rounding_norm`].
    pub f32_rounding: f64,
}

impl JtjStats {
    /// Achieved GFLOP/s of the JᵀJ kernel.
    pub fn gflops(&self) -> f64 {
        if self.seconds > 0.0 {
            self.flops / self.seconds / 1e9
        } else {
            0.0
        }
    }
}

/// Buffers for JᵀJ (P × P, column-major, lower triangle valid) and Jᵀe, sized once.
#[derive(Debug)]
pub struct JtjWorkspace {
    shape: Shape,
    chunk: usize,
    /// JᵀJ, column-major `P × P`; only the lower triangle (diagonal included) is written.
    pub jtj: Vec<f64>,
    /// Jᵀe in the flat parameter layout (gradient of ½·SSE).
    pub grad: Vec<f64>,
    buf: ChunkBuf,
    z: Vec<f64>,
    cross: Vec<f64>,
    hh: Vec<f64>,
    gh: Vec<f64>,
    go: Vec<f64>,
    ef: Vec<f64>,
    a_sq: Vec<f64>,
    rounding_var: f64,
    /// The hidden–hidden pair sums, made by the first structured build.
    pairs: Option<PairProducts>,
}

impl JtjWorkspace {
    /// Allocates buffers for `shape` with chunks of `chunk` samples (`form` decides the size of
    /// the per-chunk Z or Jacobian block).
    pub fn new(shape: Shape, form: JtjForm, chunk: usize) -> Self {
        let chunk = chunk.max(1);
        let p = shape.n_params();
        let ph = shape.n_hidden_params();
        let n1 = shape.n_hidden + 1;
        let (z, ef) = match form {
            JtjForm::Structured | JtjForm::StructuredMixed | JtjForm::Adaptive => {
                (vec![0.0; chunk * ph], Vec::new())
            }
            JtjForm::Textbook => (
                vec![0.0; chunk * shape.n_out * p],
                vec![0.0; chunk * shape.n_out],
            ),
        };
        Self {
            shape,
            chunk,
            jtj: vec![0.0; p * p],
            grad: vec![0.0; p],
            buf: ChunkBuf::new(shape, chunk),
            z,
            cross: vec![0.0; ph * n1],
            hh: vec![0.0; n1 * n1],
            gh: vec![0.0; ph],
            go: vec![0.0; shape.n_out * n1],
            ef,
            a_sq: vec![0.0; shape.n_hidden * shape.n_hidden],
            rounding_var: 0.0,
            pairs: None,
        }
    }

    /// Builds JᵀJ (lower triangle) and Jᵀe at parameters `p` over all rows of `data`.
    pub fn build(&mut self, form: JtjForm, p: &[f64], data: &Dataset, par: Par) -> JtjStats {
        self.build_rows(form, p, data, Rows::All, par)
    }

    /// Builds JᵀJ (lower triangle) and Jᵀe at parameters `p` over the selected rows of `data`.
    pub(crate) fn build_rows(
        &mut self,
        form: JtjForm,
        p: &[f64],
        data: &Dataset,
        rows: Rows<'_>,
        par: Par,
    ) -> JtjStats {
        let t0 = Instant::now();
        let s = self.shape;
        self.jtj.par_chunks_mut(1 << 16).for_each(|c| c.fill(0.0));
        self.grad.fill(0.0);
        self.gh.fill(0.0);
        self.go.fill(0.0);
        self.cross.fill(0.0);
        self.hh.fill(0.0);
        self.prepare_rounding(p);
        if let Some(pairs) = &mut self.pairs {
            pairs.clear();
        }
        let n_rows = rows.len(data);
        let mut total = 0.0;
        let mut flops = 0.0;
        let mut k0 = 0;
        while k0 < n_rows {
            let c = self.chunk.min(n_rows - k0);
            total += self.buf.forward(s, p, data, rows, k0, c, true, par);
            self.buf.backward(s, p, c, par);
            match form {
                JtjForm::Structured | JtjForm::StructuredMixed | JtjForm::Adaptive => {
                    self.buf.add_grad(s, c, &mut self.gh, &mut self.go, par);
                    flops += self.structured_chunk(c, form.is_f32(), par);
                    self.add_rounding(c);
                }
                JtjForm::Textbook => flops += self.textbook_chunk(p, c, par),
            }
            k0 += c;
        }
        match form {
            JtjForm::Structured | JtjForm::StructuredMixed | JtjForm::Adaptive => {
                if let Some(pairs) = &self.pairs {
                    pairs.scatter(&mut self.jtj, s.n_params());
                }
                self.structured_finish(p);
                scatter_grad(s, &self.gh, &self.go, &mut self.grad);
            }
            JtjForm::Textbook => {}
        }
        JtjStats {
            sse: total,
            flops,
            seconds: t0.elapsed().as_secs_f64(),
            f32_rounding: self.f32_rounding_norm(),
        }
    }

    /// `A∘A` with `A = W2ᵀW2`, for the rounding estimate.
    fn prepare_rounding(&mut self, params: &[f64]) {
        let s = self.shape;
        let (n, ph) = (s.n_hidden, s.n_hidden_params());
        let w2 = |o: usize, j: usize| params[ph + o * (n + 1) + j];
        for j in 0..n {
            for jp in 0..n {
                let a: f64 = (0..s.n_out).map(|o| w2(o, j) * w2(o, jp)).sum();
                self.a_sq[j * n + jp] = a * a;
            }
        }
        self.rounding_var = 0.0;
    }

    /// Adds this chunk's share of `V = Σ_s Σ_ab (A_jj'·z_sa·z_sb)²` over the hidden block's
    /// entries (a = (j, i), b = (j', i')), i.e. `Σ_s ‖x̃_s‖⁴ · Σ_jj' A_jj'² d_sj² d_sj'²`.
    /// Sequential, so the estimate is the same whatever the thread count.
    fn add_rounding(&mut self, c: usize) {
        let (n_in, n) = (self.shape.n_in, self.shape.n_hidden);
        let (xt, d) = (&self.buf.xt, &self.buf.d);
        let mut u = vec![0.0; n];
        for r in 0..c {
            let xx: f64 = (0..=n_in).map(|i| xt[i * c + r] * xt[i * c + r]).sum();
            for (j, uj) in u.iter_mut().enumerate() {
                *uj = d[j * c + r] * d[j * c + r];
            }
            let q: f64 = u
                .iter()
                .zip(self.a_sq.chunks_exact(n))
                .map(|(uj, row)| uj * row.iter().zip(&u).map(|(a, v)| a * v).sum::<f64>())
                .sum();
            self.rounding_var += xx * xx * q;
        }
    }

    /// Estimated spectral norm of the f32 rounding error of the hidden–hidden block.
    ///
    /// Rounding a product `A_jj'·z_sa·z_sb` to f32 errs by about ε of it with a random sign, so
    /// the error of entry (a, b) summed over samples has a standard deviation of about
    /// `ε·√(Σ_s (A_jj'·z_sa·z_sb)²)`: over all n² entries an RMS of `ε·√V / n`, and an `n × n`
    /// matrix of such independent errors has a spectral norm of about `2√n` times that,
    /// `2·ε·√V / √n`. The f32 product, though, accumulates runs of up to [`F32_RUN_DEPTH`] products
    /// in f32 before they reach f64, and the error grows in proportion to the run's length; the
    /// factor `run / 4` was calibrated with `examples/jtj_rounding.rs` on the f32 SYRK this
    /// product replaced (1.0–1.4× of the true norm). For the pair product it is 1.07×, 1.69× and
    /// 0.71× of the true norm on the simple case's point, window and topped-up databases at
    /// N = 80 (chunks of 1024), well inside the adaptive rule's safety factor of 10.
    pub fn f32_rounding_norm(&self) -> f64 {
        let n = self.shape.n_hidden_params() as f64;
        let run = self.chunk.min(F32_RUN_DEPTH) as f64;
        2.0 * f32::EPSILON as f64 * self.rounding_var.sqrt() / n.sqrt() * run / 4.0
    }

    /// Multiplies JᵀJ (its lower triangle) by `factor`: a subset's curvature scaled to the full
    /// set.
    pub(crate) fn scale_jtj(&mut self, factor: f64) {
        let p = self.shape.n_params();
        self.jtj
            .par_chunks_mut(p)
            .enumerate()
            .for_each(|(col, c)| c[col..].iter_mut().for_each(|v| *v *= factor));
    }

    /// Z = rows `d_s ⊗ x̃_s`; accumulates ZᵀZ (by pair products), ZᵀH̃ and H̃ᵀH̃.
    fn structured_chunk(&mut self, c: usize, mixed: bool, par: Par) -> f64 {
        let s = self.shape;
        let (n_in, n) = (s.n_in, s.n_hidden);
        let ph = s.n_hidden_params();
        let buf = &self.buf;
        self.z[..c * ph]
            .par_chunks_mut(c * (n_in + 1))
            .enumerate()
            .for_each(|(j, zj)| {
                let dj = &buf.d[j * c..(j + 1) * c];
                for i in 0..=n_in {
                    let xi = &buf.xt[i * c..(i + 1) * c];
                    for ((z, &d), &x) in zj[i * c..(i + 1) * c].iter_mut().zip(dj).zip(xi) {
                        *z = d * x;
                    }
                }
            });
        let z = cm(&self.z, c, ph);
        let (shape, chunk) = (self.shape, self.chunk);
        let pairs = self
            .pairs
            .get_or_insert_with(|| PairProducts::new(shape, chunk));
        let pair_flops = pairs.add_chunk(&buf.xt, &buf.d, c, mixed, par);
        let ht = cm(&buf.ht, c, n + 1);
        matmul(
            cm_mut(&mut self.cross, ph, n + 1),
            Accum::Add,
            z.transpose(),
            ht,
            1.0,
            par,
        );
        matmul(
            cm_mut(&mut self.hh, n + 1, n + 1),
            Accum::Add,
            ht.transpose(),
            ht,
            1.0,
            par,
        );
        let (c, ph, n1) = (c as f64, ph as f64, (n + 1) as f64);
        let hidden_flops = if mixed {
            c * ph * (ph + 1.0)
        } else {
            pair_flops
        };
        hidden_flops + 2.0 * c * ph * n1 + 2.0 * c * n1 * n1
    }

    /// Applies the `W2ᵀW2 ⊗ 1` scaling, the per-output cross blocks and the block-diagonal output
    /// blocks.
    fn structured_finish(&mut self, params: &[f64]) {
        let s = self.shape;
        let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
        let ph = s.n_hidden_params();
        let p = s.n_params();
        let w2 = |o: usize, j: usize| params[ph + o * (n + 1) + j];
        let mut a = vec![0.0; n * n];
        for j in 0..n {
            for jp in 0..n {
                a[j * n + jp] = (0..k).map(|o| w2(o, j) * w2(o, jp)).sum();
            }
        }
        let cross = &self.cross;
        let hh = &self.hh;
        self.jtj
            .par_chunks_mut(p)
            .enumerate()
            .for_each(|(col, cdata)| {
                if col < ph {
                    let jc = col / (n_in + 1);
                    for (r, v) in cdata.iter_mut().enumerate().take(ph).skip(col) {
                        *v *= a[(r / (n_in + 1)) * n + jc];
                    }
                    for o in 0..k {
                        let f = w2(o, jc);
                        for jj in 0..=n {
                            cdata[ph + o * (n + 1) + jj] = f * cross[jj * ph + col];
                        }
                    }
                } else {
                    let q = col - ph;
                    let (o, b) = (q / (n + 1), q % (n + 1));
                    let base = ph + o * (n + 1);
                    for a_ in b..=n {
                        cdata[base + a_] = hh[b * (n + 1) + a_];
                    }
                }
            });
    }

    /// Builds this chunk's Jacobian rows (sample-major, output-minor) and accumulates JᵀJ, Jᵀe.
    fn textbook_chunk(&mut self, params: &[f64], c: usize, par: Par) -> f64 {
        let s = self.shape;
        let (n_in, n, k) = (s.n_in, s.n_hidden, s.n_out);
        let ph = s.n_hidden_params();
        let p = s.n_params();
        let m = c * k;
        let buf = &self.buf;
        self.z[..m * p]
            .par_chunks_mut(m)
            .enumerate()
            .for_each(|(col, jc)| {
                if col < ph {
                    let (j, i) = (col / (n_in + 1), col % (n_in + 1));
                    let dj = &buf.d[j * c..(j + 1) * c];
                    let xi = &buf.xt[i * c..(i + 1) * c];
                    for r in 0..c {
                        let dx = dj[r] * xi[r];
                        for o in 0..k {
                            jc[r * k + o] = params[ph + o * (n + 1) + j] * dx;
                        }
                    }
                } else {
                    let q = col - ph;
                    let (oc, jj) = (q / (n + 1), q % (n + 1));
                    let hj = &buf.ht[jj * c..(jj + 1) * c];
                    jc.fill(0.0);
                    for r in 0..c {
                        jc[r * k + oc] = hj[r];
                    }
                }
            });
        for r in 0..c {
            for o in 0..k {
                self.ef[r * k + o] = buf.y[o * c + r];
            }
        }
        let jm = cm(&self.z, m, p);
        triangular::matmul(
            cm_mut(&mut self.jtj, p, p),
            BlockStructure::TriangularLower,
            Accum::Add,
            jm.transpose(),
            BlockStructure::Rectangular,
            jm,
            BlockStructure::Rectangular,
            1.0,
            par,
        );
        matmul(
            cm_mut(&mut self.grad, p, 1),
            Accum::Add,
            jm.transpose(),
            cm(&self.ef, m, 1),
            1.0,
            par,
        );
        (m as f64) * (p as f64) * (p as f64 + 1.0) + 2.0 * m as f64 * p as f64
    }
}
