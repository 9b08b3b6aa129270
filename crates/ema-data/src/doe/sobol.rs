//! Sobol' low-discrepancy points with the Joe–Kuo direction numbers (`new-joe-kuo-6.21201`),
//! in Gray-code order (the order of Joe and Kuo's reference program and of SciPy), 32-bit
//! resolution, optionally scrambled.

use serde::{Deserialize, Serialize};

/// Dimensions supported: the first 21 of `new-joe-kuo-6.21201` (the fault space needs 8).
pub const MAX_DIMS: usize = 21;

/// Most points a Sobol part may hold: the 32-bit sequence has 2^32 distinct points.
pub const MAX_POINTS: u64 = 1 << 32;

/// `(s, a, m_1..m_s)` of dimensions 2..=21 in `new-joe-kuo-6.21201` (dimension 1 is the van
/// der Corput sequence, all m = 1). s is the degree of the primitive polynomial, a its inner
/// coefficients, m the initial direction integers.
const JOE_KUO: [(u32, u32, &[u32]); MAX_DIMS - 1] = [
    (1, 0, &[1]),
    (2, 1, &[1, 3]),
    (3, 1, &[1, 3, 1]),
    (3, 2, &[1, 1, 1]),
    (4, 1, &[1, 1, 3, 3]),
    (4, 4, &[1, 3, 5, 13]),
    (5, 2, &[1, 1, 5, 5, 17]),
    (5, 4, &[1, 1, 5, 5, 5]),
    (5, 7, &[1, 1, 7, 11, 19]),
    (5, 11, &[1, 1, 5, 1, 1]),
    (5, 13, &[1, 1, 1, 3, 11]),
    (5, 14, &[1, 3, 5, 5, 31]),
    (6, 1, &[1, 3, 3, 9, 7, 49]),
    (6, 13, &[1, 1, 1, 15, 21, 21]),
    (6, 16, &[1, 3, 1, 13, 27, 49]),
    (6, 19, &[1, 1, 1, 15, 7, 5]),
    (6, 22, &[1, 3, 1, 15, 13, 25]),
    (6, 25, &[1, 1, 5, 5, 19, 61]),
    (7, 1, &[1, 3, 7, 11, 23, 15, 103]),
    (7, 4, &[1, 3, 7, 13, 13, 15, 69]),
];

/// How Sobol points are randomised (seeded by the dataset seed, per part and dimension).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scramble {
    /// The plain Joe–Kuo sequence (its first point is the box's lower corner).
    #[default]
    None,
    /// Random digital shift: every point XOR one random 32-bit word per dimension.
    Shift,
    /// Owen-style nested uniform scrambling (Burley's 2020 hash-based approximation).
    Owen,
}

impl Scramble {
    /// `"none"`, `"shift"` or `"owen"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Scramble::None => "none",
            Scramble::Shift => "shift",
            Scramble::Owen => "owen",
        }
    }
}

/// The 32 direction numbers of every supported dimension, most significant bit first.
#[derive(Debug, Clone)]
pub struct Directions {
    v: [[u32; 32]; MAX_DIMS],
}

impl Directions {
    /// Builds the direction numbers of all [`MAX_DIMS`] dimensions.
    pub fn new() -> Self {
        let mut v = [[0u32; 32]; MAX_DIMS];
        for (b, word) in v[0].iter_mut().enumerate() {
            *word = 1u32 << (31 - b);
        }
        for (d, &(s, a, m)) in JOE_KUO.iter().enumerate() {
            let row = &mut v[d + 1];
            let s = s as usize;
            for b in 0..32 {
                row[b] = if b < s {
                    m[b] << (31 - b)
                } else {
                    let mut x = row[b - s] ^ (row[b - s] >> s);
                    for k in 1..s {
                        if (a >> (s - 1 - k)) & 1 == 1 {
                            x ^= row[b - k];
                        }
                    }
                    x
                };
            }
        }
        Self { v }
    }

    /// Coordinate `dim` (0-based, < [`MAX_DIMS`]) of point `index` (< 2^32) as a 32-bit
    /// fraction: the point is `word / 2^32`.
    pub fn word(&self, dim: usize, index: u64) -> u32 {
        let gray = index ^ (index >> 1);
        let mut x = 0u32;
        let mut bits = gray;
        let mut b = 0;
        while bits != 0 && b < 32 {
            if bits & 1 == 1 {
                x ^= self.v[dim][b];
            }
            bits >>= 1;
            b += 1;
        }
        x
    }
}

impl Default for Directions {
    fn default() -> Self {
        Self::new()
    }
}

/// Owen-style nested uniform scramble of a 32-bit fraction: each digit is flipped by a hash of
/// the seed and the more significant digits only (Burley, "Practical Hash-based Owen
/// Scrambling", JCGT 2020), so nets stay nets.
pub fn owen_scramble(x: u32, seed: u32) -> u32 {
    let mut v = x.reverse_bits();
    v ^= v.wrapping_mul(0x3d20_adea);
    v = v.wrapping_add(seed);
    v = v.wrapping_mul((seed >> 16) | 1);
    v ^= v.wrapping_mul(0x0552_6c56);
    v ^= v.wrapping_mul(0x53a2_2864);
    v.reverse_bits()
}

/// A 32-bit fraction as an f64 in [0, 1).
pub fn to_unit(word: u32) -> f64 {
    f64::from(word) * (1.0 / 4_294_967_296.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(dirs: &Directions, index: u64, dims: usize) -> Vec<f64> {
        (0..dims).map(|d| to_unit(dirs.word(d, index))).collect()
    }

    /// Reference points from SciPy 1.x `qmc.Sobol(d, scramble=False)` (Joe–Kuo 6.21201, Gray
    /// code order), an independent implementation.
    #[test]
    fn first_points_match_joe_kuo() {
        let dirs = Directions::new();
        let expected: [[f64; 8]; 8] = [
            [0.0; 8],
            [0.5; 8],
            [0.75, 0.25, 0.25, 0.25, 0.75, 0.75, 0.25, 0.75],
            [0.25, 0.75, 0.75, 0.75, 0.25, 0.25, 0.75, 0.25],
            [0.375, 0.375, 0.625, 0.875, 0.375, 0.125, 0.375, 0.875],
            [0.875, 0.875, 0.125, 0.375, 0.875, 0.625, 0.875, 0.375],
            [0.625, 0.125, 0.875, 0.625, 0.625, 0.875, 0.125, 0.125],
            [0.125, 0.625, 0.375, 0.125, 0.125, 0.375, 0.625, 0.625],
        ];
        for (i, row) in expected.iter().enumerate() {
            assert_eq!(point(&dirs, i as u64, 8), row.to_vec(), "point {i}");
        }
        let p15 = [
            0.0625, 0.9375, 0.5625, 0.3125, 0.6875, 0.1875, 0.8125, 0.3125,
        ];
        assert_eq!(point(&dirs, 15, 8), p15.to_vec());
    }

    #[test]
    fn far_points_match_scipy_in_21_dims() {
        let dirs = Directions::new();
        let p1000 = [
            0.2197265625,
            0.0966796875,
            0.5185546875,
            0.6767578125,
            0.2802734375,
            0.9072265625,
            0.0458984375,
            0.8994140625,
            0.5009765625,
            0.0693359375,
            0.0849609375,
            0.2548828125,
            0.1611328125,
            0.3837890625,
            0.1435546875,
            0.3701171875,
            0.7197265625,
            0.3447265625,
            0.9912109375,
            0.7255859375,
            0.5224609375,
        ];
        assert_eq!(point(&dirs, 1000, 21), p1000.to_vec());
        let p400000 = [
            0.015268325805664062,
            0.11487007141113281,
            0.7174205780029297,
            0.21212196350097656,
            0.1886310577392578,
            0.4586315155029297,
            0.024019241333007812,
            0.7005786895751953,
            0.0053501129150390625,
            0.31812095642089844,
            0.06576347351074219,
            0.5967273712158203,
            0.8748455047607422,
            0.43627357482910156,
            0.2379322052001953,
            0.8371028900146484,
            0.14806175231933594,
            0.7998561859130859,
            0.08888053894042969,
            0.16542625427246094,
            0.10635566711425781,
        ];
        assert_eq!(point(&dirs, 400_000, 21), p400000.to_vec());
        let p = [
            0.9758977368474007,
            0.792431928217411,
            0.006405912339687347,
            0.9087876752018929,
            0.874858446419239,
            0.8513608798384666,
            0.9753075316548347,
            0.6922742202877998,
        ];
        let got = point(&dirs, 123_456_789, 8);
        for (g, e) in got.iter().zip(p) {
            assert!((g - e).abs() < 1e-9, "{g} vs {e}");
        }
    }

    /// The first 2^m points of dimensions 1 and 2 form a (0, m, 2)-net: every elementary box
    /// of volume 2^-m holds exactly one point; scrambling must keep that.
    #[test]
    fn nets_survive_scrambling() {
        let dirs = Directions::new();
        let m = 8u32;
        let n = 1usize << m;
        for scramble in [Scramble::None, Scramble::Shift, Scramble::Owen] {
            let words: Vec<(u32, u32)> = (0..n as u64)
                .map(|i| {
                    let (a, b) = (dirs.word(0, i), dirs.word(1, i));
                    match scramble {
                        Scramble::None => (a, b),
                        Scramble::Shift => (a ^ 0x9e37_79b9, b ^ 0x7f4a_7c15),
                        Scramble::Owen => (owen_scramble(a, 17), owen_scramble(b, 99)),
                    }
                })
                .collect();
            for ax in 0..=m {
                let ay = m - ax;
                let mut seen = vec![false; n];
                for &(a, b) in &words {
                    let cx = if ax == 0 {
                        0
                    } else {
                        (a >> (32 - ax)) as usize
                    };
                    let cy = if ay == 0 {
                        0
                    } else {
                        (b >> (32 - ay)) as usize
                    };
                    let cell = (cx << ay) | cy;
                    assert!(!seen[cell], "{scramble:?}: box {ax}x{ay} cell {cell} twice");
                    seen[cell] = true;
                }
            }
        }
    }

    #[test]
    fn owen_scramble_changes_points_and_depends_on_seed() {
        let dirs = Directions::new();
        let a: Vec<u32> = (0..64).map(|i| owen_scramble(dirs.word(2, i), 1)).collect();
        let b: Vec<u32> = (0..64).map(|i| owen_scramble(dirs.word(2, i), 2)).collect();
        let plain: Vec<u32> = (0..64).map(|i| dirs.word(2, i)).collect();
        assert_ne!(a, b);
        assert_ne!(a, plain);
    }
}
