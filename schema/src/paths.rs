//! File layout of a dataset: path templates (as in `meta/info.json`) and where each
//! episode's data and videos live.

use std::path::{Path, PathBuf};

/// LeRobot's dataset info (`info.json`: version, fps, features, totals, splits, path templates).
pub const INFO: &str = "meta/info.json";
/// Per-feature statistics (min, max, mean, std, count and quantiles).
pub const STATS: &str = "meta/stats.json";
/// The tasks table: one row per wall design.
pub const TASKS: &str = "meta/tasks.parquet";
/// The episodes table: one row per episode (LeRobot's columns, then bricklay's); always one file.
pub const EPISODES: &str = "meta/episodes/chunk-000/file-000.parquet";
/// Bricklay's own metadata ([`crate::meta::BricklayMeta`]).
pub const BRICKLAY: &str = "meta/bricklay.json";
/// SHA-256 checksums of every other file, `sha256sum -c` compatible.
pub const CHECKSUMS: &str = "SHA256SUMS";
/// The dataset card (Hugging Face front matter, features, how to load).
pub const CARD: &str = "README.md";
/// The writer's journal of an unfinished dataset (removed when it is finished).
pub const JOURNAL: &str = ".journal.jsonl";
/// Per-episode copies of the open data file's frames, for resuming.
pub const STAGING: &str = ".staging";

/// The staged frames of one episode.
pub fn staging_file(episode_index: u64) -> String {
    format!("{STAGING}/episode-{episode_index:06}.parquet")
}

/// LeRobot's `data_path` template.
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// LeRobot's `video_path` template, with our GIF videos.
pub const VIDEO_PATH_TEMPLATE: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.gif";

/// Default number of files per chunk folder (LeRobot's default).
pub const DEFAULT_CHUNKS_SIZE: u64 = 1000;

/// A (chunk, file) pair: file number `n` lives in chunk `n / chunks_size`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
pub struct FileId {
    /// Chunk folder number (`chunk-CCC`).
    pub chunk: u64,
    /// File number within the chunk (`file-FFF`), `0..chunks_size`.
    pub file: u64,
}

impl FileId {
    /// The id of the `n`-th file (from 0) when each chunk holds `chunks_size` files
    /// (which must not be 0).
    pub fn from_sequence(n: u64, chunks_size: u64) -> Self {
        Self { chunk: n / chunks_size, file: n % chunks_size }
    }
}

/// Relative path of a frame parquet file.
pub fn data_file(id: FileId) -> String {
    format!("data/chunk-{:03}/file-{:03}.parquet", id.chunk, id.file)
}

/// Relative path of a video file.
pub fn video_file(video_key: &str, id: FileId) -> String {
    format!("videos/{video_key}/chunk-{:03}/file-{:03}.gif", id.chunk, id.file)
}

/// The name a file is written under before it is complete.
pub fn temporary(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".partial");
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_ids_roll_into_chunks() {
        assert_eq!(FileId::from_sequence(0, 1000), FileId { chunk: 0, file: 0 });
        assert_eq!(FileId::from_sequence(1234, 1000), FileId { chunk: 1, file: 234 });
        assert_eq!(data_file(FileId { chunk: 1, file: 2 }), "data/chunk-001/file-002.parquet");
        assert_eq!(
            video_file("observation.images.rgb", FileId { chunk: 0, file: 7 }),
            "videos/observation.images.rgb/chunk-000/file-007.gif"
        );
    }
}
