//! Opening a dataset: its meta files, tasks, episodes and partitions, and one
//! episode's frames, videos and (where present) lossless depth images without
//! touching the rest.

use std::path::{Path, PathBuf};

use arrow::array::{Int64Array, RecordBatch};

use crate::bounded;
use crate::checksums;
use crate::depth_image::decode_png16;
use crate::design::Split;
use crate::error::{Result, SchemaError};
use crate::features::{declares_depth_png16, DEPTH_MM};
use crate::frames::{frames_from_batch, images_from_batch, FrameRows};
use crate::meta::{BricklayMeta, Info, SUPPORTED_SCHEMA_VERSIONS};
use crate::parquet_io::{column, read_all_limited, Footers};
use crate::paths;
use crate::tables::{episodes_from_batch, tasks_from_batch, EpisodeRow, TaskRow};
use crate::video::{self, DecodedVideo};

/// An open dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// `meta/bricklay.json` (its `schema_version` checked before parsing).
    pub meta: BricklayMeta,
    /// The rows of `meta/tasks.parquet`, in dataset order.
    pub tasks: Vec<TaskRow>,
    /// The rows of the episodes table, in episode order.
    pub episodes: Vec<EpisodeRow>,
    /// The data files' footers, parsed on first use.
    footers: Footers,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = bounded::read_regular_text(path, bounded::MAX_JSON_BYTES)?;
    serde_json::from_str(&text).map_err(|e| SchemaError::json(path, e))
}

/// Check `meta/bricklay.json`'s `schema_version` before anything else is parsed.
pub fn check_schema_version(path: &Path, value: &serde_json::Value) -> Result<u64> {
    let found = value
        .get("schema_version")
        .and_then(|v| v.as_u64())
        .ok_or_else(|| SchemaError::invalid(path, "schema_version", "missing or not a non-negative integer"))?;
    if !SUPPORTED_SCHEMA_VERSIONS.contains(&found) {
        let supported = SUPPORTED_SCHEMA_VERSIONS.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ");
        return Err(SchemaError::UnsupportedSchemaVersion { path: path.to_path_buf(), found, supported });
    }
    Ok(found)
}

/// Parse a typed JSON meta file.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(path: &Path, value: serde_json::Value) -> Result<T> {
    serde_json::from_value(value).map_err(|e| SchemaError::json(path, e))
}

impl Dataset {
    /// Open the dataset in `root`: reads the meta files only.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self> {
        let root = root.into();
        if !root.is_dir() {
            return Err(SchemaError::input(root.display().to_string(), "is not a dataset folder (no such directory)"));
        }
        let meta_path = root.join(paths::BRICKLAY);
        let meta_value = read_json(&meta_path)?;
        check_schema_version(&meta_path, &meta_value)?;
        let meta: BricklayMeta = parse_json(&meta_path, meta_value)?;
        let info_path = root.join(paths::INFO);
        let info: Info = parse_json(&info_path, read_json(&info_path)?)?;
        let tasks_path = root.join(paths::TASKS);
        let tasks = tasks_from_batch(&read_all_limited(&tasks_path, bounded::MAX_TASKS)?, &tasks_path)?;
        let episodes_path = root.join(paths::EPISODES);
        let episodes = episodes_from_batch(&read_all_limited(&episodes_path, bounded::MAX_EPISODES)?, &episodes_path)?;
        Ok(Self { root, info, meta, tasks, episodes, footers: Footers::default() })
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The statistics of `feature` in `meta/stats.json`, typed
    /// ([`crate::stats::FeatureStats::from_json`]); the error names the file,
    /// the feature and what is wrong.
    pub fn feature_stats(&self, feature: &str) -> Result<crate::stats::FeatureStats> {
        let path = self.root.join(paths::STATS);
        let all = read_json(&path)?;
        let what = || format!("{}: `{feature}`", path.display());
        let entry = all.get(feature).ok_or_else(|| SchemaError::input(what(), "no such feature"))?;
        crate::stats::FeatureStats::from_json(entry).map_err(|e| SchemaError::input(what(), e))
    }

    /// The tasks of one partition.
    pub fn tasks_in(&self, split: Split) -> impl Iterator<Item = &TaskRow> {
        self.tasks.iter().filter(move |t| t.split == split)
    }

    /// The episodes of one task, in trial order.
    pub fn episodes_of_task(&self, task_index: u64) -> impl Iterator<Item = &EpisodeRow> {
        self.episodes.iter().filter(move |e| e.task_index == task_index)
    }

    /// One episode's row, or an error naming the valid range.
    pub fn episode(&self, episode_index: u64) -> Result<&EpisodeRow> {
        self.episodes.get(episode_index as usize).filter(|e| e.episode_index == episode_index).ok_or_else(|| {
            SchemaError::input(
                format!("episode {episode_index}"),
                format!("not in this dataset (episodes 0..{})", self.episodes.len()),
            )
        })
    }

    /// One episode's row group of its data file, with the file's path.
    fn episode_batch(&self, episode_index: u64) -> Result<(RecordBatch, PathBuf)> {
        let ep = self.episode(episode_index)?;
        let row_group =
            self.episodes[..episode_index as usize].iter().rev().take_while(|e| e.data_file == ep.data_file).count();
        let path = self.root.join(paths::data_file(ep.data_file));
        let batch = self.footers.read_row_group(&path, row_group, ep.length)?;
        let episodes: &Int64Array = column(&batch, "episode_index", &path)?;
        if episodes.values().iter().any(|&e| e != episode_index as i64) || batch.num_rows() as u64 != ep.length {
            return Err(SchemaError::invalid(
                &path,
                "episode_index",
                format!("row group {row_group} does not hold the {} frames of episode {episode_index}", ep.length),
            ));
        }
        Ok((batch, path))
    }

    /// Read one episode's frames: only its row group of its data file.
    pub fn read_frames(&self, episode_index: u64) -> Result<FrameRows> {
        let (batch, path) = self.episode_batch(episode_index)?;
        frames_from_batch(&batch, &path)
    }

    /// Whether the dataset has the lossless depth images (`features::DEPTH_MM`).
    pub fn has_depth_png16(&self) -> bool {
        declares_depth_png16(&self.info.features)
    }

    /// One episode's lossless depth images as stored: a 16-bit greyscale PNG per
    /// frame. An error if the dataset has none.
    pub fn read_depth_png16_bytes(&self, episode_index: u64) -> Result<Vec<Vec<u8>>> {
        if !self.has_depth_png16() {
            return Err(SchemaError::input(
                format!("{}: {DEPTH_MM}", self.root.display()),
                "this dataset has no lossless depth images (generate it with --depth-png16)",
            ));
        }
        let (batch, path) = self.episode_batch(episode_index)?;
        images_from_batch(&batch, DEPTH_MM, &path)
    }

    /// One episode's lossless depth, decoded: per frame, `width · height` values in
    /// millimetres, row-major; 0 = no depth (see [`crate::depth_image`]).
    pub fn read_depth_png16(&self, episode_index: u64) -> Result<Vec<Vec<u16>>> {
        let pngs = self.read_depth_png16_bytes(episode_index)?;
        let ep = self.episode(episode_index)?;
        let path = self.root.join(paths::data_file(ep.data_file));
        let k = &self.meta.camera.intrinsics;
        pngs.iter()
            .enumerate()
            .map(|(i, png)| {
                decode_png16(png, k.width, k.height).map_err(|e| {
                    SchemaError::invalid(&path, DEPTH_MM, format!("episode {episode_index}, frame {i}: {e}"))
                })
            })
            .collect()
    }

    /// Decode one episode's video (`features::RGB` or `features::DEPTH`).
    pub fn read_video(&self, episode_index: u64, video_key: &str) -> Result<DecodedVideo> {
        let ep = self.episode(episode_index)?;
        let path = self.root.join(paths::video_file(video_key, ep.video_file));
        let bytes = bounded::read_regular(&path, bounded::MAX_VIDEO_BYTES)?;
        video::decode(&bytes, &self.video_limits(ep)).map_err(|reason| SchemaError::Gif { path, reason })
    }

    /// What an episode's GIFs may hold: the camera's size, the episode's frames.
    pub fn video_limits(&self, episode: &EpisodeRow) -> video::DecodeLimits {
        let k = &self.meta.camera.intrinsics;
        video::DecodeLimits { width: k.width, height: k.height, max_frames: episode.length }
    }

    /// A hash of the dataset's content: the SHA-256 of its `SHA256SUMS` file.
    pub fn content_hash(&self) -> Result<String> {
        checksums::sha256_file(&self.root.join(paths::CHECKSUMS))
    }
}
