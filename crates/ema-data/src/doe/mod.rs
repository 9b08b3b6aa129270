//! Designs of experiments over the fault space: which fault vectors a training database holds.
//!
//! A [`Design`] chooses a subset of k1..k8 (the others stay nominal), a box `[lo, hi]` per chosen
//! fault and a list of [`Part`]s — a full factorial grid, a Latin hypercube, a Sobol sequence or
//! uniform random points — each contributing a number of points. Points are numbered 0..len in
//! part order, and point `i` is a pure function of (design, seed, i): shards, resumed runs and
//! thread counts can never change a database. Build a [`Sampler`] once to evaluate many points.
//!
//! ```
//! use ema_data::doe::Design;
//! let design = Design::simple();
//! assert_eq!(design.len(), 6_125);
//! let sampler = design.sampler(0);
//! let p = sampler.point(0).unwrap();
//! assert_eq!(&p.k.values()[..5], &[0.25; 5]);
//! ```

mod file;
mod random;
pub mod sobol;

pub use file::{DesignFile, PartFile};
pub use sobol::Scramble;

use ema_sim::{FaultVector, K_NAMES, K_NOMINAL, N_FAULTS};
use rand::Rng;
use random::{Permutation, Purpose, stream_rng};
use serde::{Deserialize, Serialize};
use std::fmt;

/// The paper's fault box: every considered k in [0.25, 0.75].
pub const PAPER_BOX: (f64, f64) = (0.25, 0.75);

/// Most points a design may hold (2^40, far beyond any database this project writes).
pub const MAX_POINTS: u64 = 1 << 40;

/// Why a design was refused, or a point could not be produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// A field with a value outside what is allowed.
    #[error("design field `{field}` = {value}: allowed {allowed}")]
    Field {
        /// Path of the field, e.g. `parts[1].count`.
        field: String,
        /// The rejected value, as written.
        value: String,
        /// What would have been accepted.
        allowed: String,
    },
    /// A design file that is not valid TOML/JSON for the design schema (the parser's message
    /// names the line and the field).
    #[error("design file {path}: {message}")]
    Parse {
        /// The file (or `<text>`).
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A design file that could not be read.
    #[error("cannot read design file {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// A point index past the end of the design.
    #[error("design point {index} does not exist: the design has {len} points (0..{len})")]
    IndexOutOfRange {
        /// The requested index.
        index: u64,
        /// The design's number of points.
        len: u64,
    },
}

impl DesignError {
    pub(crate) fn field(
        field: impl Into<String>,
        value: impl fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        DesignError::Field {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// The kind of a design part; also the `part` column of a database.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PartKind {
    /// Full factorial grid.
    Grid,
    /// Latin hypercube.
    Lhs,
    /// Sobol sequence.
    Sobol,
    /// Uniform random points.
    Random,
}

impl PartKind {
    /// All kinds, in declaration order.
    pub const ALL: [PartKind; 4] = [
        PartKind::Grid,
        PartKind::Lhs,
        PartKind::Sobol,
        PartKind::Random,
    ];

    /// `"grid"`, `"lhs"`, `"sobol"` or `"random"`.
    pub fn as_str(self) -> &'static str {
        match self {
            PartKind::Grid => "grid",
            PartKind::Lhs => "lhs",
            PartKind::Sobol => "sobol",
            PartKind::Random => "random",
        }
    }

    /// The kind named `name`, if any.
    pub fn from_name(name: &str) -> Option<PartKind> {
        PartKind::ALL.into_iter().find(|k| k.as_str() == name)
    }
}

impl fmt::Display for PartKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One part of a design.
#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    /// Full factorial grid: `levels[d]` equally spaced nodes over `[lo_d, hi_d]` per chosen fault
    /// (one level: the box centre), all combinations, the first fault varying slowest.
    Grid {
        /// Nodes per chosen fault, each ≥ 1.
        levels: Vec<u32>,
    },
    /// Latin hypercube of `count` points: each fault's range cut into `count` equal strata with
    /// exactly one point in each, uniformly placed inside its stratum.
    Lhs {
        /// Number of points, ≥ 1.
        count: u64,
    },
    /// The first `count` points of the Joe–Kuo Sobol sequence (best balanced when `count` is a
    /// power of two).
    Sobol {
        /// Number of points, 1..=2^32.
        count: u64,
        /// Randomisation of the sequence.
        scramble: Scramble,
    },
    /// `count` independent uniform points in the box (test sets).
    Random {
        /// Number of points, ≥ 1.
        count: u64,
    },
}

impl Part {
    /// The part's kind.
    pub fn kind(&self) -> PartKind {
        match self {
            Part::Grid { .. } => PartKind::Grid,
            Part::Lhs { .. } => PartKind::Lhs,
            Part::Sobol { .. } => PartKind::Sobol,
            Part::Random { .. } => PartKind::Random,
        }
    }

    /// Number of points the part contributes (saturating for absurd grids; validation refuses
    /// those).
    pub fn count(&self) -> u64 {
        match self {
            Part::Grid { levels } => levels
                .iter()
                .try_fold(1u64, |acc, &l| acc.checked_mul(u64::from(l)))
                .unwrap_or(u64::MAX),
            Part::Lhs { count } | Part::Sobol { count, .. } | Part::Random { count } => *count,
        }
    }
}

/// A validated design of experiments. See the module documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    name: String,
    faults: Vec<usize>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    parts: Vec<Part>,
    starts: Vec<u64>,
}

impl Design {
    /// Validates a design. `faults` are 0-based fault indices (k1 = 0), `lo`/`hi` one bound per
    /// chosen fault, each in [0, 1] with lo ≤ hi.
    pub fn new(
        name: impl Into<String>,
        faults: Vec<usize>,
        lo: Vec<f64>,
        hi: Vec<f64>,
        parts: Vec<Part>,
    ) -> Result<Self, DesignError> {
        let name = name.into();
        if name.is_empty()
            || name.len() > 64
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(DesignError::field(
                "name",
                format!("{name:?}"),
                "1 to 64 characters from A-Z a-z 0-9 - _ .",
            ));
        }
        if faults.is_empty() {
            return Err(DesignError::field(
                "faults",
                "[]",
                "a non-empty list of distinct names from k1..k8",
            ));
        }
        for (i, &f) in faults.iter().enumerate() {
            if f >= N_FAULTS {
                return Err(DesignError::field(format!("faults[{i}]"), f + 1, "k1..k8"));
            }
            if faults[..i].contains(&f) {
                return Err(DesignError::field(
                    format!("faults[{i}]"),
                    K_NAMES[f],
                    "each fault at most once",
                ));
            }
        }
        let d = faults.len();
        for (field, bounds) in [("lo", &lo), ("hi", &hi)] {
            if bounds.len() != d {
                return Err(DesignError::field(
                    field,
                    format!("{} values", bounds.len()),
                    format!("one number, or one per chosen fault ({d})"),
                ));
            }
            for (i, &v) in bounds.iter().enumerate() {
                if !v.is_finite() || !(0.0..=1.0).contains(&v) {
                    return Err(DesignError::field(
                        format!("{field}[{i}]"),
                        v,
                        "a number in [0, 1]",
                    ));
                }
            }
        }
        for i in 0..d {
            if lo[i] > hi[i] {
                return Err(DesignError::field(
                    format!("hi[{i}]"),
                    hi[i],
                    format!("≥ lo[{i}] = {}", lo[i]),
                ));
            }
        }
        if parts.is_empty() {
            return Err(DesignError::field("parts", "[]", "at least one part"));
        }
        let mut starts = Vec::with_capacity(parts.len() + 1);
        let mut total = 0u64;
        for (p, part) in parts.iter().enumerate() {
            starts.push(total);
            match part {
                Part::Grid { levels } => {
                    if levels.len() != d {
                        return Err(DesignError::field(
                            format!("parts[{p}].levels"),
                            format!("{} values", levels.len()),
                            format!("one number, or one per chosen fault ({d})"),
                        ));
                    }
                    if let Some(i) = levels.iter().position(|&l| l == 0) {
                        return Err(DesignError::field(
                            format!("parts[{p}].levels[{i}]"),
                            0,
                            "≥ 1",
                        ));
                    }
                }
                Part::Lhs { count } | Part::Random { count } | Part::Sobol { count, .. } => {
                    if *count == 0 {
                        return Err(DesignError::field(format!("parts[{p}].count"), 0, "≥ 1"));
                    }
                    if let Part::Sobol { count, .. } = part
                        && *count > sobol::MAX_POINTS
                    {
                        return Err(DesignError::field(
                            format!("parts[{p}].count"),
                            count,
                            "1..=4294967296 (2^32)",
                        ));
                    }
                }
            }
            let count = part.count();
            total = match total.checked_add(count) {
                Some(t) if t <= MAX_POINTS => t,
                _ => {
                    return Err(DesignError::field(
                        format!("parts[{p}]"),
                        format!("{count} points"),
                        format!("at most {MAX_POINTS} points in the whole design"),
                    ));
                }
            };
        }
        starts.push(total);
        Ok(Self {
            name,
            faults,
            lo,
            hi,
            parts,
            starts,
        })
    }

    /// The paper's simple case: k1..k5 over [0.25, 0.75], a 5^5 grid plus a 3,000-point Latin
    /// hypercube — 6,125 points.
    pub fn simple() -> Self {
        Self::paper("simple", 5, 3_000)
    }

    /// The paper's complete case: k1..k8 over [0.25, 0.75], a 5^8 grid plus a 400,000-point Latin
    /// hypercube — 790,625 points.
    pub fn complete() -> Self {
        Self::paper("complete", 8, 400_000)
    }

    fn paper(name: &str, d: usize, lhs: u64) -> Self {
        Self::new(
            name,
            (0..d).collect(),
            vec![PAPER_BOX.0; d],
            vec![PAPER_BOX.1; d],
            vec![Part::Grid { levels: vec![5; d] }, Part::Lhs { count: lhs }],
        )
        .expect("the paper's designs are valid")
    }

    /// This design with `count` Owen-scrambled Sobol points appended, named `<name>-topup`. Its
    /// first points are this design's, unchanged (each part draws from its own seeded streams).
    pub fn topped_up(&self, count: u64) -> Result<Self, DesignError> {
        let mut parts = self.parts.clone();
        parts.push(Part::Sobol {
            count,
            scramble: Scramble::Owen,
        });
        Self::new(
            format!("{}-topup", self.name),
            self.faults.clone(),
            self.lo.clone(),
            self.hi.clone(),
            parts,
        )
    }

    /// The design's name (`simple`, `complete` or the file's `name`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The chosen faults, 0-based (k1 = 0), in column order.
    pub fn faults(&self) -> &[usize] {
        &self.faults
    }

    /// Lower bounds of the chosen faults.
    pub fn lo(&self) -> &[f64] {
        &self.lo
    }

    /// Upper bounds of the chosen faults.
    pub fn hi(&self) -> &[f64] {
        &self.hi
    }

    /// The parts, in index order.
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    /// Total number of points.
    pub fn len(&self) -> u64 {
        self.starts[self.parts.len()]
    }

    /// Whether the design has no points (never true for a validated design).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The index range `start..end` of part `p`.
    pub fn part_range(&self, p: usize) -> std::ops::Range<u64> {
        self.starts[p]..self.starts[p + 1]
    }

    /// The part holding point `index` and the point's index inside it.
    pub fn locate(&self, index: u64) -> Result<(usize, u64), DesignError> {
        if index >= self.len() {
            return Err(DesignError::IndexOutOfRange {
                index,
                len: self.len(),
            });
        }
        let p = self.starts.partition_point(|&s| s <= index) - 1;
        Ok((p, index - self.starts[p]))
    }

    /// A sampler of this design's points for `seed`.
    pub fn sampler(&self, seed: u64) -> Sampler {
        Sampler::new(self.clone(), seed)
    }

    /// The design as its file schema (what `--design` reads and the database metadata records).
    pub fn to_file(&self) -> DesignFile {
        DesignFile::from_design(self)
    }

    /// Canonical JSON of the design (stable field order; stored in database metadata).
    pub fn to_json(&self) -> String {
        serde_json::to_string(&self.to_file()).expect("a design always serialises")
    }

    /// Parses the JSON that [`Self::to_json`] writes.
    pub fn from_json(text: &str) -> Result<Self, DesignError> {
        let file: DesignFile = serde_json::from_str(text).map_err(|e| DesignError::Parse {
            path: "<design json>".into(),
            message: e.to_string(),
        })?;
        file.design()
    }
}

/// One point of a design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Global index in the design.
    pub index: u64,
    /// The part it belongs to.
    pub part: PartKind,
    /// The full fault vector (unchosen faults at nominal).
    pub k: FaultVector,
}

enum PartState {
    Grid { levels: Vec<u32> },
    Lhs { count: u64, perms: Vec<Permutation> },
    Sobol { words: Vec<u32>, scramble: Scramble },
    Random,
}

/// Evaluates a design's points for one seed; holds the per-part state (Latin hypercube
/// permutations, Sobol direction numbers and scrambling words) so each point costs about a
/// microsecond.
pub struct Sampler {
    design: Design,
    seed: u64,
    dirs: sobol::Directions,
    states: Vec<PartState>,
}

impl Sampler {
    fn new(design: Design, seed: u64) -> Self {
        let d = design.faults.len();
        let states = design
            .parts
            .iter()
            .enumerate()
            .map(|(p, part)| match part {
                Part::Grid { levels } => PartState::Grid {
                    levels: levels.clone(),
                },
                Part::Lhs { count } => PartState::Lhs {
                    count: *count,
                    perms: (0..d)
                        .map(|dim| {
                            Permutation::new(
                                *count,
                                &mut stream_rng(seed, Purpose::LhsPermutation, p, dim, 0),
                            )
                        })
                        .collect(),
                },
                Part::Sobol { scramble, .. } => PartState::Sobol {
                    scramble: *scramble,
                    words: (0..d)
                        .map(|dim| stream_rng(seed, Purpose::SobolScramble, p, dim, 0).random())
                        .collect(),
                },
                Part::Random { .. } => PartState::Random,
            })
            .collect();
        Self {
            design,
            seed,
            dirs: sobol::Directions::new(),
            states,
        }
    }

    /// The design sampled.
    pub fn design(&self) -> &Design {
        &self.design
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Point `index`: a pure function of (design, seed, index).
    pub fn point(&self, index: u64) -> Result<Point, DesignError> {
        let mut values = K_NOMINAL;
        let part = self.point_into(index, &mut values)?;
        let k = FaultVector::new(values)
            .map_err(|e| DesignError::field("point", index, e.to_string()))?;
        Ok(Point { index, part, k })
    }

    /// Writes point `index` into `values` (all eight faults; unchosen ones set to nominal) and
    /// returns its part.
    pub fn point_into(
        &self,
        index: u64,
        values: &mut [f64; N_FAULTS],
    ) -> Result<PartKind, DesignError> {
        let (p, j) = self.design.locate(index)?;
        let design = &self.design;
        *values = K_NOMINAL;
        let d = design.faults.len();
        let scale = |dim: usize, u: f64| design.lo[dim] + (design.hi[dim] - design.lo[dim]) * u;
        match &self.states[p] {
            PartState::Grid { levels } => {
                let mut rest = j;
                for dim in (0..d).rev() {
                    let l = u64::from(levels[dim]);
                    let node = rest % l;
                    rest /= l;
                    values[design.faults[dim]] = if l == 1 {
                        0.5 * (design.lo[dim] + design.hi[dim])
                    } else if node == l - 1 {
                        design.hi[dim]
                    } else {
                        scale(dim, node as f64 / (l - 1) as f64)
                    };
                }
            }
            PartState::Lhs { count, perms } => {
                let mut rng = stream_rng(self.seed, Purpose::LhsJitter, p, 0, j);
                for (dim, perm) in perms.iter().enumerate() {
                    let jitter: f64 = rng.random();
                    let u = (perm.apply(j) as f64 + jitter) / *count as f64;
                    values[design.faults[dim]] = scale(dim, u.min(1.0));
                }
            }
            PartState::Sobol { words, scramble } => {
                for (dim, &word) in words.iter().enumerate() {
                    let x = self.dirs.word(dim, j);
                    let x = match scramble {
                        Scramble::None => x,
                        Scramble::Shift => x ^ word,
                        Scramble::Owen => sobol::owen_scramble(x, word),
                    };
                    values[design.faults[dim]] = scale(dim, sobol::to_unit(x));
                }
            }
            PartState::Random => {
                let mut rng = stream_rng(self.seed, Purpose::Uniform, p, 0, j);
                for dim in 0..d {
                    let u: f64 = rng.random();
                    values[design.faults[dim]] = scale(dim, u);
                }
            }
        }
        Ok(design.parts[p].kind())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_the_papers_sizes() {
        assert_eq!(Design::simple().len(), 6_125);
        assert_eq!(Design::complete().len(), 790_625);
        assert_eq!(Design::complete().part_range(1), 390_625..790_625);
    }

    #[test]
    fn a_topped_up_design_starts_with_the_original_points() {
        let design = Design::simple();
        let topped = design.topped_up(1024).unwrap();
        assert_eq!(topped.name(), "simple-topup");
        assert_eq!(topped.len(), 6_125 + 1024);
        let (a, b) = (design.sampler(7), topped.sampler(7));
        for index in [0, 3_124, 3_125, 6_124] {
            assert_eq!(a.point(index).unwrap(), b.point(index).unwrap());
        }
        let extra = b.point(6_125).unwrap();
        assert_eq!(extra.part, PartKind::Sobol);
        assert!(design.topped_up(0).is_err());
    }

    #[test]
    fn grid_nodes_are_the_papers() {
        let design = Design::simple();
        let s = design.sampler(0);
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..3_125 {
            let p = s.point(i).unwrap();
            assert_eq!(p.part, PartKind::Grid);
            for &v in &p.k.values()[..5] {
                seen.insert(v.to_bits());
            }
            assert_eq!(&p.k.values()[5..], &K_NOMINAL[5..]);
        }
        let nodes: Vec<f64> = seen.into_iter().map(f64::from_bits).collect();
        assert_eq!(nodes, vec![0.25, 0.375, 0.5, 0.625, 0.75]);
        // Last fault fastest.
        assert_eq!(
            s.point(1).unwrap().k.values()[..5],
            [0.25, 0.25, 0.25, 0.25, 0.375]
        );
        assert_eq!(s.point(3_124).unwrap().k.values()[..5], [0.75; 5]);
        assert_eq!(s.point(3_125).unwrap().part, PartKind::Lhs);
        assert!(matches!(
            s.point(6_125),
            Err(DesignError::IndexOutOfRange { .. })
        ));
    }

    #[test]
    fn lhs_is_stratified_in_every_dimension() {
        let n = 500u64;
        let design = Design::new(
            "t",
            vec![1, 3, 6],
            vec![0.2, 0.0, 0.25],
            vec![0.6, 1.0, 0.75],
            vec![Part::Lhs { count: n }],
        )
        .unwrap();
        let s = design.sampler(42);
        for (dim, &f) in design.faults().iter().enumerate() {
            let mut hit = vec![false; n as usize];
            for i in 0..n {
                let v = s.point(i).unwrap().k.values()[f];
                let u = (v - design.lo()[dim]) / (design.hi()[dim] - design.lo()[dim]);
                let bin = ((u * n as f64).floor() as usize).min(n as usize - 1);
                assert!(!hit[bin], "dim {dim} bin {bin} twice");
                hit[bin] = true;
            }
        }
        let other = design.sampler(43);
        assert_ne!(s.point(0).unwrap(), other.point(0).unwrap());
    }

    #[test]
    fn random_and_sobol_stay_in_the_box() {
        let design = Design::new(
            "t",
            vec![0, 7],
            vec![0.3, 0.1],
            vec![0.4, 0.9],
            vec![
                Part::Random { count: 200 },
                Part::Sobol {
                    count: 64,
                    scramble: Scramble::Owen,
                },
                Part::Sobol {
                    count: 64,
                    scramble: Scramble::None,
                },
            ],
        )
        .unwrap();
        let s = design.sampler(5);
        for i in 0..design.len() {
            let v = s.point(i).unwrap().k;
            assert!((0.3..=0.4).contains(&v.values()[0]));
            assert!((0.1..=0.9).contains(&v.values()[7]));
        }
        let first_plain = s.point(264).unwrap().k;
        assert_eq!(first_plain.values()[0], 0.3);
        assert_eq!(s.point(265).unwrap().k.values()[0], 0.35);
    }

    #[test]
    fn invalid_designs_are_named() {
        let err = |r: Result<Design, DesignError>| match r.unwrap_err() {
            DesignError::Field { field, .. } => field,
            other => panic!("{other}"),
        };
        let lhs = || vec![Part::Lhs { count: 3 }];
        assert_eq!(
            err(Design::new("t", vec![], vec![], vec![], lhs())),
            "faults"
        );
        assert_eq!(
            err(Design::new(
                "t",
                vec![0, 0],
                vec![0.1; 2],
                vec![0.2; 2],
                lhs()
            )),
            "faults[1]"
        );
        assert_eq!(
            err(Design::new("t", vec![0], vec![1.5], vec![0.2], lhs())),
            "lo[0]"
        );
        assert_eq!(
            err(Design::new("t", vec![0], vec![0.5], vec![0.2], lhs())),
            "hi[0]"
        );
        assert_eq!(
            err(Design::new(
                "t",
                vec![0],
                vec![0.1],
                vec![0.2],
                vec![Part::Lhs { count: 0 }]
            )),
            "parts[0].count"
        );
        assert_eq!(
            err(Design::new(
                "t",
                vec![0, 1],
                vec![0.1; 2],
                vec![0.2; 2],
                vec![Part::Grid { levels: vec![3] }]
            )),
            "parts[0].levels"
        );
        assert_eq!(
            err(Design::new("a b", vec![0], vec![0.1], vec![0.2], lhs())),
            "name"
        );
    }

    #[test]
    fn json_round_trips() {
        for design in [Design::simple(), Design::complete()] {
            assert_eq!(Design::from_json(&design.to_json()).unwrap(), design);
        }
    }
}
