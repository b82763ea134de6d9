//! The generator: plan the tasks, record their episodes in parallel, write them in
//! order. The dataset is a pure function of (generator version, config, seed):
//! the same for any `--jobs`, after `--resume`, and when shards are merged.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use bricklay_schema::meta::{
    BrickDescription, BricklayMeta, FeasibilityReport, Generator, ShardInfo, TightDesign, TrialFailure, SCHEMA_VERSION,
};
use bricklay_schema::{bounded, paths};
use bricklay_schema::{paper_wall_parameters, DesignClassSpec, PartitionRule};
use bricklay_schema::{DatasetSpec, DatasetWriter, DesignClass, EpisodeInput, TaskRow, WriteSummary};
use bricklay_sim::lhs::sample_balanced;
use bricklay_sim::render::Renderer;
use bricklay_sim::wall::REQUIRED_CLEARANCE;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::GenerationConfig;
use crate::lock::{self, RunIdentity, RunLock, LOCK};
use crate::record::{PlannedTask, Recorder};

/// The program name and version recorded in every dataset.
pub fn generator() -> Generator {
    Generator { name: "bricklay dataset-gen".into(), version: env!("CARGO_PKG_VERSION").into() }
}

/// The tasks of a config in dataset order (train, val, test).
pub fn plan(config: &GenerationConfig) -> Vec<PlannedTask> {
    let sampled = sample_balanced(config.seed, config.tasks);
    let classes: Vec<DesignClass> = sampled.iter().map(|(c, _)| *c).collect();
    let splits = config.partition.assign(&classes);
    PartitionRule::order(&splits)
        .into_iter()
        .enumerate()
        .map(|(task_index, g)| {
            let (class, wall) = sampled[g];
            PlannedTask {
                task_index: task_index as u64,
                generation_index: g as u64,
                class,
                wall,
                split: splits[g],
                clearance: wall.clearance(),
            }
        })
        .collect()
}

/// The dataset spec of a config (all tasks, whatever the shard).
pub fn spec(config: &GenerationConfig, tasks: &[PlannedTask]) -> DatasetSpec {
    let robot = config.robot().expect("validated config");
    let meta = BricklayMeta {
        schema_version: SCHEMA_VERSION,
        dataset_version: config.dataset_version.clone(),
        generator: generator(),
        seed: config.seed,
        config: serde_json::to_value(config).expect("configs serialise"),
        robot,
        gripper: bricklay_sim::links::gripper(),
        brick: BrickDescription::default(),
        camera: config.scene.camera_description(config.image.width, config.image.height),
        tolerances: config.tolerances.clone(),
        wall_parameters: paper_wall_parameters(),
        design_classes: DesignClass::ALL.into_iter().map(DesignClassSpec::from).collect(),
        partition: config.partition,
        feasibility: FeasibilityReport::default(),
        shard: None,
        relabelled: Vec::new(),
    };
    DatasetSpec {
        name: config.name.clone(),
        license: config.license.clone(),
        robot_type: "abb_irb2600".into(),
        fps: config.fps,
        chunks_size: config.chunks_size,
        data_file_bytes: config.data_file_mb * 1_000_000,
        meta,
        depth_png16: config.image.depth_png16,
        tasks: tasks
            .iter()
            .map(|t| TaskRow {
                task_index: t.task_index,
                task: t.description(),
                design_class: t.class,
                split: t.split,
                params: t.wall.to_array(),
            })
            .collect(),
    }
}

/// The feasibility report of the given tasks and failures.
pub fn feasibility(
    config: &GenerationConfig,
    tasks: &[&PlannedTask],
    mut failures: Vec<TrialFailure>,
    written: u64,
) -> FeasibilityReport {
    failures.sort_by_key(|f| (f.task_index, f.trial));
    FeasibilityReport {
        tasks: tasks.len() as u64,
        trials_requested: (tasks.len() * config.trials_per_task) as u64,
        trials_written: written,
        failed_trials: failures,
        tight_designs: tasks
            .iter()
            .filter(|t| t.clearance.is_tighter_than(REQUIRED_CLEARANCE))
            .map(|t| TightDesign { task_index: t.task_index, min_gap_m: t.clearance.min_gap })
            .collect(),
    }
}

/// Which part of the tasks to generate: shard `index` of `count` takes a
/// contiguous range of tasks in dataset order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard's index, `0..count`.
    pub index: usize,
    /// The number of shards.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (k, n) = s.split_once('/').ok_or_else(|| format!("`{s}` is not k/n (e.g. 0/4)"))?;
        let (index, count): (usize, usize) = (
            k.trim().parse().map_err(|_| format!("shard index `{k}` is not a number"))?,
            n.trim().parse().map_err(|_| format!("shard count `{n}` is not a number"))?,
        );
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: the index must be in 0..{count}"));
        }
        Ok(Self { index, count })
    }
}

impl Shard {
    /// The dataset-order task range of this shard out of `tasks`.
    pub fn range(&self, tasks: usize) -> std::ops::Range<usize> {
        let r = self.info().task_range(tasks as u64);
        r.start as usize..r.end as usize
    }

    /// As recorded in a shard's `meta/bricklay.json`.
    pub fn info(&self) -> ShardInfo {
        ShardInfo { index: self.index as u64, count: self.count as u64 }
    }
}

/// How to run the generator.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The dataset folder.
    pub out: PathBuf,
    /// Worker threads (the output does not depend on it).
    pub jobs: usize,
    /// Generate only this shard of the tasks (join shards with `merge`).
    pub shard: Option<Shard>,
    /// Continue an interrupted run in `out` (same config, seed and shard only).
    pub resume: bool,
    /// Replace a non-empty `out`.
    pub force: bool,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Where the run report goes (outside the dataset's checksummed content).
    pub report: PathBuf,
    /// Set (by a signal handler) to stop cleanly: the tasks recorded so far are
    /// written, the folder is left resumable and [`Interrupted`] is returned.
    pub stop: Option<Arc<AtomicBool>>,
}

/// The run stopped on request ([`RunOptions::stop`]) before the dataset was
/// complete; the folder can be continued with `--resume`.
#[derive(Debug, thiserror::Error)]
#[error("{}: stopped after {episodes} of {total} episodes; the folder is left resumable", out.display())]
pub struct Interrupted {
    /// The dataset folder, left resumable.
    pub out: PathBuf,
    /// Episodes written before the stop.
    pub episodes: u64,
    /// Episodes the run was to write.
    pub total: u64,
}

/// Some tasks got no episode at all: the dataset would lack them.
#[derive(Debug, thiserror::Error)]
#[error(
    "{}: {} of {} tasks have no feasible trial, e.g. task {}: {}; a dataset needs every task (change the scene \
     layout or the trial settings); every failure is in the run report {}",
    out.display(), tasks.len(), of, tasks[0].0, tasks[0].1, report.display()
)]
pub struct EmptyTasks {
    /// The dataset folder.
    pub out: PathBuf,
    /// (task index, first failure reason)
    pub tasks: Vec<(u64, String)>,
    /// The number of tasks.
    pub of: usize,
    /// The run report, which lists every failure.
    pub report: PathBuf,
}

/// What a run did, also written as the run report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunReport {
    /// The dataset's name.
    pub dataset: String,
    /// The generator that wrote it (name and version).
    pub generator: Generator,
    /// The run's seed.
    pub seed: u64,
    /// The shard, `k/n`, if the run generated one.
    pub shard: Option<String>,
    /// Worker threads.
    pub jobs: usize,
    /// Episodes found already written when the run was resumed.
    pub resumed_episodes: u64,
    /// Tasks of the dataset (or shard).
    pub tasks: u64,
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// Trials that could not be produced.
    pub failures: u64,
    /// Those failures counted by cause ([`crate::record::failure_kind`]).
    pub failures_by_reason: BTreeMap<String, u64>,
    /// Designs whose bricks stand closer than the gripper's clearance.
    pub tight_designs: u64,
    /// Files written.
    pub files: u64,
    /// Bytes written.
    pub bytes: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Episodes per second.
    pub episodes_per_second: f64,
    /// Frames per second.
    pub frames_per_second: f64,
    /// Megabytes written per second.
    pub megabytes_per_second: f64,
    /// Every trial that could not be produced, and why.
    #[serde(default)]
    pub failed_trials: Vec<TrialFailure>,
}

#[derive(Debug, Serialize, Deserialize)]
struct TaskDone {
    task_done: u64,
    failures: Vec<TrialFailure>,
}

/// Whether `dir` exists with something in it.
pub fn non_empty(dir: &Path) -> Result<bool> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => Ok(entries.next().is_some()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e).with_context(|| format!("{}: cannot be read", dir.display())),
    }
}

/// What [`prepare_out`] found.
enum Prepared {
    /// A fresh folder, locked, with the run's identity recorded.
    Fresh(RunLock),
    /// An interrupted run of the same identity, locked.
    Resume(RunLock),
    /// The finished dataset of the same identity: nothing to do.
    Complete,
}

/// Check the output folder before anything is written, and take its lock: a
/// folder another process writes is refused; `--force` replaces anything else;
/// `--resume` continues only the run that was interrupted there (same
/// generator, config, seed and shard), and finds a finished dataset of that
/// run complete.
fn prepare_out(out: &Path, resume: bool, force: bool, identity: &RunIdentity) -> Result<Prepared> {
    if non_empty(out)? {
        if let Some(pid) = lock::held_by_other(out)? {
            let who = if pid == 0 { "another process".to_string() } else { format!("another process (pid {pid})") };
            bail!("{}: {who} is writing this folder; wait for it to finish or stop it", out.display());
        }
        if !resume && !force {
            bail!(
                "{}: exists and is not empty; pass --resume to continue an interrupted run or --force to replace it",
                out.display()
            );
        }
        if !resume {
            std::fs::remove_dir_all(out).with_context(|| format!("{}: cannot be removed", out.display()))?;
        } else if out.join(LOCK).is_file() {
            let (lock, started) = RunLock::acquire(out)?;
            match started {
                Some(started) => lock::check_same_run(out, &started, identity, "the interrupted run")?,
                None => bail!(
                    "{}: has an interrupted run whose config and seed were not recorded; pass --force to start over",
                    out.display()
                ),
            }
            let mut lock = lock;
            lock.record(Some(identity))?;
            return Ok(Prepared::Resume(lock));
        } else if out.join(paths::CHECKSUMS).is_file() && !out.join(paths::JOURNAL).exists() {
            let ds = bricklay_schema::Dataset::open(out)?;
            let finished = RunIdentity {
                generator: format!("{} {}", ds.meta.generator.name, ds.meta.generator.version),
                shard: ds.meta.shard.map(|s| s.to_string()),
                config: ds.meta.config.clone(),
            };
            lock::check_same_run(out, &finished, identity, "the finished dataset")?;
            return Ok(Prepared::Complete);
        } else {
            bail!(
                "{}: is not an interrupted dataset-gen run (no {LOCK}); choose another --out, or pass --force \
                 (without --resume) to replace it",
                out.display()
            );
        }
    }
    let (mut lock, _) = RunLock::acquire(out)?;
    lock.record(Some(identity))?;
    Ok(Prepared::Fresh(lock))
}

/// The identity of a run: what its dataset is a function of.
pub fn identity(config: &GenerationConfig, shard: Option<Shard>) -> RunIdentity {
    let g = generator();
    RunIdentity {
        generator: format!("{} {}", g.name, g.version),
        shard: shard.filter(|s| s.count > 1).map(|s| format!("{}/{}", s.index, s.count)),
        config: serde_json::to_value(config).expect("configs serialise"),
    }
}

/// Refuse a report path that cannot be written, before hours of generation.
fn check_writable(path: &Path) -> Result<()> {
    let tmp = bricklay_schema::paths::temporary(path);
    std::fs::write(&tmp, b"")
        .map_err(|e| anyhow::anyhow!("{}: cannot be written: {}", path.display(), bounded::io_reason(&e)))?;
    std::fs::remove_file(&tmp).ok();
    Ok(())
}

pub(crate) fn progress_bar(total: u64, shown: bool) -> indicatif::ProgressBar {
    if !shown {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} episodes  {per_sec}  ETA {eta}  {msg}",
        )
        .expect("valid template"),
    );
    bar
}

/// Record every trial of one task; failures are returned, not raised. `None`
/// if `stop` was set before the task was complete.
fn record_task(
    recorder: &Recorder,
    task: &PlannedTask,
    trials: usize,
    skip: &BTreeSet<u32>,
    stop: Option<&AtomicBool>,
) -> Option<(Vec<EpisodeInput>, Vec<TrialFailure>)> {
    let mut renderer = Renderer::new(recorder.camera.intrinsics.width, recorder.camera.intrinsics.height);
    let mut episodes = Vec::new();
    let mut failures = Vec::new();
    for k in 0..trials {
        if skip.contains(&(k as u32)) {
            continue;
        }
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            return None;
        }
        match recorder.record(task, k, &mut renderer) {
            Ok(ep) => episodes.push(ep),
            Err(f) => failures.push(f),
        }
    }
    Some((episodes, failures))
}

/// A dataset is written at `out` (which may be an earlier dataset that
/// `--force` replaces) but never inside another one: `out`'s folder, and every
/// folder above it, must not hold a dataset, wherever links lead.
pub fn refuse_inside_another_dataset(out: &Path) -> Result<()> {
    if std::fs::symlink_metadata(out).is_ok_and(|m| m.file_type().is_symlink()) && std::fs::metadata(out).is_err() {
        let target = std::fs::read_link(out).map(|t| t.display().to_string()).unwrap_or_default();
        bail!("{}: is a symbolic link to nothing ({target}); remove it, or point it at a folder", out.display());
    }
    let absolute = if out.is_absolute() { out.to_path_buf() } else { std::env::current_dir()?.join(out) };
    if let Some(parent) = absolute.parent() {
        if let Some(ds) = bricklay_schema::files::dataset_containing(parent) {
            bail!(
                "{}: lies inside the dataset {}; write a dataset beside it, not inside it",
                out.display(),
                ds.display()
            );
        }
    }
    Ok(())
}

/// Generate (a shard of) the dataset of `config` into `opts.out`.
pub fn run(config: &GenerationConfig, opts: &RunOptions) -> Result<RunReport> {
    check_options(config, opts)?;
    let identity = identity(config, opts.shard);
    let lock = match prepare_out(&opts.out, opts.resume, opts.force, &identity)? {
        Prepared::Fresh(lock) | Prepared::Resume(lock) => lock,
        Prepared::Complete => return complete_report(config, opts),
    };
    let start = Instant::now();
    let tasks = plan(config);
    let range = opts.shard.map(|s| s.range(tasks.len())).unwrap_or(0..tasks.len());
    let mine: Vec<&PlannedTask> = tasks[range].iter().collect();
    let mut spec = spec(config, &tasks);
    spec.meta.shard = opts.shard.filter(|s| s.count > 1).map(|s| s.info());
    // A folder with a lock but no journal was stopped before its first episode.
    let (mut writer, notes) = if opts.resume {
        DatasetWriter::resume(&opts.out, spec)?
    } else {
        (DatasetWriter::create(&opts.out, spec)?, vec![])
    };
    let journal = Journal::read(&writer, notes)?;
    let resumed_episodes = writer.episodes_written();
    let failures = match record(config, opts, &mine, &journal, &mut writer) {
        Ok(failures) => failures,
        Err(e) => {
            drop(writer);
            drop(lock); // released, left in place: it records the run for --resume
            return Err(e);
        }
    };
    let report = feasibility(config, &mine, failures, writer.episodes_written());
    let run = Summary { config, opts, tasks: mine.len() as u64, resumed_episodes, start };
    let with_episodes: BTreeSet<u64> = writer.episodes().iter().map(|e| e.task_index).collect();
    let empty_tasks: Vec<(u64, String)> = mine
        .iter()
        .filter(|t| !with_episodes.contains(&t.task_index))
        .map(|t| {
            let why = report.failed_trials.iter().find(|f| f.task_index == t.task_index);
            (t.task_index, why.map(|f| f.reason.clone()).unwrap_or_else(|| "no trial recorded".into()))
        })
        .collect();
    if !empty_tasks.is_empty() {
        let frames = writer.episodes().iter().map(|e| e.length).sum();
        let partial = WriteSummary { episodes: writer.episodes_written(), frames, files: 0, bytes: 0 };
        write_report(&opts.report, &run.report(&report, &partial, false))?;
        return Err(EmptyTasks {
            out: opts.out.clone(),
            tasks: empty_tasks,
            of: mine.len(),
            report: opts.report.clone(),
        }
        .into());
    }
    writer.meta_mut().feasibility = report.clone();
    let summary = writer.finish()?;
    lock.release()?;
    let out = run.report(&report, &summary, true);
    write_report(&opts.report, &out)?;
    Ok(out)
}

/// Refuse options that cannot run: an invalid config, an output inside another
/// dataset, a worker count out of range, more shards than tasks, a report that
/// cannot be written.
fn check_options(config: &GenerationConfig, opts: &RunOptions) -> Result<()> {
    config.validate()?;
    refuse_inside_another_dataset(&opts.out)?;
    if opts.jobs == 0 {
        bail!("--jobs 0: need at least one worker thread");
    }
    let most = bricklay_schema::cli::max_threads();
    if opts.jobs > most {
        bail!(
            "--jobs {}: at most {most} worker threads ({} per core of this machine, at least 16); \
             more only queue behind each other",
            opts.jobs,
            bricklay_schema::cli::MAX_THREADS_PER_CORE
        );
    }
    if let Some(s) = opts.shard {
        if s.count > config.tasks {
            bail!(
                "--shard {}/{}: {} tasks cannot fill {} shards (each needs a task); use at most {} shards",
                s.index,
                s.count,
                config.tasks,
                s.count,
                config.tasks
            );
        }
    }
    check_writable(&opts.report)
}

/// What a resumed folder's journal says: the tasks finished, their failed
/// trials, and the trials of unfinished tasks already written (kept; the
/// task's other trials are recorded again).
struct Journal {
    done: BTreeSet<u64>,
    failures: Vec<TrialFailure>,
    partial: BTreeMap<u64, BTreeSet<u32>>,
}

impl Journal {
    fn read(writer: &DatasetWriter, notes: Vec<serde_json::Value>) -> Result<Self> {
        let mut done: BTreeSet<u64> = BTreeSet::new();
        let mut failures: Vec<TrialFailure> = Vec::new();
        for n in notes {
            let note: TaskDone =
                serde_json::from_value(n).context("the dataset's journal has a note this version does not know")?;
            done.insert(note.task_done);
            failures.extend(note.failures);
        }
        let mut partial: BTreeMap<u64, BTreeSet<u32>> = BTreeMap::new();
        for e in writer.episodes() {
            if !done.contains(&e.task_index) {
                partial.entry(e.task_index).or_default().insert(e.brick_index);
            }
        }
        Ok(Self { done, failures, partial })
    }
}

/// Record the tasks of `mine` the journal has not finished, in parallel a
/// window at a time, and write them in order; every failed trial so far.
/// A stop request ends it with [`Interrupted`] once the tasks recorded are written.
fn record(
    config: &GenerationConfig,
    opts: &RunOptions,
    mine: &[&PlannedTask],
    journal: &Journal,
    writer: &mut DatasetWriter,
) -> Result<Vec<TrialFailure>> {
    let mut failures = journal.failures.clone();
    let todo: Vec<&PlannedTask> = mine.iter().copied().filter(|t| !journal.done.contains(&t.task_index)).collect();
    let recorder = Recorder::new(config);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(opts.jobs).build().context("starting worker threads")?;
    let bar = progress_bar((mine.len() * config.trials_per_task) as u64, opts.progress);
    bar.set_position(
        (journal.done.len() * config.trials_per_task) as u64
            + journal.partial.values().map(|s| s.len() as u64).sum::<u64>(),
    );
    let window = (opts.jobs * 4).max(1);
    let empty = BTreeSet::new();
    let stop = opts.stop.as_deref();
    for chunk in todo.chunks(window) {
        let results: Vec<Option<(Vec<EpisodeInput>, Vec<TrialFailure>)>> = pool.install(|| {
            chunk
                .par_iter()
                .map(|t| {
                    let skip = journal.partial.get(&t.task_index).unwrap_or(&empty);
                    record_task(&recorder, t, config.trials_per_task, skip, stop)
                })
                .collect()
        });
        // Tasks are written in order, up to the first one a stop interrupted.
        let interrupted = results.iter().any(Option::is_none);
        for (task, result) in chunk.iter().zip(results) {
            let Some((episodes, task_failures)) = result else { break };
            for ep in episodes {
                writer.add_episode(ep)?;
                bar.inc(1);
            }
            bar.inc(task_failures.len() as u64);
            writer.add_note(serde_json::to_value(TaskDone {
                task_done: task.task_index,
                failures: task_failures.clone(),
            })?)?;
            failures.extend(task_failures);
        }
        bar.set_message(format!("{} failed", failures.len()));
        if interrupted || stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            bar.finish_and_clear();
            return Err(Interrupted {
                out: opts.out.clone(),
                episodes: writer.episodes_written(),
                total: (mine.len() * config.trials_per_task) as u64,
            }
            .into());
        }
    }
    bar.finish_and_clear();
    Ok(failures)
}

/// What a run's report says besides what was written.
struct Summary<'a> {
    config: &'a GenerationConfig,
    opts: &'a RunOptions,
    tasks: u64,
    resumed_episodes: u64,
    start: Instant,
}

impl Summary<'_> {
    /// The run report of `written` (`rates`: with the throughput figures, for a
    /// finished dataset).
    fn report(&self, feasibility: &FeasibilityReport, written: &WriteSummary, rates: bool) -> RunReport {
        let mut by_reason = BTreeMap::new();
        for f in &feasibility.failed_trials {
            let kind = f.reason.split(':').next().unwrap_or("other").to_string();
            *by_reason.entry(kind).or_insert(0) += 1;
        }
        let seconds = self.start.elapsed().as_secs_f64();
        let per_second = |n: f64| if rates { n / seconds } else { 0.0 };
        RunReport {
            dataset: self.opts.out.display().to_string(),
            generator: generator(),
            seed: self.config.seed,
            shard: self.opts.shard.map(|s| format!("{}/{}", s.index, s.count)),
            jobs: self.opts.jobs,
            resumed_episodes: self.resumed_episodes,
            tasks: self.tasks,
            episodes: written.episodes,
            frames: written.frames,
            failures: feasibility.failed_trials.len() as u64,
            failures_by_reason: by_reason,
            tight_designs: feasibility.tight_designs.len() as u64,
            files: written.files,
            bytes: written.bytes,
            seconds,
            episodes_per_second: per_second(written.episodes as f64),
            frames_per_second: per_second(written.frames as f64),
            megabytes_per_second: per_second(written.bytes as f64 / 1e6),
            failed_trials: feasibility.failed_trials.clone(),
        }
    }
}

/// The report of a `--resume` that found the dataset already complete.
fn complete_report(config: &GenerationConfig, opts: &RunOptions) -> Result<RunReport> {
    let ds = bricklay_schema::Dataset::open(&opts.out)?;
    let sums = bounded::read_regular_text(&opts.out.join(paths::CHECKSUMS), bounded::MAX_JSON_BYTES)?;
    // SHA256SUMS itself, then every file it lists (as a run's write summary counts them).
    let mut bytes = sums.len() as u64;
    let mut files = 1;
    for (rel, _) in bricklay_schema::checksums::parse(&sums).map_err(|e| anyhow::anyhow!("{e}"))? {
        bytes += std::fs::metadata(opts.out.join(rel)).map(|m| m.len()).unwrap_or(0);
        files += 1;
    }
    let failed = ds.meta.feasibility.failed_trials.clone();
    let mut by_reason = BTreeMap::new();
    for f in &failed {
        *by_reason.entry(f.reason.split(':').next().unwrap_or("other").to_string()).or_insert(0) += 1;
    }
    let run = RunReport {
        dataset: opts.out.display().to_string(),
        generator: generator(),
        seed: config.seed,
        shard: opts.shard.map(|s| format!("{}/{}", s.index, s.count)),
        jobs: opts.jobs,
        resumed_episodes: ds.info.total_episodes,
        tasks: ds.meta.feasibility.tasks,
        episodes: ds.info.total_episodes,
        frames: ds.info.total_frames,
        failures: failed.len() as u64,
        failures_by_reason: by_reason,
        tight_designs: ds.meta.feasibility.tight_designs.len() as u64,
        files,
        bytes,
        seconds: 0.0,
        episodes_per_second: 0.0,
        frames_per_second: 0.0,
        megabytes_per_second: 0.0,
        failed_trials: failed,
    };
    write_report(&opts.report, &run)?;
    Ok(run)
}

/// Write a run report atomically.
pub fn write_report(path: &Path, report: &RunReport) -> Result<()> {
    let mut text = serde_json::to_string_pretty(report)?;
    text.push('\n');
    Ok(bricklay_schema::files::write_atomic(path, text)?)
}

/// The default run report path: beside the dataset folder, `<name>.run.json`.
pub fn default_report_path(out: &Path) -> PathBuf {
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
    out.with_file_name(format!("{name}.run.json"))
}

#[cfg(test)]
mod tests {
    use bricklay_schema::depth_image::decode_png16;
    use bricklay_schema::video::decode;

    use bricklay_sim::render::Renderer;

    use super::*;
    use crate::config::Preset;

    #[test]
    fn lossless_depth_is_the_renderers_depth_rounded_to_millimetres() {
        let mut config = Preset::Tiny.config();
        config.image.depth_png16 = true;
        let task = &plan(&config)[0];
        let recorder = Recorder::new(&config);
        let (w, h) = (config.image.width, config.image.height);
        let mut renderer = Renderer::new(w, h);
        let ep = recorder.record(task, 3, &mut renderer).unwrap();
        let images = ep.depth_mm.as_ref().expect("depth images are on");
        assert_eq!(images.frames(), ep.frames.len());
        // The renderer still holds the last frame's depth (m, f32).
        let last = decode_png16(images.pngs.last().unwrap(), w, h).unwrap();
        let mut hits = 0;
        for (&mm, &z) in last.iter().zip(renderer.depth()) {
            if z.is_finite() {
                assert!((mm as f64 / 1000.0 - z as f64).abs() <= 0.0005 + 1e-7, "z = {z} m stored as {mm} mm");
                hits += 1;
            } else {
                assert_eq!(mm, 0, "no hit must be stored as 0");
            }
        }
        assert!(hits > (w * h) as usize / 2, "the scene fills the view");
        // Every frame: the GIF's 8-bit code is the PNG's depth quantised, up to one
        // step (the millimetre rounding can cross a code boundary).
        let limits = bricklay_schema::video::DecodeLimits { width: w, height: h, max_frames: ep.frames.len() as u64 };
        let gif = decode(&ep.depth.bytes, &limits).unwrap();
        for (png, frame) in images.pngs.iter().zip(&gif.frames) {
            let mm = decode_png16(png, w, h).unwrap();
            for (&v, px) in mm.iter().zip(frame.chunks_exact(3)) {
                let q = &recorder.depth;
                let at_edge = |edge_m: f64| (v as f64 - edge_m * 1000.0).abs() <= 1.0;
                if at_edge(q.near_m) || at_edge(q.far_m) {
                    continue; // the rounding may cross the GIF's window
                }
                let code = recorder.depth.encode(v as f64 / 1000.0) as i32;
                assert!((code - px[0] as i32).abs() <= 1, "{v} mm is code {code}, the GIF has {}", px[0]);
            }
        }
        // Off: no depth images, the same GIFs.
        config.image.depth_png16 = false;
        let plain = Recorder::new(&config).record(task, 3, &mut renderer).unwrap();
        assert!(plain.depth_mm.is_none());
        assert_eq!(plain.depth.bytes, ep.depth.bytes);
        assert_eq!(plain.rgb.bytes, ep.rgb.bytes);
    }
}
