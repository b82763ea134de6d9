//! The frame features of a bricklay dataset: names, dtypes, shapes and the names of
//! vector entries, and the arrow schema of the frame parquet files that follows from
//! them. Vectors are `fixed_size_list<float32>`; shape-`[1]` features are plain
//! scalar columns, as LeRobot stores them. The optional lossless depth image
//! ([`DEPTH_MM`], see [`crate::depth_image`]) is a `struct<bytes, path>` column, as
//! LeRobot stores `image` features.

use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use serde_json::{json, Map, Value};

/// The RGB video feature: one GIF per episode under `videos/observation.images.rgb/`,
/// shape `[height, width, 3]`.
pub const RGB: &str = "observation.images.rgb";
/// The 8-bit depth video feature: one grey GIF per episode under
/// `videos/observation.images.depth/`, coded as in [`crate::camera::DepthQuantisation`]
/// (decoded as 3 equal channels).
pub const DEPTH: &str = "observation.images.depth";
/// Optional: depth in millimetres as a 16-bit PNG per frame, inside the data files.
pub const DEPTH_MM: &str = "observation.images.depth_mm";
/// Joint angles of the six joints (rad), float32 × 6 ([`JOINT_NAMES`]).
pub const STATE: &str = "observation.state";
/// TCP pose in the world: x, y, z (m) and a unit quaternion qx, qy, qz, qw; float32 × 7
/// ([`POSE_NAMES`]).
pub const EE_POSE: &str = "observation.ee_pose";
/// Target pose of the brick being placed, in the form of [`EE_POSE`]; float32 × 7.
pub const TARGET_POSE: &str = "observation.target_pose";
/// The wall's 8 stored design parameters, constant over an episode; float32 × 8
/// ([`WALL_PARAM_NAMES`]).
pub const WALL_PARAMS: &str = "observation.wall_params";
/// Gripper state, one float32: 1 while it holds the brick (closed), 0 when open.
pub const GRIPPER: &str = "observation.gripper";
/// Joint increments `q[t+1] − q[t]` (rad), 0 on the last frame; float32 × 6.
pub const ACTION: &str = "action";
/// Time of the frame in its episode (s): `frame_index / fps`, float32.
pub const TIMESTAMP: &str = "timestamp";
/// Index of the frame within its episode, from 0 (int64).
pub const FRAME_INDEX: &str = "frame_index";
/// Index of the frame's episode in the dataset, from 0 (int64).
pub const EPISODE_INDEX: &str = "episode_index";
/// Global index of the frame over the whole dataset, from 0 (int64).
pub const INDEX: &str = "index";
/// Index of the frame's task (its row in `meta/tasks.parquet`; int64).
pub const TASK_INDEX: &str = "task_index";

/// The two video features, in the order they are written.
pub const VIDEO_KEYS: [&str; 2] = [RGB, DEPTH];

/// Names of the six joints, entries of `observation.state` and `action`.
pub const JOINT_NAMES: [&str; 6] = ["j1", "j2", "j3", "j4", "j5", "j6"];
/// Entries of a pose vector: position (m) and unit quaternion (x, y, z, w).
pub const POSE_NAMES: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];
/// Entries of `observation.wall_params` (units in `meta/bricklay.json`).
pub const WALL_PARAM_NAMES: [&str; 8] =
    ["start_x", "start_y", "rotation", "amplitude", "frequency", "displacement", "rot_offset", "spacing"];

/// Element type of a feature, as LeRobot names it in `info.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// 32-bit float numbers (scalars or `fixed_size_list<float32>` vectors).
    Float32,
    /// 64-bit signed integers (the index columns).
    Int64,
    /// A video stored as files beside the parquet data (here one GIF per episode).
    Video,
    /// An encoded image per frame, stored in the parquet files.
    Image,
}

impl Dtype {
    /// The name LeRobot uses in `info.json` (`float32`, `int64`, `video` or `image`).
    pub fn as_str(self) -> &'static str {
        match self {
            Dtype::Float32 => "float32",
            Dtype::Int64 => "int64",
            Dtype::Video => "video",
            Dtype::Image => "image",
        }
    }
}

/// One frame feature.
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    /// Feature name, e.g. `observation.state` (the column or video key).
    pub name: &'static str,
    /// Element type.
    pub dtype: Dtype,
    /// Shape per frame: `[n]` for vectors and scalars, `[height, width, channels]` for
    /// images and videos.
    pub shape: Vec<usize>,
    /// Names of the entries of a vector (or of the image axes); empty for plain scalars.
    pub names: Vec<&'static str>,
}

impl Feature {
    fn vector(name: &'static str, names: &[&'static str]) -> Self {
        Self { name, dtype: Dtype::Float32, shape: vec![names.len()], names: names.to_vec() }
    }
    fn scalar(name: &'static str, dtype: Dtype) -> Self {
        Self { name, dtype, shape: vec![1], names: vec![] }
    }

    /// Whether the feature is stored in the frame parquet files (videos are not).
    pub fn in_parquet(&self) -> bool {
        self.dtype != Dtype::Video
    }

    /// Whether the feature is a numeric parquet column (with per-entry statistics).
    pub fn is_numeric(&self) -> bool {
        matches!(self.dtype, Dtype::Float32 | Dtype::Int64)
    }

    /// Number of scalar entries per frame (product of the shape).
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }

    /// Arrow type of the feature's parquet column.
    pub fn arrow_type(&self) -> DataType {
        let element = match self.dtype {
            Dtype::Float32 => DataType::Float32,
            Dtype::Int64 | Dtype::Video => DataType::Int64,
            Dtype::Image => return image_struct_type(),
        };
        if self.shape == [1] {
            element
        } else {
            DataType::FixedSizeList(Arc::new(Field::new("item", element, true)), self.width() as i32)
        }
    }
}

/// The arrow type of an `image` column, as Hugging Face `datasets.Image()` stores
/// it: the encoded file's bytes and a file name.
pub fn image_struct_type() -> DataType {
    DataType::Struct(Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ]))
}

/// Size and rate of the video features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoShape {
    /// Frame width (pixels).
    pub width: u32,
    /// Frame height (pixels).
    pub height: u32,
    /// Frames per second; must divide 100 (GIF delays are whole centiseconds).
    pub fps: u32,
}

/// Every frame feature of a bricklay dataset, in column order: the two videos,
/// with `depth_png16` the lossless depth image, then the other parquet columns.
pub fn frame_features(video: VideoShape, depth_png16: bool) -> Vec<Feature> {
    let (h, w) = (video.height as usize, video.width as usize);
    let image =
        |name| Feature { name, dtype: Dtype::Video, shape: vec![h, w, 3], names: vec!["height", "width", "channels"] };
    let depth_mm = Feature {
        name: DEPTH_MM,
        dtype: Dtype::Image,
        shape: vec![h, w, 1],
        names: vec!["height", "width", "channels"],
    };
    [image(RGB), image(DEPTH)]
        .into_iter()
        .chain(depth_png16.then_some(depth_mm))
        .chain([
            Feature::vector(STATE, &JOINT_NAMES),
            Feature::vector(EE_POSE, &POSE_NAMES),
            Feature::vector(TARGET_POSE, &POSE_NAMES),
            Feature::vector(WALL_PARAMS, &WALL_PARAM_NAMES),
            Feature { name: GRIPPER, dtype: Dtype::Float32, shape: vec![1], names: vec!["closed"] },
            Feature::vector(ACTION, &JOINT_NAMES),
            Feature::scalar(TIMESTAMP, Dtype::Float32),
            Feature::scalar(FRAME_INDEX, Dtype::Int64),
            Feature::scalar(EPISODE_INDEX, Dtype::Int64),
            Feature::scalar(INDEX, Dtype::Int64),
            Feature::scalar(TASK_INDEX, Dtype::Int64),
        ])
        .collect()
}

/// Whether an `info.json` features object declares the lossless depth image.
pub fn declares_depth_png16(features: &Value) -> bool {
    features.get(DEPTH_MM).is_some()
}

/// The arrow schema of a frame parquet file.
pub fn frame_schema(features: &[Feature]) -> SchemaRef {
    let fields: Vec<Field> =
        features.iter().filter(|f| f.in_parquet()).map(|f| Field::new(f.name, f.arrow_type(), false)).collect();
    Arc::new(Schema::new(fields))
}

/// The `features` object of `meta/info.json`.
pub fn info_features_json(features: &[Feature], video: VideoShape) -> Value {
    let mut map = Map::new();
    for f in features {
        let mut entry = json!({
            "dtype": f.dtype.as_str(),
            "shape": f.shape,
            "names": if f.names.is_empty() { Value::Null } else { json!(f.names) },
        });
        if f.dtype == Dtype::Video {
            entry["info"] = json!({
                "video.height": video.height,
                "video.width": video.width,
                "video.codec": "gif",
                "video.pix_fmt": "rgb24",
                "video.is_depth_map": false,
                "video.fps": video.fps,
                "video.channels": 3,
                "has_audio": false,
            });
        }
        if f.dtype == Dtype::Image {
            // LeRobot: a depth map, returned as float32 (1, H, W) in this unit.
            entry["info"] = json!({ "is_depth_map": true, "depth_unit": "mm" });
        }
        map.insert(f.name.to_string(), entry);
    }
    Value::Object(map)
}
