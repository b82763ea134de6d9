//! Rollouts of a controller on recorded trials: open-loop (the paper's) and
//! closed-loop (in the simulator), with the gripper activation rule and the
//! tolerance settings of DESIGN §2.
//!
//! A rollout of an episode of length `T` starts at the recorded first joint
//! state `q₀` and takes `T − 1` steps `q_{t+1} = q_t + a_t`, `a_t` the
//! controller's joint increment. The low-dimensional input of step `t` is the
//! recorded wall parameters and target pose with the controller's own TCP pose
//! `FK(q_t)`, joint state `q_t` (normalised as in training) and gripper state
//! (open loop: the recorded one; closed loop: the rollout's own).
//!
//! * **Open-loop**: the image of step `t` is the recorded frame `t`. The brick
//!   is grasped when the recorded gripper closes and from then on the gripper
//!   is the rollout's own: it stays closed (and the policy sees it closed) until
//!   the rule opens it — the first time the TCP `FK(q_{t+1})` is within a
//!   setting's position and yaw tolerance of the target, within the episode's
//!   `T − 1` steps — and that placement succeeds. The recorded release does not
//!   end the attempt: a policy a frame or two behind the expert (whose last
//!   frames descend 25 mm per frame) still places; each rollout also records
//!   the expert's release frame, so placements after it can be counted.
//! * **Closed-loop**: the image is rendered from the rollout's own state (robot
//!   at `q_t`, the brick on the feeder, carried or at rest), quantised exactly
//!   as the dataset's GIFs are, and each step is an
//!   [`Attempt::step`](bricklay_sim::closed_loop::Attempt::step) of the
//!   simulator's closed-loop module ([`bricklay_sim::closed_loop`]: edge
//!   collision checks, the grasp rule at the widest setting, the release rule at
//!   the rollout's setting). The released brick (brick frame at the TCP) is
//!   settled by physics with the dataset's settle config, and the placement
//!   succeeds when the brick at rest is within the tolerance of the design's
//!   brick pose. The rollout ends at the release.
//! * **Wall** ([`crate::wall`]): closed-loop rollouts of a task's trials of
//!   bricks 0 to 14 in turn, in a world where the earlier bricks are where
//!   they settled. Both modes run their rollouts through [`simulate`] and score
//!   a release with [`score`](bricklay_sim::closed_loop::score); they differ only in the world
//!   they build and in how they settle the released brick.
//!
//! Errors: the position error is the distance between TCP and target (open
//! loop) or between the settled brick's centre and the design's (closed loop);
//! the yaw error is the angle between the horizontal directions of the two x
//! axes, modulo a half turn (a brick is symmetric under it).

use anyhow::{bail, Context, Result};
pub use bricklay_eval_report::report::RolloutResult;
use bricklay_schema::kinematics::{tcp_pose, Joints};
use bricklay_schema::meta::Tolerance;
use bricklay_schema::outcome::{Ending, PoseError, SettingResult};
use bricklay_schema::visited::{Stage, VisitedState};
use bricklay_sim::closed_loop::Motion;
use bricklay_sim::closed_loop::{settle_on_design, Attempt, ClosedLoopWorld, Trace};
use bricklay_sim::collision::CollisionWorld;
use bricklay_sim::render::Renderer;
use bricklay_sim::shapes::Obb;
use bricklay_sim::snapshot::SceneSnapshot;
use bricklay_sim::wall::{BrickPose, WallParams};
use nalgebra::Isometry3;

use crate::data::{frame_pixels, EpisodeData, TaskData, TrainingData, CHANNELS};
use crate::inputs::{self, State, LOW_DIM};

/// What a controller sees at one step of a batch of rollouts.
pub struct StepInputs<'a> {
    /// `[B, 4, H, W]` in [0, 1], flattened.
    pub images: &'a [f32],
    /// `[B, LOW_DIM]` normalised, flattened.
    pub low_dim: &'a [f32],
    /// For each row: the episode (index into [`TrainingData::episodes`]) and the step.
    pub rows: &'a [(usize, usize)],
    /// For each row: which of the rollouts being stepped it is (its index in
    /// the list the rollout function was given).
    pub rollouts: &'a [usize],
    /// For each row: the rollout's joint state (rad), which the low-dimensional
    /// input shows normalised (for loggers; a policy reads `low_dim`).
    pub joints: &'a [Joints],
}

/// The buffers one step of a batch of rollouts fills, row by row, and hands to
/// a controller as [`StepInputs`] (kept between steps to reuse their memory).
#[derive(Default)]
struct StepBatch {
    images: Vec<f32>,
    low_dim: Vec<f32>,
    rows: Vec<(usize, usize)>,
    rollouts: Vec<usize>,
    joints: Vec<Joints>,
}

impl StepBatch {
    fn clear(&mut self) {
        self.images.clear();
        self.low_dim.clear();
        self.rows.clear();
        self.rollouts.clear();
        self.joints.clear();
    }

    /// A row: rollout `rollout` at step `t` of episode `e`, its image bytes
    /// `pixels` and joint state `q`, its low-dimensional input computed by
    /// `low_dim` into the batch's.
    fn push(
        &mut self,
        rollout: usize,
        (e, t): (usize, usize),
        pixels: &[u8],
        q: Joints,
        low_dim: impl FnOnce(&mut Vec<f32>),
    ) {
        self.images.extend(pixels.iter().map(|&p| p as f32 / 255.0));
        low_dim(&mut self.low_dim);
        self.rows.push((e, t));
        self.rollouts.push(rollout);
        self.joints.push(q);
    }

    fn inputs(&self) -> StepInputs<'_> {
        StepInputs {
            images: &self.images,
            low_dim: &self.low_dim,
            rows: &self.rows,
            rollouts: &self.rollouts,
            joints: &self.joints,
        }
    }
}

/// Something that chooses joint increments: a policy, or the expert's recording.
pub trait Controller {
    /// Joint increments (rad), one per row of `inputs`.
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>>;
}

/// Replays the recorded expert increments (a test oracle and an upper bound).
pub struct ExpertReplay<'a>(pub &'a TrainingData);

impl Controller for ExpertReplay<'_> {
    /// The recorded increment of each row's step; past the recording (a
    /// [`StepBudget`] longer than the trial), the robot holds still.
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>> {
        Ok(inputs
            .rows
            .iter()
            .map(|&(e, t)| {
                let action = &self.0.episodes[e].action;
                std::array::from_fn(|j| action.get(t * 6 + j).map_or(0.0, |&a| a as f64))
            })
            .collect())
    }
}

/// How many steps a closed-loop rollout may take: `factor` × its recorded
/// trial's `T − 1`, rounded up (1, the default: the trial's own length, as in
/// open loop). An evaluation rule like the tolerances: the same for every
/// policy of an evaluation, recorded in `eval.json` (`step_budget`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepBudget(f64);

impl StepBudget {
    /// The recorded trial's own length.
    pub const RECORDED: StepBudget = StepBudget(1.0);
    /// The largest factor allowed.
    pub const MAX_FACTOR: f64 = 4.0;

    /// A budget of `factor` × the recorded steps; `factor` in 1 ..= 4.
    pub fn new(factor: f64) -> Result<Self> {
        if !(1.0..=Self::MAX_FACTOR).contains(&factor) {
            bail!("step budget {factor:?}: a rollout's steps as a multiple of its recorded trial's (allowed: 1 ..= 4)");
        }
        Ok(Self(factor))
    }

    /// The factor.
    pub fn factor(self) -> f64 {
        self.0
    }

    /// The steps allowed to a rollout of a trial of `len` frames: the
    /// product rounded up, a product within 10⁻⁹ of a whole number taken as
    /// that number (2.2 × 55 is 121, not the 122 its binary rounding gives).
    pub fn steps(self, len: usize) -> usize {
        let product = len.saturating_sub(1) as f64 * self.0;
        let whole = product.round();
        if (product - whole).abs() < 1e-9 {
            return whole as usize;
        }
        product.ceil() as usize
    }
}

/// The result of a rollout of episode `e` that has not placed yet: `ending` at
/// every setting, with `steps` allowed.
pub(crate) fn unfinished(
    data: &TrainingData,
    e: usize,
    tolerances: &[Tolerance],
    ending: Ending,
    steps: usize,
) -> RolloutResult {
    RolloutResult {
        episode_index: data.episodes[e].episode_index,
        steps,
        closest: None,
        closest_frame: None,
        closest_to_pick: None,
        expert_release_frame: data.episodes[e].gripper_closed.iter().rposition(|&c| c),
        settings: tolerances.iter().map(|t| SettingResult::unfinished(t, ending)).collect(),
    }
}

/// Normalised low-dimensional input of episode `e` at step `t` with the
/// controller's own joint state `q` and gripper state.
pub fn low_dim_input(data: &TrainingData, e: usize, t: usize, q: &Joints, gripper_closed: bool, out: &mut Vec<f32>) {
    let ep = &data.episodes[e];
    let t = t.min(ep.len - 1);
    // The recorded segments of the episode's frame; the state ones of the rollout's own state.
    let target = ep.target();
    inputs::restate(
        &ep.low_dim[t * LOW_DIM..(t + 1) * LOW_DIM],
        &State::new(&data.robot, &data.norm, q, &target, gripper_closed),
        out,
    );
}

fn start_state(data: &TrainingData, e: usize) -> Joints {
    std::array::from_fn(|j| data.episodes[e].q[j] as f64)
}

fn target_of(data: &TrainingData, e: usize) -> Isometry3<f64> {
    data.episodes[e].target()
}

fn add(q: &Joints, a: &Joints) -> Joints {
    std::array::from_fn(|j| q[j] + a[j])
}

/// Open-loop rollouts of `episodes` (indices into [`TrainingData::episodes`]).
pub fn open_loop(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    episodes: &[usize],
    tolerances: &[Tolerance],
) -> Result<Vec<RolloutResult>> {
    let frame = CHANNELS * data.width * data.height;
    let mut q: Vec<Joints> = episodes.iter().map(|&e| start_state(data, e)).collect();
    let targets: Vec<Isometry3<f64>> = episodes.iter().map(|&e| target_of(data, e)).collect();
    let mut out: Vec<RolloutResult> = episodes
        .iter()
        .map(|&e| unfinished(data, e, tolerances, Ending::NoRelease, data.episodes[e].len.saturating_sub(1)))
        .collect();
    // The recorded grasp: from then on the gripper is closed until the rule opens it.
    let grasp: Vec<usize> = episodes
        .iter()
        .map(|&e| data.episodes[e].gripper_closed.iter().position(|&c| c).unwrap_or(usize::MAX))
        .collect();
    let longest = episodes.iter().map(|&e| data.episodes[e].len).max().unwrap_or(0);
    let mut batch = StepBatch::default();
    let mut bytes = vec![0u8; frame];
    for t in 0..longest.saturating_sub(1) {
        batch.clear();
        for (r, &e) in episodes.iter().enumerate() {
            let ep = &data.episodes[e];
            if t + 1 >= ep.len {
                continue;
            }
            ep.pixels
                .read(t * frame, &mut bytes)
                .with_context(|| format!("reading frame {t} of episode {}", ep.episode_index))?;
            batch.push(r, (e, t), &bytes, q[r], |low| low_dim_input(data, e, t, &q[r], t >= grasp[r], low));
        }
        let a = ctrl.increments(&batch.inputs())?;
        for (k, &r) in batch.rollouts.iter().enumerate() {
            q[r] = add(&q[r], &a[k]);
            if t < grasp[r] {
                continue;
            }
            let err = PoseError::between(&tcp_pose(&data.robot, &q[r]), &targets[r]);
            let res = &mut out[r];
            if res.closest.is_none_or(|c| err.position_mm < c.position_mm) {
                res.closest = Some(err);
                res.closest_frame = Some(t + 1);
            }
            for (s, tol) in res.settings.iter_mut().zip(tolerances) {
                if s.frame.is_none() && err.within(tol) {
                    *s = SettingResult {
                        tolerance: tol.name.clone(),
                        success: true,
                        ending: Ending::Placed,
                        frame: Some(t + 1),
                        error: Some(err),
                        contact: None,
                    };
                }
            }
        }
    }
    Ok(out)
}

/// What the policy sees of `boxes` in `world`: rendered and quantised as the
/// dataset's videos are ([`ClosedLoopWorld::observe`]), then box-downscaled by
/// `factor` as the trainer's frames are (`CHANNELS × h × w` bytes into `out`,
/// cleared first).
pub fn observe(world: &ClosedLoopWorld, renderer: &mut Renderer, boxes: &[Obb], factor: usize, out: &mut Vec<u8>) {
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    world.observe(renderer, boxes, &mut rgb, &mut depth);
    let depth3: Vec<u8> = depth.iter().flat_map(|&c| [c, c, c]).collect();
    out.clear();
    frame_pixels(&rgb, &depth3, world.width, factor, out);
}

/// One closed-loop rollout to run: episode `episode` (an index into
/// [`TrainingData::episodes`]: its recorded start state and inputs) for at
/// most `steps` steps at one tolerance setting, in a world — the collision
/// world and the scene the camera sees, both without the brick being placed.
pub struct SimRollout {
    /// The episode, an index into [`TrainingData::episodes`].
    pub episode: usize,
    /// The steps it may take ([`StepBudget::steps`] of the episode's length).
    pub steps: usize,
    /// The tolerance setting of its gripper release rule and its scoring.
    pub tolerance: Tolerance,
    /// The collision world: the scene and the bricks already on the wall.
    pub world: CollisionWorld,
    /// The scene the camera renders, with the bricks already on the wall (the
    /// robot and the brick being placed are added at each step).
    pub scene: SceneSnapshot,
}

/// Runs closed-loop rollouts side by side (one controller call per step for
/// all of them), each an [`Attempt`] until it releases the brick, hits
/// something or runs out of its steps: the robot starts at
/// the episode's recorded first joint state, the camera renders the rollout's
/// own state ([`observe`]), and [`Attempt::step`] checks the edge and applies
/// the gripper rule. What happens to a released brick is the caller's:
/// [`closed_loop`] settles it on the design's bricks, [`crate::wall`] in the
/// wall being built.
pub fn simulate(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &ClosedLoopWorld,
    rollouts: Vec<SimRollout>,
) -> Result<Vec<Trace>> {
    simulate_visiting(ctrl, data, sim, rollouts, None)
}

/// [`simulate`], recording in `visits` (where given) every state each
/// rollout visits before each step: one list per rollout, in order.
fn simulate_visiting(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &ClosedLoopWorld,
    rollouts: Vec<SimRollout>,
    mut visits: Option<&mut Vec<Vec<VisitedState>>>,
) -> Result<Vec<Trace>> {
    if let Some(v) = visits.as_deref_mut() {
        v.clear();
        v.resize(rollouts.len(), Vec::new());
    }
    let mut renderer = sim.renderer();
    let factor = data.downscale;
    let episodes: Vec<usize> = rollouts.iter().map(|r| r.episode).collect();
    let budgets: Vec<usize> = rollouts.iter().map(|r| r.steps).collect();
    let mut attempts: Vec<Attempt> = rollouts
        .into_iter()
        .map(|r| Attempt::new(r.world, r.scene, r.tolerance, start_state(data, r.episode), target_of(data, r.episode)))
        .collect();
    let longest = budgets.iter().copied().max().unwrap_or(0);
    let (mut batch, mut px) = (StepBatch::default(), Vec::new());
    for t in 0..longest {
        batch.clear();
        for (i, attempt) in attempts.iter_mut().enumerate() {
            let e = episodes[i];
            if attempt.is_done() || t >= budgets[i] {
                continue;
            }
            if let Some(v) = visits.as_deref_mut() {
                let state = visited(&data.episodes[e], t, attempt, v[i].last());
                v[i].push(state);
            }
            observe(sim, &mut renderer, attempt.boxes(sim), factor, &mut px);
            let (q, closed) = (*attempt.joints(), attempt.gripper_closed());
            batch.push(i, (e, t), &px, q, |low| low_dim_input(data, e, t, &q, closed, low));
        }
        if batch.rollouts.is_empty() {
            break;
        }
        let a = ctrl.increments(&batch.inputs())?;
        for (k, &i) in batch.rollouts.iter().enumerate() {
            attempts[i].step(sim, &a[k], t + 1);
        }
    }
    Ok(attempts.into_iter().map(Attempt::into_trace).collect())
}

/// The state `attempt` is in before step `t` of a rollout of `episode`
/// (`previous`: the state before the step before, for the stage's length).
fn visited(episode: &EpisodeData, t: usize, attempt: &Attempt, previous: Option<&VisitedState>) -> VisitedState {
    let stage = if attempt.gripper_closed() { Stage::Carry } else { Stage::Pick };
    let stage_frames = previous.filter(|p| p.stage == stage).map_or(1, |p| p.stage_frames + 1);
    let grip = attempt.grip().translation.vector;
    VisitedState {
        episode_index: episode.episode_index,
        task_index: episode.task_index,
        brick_index: episode.brick_index,
        frame_index: t as u64,
        joints: attempt.joints().map(|v| v as f32),
        stage,
        stage_frames,
        grip: if stage == Stage::Carry { [grip.y as f32, grip.z as f32] } else { [0.0; 2] },
    }
}

/// The states closed-loop rollouts of `episodes` (of task `task`) visit at
/// setting `tol`, one list per episode: each state before each step, until the
/// rollout releases, hits something or runs out of its `budget`'s steps
/// (DAgger's data, [`bricklay_schema::visited`]).
pub fn visit(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &ClosedLoopWorld,
    task: &TaskData,
    episodes: &[usize],
    tol: &Tolerance,
    budget: StepBudget,
) -> Result<Vec<Vec<VisitedState>>> {
    let (runs, _) = sim_rollouts(data, sim, task, episodes, std::slice::from_ref(tol), budget)?;
    let mut visits = Vec::new();
    simulate_visiting(ctrl, data, sim, runs, Some(&mut visits))?;
    Ok(visits)
}

/// One [`SimRollout`] per episode of `episodes` (of `task`) and setting, in
/// that order, each with `budget`'s steps, and the task's wall.
fn sim_rollouts(
    data: &TrainingData,
    sim: &ClosedLoopWorld,
    task: &TaskData,
    episodes: &[usize],
    tolerances: &[Tolerance],
    budget: StepBudget,
) -> Result<(Vec<SimRollout>, [BrickPose; bricklay_sim::wall::BRICKS])> {
    let wall = WallParams::try_from_array(task.params)
        .map_err(|e| anyhow::anyhow!("task {}: wall parameters {:?}: {e}", task.task_index, task.params))?;
    let bricks = wall.bricks();
    let mut runs = Vec::new();
    for &e in episodes {
        let k = data.episodes[e].brick_index as usize;
        if k >= bricks.len() {
            bail!("episode {}: brick_index {k} is not on the wall", data.episodes[e].episode_index);
        }
        for tol in tolerances {
            runs.push(SimRollout {
                episode: e,
                steps: budget.steps(data.episodes[e].len),
                tolerance: tol.clone(),
                world: CollisionWorld::for_trial(&sim.layout, &data.robot, &sim.gripper, &bricks, k),
                scene: SceneSnapshot::new(&sim.layout, &bricks[..k]),
            });
        }
    }
    Ok((runs, bricks))
}

/// Closed-loop rollouts of `episodes` (all of task `task`), one per episode and
/// tolerance setting, each with `budget`'s steps.
pub fn closed_loop(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &ClosedLoopWorld,
    task: &TaskData,
    episodes: &[usize],
    tolerances: &[Tolerance],
    budget: StepBudget,
) -> Result<Vec<RolloutResult>> {
    // One simulation per (episode, setting), stepped together.
    let (runs, bricks) = sim_rollouts(data, sim, task, episodes, tolerances, budget)?;
    let mut out: Vec<RolloutResult> = episodes
        .iter()
        .map(|&e| unfinished(data, e, tolerances, Ending::NotGrasped, budget.steps(data.episodes[e].len)))
        .collect();
    let traces = simulate(ctrl, data, sim, runs)?;
    for (i, trace) in traces.iter().enumerate() {
        let (r, s) = (i / tolerances.len(), i % tolerances.len());
        let brick = &bricks[data.episodes[episodes[r]].brick_index as usize];
        if s == 0 {
            out[r].closest = trace.closest.map(|(c, _)| c);
            out[r].closest_frame = trace.closest.map(|(_, f)| f);
            out[r].closest_to_pick = trace.closest_to_pick;
        }
        let settled = match &trace.motion {
            Motion::Released { held, .. } => Some(settle_on_design(sim, &bricks[..brick.index], held)),
            _ => None,
        };
        let settled = settled.as_ref().map(|r| r.as_ref().map(|o| &o.final_pose).map_err(Clone::clone));
        out[r].settings[s] =
            bricklay_sim::closed_loop::score(&tolerances[s], &trace.motion, settled, &brick.isometry());
    }
    Ok(out)
}
