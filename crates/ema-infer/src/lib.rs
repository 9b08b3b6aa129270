//! The monitoring network on board: the forward pass of the shallow network `emaprog` trains —
//! `mapminmax` scaling of the signal, one tanh hidden layer, a linear output layer, `mapminmax`
//! scaling back to fault levels k — for flight software.
//!
//! - `#![no_std]` in every build, no `alloc`, no panicking path: clippy denies panics, unwraps and
//!   indexing here (the little integer arithmetic saturates), and `tests/no_std.rs` links the pass into a
//!   static library with its own panic handler (which std would clash with) and no allocator
//!   (which alloc would need), then checks that its machine code references no panic function.
//! - Sizes are const generics: `I` signal samples, `H` hidden neurons, `O` outputs; `f64` or
//!   `f32` ([`Real`]).
//! - Weights are `&'static` data, in read-only memory: `emaprog export --format rust` writes them
//!   as a source file.
//! - The cost is fixed and stated ([`Cost`], [`Network::COST`]): so many multiply-adds, tanh
//!   calls and divisions per signal and so many bytes of stack buffers, whatever the signal. The
//!   only data-dependent branches are libm's tanh (by magnitude of its argument) and the early
//!   return on a non-finite sample.
//!
//! The arithmetic is ema-nn's, operation for operation: the same scaling formulas and the same
//! order of every sum ([`dot`] is the dot product of ema-nn's `Model::predict`), so the
//! results equal `emaprog identify`'s but for tanh: musl's here, via `libm`, where `identify`
//! uses ema-nn's branch-free one (within 4 ulp of the platform's), so a result can differ in its
//! last few bits (the export tests allow 1e-12).
#![no_std]
#![deny(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::unreachable,
    clippy::todo,
    clippy::unimplemented
)]

use core::fmt;
use core::ops::{Add, Div, Mul, Sub};

mod sealed {
    pub trait Sealed {}
    impl Sealed for f64 {}
    impl Sealed for f32 {}
}

/// The floating-point type a network runs in: `f64` or `f32`.
pub trait Real:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + sealed::Sealed
{
    /// Zero.
    const ZERO: Self;
    /// Lower end of `mapminmax`'s range, −1 (MATLAB's default `ymin`).
    const Y_MIN: Self;
    /// The hyperbolic tangent, `libm`'s (no std needed).
    fn tanh(self) -> Self;
    /// Neither infinite nor NaN.
    fn is_finite(self) -> bool;
}

macro_rules! real {
    ($t:ty, $tanh:path) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const Y_MIN: Self = -1.0;
            #[inline]
            fn tanh(self) -> Self {
                $tanh(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
        }
    };
}

real!(f64, libm::tanh);
real!(f32, libm::tanhf);

/// `Σ a[i]·b[i]` over the shorter length, summed in one fixed order: eight interleaved partial
/// sums (independent, so the compiler can vectorise them), combined pairwise, then the tail of
/// fewer than eight terms. `n` terms cost `n` multiply-adds and 8 additions.
///
/// This is the dot product of ema-nn's single-signal prediction (`Model::predict`, which
/// `emaprog identify` runs): an exported network adds in the order the tool that checked it did.
#[inline]
pub fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    let n = a.len().min(b.len());
    let (a, b) = (a.get(..n).unwrap_or(a), b.get(..n).unwrap_or(b));
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut acc = [T::ZERO; 8];
    for (x, y) in ca.zip(cb) {
        for ((s, &p), &q) in acc.iter_mut().zip(x).zip(y) {
            *s = *s + p * q;
        }
    }
    let mut tail = T::ZERO;
    for (&p, &q) in ra.iter().zip(rb) {
        tail = tail + p * q;
    }
    let [a0, a1, a2, a3, a4, a5, a6, a7] = acc;
    ((a0 + a4) + (a1 + a5)) + ((a2 + a6) + (a3 + a7)) + tail
}

/// `mapminmax` forward: `(v − offset)·gain + Y_MIN`.
#[inline]
fn scale<T: Real>(v: T, offset: T, gain: T) -> T {
    (v - offset) * gain + T::Y_MIN
}

/// `mapminmax` reverse: `(y − Y_MIN)/gain + offset`.
#[inline]
fn unscale<T: Real>(y: T, offset: T, gain: T) -> T {
    (y - T::Y_MIN) / gain + offset
}

/// A trained network's constants, as `model.json` and `model.safetensors` hold them: the input
/// scaling, the two layers (row-major: one row per neuron or output), the output scaling.
///
/// `k = (W2·tanh(W1·x + b1) + b2 − Y_MIN) / output_gain + output_offset`, with
/// `x = (signal − input_offset)·input_gain + Y_MIN`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights<T, const I: usize, const H: usize, const O: usize> {
    /// `input_scaling.x_offset`: subtracted from each sample, signal units (A for a current).
    pub input_offset: [T; I],
    /// `input_scaling.gain`: per sample, 1/signal units.
    pub input_gain: [T; I],
    /// Hidden-layer weights, `H` rows of `I`.
    pub w1: [[T; I]; H],
    /// Hidden-layer biases.
    pub b1: [T; H],
    /// Output-layer weights, `O` rows of `H`.
    pub w2: [[T; H]; O],
    /// Output-layer biases.
    pub b2: [T; O],
    /// `target_scaling.x_offset`: added to each output, units of k.
    pub output_offset: [T; O],
    /// `target_scaling.gain`: each output is divided by it, 1/units of k.
    pub output_gain: [T; O],
}

/// What one forward pass costs, the same for every signal: the proxies of worst-case timing and
/// memory a flight engineer budgets with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cost {
    /// Multiply-adds `s + a·b`: `I` (input scaling) + `H·I` (hidden layer) + `O·H` (output
    /// layer).
    pub multiply_adds: usize,
    /// Other additions and subtractions: `I` (input scaling) + `9·H` (each dot product's 8
    /// partial sums and the bias) + `11·O` (the same, and the output scaling's two).
    pub additions: usize,
    /// Divisions: `O` (output scaling).
    pub divisions: usize,
    /// tanh evaluations: `H`.
    pub tanh: usize,
    /// Finiteness tests: `I` (the signal) + `O` (the result).
    pub finiteness_tests: usize,
    /// Bytes of the arrays the pass keeps on the stack: the scaled signal (`I`), the hidden
    /// layer (`H`), the result (`O`) and the 8 partial sums and tail of the dot product in
    /// progress, `(I + H + O + 9)` scalars. The frame adds saved registers and spills, which
    /// only the compiler knows: measure them with its stack-usage report.
    pub buffer_bytes: usize,
    /// Bytes of the [`Weights`]: `(2·I + H·I + H + O·H + 3·O)` scalars.
    pub weight_bytes: usize,
}

impl Cost {
    /// The cost of a network of `i` inputs, `h` hidden neurons and `o` outputs in a scalar of
    /// `scalar_bytes` bytes (8 for `f64`, 4 for `f32`). Saturates instead of overflowing.
    pub const fn of(i: usize, h: usize, o: usize, scalar_bytes: usize) -> Self {
        let hi = h.saturating_mul(i);
        let oh = o.saturating_mul(h);
        let buffers = i.saturating_add(h).saturating_add(o).saturating_add(9);
        let weights = i
            .saturating_mul(2)
            .saturating_add(hi)
            .saturating_add(h)
            .saturating_add(oh)
            .saturating_add(o.saturating_mul(3));
        Self {
            multiply_adds: i.saturating_add(hi).saturating_add(oh),
            additions: i
                .saturating_add(h.saturating_mul(9))
                .saturating_add(o.saturating_mul(11)),
            divisions: o,
            tanh: h,
            finiteness_tests: i.saturating_add(o),
            buffer_bytes: buffers.saturating_mul(scalar_bytes),
            weight_bytes: weights.saturating_mul(scalar_bytes),
        }
    }
}

/// Why a signal got no estimate. [`Error::code`] gives the integer the C export returns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error {
    /// The signal does not have the network's number of samples.
    SignalLength {
        /// The network's inputs.
        expected: usize,
        /// The signal's samples.
        got: usize,
    },
    /// The output buffer does not have the network's number of outputs.
    OutputLength {
        /// The network's outputs.
        expected: usize,
        /// The buffer's length.
        got: usize,
    },
    /// A sample is infinite or NaN.
    NotFinite {
        /// Its index in the signal.
        index: usize,
    },
    /// A finite signal so far outside the training range that the arithmetic overflowed (two
    /// scaled samples became +inf and −inf, and an output NaN).
    ResultNotFinite {
        /// The output.
        index: usize,
    },
}

impl Error {
    /// The error's code in the C export's return value: −1 wrong signal length, −2 wrong output
    /// length, −3 non-finite sample, −4 non-finite result.
    pub const fn code(&self) -> i32 {
        match self {
            Error::SignalLength { .. } => -1,
            Error::OutputLength { .. } => -2,
            Error::NotFinite { .. } => -3,
            Error::ResultNotFinite { .. } => -4,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::SignalLength { expected, got } => {
                write!(
                    f,
                    "the signal has {got} samples, the network reads {expected}"
                )
            }
            Error::OutputLength { expected, got } => write!(
                f,
                "the output buffer holds {got} values, the network gives {expected}"
            ),
            Error::NotFinite { index } => write!(f, "signal sample {index} is not finite"),
            Error::ResultNotFinite { index } => write!(
                f,
                "output {index} is not finite: the signal is far outside the training range"
            ),
        }
    }
}

impl core::error::Error for Error {}

/// A network whose weights live in `'static` (read-only) memory.
#[derive(Debug)]
pub struct Network<T: 'static, const I: usize, const H: usize, const O: usize> {
    weights: &'static Weights<T, I, H, O>,
}

impl<T, const I: usize, const H: usize, const O: usize> Clone for Network<T, I, H, O> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T, const I: usize, const H: usize, const O: usize> Copy for Network<T, I, H, O> {}

impl<T: Real, const I: usize, const H: usize, const O: usize> Network<T, I, H, O> {
    /// What one [`Network::predict`] costs.
    pub const COST: Cost = Cost::of(I, H, O, core::mem::size_of::<T>());

    /// The network of `weights` (usable in a `static`).
    pub const fn new(weights: &'static Weights<T, I, H, O>) -> Self {
        Self { weights }
    }

    /// Its weights.
    pub const fn weights(&self) -> &'static Weights<T, I, H, O> {
        self.weights
    }

    /// Fault levels k (the units of the training targets) for one raw signal (the units of the
    /// training signals). Refuses a non-finite sample, and a result that overflowed.
    pub fn predict(&self, signal: &[T; I]) -> Result<[T; O], Error> {
        let w = self.weights;
        let mut x = [T::ZERO; I];
        let inputs = signal.iter().zip(&w.input_offset).zip(&w.input_gain);
        for (index, (x, ((&v, &offset), &gain))) in x.iter_mut().zip(inputs).enumerate() {
            if !v.is_finite() {
                return Err(Error::NotFinite { index });
            }
            *x = scale(v, offset, gain);
        }
        let mut hidden = [T::ZERO; H];
        for ((h, row), &b) in hidden.iter_mut().zip(&w.w1).zip(&w.b1) {
            *h = (dot(row, &x) + b).tanh();
        }
        let mut k = [T::ZERO; O];
        let outputs =
            w.w2.iter()
                .zip(&w.b2)
                .zip(&w.output_offset)
                .zip(&w.output_gain);
        for (index, (k, (((row, &b), &offset), &gain))) in k.iter_mut().zip(outputs).enumerate() {
            let value = unscale(dot(row, &hidden) + b, offset, gain);
            if !value.is_finite() {
                return Err(Error::ResultNotFinite { index });
            }
            *k = value;
        }
        Ok(k)
    }

    /// [`Network::predict`] on slices, as a C caller holds them: checks both lengths, writes
    /// `k_out` only on success.
    pub fn predict_slice(&self, signal: &[T], k_out: &mut [T]) -> Result<(), Error> {
        let signal: &[T; I] = signal.try_into().map_err(|_| Error::SignalLength {
            expected: I,
            got: signal.len(),
        })?;
        let got = k_out.len();
        let k_out: &mut [T; O] = k_out
            .try_into()
            .map_err(|_| Error::OutputLength { expected: O, got })?;
        *k_out = self.predict(signal)?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)]
mod tests {
    extern crate std;

    use super::*;

    /// A 3 → 2 → 2 network, one input a constant feature's pass-through (gain 1, offset −1).
    static W: Weights<f64, 3, 2, 2> = Weights {
        input_offset: [0.5, -1.0, 2.0],
        input_gain: [4.0, 1.0, 4.0],
        w1: [[0.3, -0.2, 0.1], [-0.7, 0.4, 0.9]],
        b1: [0.05, -0.1],
        w2: [[1.5, -0.5], [0.25, 0.75]],
        b2: [0.2, -0.3],
        output_offset: [0.25, 0.3],
        output_gain: [4.0, 5.0],
    };
    static NET: Network<f64, 3, 2, 2> = Network::new(&W);

    /// The formula written out, with std's tanh.
    fn by_hand(s: [f64; 3]) -> [f64; 2] {
        let x: [f64; 3] =
            core::array::from_fn(|i| (s[i] - W.input_offset[i]) * W.input_gain[i] - 1.0);
        let h: [f64; 2] = core::array::from_fn(|j| {
            let z: f64 = (0..3).map(|i| W.w1[j][i] * x[i]).sum::<f64>() + W.b1[j];
            z.tanh()
        });
        core::array::from_fn(|o| {
            let y = W.w2[o][0] * h[0] + W.w2[o][1] * h[1] + W.b2[o];
            (y + 1.0) / W.output_gain[o] + W.output_offset[o]
        })
    }

    #[test]
    fn the_pass_is_the_formula() {
        for s in [[0.5, 0.0, 2.0], [0.7, 3.0, -1.5], [-10.0, 1e3, 8.0]] {
            let got = NET.predict(&s).unwrap();
            let want = by_hand(s);
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (g - w).abs() <= 1e-14 * w.abs().max(1.0),
                    "{got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn f32_follows_f64() {
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<std::vec::Vec<f32>>();
        let narrow = |v: &[f64]| -> [f32; 2] { f32s(v).try_into().unwrap() };
        let w32: &'static Weights<f32, 3, 2, 2> =
            std::boxed::Box::leak(std::boxed::Box::new(Weights {
                input_offset: f32s(&W.input_offset).try_into().unwrap(),
                input_gain: f32s(&W.input_gain).try_into().unwrap(),
                w1: W.w1.map(|row| f32s(&row).try_into().unwrap()),
                b1: narrow(&W.b1),
                w2: W.w2.map(|row| narrow(&row)),
                b2: narrow(&W.b2),
                output_offset: narrow(&W.output_offset),
                output_gain: narrow(&W.output_gain),
            }));
        let net = Network::new(w32);
        let s = [0.7f64, 3.0, -1.5];
        let got = net.predict(&s.map(|v| v as f32)).unwrap();
        for (g, w) in got.iter().zip(by_hand(s)) {
            assert!((f64::from(*g) - w).abs() < 1e-6, "{g} vs {w}");
        }
    }

    #[test]
    fn bad_signals_are_refused_with_their_code() {
        let mut out = [0.0; 2];
        let cases = [
            (
                NET.predict_slice(&[1.0, 2.0], &mut out),
                Error::SignalLength {
                    expected: 3,
                    got: 2,
                },
                -1,
            ),
            (
                NET.predict_slice(&[1.0, 2.0, 3.0], &mut [0.0; 3]),
                Error::OutputLength {
                    expected: 2,
                    got: 3,
                },
                -2,
            ),
            (
                NET.predict_slice(&[1.0, f64::NAN, 3.0], &mut out),
                Error::NotFinite { index: 1 },
                -3,
            ),
            (
                NET.predict_slice(&[1.0, 2.0, f64::NEG_INFINITY], &mut out),
                Error::NotFinite { index: 2 },
                -3,
            ),
            (
                // Two samples whose scaling overflows to +inf and -inf: inf - inf is NaN.
                NET.predict_slice(&[1e308, 0.0, -1e308], &mut out),
                Error::ResultNotFinite { index: 0 },
                -4,
            ),
        ];
        for (got, want, code) in cases {
            assert_eq!(got, Err(want));
            assert_eq!(want.code(), code);
        }
        assert_eq!(out, [0.0; 2], "a refused signal writes nothing");
        NET.predict_slice(&[0.5, 0.0, 2.0], &mut out).unwrap();
        assert_eq!(out, NET.predict(&[0.5, 0.0, 2.0]).unwrap());
    }

    #[test]
    fn the_dot_product_adds_in_its_documented_order() {
        let a: std::vec::Vec<f64> = (0..21).map(|i| 1.0 + f64::from(i) * 1e-3).collect();
        let b: std::vec::Vec<f64> = (0..21).map(|i| (f64::from(i) * 0.37).sin()).collect();
        let mut acc = [0.0; 8];
        for (i, (x, y)) in a.iter().zip(&b).take(16).enumerate() {
            acc[i % 8] += x * y;
        }
        let tail: f64 = a[16..]
            .iter()
            .zip(&b[16..])
            .fold(0.0, |t, (x, y)| t + x * y);
        let want = ((acc[0] + acc[4]) + (acc[1] + acc[5]))
            + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
            + tail;
        assert_eq!(dot(&a, &b).to_bits(), want.to_bits());
        // The shorter length counts, however long the other slice is.
        assert_eq!(dot(&a[..7], &b).to_bits(), dot(&a[..7], &b[..7]).to_bits());
        assert_eq!(dot::<f64>(&[], &b), 0.0);
    }

    #[test]
    fn the_embedded_shapes_cost_what_the_readme_says() {
        let simple = Network::<f64, 100, 80, 5>::COST;
        assert_eq!(simple.multiply_adds, 8_500);
        assert_eq!((simple.tanh, simple.divisions), (80, 5));
        assert_eq!(simple.buffer_bytes, 8 * (100 + 80 + 5 + 9));
        let complete = Network::<f64, 100, 90, 8>::COST;
        assert_eq!(complete.multiply_adds, 9_820);
        assert_eq!(complete.weight_bytes, 8 * (200 + 9_000 + 90 + 720 + 24));
        assert_eq!(Network::<f32, 100, 90, 8>::COST.buffer_bytes, 4 * 207);
        assert_eq!(Cost::of(usize::MAX, 2, 1, 8).multiply_adds, usize::MAX);
    }
}
