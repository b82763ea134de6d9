//! `relabel`: one round of DAgger (Ross, Gordon and Bagnell, 2011) with the
//! planner as the expert. A policy's closed-loop rollouts in a dataset (the
//! states it visited, [`bricklay_schema::visited`], written by `trainer eval
//! --record-states`) become new episodes of a child dataset: each visited state
//! labelled with the expert's corrective increment from that state
//! ([`bricklay_sim::trial::expert`]) and rendered as the camera saw it.
//!
//! The child holds the parent's episodes as they are (frames and videos
//! re-fed, not re-encoded) and, after each task's own, the relabelled episodes
//! of that task, one per rollout, in the order of the parent episodes they
//! started from. Its `meta/bricklay.json` records the round (the parent's
//! round + 1), the parent's `dataset_version` and content hash, the
//! checkpoint's and the states file's SHA-256, which episodes the round added
//! (earlier rounds' lists renumbered), and every state the expert could not
//! recover from — that state ends its rollout's episode, so nothing after it
//! is labelled, and nothing is dropped silently. Its `dataset_version` is the
//! parent's with the minor version raised by one.
//!
//! Only states of training and validation tasks are taken: a test task's walls
//! must stay unseen, so states from one are refused, naming the task.
//!
//! Labels and frames are a pure function of (parent, states), so two runs
//! write byte-identical children, whatever the thread count.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::kinematics::{tcp_pose, to_xyz_quat, Joints};
use bricklay_schema::meta::{RelabelRound, UnrecoverableState};
use bricklay_schema::visited::{self, Stage, VisitedState};
use bricklay_schema::{Dataset, DatasetWriter, EpisodeFrames, EpisodeInput, EpisodeOutcome, Split, WriteSummary};
use bricklay_sim::collision::CollisionWorld;
use bricklay_sim::render::Renderer;
use bricklay_sim::snapshot::BrickState;
use bricklay_sim::trial::expert::{self, Expert};
use bricklay_sim::trial::run_trial;
use bricklay_sim::wall::BrickPose;
use nalgebra::{Isometry3, Translation3};
use rayon::prelude::*;

use crate::config::GenerationConfig;
use crate::generate::{plan, progress_bar, spec};
use crate::merge::{refeed, refuse_taken_output, verify_shard, write_staged};
use crate::record::{PlannedTask, Recorder};

/// The widest column radius (mm): the grasp rule's reach, half a brick's
/// length, beyond which a finger is no longer over the brick.
pub const MAX_COLUMN_RADIUS_MM: f64 = 115.0;

/// The most worker threads a relabelling starts.
pub const MAX_JOBS: usize = 1024;

/// What to relabel into where.
#[derive(Debug, Clone)]
pub struct RelabelOptions {
    /// The visited-states file.
    pub states: PathBuf,
    /// The dataset the rollouts ran in.
    pub dataset: PathBuf,
    /// The child dataset's folder (must not exist or be empty).
    pub out: PathBuf,
    /// Worker threads (the output does not depend on it).
    pub jobs: usize,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// The expert's column radius (mm; [`expert::COLUMN_RADIUS_M`] by default).
    pub column_radius_mm: f64,
}

/// What a round did.
#[derive(Debug, Clone, PartialEq)]
pub struct RelabelSummary {
    /// The child's round.
    pub round: u64,
    /// Rollouts read.
    pub rollouts: usize,
    /// Visited states read.
    pub states: u64,
    /// States labelled (frames of the new episodes).
    pub labelled: u64,
    /// States the expert could not recover from.
    pub unrecoverable: usize,
    /// What the writer wrote.
    pub written: WriteSummary,
}

/// One rollout, labelled.
struct Relabelled {
    parent_episode: u64,
    episode: Option<EpisodeInput>,
    unrecoverable: Option<UnrecoverableState>,
}

/// Runs one round (module docs).
pub fn relabel(opts: &RelabelOptions) -> Result<RelabelSummary> {
    if !(1..=MAX_JOBS).contains(&opts.jobs) {
        bail!("--jobs {}: allowed 1 ..= {MAX_JOBS}", opts.jobs);
    }
    if !(1.0..=MAX_COLUMN_RADIUS_MM).contains(&opts.column_radius_mm) {
        bail!("--column-radius-mm {}: allowed 1 ..= {MAX_COLUMN_RADIUS_MM}", opts.column_radius_mm);
    }
    refuse_taken_output(&opts.out)?;
    verify_shard(&opts.dataset, "relabelled (the child is re-signed)")?;
    let parent = Dataset::open(&opts.dataset)?;
    if parent.meta.shard.is_some() {
        bail!("{}: is one shard of a sharded run; merge the shards first", opts.dataset.display());
    }
    let content_hash = parent.content_hash()?;
    let (header, states) = visited::read(&opts.states)?;
    let states_sha256 = bricklay_schema::checksums::sha256_file(&opts.states)?;
    if header.dataset_content_hash != content_hash {
        bail!(
            "{}: the states were visited in a dataset with content hash {}; {} has {content_hash}; relabel them \
             against the dataset they were recorded in",
            opts.states.display(),
            header.dataset_content_hash,
            opts.dataset.display()
        );
    }
    check_rollouts(&parent, &opts.states, &header, &states)?;
    let config: GenerationConfig = serde_json::from_value(parent.meta.config.clone()).with_context(|| {
        format!("{}: meta/bricklay.json has a config this version cannot read", opts.dataset.display())
    })?;
    let tasks = plan(&config);
    let recorder = Recorder::new(&config);
    let done = relabel_all(opts, &recorder, &tasks, &states)?;
    let round = parent.meta.relabelled.last().map_or(0, |r| r.round).checked_add(1).with_context(|| {
        format!("{}: meta/bricklay.json: its last relabelling round is the largest there is", opts.dataset.display())
    })?;
    let labelled: u64 = done.iter().filter_map(|r| r.episode.as_ref()).map(|e| e.frames.len() as u64).sum();
    let unrecoverable: Vec<UnrecoverableState> = done.iter().filter_map(|r| r.unrecoverable.clone()).collect();
    let this_round = RelabelRound {
        round,
        parent_dataset_version: parent.meta.dataset_version.clone(),
        parent_content_hash: content_hash,
        checkpoint_sha256: header.checkpoint_sha256.clone(),
        states_sha256,
        policy: header.policy.clone(),
        split: header.split.clone(),
        setting: header.setting.clone(),
        column_radius_mm: opts.column_radius_mm,
        episodes: Vec::new(),
        states: states.len() as u64,
        unrecoverable: unrecoverable.clone(),
    };
    let count = done.len();
    let written =
        write_staged(&opts.out, "relabel", |staging| write_child(staging, &parent, &config, &tasks, done, this_round))?;
    Ok(RelabelSummary {
        round,
        rollouts: count,
        states: states.len() as u64,
        labelled,
        unrecoverable: unrecoverable.len(),
        written,
    })
}

/// Every rollout of `states` labelled and rendered on `opts.jobs` threads, in
/// the order of the file.
fn relabel_all(
    opts: &RelabelOptions,
    recorder: &Recorder,
    tasks: &[PlannedTask],
    states: &[VisitedState],
) -> Result<Vec<Relabelled>> {
    let rollouts: Vec<&[VisitedState]> = visited::rollouts(states).collect();
    let bar = progress_bar(rollouts.len() as u64, opts.progress);
    bar.set_message("rollouts relabelled");
    let pool =
        rayon::ThreadPoolBuilder::new().num_threads(opts.jobs.max(1)).build().context("starting worker threads")?;
    let (w, h) = (recorder.camera.intrinsics.width, recorder.camera.intrinsics.height);
    let done: Vec<Result<Relabelled>> = pool.install(|| {
        rollouts
            .par_iter()
            .map_init(
                || Renderer::new(w, h),
                |renderer, rollout| {
                    let out = relabel_rollout(recorder, tasks, rollout, opts.column_radius_mm / 1e3, renderer);
                    bar.inc(1);
                    out
                },
            )
            .collect()
    });
    bar.finish_and_clear();
    done.into_iter().collect()
}

/// Each rollout names an episode of `parent` with the same task and brick, in
/// a training or validation task of the header's split, has at most as many
/// states as that episode has frames (a rollout takes at most its length − 1
/// steps), and keeps the joints within the robot's limits.
fn check_rollouts(
    parent: &Dataset,
    path: &Path,
    header: &visited::VisitedHeader,
    states: &[VisitedState],
) -> Result<()> {
    if states.is_empty() {
        bail!("{}: holds no visited states", path.display());
    }
    check_joint_limits(parent, path, states)?;
    for rollout in visited::rollouts(states) {
        let first = &rollout[0];
        let row = parent.episode(first.episode_index).map_err(|_| {
            anyhow::anyhow!(
                "{}: episode_index {} is not an episode of the dataset (it has {})",
                path.display(),
                first.episode_index,
                parent.episodes.len()
            )
        })?;
        if (row.task_index, row.brick_index) != (first.task_index, first.brick_index) {
            bail!(
                "{}: episode {} is task {} brick {} in the dataset, the states say task {} brick {}",
                path.display(),
                first.episode_index,
                row.task_index,
                row.brick_index,
                first.task_index,
                first.brick_index
            );
        }
        if rollout.len() as u64 > row.length {
            bail!(
                "{}: episode {} has {} visited states, but its trial has {} frames (allowed: at most {}: a rollout \
                 takes at most its trial's length − 1 steps)",
                path.display(),
                first.episode_index,
                rollout.len(),
                row.length,
                row.length
            );
        }
        let task = parent
            .tasks
            .get(row.task_index as usize)
            .with_context(|| format!("{}: task {} is not in the dataset", path.display(), row.task_index))?;
        if task.split == Split::Test {
            bail!(
                "{}: episode {} is of task {}, a test task; relabelling takes states of train and val tasks only \
                 (test walls must stay unseen)",
                path.display(),
                first.episode_index,
                task.task_index
            );
        }
        if task.split.as_str() != header.split {
            bail!(
                "{}: episode {} is of task {}, a {} task, but the header says the states are of {} tasks",
                path.display(),
                first.episode_index,
                task.task_index,
                task.split,
                header.split
            );
        }
    }
    Ok(())
}

/// Every visited joint within the robot's limits (1e-4 rad of slack).
fn check_joint_limits(parent: &Dataset, path: &Path, states: &[VisitedState]) -> Result<()> {
    let limits = parent.meta.robot.joint_limits;
    for (row, state) in states.iter().enumerate() {
        for (j, (&v, range)) in state.joints.iter().zip(&limits).enumerate() {
            if !(range.min - 1e-4..=range.max + 1e-4).contains(&(v as f64)) {
                bail!(
                    "{}: row {row}: observation.state joint {} is {v} rad, outside the robot's limits (allowed: {} ..= {})",
                    path.display(),
                    j + 1,
                    range.min,
                    range.max
                );
            }
        }
    }
    Ok(())
}

/// A carried brick's grip from its stored offset (along the fingers, down).
fn grip_of(state: &VisitedState) -> Isometry3<f64> {
    if state.stage != Stage::Carry {
        return Isometry3::identity();
    }
    Translation3::new(0.0, state.grip[0] as f64, state.grip[1] as f64).into()
}

/// Labels and renders one rollout.
fn relabel_rollout(
    recorder: &Recorder,
    tasks: &[PlannedTask],
    rollout: &[VisitedState],
    column_radius_m: f64,
    renderer: &mut Renderer,
) -> Result<Relabelled> {
    let first = rollout[0];
    let task = &tasks[first.task_index as usize];
    let k = first.brick_index as usize;
    let trial = run_trial(
        &recorder.layout,
        &recorder.robot,
        &task.wall,
        k,
        recorder.seed,
        task.generation_index,
        &recorder.trial,
    )
    .map_err(|e| anyhow::anyhow!("task {} brick {k}: the expert's trial does not plan again: {e}", task.task_index))?;
    let bricks = task.wall.bricks();
    let world = CollisionWorld::for_trial(&recorder.layout, &recorder.robot, &recorder.gripper, &bricks, k);
    let mut expert =
        Expert::new(&trial, recorder.robot.clone(), world, recorder.trial, recorder.seed, task.generation_index)
            .with_column_radius(column_radius_m);
    let (target_xyz, target_quat) = to_xyz_quat(&trial.target);
    let target: [f32; 7] =
        std::array::from_fn(|i| if i < 3 { target_xyz[i] as f32 } else { target_quat[i - 3] as f32 });
    let params = task.wall.to_array().map(|p| p as f32);
    let mut frames = EpisodeFrames::default();
    let mut shown = Vec::new();
    let mut unrecoverable = None;
    for state in rollout {
        let joints: Joints = state.joints.map(|v| v as f64);
        let grip = grip_of(state);
        let at = expert::VisitedState { joints, stage: state.stage, stage_frames: state.stage_frames, grip };
        let label = match expert.increment(&at, state.frame_index) {
            Ok(label) => label,
            Err(e) => {
                unrecoverable = Some(UnrecoverableState {
                    parent_episode: state.episode_index,
                    task_index: state.task_index,
                    frame_index: state.frame_index,
                    reason: e.0,
                });
                break;
            }
        };
        let tcp = tcp_pose(&recorder.robot, &joints);
        let (xyz, quat) = to_xyz_quat(&tcp);
        frames.state.push(state.joints);
        frames.ee_pose.push(std::array::from_fn(|i| if i < 3 { xyz[i] as f32 } else { quat[i - 3] as f32 }));
        frames.target_pose.push(target);
        frames.wall_params.push(params);
        frames.gripper.push(if state.stage == Stage::Carry { 1.0 } else { 0.0 });
        frames.action.push(label.map(|v| v as f32));
        let brick = match state.stage {
            Stage::Pick => BrickState::OnFeeder,
            Stage::Carry => BrickState::Carried(tcp * grip),
            // A rollout ends at its release; a released state (from a recorded
            // episode) shows the brick at its design pose.
            Stage::Released => BrickState::Resting(bricks[k].isometry()),
        };
        shown.push((joints, brick));
    }
    let episode = if frames.is_empty() {
        None
    } else {
        Some(relabelled_episode(recorder, task, k, &bricks, frames, &shown, renderer)?)
    };
    Ok(Relabelled { parent_episode: first.episode_index, episode, unrecoverable })
}

/// The relabelled frames of one rollout as an episode: rendered, encoded,
/// with nothing planned or settled.
fn relabelled_episode(
    recorder: &Recorder,
    task: &PlannedTask,
    k: usize,
    bricks: &[BrickPose],
    frames: EpisodeFrames,
    shown: &[(Joints, BrickState)],
    renderer: &mut Renderer,
) -> Result<EpisodeInput> {
    let rendered = recorder.render_states(&bricks[..k], shown, renderer);
    let (rgb, depth, depth_mm) = recorder
        .encode(&rendered)
        .map_err(|e| anyhow::anyhow!("task {} brick {k}: encoding the relabelled frames: {e}", task.task_index))?;
    Ok(EpisodeInput {
        task_index: task.task_index,
        brick_index: k as u32,
        course: bricks[k].course as u32,
        column: bricks[k].column as u32,
        // Nothing was planned or settled for this episode.
        outcome: EpisodeOutcome {
            plan_attempts: 0,
            plan_iterations: 0,
            path_length_rad: 0.0,
            settle_displacement_m: 0.0,
            settle_yaw_change_deg: 0.0,
            stable: false,
        },
        frames,
        rgb,
        depth,
        depth_mm,
    })
}

/// The parent's minor version raised by one (`1.0.3` → `1.1.0`).
pub fn child_version(parent: &str) -> Result<String> {
    let parts: Vec<u64> = parent
        .split('.')
        .map(str::parse)
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("dataset_version `{parent}` is not MAJOR.MINOR.PATCH"))?;
    match parts.as_slice() {
        [major, minor, _] => Ok(format!("{major}.{}.0", minor + 1)),
        _ => bail!("dataset_version `{parent}` is not MAJOR.MINOR.PATCH"),
    }
}

/// Writes the child: per task, the parent's episodes, then the task's
/// relabelled ones; the rounds' episode lists in the child's numbering.
fn write_child(
    staging: &Path,
    parent: &Dataset,
    config: &GenerationConfig,
    tasks: &[PlannedTask],
    done: Vec<Relabelled>,
    mut this_round: RelabelRound,
) -> Result<WriteSummary> {
    let mut spec = spec(config, tasks);
    spec.meta.dataset_version = child_version(&parent.meta.dataset_version)?;
    let mut by_task: BTreeMap<u64, Vec<(u64, EpisodeInput)>> = BTreeMap::new();
    for r in done {
        if let Some(ep) = r.episode {
            by_task.entry(ep.task_index).or_default().push((r.parent_episode, ep));
        }
    }
    let mut writer = DatasetWriter::create(staging, spec)?;
    let mut renumbered: BTreeMap<u64, u64> = BTreeMap::new();
    for task in tasks {
        for row in parent.episodes_of_task(task.task_index) {
            let index = writer.add_episode(refeed(parent, row)?)?;
            renumbered.insert(row.episode_index, index);
        }
        for (_, ep) in by_task.remove(&task.task_index).unwrap_or_default() {
            this_round.episodes.push(writer.add_episode(ep)?);
        }
    }
    let mut rounds = parent.meta.relabelled.clone();
    for round in &mut rounds {
        for e in &mut round.episodes {
            *e = *renumbered
                .get(e)
                .with_context(|| format!("round {}: episode {e} is not in the parent", round.round))?;
        }
    }
    rounds.push(this_round);
    let meta = writer.meta_mut();
    meta.feasibility = parent.meta.feasibility.clone();
    meta.relabelled = rounds;
    Ok(writer.finish()?)
}
