//! The expert motion of one trial (DESIGN §2): home → pre-grasp above the feeder
//! → straight descent to the grasp → close → lift → Bi-RRT in joint space to the
//! pre-place pose above the target → straight descent → release → retreat up.
//!
//! Trial k places brick k with bricks 0..k−1 on the wall. The motion is built
//! from segments, each a joint-space polyline: straight Cartesian lines are
//! solved by IK every [`TrialConfig::cartesian_step`] metres, each solution the
//! one nearest the previous ([`IkSolver::nearest`] chaining), and every piece is
//! collision-checked with [`CollisionWorld::edge_free`] under the segment's
//! [`CheckPhase`].
//!
//! # Choices
//!
//! * Home is the tool-down pose [`TrialConfig::home_height`] above the feeder's
//!   pick point, the IK solution nearest "upper arm up, forearm forward, tool
//!   down" — the same for every design, far from any wall.
//! * The target pose is solved at the brick itself for both yaws (the brick is
//!   symmetric under a half turn about z) and all IK solutions; they are tried
//!   in order of joint distance from the configuration after the lift, and the
//!   first whose descent and retreat are collision-free (and whose pre-place
//!   configuration is free under transit rules) is used. Its descent is the
//!   chain up from the target, reversed. Where the pre-place (or retreat) pose
//!   at the configured height is out of reach — bricks close to the base and
//!   high on the wall meet the J3 limit — 2/3 and then 1/3 of the height is
//!   used ([`APPROACH_FRACTIONS`]).
//! * Planning uses the stream [`crate::rng::plan_stream`]`(seed, task, k,
//!   attempt)`; a failed attempt is retried with the next attempt's stream, up to
//!   [`TrialConfig::max_attempts`].
//!
//! # Time
//!
//! Each polyline piece takes `max_i |Δq_i| / (speed_fraction · vmax_i)` seconds
//! (and, on Cartesian lines, at least `|Δx| / cartesian_speed`); a segment's
//! duration is rounded up to whole frames at `fps` and its frames are the
//! polyline sampled at equal times, so every segment ends exactly on a frame
//! and no joint moves faster than `speed_fraction · vmax_i` between frames.
//! The grasp and the release each hold still for [`TrialConfig::dwell_frames`]
//! frames.

use std::f64::consts::PI;

use bricklay_schema::kinematics::{tcp_pose, to_xyz_quat, Joints};
use bricklay_schema::robot::RobotDescription;
use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::collision::{CheckPhase, CollisionWorld, Contact};
use crate::ik::{IkError, IkSolver};
use crate::links;
use crate::planner::{self, PlanError, PlanStats, PlannerConfig};
use crate::rng;
use crate::scene::{tool_down, SceneLayout};
use crate::wall::{BrickPose, WallParams, BRICKS};

/// Settings of the expert motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrialConfig {
    /// Frames per second.
    pub fps: f64,
    /// Fraction of each joint's maximum speed used (0, 1].
    pub speed_fraction: f64,
    /// TCP speed limit on straight Cartesian lines (m/s).
    pub cartesian_speed: f64,
    /// Home: TCP height above the feeder's pick point (m).
    pub home_height: f64,
    /// Pre-grasp (and lift) height above the pick point (m).
    pub grasp_approach: f64,
    /// Pre-place height above the target (m).
    pub place_approach: f64,
    /// Retreat height above the target after release (m).
    pub retreat: f64,
    /// Frames held still at the grasp and at the release.
    pub dwell_frames: usize,
    /// IK step along straight lines (m).
    pub cartesian_step: f64,
    /// Bi-RRT budget and smoothing.
    pub planner: PlannerConfig,
    /// Planning attempts (each with a fresh stream) before giving up.
    pub max_attempts: u32,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            fps: 10.0,
            speed_fraction: 0.5,
            cartesian_speed: 0.25,
            home_height: 0.45,
            grasp_approach: 0.15,
            place_approach: 0.15,
            retreat: 0.15,
            dwell_frames: 3,
            cartesian_step: 0.005,
            planner: PlannerConfig::default(),
            max_attempts: 5,
        }
    }
}

impl TrialConfig {
    /// Checks that every setting is usable.
    pub fn validate(&self) -> Result<(), TrialError> {
        let bad = |what: &str| Err(TrialError::InvalidConfig { reason: what.to_string() });
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.fps) {
            return bad("fps must be positive");
        }
        if !(positive(self.speed_fraction) && self.speed_fraction <= 1.0) {
            return bad("speed_fraction must be in (0, 1]");
        }
        if !positive(self.cartesian_speed) || !positive(self.cartesian_step) {
            return bad("cartesian_speed and cartesian_step must be positive");
        }
        if ![self.home_height, self.grasp_approach, self.place_approach, self.retreat].into_iter().all(positive) {
            return bad("heights must be positive");
        }
        if self.home_height < self.grasp_approach {
            return bad("home_height must be at least grasp_approach");
        }
        if self.max_attempts == 0 {
            return bad("max_attempts must be at least 1");
        }
        let p = &self.planner;
        if !positive(p.step) || !(0.0..=1.0).contains(&p.goal_bias) || p.max_nodes < 2 {
            return bad("planner step must be positive, goal_bias in [0, 1], max_nodes ≥ 2");
        }
        Ok(())
    }
}

/// What the robot is doing in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Home and the way down to the pre-grasp pose.
    Approach,
    /// Straight down to the brick on the feeder.
    GraspDescent,
    /// Holding still while the gripper closes.
    Grasp,
    /// Straight up off the feeder.
    Lift,
    /// The planned joint-space motion to the pre-place pose.
    Transfer,
    /// Straight down to the target.
    PlaceDescent,
    /// Holding still while the gripper opens.
    Release,
    /// Straight up from the placed brick.
    Retreat,
}

/// One frame of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Joint angles (rad).
    pub joints: Joints,
    /// TCP position (m) and orientation (quaternion x, y, z, w; w ≥ 0).
    pub tcp_xyz: [f64; 3],
    /// TCP orientation (quaternion x, y, z, w; w ≥ 0).
    pub tcp_quat: [f64; 4],
    /// The placement TCP pose of this trial.
    pub target_xyz: [f64; 3],
    /// Its orientation (quaternion x, y, z, w).
    pub target_quat: [f64; 4],
    /// Whether the gripper is closed (holding the brick).
    pub gripper_closed: bool,
    /// The part of the motion this frame belongs to.
    pub phase: Phase,
}

/// Deterministic statistics of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrialStats {
    /// The successful plan's statistics.
    pub plan: PlanStats,
    /// Planning attempts used (1 when the first succeeded).
    pub attempts: u32,
    /// IK solutions computed for the straight lines and the target.
    pub ik_calls: u64,
    /// Configurations collision-checked in the whole trial.
    pub checks: u64,
}

/// The expert motion of one trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// The task (wall design) of the trial.
    pub task_index: u64,
    /// Trial index = index of the brick placed.
    pub k: usize,
    /// Where the brick goes.
    pub brick: BrickPose,
    /// The TCP pose at the release (the brick's pose, with the chosen yaw).
    pub target: Isometry3<f64>,
    /// Yaw of the tool's x axis at the release (the brick's yaw or yaw + π).
    pub place_yaw: f64,
    /// The joint configuration the trial starts and ends in (rad).
    pub home: Joints,
    /// The recorded frames, at the dataset's rate.
    pub frames: Vec<Frame>,
    /// The motion's waypoints, which the expert follows again from states off
    /// its frames ([`expert`]).
    pub route: Route,
    /// How the motion was found.
    pub stats: TrialStats,
}

/// The waypoints of a trial's motion: the poses its straight lines run between
/// and the planned transfer.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// The TCP at the grasp (the brick centred in the fingers on the feeder).
    pub pick: Isometry3<f64>,
    /// Above it: where the approach ends, the descent starts and the lift ends.
    pub pre_grasp: Isometry3<f64>,
    /// The planned transfer, from the end of the lift to the pre-place
    /// configuration (rad); each edge is its own run of frames.
    pub transfer: Vec<Joints>,
    /// The TCP where the place descent starts (above the target).
    pub pre_place: Isometry3<f64>,
    /// The TCP where the retreat ends (above the target).
    pub retreat: Isometry3<f64>,
}

impl Trial {
    /// Index of the first frame with the gripper open after it was closed (the
    /// release).
    pub fn release_frame(&self) -> Option<usize> {
        let grasp = self.frames.iter().position(|f| f.gripper_closed)?;
        self.frames[grasp..].iter().position(|f| !f.gripper_closed).map(|i| i + grasp)
    }
}

/// Why a trial has no expert motion.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrialError {
    #[error("trial {k} does not exist: a wall has {BRICKS} bricks")]
    /// The trial's brick is not on the wall.
    NoSuchBrick {
        /// The trial (brick) index.
        k: usize,
    },
    #[error("invalid trial config: {reason}")]
    /// The trial config is unusable.
    InvalidConfig {
        /// Why.
        reason: String,
    },
    #[error("{stage}: pose (xyz {xyz:?}, quat {quat:?}) has no IK solution: {source}")]
    /// A pose of the motion has no inverse-kinematics solution.
    Unreachable {
        /// The part of the motion.
        stage: &'static str,
        /// The pose's position (m).
        xyz: [f64; 3],
        /// Its orientation (quaternion x, y, z, w).
        quat: [f64; 4],
        /// Why.
        source: IkError,
    },
    #[error("{stage}: the straight-line motion jumps between IK branches near xyz {xyz:?}")]
    /// A straight line cannot be followed on one IK branch.
    Discontinuous {
        /// The part of the motion.
        stage: &'static str,
        /// Near where the branch changes (m).
        xyz: [f64; 3],
    },
    #[error("{stage}: in collision: {contact}")]
    /// A straight line of the motion is in collision.
    Blocked {
        /// The part of the motion.
        stage: &'static str,
        /// What touches.
        contact: Contact,
    },
    #[error(
        "brick {brick}: none of {candidates} IK solutions at the target has a free descent and retreat; last: {last}"
    )]
    /// No IK solution at the target has a free descent and retreat.
    NoFreePlacement {
        /// The brick.
        brick: usize,
        /// IK solutions tried.
        candidates: usize,
        /// The last one's failure.
        last: Box<TrialError>,
    },
    #[error("brick {brick}: planning failed after {attempts} attempt(s): {last}")]
    /// The joint-space planner failed on every attempt.
    Planning {
        /// The brick.
        brick: usize,
        /// Attempts made.
        attempts: u32,
        /// The last attempt's failure.
        last: PlanError,
    },
}

/// Largest joint change between consecutive IK solutions on a straight line
/// before it counts as a jump between branches (rad).
const MAX_IK_STEP: f64 = 0.25;

/// The home configuration of a layout.
pub fn home_configuration(
    layout: &SceneLayout,
    robot: &RobotDescription,
    config: &TrialConfig,
) -> Result<Joints, TrialError> {
    let ik = IkSolver::new(robot);
    let pose = above(&layout.pick_pose(), config.home_height);
    let base = robot.base_pose.xyz;
    let [fx, fy, _] = layout.feeder_pick;
    let reference = [(fy - base[1]).atan2(fx - base[0]), 0.0, 0.0, 0.0, PI / 2.0, 0.0];
    ik.nearest(&pose, &reference).map_err(|source| unreachable("home", &pose, source))
}

/// Plans trial `k` of task `task_index` (wall `wall`, robot model `robot`
/// placed by `layout`), see the module documentation.
pub fn run_trial(
    layout: &SceneLayout,
    robot: &RobotDescription,
    wall: &WallParams,
    k: usize,
    seed: u64,
    task_index: u64,
    config: &TrialConfig,
) -> Result<Trial, TrialError> {
    config.validate()?;
    if k >= BRICKS {
        return Err(TrialError::NoSuchBrick { k });
    }
    let robot = layout.robot(robot.clone());
    let gripper = links::gripper();
    let bricks = wall.bricks();
    let brick = bricks[k];
    let mut world = CollisionWorld::for_trial(layout, &robot, &gripper, &bricks, k);
    let mut ctx = Ctx { ik: IkSolver::new(&robot), world: &mut world, config, ik_calls: 0 };

    // Pick.
    let home = home_configuration(layout, &robot, config)?;
    let pick = layout.pick_pose();
    let pre_grasp = above(&pick, config.grasp_approach);
    let home_pose = tcp_pose(&robot, &home);
    ctx.world.set_carrying(false);
    if let Some(contact) = ctx.world.in_collision(&home, CheckPhase::Transit) {
        return Err(TrialError::Blocked { stage: "home", contact });
    }
    let approach = ctx.line("approach", &home, &home_pose, &pre_grasp, CheckPhase::Transit)?;
    let q_pre_grasp = *approach.last().unwrap();
    let descent = ctx.line("grasp descent", &q_pre_grasp, &pre_grasp, &pick, CheckPhase::Grasp)?;
    let q_grasp = *descent.last().unwrap();
    ctx.world.set_carrying(true);
    let lift = ctx.line("lift", &q_grasp, &pick, &pre_grasp, CheckPhase::Grasp)?;
    let q_lift = *lift.last().unwrap();

    // Place: choose the target solution, then plan to its pre-place pose.
    let placement = ctx.choose_placement(&brick, &q_lift)?;
    ctx.world.set_carrying(true);
    let (plan, attempts) = ctx.plan_transfer(&q_lift, &placement.descent[0], (seed, task_index, k))?;

    let target = placement.target;
    let frames = trial_frames(&robot, config, &home, [&approach, &descent, &lift], &plan.path, &placement);
    let ik_calls = ctx.ik_calls;
    let route = Route {
        pick,
        pre_grasp,
        transfer: plan.path.clone(),
        pre_place: tcp_pose(&robot, &placement.descent[0]),
        retreat: tcp_pose(&robot, placement.retreat.last().expect("a line has its start")),
    };
    Ok(Trial {
        task_index,
        k,
        brick,
        target,
        place_yaw: placement.yaw,
        home,
        frames,
        route,
        stats: TrialStats { plan: plan.stats, attempts, ik_calls, checks: world.checks() },
    })
}

/// The trial's frames on the timeline: home, the pick's three lines
/// (`approach`, `descent`, `lift`), the transfer's edges, the placement's
/// descent and retreat, with the grasp and release dwells between.
fn trial_frames(
    robot: &RobotDescription,
    config: &TrialConfig,
    home: &Joints,
    [approach, descent, lift]: [&[Joints]; 3],
    transfer: &[Joints],
    placement: &Placement,
) -> Vec<Frame> {
    let (target_xyz, target_quat) = to_xyz_quat(&placement.target);
    let mut timeline =
        Timeline { robot, config, joints: vec![*home], marks: vec![(false, Phase::Approach)], slack_frames: 1e-9 };
    timeline.polyline(approach, Some(robot), false, Phase::Approach);
    timeline.polyline(descent, Some(robot), false, Phase::GraspDescent);
    timeline.dwell(true, Phase::Grasp);
    timeline.polyline(lift, Some(robot), true, Phase::Lift);
    // Each planned edge on whole frames, so frame-to-frame motion follows the
    // checked edges exactly.
    for edge in transfer.windows(2) {
        timeline.polyline(edge, None, true, Phase::Transfer);
    }
    timeline.polyline(&placement.descent, Some(robot), true, Phase::PlaceDescent);
    timeline.dwell(false, Phase::Release);
    timeline.polyline(&placement.retreat, Some(robot), false, Phase::Retreat);
    timeline
        .joints
        .iter()
        .zip(&timeline.marks)
        .map(|(q, &(gripper_closed, phase))| {
            let (tcp_xyz, tcp_quat) = to_xyz_quat(&tcp_pose(robot, q));
            Frame { joints: *q, tcp_xyz, tcp_quat, target_xyz, target_quat, gripper_closed, phase }
        })
        .collect()
}

/// `pose` raised by `height` along world z.
fn above(pose: &Isometry3<f64>, height: f64) -> Isometry3<f64> {
    Translation3::from(Vector3::new(0.0, 0.0, height)) * pose
}

fn unreachable(stage: &'static str, pose: &Isometry3<f64>, source: IkError) -> TrialError {
    let (xyz, quat) = to_xyz_quat(pose);
    TrialError::Unreachable { stage, xyz, quat, source }
}

struct Placement {
    yaw: f64,
    target: Isometry3<f64>,
    /// Pre-place → target.
    descent: Vec<Joints>,
    /// Target → retreat pose.
    retreat: Vec<Joints>,
}

struct Ctx<'a> {
    ik: IkSolver,
    world: &'a mut CollisionWorld,
    config: &'a TrialConfig,
    ik_calls: u64,
}

impl Ctx<'_> {
    /// The carried brick's transfer from `from` to `to`, planned with up to
    /// `max_attempts` streams of `(seed, task, brick)`; the plan and the
    /// attempts it took. A start or goal in collision is not tried again.
    fn plan_transfer(
        &mut self,
        from: &Joints,
        to: &Joints,
        (seed, task_index, k): (u64, u64, usize),
    ) -> Result<(planner::Plan, u32), TrialError> {
        let config = self.config;
        let mut last = None;
        for attempt in 0..config.max_attempts {
            let mut stream = rng::plan_stream(seed, task_index, k as u64, attempt);
            match planner::plan(self.world, CheckPhase::Transit, from, to, &config.planner, &mut stream) {
                Ok(plan) => return Ok((plan, attempt + 1)),
                Err(e @ (PlanError::StartInCollision { .. } | PlanError::GoalInCollision { .. })) => {
                    last = Some(e);
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        Err(TrialError::Planning { brick: k, attempts: config.max_attempts, last: last.expect("at least one attempt") })
    }

    /// The IK chain along the straight line `from → to` starting at `q0` (which
    /// puts the TCP at `from`), each piece collision-checked under `phase`.
    fn line(
        &mut self,
        stage: &'static str,
        q0: &Joints,
        from: &Isometry3<f64>,
        to: &Isometry3<f64>,
        phase: CheckPhase,
    ) -> Result<Vec<Joints>, TrialError> {
        let distance = (to.translation.vector - from.translation.vector).norm();
        let n = ((distance / self.config.cartesian_step).ceil() as usize).max(1);
        let mut out = Vec::with_capacity(n + 1);
        out.push(*q0);
        for j in 1..=n {
            let t = j as f64 / n as f64;
            let pose = from.lerp_slerp(to, t);
            let prev = *out.last().unwrap();
            self.ik_calls += 1;
            let q = self.ik.nearest(&pose, &prev).map_err(|source| unreachable(stage, &pose, source))?;
            if (0..6).any(|i| (q[i] - prev[i]).abs() > MAX_IK_STEP) {
                return Err(TrialError::Discontinuous { stage, xyz: pose.translation.vector.into() });
            }
            self.world.edge_free(&prev, &q, phase).map_err(|contact| TrialError::Blocked { stage, contact })?;
            out.push(q);
        }
        Ok(out)
    }

    /// The target solution with a free descent and retreat, nearest `q_lift`.
    fn choose_placement(&mut self, brick: &BrickPose, q_lift: &Joints) -> Result<Placement, TrialError> {
        let mut candidates = Vec::new();
        let mut last_ik = None;
        for yaw in [brick.yaw, brick.yaw + PI] {
            let [x, y, z] = brick.centre;
            let target = Isometry3::from_parts(Translation3::new(x, y, z), tool_down(yaw));
            self.ik_calls += 1;
            match self.ik.solve_within_limits(&target) {
                Ok(solutions) => {
                    for q in solutions {
                        let d: f64 = (0..6).map(|i| (q[i] - q_lift[i]).powi(2)).sum();
                        candidates.push((d, yaw, target, q));
                    }
                }
                Err(e) => last_ik = Some(unreachable("target", &target, e)),
            }
        }
        if candidates.is_empty() {
            return Err(last_ik.unwrap());
        }
        // Stable: ties keep the yaw-then-solution order.
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        let count = candidates.len();
        let mut last = None;
        for (_, yaw, target, q) in candidates {
            match self.try_placement(yaw, &target, &q) {
                Ok(p) => return Ok(p),
                Err(e) => last = Some(e),
            }
        }
        Err(TrialError::NoFreePlacement { brick: brick.index, candidates: count, last: Box::new(last.unwrap()) })
    }

    fn try_placement(&mut self, yaw: f64, target: &Isometry3<f64>, q: &Joints) -> Result<Placement, TrialError> {
        self.world.set_carrying(true);
        if let Some(contact) = self.world.in_collision(q, CheckPhase::Place) {
            return Err(TrialError::Blocked { stage: "target", contact });
        }
        let descent = self.up_from_target("place descent", q, target, self.config.place_approach, true)?;
        let retreat = self.up_from_target("retreat", q, target, self.config.retreat, false)?;
        let mut descent_down = descent.clone();
        descent_down.reverse();
        Ok(Placement { yaw, target: *target, descent: descent_down, retreat })
    }

    /// The straight line up from the target by `height`, or by a lower height
    /// ([`APPROACH_FRACTIONS`]) where the full one is out of reach (bricks close
    /// to the base, high on the wall, meet the J3 limit before 15 cm). The end
    /// must be free under transit rules.
    fn up_from_target(
        &mut self,
        stage: &'static str,
        q: &Joints,
        target: &Isometry3<f64>,
        height: f64,
        carrying: bool,
    ) -> Result<Vec<Joints>, TrialError> {
        self.world.set_carrying(carrying);
        let mut last = None;
        for fraction in APPROACH_FRACTIONS {
            let line = match self.line(stage, q, target, &above(target, height * fraction), CheckPhase::Place) {
                Ok(line) => line,
                Err(e) => {
                    last = Some(e);
                    continue;
                }
            };
            match self.world.in_collision(line.last().unwrap(), CheckPhase::Transit) {
                None => return Ok(line),
                Some(contact) => last = Some(TrialError::Blocked { stage, contact }),
            }
        }
        Err(last.unwrap())
    }
}

/// Fractions of the configured approach and retreat heights tried in turn.
pub const APPROACH_FRACTIONS: [f64; 3] = [1.0, 2.0 / 3.0, 1.0 / 3.0];

/// Frames as they are laid down.
struct Timeline<'a> {
    robot: &'a RobotDescription,
    config: &'a TrialConfig,
    joints: Vec<Joints>,
    marks: Vec<(bool, Phase)>,
    /// How far past a whole number of frames a polyline may run and still take
    /// that number (frames; rounding).
    slack_frames: f64,
}

impl Timeline<'_> {
    /// Appends the frames of a polyline whose first point is the last frame.
    /// `cartesian`: the robot whose TCP speed is limited on this polyline.
    fn polyline(&mut self, path: &[Joints], cartesian: Option<&RobotDescription>, closed: bool, phase: Phase) {
        let speeds: [f64; 6] = std::array::from_fn(|i| self.robot.max_joint_speeds[i] * self.config.speed_fraction);
        let durations: Vec<f64> = path
            .windows(2)
            .map(|w| {
                let joint = (0..6).map(|i| (w[1][i] - w[0][i]).abs() / speeds[i]).fold(0.0, f64::max);
                let tcp = cartesian.map_or(0.0, |r| {
                    let a = tcp_pose(r, &w[0]).translation.vector;
                    let b = tcp_pose(r, &w[1]).translation.vector;
                    (b - a).norm() / self.config.cartesian_speed
                });
                joint.max(tcp)
            })
            .collect();
        let total: f64 = durations.iter().sum();
        if total <= 0.0 {
            return;
        }
        let n = ((total * self.config.fps - self.slack_frames).ceil() as usize).max(1);
        let scale = total / n as f64; // polyline seconds per frame
        let mut piece = 0;
        let mut piece_start = 0.0;
        for m in 1..=n {
            let q = if m == n {
                *path.last().unwrap()
            } else {
                let t = m as f64 * scale;
                while piece + 1 < durations.len() && piece_start + durations[piece] < t {
                    piece_start += durations[piece];
                    piece += 1;
                }
                let s =
                    if durations[piece] > 0.0 { ((t - piece_start) / durations[piece]).clamp(0.0, 1.0) } else { 1.0 };
                crate::collision::lerp(&path[piece], &path[piece + 1], s)
            };
            self.joints.push(q);
            self.marks.push((closed, phase));
        }
    }

    fn dwell(&mut self, closed: bool, phase: Phase) {
        let q = *self.joints.last().unwrap();
        for _ in 0..self.config.dwell_frames.max(1) {
            self.joints.push(q);
            self.marks.push((closed, phase));
        }
    }
}

pub mod expert;

#[cfg(test)]
mod tests;
