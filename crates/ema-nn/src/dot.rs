//! The dot product of single-signal prediction, on the widest vector unit the CPU has.
//!
//! [`ema_infer::dot`] sums `a·b` in eight interleaved partial sums, combined pairwise. A baseline
//! x86-64 build runs that on two-lane SSE2 registers; on a CPU with AVX2 the same eight partial
//! sums fit two four-lane registers, so `forward` computes them there — the same products, added
//! in the same order, with no fused multiply-add (which rounds once instead of twice), so the
//! results are the same to the last bit (tested against `ema_infer::dot`). The choice is made at
//! run time (pulp's checked detection, safe code), so one binary runs on every x86-64 CPU.
//!
//! The hidden layer is all but the whole cost of a prediction (`H·I` of its `I + H·I + O·H`
//! multiply-adds), and a 300-input layer's weights (192 kB) come from the L2 cache on every
//! call: the wider registers halve the instructions per weight.

use crate::network::Shape;

/// One forward pass on the flat parameter layout (`forward_unchecked`'s): `hidden` receives
/// `tanh(W1·x + b1)`, `out` the K outputs. Buffers must have the shape's lengths.
#[inline]
pub(crate) fn forward(s: Shape, params: &[f64], x: &[f64], hidden: &mut [f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return simd.vectorize(|| layers(s, params, x, hidden, out, avx2::Avx2(simd)));
    }
    layers(s, params, x, hidden, out, Scalar);
}

/// `forward` on the baseline target's instructions whatever the CPU has: the reference the
/// vectorised pass is tested and benchmarked against.
pub(crate) fn forward_scalar(
    s: Shape,
    params: &[f64],
    x: &[f64],
    hidden: &mut [f64],
    out: &mut [f64],
) {
    layers(s, params, x, hidden, out, Scalar);
}

/// The vector unit `forward` runs on here: `"avx2"` or `"baseline"` (the build target's, SSE2
/// on x86-64).
pub fn vector_unit() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if pulp::x86::V3::try_new().is_some() {
        return "avx2";
    }
    "baseline"
}

/// A dot product that sums as `ema_infer::dot` does.
trait Dot {
    fn dot(&self, a: &[f64], b: &[f64]) -> f64;
}

/// `ema_infer::dot` itself, as the compiler's baseline target vectorises it.
struct Scalar;

impl Dot for Scalar {
    #[inline(always)]
    fn dot(&self, a: &[f64], b: &[f64]) -> f64 {
        ema_infer::dot(a, b)
    }
}

/// Both layers with the given dot product (always inlined: the AVX2 instructions are only
/// available inside `vectorize`'s context).
#[inline(always)]
fn layers(s: Shape, params: &[f64], x: &[f64], hidden: &mut [f64], out: &mut [f64], dot: impl Dot) {
    let stride = s.n_in + 1;
    for (j, h) in hidden.iter_mut().enumerate() {
        let row = &params[j * stride..(j + 1) * stride];
        *h = (dot.dot(&row[..s.n_in], x) + row[s.n_in]).tanh();
    }
    let base = s.n_hidden_params();
    let output_stride = s.n_hidden + 1;
    for (o, y) in out.iter_mut().enumerate() {
        let row = &params[base + o * output_stride..base + (o + 1) * output_stride];
        *y = dot.dot(&row[..s.n_hidden], hidden) + row[s.n_hidden];
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use pulp::{Simd, f64x4, x86::V3};

    /// `ema_infer::dot` on two four-lane registers: partial sums 0–3 in `low`, 4–7 in `high`.
    pub(super) struct Avx2(pub(super) V3);

    impl super::Dot for Avx2 {
        #[inline(always)]
        fn dot(&self, a: &[f64], b: &[f64]) -> f64 {
            dot(self.0, a, b)
        }
    }

    #[inline(always)]
    fn dot(simd: V3, a: &[f64], b: &[f64]) -> f64 {
        let n = a.len().min(b.len());
        let (a, b) = (a.get(..n).unwrap_or(a), b.get(..n).unwrap_or(b));
        let (chunks_a, rest_a) = pulp::as_arrays::<8, f64>(a);
        let (chunks_b, rest_b) = pulp::as_arrays::<8, f64>(b);
        let mut low: f64x4 = simd.splat_f64s(0.0);
        let mut high: f64x4 = simd.splat_f64s(0.0);
        for (p, q) in chunks_a.iter().zip(chunks_b) {
            // Whole four-lane loads: [a0..a3] and [a4..a7] of each chunk of eight.
            let [p_low, p_high]: [f64x4; 2] = pulp::cast(*p);
            let [q_low, q_high]: [f64x4; 2] = pulp::cast(*q);
            low = simd.add_f64s(low, simd.mul_f64s(p_low, q_low));
            high = simd.add_f64s(high, simd.mul_f64s(p_high, q_high));
        }
        let mut tail = 0.0;
        for (&p, &q) in rest_a.iter().zip(rest_b) {
            tail += p * q;
        }
        // [a0 + a4, a1 + a5, a2 + a6, a3 + a7], then ema_infer::dot's pairing.
        let [s0, s1, s2, s3]: [f64; 4] = pulp::cast(simd.add_f64s(low, high));
        ((s0 + s1) + (s2 + s3)) + tail
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn scalar_forward(s: Shape, params: &[f64], x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mut hidden = vec![0.0; s.n_hidden];
        let mut out = vec![0.0; s.n_out];
        forward_scalar(s, params, x, &mut hidden, &mut out);
        (hidden, out)
    }

    /// The dispatched pass equals the scalar one bit for bit, for lengths with and without a
    /// tail of fewer than eight terms and values spanning many magnitudes (where a different
    /// summation order or a fused multiply-add would show).
    #[test]
    fn vectorised_forward_is_bit_identical_to_the_scalar_one() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (n_in, n_hidden, n_out) in [(1, 1, 1), (7, 3, 2), (8, 8, 5), (100, 80, 5), (301, 90, 8)]
        {
            let s = Shape::new(n_in, n_hidden, n_out).unwrap();
            let mut magnitude =
                || 10f64.powi(rng.random_range(-8..8)) * rng.random_range(-1.0..1.0);
            let params: Vec<f64> = (0..s.n_params()).map(|_| magnitude()).collect();
            let x: Vec<f64> = (0..n_in).map(|_| magnitude()).collect();
            let (hidden_ref, out_ref) = scalar_forward(s, &params, &x);
            let mut hidden = vec![0.0; n_hidden];
            let mut out = vec![0.0; n_out];
            forward(s, &params, &x, &mut hidden, &mut out);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&hidden), bits(&hidden_ref), "hidden layer of {s:?}");
            assert_eq!(bits(&out), bits(&out_ref), "outputs of {s:?}");
        }
    }
}
