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
//!   as the dataset's GIFs are. The gripper closes the first time the TCP is
//!   within [`grasp_tolerance`] of the pick pose (the widest setting, in every
//!   setting), and opens the first time, holding the brick, it is within the
//!   setting's tolerance of the target; the released brick
//!   (brick frame at the TCP) is settled by physics with the dataset's settle
//!   config, and the placement succeeds when the brick at rest is within the
//!   tolerance of the design's brick pose. Every step is collision-checked along
//!   the joint-space edge (subdivided as the planner's edges are); a contact
//!   under both the grasp and the place rules of [`CheckPhase`] (the most
//!   permissive of the expert's rules: the feeder may be touched, the brick may
//!   rest on the bricks below, 1 cm clearance elsewhere) ends the rollout as a
//!   failure. The rollout ends at the release.
//! * **Wall** ([`crate::wall`]): closed-loop rollouts of a task's trials of
//!   bricks 0 to 14 in turn, in a world where the earlier bricks are where
//!   they settled. Both modes run their rollouts through [`simulate`] (motion,
//!   rendering, collision checks, gripper rule) and score a release with
//!   [`SettingResult::of_motion`]; they differ only in the world they build
//!   and in how they settle the released brick.
//!
//! Errors: the position error is the distance between TCP and target (open
//! loop) or between the settled brick's centre and the design's (closed loop);
//! the yaw error is the angle between the horizontal directions of the two x
//! axes, modulo a half turn (a brick is symmetric under it).

use anyhow::{bail, Context, Result};
use bricklay_schema::camera::DepthQuantisation;
use bricklay_schema::kinematics::{tcp_pose, Joints};
use bricklay_schema::meta::{GripperDescription, Tolerance};
use bricklay_schema::video::quantise_rgb;
use bricklay_sim::collision::{CheckPhase, CollisionWorld};
use bricklay_sim::physics::{settle, SettleConfig};
use bricklay_sim::render::{Camera, Renderer};
use bricklay_sim::scene::{RecordedWorld, SceneLayout};
use bricklay_sim::shapes::Obb;
use bricklay_sim::snapshot::{brick_frame_at_tcp, BrickState, SceneSnapshot};
use bricklay_sim::wall::WallParams;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::data::{
    frame_pixels, gripper_input, own_state_input, TaskData, TrainingData, CHANNELS, LOW_DIM, RECORDED_DIM,
};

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
}

/// Something that chooses joint increments: a policy, or the expert's recording.
pub trait Controller {
    /// Joint increments (rad), one per row of `inputs`.
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>>;
}

/// Replays the recorded expert increments (a test oracle and an upper bound).
pub struct ExpertReplay<'a>(pub &'a TrainingData);

impl Controller for ExpertReplay<'_> {
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>> {
        Ok(inputs
            .rows
            .iter()
            .map(|&(e, t)| std::array::from_fn(|j| self.0.episodes[e].action[t * 6 + j] as f64))
            .collect())
    }
}

/// Position and yaw error of a pose against a target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseError {
    pub position_mm: f64,
    pub yaw_deg: f64,
    /// How far above the target (negative: below) the pose is, mm: tells a
    /// policy that stops short in the descent from one that misses sideways.
    #[serde(default)]
    pub height_mm: f64,
}

impl PoseError {
    /// Error of `pose` against `target` (see the module docs).
    pub fn between(pose: &Isometry3<f64>, target: &Isometry3<f64>) -> Self {
        let d = pose.translation.vector - target.translation.vector;
        let yaw = |iso: &Isometry3<f64>| {
            let x = iso.rotation * nalgebra::Vector3::x();
            x.y.atan2(x.x)
        };
        let half = std::f64::consts::PI;
        let mut e = (yaw(pose) - yaw(target)).rem_euclid(half);
        if e > half / 2.0 {
            e = half - e;
        }
        Self { position_mm: d.norm() * 1000.0, yaw_deg: e.to_degrees(), height_mm: d.z * 1000.0 }
    }

    pub fn within(&self, tol: &Tolerance) -> bool {
        self.position_mm <= tol.position_mm && self.yaw_deg <= tol.yaw_deg
    }
}

/// How a rollout ended at one tolerance setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ending {
    /// Released and placed within tolerance.
    Placed,
    /// Released (closed loop), but the brick came to rest outside the tolerance.
    Misplaced,
    /// Never within tolerance of the target while holding the brick.
    NoRelease,
    /// Never within tolerance of the pick pose (closed loop).
    NotGrasped,
    /// Hit something (closed loop).
    Collision,
    /// The released brick could not be simulated (closed loop).
    PhysicsFailed,
    /// Not attempted: a wall build stopped after an earlier brick's fault
    /// (wall mode with `stop_on_failure`).
    Skipped,
}

/// One rollout at one tolerance setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingResult {
    pub tolerance: String,
    pub success: bool,
    pub ending: Ending,
    /// The frame at which the gripper opened (or the collision happened).
    pub frame: Option<usize>,
    /// The placement error: the TCP's at the release (open loop) or the settled
    /// brick's (closed loop).
    pub error: Option<PoseError>,
    /// What was hit (closed loop).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contact: Option<String>,
}

/// One rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutResult {
    pub episode_index: u64,
    pub steps: usize,
    /// The TCP's closest approach to the target while holding the brick (open
    /// loop; in closed loop, of the rollout at the first setting), and its frame.
    pub closest: Option<PoseError>,
    pub closest_frame: Option<usize>,
    /// Closed loop: the TCP's closest approach to the pick pose before the
    /// grasp (of the rollout at the first setting) — how far a rollout that
    /// never grasped stayed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closest_to_pick: Option<PoseError>,
    /// The recorded expert's release: its last frame with the gripper closed
    /// (the expert's TCP is at the target there).
    pub expert_release_frame: Option<usize>,
    /// One per tolerance setting, in the dataset's order.
    pub settings: Vec<SettingResult>,
}

impl RolloutResult {
    /// The result of a rollout of episode `e` that has not placed yet: `ending` at every setting.
    pub(crate) fn unfinished(data: &TrainingData, e: usize, tolerances: &[Tolerance], ending: Ending) -> Self {
        Self {
            episode_index: data.episodes[e].episode_index,
            steps: data.episodes[e].len - 1,
            closest: None,
            closest_frame: None,
            closest_to_pick: None,
            expert_release_frame: data.episodes[e].gripper_closed.iter().rposition(|&c| c),
            settings: tolerances.iter().map(|t| SettingResult::unfinished(t, ending)).collect(),
        }
    }
}

impl SettingResult {
    pub(crate) fn unfinished(tol: &Tolerance, ending: Ending) -> Self {
        Self { tolerance: tol.name.clone(), success: false, ending, frame: None, error: None, contact: None }
    }
}

/// Normalised low-dimensional input of episode `e` at step `t` with the
/// controller's own joint state `q` and gripper state.
pub fn low_dim_input(data: &TrainingData, e: usize, t: usize, q: &Joints, gripper_closed: bool, out: &mut Vec<f32>) {
    let ep = &data.episodes[e];
    let t = t.min(ep.len - 1);
    // Recorded: wall parameters and target pose; the rollout's own: TCP pose, target from it, joints, gripper.
    out.extend_from_slice(&ep.low_dim[t * LOW_DIM..t * LOW_DIM + RECORDED_DIM]);
    own_state_input(&data.robot, &data.norm, q, &ep.target(), out);
    out.push(gripper_input(gripper_closed));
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
    let mut out: Vec<RolloutResult> =
        episodes.iter().map(|&e| RolloutResult::unfinished(data, e, tolerances, Ending::NoRelease)).collect();
    // The recorded grasp: from then on the gripper is closed until the rule opens it.
    let grasp: Vec<usize> = episodes
        .iter()
        .map(|&e| data.episodes[e].gripper_closed.iter().position(|&c| c).unwrap_or(usize::MAX))
        .collect();
    let longest = episodes.iter().map(|&e| data.episodes[e].len).max().unwrap_or(0);
    let (mut images, mut low, mut rows, mut who) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut bytes = vec![0u8; frame];
    for t in 0..longest.saturating_sub(1) {
        images.clear();
        low.clear();
        rows.clear();
        who.clear();
        for (r, &e) in episodes.iter().enumerate() {
            let ep = &data.episodes[e];
            if t + 1 >= ep.len {
                continue;
            }
            ep.pixels
                .read(t * frame, &mut bytes)
                .with_context(|| format!("reading frame {t} of episode {}", ep.episode_index))?;
            images.extend(bytes.iter().map(|&p| p as f32 / 255.0));
            low_dim_input(data, e, t, &q[r], t >= grasp[r], &mut low);
            rows.push((e, t));
            who.push(r);
        }
        let a = ctrl.increments(&StepInputs { images: &images, low_dim: &low, rows: &rows, rollouts: &who })?;
        for (k, &r) in who.iter().enumerate() {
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

/// The simulated world of a dataset, for closed-loop rollouts: its scene layout
/// and physics settings (the `scene` and `settle` sections of the recorded
/// generator config, both simulator types), gripper, camera and depth encoding,
/// and the grasp rule's tolerance ([`grasp_tolerance`]).
#[derive(Debug, Clone)]
pub struct SimWorld {
    pub layout: SceneLayout,
    /// The gripper closes the first time the TCP is within this of the pick pose.
    pub grasp: Tolerance,
    pub settle: SettleConfig,
    pub gripper: GripperDescription,
    pub camera: Camera,
    pub depth: DepthQuantisation,
    pub full_width: usize,
    pub full_height: usize,
}

impl SimWorld {
    pub fn from_dataset(data: &TrainingData) -> Result<Self> {
        let meta = data.dataset_meta()?;
        let RecordedWorld { scene: layout, settle } = RecordedWorld::from_config(&meta.config)
            .map_err(|e| anyhow::anyhow!("meta/bricklay.json: {e} (closed-loop needs it)"))?;
        let grasp = grasp_tolerance(&meta.tolerances)
            .context("meta/bricklay.json lists no tolerance settings (closed-loop needs one for the grasp)")?;
        let k = &meta.camera.intrinsics;
        let camera = layout.camera(k.width, k.height);
        if camera.intrinsics != *k {
            bail!("meta/bricklay.json: the camera intrinsics differ from the scene layout's camera");
        }
        Ok(Self {
            layout,
            grasp,
            settle,
            gripper: meta.gripper.clone(),
            camera,
            depth: meta.camera.depth_quantisation,
            full_width: k.width as usize,
            full_height: k.height as usize,
        })
    }
}

/// The grasp rule's tolerance: the widest of the dataset's settings (largest
/// position and largest yaw tolerance), the same for every setting, so that the
/// settings differ only where the paper's do — when the gripper opens at the
/// target. (With each setting's own tolerance the strict setting closed the
/// gripper 25 mm above the pick pose, one frame before the expert does; the
/// policy, imitating the expert's last frame of descent, carried the brick into
/// the feeder — the most common strict failure at 60 epochs.)
pub fn grasp_tolerance(settings: &[Tolerance]) -> Option<Tolerance> {
    let widest = |f: fn(&Tolerance) -> f64| settings.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
    (!settings.is_empty()).then(|| Tolerance {
        name: "grasp".into(),
        position_mm: widest(|t| t.position_mm),
        yaw_deg: widest(|t| t.yaw_deg),
    })
}

impl SimWorld {
    /// What the policy sees of `boxes`: rendered, RGB quantised to the GIF
    /// palette and depth to its 8-bit codes exactly as the dataset's videos are,
    /// then box-downscaled by `factor` as the trainer's frames are
    /// (`CHANNELS × h × w` bytes into `out`, cleared first).
    pub fn observe(&self, renderer: &mut Renderer, boxes: &[Obb], factor: usize, out: &mut Vec<u8>) {
        renderer.render(&self.camera, boxes);
        let rgb: Vec<u8> = renderer.rgb().chunks(3).flat_map(|c| quantise_rgb([c[0], c[1], c[2]])).collect();
        let depth3: Vec<u8> = renderer.depth_codes(&self.depth).iter().flat_map(|&c| [c, c, c]).collect();
        out.clear();
        frame_pixels(&rgb, &depth3, self.full_width, factor, out);
    }
}

/// One closed-loop rollout to run: episode `episode` (an index into
/// [`TrainingData::episodes`]: its recorded start state, inputs and length) at
/// one tolerance setting, in a world — the collision world and the scene the
/// camera sees, both without the brick being placed.
pub struct SimRollout {
    pub episode: usize,
    pub tolerance: Tolerance,
    pub world: CollisionWorld,
    pub scene: SceneSnapshot,
}

/// How the motion of a closed-loop rollout ended (before any settling).
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Never within tolerance of the pick pose.
    NotGrasped,
    /// Grasped, never within tolerance of the target.
    NoRelease,
    /// Hit something at step `frame`.
    Collision { frame: usize, contact: String },
    /// The gripper opened at step `frame` with the TCP at `tcp`.
    Released { frame: usize, tcp: Isometry3<f64> },
}

/// What one closed-loop rollout did.
#[derive(Debug, Clone, PartialEq)]
pub struct SimTrace {
    pub motion: Motion,
    /// The TCP's closest approach to the target while holding the brick, and its frame.
    pub closest: Option<(PoseError, usize)>,
    /// The TCP's closest approach to the pick pose before the grasp.
    pub closest_to_pick: Option<PoseError>,
}

/// The state of one closed-loop rollout in progress.
struct Sim {
    run: SimRollout,
    q: Joints,
    brick: BrickState,
    trace: SimTrace,
    done: bool,
}

/// Runs closed-loop rollouts side by side (one controller call per step for
/// all of them), each until it releases the brick, hits something or runs out
/// of its episode's `T − 1` steps: the robot starts at the episode's recorded
/// first joint state, the camera renders the rollout's own state
/// ([`SimWorld::observe`]), every step is collision-checked along its edge, and
/// the gripper rule grasps and releases (module docs). What happens to a
/// released brick is the caller's: [`closed_loop`] settles it on the design's
/// bricks, [`crate::wall`] in the wall being built.
pub fn simulate(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &SimWorld,
    rollouts: Vec<SimRollout>,
) -> Result<Vec<SimTrace>> {
    let robot = &data.robot;
    let pick = sim.layout.pick_pose();
    let mut renderer = Renderer::new(sim.full_width as u32, sim.full_height as u32);
    let factor = data.downscale;
    let mut sims: Vec<Sim> = rollouts
        .into_iter()
        .map(|run| Sim {
            q: start_state(data, run.episode),
            run,
            brick: BrickState::OnFeeder,
            trace: SimTrace { motion: Motion::NotGrasped, closest: None, closest_to_pick: None },
            done: false,
        })
        .collect();
    let longest = sims.iter().map(|s| data.episodes[s.run.episode].len).max().unwrap_or(0);
    let (mut images, mut low, mut rows, mut who) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut px = Vec::new();
    for t in 0..longest.saturating_sub(1) {
        images.clear();
        low.clear();
        rows.clear();
        who.clear();
        for (i, state) in sims.iter_mut().enumerate() {
            let e = state.run.episode;
            if state.done || t + 1 >= data.episodes[e].len {
                continue;
            }
            sim.observe(&mut renderer, state.run.scene.at(robot, &sim.gripper, &state.q, state.brick), factor, &mut px);
            images.extend(px.iter().map(|&p| p as f32 / 255.0));
            let closed = matches!(state.brick, BrickState::Carried(_));
            low_dim_input(data, e, t, &state.q, closed, &mut low);
            rows.push((e, t));
            who.push(i);
        }
        if who.is_empty() {
            break;
        }
        let a = ctrl.increments(&StepInputs { images: &images, low_dim: &low, rows: &rows, rollouts: &who })?;
        for (k, &i) in who.iter().enumerate() {
            let state = &mut sims[i];
            let tol = &state.run.tolerance;
            let world = &mut state.run.world;
            let next = add(&state.q, &a[k]);
            let carrying = matches!(state.brick, BrickState::Carried(_));
            let hit = world.edge_samples(&state.q, &next).iter().find_map(|q| {
                let grasp = world.in_collision(q, CheckPhase::Grasp)?;
                world.in_collision(q, CheckPhase::Place).map(|_| grasp)
            });
            if let Some(contact) = hit {
                state.trace.motion = Motion::Collision { frame: t + 1, contact: contact.to_string() };
                state.done = true;
                continue;
            }
            state.q = next;
            let tcp = tcp_pose(robot, &state.q);
            if !carrying {
                let to_pick = PoseError::between(&tcp, &pick);
                if state.trace.closest_to_pick.is_none_or(|c| to_pick.position_mm < c.position_mm) {
                    state.trace.closest_to_pick = Some(to_pick);
                }
                if to_pick.within(&sim.grasp) {
                    state.brick = BrickState::Carried(tcp);
                    world.set_carrying(true);
                    state.trace.motion = Motion::NoRelease;
                }
                continue;
            }
            state.brick = BrickState::Carried(tcp);
            let err = PoseError::between(&tcp, &target_of(data, state.run.episode));
            if state.trace.closest.is_none_or(|(c, _)| err.position_mm < c.position_mm) {
                state.trace.closest = Some((err, t + 1));
            }
            if err.within(tol) {
                state.trace.motion = Motion::Released { frame: t + 1, tcp };
                state.done = true;
            }
        }
    }
    Ok(sims.into_iter().map(|s| s.trace).collect())
}

impl SettingResult {
    /// The result at `tol` of a motion that ended without a release, or of a
    /// release at `frame` whose brick settled as `settled` (against `design`,
    /// the brick frame of the design's pose).
    pub fn of_motion(
        tol: &Tolerance,
        motion: &Motion,
        settled: Option<Result<&Isometry3<f64>, String>>,
        design: &Isometry3<f64>,
    ) -> Self {
        let mut out = Self::unfinished(tol, Ending::NotGrasped);
        match (motion, settled) {
            (Motion::NotGrasped, _) => {}
            (Motion::NoRelease, _) => out.ending = Ending::NoRelease,
            (Motion::Collision { frame, contact }, _) => {
                out.ending = Ending::Collision;
                out.frame = Some(*frame);
                out.contact = Some(contact.clone());
            }
            (Motion::Released { frame, .. }, settled) => {
                out.frame = Some(*frame);
                match settled {
                    Some(Ok(pose)) => {
                        let placed = PoseError::between(pose, design);
                        out.success = placed.within(tol);
                        out.ending = if out.success { Ending::Placed } else { Ending::Misplaced };
                        out.error = Some(placed);
                    }
                    Some(Err(e)) => {
                        out.ending = Ending::PhysicsFailed;
                        out.contact = Some(e);
                    }
                    None => {
                        out.ending = Ending::PhysicsFailed;
                        out.contact = Some("the released brick was not simulated".into());
                    }
                }
            }
        }
        out
    }
}

/// Closed-loop rollouts of `episodes` (all of task `task`), one per episode and
/// tolerance setting.
pub fn closed_loop(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &SimWorld,
    task: &TaskData,
    episodes: &[usize],
    tolerances: &[Tolerance],
) -> Result<Vec<RolloutResult>> {
    let wall = WallParams::try_from_array(task.params)
        .map_err(|e| anyhow::anyhow!("task {}: wall parameters {:?}: {e}", task.task_index, task.params))?;
    let bricks = wall.bricks();
    let robot = &data.robot;
    let mut out = Vec::new();
    // One simulation per (episode, setting), stepped together.
    let mut runs = Vec::new();
    for &e in episodes {
        let k = data.episodes[e].brick_index as usize;
        if k >= bricks.len() {
            bail!("episode {}: brick_index {k} is not on the wall", data.episodes[e].episode_index);
        }
        for tol in tolerances {
            runs.push(SimRollout {
                episode: e,
                tolerance: tol.clone(),
                world: CollisionWorld::for_trial(&sim.layout, robot, &sim.gripper, &bricks, k),
                scene: SceneSnapshot::new(&sim.layout, &bricks[..k]),
            });
        }
        out.push(RolloutResult::unfinished(data, e, tolerances, Ending::NotGrasped));
    }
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
            Motion::Released { tcp, .. } => {
                Some(settle(&bricks[..brick.index], &brick_frame_at_tcp(tcp), &sim.settle).map_err(|e| e.to_string()))
            }
            _ => None,
        };
        let settled = settled.as_ref().map(|r| r.as_ref().map(|o| &o.final_pose).map_err(Clone::clone));
        out[r].settings[s] = SettingResult::of_motion(&tolerances[s], &trace.motion, settled, &brick.isometry());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn tool(x: f64, y: f64, z: f64, yaw_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians())
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    #[test]
    fn yaw_error_is_taken_modulo_a_half_turn() {
        let target = tool(1.0, 0.5, 0.2, 30.0);
        for (yaw, expected) in
            [(30.0, 0.0), (33.5, 3.5), (26.0, 4.0), (210.0, 0.0), (208.0, 2.0), (-150.0, 0.0), (120.0, 90.0)]
        {
            let e = PoseError::between(&tool(1.0, 0.5, 0.2, yaw), &target);
            assert!((e.yaw_deg - expected).abs() < 1e-9, "yaw {yaw}: {} expected {expected}", e.yaw_deg);
            assert!(e.position_mm.abs() < 1e-9);
        }
        let e = PoseError::between(&tool(1.03, 0.54, 0.2, 30.0), &target);
        assert!((e.position_mm - 50.0).abs() < 1e-9, "{}", e.position_mm);
    }

    #[test]
    fn tolerances_are_inclusive_and_need_both_position_and_yaw() {
        let strict = Tolerance { name: "strict".into(), position_mm: 42.5, yaw_deg: 3.5 };
        let at = |p, y| PoseError { position_mm: p, yaw_deg: y, height_mm: 0.0 }.within(&strict);
        assert!(at(42.5, 3.5) && at(0.0, 0.0));
        assert!(!at(42.6, 0.0) && !at(0.0, 3.6) && !at(f64::NAN, 0.0));
    }

    #[test]
    fn the_grasp_tolerance_is_the_widest_position_and_the_widest_yaw() {
        let t = |position_mm, yaw_deg| Tolerance { name: "x".into(), position_mm, yaw_deg };
        // Position and yaw may be widest in different settings.
        let g = grasp_tolerance(&[t(42.5, 3.5), t(60.0, 2.0), t(10.0, 4.7)]).unwrap();
        assert_eq!((g.name.as_str(), g.position_mm, g.yaw_deg), ("grasp", 60.0, 4.7));
        assert!(grasp_tolerance(&[]).is_none());
    }
}
