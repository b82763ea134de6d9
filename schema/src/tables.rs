//! The rows of `meta/tasks.parquet` and `meta/episodes/...parquet`, and their
//! conversion to and from arrow record batches.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, Field, Schema};

use crate::design::{DesignClass, Split};
use crate::error::{Result, SchemaError};
use crate::features::{VIDEO_KEYS, WALL_PARAM_NAMES};
use crate::parquet_io::column;
use crate::paths::FileId;

/// One task (one wall design).
#[derive(Debug, Clone, PartialEq)]
pub struct TaskRow {
    /// Position of the task in dataset order, from 0.
    pub task_index: u64,
    /// A readable description, e.g. `"lay a wave wall of 15 bricks: start (0.0120,
    /// 0.9530) m, ..."`.
    pub task: String,
    /// The task's design class.
    pub design_class: DesignClass,
    /// The partition the task belongs to.
    pub split: Split,
    /// The 8 wall parameters, in the order of [`WALL_PARAM_NAMES`].
    pub params: [f64; 8],
}

/// The pandas metadata LeRobot needs on `meta/tasks.parquet`: the `task` column is
/// the DataFrame's index (without it LeRobot reads task strings as 0).
pub fn tasks_pandas_metadata() -> String {
    let mut columns = vec![serde_json::json!({
        "name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null
    })];
    let mut push = |name: &str, pandas: &str, numpy: &str| {
        columns.push(serde_json::json!({
            "name": name, "field_name": name, "pandas_type": pandas, "numpy_type": numpy, "metadata": null
        }))
    };
    push("design_class", "unicode", "object");
    push("split", "unicode", "object");
    for p in WALL_PARAM_NAMES {
        push(p, "float64", "float64");
    }
    push("task", "unicode", "object");
    serde_json::json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": columns,
        "creator": {"library": "bricklay", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    })
    .to_string()
}

/// `meta/tasks.parquet` as a record batch (with the pandas metadata).
pub fn tasks_batch(tasks: &[TaskRow]) -> RecordBatch {
    let mut fields = vec![
        Field::new("task_index", DataType::Int64, false),
        Field::new("design_class", DataType::Utf8, false),
        Field::new("split", DataType::Utf8, false),
    ];
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_iter_values(tasks.iter().map(|t| t.task_index as i64))),
        Arc::new(StringArray::from_iter_values(tasks.iter().map(|t| t.design_class.as_str()))),
        Arc::new(StringArray::from_iter_values(tasks.iter().map(|t| t.split.as_str()))),
    ];
    for (j, name) in WALL_PARAM_NAMES.iter().enumerate() {
        fields.push(Field::new(*name, DataType::Float64, false));
        cols.push(Arc::new(Float64Array::from_iter_values(tasks.iter().map(|t| t.params[j]))));
    }
    fields.push(Field::new("task", DataType::Utf8, false));
    cols.push(Arc::new(StringArray::from_iter_values(tasks.iter().map(|t| t.task.as_str()))));
    let metadata = HashMap::from([("pandas".to_string(), tasks_pandas_metadata())]);
    let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
    RecordBatch::try_new(schema, cols).expect("task columns have equal length")
}

fn parse<T: std::str::FromStr<Err = String>>(s: &str, path: &Path, field: &str) -> Result<T> {
    s.parse().map_err(|e: String| SchemaError::invalid(path, field, e))
}

/// Rows of `meta/tasks.parquet`.
pub fn tasks_from_batch(batch: &RecordBatch, path: &Path) -> Result<Vec<TaskRow>> {
    let index: &Int64Array = column(batch, "task_index", path)?;
    let task: &StringArray = column(batch, "task", path)?;
    let class: &StringArray = column(batch, "design_class", path)?;
    let split: &StringArray = column(batch, "split", path)?;
    let params: Vec<&Float64Array> = WALL_PARAM_NAMES.iter().map(|p| column(batch, p, path)).collect::<Result<_>>()?;
    (0..batch.num_rows())
        .map(|i| {
            Ok(TaskRow {
                task_index: index.value(i) as u64,
                task: task.value(i).to_string(),
                design_class: parse(class.value(i), path, "design_class")?,
                split: parse(split.value(i), path, "split")?,
                params: std::array::from_fn(|j| params[j].value(i)),
            })
        })
        .collect()
}

/// Deterministic outcomes of planning and physics for one episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeOutcome {
    /// Planner attempts (new seeds) needed for this trial, 1 if the first succeeded.
    pub plan_attempts: u32,
    /// Bi-RRT iterations of the successful attempt.
    pub plan_iterations: u32,
    /// Joint-space path length of the transfer after smoothing (rad).
    pub path_length_rad: f32,
    /// How far the brick moved while settling under gravity (m).
    pub settle_displacement_m: f32,
    /// How much its yaw changed while settling (deg).
    pub settle_yaw_change_deg: f32,
    /// Whether it came to rest where it was placed.
    pub stable: bool,
}

/// One row of `meta/episodes/chunk-000/file-000.parquet`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRow {
    /// Position of the episode in the dataset, from 0.
    pub episode_index: u64,
    /// The episode's task (its row in `meta/tasks.parquet`).
    pub task_index: u64,
    /// The task's description ([`TaskRow::task`]); LeRobot's `tasks` column holds it as
    /// a one-element list.
    pub task: String,
    /// Number of frames.
    pub length: u64,
    /// The frame parquet file holding the episode (`data/chunk_index`, `data/file_index`).
    pub data_file: FileId,
    /// Global `index` of the episode's first frame.
    pub dataset_from_index: u64,
    /// Global `index` one past the episode's last frame (`dataset_from_index + length`).
    pub dataset_to_index: u64,
    /// Both videos of an episode share the file number.
    pub video_file: FileId,
    /// Start of the episode in its video files (s); 0, as each episode has its own GIFs.
    pub video_from_timestamp: f64,
    /// End of the episode in its video files (s): `length / fps`.
    pub video_to_timestamp: f64,
    /// The task's design class (repeated from the tasks table for filtering).
    pub design_class: DesignClass,
    /// Which brick of the wall the episode places, 0…14 (= the trial number k).
    pub brick_index: u32,
    /// Course (row) of that brick, from 0 at the bottom: `brick_index / 5`.
    pub course: u32,
    /// Column of that brick, from 0 at the wall start: `brick_index % 5`.
    pub column: u32,
    /// What planning and settling produced.
    pub outcome: EpisodeOutcome,
}

struct Columns {
    fields: Vec<Field>,
    arrays: Vec<ArrayRef>,
}

impl Columns {
    fn push(&mut self, name: &str, array: ArrayRef) {
        self.fields.push(Field::new(name, array.data_type().clone(), false));
        self.arrays.push(array);
    }
    fn int(&mut self, name: &str, rows: &[EpisodeRow], f: impl Fn(&EpisodeRow) -> u64) {
        self.push(name, Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| f(r) as i64))));
    }
}

/// `meta/episodes/...parquet` as a record batch: LeRobot's columns, then ours.
pub fn episodes_batch(rows: &[EpisodeRow]) -> RecordBatch {
    let mut c = Columns { fields: vec![], arrays: vec![] };
    c.int("episode_index", rows, |r| r.episode_index);
    let mut builder = arrow::array::ListBuilder::new(arrow::array::StringBuilder::new());
    for r in rows {
        builder.values().append_value(&r.task);
        builder.append(true);
    }
    let list = builder.finish();
    let item = Arc::new(Field::new("item", DataType::Utf8, true));
    let (_, offsets, values, nulls) = list.into_parts();
    c.push("tasks", Arc::new(ListArray::new(item, offsets, values, nulls)));
    c.int("length", rows, |r| r.length);
    c.int("data/chunk_index", rows, |r| r.data_file.chunk);
    c.int("data/file_index", rows, |r| r.data_file.file);
    c.int("dataset_from_index", rows, |r| r.dataset_from_index);
    c.int("dataset_to_index", rows, |r| r.dataset_to_index);
    for key in VIDEO_KEYS {
        c.int(&format!("videos/{key}/chunk_index"), rows, |r| r.video_file.chunk);
        c.int(&format!("videos/{key}/file_index"), rows, |r| r.video_file.file);
        c.push(
            &format!("videos/{key}/from_timestamp"),
            Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.video_from_timestamp))),
        );
        c.push(
            &format!("videos/{key}/to_timestamp"),
            Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.video_to_timestamp))),
        );
    }
    c.int("meta/episodes/chunk_index", rows, |_| 0);
    c.int("meta/episodes/file_index", rows, |_| 0);
    c.int("task_index", rows, |r| r.task_index);
    c.push("design_class", Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.design_class.as_str()))));
    c.int("brick_index", rows, |r| r.brick_index as u64);
    c.int("course", rows, |r| r.course as u64);
    c.int("column", rows, |r| r.column as u64);
    c.int("plan_attempts", rows, |r| r.outcome.plan_attempts as u64);
    c.int("plan_iterations", rows, |r| r.outcome.plan_iterations as u64);
    let f32col = |f: fn(&EpisodeOutcome) -> f32| -> ArrayRef {
        Arc::new(Float32Array::from_iter_values(rows.iter().map(|r| f(&r.outcome))))
    };
    c.push("path_length_rad", f32col(|o| o.path_length_rad));
    c.push("settle_displacement_m", f32col(|o| o.settle_displacement_m));
    c.push("settle_yaw_change_deg", f32col(|o| o.settle_yaw_change_deg));
    c.push("stable", Arc::new(BooleanArray::from(rows.iter().map(|r| r.outcome.stable).collect::<Vec<_>>())));
    RecordBatch::try_new(Arc::new(Schema::new(c.fields)), c.arrays).expect("episode columns have equal length")
}

/// Rows of `meta/episodes/...parquet`.
pub fn episodes_from_batch(batch: &RecordBatch, path: &Path) -> Result<Vec<EpisodeRow>> {
    let int = |name: &str| -> Result<&Int64Array> { column(batch, name, path) };
    let f64c = |name: &str| -> Result<&Float64Array> { column(batch, name, path) };
    let f32c = |name: &str| -> Result<&Float32Array> { column(batch, name, path) };
    let (ep, task_index, length) = (int("episode_index")?, int("task_index")?, int("length")?);
    let (dchunk, dfile) = (int("data/chunk_index")?, int("data/file_index")?);
    let (from, to) = (int("dataset_from_index")?, int("dataset_to_index")?);
    let v = VIDEO_KEYS[0];
    let (vchunk, vfile) = (int(&format!("videos/{v}/chunk_index"))?, int(&format!("videos/{v}/file_index"))?);
    let (vfrom, vto) = (f64c(&format!("videos/{v}/from_timestamp"))?, f64c(&format!("videos/{v}/to_timestamp"))?);
    let tasks: &ListArray = column(batch, "tasks", path)?;
    let class: &StringArray = column(batch, "design_class", path)?;
    let (brick, course, col) = (int("brick_index")?, int("course")?, int("column")?);
    let (attempts, iterations) = (int("plan_attempts")?, int("plan_iterations")?);
    let (plen, sdisp, syaw) =
        (f32c("path_length_rad")?, f32c("settle_displacement_m")?, f32c("settle_yaw_change_deg")?);
    let stable: &BooleanArray = column(batch, "stable", path)?;
    // An index or count: not negative.
    let index = |a: &Int64Array, name: &str, i: usize| -> Result<u64> {
        u64::try_from(a.value(i))
            .map_err(|_| SchemaError::invalid(path, name, format!("row {i}: {} is negative", a.value(i))))
    };
    // A brick's index, course or column, a plan's attempts or iterations: at most u32::MAX.
    let small = |a: &Int64Array, name: &str, i: usize| -> Result<u32> {
        u32::try_from(a.value(i)).map_err(|_| {
            SchemaError::invalid(
                path,
                name,
                format!("row {i}: {} is out of range (allowed: 0 ..= {})", a.value(i), u32::MAX),
            )
        })
    };
    (0..batch.num_rows())
        .map(|i| {
            let (brick_index, course_, column_) =
                (small(brick, "brick_index", i)?, small(course, "course", i)?, small(col, "column", i)?);
            if (course_, column_) != (brick_index / 5, brick_index % 5) {
                return Err(SchemaError::invalid(
                    path,
                    "course",
                    format!(
                        "row {i}: brick {brick_index} is course {}, column {} (the table says course {course_}, column \
                         {column_})",
                        brick_index / 5,
                        brick_index % 5
                    ),
                ));
            }
            let t = tasks.value(i);
            let t = t
                .as_any()
                .downcast_ref::<StringArray>()
                .filter(|a| a.len() == 1)
                .ok_or_else(|| SchemaError::invalid(path, "tasks", format!("row {i}: expected one task string")))?;
            Ok(EpisodeRow {
                episode_index: index(ep, "episode_index", i)?,
                task_index: index(task_index, "task_index", i)?,
                task: t.value(0).to_string(),
                length: index(length, "length", i)?,
                data_file: FileId {
                    chunk: index(dchunk, "data/chunk_index", i)?,
                    file: index(dfile, "data/file_index", i)?,
                },
                dataset_from_index: index(from, "dataset_from_index", i)?,
                dataset_to_index: index(to, "dataset_to_index", i)?,
                video_file: FileId {
                    chunk: index(vchunk, "videos/chunk_index", i)?,
                    file: index(vfile, "videos/file_index", i)?,
                },
                video_from_timestamp: vfrom.value(i),
                video_to_timestamp: vto.value(i),
                design_class: parse(class.value(i), path, "design_class")?,
                brick_index,
                course: course_,
                column: column_,
                outcome: EpisodeOutcome {
                    plan_attempts: small(attempts, "plan_attempts", i)?,
                    plan_iterations: small(iterations, "plan_iterations", i)?,
                    path_length_rad: plen.value(i),
                    settle_displacement_m: sdisp.value(i),
                    settle_yaw_change_deg: syaw.value(i),
                    stable: stable.value(i),
                },
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::ArrayRef;
    use std::sync::Arc;

    fn synthetic_rows() -> Vec<EpisodeRow> {
        let dir = tempfile::tempdir().unwrap();
        crate::synthetic::write_synthetic(dir.path(), &Default::default()).unwrap();
        crate::Dataset::open(dir.path()).unwrap().episodes
    }

    #[test]
    fn a_course_or_column_that_is_not_the_bricks_is_refused() {
        let mut rows = synthetic_rows();
        let path = Path::new("meta/episodes/chunk-000/file-000.parquet");
        assert_eq!(episodes_from_batch(&episodes_batch(&rows), path).unwrap(), rows);
        let k = rows[1].brick_index;
        rows[1].course += 1;
        let e = episodes_from_batch(&episodes_batch(&rows), path).unwrap_err().to_string();
        assert!(e.contains(&format!("brick {k} is course {}", k / 5)) && e.contains("row 1"), "{e}");
    }

    #[test]
    fn a_negative_or_oversized_integer_is_refused_not_wrapped() {
        let rows = synthetic_rows();
        let batch = episodes_batch(&rows);
        let path = Path::new("episodes.parquet");
        let with = |name: &str, v: i64| {
            let i = batch.schema().index_of(name).unwrap();
            let mut cols: Vec<ArrayRef> = batch.columns().to_vec();
            cols[i] = Arc::new(Int64Array::from(vec![v; batch.num_rows()]));
            let b = RecordBatch::try_new(batch.schema(), cols).unwrap();
            episodes_from_batch(&b, path).unwrap_err().to_string()
        };
        let e = with("episode_index", -1);
        assert!(e.contains("episode_index") && e.contains("-1 is negative"), "{e}");
        let e = with("plan_attempts", 1 << 33);
        assert!(e.contains("plan_attempts") && e.contains("out of range"), "{e}");
    }
}
