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
    /// Parameter name as in DESIGN §2, e.g. `start_x` or `rot_offset`.
    pub name: String,
    /// Unit the value is stored in: `m`, `deg`, `1/m` (cycles per metre) or `mrad`.
    pub unit: String,
    /// The range values are sampled from (inclusive), in [`WallParameter::unit`].
    pub range: Range,
    /// A short human-readable description.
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
    /// Linear: start, rotation and spacing sampled; bricks in a straight line.
    Straight,
    /// Linear: as [`DesignClass::Straight`] plus the alternating `displacement` along
    /// the wall normal.
    Staggered,
    /// Linear: as [`DesignClass::Straight`] plus the alternating yaw offset `rot_offset`.
    Rotated,
    /// Curvilinear: start, rotation, spacing, `amplitude` and `frequency` (a sine-wave wall).
    Wave,
    /// Curvilinear: all seven parameters (a wave with alternating displacement and yaw offset).
    WaveRotated,
}

impl DesignClass {
    /// Every class, in the canonical order (the order of [`Ord`], and the one
    /// partitions share tasks out in).
    pub const ALL: [DesignClass; 5] = [
        DesignClass::Straight,
        DesignClass::Staggered,
        DesignClass::Rotated,
        DesignClass::Wave,
        DesignClass::WaveRotated,
    ];

    /// The class name as stored in the dataset (kebab case, e.g. `wave-rotated`); the
    /// inverse of [`FromStr`].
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
    /// The class.
    pub name: DesignClass,
    /// Its typology, `linear` or `curvilinear` ([`DesignClass::typology`]).
    pub typology: String,
    /// Names of the parameters the class samples ([`DesignClass::sampled_parameters`]).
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
    /// Tasks for (meta-)training.
    Train,
    /// Validation tasks.
    Val,
    /// Held-out test tasks (unseen wall designs for evaluation); written last.
    Test,
}

impl Split {
    /// Every split, in the order tasks are written (train, val, test).
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];
    /// The split name as stored (`train`, `val` or `test`); the inverse of [`FromStr`].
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

/// How tasks are divided into partitions (the paper's rule by default):
/// `round(test_fraction · n)` tasks go to test and, of the rest,
/// `round(val_fraction · rest)` to validation, shared out over the design
/// classes in proportion to their sizes by largest remainder (ties to the class
/// that comes first). Within a class the last tasks go to test and the ones
/// before them to val. Tasks are then ordered train, val, test (each in
/// generation order), so that the LeRobot `splits` are episode ranges. For the
/// paper's 400 tasks this gives 20 test tasks (4 per class), 76 val and 304 train.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartitionRule {
    /// Fraction of all tasks that go to test, in [0, 1] (0.05 in the paper rule);
    /// rounded to whole tasks.
    pub test_fraction: f64,
    /// Fraction of the non-test tasks that go to validation, in [0, 1] (0.20 in the
    /// paper rule); rounded to whole tasks.
    pub val_fraction: f64,
    /// What the partition is stratified by (always the design class).
    pub stratified_by: StratifyBy,
}

/// What a [`PartitionRule`] stratifies tasks by (serialised in snake case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StratifyBy {
    /// Each design class gets its proportional share of test and validation tasks.
    DesignClass,
}

impl Default for PartitionRule {
    fn default() -> Self {
        Self { test_fraction: 0.05, val_fraction: 0.20, stratified_by: StratifyBy::DesignClass }
    }
}

impl PartitionRule {
    /// The split of each task, given the tasks' classes in generation order.
    pub fn assign(&self, classes: &[DesignClass]) -> Vec<Split> {
        let n = classes.len();
        let sizes: Vec<usize> = DesignClass::ALL.iter().map(|c| classes.iter().filter(|x| *x == c).count()).collect();
        let n_test = (self.test_fraction * n as f64).round() as usize;
        let n_val = (self.val_fraction * (n - n_test) as f64).round() as usize;
        let test = share(n_test, &sizes);
        let rest: Vec<usize> = sizes.iter().zip(&test).map(|(s, t)| s - t).collect();
        let val = share(n_val, &rest);
        let mut splits = vec![Split::Train; n];
        for (c, class) in DesignClass::ALL.iter().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&i| classes[i] == *class).collect();
            let m = members.len();
            for (rank, &i) in members.iter().enumerate() {
                splits[i] = if rank >= m - test[c] {
                    Split::Test
                } else if rank >= m - test[c] - val[c] {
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

/// Share `total` among groups of the given sizes in proportion to them, by
/// largest remainder (ties to the earlier group); no group gets more than its size.
fn share(total: usize, sizes: &[usize]) -> Vec<usize> {
    let all: usize = sizes.iter().sum();
    if all == 0 {
        return vec![0; sizes.len()];
    }
    let total = total.min(all);
    let mut out: Vec<usize> = sizes.iter().map(|&s| total * s / all).collect();
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    // Remainders compared exactly as fractions of `all`.
    order.sort_by_key(|&i| (std::cmp::Reverse((total * sizes[i]) % all), i));
    let mut left = total - out.iter().sum::<usize>();
    for &i in order.iter().cycle().take(sizes.len() * 2) {
        if left == 0 {
            break;
        }
        if out[i] < sizes[i] {
            out[i] += 1;
            left -= 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_task_counts_still_get_a_test_task_and_every_task_a_split() {
        let classes: Vec<DesignClass> = (0..10).map(|i| DesignClass::ALL[i % 5]).collect();
        let rule = PartitionRule { test_fraction: 0.1, ..PartitionRule::default() };
        let splits = rule.assign(&classes);
        let count = |s| splits.iter().filter(|&&x| x == s).count();
        assert_eq!((count(Split::Train), count(Split::Val), count(Split::Test)), (7, 2, 1));
        // Never more of a split in a class than the class has.
        let one = [DesignClass::Wave];
        assert_eq!(PartitionRule { test_fraction: 0.9, ..PartitionRule::default() }.assign(&one), vec![Split::Test]);
        assert_eq!(share(3, &[1, 1, 0]), vec![1, 1, 0]);
        assert_eq!(share(2, &[3, 3, 3]), vec![1, 1, 0]);
    }

    #[test]
    fn paper_rule_gives_20_test_and_an_80_20_split_of_the_rest() {
        let classes: Vec<DesignClass> = (0..400).map(|i| DesignClass::ALL[i % 5]).collect();
        let splits = PartitionRule::default().assign(&classes);
        let count = |s| splits.iter().filter(|&&x| x == s).count();
        assert_eq!(count(Split::Test), 20);
        assert_eq!(count(Split::Val), 76);
        assert_eq!(count(Split::Train), 304);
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
