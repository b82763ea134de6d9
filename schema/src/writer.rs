//! The streaming dataset writer: add one episode at a time, then `finish()`.
//!
//! Frames go to `data/chunk-CCC/file-FFF.parquet`, one row group per episode, a new
//! file once the current one passes the size limit. Each episode's RGB and depth
//! GIFs are their own files; with [`DatasetSpec::depth_png16`] each frame also
//! carries its depth as a 16-bit PNG in the data files. `finish()` writes the meta files, the dataset card and
//! `SHA256SUMS`. Every file is written under a `.partial` name and renamed when
//! complete; memory holds only the open data file's writer, running statistics and
//! one small row per episode.
//!
//! # Resuming
//!
//! While a dataset is being written, the writer keeps a journal (`.journal.jsonl`,
//! one JSON line per finished episode, closed data file or caller note) and a copy
//! of each episode of the still-open data file under `.staging/`. After a kill at
//! any moment, [`DatasetWriter::resume`] replays the journal — re-reading frames
//! from closed data files or the staged copies, and rebuilding the open data file
//! from them — and the writer continues exactly where the journal ends, so the
//! finished dataset is byte-identical to one written without interruption. Both
//! are removed by `finish()`.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use parquet::arrow::ArrowWriter;

use crate::card;
use crate::checksums;
use crate::depth_image::{DepthHistogram, DepthImages};
use crate::design::Split;
use crate::error::{Result, SchemaError};
use crate::features::{self, Feature, VideoShape};
use crate::frames::{
    frames_batch, frames_from_batch, images_from_batch, numeric_rows, EpisodeFrames, FrameIndexing, FrameRows,
};
use crate::meta::{BricklayMeta, Info, CODEBASE_VERSION, SCHEMA_VERSION};
use crate::parquet_io::{read_all_limited, write_batch, writer_properties, Footers};
use crate::paths::{self, temporary, FileId};
use crate::stats::{FeatureStats, ImageHistogram, StatsAggregator};
use crate::tables::{episodes_batch, tasks_batch, EpisodeOutcome, EpisodeRow, TaskRow};
use crate::video::{frame_delay_cs, EncodedVideo};

/// Everything about a dataset that is known before its first episode.
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    /// Name used in the dataset card, e.g. `"bricklay-paper"`.
    pub name: String,
    /// SPDX-style licence identifier for the card, e.g. `"apache-2.0"`.
    pub license: String,
    /// LeRobot's `robot_type`.
    pub robot_type: String,
    /// Frames per second; must divide 100 (GIF delays are whole centiseconds).
    pub fps: u32,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// A data file is closed once it reaches this many bytes (LeRobot's default
    /// is 100 MB).
    pub data_file_bytes: u64,
    /// Everything for `meta/bricklay.json`; its `schema_version` is replaced by
    /// [`crate::meta::SCHEMA_VERSION`] when written.
    pub meta: BricklayMeta,
    /// All tasks, in dataset order: `task_index` equals the position, and splits
    /// come in the order train, val, test.
    pub tasks: Vec<TaskRow>,
    /// Whether every frame also carries lossless depth, `features::DEPTH_MM`
    /// (16-bit PNG in millimetres, see [`crate::depth_image`]).
    pub depth_png16: bool,
}

impl DatasetSpec {
    fn check(&self) -> Result<()> {
        frame_delay_cs(self.fps)?;
        if self.chunks_size == 0 {
            return Err(SchemaError::input("chunks_size", "must be at least 1"));
        }
        if self.data_file_bytes == 0 {
            return Err(SchemaError::input("data_file_bytes", "must be at least 1"));
        }
        if self.tasks.is_empty() {
            return Err(SchemaError::input("tasks", "a dataset needs at least one task"));
        }
        for (i, t) in self.tasks.iter().enumerate() {
            if t.task_index != i as u64 {
                return Err(SchemaError::input(
                    "tasks",
                    format!("task at position {i} has task_index {}", t.task_index),
                ));
            }
        }
        if self.tasks.windows(2).any(|w| w[0].split > w[1].split) {
            return Err(SchemaError::input("tasks", "tasks must be ordered train, val, test"));
        }
        if !crate::meta::is_semver(&self.meta.dataset_version) {
            return Err(SchemaError::input(
                "dataset_version",
                format!("`{}` is not a semantic version MAJOR.MINOR.PATCH", self.meta.dataset_version),
            ));
        }
        let k = &self.meta.camera.intrinsics;
        if k.width == 0 || k.height == 0 || k.width > 4096 || k.height > 4096 {
            return Err(SchemaError::input("camera size", format!("{}x{} is outside 1..=4096", k.width, k.height)));
        }
        Ok(())
    }

    /// Size and rate of the videos.
    pub fn video_shape(&self) -> VideoShape {
        let k = &self.meta.camera.intrinsics;
        VideoShape { width: k.width, height: k.height, fps: self.fps }
    }
}

/// One episode to add.
#[derive(Debug, Clone)]
pub struct EpisodeInput {
    /// The episode's task; episodes must come in non-decreasing task order.
    pub task_index: u64,
    /// Which brick of the wall the episode places, 0…14 (the trial number k).
    pub brick_index: u32,
    /// Course (row) of that brick, from 0 at the bottom.
    pub course: u32,
    /// Column of that brick, from 0 at the wall start.
    pub column: u32,
    /// What planning and settling produced.
    pub outcome: EpisodeOutcome,
    /// The per-frame values (at least one frame).
    pub frames: EpisodeFrames,
    /// The RGB GIF, with as many frames as [`EpisodeInput::frames`].
    pub rgb: EncodedVideo,
    /// The 8-bit depth GIF, with as many frames as [`EpisodeInput::frames`].
    pub depth: EncodedVideo,
    /// The lossless depth images: present exactly when the spec asks for them.
    pub depth_mm: Option<DepthImages>,
}

/// What `finish()` wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    /// Episodes written.
    pub episodes: u64,
    /// Frames written over all episodes.
    pub frames: u64,
    /// Files in the dataset, `SHA256SUMS` included.
    pub files: u64,
    /// Total size of those files (bytes).
    pub bytes: u64,
}

struct OpenDataFile {
    id: FileId,
    path: PathBuf,
    writer: ArrowWriter<File>,
}

/// Writes a dataset episode by episode.
pub struct DatasetWriter {
    root: PathBuf,
    spec: DatasetSpec,
    features: Vec<Feature>,
    data: Option<OpenDataFile>,
    data_files_written: u64,
    episodes: Vec<EpisodeRow>,
    next_index: u64,
    numeric: Vec<(&'static str, StatsAggregator)>,
    rgb_histogram: ImageHistogram,
    depth_histogram: ImageHistogram,
    depth_mm_histogram: Option<DepthHistogram>,
    hashes: Vec<(String, String)>,
    bytes: u64,
    journal: File,
    /// Episodes staged for the open data file.
    staged: Vec<u64>,
}

/// The largest journal [`DatasetWriter::resume`] reads (a line per episode,
/// about 3 kB each: the paper preset's is 18 MB).
const MAX_JOURNAL_BYTES: u64 = 8 << 30;

/// One line of the journal.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
enum JournalEntry {
    Episode {
        row: EpisodeRow,
        rgb: Vec<(u8, u8, u64)>,
        depth: Vec<(u8, u8, u64)>,
        /// (path, sha256, bytes) of its two video files.
        videos: Vec<(String, String, u64)>,
        /// Whether this episode filled its data file.
        closes_data_file: bool,
    },
    DataFileClosed {
        id: FileId,
    },
    Note(serde_json::Value),
}

/// An episode of the journal, replayed on resume.
struct Replayed {
    row: EpisodeRow,
    rgb: Vec<(u8, u8, u64)>,
    depth: Vec<(u8, u8, u64)>,
    videos: Vec<(String, String, u64)>,
    closes_data_file: bool,
}

/// The journal's entries up to its first torn or unreadable line; the file is
/// cut there (the rest is dropped).
fn valid_journal(journal_path: &Path, text: &[u8]) -> Result<Vec<JournalEntry>> {
    let mut entries = Vec::new();
    let mut valid = 0usize;
    for line in text.split_inclusive(|&b| b == b'\n') {
        if !line.ends_with(b"\n") {
            break;
        }
        match serde_json::from_slice::<JournalEntry>(line) {
            Ok(e) => entries.push(e),
            Err(_) => break,
        }
        valid += line.len();
    }
    let f = std::fs::OpenOptions::new().write(true).open(journal_path).map_err(|e| SchemaError::io(journal_path, e))?;
    f.set_len(valid as u64).map_err(|e| SchemaError::io(journal_path, e))?;
    Ok(entries)
}

fn remove_partial_files(dir: &Path) -> Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(SchemaError::io(dir, e)),
    };
    for entry in entries {
        let path = entry.map_err(|e| SchemaError::io(dir, e))?.path();
        if path.is_dir() {
            remove_partial_files(&path)?;
        } else if path.extension().is_some_and(|e| e == "partial") {
            std::fs::remove_file(&path).map_err(|e| SchemaError::io(&path, e))?;
        }
    }
    Ok(())
}

impl DatasetWriter {
    /// Start a dataset in `root` (created if missing; it should be empty).
    pub fn create(root: impl Into<PathBuf>, spec: DatasetSpec) -> Result<Self> {
        Self::open(root.into(), spec, true)
    }

    fn open(root: PathBuf, spec: DatasetSpec, fresh: bool) -> Result<Self> {
        spec.check()?;
        std::fs::create_dir_all(&root).map_err(|e| SchemaError::io(&root, e))?;
        let journal_path = root.join(paths::JOURNAL);
        let journal = std::fs::OpenOptions::new()
            .create(true)
            .append(!fresh)
            .write(true)
            .truncate(fresh)
            .open(&journal_path)
            .map_err(|e| SchemaError::io(&journal_path, e))?;
        let features = features::frame_features(spec.video_shape(), spec.depth_png16);
        let numeric =
            features.iter().filter(|f| f.is_numeric()).map(|f| (f.name, StatsAggregator::new(f.width()))).collect();
        let depth_mm_histogram = spec.depth_png16.then(DepthHistogram::default);
        Ok(Self {
            root,
            spec,
            features,
            data: None,
            data_files_written: 0,
            episodes: Vec::new(),
            next_index: 0,
            numeric,
            rgb_histogram: ImageHistogram::default(),
            depth_histogram: ImageHistogram::default(),
            depth_mm_histogram,
            hashes: Vec::new(),
            bytes: 0,
            journal,
            staged: Vec::new(),
        })
    }

    /// Continue an interrupted dataset in `root` from its journal. Returns the
    /// writer, positioned after the last journalled episode, and the caller's
    /// notes in order. Without a journal this is [`DatasetWriter::create`].
    pub fn resume(root: impl Into<PathBuf>, spec: DatasetSpec) -> Result<(Self, Vec<serde_json::Value>)> {
        let root = root.into();
        let journal_path = root.join(paths::JOURNAL);
        let text = match crate::bounded::read_regular(&journal_path, MAX_JOURNAL_BYTES) {
            Ok(t) => t,
            Err(SchemaError::Io { error, .. }) if error.kind() == std::io::ErrorKind::NotFound => {
                return Ok((Self::create(root, spec)?, vec![]))
            }
            Err(e) => return Err(e),
        };
        let entries = valid_journal(&journal_path, &text)?;
        remove_partial_files(&root)?;

        let mut w = Self::open(root, spec, false)?;
        let closed: std::collections::HashSet<FileId> = entries
            .iter()
            .filter_map(|e| if let JournalEntry::DataFileClosed { id } = e { Some(*id) } else { None })
            .collect();
        let mut row_groups: HashMap<FileId, usize> = HashMap::new();
        let footers = Footers::default();
        let mut notes = Vec::new();
        for entry in entries {
            match entry {
                JournalEntry::Note(v) => notes.push(v),
                JournalEntry::DataFileClosed { id } => {
                    w.data = None;
                    w.staged.clear();
                    w.record_file(paths::data_file(id))?;
                    w.data_files_written += 1;
                }
                JournalEntry::Episode { row, rgb, depth, videos, closes_data_file } => {
                    let replayed = Replayed { row, rgb, depth, videos, closes_data_file };
                    w.replay_episode(replayed, &closed, &mut row_groups, &footers)?;
                }
            }
        }
        w.remove_closed_staging()?;
        Ok((w, notes))
    }

    /// Take up an episode the journal recorded again (resume): its videos'
    /// sizes checked and listed, its frames read back from its closed data
    /// file or rewritten from its staging file, its statistics counted.
    fn replay_episode(
        &mut self,
        ep: Replayed,
        closed: &std::collections::HashSet<FileId>,
        row_groups: &mut HashMap<FileId, usize>,
        footers: &Footers,
    ) -> Result<()> {
        let Replayed { row, rgb, depth, videos, closes_data_file } = ep;
        let what = || format!("{}: episode {}", paths::JOURNAL, row.episode_index);
        if row.episode_index != self.episodes.len() as u64 {
            return Err(SchemaError::input(what(), "journal episodes are out of order"));
        }
        for (rel, hash, bytes) in videos {
            let path = self.root.join(&rel);
            let len = std::fs::metadata(&path).map_err(|e| SchemaError::io(&path, e))?.len();
            if len != bytes {
                return Err(SchemaError::invalid(&path, "size", format!("{len} bytes, the journal says {bytes}")));
            }
            self.hashes.push((rel, hash));
            self.bytes += bytes;
        }
        let batch = if closed.contains(&row.data_file) {
            let rg = row_groups.entry(row.data_file).or_insert(0);
            let b = footers.read_row_group(&self.root.join(paths::data_file(row.data_file)), *rg, row.length)?;
            *rg += 1;
            self.check_columns(&b, &what())?;
            b
        } else {
            let b = read_all_limited(&self.root.join(paths::staging_file(row.episode_index)), row.length)?;
            self.check_columns(&b, &what())?;
            let open = self.data_file()?;
            open.writer.write(&b).map_err(|e| SchemaError::parquet(&open.path, e))?;
            open.writer.flush().map_err(|e| SchemaError::parquet(&open.path, e))?;
            self.staged.push(row.episode_index);
            b
        };
        let data_path = self.root.join(paths::data_file(row.data_file));
        let rows = frames_from_batch(&batch, &data_path)?;
        let bad = || SchemaError::input(what(), "bad image histogram");
        let rgb = ImageHistogram::from_sparse(&rgb).ok_or_else(bad)?;
        let depth = ImageHistogram::from_sparse(&depth).ok_or_else(bad)?;
        // The depth images' statistics are recounted from the stored PNGs.
        let depth_mm = match self.spec.depth_png16 {
            false => None,
            true => {
                let pngs = images_from_batch(&batch, features::DEPTH_MM, &data_path)?;
                let k = &self.spec.meta.camera.intrinsics;
                let images = DepthImages::from_pngs(k.width, k.height, pngs)
                    .map_err(|e| SchemaError::invalid(&data_path, features::DEPTH_MM, e))?;
                Some(images.histogram)
            }
        };
        self.account(&rows, &rgb, &depth, depth_mm.as_ref());
        self.next_index += row.length;
        let data_file = row.data_file;
        self.episodes.push(row);
        if closes_data_file && !closed.contains(&data_file) {
            self.close_data_file()?;
        }
        Ok(())
    }

    /// Refuse to continue a dataset whose frames have other columns than this spec
    /// gives (e.g. started with another `depth_png16`).
    fn check_columns(&self, batch: &arrow::array::RecordBatch, what: &str) -> Result<()> {
        let want = features::frame_schema(&self.features);
        let names = |s: &arrow::datatypes::Schema| -> Vec<String> {
            s.fields().iter().map(|f| format!("{}: {}", f.name(), f.data_type())).collect()
        };
        if names(&batch.schema()) != names(&want) {
            let has = batch.schema().column_with_name(features::DEPTH_MM).is_some();
            if has == self.spec.depth_png16 {
                return Err(SchemaError::input(what, "its frame columns differ from this version's frame schema"));
            }
            return Err(SchemaError::input(
                what,
                format!(
                    "its frames were written {} {}, the spec says {}; resume with the config the run was started with",
                    if has { "with" } else { "without" },
                    features::DEPTH_MM,
                    if has { "without" } else { "with" }
                ),
            ));
        }
        Ok(())
    }

    /// Record a note of the caller's in the journal; [`DatasetWriter::resume`]
    /// returns it.
    pub fn add_note(&mut self, note: serde_json::Value) -> Result<()> {
        self.append_journal(&JournalEntry::Note(note))
    }

    fn append_journal(&mut self, entry: &JournalEntry) -> Result<()> {
        let mut line = serde_json::to_vec(entry).expect("journal entries serialise");
        line.push(b'\n');
        let path = self.root.join(paths::JOURNAL);
        self.journal.write_all(&line).map_err(|e| SchemaError::io(&path, e))?;
        self.journal.flush().map_err(|e| SchemaError::io(&path, e))
    }

    fn remove_closed_staging(&mut self) -> Result<()> {
        let dir = self.root.join(paths::STAGING);
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(SchemaError::io(&dir, e)),
        };
        for entry in entries {
            let path = entry.map_err(|e| SchemaError::io(&dir, e))?.path();
            let keep = path
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.strip_prefix("episode-"))
                .and_then(|n| n.parse::<u64>().ok())
                .is_some_and(|n| self.staged.contains(&n));
            if !keep {
                std::fs::remove_file(&path).map_err(|e| SchemaError::io(&path, e))?;
            }
        }
        Ok(())
    }

    /// Add an episode's frames to the running statistics.
    fn account(
        &mut self,
        rows: &FrameRows,
        rgb: &ImageHistogram,
        depth: &ImageHistogram,
        depth_mm: Option<&DepthHistogram>,
    ) {
        for ((name, values), (agg_name, agg)) in numeric_rows(rows).iter().zip(&mut self.numeric) {
            debug_assert_eq!(name, agg_name);
            let refs: Vec<&[f64]> = values.iter().map(|r| r.as_slice()).collect();
            agg.add(&FeatureStats::of_rows(&refs));
        }
        self.rgb_histogram.merge(rgb);
        self.depth_histogram.merge(depth);
        if let (Some(total), Some(h)) = (&mut self.depth_mm_histogram, depth_mm) {
            total.merge(h);
        }
    }

    /// The frame features of this dataset.
    pub fn features(&self) -> &[Feature] {
        &self.features
    }

    /// Episodes added so far.
    pub fn episodes_written(&self) -> u64 {
        self.episodes.len() as u64
    }

    /// The rows of the episodes added so far.
    pub fn episodes(&self) -> &[EpisodeRow] {
        &self.episodes
    }

    /// The metadata that `finish()` will write, for what is known only at the end
    /// (the feasibility report).
    pub fn meta_mut(&mut self) -> &mut BricklayMeta {
        &mut self.spec.meta
    }

    fn write_file(&mut self, rel: &str, bytes: &[u8]) -> Result<()> {
        let path = self.root.join(rel);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| SchemaError::io(dir, e))?;
        }
        crate::files::write_atomic(&path, bytes)?;
        self.hashes.push((rel.to_string(), checksums::sha256_bytes(bytes)));
        self.bytes += bytes.len() as u64;
        Ok(())
    }

    fn record_file(&mut self, rel: String) -> Result<()> {
        let path = self.root.join(&rel);
        let len = std::fs::metadata(&path).map_err(|e| SchemaError::io(&path, e))?.len();
        self.hashes.push((rel, checksums::sha256_file(&path)?));
        self.bytes += len;
        Ok(())
    }

    fn close_data_file(&mut self) -> Result<()> {
        if let Some(open) = self.data.take() {
            let OpenDataFile { id, path, writer } = open;
            writer.close().map_err(|e| SchemaError::parquet(&path, e))?;
            std::fs::rename(temporary(&path), &path).map_err(|e| SchemaError::io(&path, e))?;
            self.record_file(paths::data_file(id))?;
            self.data_files_written += 1;
            self.append_journal(&JournalEntry::DataFileClosed { id })?;
            self.staged.clear();
            self.remove_closed_staging()?;
        }
        Ok(())
    }

    fn data_file(&mut self) -> Result<&mut OpenDataFile> {
        if self.data.is_none() {
            let id = FileId::from_sequence(self.data_files_written, self.spec.chunks_size);
            let path = self.root.join(paths::data_file(id));
            let dir = path.parent().expect("data files live in a chunk folder");
            std::fs::create_dir_all(dir).map_err(|e| SchemaError::io(dir, e))?;
            let tmp = temporary(&path);
            let file = File::create(&tmp).map_err(|e| SchemaError::io(&tmp, e))?;
            let writer = ArrowWriter::try_new(file, features::frame_schema(&self.features), Some(writer_properties()))
                .map_err(|e| SchemaError::parquet(&path, e))?;
            self.data = Some(OpenDataFile { id, path, writer });
        }
        Ok(self.data.as_mut().expect("just opened"))
    }

    /// Add the next episode. Episodes must come in task order.
    pub fn add_episode(&mut self, ep: EpisodeInput) -> Result<u64> {
        let episode_index = self.episodes.len() as u64;
        let what = format!("episode {episode_index}");
        let task = self.check_episode(&ep, &what)?;
        let n = ep.frames.len() as u64;
        let ix = FrameIndexing {
            episode_index,
            first_index: self.next_index,
            task_index: ep.task_index,
            fps: self.spec.fps,
        };
        let batch = frames_batch(&ep.frames, ix, &self.features, ep.depth_mm.as_ref().map(|d| d.pngs.as_slice()));
        let video_id = FileId::from_sequence(episode_index, self.spec.chunks_size);
        let mut videos = Vec::with_capacity(2);
        for (key, video) in [(features::RGB, &ep.rgb), (features::DEPTH, &ep.depth)] {
            let rel = paths::video_file(key, video_id);
            self.write_file(&rel, &video.bytes)?;
            let hash = self.hashes.last().expect("just recorded").1.clone();
            videos.push((rel, hash, video.bytes.len() as u64));
        }
        write_batch(&self.root.join(paths::staging_file(episode_index)), &batch)?;
        let limit = self.spec.data_file_bytes;
        let open = self.data_file()?;
        let data_id = open.id;
        open.writer.write(&batch).map_err(|e| SchemaError::parquet(&open.path, e))?;
        open.writer.flush().map_err(|e| SchemaError::parquet(&open.path, e))?;
        let full = open.writer.bytes_written() as u64 >= limit;
        self.staged.push(episode_index);

        let rows = FrameRows {
            timestamp: (0..n).map(|i| crate::frames::timestamp(i, self.spec.fps)).collect(),
            frame_index: (0..n as i64).collect(),
            episode_index: vec![episode_index as i64; n as usize],
            index: (0..n as i64).map(|i| self.next_index as i64 + i).collect(),
            task_index: vec![ep.task_index as i64; n as usize],
            frames: ep.frames,
        };
        self.account(&rows, &ep.rgb.histogram, &ep.depth.histogram, ep.depth_mm.as_ref().map(|d| &d.histogram));
        let row = EpisodeRow {
            episode_index,
            task_index: ep.task_index,
            task: task.task,
            length: n,
            data_file: data_id,
            dataset_from_index: self.next_index,
            dataset_to_index: self.next_index + n,
            video_file: video_id,
            video_from_timestamp: 0.0,
            video_to_timestamp: n as f64 / self.spec.fps as f64,
            design_class: task.design_class,
            brick_index: ep.brick_index,
            course: ep.course,
            column: ep.column,
            outcome: ep.outcome,
        };
        self.append_journal(&JournalEntry::Episode {
            row: row.clone(),
            rgb: ep.rgb.histogram.to_sparse(),
            depth: ep.depth.histogram.to_sparse(),
            videos,
            closes_data_file: full,
        })?;
        self.episodes.push(row);
        if full {
            self.close_data_file()?;
        }
        self.next_index += n;
        Ok(episode_index)
    }

    /// The task of episode `ep` (`what` names it), which must follow the
    /// episodes written, hold as many video frames as rows, and carry the
    /// lossless depth images exactly when the spec declares them.
    fn check_episode(&self, ep: &EpisodeInput, what: &str) -> Result<TaskRow> {
        let task = self
            .spec
            .tasks
            .get(ep.task_index as usize)
            .ok_or_else(|| {
                SchemaError::input(what, format!("task_index {} is not a task of this dataset", ep.task_index))
            })?
            .clone();
        if let Some(last) = self.episodes.last() {
            if ep.task_index < last.task_index {
                return Err(SchemaError::input(
                    what,
                    format!("task {} comes after task {}", ep.task_index, last.task_index),
                ));
            }
        }
        ep.frames.check_lengths().map_err(|e| SchemaError::input(what, e))?;
        let n = ep.frames.len() as u64;
        for (key, video) in [(features::RGB, &ep.rgb), (features::DEPTH, &ep.depth)] {
            if video.frames as u64 != n {
                return Err(SchemaError::input(what, format!("{key} has {} frames, the episode {n}", video.frames)));
            }
        }
        let key = features::DEPTH_MM;
        match (&ep.depth_mm, self.spec.depth_png16) {
            (None, false) => {}
            (Some(_), false) => {
                return Err(SchemaError::input(what, format!("has {key}, which the dataset spec does not declare")))
            }
            (None, true) => return Err(SchemaError::input(what, format!("lacks {key}, which the dataset declares"))),
            (Some(d), true) => {
                let k = &self.spec.meta.camera.intrinsics;
                if d.frames() as u64 != n || (d.width, d.height) != (k.width, k.height) {
                    return Err(SchemaError::input(
                        what,
                        format!(
                            "{key} has {} frames of {}x{}, the episode {n} frames of {}x{}",
                            d.frames(),
                            d.width,
                            d.height,
                            k.width,
                            k.height
                        ),
                    ));
                }
            }
        }
        Ok(task)
    }

    fn splits(&self) -> std::collections::BTreeMap<String, String> {
        let mut splits = std::collections::BTreeMap::new();
        for split in Split::ALL {
            let in_split: Vec<u64> = self
                .episodes
                .iter()
                .filter(|e| self.spec.tasks[e.task_index as usize].split == split)
                .map(|e| e.episode_index)
                .collect();
            if let (Some(first), Some(last)) = (in_split.first(), in_split.last()) {
                splits.insert(split.as_str().to_string(), format!("{first}:{}", last + 1));
            }
        }
        splits
    }

    /// The statistics of every feature so far, as the `meta/stats.json` object.
    fn stats_json(&self) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        m.insert(features::RGB.into(), self.rgb_histogram.stats().to_json(true));
        m.insert(features::DEPTH.into(), self.depth_histogram.stats().to_json(true));
        if let Some(h) = &self.depth_mm_histogram {
            m.insert(features::DEPTH_MM.into(), h.stats().to_json(true));
        }
        for (name, agg) in &self.numeric {
            m.insert((*name).into(), agg.finish().to_json(false));
        }
        serde_json::Value::Object(m)
    }

    /// Write the meta files, the card and `SHA256SUMS`; the dataset is complete.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.close_data_file()?;
        let info = Info {
            codebase_version: CODEBASE_VERSION.to_string(),
            robot_type: self.spec.robot_type.clone(),
            total_episodes: self.episodes.len() as u64,
            total_frames: self.next_index,
            total_tasks: self.spec.tasks.len() as u64,
            chunks_size: self.spec.chunks_size,
            data_files_size_in_mb: self.spec.data_file_bytes.div_ceil(1_000_000),
            video_files_size_in_mb: self.spec.data_file_bytes.div_ceil(1_000_000),
            fps: self.spec.fps,
            splits: self.splits(),
            data_path: paths::DATA_PATH_TEMPLATE.to_string(),
            video_path: Some(paths::VIDEO_PATH_TEMPLATE.to_string()),
            features: features::info_features_json(&self.features, self.spec.video_shape()),
        };
        let mut meta = self.spec.meta.clone();
        meta.schema_version = SCHEMA_VERSION;

        for (rel, batch) in
            [(paths::TASKS, tasks_batch(&self.spec.tasks)), (paths::EPISODES, episodes_batch(&self.episodes))]
        {
            write_batch(&self.root.join(rel), &batch)?;
            self.record_file(rel.to_string())?;
        }
        let pretty = |v: &serde_json::Value| {
            let mut s = serde_json::to_string_pretty(v).expect("JSON values serialise");
            s.push('\n');
            s
        };
        let info_json = pretty(&serde_json::to_value(&info).expect("info serialises"));
        self.write_file(paths::INFO, info_json.as_bytes())?;
        let stats = pretty(&self.stats_json());
        self.write_file(paths::STATS, stats.as_bytes())?;
        let meta_json = pretty(&serde_json::to_value(&meta).expect("meta serialises"));
        self.write_file(paths::BRICKLAY, meta_json.as_bytes())?;
        let card = card::render(&self.spec.name, &self.spec.license, &info, &meta, &self.features, &self.spec.tasks);
        self.write_file(paths::CARD, card.as_bytes())?;
        let sums = checksums::render(&self.hashes);
        let path = self.root.join(paths::CHECKSUMS);
        crate::files::write_atomic(&path, &sums)?;
        let staging = self.root.join(paths::STAGING);
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| SchemaError::io(&staging, e))?;
        }
        let journal = self.root.join(paths::JOURNAL);
        std::fs::remove_file(&journal).map_err(|e| SchemaError::io(&journal, e))?;
        Ok(WriteSummary {
            episodes: info.total_episodes,
            frames: info.total_frames,
            files: self.hashes.len() as u64 + 1,
            bytes: self.bytes + sums.len() as u64,
        })
    }
}
