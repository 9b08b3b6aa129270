//! The shallow network `f(x) = b2 + W2·tanh(b1 + W1·x)` and its initialisation.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{NnError, Result, check_finite, invalid};

/// Sizes of a one-hidden-layer network.
///
/// Parameter layout (the order of the flat parameter vector, of JᵀJ and of every gradient):
/// first the hidden layer, neuron by neuron, `[W1[j, 0..n_in], b1[j]]` for `j = 0..n_hidden`;
/// then the output layer, output by output, `[W2[o, 0..n_hidden], b2[o]]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shape {
    /// Number of inputs (signal samples).
    pub n_in: usize,
    /// Number of hidden tanh neurons N.
    pub n_hidden: usize,
    /// Number of linear outputs K.
    pub n_out: usize,
}

impl Shape {
    /// Validates that every size is at least 1.
    pub fn new(n_in: usize, n_hidden: usize, n_out: usize) -> Result<Self> {
        if n_in == 0 {
            return Err(invalid("n_in", n_in, "at least 1"));
        }
        if n_hidden == 0 {
            return Err(invalid("hidden", n_hidden, "at least 1"));
        }
        if n_out == 0 {
            return Err(invalid("n_out", n_out, "at least 1"));
        }
        Ok(Self {
            n_in,
            n_hidden,
            n_out,
        })
    }

    /// Number of hidden-layer parameters `N·(n_in + 1)`.
    pub fn n_hidden_params(&self) -> usize {
        self.n_hidden * (self.n_in + 1)
    }

    /// Total number of parameters `N·(n_in + 1) + K·(N + 1)`.
    pub fn n_params(&self) -> usize {
        self.n_hidden_params() + self.n_out * (self.n_hidden + 1)
    }
}

/// A one-hidden-layer tanh network with linear outputs, in f64, acting on *scaled* data.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    shape: Shape,
    params: Vec<f64>,
}

impl Network {
    /// Builds a network from a flat parameter vector in the layout documented on [`Shape`].
    pub fn from_params(shape: Shape, params: Vec<f64>) -> Result<Self> {
        let shape = Shape::new(shape.n_in, shape.n_hidden, shape.n_out)?;
        if params.len() != shape.n_params() {
            return Err(NnError::ShapeMismatch {
                what: "network parameters".into(),
                expected: shape.n_params(),
                got: params.len(),
            });
        }
        check_finite("network parameters", &params)?;
        Ok(Self { shape, params })
    }

    /// Nguyen–Widrow initialisation as MATLAB `initnw` does for a `tansig` hidden layer on inputs
    /// scaled to [-1, 1] (`w = 2·0.7·N^(1/n_in)·normr(rands)`, biases spread by `linspace(-1, 1)`
    /// times the sign of the first weight), and uniform [-1, 1] (`rands`) for the `purelin`
    /// output layer. Deterministic in `seed` (ChaCha8, stream 0).
    pub fn nguyen_widrow(shape: Shape, seed: u64) -> Result<Self> {
        let shape = Shape::new(shape.n_in, shape.n_hidden, shape.n_out)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(crate::STREAM_INIT);
        let (n_in, n) = (shape.n_in, shape.n_hidden);
        let mut params = vec![0.0; shape.n_params()];
        // tansig's active input range is [-2, 2]: MATLAB scales the [-1, 1] design by 2.
        let mag = 2.0 * 0.7 * (n as f64).powf(1.0 / n_in as f64);
        for j in 0..n {
            let row = &mut params[j * (n_in + 1)..(j + 1) * (n_in + 1)];
            let mut norm2: f64 = 0.0;
            for w in row[..n_in].iter_mut() {
                *w = rng.random_range(-1.0..=1.0);
                norm2 += *w * *w;
            }
            let norm = norm2.sqrt();
            for w in row[..n_in].iter_mut() {
                *w = if norm > 0.0 { mag * *w / norm } else { 0.0 };
            }
            let lin = if n == 1 {
                0.0
            } else {
                -1.0 + 2.0 * j as f64 / (n - 1) as f64
            };
            row[n_in] = mag * lin * row[0].signum();
        }
        for w in params[shape.n_hidden_params()..].iter_mut() {
            *w = rng.random_range(-1.0..=1.0);
        }
        Ok(Self { shape, params })
    }

    /// The network's sizes.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// The flat parameter vector (layout on [`Shape`]).
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// Replaces the parameters (same length required).
    pub fn set_params(&mut self, params: &[f64]) -> Result<()> {
        if params.len() != self.params.len() {
            return Err(NnError::ShapeMismatch {
                what: "network parameters".into(),
                expected: self.params.len(),
                got: params.len(),
            });
        }
        check_finite("network parameters", params)?;
        self.params.copy_from_slice(params);
        Ok(())
    }

    /// `W1` as a row-major `N × n_in` matrix (copied out of the flat layout).
    pub fn w1(&self) -> Vec<f64> {
        let s = self.shape;
        let mut out = Vec::with_capacity(s.n_hidden * s.n_in);
        for j in 0..s.n_hidden {
            out.extend_from_slice(&self.params[j * (s.n_in + 1)..j * (s.n_in + 1) + s.n_in]);
        }
        out
    }

    /// `b1`, length N.
    pub fn b1(&self) -> Vec<f64> {
        let s = self.shape;
        (0..s.n_hidden)
            .map(|j| self.params[j * (s.n_in + 1) + s.n_in])
            .collect()
    }

    /// `W2` as a row-major `K × N` matrix.
    pub fn w2(&self) -> Vec<f64> {
        let s = self.shape;
        let base = s.n_hidden_params();
        let mut out = Vec::with_capacity(s.n_out * s.n_hidden);
        for o in 0..s.n_out {
            let r = base + o * (s.n_hidden + 1);
            out.extend_from_slice(&self.params[r..r + s.n_hidden]);
        }
        out
    }

    /// `b2`, length K.
    pub fn b2(&self) -> Vec<f64> {
        let s = self.shape;
        let base = s.n_hidden_params();
        (0..s.n_out)
            .map(|o| self.params[base + o * (s.n_hidden + 1) + s.n_hidden])
            .collect()
    }

    /// Assembles a network from separate row-major `W1 (N × n_in)`, `b1`, `W2 (K × N)`, `b2`.
    pub fn from_layers(
        shape: Shape,
        w1: &[f64],
        b1: &[f64],
        w2: &[f64],
        b2: &[f64],
    ) -> Result<Self> {
        let s = Shape::new(shape.n_in, shape.n_hidden, shape.n_out)?;
        for (what, got, expected) in [
            ("w1", w1.len(), s.n_hidden * s.n_in),
            ("b1", b1.len(), s.n_hidden),
            ("w2", w2.len(), s.n_out * s.n_hidden),
            ("b2", b2.len(), s.n_out),
        ] {
            if got != expected {
                return Err(NnError::ShapeMismatch {
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        let mut params = Vec::with_capacity(s.n_params());
        for j in 0..s.n_hidden {
            params.extend_from_slice(&w1[j * s.n_in..(j + 1) * s.n_in]);
            params.push(b1[j]);
        }
        for o in 0..s.n_out {
            params.extend_from_slice(&w2[o * s.n_hidden..(o + 1) * s.n_hidden]);
            params.push(b2[o]);
        }
        Self::from_params(s, params)
    }

    /// Forward pass for one (scaled) sample, allocation-free: `hidden` receives `tanh(W1·x + b1)`
    /// (length N) and `out` the K outputs. Lengths are checked.
    pub fn forward_into(&self, x: &[f64], hidden: &mut [f64], out: &mut [f64]) -> Result<()> {
        let s = self.shape;
        for (what, got, expected) in [
            ("input", x.len(), s.n_in),
            ("hidden buffer", hidden.len(), s.n_hidden),
            ("output buffer", out.len(), s.n_out),
        ] {
            if got != expected {
                return Err(NnError::ShapeMismatch {
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        crate::forward::forward(s, &self.params, x, hidden, out);
        Ok(())
    }

    /// Batched forward on a row-major `n × n_in` matrix of scaled inputs; returns the row-major
    /// `n × K` outputs. Uses faer kernels, chunked, with the given number of threads (0 = all).
    pub fn forward_batch(&self, inputs: &[f64], threads: usize) -> Result<Vec<f64>> {
        let s = self.shape;
        if !inputs.len().is_multiple_of(s.n_in) {
            return Err(NnError::ShapeMismatch {
                what: "batched inputs (a multiple of n_in)".into(),
                expected: s.n_in,
                got: inputs.len(),
            });
        }
        let n = inputs.len() / s.n_in;
        let mut out = vec![0.0; n * s.n_out];
        crate::kernels::forward_batch(
            s,
            &self.params,
            inputs,
            &mut out,
            crate::kernels::par(threads),
        );
        Ok(out)
    }
}
