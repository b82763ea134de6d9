//! # bricklay-schema — the dataset contract
//!
//! Everything the generator and the trainer agree on, and nothing else: the
//! LeRobot v3.0 layout of a bricklay dataset, its frame features and arrow schemas,
//! the meta files (`info.json`, `stats.json`, `tasks.parquet`, the episodes table,
//! `bricklay.json`), versions, the robot and camera descriptions (with forward
//! kinematics, so a reader needs no generator code), the optional lossless depth
//! images ([`depth_image`]), a streaming [`DatasetWriter`],
//! a [`Dataset`] reader and [`validate()`].
//!
//! ```no_run
//! use bricklay_schema::{Dataset, Split, validate};
//! let ds = Dataset::open("datasets/sample")?;
//! for task in ds.tasks_in(Split::Test) {
//!     let first = ds.episodes_of_task(task.task_index).next().unwrap();
//!     let frames = ds.read_frames(first.episode_index)?;
//!     println!("{}: {} frames", task.task, frames.frames.len());
//! }
//! assert!(validate(ds.root()).is_valid());
//! # Ok::<(), bricklay_schema::SchemaError>(())
//! ```

#![deny(missing_docs)]

pub mod bounded;
pub mod camera;
pub mod card;
pub mod checksums;
pub mod cli;
mod config_error;
pub mod depth_image;
mod design;
mod error;
pub mod features;
pub mod files;
mod frames;
pub mod kinematics;
pub mod meta;
pub mod outcome;
pub mod parquet_io;
pub mod paths;
mod reader;
pub mod robot;
pub mod splitmix;
pub mod stats;
pub mod synthetic;
mod tables;
mod validate;
pub mod video;
pub mod visited;
mod writer;

// The contract's types and readers are re-exported here, each with this one
// path; the modules that hold them are private. The public modules are
// namespaces of their own (files, parquet, video, the meta files, ...).
pub use config_error::ConfigError;
pub use design::{
    paper_wall_parameters, DesignClass, DesignClassSpec, PartitionRule, Split, StratifyBy, WallParameter,
};
pub use error::{Result, SchemaError};
pub use frames::{frames_from_batch, image_array, images_from_batch, EpisodeFrames, FrameRows};
pub use reader::Dataset;
pub use tables::{episodes_from_batch, tasks_from_batch, EpisodeOutcome, EpisodeRow, TaskRow};
pub use validate::{validate, Problem, Report};
pub use writer::{DatasetSpec, DatasetWriter, EpisodeInput, WriteSummary};
