//! Loading a dataset for training: partitions from the tasks, low-dimensional
//! inputs and actions normalised with `meta/stats.json` (or the training
//! partition's own statistics, `normaliser_stats`), RGB-D frames decoded to
//! 4-channel images at the model's input size, and a decoded-frame cache keyed
//! by the dataset's content hash.
//!
//! With a cache folder the decoded frames stay in the cache file and each batch
//! reads the frames it needs from it ([`Frames::File`]): the paper preset's
//! 340,887 frames are 12.6 GB at 128 × 72 RGB-D, more than the trainer should
//! hold in memory. The cache is written as the episodes are decoded. Without a
//! cache folder the frames are kept in memory ([`Frames::Memory`]).
//!
//! Everything is read through `bricklay-schema` (which checks the schema version
//! when the dataset is opened).

use std::fs::File;
use std::io::{BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use bricklay_schema::features::{DEPTH, RGB};
use bricklay_schema::kinematics::{pose_to_isometry, Joints};
use bricklay_schema::meta::BricklayMeta;
use bricklay_schema::robot::{PoseXyzQuat, RobotDescription};
use bricklay_schema::{paths, Dataset, DesignClass, EpisodeFrames, Split};
use candle_core::{DType, Device, Tensor};
use nalgebra::Isometry3;
use rayon::prelude::*;

use crate::config::{NormaliserStats, TrainConfig};
use crate::inputs::{self, stored_pose, FeatureNorm, Normaliser, RecordedFrame, State, LOW_DIM};
use bricklay_schema::files::Temporary;
use bricklay_schema::splitmix::SplitMix64;

/// Image channels: R, G, B, depth, each scaled to [0, 1].
pub const CHANNELS: usize = 4;

/// One episode, ready for batching.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// The episode's index in the dataset.
    pub episode_index: u64,
    /// The task (wall design) it belongs to.
    pub task_index: u64,
    /// Its number of frames.
    pub len: usize,
    /// `len × LOW_DIM` normalised inputs.
    pub low_dim: Vec<f32>,
    /// Joint angles (rad), `len × 6`.
    pub q: Vec<f32>,
    /// Expert joint increments (rad), `len × 6`.
    pub action: Vec<f32>,
    /// Normalised expert increments, `len × 6`.
    pub action_norm: Vec<f32>,
    /// `len × 4 × height × width` bytes (channel-major per frame).
    pub pixels: Frames,
    /// The brick this trial places (its index on the wall).
    pub brick_index: u32,
    /// The target TCP pose of the trial (`observation.target_pose` of frame 0:
    /// xyz in m, quaternion x, y, z, w).
    pub target_pose: [f64; 7],
    /// `observation.gripper` per frame: whether the gripper is closed.
    pub gripper_closed: Vec<bool>,
}

/// Where an episode's decoded frames are.
#[derive(Debug, Clone)]
pub enum Frames {
    /// In memory: all of the episode's frames, one after another.
    Memory(Vec<u8>),
    /// In the frame cache file, from byte `offset`.
    File {
        /// The open cache file (shared by every episode in it).
        file: Arc<File>,
        /// Where the episode's first frame starts in it (bytes).
        offset: u64,
    },
}

/// Read `buf.len()` bytes of `file` at `offset` (no shared cursor).
fn read_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
    }
    #[cfg(windows)]
    {
        let mut done = 0;
        while done < buf.len() {
            match std::os::windows::fs::FileExt::seek_read(file, &mut buf[done..], offset + done as u64)? {
                0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
                n => done += n,
            }
        }
        Ok(())
    }
    #[cfg(not(any(unix, windows)))]
    {
        let _ = (file, buf, offset);
        Err(std::io::Error::other("positional reads are not supported on this platform"))
    }
}

impl Frames {
    /// The bytes from `start` of the episode's frames into `out`.
    pub fn read(&self, start: usize, out: &mut [u8]) -> std::io::Result<()> {
        match self {
            Frames::Memory(v) => {
                let src = v.get(start..start + out.len()).ok_or(std::io::ErrorKind::UnexpectedEof)?;
                out.copy_from_slice(src);
                Ok(())
            }
            Frames::File { file, offset } => read_at(file, out, offset + start as u64),
        }
    }

    /// All `len` bytes.
    pub fn to_vec(&self, len: usize) -> std::io::Result<Vec<u8>> {
        let mut v = vec![0; len];
        self.read(0, &mut v)?;
        Ok(v)
    }
}

/// A task (wall design) and its episodes (indices into [`TrainingData::episodes`]).
#[derive(Debug, Clone)]
pub struct TaskData {
    /// The task's index in `meta/tasks.parquet`.
    pub task_index: u64,
    /// Its partition in the dataset (`train`, `val` or `test`).
    pub split: Split,
    /// Its design class.
    pub design_class: DesignClass,
    /// The wall design vector (`meta/tasks.parquet` `params`).
    pub params: [f64; 8],
    /// Its episodes (trials), as indices into [`TrainingData::episodes`], in
    /// dataset order.
    pub episodes: Vec<usize>,
}

/// A dataset in memory, as the trainer uses it.
#[derive(Debug, Clone)]
pub struct TrainingData {
    /// Every episode, in dataset order.
    pub episodes: Vec<EpisodeData>,
    /// Every task, in dataset order.
    pub tasks: Vec<TaskData>,
    /// Width of the (downscaled) images the policy sees (pixels).
    pub width: usize,
    /// Height of those images (pixels).
    pub height: usize,
    /// The factor the dataset's frames were box-downscaled by (`image_downscale`).
    pub downscale: usize,
    /// The normalisation of the low-dimensional features (`meta/stats.json`,
    /// or a training partition's statistics: [`Self::normalised_over`]).
    pub norm: Normaliser,
    /// Which frames [`Self::norm`]'s statistics came from.
    pub normalised_over: NormalisedOver,
    /// The dataset's robot (kinematics for the TCP pose inputs and the pose loss).
    pub robot: RobotDescription,
    /// The dataset's `schema_version`.
    pub schema_version: u64,
    /// The dataset's own metadata (`meta/bricklay.json`): camera, gripper,
    /// tolerances, config (`None` for synthetic benchmark data).
    pub meta: Option<BricklayMeta>,
    /// The dataset's content hash: the SHA-256 of its `SHA256SUMS`.
    pub content_hash: String,
    /// The publisher's `dataset_version` (semver).
    pub dataset_version: String,
    /// Whether the frames came from the cache (no GIF was decoded).
    pub from_cache: bool,
}

/// Which frames a normaliser's statistics came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormalisedOver {
    /// The dataset's `meta/stats.json` (every episode).
    Dataset,
    /// The train tasks left by holding this class out (none: the dataset's train partition).
    TrainPartition(Option<DesignClass>),
}

impl NormalisedOver {
    /// What a run with `cfg` normalises over.
    pub fn of(cfg: &TrainConfig) -> Self {
        match cfg.normaliser_stats {
            NormaliserStats::Dataset => Self::Dataset,
            NormaliserStats::TrainPartition => Self::TrainPartition(cfg.holdout_class),
        }
    }
}

/// One (episode, frame) pick.
pub type Pick = (usize, usize);

/// A batch of frames as tensors.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[N, 4, H, W]` in [0, 1].
    pub images: Tensor,
    /// `[N, LOW_DIM]`.
    pub low_dim: Tensor,
    /// Normalised expert increments `[N, 6]`.
    pub action_norm: Tensor,
    /// Joint angles `[N, 6]` (rad).
    pub q: Tensor,
    /// Expert increments `[N, 6]` (rad).
    pub action: Tensor,
}

/// Box-downscale one RGB-D frame to `CHANNELS × h × w` bytes (channel-major).
pub fn frame_pixels(rgb: &[u8], depth: &[u8], width: usize, factor: usize, out: &mut Vec<u8>) {
    let (w, h) = (width / factor, (rgb.len() / 3 / width) / factor);
    let area = (factor * factor) as u32;
    for c in 0..CHANNELS {
        for y in 0..h {
            for x in 0..w {
                let mut sum = 0u32;
                for dy in 0..factor {
                    for dx in 0..factor {
                        let i = (y * factor + dy) * width + x * factor + dx;
                        // Depth GIFs are grey: take the red channel.
                        sum += if c < 3 { rgb[3 * i + c] } else { depth[3 * i] } as u32;
                    }
                }
                out.push(((sum + area / 2) / area) as u8);
            }
        }
    }
}

/// Version 2: the file ends with the SHA-256 (64 hex digits) of everything
/// before it, checked before a cache file is used.
const CACHE_MAGIC: &[u8] = b"bricklay-trainer frame cache 2\n";

/// The length of the trailing SHA-256 of a cache file.
const CACHE_HASH_LEN: u64 = 64;

fn cache_path(dir: &Path, hash: &str, w: usize, h: usize) -> PathBuf {
    dir.join(format!("frames-{}-{w}x{h}.bin", &hash[..hash.len().min(16)]))
}

fn put(v: u64, out: &mut impl Write) -> std::io::Result<()> {
    out.write_all(&v.to_le_bytes())
}

fn get(input: &mut impl Read) -> Option<u64> {
    let mut b = [0; 8];
    input.read_exact(&mut b).ok()?;
    Some(u64::from_le_bytes(b))
}

/// Open a cache file and locate every episode's frames (without reading them);
/// None if it is missing or does not match, its trailing SHA-256 included
/// (a damaged cache is decoded again, never trained on).
fn read_cache(path: &Path, hash: &str, w: usize, h: usize, lens: &[(u64, usize)]) -> Option<Vec<Frames>> {
    let file = bricklay_schema::bounded::open_regular(path).ok()?;
    let size = file.metadata().ok()?.len().checked_sub(CACHE_HASH_LEN)?;
    let mut r = std::io::BufReader::new(&file);
    let mut magic = vec![0; CACHE_MAGIC.len()];
    r.read_exact(&mut magic).ok()?;
    if magic != CACHE_MAGIC {
        return None;
    }
    let hash_len = get(&mut r)? as usize;
    if hash_len != hash.len() {
        return None;
    }
    let mut stored = vec![0; hash_len];
    r.read_exact(&mut stored).ok()?;
    if stored != hash.as_bytes() || get(&mut r)? != w as u64 || get(&mut r)? != h as u64 {
        return None;
    }
    if get(&mut r)? != lens.len() as u64 {
        return None;
    }
    let file = Arc::new(file.try_clone().ok()?);
    let frame = (CHANNELS * w * h) as u64;
    let mut out = Vec::with_capacity(lens.len());
    for &(ep, len) in lens {
        if get(&mut r)? != ep || get(&mut r)? != len as u64 {
            return None;
        }
        let offset = r.stream_position().ok()?;
        if offset + len as u64 * frame > size {
            return None;
        }
        r.seek_relative((len as u64 * frame) as i64).ok()?;
        out.push(Frames::File { file: file.clone(), offset });
    }
    if r.stream_position().ok()? != size {
        return None;
    }
    let mut stored = vec![0; CACHE_HASH_LEN as usize];
    r.read_exact(&mut stored).ok()?;
    let mut whole = std::io::BufReader::new(&*file);
    whole.seek(std::io::SeekFrom::Start(0)).ok()?;
    (bricklay_schema::checksums::sha256_prefix(&mut whole, size)?.as_bytes() == stored.as_slice()).then_some(out)
}

/// The lock file of a cache file: held by the process that looks for the cache
/// file and, on a miss, decodes and writes it, so that a second process waits
/// and then reads the finished file instead of decoding beside it. The (empty)
/// lock file stays; the kernel releases the lock when its holder ends, however
/// it ends.
fn lock_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".lock");
    PathBuf::from(name)
}

/// Take the lock of cache file `path`, waiting for another process that holds
/// it. `None` where the file system has no locks (then a second process decodes
/// on its own, into its own temporary file).
fn lock_cache(path: &Path) -> Result<Option<File>> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let lock = lock_path(path);
    let file = File::options()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&lock)
        .with_context(|| format!("opening {}", lock.display()))?;
    // std's advisory lock (flock / LockFileEx), as the generator's output-folder lock.
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(std::fs::TryLockError::WouldBlock) => {
            eprintln!("waiting for another process to finish the frame cache {} ...", path.display());
            file.lock().with_context(|| format!("locking {}", lock.display()))?;
            Ok(Some(file))
        }
        Err(std::fs::TryLockError::Error(e)) => {
            eprintln!("warning: cannot lock {} ({e}); not waiting for other processes", lock.display());
            Ok(None)
        }
    }
}

/// Remove the temporary files of cache file `path` that no process is writing
/// (left by a process killed while decoding): with the lock held, no other
/// process writes one.
fn remove_stale_temporaries(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name().and_then(|n| n.to_str())) else {
        return;
    };
    let prefix = format!("{name}.");
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let n = entry.file_name();
        if n.to_str().is_some_and(|n| n.starts_with(&prefix) && n.ends_with(".tmp")) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// A cache file being written episode by episode, under a temporary name of
/// its own (this process's), removed if it is dropped unfinished (an error or
/// an interruption) and renamed into place by [`CacheWriter::finish`].
struct CacheWriter {
    path: PathBuf,
    tmp: Temporary,
    out: BufWriter<File>,
    /// The same file, read from once it is finished (not reopened by name, which
    /// another process may have replaced meanwhile).
    file: File,
    /// Where each episode's frames start.
    offsets: Vec<u64>,
    at: u64,
}

impl CacheWriter {
    fn create(path: &Path, hash: &str, w: usize, h: usize, episodes: usize) -> Result<Self> {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let mut name = path.as_os_str().to_owned();
        name.push(format!(".{}-{n}.tmp", std::process::id()));
        let path_tmp = PathBuf::from(name);
        let file = File::options()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&path_tmp)
            .with_context(|| format!("writing {}", path_tmp.display()))?;
        let tmp = Temporary::new(path_tmp);
        let reader = file.try_clone().with_context(|| format!("writing {}", tmp.path().display()))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        let mut header = CACHE_MAGIC.to_vec();
        put(hash.len() as u64, &mut header)?;
        header.extend_from_slice(hash.as_bytes());
        for v in [w as u64, h as u64, episodes as u64] {
            put(v, &mut header)?;
        }
        out.write_all(&header).with_context(|| format!("writing {}", tmp.path().display()))?;
        Ok(Self { path: path.to_path_buf(), tmp, out, file: reader, offsets: Vec::new(), at: header.len() as u64 })
    }

    fn episode(&mut self, ep: u64, len: usize, pixels: &[u8]) -> Result<()> {
        let io = |r: std::io::Result<()>| r.with_context(|| format!("writing {}", self.tmp.path().display()));
        io(put(ep, &mut self.out))?;
        io(put(len as u64, &mut self.out))?;
        self.offsets.push(self.at + 16);
        io(self.out.write_all(pixels))?;
        self.at += 16 + pixels.len() as u64;
        Ok(())
    }

    /// Rename into place; the episodes' frames in the finished file.
    fn finish(mut self) -> Result<Vec<Frames>> {
        let what = || format!("writing {}", self.tmp.path().display());
        self.out.flush().with_context(what)?;
        let mut whole = std::io::BufReader::new(&self.file);
        whole.seek(std::io::SeekFrom::Start(0)).with_context(what)?;
        let digest = bricklay_schema::checksums::sha256_prefix(&mut whole, self.at).with_context(what)?;
        // The two handles share one file offset: write the digest at the end.
        self.out.get_mut().seek(std::io::SeekFrom::Start(self.at)).with_context(what)?;
        self.out.write_all(digest.as_bytes()).with_context(what)?;
        self.out.flush().with_context(what)?;
        self.out.get_ref().sync_all().with_context(what)?;
        self.tmp.commit(&self.path)?;
        let file = Arc::new(self.file);
        Ok(self.offsets.into_iter().map(|offset| Frames::File { file: file.clone(), offset }).collect())
    }
}

/// The frame and video files of a dataset's episodes, each once, in order.
fn files_read(ds: &Dataset) -> Vec<String> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for e in &ds.episodes {
        for f in [
            paths::data_file(e.data_file),
            paths::video_file(RGB, e.video_file),
            paths::video_file(DEPTH, e.video_file),
        ] {
            if seen.insert(f.clone()) {
                out.push(f);
            }
        }
    }
    out
}

impl TrainingData {
    /// Open the dataset in `dir` and load every episode, images downscaled by
    /// `downscale`. With `cache_dir`, decoded frames are read from (or written to)
    /// a cache file named by the dataset's content hash and the image size,
    /// one process at a time (see `lock_path`). Every file read — and every
    /// video whose frames the cache holds — is first checked against
    /// `SHA256SUMS` (the crate's private `integrity` module).
    pub fn load(dir: &Path, downscale: usize, cache_dir: Option<&Path>) -> Result<Self> {
        Self::load_normalised(dir, downscale, cache_dir, NormaliserStats::Dataset, None)
    }

    /// [`Self::load`] for a run's config: its image size and its normaliser
    /// (`normaliser_stats`, over the training partition its `holdout_class` leaves).
    pub fn load_for(dir: &Path, cfg: &TrainConfig, cache_dir: Option<&Path>) -> Result<Self> {
        Self::load_normalised(dir, cfg.image_downscale, cache_dir, cfg.normaliser_stats, cfg.holdout_class)
    }

    /// [`Self::load`] with the normaliser's statistics from `stats`: the
    /// dataset's `meta/stats.json`, or the frames of the training partition
    /// that `holdout` leaves ([`Self::partition`]'s train tasks).
    pub fn load_normalised(
        dir: &Path,
        downscale: usize,
        cache_dir: Option<&Path>,
        stats: NormaliserStats,
        holdout: Option<DesignClass>,
    ) -> Result<Self> {
        let (ds, content_hash) = open_checked(dir, cache_dir)?;
        let (norm, normalised_over) = match stats {
            NormaliserStats::Dataset => (Normaliser::from_dataset(&ds)?, NormalisedOver::Dataset),
            NormaliserStats::TrainPartition => {
                (training_partition_normaliser(&ds, holdout)?, NormalisedOver::TrainPartition(holdout))
            }
        };
        let size = ImageSize::of(&ds, downscale)?;
        let lens: Vec<(u64, usize)> = ds.episodes.iter().map(|e| (e.episode_index, e.length as usize)).collect();
        let mut cache = FrameCache::open(cache_dir, &content_hash, &size, &lens)?;
        let decoder = EpisodeDecoder { ds: &ds, norm: &norm, size, decode: cache.cached.is_none() };
        let episodes = decoder.all(&mut cache)?;
        let tasks = ds
            .tasks
            .iter()
            .map(|t| TaskData {
                task_index: t.task_index,
                split: t.split,
                design_class: t.design_class,
                params: t.params,
                episodes: episodes
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| e.task_index == t.task_index)
                    .map(|(i, _)| i)
                    .collect(),
            })
            .collect();
        Ok(Self {
            episodes,
            tasks,
            width: size.width,
            height: size.height,
            downscale: size.downscale,
            norm,
            normalised_over,
            robot: ds.meta.robot.clone(),
            schema_version: ds.meta.schema_version,
            meta: Some(ds.meta.clone()),
            content_hash,
            dataset_version: ds.meta.dataset_version.clone(),
            from_cache: cache.from_cache,
        })
    }

    /// The dataset's own metadata.
    pub fn dataset_meta(&self) -> Result<&BricklayMeta> {
        self.meta.as_ref().context("this data has no dataset metadata (it is synthetic)")
    }

    /// Leaves in each task's trials only its recorded expert trials: the
    /// episodes a DAgger round added (`meta/bricklay.json` `relabelled`) are
    /// training data, not trials to adapt on or to roll out (evaluation).
    pub fn keep_recorded_trials(&mut self) {
        let Some(meta) = &self.meta else { return };
        let added: std::collections::BTreeSet<u64> =
            meta.relabelled.iter().flat_map(|r| r.episodes.iter().copied()).collect();
        if added.is_empty() {
            return;
        }
        for task in &mut self.tasks {
            task.episodes.retain(|&e| !added.contains(&self.episodes[e].episode_index));
        }
    }

    /// The tasks of one of the dataset's partitions.
    pub fn tasks_in(&self, split: Split) -> Vec<&TaskData> {
        self.tasks.iter().filter(|t| t.split == split).collect()
    }

    /// The tasks of a partition under a run's protocol. Without a held-out
    /// class, the dataset's partitions. With `holdout` = C: train and
    /// validation are the dataset's train and validation tasks of the other
    /// classes, and test is **every** task of class C (train, validation and
    /// test tasks alike), so nothing of C is seen in training; the dataset's
    /// test tasks of the other classes are in no partition. The partition is a
    /// function of the dataset alone, in task order.
    pub fn partition(&self, split: Split, holdout: Option<DesignClass>) -> Vec<&TaskData> {
        self.tasks.iter().filter(|t| in_partition(split, holdout, t.split, t.design_class)).collect()
    }

    /// Sample `support` and `query` disjoint trajectories of a task and
    /// `frames` frames of each (all frames of shorter ones).
    pub fn sample_task(
        &self,
        task: &TaskData,
        support: usize,
        query: usize,
        frames: usize,
        rng: &mut SplitMix64,
    ) -> (Vec<Pick>, Vec<Pick>) {
        let chosen = rng.choose(task.episodes.len(), support + query);
        let mut pick = |eps: &[usize]| -> Vec<Pick> {
            let mut out = Vec::new();
            for &k in eps {
                let e = task.episodes[k];
                let mut f = rng.choose(self.episodes[e].len, frames);
                f.sort_unstable();
                out.extend(f.into_iter().map(|t| (e, t)));
            }
            out
        };
        let s = pick(&chosen[..support.min(chosen.len())]);
        let q = pick(&chosen[support.min(chosen.len())..]);
        (s, q)
    }

    /// Tensors of the picked frames.
    pub fn batch(&self, picks: &[Pick], dtype: DType, device: &Device) -> candle_core::Result<Batch> {
        self.batch_with(picks, None, dtype, device)
    }

    /// Tensors of the picked frames, each perturbed by `noise` with its
    /// probability (see [`StateNoise`]).
    pub fn batch_with(
        &self,
        picks: &[Pick],
        mut noise: Option<(&StateNoise, &mut SplitMix64)>,
        dtype: DType,
        device: &Device,
    ) -> candle_core::Result<Batch> {
        let n = picks.len();
        let frame = CHANNELS * self.width * self.height;
        let mut images = Vec::with_capacity(n * frame);
        let mut bytes = vec![0u8; frame];
        let (mut low, mut an, mut q, mut a) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &(e, t) in picks {
            let ep = &self.episodes[e];
            ep.pixels.read(t * frame, &mut bytes).map_err(|err| {
                candle_core::Error::Msg(format!("reading frame {t} of episode {}: {err}", ep.episode_index))
            })?;
            images.extend(bytes.iter().map(|&p| p as f32 / 255.0));
            let row = &ep.low_dim[t * LOW_DIM..(t + 1) * LOW_DIM];
            let (q_t, a_t) = (&ep.q[t * 6..(t + 1) * 6], &ep.action[t * 6..(t + 1) * 6]);
            let delta = match noise.as_mut() {
                Some((cfg, rng)) => cfg.sample(&self.norm.action, rng),
                None => None,
            };
            match delta {
                None => {
                    low.extend_from_slice(row);
                    an.extend_from_slice(&ep.action_norm[t * 6..(t + 1) * 6]);
                    q.extend_from_slice(q_t);
                    a.extend_from_slice(a_t);
                }
                Some(d) => {
                    // Start off the expert's path by `d`; the label leads back to its next state.
                    let moved: Joints = std::array::from_fn(|j| q_t[j] as f64 + d[j]);
                    let label: Vec<f32> = (0..6).map(|j| (a_t[j] as f64 - d[j]) as f32).collect();
                    let target = ep.target();
                    let state = State::new(&self.robot, &self.norm, &moved, &target, ep.gripper_closed[t]);
                    inputs::restate(row, &state, &mut low);
                    self.norm.action.apply(&label, &mut an);
                    q.extend(moved.iter().map(|&v| v as f32));
                    a.extend_from_slice(&label);
                }
            }
        }
        let t =
            |v: Vec<f32>, shape: &[usize]| Tensor::from_vec(v, shape, &Device::Cpu)?.to_dtype(dtype)?.to_device(device);
        Ok(Batch {
            images: t(images, &[n, CHANNELS, self.height, self.width])?,
            low_dim: t(low, &[n, LOW_DIM])?,
            action_norm: t(an, &[n, 6])?,
            q: t(q, &[n, 6])?,
            action: t(a, &[n, 6])?,
        })
    }
}

/// Training frames taken off the expert's path, with labels that lead back to
/// it (noise injection with corrective labels, as in DART, Laskey et al. 2017).
///
/// A behaviour-cloning policy only ever sees the expert's states; once its own
/// integrated joint state drifts off them, nothing has taught it the way back,
/// and the drift compounds over a trial's ~60 steps. With this, a frame is
/// perturbed with probability `fraction`: its joint state becomes `q + δ`,
/// `δ_j ~ N(0, σ_j²)` ([`StateNoise::joint_std`]), its own-state input is recomputed from `q + δ`, and
/// its label becomes `a − δ`, the increment to the expert's next state
/// `q + a`, so the pose loss still aims at the expert's next pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateNoise {
    /// Standard deviation of the perturbation (rad), before the per-joint cap
    /// of [`StateNoise::joint_std`] (`state_noise_rad`).
    pub std_rad: f64,
    /// The probability that a frame is perturbed (`state_noise_fraction`).
    pub fraction: f64,
}

impl StateNoise {
    /// The perturbation of training frames that `cfg` asks for, if any.
    pub fn of(cfg: &TrainConfig) -> Option<Self> {
        (cfg.state_noise_rad > 0.0 && cfg.state_noise_fraction > 0.0)
            .then_some(Self { std_rad: cfg.state_noise_rad, fraction: cfg.state_noise_fraction })
    }

    /// The standard deviation of joint `j`'s perturbation: `std_rad`, but at
    /// most the spread of the expert's increments of that joint (a joint the
    /// expert hardly moves, like the IRB 2600's J4 when placing tool-down, is
    /// hardly perturbed), so a label is off by at most about one normalised unit.
    pub fn joint_std(&self, action: &FeatureNorm, j: usize) -> f64 {
        self.std_rad.min(action.std[j] as f64)
    }

    /// The perturbation of one frame, if it is perturbed.
    fn sample(&self, action: &FeatureNorm, rng: &mut SplitMix64) -> Option<Joints> {
        if self.std_rad <= 0.0 || rng.next_f64() >= self.fraction {
            return None;
        }
        Some(std::array::from_fn(|j| self.joint_std(action, j) * rng.normal()))
    }
}

impl EpisodeData {
    /// The trial's target TCP pose.
    pub fn target(&self) -> Isometry3<f64> {
        let p = self.target_pose;
        pose_to_isometry(&PoseXyzQuat { xyz: [p[0], p[1], p[2]], quat: [p[3], p[4], p[5], p[6]] })
    }
}

/// The dataset in `dir`, opened after its meta files — and then every file the
/// trainer reads — were checked against its `SHA256SUMS`, and its content hash
/// (a frame cache folder, if given, must lie outside it).
pub fn open_checked(dir: &Path, cache_dir: Option<&Path>) -> Result<(Dataset, String)> {
    if !dir.is_dir() {
        bail!("--dataset {}: no such dataset folder", dir.display());
    }
    if let Some(cache) = cache_dir {
        bricklay_schema::files::refuse_inside_dataset(cache, "the frame cache (--cache-dir)")?;
    }
    let listed = crate::integrity::Listed::read(dir)?;
    let meta_files = [paths::BRICKLAY, paths::INFO, paths::TASKS, paths::EPISODES, paths::STATS];
    listed.verify(dir, &meta_files.map(String::from))?;
    let ds = Dataset::open(dir).with_context(|| format!("opening dataset {}", dir.display()))?;
    listed.verify(dir, &files_read(&ds))?;
    Ok((ds, listed.content_hash().to_string()))
}

/// Whether a task of `task_split` and `class` is in partition `split` when
/// `holdout` is held out ([`TrainingData::partition`]).
fn in_partition(split: Split, holdout: Option<DesignClass>, task_split: Split, class: DesignClass) -> bool {
    match (holdout, split) {
        (None, _) => task_split == split,
        (Some(c), Split::Test) => class == c,
        (Some(c), _) => task_split == split && class != c,
    }
}

/// The normaliser of the frames of the training partition `holdout` leaves
/// (the recorded frames as the dataset stores them).
fn training_partition_normaliser(ds: &Dataset, holdout: Option<DesignClass>) -> Result<Normaliser> {
    let tasks: std::collections::HashSet<u64> = ds
        .tasks
        .iter()
        .filter(|t| in_partition(Split::Train, holdout, t.split, t.design_class))
        .map(|t| t.task_index)
        .collect();
    let episodes: Vec<u64> =
        ds.episodes.iter().filter(|e| tasks.contains(&e.task_index)).map(|e| e.episode_index).collect();
    let frames: Vec<EpisodeFrames> =
        episodes.par_iter().map(|&e| Ok(ds.read_frames(e)?.frames)).collect::<Result<_>>()?;
    Normaliser::from_frames(&frames).context("the training partition's normaliser statistics")
}

/// The camera's image size and the model's, `downscale` times smaller.
#[derive(Debug, Clone, Copy)]
struct ImageSize {
    full_w: usize,
    full_h: usize,
    width: usize,
    height: usize,
    downscale: usize,
}

impl ImageSize {
    fn of(ds: &Dataset, downscale: usize) -> Result<Self> {
        let cam = &ds.meta.camera;
        let (full_w, full_h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
        let (width, height) = (full_w / downscale.max(1), full_h / downscale.max(1));
        if width == 0 || height == 0 {
            bail!(
                "`image_downscale` = {downscale} is out of range for {full_w}×{full_h} images (allowed: 1 ..= {})",
                full_w.min(full_h)
            );
        }
        Ok(Self { full_w, full_h, width, height, downscale: downscale.max(1) })
    }
}

/// Where decoded frames come from and go: the cache file's frames if it holds
/// them, else a writer filling it (none without a cache folder); the lock is
/// held until the file is found or written (see `lock_path`).
struct FrameCache {
    cached: Option<std::vec::IntoIter<Frames>>,
    writer: Option<CacheWriter>,
    lock: Option<File>,
    from_cache: bool,
}

impl FrameCache {
    fn open(cache_dir: Option<&Path>, content_hash: &str, size: &ImageSize, lens: &[(u64, usize)]) -> Result<Self> {
        let (width, height) = (size.width, size.height);
        let cache_file = cache_dir.map(|d| cache_path(d, content_hash, width, height));
        if let Some(p) = &cache_file {
            bricklay_schema::files::refuse_non_regular(p)?;
        }
        let mut lock = match &cache_file {
            Some(p) => lock_cache(p)?,
            None => None,
        };
        let cached = cache_file.as_deref().and_then(|p| read_cache(p, content_hash, width, height, lens));
        if cached.is_some() {
            // A finished cache file is never written again (a new one replaces it by a rename).
            lock = None;
        } else if let (Some(p), Some(_)) = (&cache_file, &lock) {
            remove_stale_temporaries(p);
        }
        let from_cache = cached.is_some();
        let writer = match (&cache_file, from_cache) {
            (Some(path), false) => Some(CacheWriter::create(path, content_hash, width, height, lens.len())?),
            _ => None,
        };
        Ok(Self { cached: cached.map(|v| v.into_iter()), writer, lock, from_cache })
    }
}

/// Decodes a dataset's episodes: their inputs and actions normalised and
/// (`decode`: unless the cache holds them) their frames.
struct EpisodeDecoder<'a> {
    ds: &'a Dataset,
    norm: &'a Normaliser,
    size: ImageSize,
    decode: bool,
}

impl EpisodeDecoder<'_> {
    /// Every episode, in parallel a few at a time (in order, so the cache is
    /// the same), its frames from or into `cache`.
    fn all(&self, cache: &mut FrameCache) -> Result<Vec<EpisodeData>> {
        let ds = self.ds;
        let mut episodes = Vec::with_capacity(ds.episodes.len());
        // Decoding the paper preset takes minutes; the bar hides itself when stderr is not a terminal.
        let bar = indicatif::ProgressBar::new(ds.episodes.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(if cache.from_cache {
                "{elapsed_precise} [{bar:30}] {pos}/{len} episodes read (frames from the cache)"
            } else {
                "{elapsed_precise} [{bar:30}] {pos}/{len} episodes decoded, ETA {eta}"
            })
            .expect("a valid template")
            .progress_chars("=> "),
        );
        for chunk in ds.episodes.chunks(4 * rayon::current_num_threads()) {
            if crate::stop::requested() {
                // The cache writer's temporary file goes with it.
                bar.finish_and_clear();
                return Err(crate::stop::Interrupted { epoch: 0, last_checkpoint: None }.into());
            }
            bar.inc(chunk.len() as u64);
            let loaded: Vec<Result<(EpisodeData, Option<Vec<u8>>)>> = chunk.par_iter().map(|r| self.one(r)).collect();
            for one in loaded {
                let (mut episode, pixels) = one?;
                episode.pixels = match (pixels, cache.writer.as_mut(), cache.cached.as_mut()) {
                    (_, _, Some(it)) => it.next().expect("the cache holds every episode"),
                    (Some(px), Some(w), _) => {
                        // Replaced by the finished file's frames below.
                        w.episode(episode.episode_index, episode.len, &px)?;
                        Frames::Memory(Vec::new())
                    }
                    (Some(px), None, _) => Frames::Memory(px),
                    (None, _, None) => unreachable!("frames are decoded unless cached"),
                };
                episodes.push(episode);
            }
        }
        bar.finish_and_clear();
        if let Some(w) = cache.writer.take() {
            for (e, frames) in episodes.iter_mut().zip(w.finish()?) {
                e.pixels = frames;
            }
        }
        cache.lock = None;
        Ok(episodes)
    }

    /// One episode: its rows and (unless cached) its decoded frames.
    fn one(&self, row: &bricklay_schema::EpisodeRow) -> Result<(EpisodeData, Option<Vec<u8>>)> {
        let (ds, norm) = (self.ds, self.norm);
        let rows = ds.read_frames(row.episode_index)?;
        let f = &rows.frames;
        let len = f.len();
        let mut low_dim = Vec::with_capacity(len * LOW_DIM);
        let mut action_norm = Vec::with_capacity(len * 6);
        for t in 0..len {
            let q: Joints = std::array::from_fn(|j| f.state[t][j] as f64);
            let target = stored_pose(&f.target_pose[t]);
            let frame = RecordedFrame { wall_params: &f.wall_params[t], target_pose: &f.target_pose[t] };
            let state = State::new(&ds.meta.robot, norm, &q, &target, f.gripper[t] > 0.5);
            inputs::assemble(norm, &frame, &state, &mut low_dim);
            norm.action.apply(&f.action[t], &mut action_norm);
        }
        let pixels = if self.decode { Some(self.pixels(row.episode_index, len)?) } else { None };
        let episode = EpisodeData {
            episode_index: row.episode_index,
            task_index: row.task_index,
            len,
            low_dim,
            q: f.state.iter().flatten().copied().collect(),
            action: f.action.iter().flatten().copied().collect(),
            action_norm,
            pixels: Frames::Memory(Vec::new()),
            brick_index: row.brick_index,
            target_pose: std::array::from_fn(|i| f.target_pose.first().map_or(f64::NAN, |p| p[i] as f64)),
            gripper_closed: f.gripper.iter().map(|&g| g > 0.5).collect(),
        };
        Ok((episode, pixels))
    }

    /// The decoded RGB-D frames of episode `episode` (`len` frames) at the model's size.
    fn pixels(&self, episode: u64, len: usize) -> Result<Vec<u8>> {
        let ImageSize { full_w, full_h, width, height, downscale } = self.size;
        let rgb = self.ds.read_video(episode, RGB)?;
        let depth = self.ds.read_video(episode, DEPTH)?;
        if rgb.frames.len() != len || depth.frames.len() != len {
            bail!(
                "episode {episode}: {len} frames but {} RGB and {} depth video frames",
                rgb.frames.len(),
                depth.frames.len()
            );
        }
        if rgb.width as usize != full_w || rgb.height as usize != full_h {
            bail!("episode {episode}: video is {}×{}, camera says {full_w}×{full_h}", rgb.width, rgb.height);
        }
        let mut px = Vec::with_capacity(len * CHANNELS * width * height);
        for t in 0..len {
            frame_pixels(&rgb.frames[t], &depth.frames[t], full_w, downscale, &mut px);
        }
        Ok(px)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A loader that finds another process writing the cache (holding its lock)
    /// waits, then reads that process's finished file instead of decoding.
    #[test]
    fn a_second_loader_waits_for_the_cache_writer_and_reads_its_file() {
        let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/sample");
        let dir = tempfile::tempdir().unwrap();
        let decoded = TrainingData::load(&sample, 4, None).unwrap();
        let (hash, w, h) = (&decoded.content_hash, decoded.width, decoded.height);
        let path = cache_path(dir.path(), hash, w, h);
        // The first process: holds the lock and writes the cache.
        let lock = lock_cache(&path).unwrap().expect("this file system has advisory locks");
        let mut writer = CacheWriter::create(&path, hash, w, h, decoded.episodes.len()).unwrap();
        let second = std::thread::spawn({
            let (sample, dir) = (sample.clone(), dir.path().to_path_buf());
            move || TrainingData::load(&sample, 4, Some(&dir))
        });
        std::thread::sleep(std::time::Duration::from_millis(700));
        assert!(!second.is_finished(), "the second loader waits for the writer");
        let n = |e: &EpisodeData| e.len * CHANNELS * w * h;
        for e in &decoded.episodes {
            writer.episode(e.episode_index, e.len, &e.pixels.to_vec(n(e)).unwrap()).unwrap();
        }
        writer.finish().unwrap();
        drop(lock);
        let second = second.join().unwrap().unwrap();
        assert!(second.from_cache, "it reads the finished cache file");
        for (a, b) in decoded.episodes.iter().zip(&second.episodes) {
            assert_eq!(a.pixels.to_vec(n(a)).unwrap(), b.pixels.to_vec(n(b)).unwrap());
        }
        let names: Vec<String> =
            std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
        assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    }

    /// A temporary cache file left by a killed writer is removed by the next
    /// writer (which holds the lock, so nobody else is writing it).
    #[test]
    fn a_killed_writers_temporary_file_is_removed_by_the_next_writer() {
        let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/sample");
        let dir = tempfile::tempdir().unwrap();
        let hash = crate::integrity::Listed::read(&sample).unwrap().content_hash().to_string();
        let path = cache_path(dir.path(), &hash, 32, 18);
        let mut stale = path.as_os_str().to_owned();
        stale.push(".12345-0.tmp");
        std::fs::write(&stale, b"partial").unwrap();
        let data = TrainingData::load(&sample, 4, Some(dir.path())).unwrap();
        assert!(!data.from_cache && path.is_file());
        assert!(!Path::new(&stale).exists());
    }
}
