//! `validate`: check a dataset folder against the contract and report every problem
//! found (file and reason) rather than stopping at the first.
//!
//! Checks: layout (missing and stray files), `schema_version`, `info.json` fields,
//! features and totals, the pandas metadata of `tasks.parquet`, the episodes table,
//! every frame file's schema, the global `index` continuity, `timestamp ==
//! frame_index / fps` exactly, each GIF's frame count, size and frame delay, each
//! lossless depth image (where `info.json` declares them: a 16-bit greyscale PNG
//! of the camera's size), the statistics in `stats.json` (recomputed), and
//! `SHA256SUMS`.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::bounded;
use crate::checksums;
use crate::depth_image::{decode_png16, DepthHistogram};
use crate::error::SchemaError;
use crate::features::{self, VideoShape, VIDEO_KEYS};
use crate::frames::{frames_from_batch, images_from_batch, numeric_rows, timestamp, FrameRows};
use crate::meta::{BricklayMeta, Info, CODEBASE_VERSION};
use crate::paths;
use crate::reader::{check_schema_version, parse_json};
use crate::stats::{FeatureStats, ImageHistogram, StatsAggregator};
use crate::tables::{episodes_from_batch, tasks_from_batch, EpisodeRow, TaskRow};
use crate::video::{self, frame_delay_cs};

/// One problem: the file (relative to the dataset root) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Problem {
    /// The file concerned, relative to the dataset root (`.` for the folder itself).
    pub file: String,
    /// What is wrong, as the end of a sentence about the file (e.g. `is missing`).
    pub reason: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.file, self.reason)
    }
}

/// What a validation run saw.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Every problem found, sorted and without duplicates; empty for a valid dataset.
    pub problems: Vec<Problem>,
    /// Episodes in the episodes table (0 when the meta files could not be read).
    pub episodes: u64,
    /// Frames over those episodes (the sum of their `length`).
    pub frames: u64,
    /// Files hashed and compared with their `SHA256SUMS` line.
    pub files_checked: u64,
    /// Videos (GIFs) decoded and checked frame by frame.
    pub videos_decoded: u64,
}

impl Report {
    /// Whether no problem was found.
    pub fn is_valid(&self) -> bool {
        self.problems.is_empty()
    }
}

struct Checker<'a> {
    root: &'a Path,
    report: Report,
}

impl Checker<'_> {
    fn problem(&mut self, file: &str, reason: impl Into<String>) {
        self.report.problems.push(Problem { file: file.to_string(), reason: reason.into() });
    }

    /// Record an error as a problem of `file`, stripping the root from its message.
    fn error(&mut self, file: &str, err: SchemaError) {
        let root = format!("{}/", self.root.display());
        let msg = err.to_string().replace(&root, "");
        let prefix = format!("{file}: ");
        let msg = msg.strip_prefix(&prefix).map(str::to_string).unwrap_or(msg);
        self.problem(file, msg);
    }

    fn json(&mut self, rel: &str) -> Option<serde_json::Value> {
        let path = self.root.join(rel);
        match bounded::read_regular_text(&path, bounded::MAX_JSON_BYTES) {
            Err(e) => {
                self.error(rel, e);
                None
            }
            Ok(text) => match serde_json::from_str(&text) {
                Ok(v) => Some(v),
                Err(e) => {
                    self.problem(rel, format!("is not valid JSON: {e}"));
                    None
                }
            },
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

/// Compare one feature's recomputed statistics with its `stats.json` entry.
fn compare_stats(expected: &FeatureStats, got: &serde_json::Value, image: bool) -> Result<(), String> {
    let want = expected.to_json(image);
    fn flat(v: &serde_json::Value, out: &mut Vec<f64>) {
        match v {
            serde_json::Value::Array(a) => a.iter().for_each(|x| flat(x, out)),
            serde_json::Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
            _ => out.push(f64::NAN),
        }
    }
    let want = want.as_object().expect("stats are objects");
    for (key, w) in want {
        let Some(g) = got.get(key) else {
            return Err(format!("`{key}` is missing"));
        };
        let (mut a, mut b) = (vec![], vec![]);
        flat(w, &mut a);
        flat(g, &mut b);
        if a.len() != b.len() || a.iter().zip(&b).any(|(x, y)| !close(*x, *y)) {
            return Err(format!("`{key}` is {g}, the data give {w}"));
        }
    }
    Ok(())
}

/// Validate the dataset in `root`.
pub fn validate(root: &Path) -> Report {
    let mut c = Checker { root, report: Report::default() };
    match std::fs::metadata(root) {
        Err(_) if std::fs::symlink_metadata(root).is_ok() => {
            c.problem(".", "is a symbolic link to nothing (a dataset folder is needed)");
            return c.report;
        }
        Err(_) => {
            c.problem(".", "does not exist (a dataset folder is needed)");
            return c.report;
        }
        Ok(m) if !m.is_dir() => {
            c.problem(".", "is not a folder (a dataset folder is needed)");
            return c.report;
        }
        Ok(_) => {}
    }

    let (meta, info) = read_meta(&mut c);
    let tasks = read_tasks(&mut c);
    let episodes = read_table(&mut c, paths::EPISODES, bounded::MAX_EPISODES, episodes_from_batch);

    let (Some(meta), Some(info), Some(tasks), Some(episodes)) = (meta, info, tasks, episodes) else {
        check_sums(&mut c, &BTreeSet::new(), false);
        return c.report;
    };
    c.report.episodes = episodes.len() as u64;
    c.report.frames = episodes.iter().map(|e| e.length).sum();

    let k = &meta.camera.intrinsics;
    let shape = VideoShape { width: k.width, height: k.height, fps: info.fps };
    let depth_png16 = features::declares_depth_png16(&info.features);
    check_info(&mut c, &info, &tasks, &episodes, shape, depth_png16);
    check_episodes(&mut c, &tasks, &episodes, info.fps);
    check_tasks_have_episodes(&mut c, &meta, &tasks, &episodes);
    check_relabelled(&mut c, &meta, &episodes);

    let data_files: BTreeSet<paths::FileId> = episodes.iter().map(|e| e.data_file).collect();
    let expected = expected_files(&episodes, &data_files);

    let (stats, depth_mm) = check_frames(&mut c, &episodes, &data_files, shape, depth_png16);
    let histograms = check_videos(&mut c, &episodes, shape);
    check_stats(&mut c, stats, histograms, depth_mm);
    check_sums(&mut c, &expected, true);
    c.report.problems.sort();
    c.report.problems.dedup();
    c.report
}

/// `meta/bricklay.json` (its schema version checked) and `meta/info.json`,
/// each `None` (with a problem) where it cannot be read.
fn read_meta(c: &mut Checker) -> (Option<BricklayMeta>, Option<Info>) {
    let root = c.root;
    let meta: Option<BricklayMeta> = c.json(paths::BRICKLAY).and_then(|v| {
        let path = root.join(paths::BRICKLAY);
        match check_schema_version(&path, &v).and_then(|_| parse_json(&path, v)) {
            Ok(m) => Some(m),
            Err(e) => {
                c.error(paths::BRICKLAY, e);
                None
            }
        }
    });
    let info: Option<Info> = c.json(paths::INFO).and_then(|v| match parse_json::<Info>(&root.join(paths::INFO), v) {
        Ok(i) => Some(i),
        Err(e) => {
            c.error(paths::INFO, e);
            None
        }
    });
    (meta, info)
}

/// The files a dataset of `episodes` holds: the meta files, the card, its data files and videos.
fn expected_files(episodes: &[EpisodeRow], data_files: &BTreeSet<paths::FileId>) -> BTreeSet<String> {
    let mut expected: BTreeSet<String> =
        [paths::INFO, paths::STATS, paths::TASKS, paths::EPISODES, paths::BRICKLAY, paths::CARD]
            .iter()
            .map(|s| s.to_string())
            .collect();
    expected.extend(data_files.iter().map(|&id| paths::data_file(id)));
    for e in episodes {
        for key in VIDEO_KEYS {
            expected.insert(paths::video_file(key, e.video_file));
        }
    }
    expected
}

/// `meta/stats.json` against the statistics recomputed from the frames and videos.
fn check_stats(
    c: &mut Checker,
    stats: Option<NumericStats>,
    histograms: Option<[ImageHistogram; 2]>,
    depth_mm: Option<DepthHistogram>,
) {
    let Some(stats_json) = c.json(paths::STATS) else { return };
    let compare = |c: &mut Checker, name: &str, s: &FeatureStats, image: bool| match stats_json.get(name) {
        None => c.problem(paths::STATS, format!("feature `{name}` has no statistics")),
        Some(g) => {
            if let Err(e) = compare_stats(s, g, image) {
                c.problem(paths::STATS, format!("`{name}`: {e}"));
            }
        }
    };
    if let Some(stats) = stats {
        for (name, agg) in &stats {
            compare(c, name, &agg.finish(), false);
        }
    }
    if let Some([rgb, depth]) = histograms {
        compare(c, features::RGB, &rgb.stats(), true);
        compare(c, features::DEPTH, &depth.stats(), true);
    }
    if let Some(h) = depth_mm {
        compare(c, features::DEPTH_MM, &h.stats(), true);
    }
}

fn read_table<T>(
    c: &mut Checker,
    rel: &str,
    max_rows: u64,
    parse: fn(&arrow::array::RecordBatch, &Path) -> crate::error::Result<Vec<T>>,
) -> Option<Vec<T>> {
    let path = c.root.join(rel);
    match crate::parquet_io::read_all_limited(&path, max_rows).and_then(|b| parse(&b, &path)) {
        Ok(rows) => Some(rows),
        Err(e) => {
            c.error(rel, e);
            None
        }
    }
}

fn read_tasks(c: &mut Checker) -> Option<Vec<TaskRow>> {
    let rel = paths::TASKS;
    let path = c.root.join(rel);
    if let Ok(file) = bounded::open_regular(&path) {
        if let Ok(builder) = ParquetRecordBatchReaderBuilder::try_new(file) {
            let pandas = builder.schema().metadata().get("pandas").cloned();
            let index_ok = pandas
                .as_deref()
                .and_then(|p| serde_json::from_str::<serde_json::Value>(p).ok())
                .map(|v| v["index_columns"] == serde_json::json!(["task"]))
                .unwrap_or(false);
            if !index_ok {
                c.problem(
                    rel,
                    "lacks the pandas metadata that makes `task` the index (LeRobot would read task strings as 0)",
                );
            }
        }
    }
    let tasks = read_table(c, rel, bounded::MAX_TASKS, tasks_from_batch)?;
    for (i, t) in tasks.iter().enumerate() {
        if t.task_index != i as u64 {
            c.problem(rel, format!("row {i} has task_index {}, expected {i}", t.task_index));
            break;
        }
    }
    Some(tasks)
}

/// Every task must have episodes: a task without any teaches nothing and
/// means trials were lost (a shard holds the episodes of its own tasks only).
fn check_tasks_have_episodes(c: &mut Checker, meta: &BricklayMeta, tasks: &[TaskRow], episodes: &[EpisodeRow]) {
    let f = paths::EPISODES;
    if episodes.is_empty() {
        c.problem(f, "holds no episodes; a dataset needs at least one");
        return;
    }
    let range = match meta.shard {
        Some(s) => s.task_range(tasks.len() as u64),
        None => 0..tasks.len() as u64,
    };
    let with: BTreeSet<u64> = episodes.iter().map(|e| e.task_index).collect();
    let without: Vec<u64> = range.clone().filter(|t| !with.contains(t)).collect();
    if !without.is_empty() {
        let shown: Vec<String> = without.iter().take(10).map(|t| t.to_string()).collect();
        c.problem(
            f,
            format!(
                "{} of {} tasks have no episodes (task {}{}){}; every task needs at least one",
                without.len(),
                range.end - range.start,
                shown.join(", "),
                if without.len() > 10 { ", ..." } else { "" },
                if meta.shard.is_some() { " in this shard" } else { "" },
            ),
        );
    }
    if let Some(e) = episodes.iter().find(|e| !range.contains(&e.task_index)) {
        let shard = meta.shard.map(|s| format!("shard {s}'s")).unwrap_or_else(|| "the".into());
        c.problem(
            f,
            format!("episode {} belongs to task {}, outside {shard} tasks {range:?}", e.episode_index, e.task_index),
        );
    }
}

/// A relabelled dataset's rounds: numbered 1, 2, … in order, each episode
/// added by at most one round and in the dataset, names and hashes plain.
fn check_relabelled(c: &mut Checker, meta: &BricklayMeta, episodes: &[EpisodeRow]) {
    let f = paths::BRICKLAY;
    let mut seen = BTreeSet::new();
    for (i, r) in meta.relabelled.iter().enumerate() {
        if r.round != i as u64 + 1 {
            c.problem(f, format!("relabelled[{i}]: round is {}, expected {}", r.round, i + 1));
        }
        let word = |v: &str| {
            !v.is_empty() && v.len() <= 64 && v.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
        };
        for (field, v) in [
            ("parent_dataset_version", &r.parent_dataset_version),
            ("parent_content_hash", &r.parent_content_hash),
            ("checkpoint_sha256", &r.checkpoint_sha256),
            ("states_sha256", &r.states_sha256),
            ("policy", &r.policy),
            ("split", &r.split),
            ("setting", &r.setting),
        ] {
            if !word(v) {
                c.problem(
                    f,
                    format!("relabelled[{i}].{field} is {:?}: not a plain name or hash", v.escape_debug().to_string()),
                );
            }
        }
        if !matches!(r.split.as_str(), "train" | "val") {
            c.problem(f, format!("relabelled[{i}].split is not train or val (test walls stay unseen)"));
        }
        for &e in &r.episodes {
            if e >= episodes.len() as u64 || !seen.insert(e) {
                c.problem(f, format!("relabelled[{i}]: episode {e} is not in the dataset or was added twice"));
                break;
            }
        }
    }
}

fn check_info(
    c: &mut Checker,
    info: &Info,
    tasks: &[TaskRow],
    episodes: &[EpisodeRow],
    shape: VideoShape,
    depth_png16: bool,
) {
    let f = paths::INFO;
    if info.codebase_version != CODEBASE_VERSION {
        c.problem(f, format!("codebase_version is {:?}, expected {CODEBASE_VERSION:?}", info.codebase_version));
    }
    if let Err(e) = frame_delay_cs(info.fps) {
        c.error(f, e);
    }
    let expected = features::info_features_json(&features::frame_features(shape, depth_png16), shape);
    if info.features != expected {
        c.problem(f, "features differ from the bricklay feature list for this image size and fps");
    }
    let frames: u64 = episodes.iter().map(|e| e.length).sum();
    for (field, got, want) in [
        ("total_episodes", info.total_episodes, episodes.len() as u64),
        ("total_frames", info.total_frames, frames),
        ("total_tasks", info.total_tasks, tasks.len() as u64),
    ] {
        if got != want {
            c.problem(f, format!("{field} is {got}, the tables hold {want}"));
        }
    }
    if info.data_path != paths::DATA_PATH_TEMPLATE || info.video_path.as_deref() != Some(paths::VIDEO_PATH_TEMPLATE) {
        c.problem(f, "data_path or video_path is not the bricklay template");
    }
    for (split, range) in &info.splits {
        let Some(r) = info.split_range(split) else {
            c.problem(f, format!("split `{split}` is {range:?}, expected \"start:end\""));
            continue;
        };
        let bad = episodes
            .iter()
            .filter(|e| r.contains(&e.episode_index))
            .find(|e| tasks.get(e.task_index as usize).map(|t| t.split.as_str() != split.as_str()).unwrap_or(true));
        if let Some(e) = bad {
            c.problem(f, format!("split `{split}` ({range}) holds episode {} of another split", e.episode_index));
        }
    }
}

fn check_episodes(c: &mut Checker, tasks: &[TaskRow], episodes: &[EpisodeRow], fps: u32) {
    let f = paths::EPISODES;
    let mut next_index = 0;
    for (i, e) in episodes.iter().enumerate() {
        if e.episode_index != i as u64 {
            c.problem(f, format!("row {i} has episode_index {}", e.episode_index));
            return;
        }
        if e.dataset_from_index != next_index || e.dataset_to_index != e.dataset_from_index + e.length {
            c.problem(
                f,
                format!(
                    "episode {i}: frames {}..{} but the previous episode ended at {next_index} and length is {}",
                    e.dataset_from_index, e.dataset_to_index, e.length
                ),
            );
        }
        next_index = e.dataset_to_index;
        if e.length == 0 || e.length > bounded::MAX_EPISODE_FRAMES {
            c.problem(f, format!("episode {i}: length {} is outside 1..={}", e.length, bounded::MAX_EPISODE_FRAMES));
        }
        match tasks.get(e.task_index as usize) {
            None => c.problem(f, format!("episode {i} has task_index {} (tasks: {})", e.task_index, tasks.len())),
            Some(t) if t.task != e.task || t.design_class != e.design_class => {
                c.problem(f, format!("episode {i}: task or design_class differ from tasks.parquet"))
            }
            _ => {}
        }
        if e.video_from_timestamp != 0.0 || !close(e.video_to_timestamp, e.length as f64 / fps as f64) {
            c.problem(
                f,
                format!(
                    "episode {i}: video timestamps {}..{} do not span its {} frames",
                    e.video_from_timestamp, e.video_to_timestamp, e.length
                ),
            );
        }
    }
}

type NumericStats = Vec<(&'static str, StatsAggregator)>;

/// Check the frame files; returns the statistics of their numeric columns and the
/// histogram of the depth images (each `None` where something could not be read).
fn check_frames(
    c: &mut Checker,
    episodes: &[EpisodeRow],
    data_files: &BTreeSet<paths::FileId>,
    shape: VideoShape,
    depth_png16: bool,
) -> (Option<NumericStats>, Option<DepthHistogram>) {
    let by_index: HashMap<u64, &EpisodeRow> = episodes.iter().map(|e| (e.episode_index, e)).collect();
    let mut rows_seen = RowSequence { next_index: 0, complete: true };
    let mut aggs: Option<NumericStats> = None;
    let mut depth_mm = depth_png16.then(DepthHistogram::default);
    let mut depth_complete = true;
    for &id in data_files {
        let rel = paths::data_file(id);
        let path = c.root.join(&rel);
        let file = FrameFile { rel: &rel, path: &path, id, shape, depth_png16 };
        let Some((batch, rows)) = file.read(c, episodes, &mut rows_seen.complete) else { continue };
        if let Some(hist) = &mut depth_mm {
            depth_complete &= check_depth_images(c, &rel, &path, &batch, &rows.frame_index, shape, hist);
        }
        rows_seen.check(c, &file, &rows, &by_index);
        add_episode_stats(&mut aggs, &rows);
    }
    let RowSequence { next_index, complete } = rows_seen;
    if complete && next_index as u64 != episodes.iter().map(|e| e.length).sum::<u64>() {
        c.problem(paths::INFO, format!("the data files hold {next_index} frames, the episodes table more"));
    }
    if complete {
        (aggs, depth_mm.filter(|_| depth_complete))
    } else {
        (None, None)
    }
}

/// One frame file to check.
struct FrameFile<'a> {
    rel: &'a str,
    path: &'a Path,
    id: paths::FileId,
    shape: VideoShape,
    depth_png16: bool,
}

impl FrameFile<'_> {
    /// Its rows, if it can be read as the frame features with the row groups
    /// the episodes table gives it; otherwise the problem is reported and
    /// (where its rows are unknown) `complete` cleared.
    fn read(&self, c: &mut Checker, episodes: &[EpisodeRow], complete: &mut bool) -> Option<(RecordBatch, FrameRows)> {
        let rel = self.rel;
        let file = match bounded::open_regular(self.path) {
            Ok(f) => f,
            Err(e) => {
                c.error(rel, e);
                *complete = false;
                return None;
            }
        };
        let builder = match ParquetRecordBatchReaderBuilder::try_new(file) {
            Ok(b) => b,
            Err(e) => {
                c.problem(rel, format!("is not a readable parquet file: {e}"));
                *complete = false;
                return None;
            }
        };
        let frame_schema = features::frame_schema(&features::frame_features(self.shape, self.depth_png16));
        let got: Vec<_> = builder.schema().fields().iter().map(|f| (f.name().clone(), f.data_type().clone())).collect();
        let want: Vec<_> = frame_schema.fields().iter().map(|f| (f.name().clone(), f.data_type().clone())).collect();
        if got != want {
            c.problem(rel, "columns or dtypes differ from the frame features in info.json");
            *complete = false;
            return None;
        }
        if !self.row_groups_agree(c, builder.metadata(), episodes) {
            *complete = false;
            return None;
        }
        let reader = match builder.build() {
            Ok(r) => r,
            Err(e) => {
                c.problem(rel, format!("cannot be read: {e}"));
                *complete = false;
                return None;
            }
        };
        let mut batches = Vec::new();
        for b in reader {
            match b {
                Ok(b) => batches.push(b),
                Err(e) => {
                    c.problem(rel, format!("cannot be read: {e}"));
                    *complete = false;
                    break;
                }
            }
        }
        let batch = arrow::compute::concat_batches(&frame_schema, &batches).ok()?;
        match frames_from_batch(&batch, self.path) {
            Ok(rows) => Some((batch, rows)),
            Err(e) => {
                c.error(rel, e);
                *complete = false;
                None
            }
        }
    }

    /// The rows the footer claims decide allocations: they are read only if
    /// they are the rows the episodes table gives this file (each episode at
    /// most MAX_EPISODE_FRAMES); false otherwise. A grouping other than one row
    /// group per episode is a problem, but the rows are still checked.
    fn row_groups_agree(
        &self,
        c: &mut Checker,
        metadata: &parquet::file::metadata::ParquetMetaData,
        episodes: &[EpisodeRow],
    ) -> bool {
        let rel = self.rel;
        let groups = metadata.num_row_groups();
        let eps_here: Vec<&EpisodeRow> = episodes.iter().filter(|e| e.data_file == self.id).collect();
        let expected: u64 = eps_here.iter().map(|e| e.length.min(bounded::MAX_EPISODE_FRAMES + 1)).sum();
        let claimed = metadata
            .row_groups()
            .iter()
            .try_fold(0u64, |n, rg| u64::try_from(rg.num_rows()).ok().and_then(|r| n.checked_add(r)));
        if claimed != Some(expected) || eps_here.iter().any(|e| e.length > bounded::MAX_EPISODE_FRAMES) {
            let claimed = claimed.map(|n| n.to_string()).unwrap_or_else(|| "an invalid number of".into());
            c.problem(
                rel,
                format!(
                    "row groups claim {claimed} rows, the episodes table {expected} for this file (at most {} per \
                     episode); its rows were not read",
                    bounded::MAX_EPISODE_FRAMES
                ),
            );
            return false;
        }
        if groups != eps_here.len() {
            c.problem(
                rel,
                format!("has {groups} row groups for {} episodes (one row group per episode)", eps_here.len()),
            );
        } else if let Some((g, (rg, e))) = metadata
            .row_groups()
            .iter()
            .zip(&eps_here)
            .enumerate()
            .find(|(_, (rg, e))| rg.num_rows() as u64 != e.length)
        {
            c.problem(
                rel,
                format!("row group {g} has {} rows, episode {} has {}", rg.num_rows(), e.episode_index, e.length),
            );
        }
        true
    }
}

/// The global `index` sequence across the frame files, and whether every row
/// so far was read and agreed with the episodes table.
struct RowSequence {
    next_index: i64,
    complete: bool,
}

impl RowSequence {
    /// Row-level checks of one file's rows: the global index sequence, the
    /// timestamps, and each row against its episode.
    fn check(&mut self, c: &mut Checker, file: &FrameFile<'_>, rows: &FrameRows, by_index: &HashMap<u64, &EpisodeRow>) {
        let (rel, fps) = (file.rel, file.shape.fps);
        let mut bad_ts = None;
        for i in 0..rows.index.len() {
            if rows.index[i] != self.next_index && self.complete {
                c.problem(
                    rel,
                    format!(
                        "row {i}: index {} breaks the global sequence (expected {})",
                        rows.index[i], self.next_index
                    ),
                );
                self.complete = false;
            }
            self.next_index = rows.index[i] + 1;
            let fi = rows.frame_index[i];
            if fi < 0 || rows.timestamp[i].to_bits() != timestamp(fi as u64, fps).to_bits() {
                bad_ts.get_or_insert((i, rows.timestamp[i], fi));
            }
            match by_index.get(&(rows.episode_index[i] as u64)) {
                Some(e)
                    if e.data_file == file.id
                        && rows.index[i] as u64 == e.dataset_from_index + fi as u64
                        && (fi as u64) < e.length
                        && rows.task_index[i] as u64 == e.task_index => {}
                _ => {
                    c.problem(
                        rel,
                        format!("row {i}: episode_index/frame_index/task_index disagree with the episodes table"),
                    );
                    self.complete = false;
                }
            }
        }
        if let Some((i, ts, fi)) = bad_ts {
            c.problem(rel, format!("row {i}: timestamp {ts} is not frame_index / fps = {fi} / {fps}"));
        }
    }
}

/// Add one file's numeric columns to the statistics, per episode, in episode order.
fn add_episode_stats(aggs: &mut Option<NumericStats>, rows: &FrameRows) {
    let numeric = numeric_rows(rows);
    let aggs =
        aggs.get_or_insert_with(|| numeric.iter().map(|(n, v)| (*n, StatsAggregator::new(v[0].len()))).collect());
    let mut start = 0;
    while start < rows.episode_index.len() {
        let ep = rows.episode_index[start];
        let end = (start..rows.episode_index.len())
            .find(|&j| rows.episode_index[j] != ep)
            .unwrap_or(rows.episode_index.len());
        for ((_, values), (_, agg)) in numeric.iter().zip(aggs.iter_mut()) {
            let refs: Vec<&[f64]> = values[start..end].iter().map(|r| r.as_slice()).collect();
            agg.add(&FeatureStats::of_rows(&refs));
        }
        start = end;
    }
}

/// Decode every depth image of one data file into `hist`; false (with a problem
/// naming the first bad row) if any is missing or not a 16-bit greyscale PNG of
/// the camera's size.
fn check_depth_images(
    c: &mut Checker,
    rel: &str,
    path: &Path,
    batch: &arrow::array::RecordBatch,
    frame_index: &[i64],
    shape: VideoShape,
    hist: &mut DepthHistogram,
) -> bool {
    let key = features::DEPTH_MM;
    let pngs = match images_from_batch(batch, key, path) {
        Ok(p) => p,
        Err(e) => {
            c.error(rel, e);
            return false;
        }
    };
    let mut bad = Vec::new();
    for (i, png) in pngs.iter().enumerate() {
        match decode_png16(png, shape.width, shape.height) {
            Ok(mm) => hist.add(&mm),
            Err(e) => bad.push((i, e)),
        }
    }
    if let Some((i, e)) = bad.first() {
        c.problem(
            rel,
            format!(
                "row {i} (frame_index {}): `{key}` {e}; {} of {} depth images are bad",
                frame_index.get(*i).copied().unwrap_or(-1),
                bad.len(),
                pngs.len()
            ),
        );
        return false;
    }
    true
}

fn check_videos(c: &mut Checker, episodes: &[EpisodeRow], shape: VideoShape) -> Option<[ImageHistogram; 2]> {
    let delay = frame_delay_cs(shape.fps).ok();
    let mut hist = [ImageHistogram::default(), ImageHistogram::default()];
    let mut complete = true;
    for e in episodes {
        for (k, key) in VIDEO_KEYS.iter().enumerate() {
            let rel = paths::video_file(key, e.video_file);
            let bytes = match bounded::read_regular(&c.root.join(&rel), bounded::MAX_VIDEO_BYTES) {
                Ok(b) => b,
                Err(SchemaError::Io { error, .. }) => {
                    let reason = bounded::io_reason(&error);
                    c.problem(&rel, format!("missing or unreadable ({reason}); episode {} needs it", e.episode_index));
                    complete = false;
                    continue;
                }
                Err(err) => {
                    c.error(&rel, err);
                    complete = false;
                    continue;
                }
            };
            // Frames are counted into a histogram of their own, merged only when
            // the whole GIF decodes: one frame is in memory at a time.
            let limits = video::DecodeLimits {
                width: shape.width,
                height: shape.height,
                max_frames: e.length.min(bounded::MAX_EPISODE_FRAMES),
            };
            let mut h = ImageHistogram::default();
            let mut bad_delay = None;
            let decoded = video::decode_each(&bytes, &limits, |f, d| {
                for p in f.chunks_exact(3) {
                    h.add_rgb([p[0], p[1], p[2]]);
                }
                if delay.is_some_and(|want| want != d) {
                    bad_delay.get_or_insert(d);
                }
            });
            let frames = match decoded {
                Ok(n) => n,
                Err(err) => {
                    c.problem(&rel, format!("{err} (episode {} has {} frames)", e.episode_index, e.length));
                    complete = false;
                    continue;
                }
            };
            c.report.videos_decoded += 1;
            if frames != e.length {
                c.problem(&rel, format!("has {frames} frames, episode {} has {}", e.episode_index, e.length));
                complete = false;
            }
            if let (Some(bad), Some(d)) = (bad_delay, delay) {
                c.problem(&rel, format!("frame delay {bad} cs, expected {d} cs (1/fps)"));
            }
            hist[k].merge(&h);
        }
    }
    complete.then_some(hist)
}

fn check_sums(c: &mut Checker, expected: &BTreeSet<String>, layout_known: bool) {
    let present = match checksums::list_files(c.root) {
        Ok(p) => p,
        Err(e) => {
            c.error(".", e);
            return;
        }
    };
    let present_set: BTreeSet<String> = present.iter().cloned().collect();
    if layout_known {
        for rel in expected.difference(&present_set) {
            c.problem(rel, "is missing");
        }
        for rel in present_set.difference(expected) {
            c.problem(rel, "is not part of the dataset (stray file)");
        }
    }
    let text = match bounded::read_regular_text(&c.root.join(paths::CHECKSUMS), bounded::MAX_JSON_BYTES) {
        Ok(t) => t,
        Err(e) => {
            c.error(paths::CHECKSUMS, e);
            return;
        }
    };
    let entries = match checksums::parse(&text) {
        Ok(e) => e,
        Err(e) => {
            c.problem(paths::CHECKSUMS, e);
            return;
        }
    };
    let listed: BTreeSet<String> = entries.iter().map(|(p, _)| p.clone()).collect();
    for (rel, hash) in &entries {
        if let Err(why) = checksums::check_relative(rel) {
            c.problem(paths::CHECKSUMS, format!("lists `{rel}`, {why}"));
            continue;
        }
        if !present_set.contains(rel) {
            c.problem(paths::CHECKSUMS, format!("lists `{rel}`, which does not exist"));
            continue;
        }
        match checksums::sha256_file(&c.root.join(rel)) {
            Ok(h) if &h == hash => {}
            Ok(_) => c.problem(rel, "SHA-256 differs from SHA256SUMS (the file changed)"),
            Err(e) => c.error(rel, e),
        }
        c.report.files_checked += 1;
    }
    for rel in present_set.difference(&listed) {
        c.problem(rel, "is not listed in SHA256SUMS");
    }
}
