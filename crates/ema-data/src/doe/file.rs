//! The design file schema (TOML for `--design`, JSON in database metadata).
//!
//! ```toml
//! name = "k1-k2-k6"            # optional; letters, digits, - _ .
//! faults = ["k1", "k2", "k6"]  # the chosen faults; the others stay nominal
//! lo = 0.25                    # one bound for all, or one per fault; default 0.25
//! hi = [0.75, 0.6, 0.75]       # default 0.75
//! seed = 7                     # optional; --seed overrides; default 0
//! command = "step"             # optional: step | sine; --command overrides; default step
//! sampling = "point"           # optional: point | window; --sampling overrides; default point
//!
//! [[parts]]
//! kind = "grid"
//! levels = 5                   # one for all, or one per fault
//!
//! [[parts]]
//! kind = "lhs"                 # lhs | sobol | random need `count`
//! count = 3000
//!
//! [[parts]]
//! kind = "sobol"
//! count = 4096
//! scramble = "owen"            # none | shift | owen; default none
//! ```

use super::{Design, DesignError, PAPER_BOX, Part, PartKind, Scramble};
use ema_sim::{CommandKind, K_NAMES, Sampling, fault_index};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One number for every chosen fault, or one each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerFault<T> {
    /// The same value for every chosen fault.
    All(T),
    /// One value per chosen fault, in `faults` order.
    Each(Vec<T>),
}

impl<T: Clone> PerFault<T> {
    fn expand(&self, d: usize) -> Vec<T> {
        match self {
            PerFault::All(v) => vec![v.clone(); d],
            PerFault::Each(v) => v.clone(),
        }
    }
}

/// A design file: the design plus optional run settings (seed, command, sampling).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignFile {
    /// Name recorded in the database; default `custom`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The chosen faults, `k1`..`k8`.
    pub faults: Vec<String>,
    /// Lower bounds; default 0.25.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lo: Option<PerFault<f64>>,
    /// Upper bounds; default 0.75.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hi: Option<PerFault<f64>>,
    /// The parts, in index order.
    pub parts: Vec<PartFile>,
    /// Seed of the random parts; default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Position command; default step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<CommandKind>,
    /// Output sampling; default point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling: Option<Sampling>,
}

/// One `[[parts]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartFile {
    /// `grid`, `lhs`, `sobol` or `random`.
    pub kind: PartKind,
    /// Number of points (required except for grids, where it must equal the product of levels
    /// if given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u64>,
    /// Grid nodes per fault (grids only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub levels: Option<PerFault<u32>>,
    /// Sobol scrambling (Sobol only); default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scramble: Option<Scramble>,
}

impl DesignFile {
    /// Parses TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, DesignError> {
        toml::from_str(text).map_err(|e| DesignError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a TOML design file, and checks that it describes a valid design.
    pub fn read(path: &Path) -> Result<Self, DesignError> {
        let text = std::fs::read_to_string(path).map_err(|e| DesignError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let file = Self::from_toml(&text, &path.display().to_string())?;
        file.design()?;
        Ok(file)
    }

    /// The validated design.
    pub fn design(&self) -> Result<Design, DesignError> {
        let faults = self
            .faults
            .iter()
            .enumerate()
            .map(|(i, name)| {
                fault_index(name).map_err(|_| {
                    DesignError::field(format!("faults[{i}]"), format!("{name:?}"), "k1..k8")
                })
            })
            .collect::<Result<Vec<usize>, _>>()?;
        let d = faults.len();
        let lo = self
            .lo
            .as_ref()
            .map_or(vec![PAPER_BOX.0; d], |b| b.expand(d));
        let hi = self
            .hi
            .as_ref()
            .map_or(vec![PAPER_BOX.1; d], |b| b.expand(d));
        let parts = self
            .parts
            .iter()
            .enumerate()
            .map(|(p, part)| part.part(p, d))
            .collect::<Result<Vec<Part>, _>>()?;
        Design::new(
            self.name.clone().unwrap_or_else(|| "custom".into()),
            faults,
            lo,
            hi,
            parts,
        )
    }

    /// The file form of a design (no run settings).
    pub fn from_design(design: &Design) -> Self {
        Self {
            name: Some(design.name().to_string()),
            faults: design
                .faults()
                .iter()
                .map(|&f| K_NAMES[f].to_string())
                .collect(),
            lo: Some(PerFault::Each(design.lo().to_vec())),
            hi: Some(PerFault::Each(design.hi().to_vec())),
            parts: design
                .parts()
                .iter()
                .map(|part| PartFile {
                    kind: part.kind(),
                    count: Some(part.count()),
                    levels: match part {
                        Part::Grid { levels } => Some(PerFault::Each(levels.clone())),
                        _ => None,
                    },
                    scramble: match part {
                        Part::Sobol { scramble, .. } => Some(*scramble),
                        _ => None,
                    },
                })
                .collect(),
            seed: None,
            command: None,
            sampling: None,
        }
    }
}

impl PartFile {
    fn part(&self, p: usize, d: usize) -> Result<Part, DesignError> {
        let field = |name: &str| format!("parts[{p}].{name}");
        if self.scramble.is_some() && self.kind != PartKind::Sobol {
            return Err(DesignError::field(
                field("scramble"),
                self.kind,
                "only in sobol parts",
            ));
        }
        if self.levels.is_some() && self.kind != PartKind::Grid {
            return Err(DesignError::field(
                field("levels"),
                self.kind,
                "only in grid parts",
            ));
        }
        let count = || {
            self.count
                .ok_or_else(|| DesignError::field(field("count"), "missing", "a number ≥ 1"))
        };
        Ok(match self.kind {
            PartKind::Grid => {
                let levels = self
                    .levels
                    .as_ref()
                    .ok_or_else(|| {
                        DesignError::field(
                            field("levels"),
                            "missing",
                            "a number ≥ 1, or one per fault",
                        )
                    })?
                    .expand(d);
                let part = Part::Grid { levels };
                if let Some(count) = self.count
                    && count != part.count()
                {
                    return Err(DesignError::field(
                        field("count"),
                        count,
                        format!("the product of the levels ({}) or omitted", part.count()),
                    ));
                }
                part
            }
            PartKind::Lhs => Part::Lhs { count: count()? },
            PartKind::Sobol => Part::Sobol {
                count: count()?,
                scramble: self.scramble.unwrap_or_default(),
            },
            PartKind::Random => Part::Random { count: count()? },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
        name = "three"
        faults = ["k1", "k2", "k6"]
        hi = [0.75, 0.6, 0.75]
        seed = 7
        command = "sine"
        sampling = "window"
        [[parts]]
        kind = "grid"
        levels = [2, 3, 4]
        [[parts]]
        kind = "sobol"
        count = 16
        scramble = "owen"
        [[parts]]
        kind = "random"
        count = 5
    "#;

    #[test]
    fn good_file_parses() {
        let file = DesignFile::from_toml(GOOD, "good.toml").unwrap();
        let design = file.design().unwrap();
        assert_eq!(design.len(), 24 + 16 + 5);
        assert_eq!(design.faults(), &[0, 1, 5]);
        assert_eq!(design.lo(), &[0.25; 3]);
        assert_eq!(design.hi()[1], 0.6);
        assert_eq!(file.seed, Some(7));
        assert_eq!(file.command, Some(CommandKind::Sine));
        assert_eq!(file.sampling, Some(Sampling::Window));
    }

    fn message(text: &str) -> String {
        match DesignFile::from_toml(text, "bad.toml").and_then(|f| f.design()) {
            Ok(_) => panic!("accepted: {text}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn bad_files_name_the_field() {
        let cases = [
            (
                "faults = [\"k1\"]\nlevl = 3\n[[parts]]\nkind = \"lhs\"\ncount = 3",
                "levl",
            ),
            (
                "faults = [\"k9\"]\n[[parts]]\nkind = \"lhs\"\ncount = 3",
                "faults[0]",
            ),
            (
                "faults = [\"k1\"]\n[[parts]]\nkind = \"lhs\"",
                "parts[0].count",
            ),
            (
                "faults = [\"k1\"]\n[[parts]]\nkind = \"cube\"\ncount = 3",
                "cube",
            ),
            (
                "faults = [\"k1\"]\n[[parts]]\nkind = \"lhs\"\ncount = 3\ncunt = 4",
                "cunt",
            ),
            (
                "faults = [\"k1\"]\n[[parts]]\nkind = \"lhs\"\ncount = 3\nscramble = \"owen\"",
                "parts[0].scramble",
            ),
            (
                "faults = [\"k1\", \"k2\"]\nlo = [0.1]\n[[parts]]\nkind = \"lhs\"\ncount = 3",
                "lo",
            ),
            (
                "faults = [\"k1\"]\nhi = 1.5\n[[parts]]\nkind = \"lhs\"\ncount = 3",
                "hi[0]",
            ),
            (
                "faults = [\"k1\"]\n[[parts]]\nkind = \"grid\"\nlevels = 3\ncount = 4",
                "parts[0].count",
            ),
            (
                "faults = [\"k1\"]\ncommand = \"ramp\"\n[[parts]]\nkind = \"lhs\"\ncount = 3",
                "ramp",
            ),
            (
                "faults = [\"k1\"]\nsampling = \"mean\"\n[[parts]]\nkind = \"lhs\"\ncount = 3",
                "mean",
            ),
            ("faults = [\"k1\"]", "parts"),
        ];
        for (text, needle) in cases {
            let m = message(text);
            assert!(m.contains(needle), "{needle:?} not in {m:?}");
        }
    }

    #[test]
    fn design_json_omits_run_settings() {
        let design = DesignFile::from_toml(GOOD, "good.toml")
            .unwrap()
            .design()
            .unwrap();
        let json = design.to_json();
        assert!(!json.contains("seed") && !json.contains("sampling"));
        assert_eq!(Design::from_json(&json).unwrap(), design);
    }
}
