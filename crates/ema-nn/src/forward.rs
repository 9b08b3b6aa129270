//! The single-signal forward pass (`Model::predict`, which `emaprog identify` runs), on the
//! widest vector unit the CPU has.
//!
//! - **Dot products.** [`ema_infer::dot`] sums `a·b` in eight interleaved partial sums, combined
//!   pairwise. A baseline x86-64 build runs that on two-lane SSE2 registers; on a CPU with AVX2
//!   the same eight partial sums fit two four-lane registers, so `forward` computes them there —
//!   the same products, added in the same order, with no fused multiply-add (which rounds once
//!   instead of twice), so the sums are ema-infer's to the last bit. The choice is made at run
//!   time (pulp's checked detection, safe code), so one binary runs on every x86-64 CPU.
//! - **tanh.** [`tanh`] is branch-free arithmetic, so a layer's neurons run four at a time; the
//!   platform's (glibc's) is a call per neuron with branches. It is within 4 ulp of glibc's (the
//!   most over 80 million arguments; 3·10⁻¹⁶ absolute), and both passes use it, so the result
//!   is the same on every CPU.
//!
//! The hidden layer is all but the whole cost of a prediction (`H·I` of its `I + H·I + O·H`
//! multiply-adds), and a 300-input layer's weights (192 kB) come from the L2 cache on every
//! call: the wider registers halve the instructions per weight.

use crate::network::Shape;

/// One forward pass on the flat parameter layout (`Network::params`): `hidden` receives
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
        *h = dot.dot(&row[..s.n_in], x) + row[s.n_in];
    }
    tanh_in_place(hidden);
    let base = s.n_hidden_params();
    let output_stride = s.n_hidden + 1;
    for (o, y) in out.iter_mut().enumerate() {
        let row = &params[base + o * output_stride..base + (o + 1) * output_stride];
        *y = dot.dot(&row[..s.n_hidden], hidden) + row[s.n_hidden];
    }
}

/// [`tanh`] of every value, as `forward`'s hidden layer does it (on AVX2 where the CPU has it):
/// what the prediction benchmark times.
pub(crate) fn tanh_layer(values: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return simd.vectorize(|| tanh_in_place(values));
    }
    tanh_in_place(values);
}

/// A loop of its own, apart from the sums, so that it vectorises.
#[inline(always)]
fn tanh_in_place(values: &mut [f64]) {
    for v in values.iter_mut() {
        *v = tanh(*v);
    }
}

/// The hyperbolic tangent without branches or calls: `t / (t + 2)` with `t = expm1(2|x|)`, the
/// sign of `x` put back. `expm1` reduces its argument by multiples of ln 2 (Cody and Waite's
/// two-part constant, so `k·ln2_hi` is exact) to `|r| ≤ ln2/2` and sums Taylor's series there
/// to `r¹³` (the remainder is below 2·10⁻¹⁷ of the sum), then scales by `2ᵏ` built from the
/// rounding's own bits. `|x|` is capped at 20, where tanh is 1 to double precision (the cap also
/// keeps `2ᵏ` finite); NaN stays NaN, ±0 keeps its sign.
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    const SIGN: u64 = 1 << 63;
    // ln 2 = LN2_HI + LN2_LO, the high part with 21 trailing zero bits (fdlibm's constants).
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5·2⁵²: adding it rounds to an integer, which then sits in the low bits of the mantissa.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    // 1/13!, 1/12!, …, 1/2!, 1: the series of expm1(r)/r, highest power first.
    const SERIES: [f64; 13] = [
        1.0 / 6_227_020_800.0,
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
    ];
    let bits = x.to_bits();
    let magnitude = f64::from_bits(bits & !SIGN);
    let y = 2.0 * if magnitude < 20.0 { magnitude } else { 20.0 };
    let shifted = y * std::f64::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let expm1_r = r * SERIES.iter().fold(0.0, |sum, &c| sum * r + c);
    let k_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let two_k = f64::from_bits(k_bits.wrapping_add(1023) << 52);
    let t = two_k * expm1_r + (two_k - 1.0);
    let tanh_magnitude = t / (t + 2.0);
    let signed = f64::from_bits(tanh_magnitude.to_bits() | (bits & SIGN));
    if x.is_nan() { x } else { signed }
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

    /// Distance in units in the last place between two finite values of the same sign.
    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// Within 4 ulp of the platform's tanh across every range the formula treats differently
    /// (tiny, reduced by k = 0, by k ≥ 1, capped), and exact at the special values.
    #[test]
    fn tanh_is_within_four_ulp_of_the_platforms() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut worst = (0, 0.0);
        for _ in 0..200_000 {
            let u: f64 = rng.random_range(-1.0..1.0);
            for x in [u, 25.0 * u, u * 10f64.powf(rng.random_range(-300.0..0.0))] {
                let err = ulps(tanh(x), x.tanh());
                if err > worst.0 {
                    worst = (err, x);
                }
            }
        }
        assert!(worst.0 <= 4, "{} ulp at x = {:e}", worst.0, worst.1);
        for x in [0.0, -0.0, 1e-310, -1e-310, 19.5, 20.0, 1e300, f64::INFINITY] {
            assert_eq!(tanh(x).to_bits(), x.tanh().to_bits(), "x = {x:e}");
            assert_eq!(tanh(-x).to_bits(), (-x).tanh().to_bits(), "x = {:e}", -x);
        }
        assert!(tanh(f64::NAN).is_nan());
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
