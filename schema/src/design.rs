//! The design space as the dataset describes it: the eight stored wall parameters
//! with units and ranges, the five design classes, and the splits. The simulator
//! builds walls from these; the dataset records them in `meta/bricklay.json` and
//! `meta/tasks.parquet`.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::robot::Range;

/// One entry of the 8-float wall parameter vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallParameter {
    pub name: String,
    pub unit: String,
    pub range: Range,
    pub meaning: String,
}

/// The paper's design box: the eight stored parameters with their units and ranges,
/// in the order of `observation.wall_params`.
pub fn paper_wall_parameters() -> Vec<WallParameter> {
    let p = |name: &str, unit: &str, min, max, meaning: &str| WallParameter {
        name: name.into(),
        unit: unit.into(),
        range: Range::new(min, max),
        meaning: meaning.into(),
    };
    vec![
        p("start_x", "m", -0.25, 0.10, "wall start point, x"),
        p("start_y", "m", 0.90, 1.10, "wall start point, y"),
        p("rotation", "deg", -100.0, 10.0, "wall direction, from +x towards +y"),
        p("amplitude", "m", -0.15, 0.15, "curvature amplitude"),
        p("frequency", "1/m", 0.2, 0.5, "wave factor, cycles per metre"),
        p("displacement", "m", -0.05, 0.05, "alternating brick offset along the wall normal"),
        p("rot_offset", "mrad", -200.0, 200.0, "alternating brick yaw offset"),
        p("spacing", "m", 0.06, 0.11, "clear gap between neighbouring bricks"),
    ]
}

/// The five design classes (meta-task classes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DesignClass {
    Straight,
    Staggered,
    Rotated,
    Wave,
    WaveRotated,
}

impl DesignClass {
    pub const ALL: [DesignClass; 5] = [
        DesignClass::Straight,
        DesignClass::Staggered,
        DesignClass::Rotated,
        DesignClass::Wave,
        DesignClass::WaveRotated,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            DesignClass::Straight => "straight",
            DesignClass::Staggered => "staggered",
            DesignClass::Rotated => "rotated",
            DesignClass::Wave => "wave",
            DesignClass::WaveRotated => "wave-rotated",
        }
    }

    /// `linear` or `curvilinear`.
    pub fn typology(self) -> &'static str {
        match self {
            DesignClass::Straight | DesignClass::Staggered | DesignClass::Rotated => "linear",
            DesignClass::Wave | DesignClass::WaveRotated => "curvilinear",
        }
    }

    /// Names of the stored parameters this class samples; the others are stored as 0,
    /// except `frequency`, which always keeps its sampled value.
    pub fn sampled_parameters(self) -> &'static [&'static str] {
        const BASE: [&str; 4] = ["start_x", "start_y", "rotation", "spacing"];
        match self {
            DesignClass::Straight => &BASE,
            DesignClass::Staggered => &["start_x", "start_y", "rotation", "spacing", "displacement"],
            DesignClass::Rotated => &["start_x", "start_y", "rotation", "spacing", "rot_offset"],
            DesignClass::Wave => &["start_x", "start_y", "rotation", "spacing", "amplitude", "frequency"],
            DesignClass::WaveRotated => {
                &["start_x", "start_y", "rotation", "spacing", "amplitude", "frequency", "displacement", "rot_offset"]
            }
        }
    }
}

impl fmt::Display for DesignClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for DesignClass {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        DesignClass::ALL.into_iter().find(|c| c.as_str() == s).ok_or_else(|| {
            format!("unknown design class `{s}` (known: {})", DesignClass::ALL.map(|c| c.as_str()).join(", "))
        })
    }
}

/// A description of one design class for the metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignClassSpec {
    pub name: DesignClass,
    pub typology: String,
    pub sampled_parameters: Vec<String>,
}

impl From<DesignClass> for DesignClassSpec {
    fn from(c: DesignClass) -> Self {
        Self {
            name: c,
            typology: c.typology().to_string(),
            sampled_parameters: c.sampled_parameters().iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// The partition a task belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Split::ALL
            .into_iter()
            .find(|c| c.as_str() == s)
            .ok_or_else(|| format!("unknown split `{s}` (known: train, val, test)"))
    }
}

/// How tasks are divided into partitions (the paper's rule by default): per design
/// class, `round(test_fraction · n)` tasks go to test and, of the rest,
/// `round(val_fraction · rest)` to validation. Tasks are then ordered train, val,
/// test (each in generation order), so that the LeRobot `splits` are episode ranges.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartitionRule {
    pub test_fraction: f64,
    pub val_fraction: f64,
    pub stratified_by: StratifyBy,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StratifyBy {
    DesignClass,
}

impl Default for PartitionRule {
    fn default() -> Self {
        Self { test_fraction: 0.05, val_fraction: 0.20, stratified_by: StratifyBy::DesignClass }
    }
}

impl PartitionRule {
    /// The split of each task, given the tasks' classes in generation order. Within
    /// a class the last tasks go to test and the ones before them to val.
    pub fn assign(&self, classes: &[DesignClass]) -> Vec<Split> {
        let mut splits = vec![Split::Train; classes.len()];
        for class in DesignClass::ALL {
            let members: Vec<usize> = (0..classes.len()).filter(|&i| classes[i] == class).collect();
            let n = members.len();
            let n_test = (self.test_fraction * n as f64).round() as usize;
            let n_val = (self.val_fraction * (n - n_test) as f64).round() as usize;
            for (rank, &i) in members.iter().enumerate() {
                splits[i] = if rank >= n - n_test {
                    Split::Test
                } else if rank >= n - n_test - n_val {
                    Split::Val
                } else {
                    Split::Train
                };
            }
        }
        splits
    }

    /// The order in which tasks are written: train, then val, then test, each in
    /// generation order. Returns generation indices.
    pub fn order(splits: &[Split]) -> Vec<usize> {
        let mut order: Vec<usize> = (0..splits.len()).collect();
        order.sort_by_key(|&i| (splits[i], i));
        order
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_rule_gives_20_test_and_an_80_20_split_of_the_rest() {
        let classes: Vec<DesignClass> = (0..400).map(|i| DesignClass::ALL[i % 5]).collect();
        let splits = PartitionRule::default().assign(&classes);
        let count = |s| splits.iter().filter(|&&x| x == s).count();
        assert_eq!(count(Split::Test), 20);
        assert_eq!(count(Split::Val), 75);
        assert_eq!(count(Split::Train), 305);
        for class in DesignClass::ALL {
            let test = (0..400).filter(|&i| classes[i] == class && splits[i] == Split::Test).count();
            assert_eq!(test, 4, "{class}");
        }
        let order = PartitionRule::order(&splits);
        let ordered: Vec<Split> = order.iter().map(|&i| splits[i]).collect();
        assert!(ordered.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn class_names_round_trip() {
        for c in DesignClass::ALL {
            assert_eq!(c.as_str().parse::<DesignClass>().unwrap(), c);
            assert_eq!(serde_json::to_value(c).unwrap(), serde_json::json!(c.as_str()));
        }
        assert!("curvy".parse::<DesignClass>().is_err());
    }
}
