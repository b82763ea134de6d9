//! Typed definitions of the JSON meta files: LeRobot's `meta/info.json` and our
//! `meta/bricklay.json`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::camera::CameraDescription;
use crate::design::{DesignClassSpec, PartitionRule, WallParameter};
use crate::robot::{PoseXyzQuat, RobotDescription};

/// LeRobot's dataset format version that bricklay writes.
pub const CODEBASE_VERSION: &str = "v3.0";
/// Our schema version: changes on any breaking change of the layout or columns.
pub const SCHEMA_VERSION: u64 = 1;
/// The schema versions this build reads.
pub const SUPPORTED_SCHEMA_VERSIONS: &[u64] = &[1];

/// `meta/info.json`, exactly LeRobot v3.0's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Info {
    pub codebase_version: String,
    pub robot_type: String,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    pub chunks_size: u64,
    pub data_files_size_in_mb: u64,
    pub video_files_size_in_mb: u64,
    pub fps: u32,
    /// Split name → `"start:end"` episode range.
    pub splits: BTreeMap<String, String>,
    pub data_path: String,
    pub video_path: Option<String>,
    pub features: serde_json::Value,
}

impl Info {
    /// The `[start, end)` episode range of a split, if present and well-formed.
    pub fn split_range(&self, split: &str) -> Option<std::ops::Range<u64>> {
        let (a, b) = self.splits.get(split)?.split_once(':')?;
        Some(a.parse().ok()?..b.parse().ok()?)
    }
}

/// Name and version of the program that wrote a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Generator {
    pub name: String,
    pub version: String,
}

/// A box-shaped part, placed in its parent's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxPart {
    pub name: String,
    /// Full edge lengths (m).
    pub size: [f64; 3],
    pub pose: PoseXyzQuat,
}

/// The two-finger gripper on the flange.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GripperDescription {
    pub model: String,
    /// Body and fingers in the flange frame (fingers closed on a brick).
    pub parts: Vec<BoxPart>,
    /// The brick side the fingers close across (m).
    pub grip_width_m: f64,
}

/// The brick that is laid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BrickDescription {
    /// Length, width, height (m).
    pub size_m: [f64; 3],
    pub mass_kg: f64,
}

impl Default for BrickDescription {
    fn default() -> Self {
        Self { size_m: [0.230, 0.113, 0.059], mass_kg: 2.9 }
    }
}

/// A gripper-activation tolerance setting: the gripper opens the first time the
/// TCP is within both tolerances of the target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerance {
    pub name: String,
    pub position_mm: f64,
    pub yaw_deg: f64,
}

/// The paper's three settings: strict, medium, relaxed.
pub fn paper_tolerances() -> Vec<Tolerance> {
    let t = |name: &str, position_mm, yaw_deg| Tolerance { name: name.into(), position_mm, yaw_deg };
    vec![t("strict", 42.5, 3.5), t("medium", 42.5, 4.7), t("relaxed", 57.5, 4.7)]
}

/// A trial that could not be produced, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialFailure {
    pub task_index: u64,
    pub trial: u32,
    pub reason: String,
    pub attempts: u32,
}

/// A design whose bricks come closer than the required clearance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TightDesign {
    pub task_index: u64,
    pub min_gap_m: f64,
}

/// What the generator could and could not produce.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FeasibilityReport {
    pub tasks: u64,
    pub trials_requested: u64,
    pub trials_written: u64,
    pub failed_trials: Vec<TrialFailure>,
    pub tight_designs: Vec<TightDesign>,
}

/// `meta/bricklay.json`: everything a reader needs beyond LeRobot's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BricklayMeta {
    pub schema_version: u64,
    /// The publisher's semantic version of this dataset.
    pub dataset_version: String,
    pub generator: Generator,
    pub seed: u64,
    /// The full generation config, as the generator understood it.
    pub config: serde_json::Value,
    pub robot: RobotDescription,
    pub gripper: GripperDescription,
    pub brick: BrickDescription,
    pub camera: CameraDescription,
    pub tolerances: Vec<Tolerance>,
    pub wall_parameters: Vec<WallParameter>,
    pub design_classes: Vec<DesignClassSpec>,
    pub partition: PartitionRule,
    pub feasibility: FeasibilityReport,
    /// Only in the output of one shard of a sharded run: which shard it is. Such
    /// a dataset lists every task but holds the episodes of its own tasks only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardInfo>,
}

/// Shard `index` of `count`: the contiguous range [`ShardInfo::task_range`] of
/// the tasks in dataset order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardInfo {
    pub index: u64,
    pub count: u64,
}

impl ShardInfo {
    /// The dataset-order task range of this shard out of `tasks`.
    pub fn task_range(&self, tasks: u64) -> std::ops::Range<u64> {
        let count = self.count.max(1);
        let share = |i: u64| (i as u128 * tasks as u128 / count as u128) as u64;
        share(self.index.min(count))..share((self.index + 1).min(count))
    }
}

impl std::fmt::Display for ShardInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Whether `s` is a semantic version `MAJOR.MINOR.PATCH[-pre][+build]`.
pub fn is_semver(s: &str) -> bool {
    let core = s.split(['-', '+']).next().unwrap_or("");
    let parts: Vec<&str> = core.split('.').collect();
    parts.len() == 3
        && parts.iter().all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
        && parts.iter().all(|p| p.len() == 1 || !p.starts_with('0'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn semver_accepts_versions_and_rejects_others() {
        for ok in ["0.1.0", "1.2.3", "10.20.30-rc.1", "1.0.0+build.5"] {
            assert!(is_semver(ok), "{ok}");
        }
        for bad in ["1.2", "v1.2.3", "1.02.3", "1.2.x", ""] {
            assert!(!is_semver(bad), "{bad}");
        }
    }
}
