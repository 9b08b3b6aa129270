//! Seeded measurement noise on an output signal.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Adds zero-mean Gaussian noise of standard deviation `std_amps` (A) to `current`.
/// The noise is a pure function of (`seed`, `stream`): use the sample index as the stream so that
/// every signal of a dataset gets its own, reproducible noise whatever the thread count.
pub fn add_measurement_noise(current: &mut [f64], std_amps: f64, seed: u64, stream: u64) {
    if std_amps == 0.0 {
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    for value in current.iter_mut() {
        *value += std_amps * standard_normal(&mut rng);
    }
}

/// One standard-normal draw (Box–Muller; the second value is discarded for simplicity).
pub fn standard_normal<R: Rng>(rng: &mut R) -> f64 {
    // 1 − u keeps the logarithm's argument in (0, 1].
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Root mean square of a signal.
pub fn rms(signal: &[f64]) -> f64 {
    if signal.is_empty() {
        return 0.0;
    }
    (signal.iter().map(|v| v * v).sum::<f64>() / signal.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_seeded_and_per_stream() {
        let mut a = vec![0.0; 1000];
        let mut b = vec![0.0; 1000];
        let mut c = vec![0.0; 1000];
        add_measurement_noise(&mut a, 0.5, 7, 1);
        add_measurement_noise(&mut b, 0.5, 7, 1);
        add_measurement_noise(&mut c, 0.5, 7, 2);
        assert_eq!(a, b);
        assert_ne!(a, c);
        let r = rms(&a);
        assert!((r - 0.5).abs() < 0.05, "rms {r}");
    }
}
