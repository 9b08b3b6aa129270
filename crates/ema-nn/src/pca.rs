//! Input processing by principal components, as MATLAB's `processpca`: the scaled inputs are
//! centred and rotated onto the principal axes of the training inputs, and the axes whose
//! variance is below a fraction of the total are dropped.
//!
//! The projection is a rotation without centring: the kept coordinates are `A·x`, with `A` the
//! kept axes as rows, so a first-layer row `w` on them is the row `w·A` on the raw inputs and
//! the biases mean what they mean there.
//!
//! The point is LM's cost: its JᵀJ grows with the square and its Cholesky with the cube of the
//! first layer's size, and signals sampled every 5 ms are smooth, so most of their 100
//! dimensions carry almost no variance. The network trains on the `r` kept components; the
//! rotation is orthonormal, so the L2 penalty means what it meant on the raw inputs, and the
//! trained network is a network on the raw inputs whose first-layer weights are confined to the
//! kept subspace. [`InputPca::fold`] writes it back as exactly that network: a saved model has
//! the raw inputs, and everything that reads models (inference, export) is unchanged.

use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

use crate::data::Dataset;
use crate::error::{NnError, Result};
use crate::network::{Network, Shape};

/// The principal axes of a set of inputs, and the ones kept.
#[derive(Clone, Debug, PartialEq)]
pub struct InputPca {
    n_in: usize,
    /// Axes with less than this fraction of the total variance were dropped.
    min_fraction: f64,
    /// The kept axes, one per row (`r × n_in`, row-major), largest variance first.
    axes: Vec<f64>,
    /// The variance along each kept axis.
    variances: Vec<f64>,
    /// The inputs' total variance (the covariance's trace).
    total_variance: f64,
}

/// What a model records of the input processing it was trained with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PcaInfo {
    /// Axes with less than this fraction of the total variance were dropped.
    pub min_fraction: f64,
    /// Axes kept: the size of the first layer during training.
    pub components: usize,
    /// Inputs of the model (the raw inputs the axes were folded back onto).
    pub of_inputs: usize,
    /// Fraction of the training inputs' variance the kept axes carry.
    pub kept_variance: f64,
}

impl InputPca {
    /// The principal axes of `inputs` (row-major, `n_in` per row) whose variance is at least
    /// `min_fraction` of the total (at least one axis); with `weights`, of the inputs each
    /// counted its row weight's times.
    pub fn fit(
        inputs: &[f64],
        n_in: usize,
        weights: Option<&[f64]>,
        min_fraction: f64,
    ) -> Result<Self> {
        let rows = inputs.len() / n_in.max(1);
        if rows < 2 {
            return Err(NnError::InvalidParam {
                name: "input_pca",
                value: format!("{rows} training signal(s)"),
                expected: "at least 2 training signals to find principal axes",
            });
        }
        let weight = |r: usize| weights.map_or(1.0, |w| w[r]);
        let total: f64 = weights.map_or(rows as f64, |w| w.iter().sum());
        let mut mean = vec![0.0; n_in];
        for (r, row) in inputs.chunks_exact(n_in).enumerate() {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += weight(r) * x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= total);
        // Rows scaled by √w, so that CᵀC sums w·(x − mean)(x − mean)ᵀ.
        let centred = Mat::from_fn(rows, n_in, |r, i| {
            (inputs[r * n_in + i] - mean[i]) * weight(r).sqrt()
        });
        let covariance = centred.transpose() * &centred * (1.0 / total);
        let eigen =
            covariance
                .self_adjoint_eigen(Side::Lower)
                .map_err(|e| NnError::InvalidParam {
                    name: "input_pca",
                    value: format!("{e:?}"),
                    expected: "inputs whose covariance has an eigendecomposition",
                })?;
        let values = eigen.S().column_vector();
        let total_variance: f64 = (0..n_in).map(|i| values[i].max(0.0)).sum();
        // Eigenvalues come in increasing order; keep the largest first.
        let kept: Vec<usize> = (0..n_in)
            .rev()
            .enumerate()
            .filter(|&(rank, i)| rank == 0 || values[i] >= min_fraction * total_variance)
            .map(|(_, i)| i)
            .collect();
        let vectors = eigen.U();
        let axes = kept
            .iter()
            .flat_map(|&c| (0..n_in).map(move |i| vectors[(i, c)]))
            .collect();
        Ok(Self {
            n_in,
            min_fraction,
            axes,
            variances: kept.iter().map(|&c| values[c]).collect(),
            total_variance,
        })
    }

    /// Number of kept axes.
    pub fn n_components(&self) -> usize {
        self.variances.len()
    }

    /// The record a model keeps of this processing.
    pub fn info(&self) -> PcaInfo {
        PcaInfo {
            min_fraction: self.min_fraction,
            components: self.n_components(),
            of_inputs: self.n_in,
            kept_variance: self.variances.iter().sum::<f64>() / self.total_variance,
        }
    }

    /// `data` with its inputs replaced by their coordinates on the kept axes, `A·x`.
    pub fn project(&self, data: &Dataset) -> Result<Dataset> {
        let r = self.n_components();
        let mut out = Vec::with_capacity(data.n_samples() * r);
        for row in data.inputs().chunks_exact(self.n_in) {
            for axis in self.axes.chunks_exact(self.n_in) {
                out.push(axis.iter().zip(row).map(|(a, x)| a * x).sum());
            }
        }
        Dataset::new(out, data.targets().to_vec(), r, data.n_outputs())?
            .with_weights(data.weights().map(<[f64]>::to_vec))
    }

    /// The network on the kept components that computes what `network` (on the raw inputs)
    /// computes on inputs inside the kept subspace: `W1 ← W1·Aᵀ`, biases unchanged. It is
    /// how training starts where training on the raw inputs would (the same initial weights,
    /// restricted), so that the two follow nearly the same path; [`InputPca::fold`] undoes it.
    pub fn restrict(&self, network: &Network) -> Result<Network> {
        let shape = network.shape();
        let (r, n_in, n) = (self.n_components(), self.n_in, shape.n_hidden);
        let reduced = Shape::new(r, n, shape.n_out)?;
        let p = network.params();
        let mut params = Vec::with_capacity(reduced.n_params());
        for j in 0..n {
            let w = &p[j * (n_in + 1)..(j + 1) * (n_in + 1)];
            params.extend(
                self.axes
                    .chunks_exact(n_in)
                    .map(|axis| axis.iter().zip(w).map(|(a, w)| a * w).sum::<f64>()),
            );
            params.push(w[n_in]);
        }
        params.extend_from_slice(&p[shape.n_hidden_params()..]);
        Network::from_params(reduced, params)
    }

    /// The network on the raw inputs that computes what `network` (on the kept components)
    /// computes: `W1 ← W1·A`; the biases and the output layer are unchanged.
    pub fn fold(&self, network: &Network) -> Result<Network> {
        let shape = network.shape();
        let (r, n_in, n) = (self.n_components(), self.n_in, shape.n_hidden);
        let full = Shape::new(n_in, n, shape.n_out)?;
        let p = network.params();
        let mut params = Vec::with_capacity(full.n_params());
        for j in 0..n {
            let w = &p[j * (r + 1)..(j + 1) * (r + 1)];
            let weights: Vec<f64> = (0..n_in)
                .map(|i| (0..r).map(|c| w[c] * self.axes[c * n_in + i]).sum())
                .collect();
            params.extend_from_slice(&weights);
            params.push(w[r]);
        }
        params.extend_from_slice(&p[shape.n_hidden_params()..]);
        Network::from_params(full, params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inputs that vary along two directions of four, with a third direction of tiny variance.
    fn inputs() -> Vec<f64> {
        (0..200)
            .flat_map(|s| {
                let (a, b, c) = ((s as f64 * 0.37).sin(), (s as f64 * 0.11).cos(), 1e-4);
                let t = c * (s as f64 * 0.73).sin();
                [a + b + 0.3, a - b, 2.0 * a + t, b - t - 0.1]
            })
            .collect()
    }

    #[test]
    fn keeps_the_axes_above_the_fraction_largest_first() {
        let pca = InputPca::fit(&inputs(), 4, None, 1e-3).unwrap();
        assert_eq!(pca.n_components(), 2);
        assert!(pca.variances[0] >= pca.variances[1]);
        assert!(pca.info().kept_variance > 0.999_999);
        let all = InputPca::fit(&inputs(), 4, None, 1e-12).unwrap();
        assert_eq!(
            all.n_components(),
            3,
            "the fourth direction has no variance at all"
        );
        // The axes are orthonormal.
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..4)
                    .map(|i| all.axes[a * 4 + i] * all.axes[b * 4 + i])
                    .sum();
                assert!((dot - if a == b { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn the_folded_network_computes_what_the_projected_one_does() {
        let raw = inputs();
        let pca = InputPca::fit(&raw, 4, None, 1e-3).unwrap();
        let data = Dataset::new(raw.clone(), vec![0.0; 200 * 2], 4, 2).unwrap();
        let projected = pca.project(&data).unwrap();
        let shape = Shape::new(pca.n_components(), 3, 2).unwrap();
        let small = Network::nguyen_widrow(shape, 5).unwrap();
        let full = pca.fold(&small).unwrap();
        assert_eq!(full.shape().n_in, 4);
        let want = small.forward_batch(projected.inputs(), 1).unwrap();
        let got = full.forward_batch(&raw, 1).unwrap();
        for (a, b) in want.iter().zip(&got) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn restricting_then_folding_is_a_projection() {
        let pca = InputPca::fit(&inputs(), 4, None, 1e-3).unwrap();
        let full = Network::nguyen_widrow(Shape::new(4, 3, 2).unwrap(), 7).unwrap();
        let once = pca.fold(&pca.restrict(&full).unwrap()).unwrap();
        let twice = pca.fold(&pca.restrict(&once).unwrap()).unwrap();
        for (a, b) in once.params().iter().zip(twice.params()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        // Biases and the output layer pass through untouched.
        let shape = full.shape();
        for j in 0..shape.n_hidden {
            let bias = j * (shape.n_in + 1) + shape.n_in;
            assert_eq!(once.params()[bias], full.params()[bias]);
        }
        let out = shape.n_hidden_params();
        assert_eq!(once.params()[out..], full.params()[out..]);
    }

    #[test]
    fn too_few_signals_are_refused() {
        assert!(InputPca::fit(&[1.0, 2.0], 2, None, 1e-3).is_err());
    }
}
