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
    /// LeRobot's format version, [`CODEBASE_VERSION`] (`"v3.0"`).
    pub codebase_version: String,
    /// LeRobot's `robot_type`.
    pub robot_type: String,
    /// Number of episodes.
    pub total_episodes: u64,
    /// Number of frames over all episodes.
    pub total_frames: u64,
    /// Number of tasks (wall designs).
    pub total_tasks: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// Size (MB, rounded up) after which a data file is closed.
    pub data_files_size_in_mb: u64,
    /// LeRobot's video file size limit (MB); bricklay writes the data-file limit here,
    /// as every episode has its own GIFs.
    pub video_files_size_in_mb: u64,
    /// Frames per second of every episode and video.
    pub fps: u32,
    /// Split name → `"start:end"` episode range.
    pub splits: BTreeMap<String, String>,
    /// Path template of the frame parquet files ([`crate::paths::DATA_PATH_TEMPLATE`]).
    pub data_path: String,
    /// Path template of the videos ([`crate::paths::VIDEO_PATH_TEMPLATE`]); `None` for
    /// a dataset without videos.
    pub video_path: Option<String>,
    /// The frame features: name → `dtype`, `shape`, `names` (and `info` for videos and images).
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
    /// Program name, e.g. `"bricklay dataset-gen"`.
    pub name: String,
    /// Program version.
    pub version: String,
}

/// A box-shaped part, placed in its parent's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxPart {
    /// Part name, e.g. `body`, `finger_left`.
    pub name: String,
    /// Full edge lengths (m).
    pub size: [f64; 3],
    /// Pose of the box centre in the parent frame.
    pub pose: PoseXyzQuat,
}

/// The two-finger gripper on the flange.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GripperDescription {
    /// A description of the gripper, e.g. `"two-finger parallel gripper (OnRobot 2FGP20
    /// stand-in)"`.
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
    /// Mass (kg).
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
    /// Setting name: `strict`, `medium` or `relaxed` for the paper's.
    pub name: String,
    /// Largest TCP distance from the target position (mm).
    pub position_mm: f64,
    /// Largest yaw difference from the target (degrees).
    pub yaw_deg: f64,
}

/// The paper's three settings: strict, medium, relaxed.
pub fn paper_tolerances() -> Vec<Tolerance> {
    let t = |name: &str, position_mm, yaw_deg| Tolerance { name: name.into(), position_mm, yaw_deg };
    vec![t("strict", 42.5, 3.5), t("medium", 42.5, 4.7), t("relaxed", 57.5, 4.7)]
}

/// The fine setting, our own beside the paper's three: the gripper opens within
/// 10 mm / 1° of the target and the settled brick must lie within that of its
/// design pose (the paper's 42.5 mm is a fifth of a brick's length).
pub fn fine_tolerance() -> Tolerance {
    Tolerance { name: "fine".into(), position_mm: 10.0, yaw_deg: 1.0 }
}

/// The settings a generation config lists unless it says otherwise: the
/// paper's three ([`paper_tolerances`]), then [`fine_tolerance`].
pub fn default_tolerances() -> Vec<Tolerance> {
    let mut all = paper_tolerances();
    all.push(fine_tolerance());
    all
}

/// Whether `name` may name a tolerance setting: 1 to 32 ASCII letters, digits,
/// `-` or `_` (a name is printed in reports, tables and file names).
pub fn is_setting_name(name: &str) -> bool {
    (1..=32).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// A trial that could not be produced, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialFailure {
    /// The task whose trial failed.
    pub task_index: u64,
    /// The trial (brick) number k, 0…14.
    pub trial: u32,
    /// Why it failed, e.g. a planning failure and its cause.
    pub reason: String,
    /// Planning attempts made before giving up (1 for failures other than planning).
    pub attempts: u32,
}

/// A design whose bricks come closer than the required clearance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TightDesign {
    /// The task (wall design).
    pub task_index: u64,
    /// Smallest signed gap between neighbouring bricks (m); negative where they overlap.
    pub min_gap_m: f64,
}

/// What the generator could and could not produce.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FeasibilityReport {
    /// Number of tasks (wall designs) generated.
    pub tasks: u64,
    /// Trials asked for: tasks × trials per task.
    pub trials_requested: u64,
    /// Trials written as episodes.
    pub trials_written: u64,
    /// Every trial that could not be produced, ordered by task and trial.
    pub failed_trials: Vec<TrialFailure>,
    /// Designs whose bricks come closer than the generator's required clearance
    /// (1 cm, DESIGN §2); reported, not dropped.
    pub tight_designs: Vec<TightDesign>,
}

/// `meta/bricklay.json`: everything a reader needs beyond LeRobot's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BricklayMeta {
    /// Our schema version; a reader refuses versions outside
    /// [`SUPPORTED_SCHEMA_VERSIONS`]. The writer sets it to [`SCHEMA_VERSION`].
    pub schema_version: u64,
    /// The publisher's semantic version of this dataset.
    pub dataset_version: String,
    /// Name and version of the program that wrote the dataset.
    pub generator: Generator,
    /// The generation seed: with the generator version and config it determines every
    /// byte of the dataset.
    pub seed: u64,
    /// The full generation config, as the generator understood it.
    pub config: serde_json::Value,
    /// The robot: OPW kinematics, joint limits and speeds, base pose and TCP offset.
    pub robot: RobotDescription,
    /// The gripper on the flange.
    pub gripper: GripperDescription,
    /// The brick laid.
    pub brick: BrickDescription,
    /// The camera: intrinsics, extrinsics and depth quantisation.
    pub camera: CameraDescription,
    /// The gripper-activation tolerance settings used in evaluation.
    pub tolerances: Vec<Tolerance>,
    /// The stored wall parameters, with units and ranges, in the order of
    /// `observation.wall_params`.
    pub wall_parameters: Vec<WallParameter>,
    /// The design classes and the parameters each samples.
    pub design_classes: Vec<DesignClassSpec>,
    /// How tasks were partitioned into train, val and test.
    pub partition: PartitionRule,
    /// What the generator could not produce, and tight designs.
    pub feasibility: FeasibilityReport,
    /// Only in the output of one shard of a sharded run: which shard it is. Such
    /// a dataset lists every task but holds the episodes of its own tasks only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardInfo>,
    /// Only in a relabelled dataset (`dataset-gen relabel`, DAgger): each round
    /// of relabelling that made it, oldest first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub relabelled: Vec<RelabelRound>,
}

/// One round of DAgger relabelling: the states a policy visited in its parent
/// dataset, labelled with the expert's corrective increments and added to the
/// parent's episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RelabelRound {
    /// 1 for the first relabelling of a generated dataset, then 2, 3, …
    pub round: u64,
    /// The parent dataset's `dataset_version`.
    pub parent_dataset_version: String,
    /// The parent dataset's content hash (the SHA-256 of its `SHA256SUMS`).
    pub parent_content_hash: String,
    /// The SHA-256 of the checkpoint whose policy visited the states.
    pub checkpoint_sha256: String,
    /// The SHA-256 of the visited-states file.
    pub states_sha256: String,
    /// The policy rolled out (e.g. `maml`).
    pub policy: String,
    /// The partition of its tasks (`train` or `val`).
    pub split: String,
    /// The tolerance setting whose release rule the rollouts used.
    pub setting: String,
    /// The expert's column radius (mm): how far from the pick's or the
    /// target's vertical it still descends straight to it.
    pub column_radius_mm: f64,
    /// The episodes this round added (indices in this dataset).
    pub episodes: Vec<u64>,
    /// Visited states the round read.
    pub states: u64,
    /// States the expert could not recover from, each ending its rollout's
    /// episode there (the states after it are not labelled).
    pub unrecoverable: Vec<UnrecoverableState>,
}

/// A visited state from which the expert found no motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnrecoverableState {
    /// The parent episode the rollout started from.
    pub parent_episode: u64,
    /// The task.
    pub task_index: u64,
    /// The step.
    pub frame_index: u64,
    /// Why the expert has no motion from there.
    pub reason: String,
}

/// Shard `index` of `count`: the contiguous range [`ShardInfo::task_range`] of
/// the tasks in dataset order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardInfo {
    /// This shard's index, `0..count`.
    pub index: u64,
    /// The number of shards (at least 1; 0 is treated as 1).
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
