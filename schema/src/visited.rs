//! The states a policy visited in closed loop, as one parquet table: what the
//! trainer writes (`trainer eval --record-states FILE`) and the generator's
//! relabeller reads (`dataset-gen relabel --states FILE`), the data half of
//! DAgger (Ross, Gordon and Bagnell, 2011).
//!
//! One row per visited state, in rollout order: the rollout (the parent
//! dataset's episode whose recorded start state and target it had), the step,
//! the joint state, and what the gripper was doing — the *stage* (the brick
//! still on the feeder, carried, or released), how many frames the stage has
//! lasted, and where a carried brick sits in the fingers. The relabeller needs
//! nothing else to replan the expert from that state and to render what the
//! camera saw.
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `episode_index` | int64 | the parent dataset's episode the rollout started from |
//! | `task_index` | int64 | its task (checked against the parent) |
//! | `brick_index` | int64 | its brick, 0…14 (checked against the parent) |
//! | `frame_index` | int64 | the step, from 0 (the recorded start state) |
//! | `observation.state` | 6 × float32 | joint angles (rad) |
//! | `stage` | string | `pick`, `carry` or `released` |
//! | `stage_frames` | int64 | frames in this stage, this one included (≥ 1) |
//! | `grip` | 2 × float32 | a carried brick's offset in the tool frame: along the fingers and down (m); 0 otherwise |
//!
//! The file's schema metadata `bricklay.visited` is a JSON [`VisitedHeader`]:
//! the dataset the rollouts ran in (its content hash), the checkpoint (its
//! SHA-256) and the policy, so a relabelled dataset can name what it came from.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use crate::error::{Result, SchemaError};
use crate::features::STATE;
use crate::parquet_io::{column, read_all_limited, vector_array, vector_column, write_batch};

/// The schema metadata key of the header.
pub const HEADER_KEY: &str = "bricklay.visited";

/// The version of this layout.
pub const VISITED_VERSION: u64 = 1;

/// The most rows a visited-states file may hold.
pub const MAX_VISITED_ROWS: u64 = 5_000_000;

/// The largest joint angle a row may hold (rad): two turns, past any robot's
/// limits (a reader checks its robot's own).
pub const MAX_JOINT_RAD: f32 = 12.6;

/// The largest grip offset a row may hold (m): a brick's length.
pub const MAX_GRIP_M: f32 = 0.25;

/// Where the brick being placed is, as far as the gripper knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// On the feeder: the gripper has not closed on it yet.
    Pick,
    /// In the fingers.
    Carry,
    /// Let go (after a carry).
    Released,
}

impl Stage {
    /// Its name in the table.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Pick => "pick",
            Stage::Carry => "carry",
            Stage::Released => "released",
        }
    }
}

impl std::str::FromStr for Stage {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "pick" => Ok(Stage::Pick),
            "carry" => Ok(Stage::Carry),
            "released" => Ok(Stage::Released),
            other => Err(format!("`{other}` is not a stage (pick, carry, released)")),
        }
    }
}

/// One visited state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisitedState {
    /// The parent dataset's episode the rollout started from.
    pub episode_index: u64,
    /// Its task.
    pub task_index: u64,
    /// Its brick (trial) index.
    pub brick_index: u32,
    /// The step, from 0.
    pub frame_index: u64,
    /// Joint angles (rad).
    pub joints: [f32; 6],
    /// What the gripper is doing.
    pub stage: Stage,
    /// Frames in this stage, this one included (at least 1).
    pub stage_frames: u64,
    /// A carried brick's offset in the tool frame, along the fingers and down (m).
    pub grip: [f32; 2],
}

/// What the rollouts ran in and with.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisitedHeader {
    /// [`VISITED_VERSION`].
    pub version: u64,
    /// The content hash of the dataset the rollouts ran in (the SHA-256 of
    /// its `SHA256SUMS`).
    pub dataset_content_hash: String,
    /// The SHA-256 of the checkpoint's weights file.
    pub checkpoint_sha256: String,
    /// The policy that was rolled out (e.g. `maml`).
    pub policy: String,
    /// The partition of the tasks rolled out (`train` or `val`).
    pub split: String,
    /// The tolerance setting whose release rule the rollouts used.
    pub setting: String,
}

/// Writes `states` (ordered by episode, then step) with `header` to `path`,
/// under a temporary name renamed when complete.
pub fn write(path: &Path, header: &VisitedHeader, states: &[VisitedState]) -> Result<()> {
    check_order(path, states)?;
    let int =
        |f: &dyn Fn(&VisitedState) -> i64| -> ArrayRef { Arc::new(Int64Array::from_iter_values(states.iter().map(f))) };
    let fields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new("task_index", DataType::Int64, false),
        Field::new("brick_index", DataType::Int64, false),
        Field::new("frame_index", DataType::Int64, false),
        Field::new(STATE, vector_array::<6>(&[]).data_type().clone(), false),
        Field::new("stage", DataType::Utf8, false),
        Field::new("stage_frames", DataType::Int64, false),
        Field::new("grip", vector_array::<2>(&[]).data_type().clone(), false),
    ];
    let joints: Vec<[f32; 6]> = states.iter().map(|s| s.joints).collect();
    let grips: Vec<[f32; 2]> = states.iter().map(|s| s.grip).collect();
    let cols: Vec<ArrayRef> = vec![
        int(&|s| s.episode_index as i64),
        int(&|s| s.task_index as i64),
        int(&|s| s.brick_index as i64),
        int(&|s| s.frame_index as i64),
        vector_array(&joints),
        Arc::new(StringArray::from_iter_values(states.iter().map(|s| s.stage.as_str()))),
        int(&|s| s.stage_frames as i64),
        vector_array(&grips),
    ];
    let json = serde_json::to_string(header).expect("a header serialises");
    let schema = Arc::new(Schema::new_with_metadata(fields, HashMap::from([(HEADER_KEY.to_string(), json)])));
    let batch = RecordBatch::try_new(schema, cols).map_err(|e| SchemaError::arrow(path, e))?;
    write_batch(path, &batch)
}

/// Reads a visited-states file: its header and its states, every value checked
/// (finite joints and grips, known stages, `stage_frames` ≥ 1, non-negative
/// indices, bricks 0…14, rows ordered by episode and step without repeats).
pub fn read(path: &Path) -> Result<(VisitedHeader, Vec<VisitedState>)> {
    let batch = read_all_limited(path, MAX_VISITED_ROWS)?;
    let text = batch
        .schema()
        .metadata()
        .get(HEADER_KEY)
        .cloned()
        .ok_or_else(|| SchemaError::invalid(path, HEADER_KEY, "the schema metadata has no header"))?;
    let header: VisitedHeader =
        serde_json::from_str(&text).map_err(|e| SchemaError::invalid(path, HEADER_KEY, e.to_string()))?;
    check_header(path, &header)?;
    if header.version != VISITED_VERSION {
        return Err(SchemaError::invalid(
            path,
            HEADER_KEY,
            format!("version {} is not supported (allowed: {VISITED_VERSION})", header.version),
        ));
    }
    for (field, col) in batch.schema().fields().iter().zip(batch.columns()) {
        let nested = col.as_any().downcast_ref::<arrow::array::FixedSizeListArray>().map(|l| l.values().null_count());
        if col.null_count() > 0 || nested.unwrap_or(0) > 0 {
            return Err(SchemaError::invalid(path, field.name().as_str(), "holds nulls (every value is required)"));
        }
    }
    let ints = |name: &str| -> Result<Vec<u64>> {
        let a: &Int64Array = column(&batch, name, path)?;
        a.values()
            .iter()
            .enumerate()
            .map(|(row, &v)| {
                u64::try_from(v)
                    .map_err(|_| SchemaError::invalid(path, name, format!("row {row}: {v} is negative (allowed: ≥ 0)")))
            })
            .collect()
    };
    let (episodes, tasks, bricks, frames, stage_frames) = (
        ints("episode_index")?,
        ints("task_index")?,
        ints("brick_index")?,
        ints("frame_index")?,
        ints("stage_frames")?,
    );
    let joints = vector_column::<6>(&batch, STATE, path)?;
    let grips = vector_column::<2>(&batch, "grip", path)?;
    let stages: &StringArray = column(&batch, "stage", path)?;
    let mut out = Vec::with_capacity(batch.num_rows());
    for row in 0..batch.num_rows() {
        let bad = |field: &str, reason: String| SchemaError::invalid(path, field, format!("row {row}: {reason}"));
        let stage: Stage = stages.value(row).parse().map_err(|e| bad("stage", e))?;
        if bricks[row] > 14 {
            return Err(bad("brick_index", format!("{} is not a brick of a wall (allowed: 0…14)", bricks[row])));
        }
        if stage_frames[row] == 0 {
            return Err(bad("stage_frames", "0 (allowed: ≥ 1)".into()));
        }
        if let Some(v) = joints[row].iter().find(|v| !(v.is_finite() && v.abs() <= MAX_JOINT_RAD)) {
            return Err(bad(STATE, format!("{v} rad (allowed: finite, within ±{MAX_JOINT_RAD} rad)")));
        }
        if let Some(v) = grips[row].iter().find(|v| !(v.is_finite() && v.abs() <= MAX_GRIP_M)) {
            return Err(bad("grip", format!("{v} m (allowed: finite, within ±{MAX_GRIP_M} m)")));
        }
        out.push(VisitedState {
            episode_index: episodes[row],
            task_index: tasks[row],
            brick_index: bricks[row] as u32,
            frame_index: frames[row],
            joints: joints[row],
            stage,
            stage_frames: stage_frames[row],
            grip: grips[row],
        });
    }
    check_order(path, &out)?;
    Ok((header, out))
}

/// Hashes are 64 lowercase hex digits; names are short, lowercase ASCII words
/// (they are written into dataset cards and meta files).
fn check_header(path: &Path, header: &VisitedHeader) -> Result<()> {
    for (field, value) in
        [("dataset_content_hash", &header.dataset_content_hash), ("checkpoint_sha256", &header.checkpoint_sha256)]
    {
        if value.len() != 64 || !value.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            let shown: String = value.chars().take(70).collect::<String>().escape_debug().to_string();
            return Err(SchemaError::invalid(
                path,
                format!("{HEADER_KEY}.{field}"),
                format!("`{shown}` is not 64 lowercase hex digits"),
            ));
        }
    }
    for (field, value) in [("policy", &header.policy), ("setting", &header.setting)] {
        let word = |b: u8| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_';
        if value.is_empty() || value.len() > 40 || !value.bytes().all(word) {
            return Err(SchemaError::invalid(
                path,
                format!("{HEADER_KEY}.{field}"),
                "must be 1–40 characters of a–z, 0–9, - and _",
            ));
        }
    }
    if !matches!(header.split.as_str(), "train" | "val") {
        return Err(SchemaError::invalid(
            path,
            format!("{HEADER_KEY}.split"),
            format!("`{}` (allowed: train, val; test walls stay unseen)", header.split.escape_debug()),
        ));
    }
    Ok(())
}

fn check_order(path: &Path, states: &[VisitedState]) -> Result<()> {
    for (row, s) in states.iter().enumerate() {
        let first = row == 0 || states[row - 1].episode_index != s.episode_index;
        if first && (s.frame_index, s.stage, s.stage_frames) != (0, Stage::Pick, 1) {
            return Err(SchemaError::invalid(
                path,
                "frame_index",
                format!(
                    "row {row}: episode {}'s first row is step {}, {} for {} frames (a rollout starts at step 0, \
                     pick, 1 frame)",
                    s.episode_index,
                    s.frame_index,
                    s.stage.as_str(),
                    s.stage_frames
                ),
            ));
        }
    }
    for (row, w) in states.windows(2).enumerate() {
        let (a, b) = (&w[0], &w[1]);
        if (b.episode_index, b.frame_index) <= (a.episode_index, a.frame_index) {
            return Err(SchemaError::invalid(
                path,
                "frame_index",
                format!(
                    "row {}: episode {} step {} follows episode {} step {} (rows go by episode, then step, once each)",
                    row + 1,
                    b.episode_index,
                    b.frame_index,
                    a.episode_index,
                    a.frame_index
                ),
            ));
        }
        let same = b.episode_index == a.episode_index;
        if same && b.frame_index != a.frame_index + 1 {
            return Err(SchemaError::invalid(
                path,
                "frame_index",
                format!(
                    "row {}: episode {} step {} follows step {} (a rollout's steps go 0, 1, 2, …)",
                    row + 1,
                    b.episode_index,
                    b.frame_index,
                    a.frame_index
                ),
            ));
        }
        if same {
            let allowed = match (a.stage, b.stage) {
                (x, y) if x == y => b.stage_frames == a.stage_frames + 1,
                (Stage::Pick, Stage::Carry) | (Stage::Carry, Stage::Released) => b.stage_frames == 1,
                _ => false,
            };
            if !allowed {
                return Err(SchemaError::invalid(
                    path,
                    "stage",
                    format!(
                        "row {}: {} for {} frames follows {} for {} (stages go pick → carry → released, each \
                         counting its frames from 1)",
                        row + 1,
                        b.stage.as_str(),
                        b.stage_frames,
                        a.stage.as_str(),
                        a.stage_frames
                    ),
                ));
            }
        }
        if same && (b.task_index, b.brick_index) != (a.task_index, a.brick_index) {
            return Err(SchemaError::invalid(
                path,
                "task_index",
                format!("row {}: episode {} changes task or brick within its rows", row + 1, b.episode_index),
            ));
        }
    }
    Ok(())
}

/// The rows of each rollout (one parent episode), in order.
pub fn rollouts(states: &[VisitedState]) -> impl Iterator<Item = &[VisitedState]> {
    states.chunk_by(|a, b| a.episode_index == b.episode_index)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> VisitedHeader {
        VisitedHeader {
            version: VISITED_VERSION,
            dataset_content_hash: "ab".repeat(32),
            checkpoint_sha256: "cd".repeat(32),
            policy: "maml".into(),
            split: "train".into(),
            setting: "strict".into(),
        }
    }

    fn state(episode: u64, frame: u64, stage: Stage, stage_frames: u64) -> VisitedState {
        VisitedState {
            episode_index: episode,
            task_index: 3,
            brick_index: 2,
            frame_index: frame,
            joints: [0.1, -0.2, 0.3, 0.0, 1.2, frame as f32],
            stage,
            stage_frames,
            grip: if stage == Stage::Carry { [0.02, -0.001] } else { [0.0; 2] },
        }
    }

    #[test]
    fn round_trips_with_its_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("visited.parquet");
        let states = vec![
            state(7, 0, Stage::Pick, 1),
            state(7, 1, Stage::Carry, 1),
            state(7, 2, Stage::Carry, 2),
            state(7, 3, Stage::Released, 1),
            state(9, 0, Stage::Pick, 1),
        ];
        write(&path, &header(), &states).unwrap();
        let (h, back) = read(&path).unwrap();
        assert_eq!(h, header());
        assert_eq!(back, states);
        let groups: Vec<usize> = rollouts(&back).map(|r| r.len()).collect();
        assert_eq!(groups, [4, 1]);
    }

    #[test]
    fn refuses_rows_out_of_order_and_bad_values() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("visited.parquet");
        let p = |frame, stage, n| state(7, frame, stage, n);
        for (rows, says) in [
            (vec![p(0, Stage::Pick, 1), p(0, Stage::Pick, 2)], "episode 7 step 0 follows episode 7 step 0"),
            (vec![p(0, Stage::Pick, 1), p(2, Stage::Pick, 2)], "step 2 follows step 0"),
            (vec![p(3, Stage::Pick, 4)], "first row is step 3"),
            (vec![p(0, Stage::Pick, 1), p(1, Stage::Released, 1)], "released for 1 frames follows pick"),
            (
                vec![p(0, Stage::Pick, 1), p(1, Stage::Carry, 1), p(2, Stage::Pick, 1)],
                "pick for 1 frames follows carry",
            ),
            (vec![p(0, Stage::Pick, 1), p(1, Stage::Pick, 5)], "pick for 5 frames follows pick for 1"),
        ] {
            let err = write(&path, &header(), &rows).unwrap_err().to_string();
            assert!(err.contains(says), "{err}");
            assert!(!path.exists());
        }
        let one = |f: &dyn Fn(&mut VisitedState)| {
            let mut s = state(7, 0, Stage::Pick, 1);
            f(&mut s);
            write(&path, &header(), &[s]).unwrap();
            read(&path).unwrap_err().to_string()
        };
        let err = one(&|s| s.joints[2] = f32::NAN);
        assert!(err.contains("observation.state") && err.contains("row 0") && err.contains("allowed: finite"), "{err}");
        let err = one(&|s| s.joints[0] = 1e30);
        assert!(err.contains("observation.state") && err.contains("within ±12.6 rad"), "{err}");
        let err = one(&|s| s.grip[1] = 3.0);
        assert!(err.contains("grip") && err.contains("within ±0.25 m"), "{err}");
        let err = one(&|s| s.brick_index = 15);
        assert!(err.contains("allowed: 0…14"), "{err}");
    }

    #[test]
    fn refuses_a_file_without_its_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tasks.parquet");
        let tasks = crate::tables::tasks_batch(&[crate::TaskRow {
            task_index: 0,
            task: "t".into(),
            design_class: crate::DesignClass::Straight,
            split: crate::Split::Train,
            params: [0.0; 8],
        }]);
        write_batch(&path, &tasks).unwrap();
        let err = read(&path).unwrap_err().to_string();
        assert!(err.contains(HEADER_KEY), "{err}");
    }
}
