//! Balanced output errors: training that counts each output's error in a unit of its own.
//!
//! `mapminmax` scales every target to [-1, 1], so the squared error the trainer minimises weighs
//! an output by its range alone. When the outputs can be estimated to very different precisions
//! (k2 to 0.003, k3 to 0.013 at 1 % noise in the simple case), the sum is dominated by the
//! hardest ones and the network spends little of its capacity on the others. With an error scale
//! per output — e.g. its Cramér–Rao bound, the precision the signal allows — the trainer
//! minimises `Σ_j (e_j / scale_j)²` in the outputs' own units instead.
//!
//! It is done by scaling: the network trains on the `mapminmax` targets multiplied by a gain
//! `g_j ∝ 1 / (gain_j · scale_j)` (their root mean square 1, so the penalty and the damping keep
//! their usual size), and since its output layer is linear, dividing that layer's row `j` by
//! `g_j` gives the network of the plain `mapminmax` targets. The saved model is an ordinary one.

use crate::error::{NnError, Result};
use crate::network::Network;
use crate::scaler::MinMaxScaler;

/// The gains of the scaled targets the network trains on.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputBalance {
    gains: Vec<f64>,
}

impl OutputBalance {
    /// The gains that weigh output `j`'s error in units of `scales[j]` (in the targets' raw
    /// units), for targets scaled by `targets`.
    pub fn new(scales: &[f64], targets: &MinMaxScaler) -> Result<Self> {
        if scales.len() != targets.len() {
            return Err(NnError::ShapeMismatch {
                what: "error_scales (one per output)".into(),
                expected: targets.len(),
                got: scales.len(),
            });
        }
        let raw: Vec<f64> = scales
            .iter()
            .zip(&targets.gain)
            .map(|(s, g)| 1.0 / (s * g.abs()))
            .collect();
        let rms = (raw.iter().map(|g| g * g).sum::<f64>() / raw.len() as f64).sqrt();
        Ok(Self {
            gains: raw.iter().map(|g| g / rms).collect(),
        })
    }

    /// The gain of each output.
    pub fn gains(&self) -> &[f64] {
        &self.gains
    }

    /// Multiplies the scaled targets (row-major, one row per signal) by the gains.
    pub fn apply(&self, targets: &mut [f64]) {
        for row in targets.chunks_exact_mut(self.gains.len()) {
            for (t, g) in row.iter_mut().zip(&self.gains) {
                *t *= g;
            }
        }
    }

    /// The network of the plain scaled targets from one trained on the balanced ones: each
    /// output's weights and bias divided by its gain.
    pub fn fold(&self, network: &Network) -> Result<Network> {
        let shape = network.shape();
        let mut params = network.params().to_vec();
        let row = shape.n_hidden + 1;
        let outputs = &mut params[shape.n_hidden_params()..];
        for (w, g) in outputs.chunks_exact_mut(row).zip(&self.gains) {
            for x in w {
                *x /= g;
            }
        }
        Network::from_params(shape, params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::Shape;

    fn targets() -> MinMaxScaler {
        // Output 0 spans [0, 1], output 1 spans [0, 4].
        MinMaxScaler::fit(&[0.0, 0.0, 1.0, 4.0], 2).unwrap()
    }

    #[test]
    fn gains_weigh_each_error_in_its_own_scale_with_unit_rms() {
        let b = OutputBalance::new(&[0.01, 0.01], &targets()).unwrap();
        let g = b.gains();
        // The same raw error scale: output 1's scaled targets are 4 times narrower, so its gain
        // is 4 times larger, and a raw error of 0.01 on either weighs the same.
        assert!((g[1] / g[0] - 4.0).abs() < 1e-12);
        assert!(((g[0] * g[0] + g[1] * g[1]) / 2.0 - 1.0).abs() < 1e-12);
        let s = targets();
        assert!((0.01 * s.gain[0] * g[0] - 0.01 * s.gain[1] * g[1]).abs() < 1e-15);
        assert!(OutputBalance::new(&[0.01], &s).is_err());
    }

    #[test]
    fn the_folded_network_predicts_the_plain_targets() {
        let b = OutputBalance::new(&[0.002, 0.05], &targets()).unwrap();
        let net = Network::nguyen_widrow(Shape::new(3, 4, 2).unwrap(), 1).unwrap();
        let folded = b.fold(&net).unwrap();
        let x = [0.3, -0.2, 0.7];
        let (mut h, mut y, mut yf) = ([0.0; 4], [0.0; 2], [0.0; 2]);
        net.forward_into(&x, &mut h, &mut y).unwrap();
        folded.forward_into(&x, &mut h, &mut yf).unwrap();
        // Balanced output y_j = g_j · plain output.
        for j in 0..2 {
            assert!((y[j] - b.gains()[j] * yf[j]).abs() < 1e-12, "{j}");
        }
        let mut t = vec![1.0, 1.0, -0.5, 0.5];
        b.apply(&mut t);
        assert_eq!(
            t,
            [
                b.gains()[0],
                b.gains()[1],
                -0.5 * b.gains()[0],
                0.5 * b.gains()[1]
            ]
        );
    }
}
