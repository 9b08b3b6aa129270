//! JᵀJ's hidden–hidden block from products of pairs.
//!
//! Entry `((j, i), (j', i'))` of the block is `A_jj' · Σ_s d_sj·d_sj'·x̃_si·x̃_si'`
//! (`A = W2ᵀW2`, `d = 1 − h²`, `x̃` the input with its bias). The sum is symmetric in `(j, j')`
//! and in `(i, i')` separately, so all of it is one matrix product over the samples,
//! `Q = Xpᵀ·Dp`, with `Xp` holding the products `x̃_si·x̃_si'` (i ≤ i') and `Dp` the products
//! `d_sj·d_sj'` (j ≤ j'). That is `(n_in+1)(n_in+2)/2 × N(N+1)/2` sums where the SYRK of
//! `Z = d ⊗ x̃` does `(N·(n_in+1))²/2`: half the flops, at the same GEMM speed.
//!
//! In f32 (LM's mixed and adaptive precision) each chunk's product runs in f32 and is added
//! into the f64 sums, as the f32 SYRK did: the same kind of rounding, at twice the f64 speed.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::kernels::{cm, cm_mut};
use crate::network::Shape;

/// Number of pairs `a ≤ b` of `n` items.
fn pair_count(n: usize) -> usize {
    n * (n + 1) / 2
}

/// Position of the pair `a ≤ b` of `n` items: row-major over the upper triangle, so the pairs
/// `(a, a), (a, a + 1), …` are consecutive.
fn pair_index(a: usize, b: usize, n: usize) -> usize {
    debug_assert!(a <= b && b < n);
    a * (2 * n - a + 1) / 2 + (b - a)
}

/// Every pair `a ≤ b` of `n` items, in [`pair_index`] order.
fn pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n).flat_map(|a| (a..n).map(move |b| (a, b))).collect()
}

/// Buffers of the pair products, sized once for chunks of `chunk` samples.
#[derive(Debug)]
pub(crate) struct PairProducts {
    n_x: usize,
    n_h: usize,
    x_pairs: Vec<(usize, usize)>,
    h_pairs: Vec<(usize, usize)>,
    /// `Xp`, column-major `chunk × pair_count(n_x)`.
    xp: Vec<f64>,
    /// `Dp`, column-major `chunk × pair_count(n_h)`.
    dp: Vec<f64>,
    /// `Q = Σ Xpᵀ·Dp`, column-major `pair_count(n_x) × pair_count(n_h)`.
    q: Vec<f64>,
    /// The f32 buffers (`Xp`, `Dp`, one chunk's `Q`), made by the first f32 chunk.
    f32: Option<[Vec<f32>; 3]>,
}

impl PairProducts {
    pub(crate) fn new(shape: Shape, chunk: usize) -> Self {
        let (n_x, n_h) = (shape.n_in + 1, shape.n_hidden);
        Self {
            n_x,
            n_h,
            x_pairs: pairs(n_x),
            h_pairs: pairs(n_h),
            xp: vec![0.0; chunk * pair_count(n_x)],
            dp: vec![0.0; chunk * pair_count(n_h)],
            q: vec![0.0; pair_count(n_x) * pair_count(n_h)],
            f32: None,
        }
    }

    /// Starts a new sum.
    pub(crate) fn clear(&mut self) {
        self.q.par_chunks_mut(1 << 16).for_each(|c| c.fill(0.0));
    }

    /// Adds a chunk of `c` samples: `xt` is `c × (n_in + 1)` and `d` is `c × N`, column-major;
    /// `in_f32` runs the chunk's product in f32. Returns the flops of the product.
    pub(crate) fn add_chunk(
        &mut self,
        xt: &[f64],
        d: &[f64],
        c: usize,
        in_f32: bool,
        par: Par,
    ) -> f64 {
        let (tx, th) = (self.x_pairs.len(), self.h_pairs.len());
        if in_f32 {
            let cap = self.xp.len() / tx;
            let [xp, dp, chunk_q] = self.f32.get_or_insert_with(|| {
                [vec![0.0; cap * tx], vec![0.0; cap * th], vec![0.0; tx * th]]
            });
            fill_products(&mut xp[..c * tx], &self.x_pairs, xt, c);
            fill_products(&mut dp[..c * th], &self.h_pairs, d, c);
            matmul(
                MatMut::from_column_major_slice_mut(chunk_q, tx, th),
                Accum::Replace,
                MatRef::from_column_major_slice(&xp[..c * tx], c, tx).transpose(),
                MatRef::from_column_major_slice(&dp[..c * th], c, th),
                1.0f32,
                par,
            );
            self.q
                .par_chunks_mut(1 << 14)
                .zip(chunk_q.par_chunks(1 << 14))
                .for_each(|(q, part)| q.iter_mut().zip(part).for_each(|(q, v)| *q += *v as f64));
        } else {
            fill_products(&mut self.xp[..c * tx], &self.x_pairs, xt, c);
            fill_products(&mut self.dp[..c * th], &self.h_pairs, d, c);
            matmul(
                cm_mut(&mut self.q, tx, th),
                Accum::Add,
                cm(&self.xp, c, tx).transpose(),
                cm(&self.dp, c, th),
                1.0,
                par,
            );
        }
        2.0 * c as f64 * tx as f64 * th as f64
    }

    /// Writes the unscaled sums into the lower triangle of JᵀJ's hidden–hidden block (`jtj` is
    /// column-major `p × p`, hidden parameters first in the order `(j, i)` → `j·(n_in+1) + i`).
    pub(crate) fn scatter(&self, jtj: &mut [f64], p: usize) {
        let (n_x, n_h, tx) = (self.n_x, self.n_h, self.x_pairs.len());
        let ph = n_x * n_h;
        let q = &self.q;
        jtj.par_chunks_mut(p)
            .take(ph)
            .enumerate()
            .for_each(|(col, column)| {
                let (jc, ic) = (col / n_x, col % n_x);
                for j in jc..n_h {
                    let sums = &q[tx * pair_index(jc, j, n_h)..][..tx];
                    let first = if j == jc { ic } else { 0 };
                    let rows = &mut column[j * n_x..(j + 1) * n_x];
                    for (i, v) in rows.iter_mut().enumerate().skip(first) {
                        let (a, b) = if i < ic { (i, ic) } else { (ic, i) };
                        *v = sums[pair_index(a, b, n_x)];
                    }
                }
            });
    }
}

/// Column `(a, b)` of `out` (`c × pairs.len()`) = column a ∘ column b of `src` (`c × n`),
/// each product computed in f64 and stored in `T`.
fn fill_products<T: Rounded + Send>(
    out: &mut [T],
    pairs: &[(usize, usize)],
    src: &[f64],
    c: usize,
) {
    out.par_chunks_mut(c)
        .zip(pairs)
        .for_each(|(column, &(a, b))| {
            let (xa, xb) = (&src[a * c..(a + 1) * c], &src[b * c..(b + 1) * c]);
            for ((v, x), y) in column.iter_mut().zip(xa).zip(xb) {
                *v = T::round(x * y);
            }
        });
}

/// The precisions the products are stored in.
trait Rounded {
    fn round(v: f64) -> Self;
}

impl Rounded for f64 {
    fn round(v: f64) -> f64 {
        v
    }
}

impl Rounded for f32 {
    fn round(v: f64) -> f32 {
        v as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_index_enumerates_the_upper_triangle_in_order() {
        for n in 1..7 {
            for (k, &(a, b)) in pairs(n).iter().enumerate() {
                assert_eq!(pair_index(a, b, n), k);
            }
            assert_eq!(pairs(n).len(), pair_count(n));
        }
    }
}
