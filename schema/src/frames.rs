//! The frames of one episode, as the generator produces them and the trainer reads
//! them, and their conversion to and from the frame parquet columns.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, BinaryArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray};
use arrow::datatypes::DataType;

use crate::error::{Result, SchemaError};
use crate::features::*;
use crate::parquet_io::{column, vector_array, vector_column};

/// Per-frame values of one episode. All vectors have one entry per frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeFrames {
    /// Joint angles (rad).
    pub state: Vec<[f32; 6]>,
    /// TCP pose in the world: x, y, z (m), qx, qy, qz, qw.
    pub ee_pose: Vec<[f32; 7]>,
    /// Target pose of the brick being placed, same form.
    pub target_pose: Vec<[f32; 7]>,
    /// The wall's 8 parameters (constant over an episode).
    pub wall_params: Vec<[f32; 8]>,
    /// 1 while the gripper holds the brick, 0 when open.
    pub gripper: Vec<f32>,
    /// Joint increments `q[t+1] − q[t]` (rad); 0 on the last frame.
    pub action: Vec<[f32; 6]>,
}

impl EpisodeFrames {
    /// Number of frames (the length of [`EpisodeFrames::state`]; see
    /// [`EpisodeFrames::check_lengths`]).
    pub fn len(&self) -> usize {
        self.state.len()
    }

    /// Whether the episode has no frames.
    pub fn is_empty(&self) -> bool {
        self.state.is_empty()
    }

    /// Check that every column has the same number of frames.
    pub fn check_lengths(&self) -> std::result::Result<(), String> {
        let n = self.state.len();
        let lens = [
            (EE_POSE, self.ee_pose.len()),
            (TARGET_POSE, self.target_pose.len()),
            (WALL_PARAMS, self.wall_params.len()),
            (GRIPPER, self.gripper.len()),
            (ACTION, self.action.len()),
        ];
        if n == 0 {
            return Err("an episode needs at least one frame".into());
        }
        match lens.iter().find(|(_, l)| *l != n) {
            Some((name, l)) => Err(format!("{name} has {l} frames but {STATE} has {n}")),
            None => Ok(()),
        }
    }
}

/// The index columns of one episode's frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameIndexing {
    /// The episode's `episode_index`.
    pub episode_index: u64,
    /// Global `index` of the episode's first frame.
    pub first_index: u64,
    /// The episode's `task_index`.
    pub task_index: u64,
    /// Frames per second, for `timestamp = frame_index / fps`.
    pub fps: u32,
}

/// `timestamp` of a frame: `frame_index / fps`, rounded to float32.
pub fn timestamp(frame_index: u64, fps: u32) -> f32 {
    (frame_index as f64 / fps as f64) as f32
}

/// An `image` column: one encoded file per row, named after its frame.
pub fn image_array(images: &[Vec<u8>]) -> ArrayRef {
    let DataType::Struct(fields) = image_struct_type() else { unreachable!("image columns are structs") };
    let bytes = BinaryArray::from_iter_values(images.iter());
    let names = StringArray::from_iter_values((0..images.len()).map(crate::depth_image::frame_image_name));
    Arc::new(StructArray::new(fields, vec![Arc::new(bytes), Arc::new(names)], None))
}

/// One episode's frames as a record batch with the frame parquet schema of
/// `features`; `depth_pngs` (one per frame) fills [`DEPTH_MM`] where declared.
pub fn frames_batch(
    frames: &EpisodeFrames,
    ix: FrameIndexing,
    features: &[Feature],
    depth_pngs: Option<&[Vec<u8>]>,
) -> RecordBatch {
    let n = frames.len() as u64;
    let int =
        |f: &dyn Fn(u64) -> u64| -> ArrayRef { Arc::new(Int64Array::from_iter_values((0..n).map(|i| f(i) as i64))) };
    let mut cols: Vec<(&str, ArrayRef)> = vec![
        (STATE, vector_array(&frames.state)),
        (EE_POSE, vector_array(&frames.ee_pose)),
        (TARGET_POSE, vector_array(&frames.target_pose)),
        (WALL_PARAMS, vector_array(&frames.wall_params)),
        (GRIPPER, Arc::new(Float32Array::from(frames.gripper.clone()))),
        (ACTION, vector_array(&frames.action)),
        (TIMESTAMP, Arc::new(Float32Array::from_iter_values((0..n).map(|i| timestamp(i, ix.fps))))),
        (FRAME_INDEX, int(&|i| i)),
        (EPISODE_INDEX, int(&|_| ix.episode_index)),
        (INDEX, int(&|i| ix.first_index + i)),
        (TASK_INDEX, int(&|_| ix.task_index)),
    ];
    if let Some(pngs) = depth_pngs {
        cols.push((DEPTH_MM, image_array(pngs)));
    }
    let schema = frame_schema(features);
    let ordered: Vec<ArrayRef> = schema
        .fields()
        .iter()
        .map(|f| cols.iter().find(|(name, _)| name == f.name()).expect("every frame column is built").1.clone())
        .collect();
    RecordBatch::try_new(schema, ordered).expect("frame columns match the frame schema")
}

/// The encoded images of an `image` column (one per row), or an error naming the
/// file, the column and the first bad row.
pub fn images_from_batch(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<u8>>> {
    let col: &StructArray = column(batch, name, path)?;
    let bytes = col
        .column_by_name("bytes")
        .and_then(|b| b.as_any().downcast_ref::<BinaryArray>())
        .ok_or_else(|| SchemaError::invalid(path, name, "has no binary `bytes` field"))?;
    if let Some(i) = (0..col.len()).find(|&i| col.is_null(i) || bytes.is_null(i)) {
        return Err(SchemaError::invalid(path, name, format!("row {i} has no image bytes")));
    }
    Ok((0..col.len()).map(|i| bytes.value(i).to_vec()).collect())
}

/// Frames and index columns read back from a frame parquet file.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRows {
    /// The episode's per-frame feature values.
    pub frames: EpisodeFrames,
    /// `timestamp` of each frame (s).
    pub timestamp: Vec<f32>,
    /// `frame_index` of each frame (position within its episode).
    pub frame_index: Vec<i64>,
    /// `episode_index` of each frame.
    pub episode_index: Vec<i64>,
    /// Global `index` of each frame.
    pub index: Vec<i64>,
    /// `task_index` of each frame.
    pub task_index: Vec<i64>,
}

/// Take the frame columns out of a batch read from `path`.
pub fn frames_from_batch(batch: &RecordBatch, path: &Path) -> Result<FrameRows> {
    let ints = |name: &str| -> Result<Vec<i64>> { Ok(column::<Int64Array>(batch, name, path)?.values().to_vec()) };
    let floats = |name: &str| -> Result<Vec<f32>> { Ok(column::<Float32Array>(batch, name, path)?.values().to_vec()) };
    let frames = EpisodeFrames {
        state: vector_column(batch, STATE, path)?,
        ee_pose: vector_column(batch, EE_POSE, path)?,
        target_pose: vector_column(batch, TARGET_POSE, path)?,
        wall_params: vector_column(batch, WALL_PARAMS, path)?,
        gripper: floats(GRIPPER)?,
        action: vector_column(batch, ACTION, path)?,
    };
    frames.check_lengths().map_err(|e| SchemaError::invalid(path, STATE, e))?;
    Ok(FrameRows {
        frames,
        timestamp: floats(TIMESTAMP)?,
        frame_index: ints(FRAME_INDEX)?,
        episode_index: ints(EPISODE_INDEX)?,
        index: ints(INDEX)?,
        task_index: ints(TASK_INDEX)?,
    })
}

/// Each parquet feature's values per frame as f64 rows, for statistics.
pub fn numeric_rows(rows: &FrameRows) -> Vec<(&'static str, Vec<Vec<f64>>)> {
    fn conv<const N: usize>(v: &[[f32; N]]) -> Vec<Vec<f64>> {
        v.iter().map(|r| r.iter().map(|&x| x as f64).collect()).collect()
    }
    let scalars = |v: &[f32]| v.iter().map(|&x| vec![x as f64]).collect::<Vec<_>>();
    let ints = |v: &[i64]| v.iter().map(|&x| vec![x as f64]).collect::<Vec<_>>();
    let f = &rows.frames;
    vec![
        (STATE, conv(&f.state)),
        (EE_POSE, conv(&f.ee_pose)),
        (TARGET_POSE, conv(&f.target_pose)),
        (WALL_PARAMS, conv(&f.wall_params)),
        (GRIPPER, scalars(&f.gripper)),
        (ACTION, conv(&f.action)),
        (TIMESTAMP, scalars(&rows.timestamp)),
        (FRAME_INDEX, ints(&rows.frame_index)),
        (EPISODE_INDEX, ints(&rows.episode_index)),
        (INDEX, ints(&rows.index)),
        (TASK_INDEX, ints(&rows.task_index)),
    ]
}
