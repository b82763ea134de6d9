//! The generator: plan the tasks, record their episodes in parallel, write them in
//! order. The dataset is a pure function of (generator version, config, seed):
//! the same for any `--jobs`, after `--resume`, and when shards are merged.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use bricklay_schema::design::{paper_wall_parameters, DesignClassSpec, PartitionRule};
use bricklay_schema::meta::{
    BrickDescription, BricklayMeta, FeasibilityReport, Generator, TightDesign, TrialFailure, SCHEMA_VERSION,
};
use bricklay_schema::{DatasetSpec, DatasetWriter, DesignClass, EpisodeInput, TaskRow};
use bricklay_sim::lhs::sample_balanced;
use bricklay_sim::render::Renderer;
use bricklay_sim::wall::REQUIRED_CLEARANCE;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::GenerationConfig;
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
    pub index: usize,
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
        (self.index * tasks / self.count)..((self.index + 1) * tasks / self.count)
    }
}

/// How to run the generator.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out: PathBuf,
    pub jobs: usize,
    pub shard: Option<Shard>,
    pub resume: bool,
    pub force: bool,
    pub progress: bool,
    /// Where the run report goes (outside the dataset's checksummed content).
    pub report: PathBuf,
}

/// What a run did, also written as the run report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunReport {
    pub dataset: String,
    pub generator: Generator,
    pub seed: u64,
    pub shard: Option<String>,
    pub jobs: usize,
    pub resumed_episodes: u64,
    pub tasks: u64,
    pub episodes: u64,
    pub frames: u64,
    pub failures: u64,
    pub failures_by_reason: BTreeMap<String, u64>,
    pub tight_designs: u64,
    pub files: u64,
    pub bytes: u64,
    pub seconds: f64,
    pub episodes_per_second: f64,
    pub frames_per_second: f64,
    pub megabytes_per_second: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct TaskDone {
    task_done: u64,
    failures: Vec<TrialFailure>,
}

/// Check the output folder before anything is written.
pub fn prepare_out(out: &Path, resume: bool, force: bool) -> Result<()> {
    if out.exists() {
        let non_empty =
            std::fs::read_dir(out).with_context(|| format!("{}: cannot be read", out.display()))?.next().is_some();
        if non_empty && !resume && !force {
            bail!(
                "{}: exists and is not empty; pass --resume to continue an interrupted run or --force to replace it",
                out.display()
            );
        }
        if non_empty && force && !resume {
            std::fs::remove_dir_all(out).with_context(|| format!("{}: cannot be removed", out.display()))?;
        }
    }
    Ok(())
}

fn progress_bar(total: u64, shown: bool) -> indicatif::ProgressBar {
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

/// Record every trial of one task; failures are returned, not raised.
fn record_task(
    recorder: &Recorder,
    task: &PlannedTask,
    trials: usize,
    skip: &BTreeSet<u32>,
) -> (Vec<EpisodeInput>, Vec<TrialFailure>) {
    let mut renderer = Renderer::new(recorder.camera.intrinsics.width, recorder.camera.intrinsics.height);
    let mut episodes = Vec::new();
    let mut failures = Vec::new();
    for k in 0..trials {
        if skip.contains(&(k as u32)) {
            continue;
        }
        match recorder.record(task, k, &mut renderer) {
            Ok(ep) => episodes.push(ep),
            Err(f) => failures.push(f),
        }
    }
    (episodes, failures)
}

/// Generate (a shard of) the dataset of `config` into `opts.out`.
pub fn run(config: &GenerationConfig, opts: &RunOptions) -> Result<RunReport> {
    config.validate()?;
    if opts.jobs == 0 {
        bail!("--jobs 0: need at least one worker thread");
    }
    prepare_out(&opts.out, opts.resume, opts.force)?;
    let start = Instant::now();
    let tasks = plan(config);
    let range = opts.shard.map(|s| s.range(tasks.len())).unwrap_or(0..tasks.len());
    let mine: Vec<&PlannedTask> = tasks[range].iter().collect();
    let spec = spec(config, &tasks);
    let (mut writer, notes) = if opts.resume {
        DatasetWriter::resume(&opts.out, spec)?
    } else {
        (DatasetWriter::create(&opts.out, spec)?, vec![])
    };
    let resumed_episodes = writer.episodes_written();
    let mut done: BTreeSet<u64> = BTreeSet::new();
    let mut failures: Vec<TrialFailure> = Vec::new();
    for n in notes {
        let note: TaskDone =
            serde_json::from_value(n).context("the dataset's journal has a note this version does not know")?;
        done.insert(note.task_done);
        failures.extend(note.failures);
    }
    // Episodes of a task that was interrupted part-way are kept; its other
    // trials are recorded again.
    let mut partial: BTreeMap<u64, BTreeSet<u32>> = BTreeMap::new();
    for e in writer.episodes() {
        if !done.contains(&e.task_index) {
            partial.entry(e.task_index).or_default().insert(e.brick_index);
        }
    }
    let todo: Vec<&PlannedTask> = mine.iter().copied().filter(|t| !done.contains(&t.task_index)).collect();

    let recorder = Recorder::new(config);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(opts.jobs).build().context("starting worker threads")?;
    let bar = progress_bar((mine.len() * config.trials_per_task) as u64, opts.progress);
    bar.set_position(
        (done.len() * config.trials_per_task) as u64 + partial.values().map(|s| s.len() as u64).sum::<u64>(),
    );
    let window = (opts.jobs * 4).max(1);
    let empty = BTreeSet::new();
    for chunk in todo.chunks(window) {
        let results: Vec<(Vec<EpisodeInput>, Vec<TrialFailure>)> = pool.install(|| {
            chunk
                .par_iter()
                .map(|t| {
                    record_task(&recorder, t, config.trials_per_task, partial.get(&t.task_index).unwrap_or(&empty))
                })
                .collect()
        });
        for (task, (episodes, task_failures)) in chunk.iter().zip(results) {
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
    }
    bar.finish_and_clear();
    let written = writer.episodes_written();
    let report = feasibility(config, &mine, failures, written);
    let mut by_reason = BTreeMap::new();
    for f in &report.failed_trials {
        let kind = f.reason.split(':').next().unwrap_or("other").to_string();
        *by_reason.entry(kind).or_insert(0) += 1;
    }
    let failures = report.failed_trials.len() as u64;
    let tight = report.tight_designs.len() as u64;
    writer.meta_mut().feasibility = report;
    let summary = writer.finish()?;
    let seconds = start.elapsed().as_secs_f64();
    let run = RunReport {
        dataset: opts.out.display().to_string(),
        generator: generator(),
        seed: config.seed,
        shard: opts.shard.map(|s| format!("{}/{}", s.index, s.count)),
        jobs: opts.jobs,
        resumed_episodes,
        tasks: mine.len() as u64,
        episodes: summary.episodes,
        frames: summary.frames,
        failures,
        failures_by_reason: by_reason,
        tight_designs: tight,
        files: summary.files,
        bytes: summary.bytes,
        seconds,
        episodes_per_second: summary.episodes as f64 / seconds,
        frames_per_second: summary.frames as f64 / seconds,
        megabytes_per_second: summary.bytes as f64 / 1e6 / seconds,
    };
    write_report(&opts.report, &run)?;
    Ok(run)
}

/// Write a run report atomically.
pub fn write_report(path: &Path, report: &RunReport) -> Result<()> {
    let tmp = bricklay_schema::paths::temporary(path);
    let mut text = serde_json::to_string_pretty(report)?;
    text.push('\n');
    std::fs::write(&tmp, text).with_context(|| format!("{}: cannot be written", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot be written", path.display()))?;
    Ok(())
}

/// The default run report path: beside the dataset folder, `<name>.run.json`.
pub fn default_report_path(out: &Path) -> PathBuf {
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
    out.with_file_name(format!("{name}.run.json"))
}
