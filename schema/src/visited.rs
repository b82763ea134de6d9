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
        if let Some(v) = joints[row].iter().find(|v| !v.is_finite()) {
            return Err(bad(STATE, format!("{v} is not finite")));
        }
        if let Some(v) = grips[row].iter().find(|v| !v.is_finite()) {
            return Err(bad("grip", format!("{v} is not finite")));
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
            return Err(SchemaError::invalid(path, format!("{HEADER_KEY}.{field}"), "is not 64 lowercase hex digits"));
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
        if b.episode_index == a.episode_index && (b.task_index, b.brick_index) != (a.task_index, a.brick_index) {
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

    fn state(episode: u64, frame: u64, stage: Stage) -> VisitedState {
        VisitedState {
            episode_index: episode,
            task_index: 3,
            brick_index: 2,
            frame_index: frame,
            joints: [0.1, -0.2, 0.3, 0.0, 1.2, frame as f32],
            stage,
            stage_frames: frame + 1,
            grip: if stage == Stage::Carry { [0.02, -0.001] } else { [0.0; 2] },
        }
    }

    #[test]
    fn round_trips_with_its_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("visited.parquet");
        let states = vec![state(7, 0, Stage::Pick), state(7, 1, Stage::Carry), state(9, 0, Stage::Released)];
        write(&path, &header(), &states).unwrap();
        let (h, back) = read(&path).unwrap();
        assert_eq!(h, header());
        assert_eq!(back, states);
        let groups: Vec<usize> = rollouts(&back).map(|r| r.len()).collect();
        assert_eq!(groups, [2, 1]);
    }

    #[test]
    fn refuses_rows_out_of_order_and_bad_values() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("visited.parquet");
        let err = write(&path, &header(), &[state(7, 1, Stage::Pick), state(7, 1, Stage::Pick)]).unwrap_err();
        assert!(err.to_string().contains("episode 7 step 1 follows episode 7 step 1"), "{err}");
        assert!(!path.exists());
        let mut nan = state(7, 0, Stage::Pick);
        nan.joints[2] = f32::NAN;
        write(&path, &header(), &[nan]).unwrap();
        let err = read(&path).unwrap_err().to_string();
        assert!(err.contains("observation.state") && err.contains("row 0") && err.contains("not finite"), "{err}");
        let mut zero = state(7, 0, Stage::Pick);
        zero.stage_frames = 0;
        write(&path, &header(), &[zero]).unwrap();
        let err = read(&path).unwrap_err().to_string();
        assert!(err.contains("stage_frames") && err.contains("allowed: ≥ 1"), "{err}");
        let mut far = state(7, 0, Stage::Pick);
        far.brick_index = 15;
        write(&path, &header(), &[far]).unwrap();
        assert!(read(&path).unwrap_err().to_string().contains("allowed: 0…14"));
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
