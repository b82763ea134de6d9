//! The expert asked anywhere: from any state a policy visits in a trial, the
//! joint increment the expert would make next (the DAgger label, Ross et al.
//! 2011). The expert replans the rest of its own motion from that state,
//! stage by stage, with the same straight lines, planner, collision rules and
//! timing as the recorded trial ([`super::run_trial`]), so on the recorded
//! frames it gives back the recorded increments.
//!
//! # The rules
//!
//! With the brick **on the feeder** (stage `pick`):
//! * within the column radius ([`COLUMN_RADIUS_M`] by default) horizontally of the pick point and no higher
//!   than the pre-grasp pose: straight down to the pick pose (grasp rules);
//! * otherwise: straight to the pre-grasp pose (transit rules, or grasp rules
//!   when starting below it), or, where that line is blocked or leaves the IK
//!   branch, a planned path to the pre-grasp configuration.
//!
//! With the brick **carried** (stage `carry`, the brick at its offset in the
//! fingers for every collision check):
//! * the first [`TrialConfig::dwell_frames`] − 1 frames after the fingers
//!   closed: still (the recorded dwell);
//! * within the column radius of the target's vertical and no higher than
//!   the pre-place pose: straight down to the target (place rules);
//! * within it of the pick point's vertical and below the pre-grasp pose:
//!   straight up to it (the lift, grasp rules);
//! * otherwise: back along the recorded transfer — from the nearest point of
//!   its joint path to the next waypoint, directly where that edge is free and
//!   by a planned path where not ([`rng::relabel_stream`]), then on along it;
//! * where none of these is free: straight up to the height of the pre-place
//!   pose (place rules), to start again from there.
//!
//! After the **release** (stage `released`): still for the dwell, then
//! straight up to the retreat pose.
//!
//! A state from which none of its stage's motions exists (the state itself in
//! collision, no IK solution, the planner's budget spent) is
//! [`Unrecoverable`], with the reason.
//!
//! The increment is the motion's first frame under the trial's timing: the
//! motion is timed as the recorded one is, rounded up to whole frames, and the
//! first frame taken. On a recorded frame the rest of a segment takes exactly
//! its remaining frames, so the increment is the recorded one, up to the IK
//! chain's sampling on straight lines (see the tests for the measured bound).
//!
//! The TCP is aimed at the target pose itself, as the recorded motion is,
//! whatever the brick's offset in the fingers.

use bricklay_schema::kinematics::{tcp_pose, Joints};
use bricklay_schema::visited::Stage;
use nalgebra::{Isometry3, Translation3, Vector3};

use super::{Ctx, Phase, Timeline, Trial, TrialConfig};
use crate::collision::{CheckPhase, CollisionWorld};
use crate::ik::IkSolver;
use crate::planner;
use crate::rng;
use bricklay_schema::robot::RobotDescription;

/// How far from a vertical (the pick point's or the target's) the expert
/// still goes straight down to it (m): the open fingers' travel either side of
/// the brick ([`crate::grasp::OPEN_CLEARANCE_M`]), fixed from the gripper's
/// geometry before any rollout was relabelled.
pub const COLUMN_RADIUS_M: f64 = crate::grasp::OPEN_CLEARANCE_M;

/// How close (rad, Euclidean over the joints) a state must be to the recorded
/// transfer's path to count as on it (the dataset stores joints as float32).
pub const ON_PATH_RAD: f64 = 1e-4;

/// How far past a whole number of frames the rest of a motion may run and
/// still take that number (frames): a recorded frame's float32 joints put the
/// TCP a few µm off its line, which must not add a frame to a segment whose
/// duration was a whole number of frames (a straight line at the Cartesian
/// speed limit often is). 10⁻³ of a frame is 0.1 ms at 10 fps.
pub const TIMING_SLACK_FRAMES: f64 = 1e-3;

/// A state the expert has no motion from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Unrecoverable(pub String);

/// A visited state of a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisitedState {
    /// Joint angles (rad).
    pub joints: Joints,
    /// What the gripper is doing.
    pub stage: Stage,
    /// Frames in this stage, this one included.
    pub stage_frames: u64,
    /// A carried brick's pose in the tool frame (identity when none is carried).
    pub grip: Isometry3<f64>,
}

/// The expert of one trial, ready to label states of it.
pub struct Expert<'a> {
    trial: &'a Trial,
    robot: RobotDescription,
    world: CollisionWorld,
    ik: IkSolver,
    config: TrialConfig,
    seed: u64,
    stream_task: u64,
    column_radius_m: f64,
}

impl<'a> Expert<'a> {
    /// The expert of `trial`, planned by [`super::run_trial`] with `robot`
    /// (the placed robot, [`crate::scene::SceneLayout::robot`]), in `world`
    /// (the trial's collision world), with the trial's `config`; its plans
    /// draw from streams of `(seed, stream_task, trial.k, frame)` —
    /// `stream_task` the task's index in the streams `run_trial` was given.
    pub fn new(
        trial: &'a Trial,
        robot: RobotDescription,
        world: CollisionWorld,
        config: TrialConfig,
        seed: u64,
        stream_task: u64,
    ) -> Self {
        let ik = IkSolver::new(&robot);
        Self { trial, robot, world, ik, config, seed, stream_task, column_radius_m: COLUMN_RADIUS_M }
    }

    /// The same expert with another radius of the verticals it descends
    /// straight along (m; default [`COLUMN_RADIUS_M`]): wider, it corrects
    /// sideways on the way down instead of first returning above.
    pub fn with_column_radius(mut self, metres: f64) -> Self {
        self.column_radius_m = metres;
        self
    }

    /// The expert's next joint increment at `state`, step `frame` of a
    /// rollout (module docs).
    pub fn increment(&mut self, state: &VisitedState, frame: u64) -> Result<Joints, Unrecoverable> {
        let q = state.joints;
        let tcp = tcp_pose(&self.robot, &q);
        let route = self.trial.route.clone();
        let dwell = self.config.dwell_frames.max(1) as u64;
        match state.stage {
            Stage::Pick => {
                self.world.set_carrying(false);
                let below = tcp.translation.z <= route.pre_grasp.translation.z + 1e-6;
                if below && horizontal(&tcp, &route.pick) <= self.column_radius_m {
                    if let Ok(step) = self.line_step(&q, &tcp, &route.pick, CheckPhase::Grasp) {
                        return Ok(step);
                    }
                }
                let phase = if below { CheckPhase::Grasp } else { CheckPhase::Transit };
                if let Ok(step) = self.line_step(&q, &tcp, &route.pre_grasp, phase) {
                    return Ok(step);
                }
                let goal = self
                    .ik
                    .nearest(&route.pre_grasp, &q)
                    .map_err(|e| Unrecoverable(format!("the pre-grasp pose has no IK solution near the state: {e}")))?;
                self.planned_step(&q, &goal, phase, frame)
            }
            Stage::Carry => {
                if state.stage_frames < dwell {
                    return Ok([0.0; 6]);
                }
                self.world.set_carrying(true);
                self.world.set_grip(state.grip);
                let target = self.trial.target;
                if tcp.translation.z <= route.pre_place.translation.z + 1e-6
                    && horizontal(&tcp, &target) <= self.column_radius_m
                {
                    if let Ok(step) = self.line_step(&q, &tcp, &target, CheckPhase::Place) {
                        return Ok(step);
                    }
                }
                if tcp.translation.z < route.pre_grasp.translation.z - 1e-6
                    && horizontal(&tcp, &route.pick) <= self.column_radius_m
                {
                    if let Ok(step) = self.line_step(&q, &tcp, &route.pre_grasp, CheckPhase::Grasp) {
                        return Ok(step);
                    }
                }
                let along = self.along_transfer(&q, frame);
                if along.is_ok() {
                    return along;
                }
                let up = Translation3::from(Vector3::new(
                    tcp.translation.x,
                    tcp.translation.y,
                    route.pre_place.translation.z.max(tcp.translation.z),
                ));
                let rise = Isometry3::from_parts(up, tcp.rotation);
                match self.line_step(&q, &tcp, &rise, CheckPhase::Place) {
                    Ok(step) if step.iter().any(|v| *v != 0.0) => Ok(step),
                    _ => along,
                }
            }
            Stage::Released => {
                if state.stage_frames < dwell {
                    return Ok([0.0; 6]);
                }
                self.world.set_carrying(false);
                self.line_step(&q, &tcp, &route.retreat, CheckPhase::Place)
                    .map_err(|e| Unrecoverable(format!("no retreat from the released brick: {e}")))
            }
        }
    }

    /// The first frame of the straight line from `tcp` (the TCP at `q`) to `to`.
    fn line_step(
        &mut self,
        q: &Joints,
        tcp: &Isometry3<f64>,
        to: &Isometry3<f64>,
        phase: CheckPhase,
    ) -> Result<Joints, String> {
        if let Some(contact) = self.world.in_collision(q, phase) {
            return Err(format!("the state is in collision: {contact}"));
        }
        let mut ctx = Ctx { ik: self.ik.clone(), world: &mut self.world, config: &self.config, ik_calls: 0 };
        let line = ctx.line("correction", q, tcp, to, phase).map_err(|e| e.to_string())?;
        Ok(self.first_frame(&line, true))
    }

    /// Back along the recorded transfer (module docs).
    fn along_transfer(&mut self, q: &Joints, frame: u64) -> Result<Joints, Unrecoverable> {
        let path = &self.trial.route.transfer;
        let (segment, s, distance) = nearest_on_path(path, q);
        // On the path at a waypoint: on to the one after it; anywhere else: to
        // the end of the nearest segment (the pre-place configuration, past
        // the path's end).
        let next = if distance <= ON_PATH_RAD && s >= 1.0 - 1e-12 { segment + 2 } else { segment + 1 };
        if next >= path.len() && distance <= ON_PATH_RAD {
            return Err(Unrecoverable("at the end of the transfer, but the descent to the target is blocked".into()));
        }
        let waypoint = path[next.min(path.len() - 1)];
        if distance <= ON_PATH_RAD || self.world.edge_free(q, &waypoint, CheckPhase::Transit).is_ok() {
            return Ok(self.first_frame(&[*q, waypoint], false));
        }
        self.planned_step(q, &waypoint, CheckPhase::Transit, frame)
    }

    /// The first frame of a path planned from `q` to `goal`.
    fn planned_step(
        &mut self,
        q: &Joints,
        goal: &Joints,
        phase: CheckPhase,
        frame: u64,
    ) -> Result<Joints, Unrecoverable> {
        let mut stream = rng::relabel_stream(self.seed, self.stream_task, self.trial.k as u64, frame);
        let plan = planner::plan(&self.world, phase, q, goal, &self.config.planner, &mut stream)
            .map_err(|e| Unrecoverable(format!("no path back to the expert's motion: {e}")))?;
        Ok(self.first_frame(&plan.path[..2.min(plan.path.len())], false))
    }

    /// The first frame of `path` timed as the recorded motion is (a straight
    /// line's TCP speed limited when `cartesian`), as an increment from its
    /// start; zero for a path of no duration.
    fn first_frame(&self, path: &[Joints], cartesian: bool) -> Joints {
        let start = path[0];
        let mut timeline = Timeline {
            robot: &self.robot,
            config: &self.config,
            joints: vec![start],
            marks: vec![(false, Phase::Transfer)],
            slack_frames: TIMING_SLACK_FRAMES,
        };
        timeline.polyline(path, cartesian.then_some(&self.robot), false, Phase::Transfer);
        match timeline.joints.get(1) {
            Some(next) => std::array::from_fn(|j| next[j] - start[j]),
            None => [0.0; 6],
        }
    }
}

/// The horizontal distance between two poses' origins (m).
fn horizontal(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).xy().norm()
}

/// The point of the joint path `path` nearest `q`: its segment, the parameter
/// along it (0…1) and the distance (rad); ties go to the earlier segment.
fn nearest_on_path(path: &[Joints], q: &Joints) -> (usize, f64, f64) {
    let mut best = (0, 0.0, f64::INFINITY);
    for (i, w) in path.windows(2).enumerate() {
        let d: [f64; 6] = std::array::from_fn(|j| w[1][j] - w[0][j]);
        let len2: f64 = d.iter().map(|v| v * v).sum();
        let s = if len2 > 0.0 {
            ((0..6).map(|j| (q[j] - w[0][j]) * d[j]).sum::<f64>() / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let dist = (0..6).map(|j| (w[0][j] + s * d[j] - q[j]).powi(2)).sum::<f64>().sqrt();
        if dist < best.2 {
            best = (i, s, dist);
        }
    }
    if path.len() == 1 {
        let dist = (0..6).map(|j| (path[0][j] - q[j]).powi(2)).sum::<f64>().sqrt();
        best = (0, 1.0, dist);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lhs::sample_balanced;
    use crate::links;
    use crate::scene::SceneLayout;
    use crate::trial::run_trial;
    use crate::wall::WallParams;

    fn stage_of(trial: &Trial, t: usize) -> (Stage, u64) {
        let closed = |i: usize| trial.frames[i].gripper_closed;
        let grasped = (0..=t).any(closed);
        let stage = if closed(t) {
            Stage::Carry
        } else if grasped {
            Stage::Released
        } else {
            Stage::Pick
        };
        let mut frames = 1;
        while t >= frames as usize && closed(t - frames as usize) == closed(t) {
            frames += 1;
        }
        (stage, frames)
    }

    fn expert_of<'a>(trial: &'a Trial, layout: &SceneLayout, wall: &WallParams, config: TrialConfig) -> Expert<'a> {
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let world = CollisionWorld::for_trial(layout, &robot, &links::gripper(), &wall.bricks(), trial.k);
        Expert::new(trial, robot, world, config, 7, trial.task_index)
    }

    /// Relabelling the recorded frames gives back the recorded increments
    /// (within 10⁻⁴ rad; measured: 4.4·10⁻⁶): at every frame of three trials (walls of two classes, first and upper
    /// courses), from the joints rounded to float32 as a dataset stores them.
    #[test]
    fn the_expert_at_its_own_frames_gives_back_its_increments() {
        let layout = SceneLayout::default();
        let config = TrialConfig::default();
        let designs = sample_balanced(5, 5);
        let walls = [designs[0].1, designs[3].1];
        let mut worst: f64 = 0.0;
        let mut frames = 0;
        for (w, wall) in walls.iter().enumerate() {
            for k in [0, 7, 13] {
                let trial = run_trial(&layout, &RobotDescription::irb2600_12_185(), wall, k, 7, w as u64, &config)
                    .expect("the trial plans");
                let mut expert = expert_of(&trial, &layout, wall, config);
                for t in 0..trial.frames.len() {
                    let (stage, stage_frames) = stage_of(&trial, t);
                    let joints = trial.frames[t].joints.map(|v| v as f32 as f64);
                    let state = VisitedState { joints, stage, stage_frames, grip: Isometry3::identity() };
                    let label = expert.increment(&state, t as u64).unwrap_or_else(|e| panic!("frame {t}: {e}"));
                    let next = trial.frames.get(t + 1).map_or(trial.frames[t].joints, |f| f.joints);
                    let recorded: Joints = std::array::from_fn(|j| next[j] - trial.frames[t].joints[j]);
                    let err = (0..6).map(|j| (label[j] - recorded[j]).abs()).fold(0.0, f64::max);
                    assert!(
                        err < 1e-4,
                        "wall {w} brick {k} frame {t} ({:?}, {stage:?} {stage_frames}): label {label:?}, recorded {recorded:?}",
                        trial.frames[t].phase
                    );
                    worst = worst.max(err);
                    frames += 1;
                }
            }
        }
        eprintln!("{frames} frames: largest joint difference {worst:.2e} rad");
    }

    /// Off the recorded motion, the expert steers back: a state pushed 3 cm
    /// sideways during the grasp descent is labelled towards the pick, one
    /// lifted off the transfer towards it, and a carried brick held still at
    /// the dwell.
    #[test]
    fn off_its_motion_the_expert_steers_back() {
        let layout = SceneLayout::default();
        let config = TrialConfig::default();
        let wall = sample_balanced(5, 5)[0].1;
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let trial = run_trial(&layout, &RobotDescription::irb2600_12_185(), &wall, 3, 7, 0, &config).unwrap();
        let mut expert = expert_of(&trial, &layout, &wall, config);
        let ik = IkSolver::new(&robot);
        // In the descent, 5 cm above the pick: 15 mm off to the side (inside
        // the column) the expert descends to the pick; 30 mm off it rises to
        // the pre-grasp pose first.
        let distance =
            |q: &Joints, to: &Isometry3<f64>| (tcp_pose(&robot, q).translation.vector - to.translation.vector).norm();
        for (side, towards) in [(0.015, trial.route.pick), (0.03, trial.route.pre_grasp)] {
            let off = Translation3::new(side, 0.0, 0.05) * trial.route.pick;
            let q = ik.nearest(&off, &trial.frames[0].joints).unwrap();
            let state = VisitedState { joints: q, stage: Stage::Pick, stage_frames: 5, grip: Isometry3::identity() };
            let step = expert.increment(&state, 9).unwrap();
            let next: Joints = std::array::from_fn(|j| q[j] + step[j]);
            let (before, after) = (distance(&q, &towards), distance(&next, &towards));
            assert!(after < before - 0.005, "{side} m off: {before} → {after}");
        }
        // In the transfer, pushed off its path.
        let mid = trial.frames.iter().position(|f| f.phase == Phase::Transfer).unwrap() + 2;
        let mut pushed = trial.frames[mid].joints;
        pushed[1] -= 0.05;
        let state = VisitedState { joints: pushed, stage: Stage::Carry, stage_frames: 20, grip: Isometry3::identity() };
        let step = expert.increment(&state, 30).unwrap();
        let (_, _, before) = nearest_on_path(&trial.route.transfer, &pushed);
        let next: Joints = std::array::from_fn(|j| pushed[j] + step[j]);
        let (_, _, after) = nearest_on_path(&trial.route.transfer, &next);
        assert!(after < before, "{before} → {after}");
        // Past the end of the transfer, off to the side of the pre-place
        // configuration: back to it.
        let end = *trial.route.transfer.last().unwrap();
        let mut beyond = end;
        beyond[0] += 0.08;
        let state = VisitedState { joints: beyond, stage: Stage::Carry, stage_frames: 20, grip: Isometry3::identity() };
        let step = expert.increment(&state, 40).expect("back to the pre-place configuration");
        let gap = |q: &Joints| (0..6).map(|j| (q[j] - end[j]).powi(2)).sum::<f64>().sqrt();
        let next: Joints = std::array::from_fn(|j| beyond[j] + step[j]);
        assert!(gap(&next) < gap(&beyond), "{} → {}", gap(&beyond), gap(&next));
        let state = VisitedState {
            joints: trial.frames[mid].joints,
            stage: Stage::Carry,
            stage_frames: 1,
            grip: Isometry3::identity(),
        };
        assert_eq!(expert.increment(&state, 1).unwrap(), [0.0; 6]);
    }

    #[test]
    fn a_state_in_collision_is_unrecoverable() {
        let layout = SceneLayout::default();
        let config = TrialConfig::default();
        let wall = sample_balanced(5, 5)[0].1;
        let trial = run_trial(&layout, &RobotDescription::irb2600_12_185(), &wall, 3, 7, 0, &config).unwrap();
        let mut expert = expert_of(&trial, &layout, &wall, config);
        // The arm folded down through the floor.
        let state = VisitedState {
            joints: [0.0, 1.4, 0.5, 0.0, 0.5, 0.0],
            stage: Stage::Pick,
            stage_frames: 3,
            grip: Isometry3::identity(),
        };
        let err = expert.increment(&state, 3).unwrap_err();
        assert!(err.0.contains("collision") || err.0.contains("no path"), "{err}");
    }
}
