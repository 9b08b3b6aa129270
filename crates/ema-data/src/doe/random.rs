//! Seeded randomness for the designs: ChaCha8 streams keyed by (seed, purpose, index), and
//! keyed permutations of 0..n that map any single index in O(1) (Latin hypercube strata).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What a random stream is for; part of its key so that no two uses share numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(crate) enum Purpose {
    /// Latin hypercube: the per-dimension permutation keys.
    LhsPermutation = 1,
    /// Latin hypercube: the jitter inside each stratum.
    LhsJitter = 2,
    /// Sobol: the per-dimension scrambling words.
    SobolScramble = 3,
    /// Uniform random points.
    Uniform = 4,
}

/// The ChaCha8 generator for (seed, purpose, part, dimension) on stream `stream` (usually a
/// point index): a pure function of its arguments.
pub(crate) fn stream_rng(
    seed: u64,
    purpose: Purpose,
    part: usize,
    dim: usize,
    stream: u64,
) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8] = purpose as u8;
    key[9..17].copy_from_slice(&(part as u64).to_le_bytes());
    key[17..25].copy_from_slice(&(dim as u64).to_le_bytes());
    key[25..32].copy_from_slice(b"emaprog");
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(stream);
    rng
}

const ROUNDS: usize = 6;

/// A keyed bijection of 0..n: a balanced Feistel network on the smallest even-bit power of two
/// ≥ n, cycle-walked back into range. Any index maps in a few hash evaluations, so a Latin
/// hypercube point is computable on its own (shards, resume) without building the permutation.
#[derive(Debug, Clone)]
pub(crate) struct Permutation {
    n: u64,
    half_bits: u32,
    keys: [u64; ROUNDS],
}

impl Permutation {
    /// The permutation of 0..n keyed by `rng` (which it consumes six words of).
    pub(crate) fn new(n: u64, rng: &mut ChaCha8Rng) -> Self {
        let bits = 64 - n.saturating_sub(1).leading_zeros();
        let half_bits = bits.div_ceil(2).max(1);
        let mut keys = [0u64; ROUNDS];
        for key in &mut keys {
            *key = rng.random();
        }
        Self { n, half_bits, keys }
    }

    fn encrypt(&self, x: u64) -> u64 {
        let mask = (1u64 << self.half_bits) - 1;
        let (mut left, mut right) = (x >> self.half_bits, x & mask);
        for &key in &self.keys {
            let f = mix(right ^ key) & mask;
            (left, right) = (right, left ^ f);
        }
        (left << self.half_bits) | right
    }

    /// The image of `i` (< n).
    pub(crate) fn apply(&self, i: u64) -> u64 {
        debug_assert!(i < self.n);
        let mut x = i;
        loop {
            x = self.encrypt(x);
            if x < self.n {
                return x;
            }
        }
    }
}

/// SplitMix64's finaliser: a fast, well-mixed 64-bit hash.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permutations_are_bijections() {
        for n in [1u64, 2, 3, 5, 16, 17, 100, 1000, 3000] {
            let p = Permutation::new(n, &mut stream_rng(7, Purpose::LhsPermutation, 0, 0, 0));
            let mut seen = vec![false; n as usize];
            for i in 0..n {
                let j = p.apply(i);
                assert!(j < n);
                assert!(!seen[j as usize], "n = {n}: {j} twice");
                seen[j as usize] = true;
            }
        }
    }

    #[test]
    fn permutations_depend_on_the_key() {
        let a = Permutation::new(100, &mut stream_rng(1, Purpose::LhsPermutation, 0, 0, 0));
        let b = Permutation::new(100, &mut stream_rng(2, Purpose::LhsPermutation, 0, 0, 0));
        let ia: Vec<u64> = (0..100).map(|i| a.apply(i)).collect();
        let ib: Vec<u64> = (0..100).map(|i| b.apply(i)).collect();
        assert_ne!(ia, ib);
        assert_ne!(ia, (0..100).collect::<Vec<_>>());
    }

    #[test]
    fn streams_differ_by_every_key_part() {
        let first = |seed, purpose, part, dim, stream| -> u64 {
            stream_rng(seed, purpose, part, dim, stream).random()
        };
        let base = first(0, Purpose::Uniform, 0, 0, 0);
        assert_eq!(base, first(0, Purpose::Uniform, 0, 0, 0));
        assert_ne!(base, first(1, Purpose::Uniform, 0, 0, 0));
        assert_ne!(base, first(0, Purpose::LhsJitter, 0, 0, 0));
        assert_ne!(base, first(0, Purpose::Uniform, 1, 0, 0));
        assert_ne!(base, first(0, Purpose::Uniform, 0, 1, 0));
        assert_ne!(base, first(0, Purpose::Uniform, 0, 0, 1));
    }
}
