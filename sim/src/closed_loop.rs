//! Closed-loop attempts: a controller moves the robot step by step in the
//! simulated world of a dataset and the gripper rule decides when it grasps and
//! releases — the one implementation behind the trainer's closed-loop and wall
//! evaluation and the Python environment.
//!
//! An [`Attempt`] starts at a joint state with the brick on the feeder. Each
//! step adds the controller's joint increment, after checking the joint-space
//! edge (subdivided as the planner's edges are) against the collision world
//! under both the grasp and the place rules of [`CheckPhase`] (the most
//! permissive of the expert's rules: the feeder may be touched, the brick may
//! rest on the bricks below, 1 cm clearance elsewhere); a contact ends the
//! attempt. The gripper closes by the rule of [`crate::grasp`] (at the pick
//! height, over the brick): it holds the brick only if the brick lies between
//! its open fingers — else a miss ([`Motion::Missed`]), which ends the attempt —
//! and then carries it at the offset it had in the fingers. It opens the first
//! time, holding the brick, the TCP is within the attempt's tolerance of the
//! target (the paper's proximity rule) — the attempt ends at that release
//! ([`Motion::Released`], with where the brick was in the fingers). What becomes of the
//! released brick is the caller's: settled on the design's bricks
//! ([`settle_on_design`]) or in a wall being built
//! ([`crate::assembly::WallAssembly`]); [`score`] scores it.
//!
//! What the camera sees ([`ClosedLoopWorld::observe`]) is rendered from the
//! attempt's own state and quantised exactly as the dataset's GIFs are, so a
//! policy trained on a dataset sees the inputs it was trained on.
//!
//! Errors ([`PoseError`]): the position error is the distance between the two
//! poses' origins; the yaw error is the angle between the horizontal directions
//! of their x axes, modulo a half turn (a brick is symmetric under it).

use bricklay_schema::camera::DepthQuantisation;
use bricklay_schema::kinematics::{tcp_pose, Joints};
use bricklay_schema::meta::{BricklayMeta, GripperDescription, Tolerance};
use bricklay_schema::outcome::{Ending, GraspRule, PoseError, SettingResult};
use bricklay_schema::robot::RobotDescription;
use bricklay_schema::video::quantise_rgb;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::collision::{CheckPhase, CollisionWorld};
use crate::grasp::{self, GraspOffset, GraspOutcome, GraspRuleError};
use crate::physics::{settle, SettleConfig, SettleOutcome};
use crate::render::{Camera, Renderer};
use crate::scene::SceneLayout;
use crate::shapes::Obb;
use crate::snapshot::{brick_frame_at_tcp, BrickState, SceneSnapshot};
use crate::wall::BrickPose;

/// The part of a recorded generation config that the simulated world needs
/// again to roll policies out in it: the scene layout and the physics settings.
/// A generator config serialises with these two sections under these names
/// (`dataset-gen`'s `GenerationConfig` fields `scene` and `settle`, which its
/// tests check against this type); a reader of a dataset's `meta/bricklay.json`
/// takes them from its `config` here, in one typed place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedWorld {
    /// Where the robot, the feeder, the wall and the camera stand.
    pub scene: SceneLayout,
    /// How released bricks are settled.
    pub settle: SettleConfig,
}

impl RecordedWorld {
    /// The world of a recorded generation config (other sections are ignored);
    /// the error names the section that is missing or malformed.
    pub fn from_config(config: &serde_json::Value) -> Result<Self, String> {
        let section =
            |key: &str| config.get(key).cloned().ok_or_else(|| format!("the recorded config has no `{key}` section"));
        let scene = serde_json::from_value(section("scene")?)
            .map_err(|e| format!("`config.scene` is not a scene layout: {e}"))?;
        let settle = serde_json::from_value(section("settle")?)
            .map_err(|e| format!("`config.settle` is not a settle config: {e}"))?;
        Ok(Self { scene, settle })
    }
}

/// Why a dataset's world cannot be simulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClosedLoopError {
    /// The recorded generator config lacks the scene or physics section, or it is malformed.
    #[error("meta/bricklay.json: {0} (closed-loop needs it)")]
    RecordedConfig(String),
    /// The dataset lists no tolerance setting, so there is no release rule.
    #[error("meta/bricklay.json lists no tolerance settings (closed-loop needs one for the release)")]
    NoTolerances,
    /// The recorded gripper has no fingers to close.
    #[error("meta/bricklay.json: gripper: {0}")]
    Gripper(#[from] GraspRuleError),
    /// The recorded camera is not the one the recorded scene layout places.
    #[error("meta/bricklay.json: the camera intrinsics differ from the scene layout's camera")]
    CameraMismatch,
}

/// The simulated world of a dataset: its scene layout and physics settings (the
/// `scene` and `settle` sections of the recorded generator config), the
/// robot, gripper, camera and depth encoding, the tolerance settings and the
/// grasp rule of its gripper ([`GraspRule`]).
#[derive(Debug, Clone)]
pub struct ClosedLoopWorld {
    /// Where the robot, feeder and camera stand.
    pub layout: SceneLayout,
    /// The placed robot (base at the layout's), as the dataset describes it.
    pub robot: RobotDescription,
    /// When the gripper closes and whether it holds the brick ([`crate::grasp`]).
    pub grasp: GraspRule,
    /// The tolerance settings of the dataset, in its order.
    pub tolerances: Vec<Tolerance>,
    /// How a released brick is settled.
    pub settle: SettleConfig,
    /// The gripper's geometry.
    pub gripper: GripperDescription,
    /// The camera at the dataset's image size.
    pub camera: Camera,
    /// The 8-bit depth encoding of the depth video.
    pub depth: DepthQuantisation,
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
}

impl ClosedLoopWorld {
    /// The world a dataset was recorded in, from its `meta/bricklay.json`.
    pub fn from_meta(meta: &BricklayMeta) -> Result<Self, ClosedLoopError> {
        let RecordedWorld { scene: layout, settle } =
            RecordedWorld::from_config(&meta.config).map_err(ClosedLoopError::RecordedConfig)?;
        let k = &meta.camera.intrinsics;
        let camera = layout.camera(k.width, k.height);
        if camera.intrinsics != *k {
            return Err(ClosedLoopError::CameraMismatch);
        }
        Self::new(
            layout,
            meta.robot.clone(),
            settle,
            meta.gripper.clone(),
            camera,
            meta.camera.depth_quantisation,
            meta.tolerances.clone(),
        )
    }

    /// A world from its parts (`robot` placed by `layout`, as
    /// [`SceneLayout::robot`] returns it).
    pub fn new(
        layout: SceneLayout,
        robot: RobotDescription,
        settle: SettleConfig,
        gripper: GripperDescription,
        camera: Camera,
        depth: DepthQuantisation,
        tolerances: Vec<Tolerance>,
    ) -> Result<Self, ClosedLoopError> {
        if tolerances.is_empty() {
            return Err(ClosedLoopError::NoTolerances);
        }
        let grasp = grasp::rule_for(&gripper, &robot)?;
        let (width, height) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
        Ok(Self { layout, robot, grasp, tolerances, settle, gripper, camera, depth, width, height })
    }

    /// What the camera sees of `boxes`: RGB quantised to the GIF palette
    /// (`width × height × 3` bytes into `rgb`) and depth as its 8-bit codes
    /// (`width × height` bytes into `depth`), exactly as the dataset's videos
    /// decode. Both are cleared first.
    pub fn observe(&self, renderer: &mut Renderer, boxes: &[Obb], rgb: &mut Vec<u8>, depth: &mut Vec<u8>) {
        renderer.render(&self.camera, boxes);
        rgb.clear();
        rgb.extend(renderer.rgb().chunks_exact(3).flat_map(|c| quantise_rgb([c[0], c[1], c[2]])));
        depth.clear();
        depth.extend(renderer.depth_codes(&self.depth));
    }

    /// A renderer of this world's image size.
    pub fn renderer(&self) -> Renderer {
        Renderer::new(self.width as u32, self.height as u32)
    }
}

/// How the motion of a closed-loop attempt ended (before any settling).
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// The gripper never closed (never at the pick height over the brick).
    NotGrasped,
    /// The gripper closed at step `frame`, but the brick was not between its
    /// fingers ([`crate::grasp`]).
    Missed {
        /// The step at which the gripper closed.
        frame: usize,
        /// Why the fingers could not hold the brick.
        why: String,
    },
    /// Grasped, never within tolerance of the target.
    NoRelease,
    /// Hit something at step `frame`.
    Collision {
        /// The step at whose edge the contact was found.
        frame: usize,
        /// What touched what.
        contact: String,
    },
    /// The gripper opened at step `frame` with the TCP at `tcp`.
    Released {
        /// The step at which the gripper opened.
        frame: usize,
        /// The TCP pose there.
        tcp: Isometry3<f64>,
        /// The brick's pose there (TCP convention: `tcp` times the grip offset),
        /// which the release drops: [`brick_frame_at_tcp`] of it is its brick frame.
        held: Isometry3<f64>,
    },
}

/// What one closed-loop attempt did.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// How the motion ended (so far).
    pub motion: Motion,
    /// The TCP's closest approach to the target while holding the brick, and its frame.
    pub closest: Option<(PoseError, usize)>,
    /// The TCP's closest approach to the pick pose before the grasp.
    pub closest_to_pick: Option<PoseError>,
    /// When the gripper closed, and where the brick was in its fingers.
    pub grasp: Option<(usize, GraspOffset)>,
}

/// One closed-loop attempt in progress: the robot at its joint state, the
/// brick on the feeder or carried, in a world (the collision world and the
/// scene the camera sees, both without the brick being placed) at one
/// tolerance setting.
#[derive(Debug)]
pub struct Attempt {
    tolerance: Tolerance,
    target: Isometry3<f64>,
    world: CollisionWorld,
    scene: SceneSnapshot,
    q: Joints,
    brick: BrickState,
    grip: Isometry3<f64>,
    trace: Trace,
    done: bool,
}

impl Attempt {
    /// An attempt from joint state `start` to place a brick with the TCP at
    /// `target` at setting `tolerance`.
    pub fn new(
        world: CollisionWorld,
        scene: SceneSnapshot,
        tolerance: Tolerance,
        start: Joints,
        target: Isometry3<f64>,
    ) -> Self {
        Self {
            tolerance,
            target,
            world,
            scene,
            q: start,
            brick: BrickState::OnFeeder,
            grip: Isometry3::identity(),
            trace: Trace { motion: Motion::NotGrasped, closest: None, closest_to_pick: None, grasp: None },
            done: false,
        }
    }

    /// The robot's joint state.
    pub fn joints(&self) -> &Joints {
        &self.q
    }

    /// Where the brick being placed is.
    pub fn brick(&self) -> BrickState {
        self.brick
    }

    /// Where a carried brick sits in the fingers: its pose in the tool frame
    /// (identity before the grasp).
    pub fn grip(&self) -> &Isometry3<f64> {
        &self.grip
    }

    /// Whether the gripper holds the brick.
    pub fn gripper_closed(&self) -> bool {
        matches!(self.brick, BrickState::Carried(_))
    }

    /// The TCP target.
    pub fn target(&self) -> &Isometry3<f64> {
        &self.target
    }

    /// The tolerance setting of the release rule.
    pub fn tolerance(&self) -> &Tolerance {
        &self.tolerance
    }

    /// Whether the attempt has ended (released or collided).
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// What the attempt has done so far.
    pub fn trace(&self) -> &Trace {
        &self.trace
    }

    /// What the attempt did.
    pub fn into_trace(self) -> Trace {
        self.trace
    }

    /// The released brick came to rest at `pose` (its brick frame): from now on
    /// the camera sees it there, and the gripper is open.
    pub fn rest_at(&mut self, pose: Isometry3<f64>) {
        self.brick = BrickState::Resting(pose);
    }

    /// Every box of the scene now (for [`ClosedLoopWorld::observe`]).
    pub fn boxes(&mut self, world: &ClosedLoopWorld) -> &[Obb] {
        self.scene.at(&world.robot, &world.gripper, &self.q, self.brick)
    }

    /// Step `frame` (1-based: the state after it is frame `frame`): moves by
    /// `increment` (each joint stopped at its limit) unless the edge collides,
    /// then applies the gripper rule (module docs). Does nothing once the
    /// attempt is done.
    pub fn step(&mut self, world: &ClosedLoopWorld, increment: &Joints, frame: usize) {
        if self.done {
            return;
        }
        // The robot stops at its joint limits, as the planner keeps within them.
        let limits = &world.robot.joint_limits;
        let next: Joints = std::array::from_fn(|j| (self.q[j] + increment[j]).clamp(limits[j].min, limits[j].max));
        let carrying = self.gripper_closed();
        let collision = &mut self.world;
        let hit = collision.edge_samples(&self.q, &next).iter().find_map(|q| {
            let grasp = collision.in_collision(q, CheckPhase::Grasp)?;
            collision.in_collision(q, CheckPhase::Place).map(|_| grasp)
        });
        if let Some(contact) = hit {
            self.trace.motion = Motion::Collision { frame, contact: contact.to_string() };
            self.done = true;
            return;
        }
        self.q = next;
        let tcp = tcp_pose(&world.robot, &self.q);
        if !carrying {
            let pick = world.layout.pick_pose();
            let to_pick = PoseError::between(&tcp, &pick);
            if self.trace.closest_to_pick.is_none_or(|c| to_pick.position_mm < c.position_mm) {
                self.trace.closest_to_pick = Some(to_pick);
            }
            if grasp::closes(&world.grasp, &tcp, &pick) {
                match grasp::close(&world.grasp, &tcp, &pick) {
                    GraspOutcome::Held { grip, offset } => {
                        self.grip = grip;
                        self.brick = BrickState::Carried(tcp * grip);
                        collision.set_grip(grip);
                        collision.set_carrying(true);
                        self.trace.grasp = Some((frame, offset));
                        self.trace.motion = Motion::NoRelease;
                    }
                    GraspOutcome::Missed { offset, why } => {
                        self.trace.grasp = Some((frame, offset));
                        self.trace.motion = Motion::Missed { frame, why };
                        self.done = true;
                    }
                }
            }
            return;
        }
        let held = tcp * self.grip;
        self.brick = BrickState::Carried(held);
        let err = PoseError::between(&tcp, &self.target);
        if self.trace.closest.is_none_or(|(c, _)| err.position_mm < c.position_mm) {
            self.trace.closest = Some((err, frame));
        }
        if err.within(&self.tolerance) {
            self.trace.motion = Motion::Released { frame, tcp, held };
            self.done = true;
        }
    }
}

/// Settles a brick released at `held` (its TCP-convention pose,
/// [`Motion::Released`]'s `held`) on the design's bricks below it (`placed`,
/// fixed), with the world's settle config.
pub fn settle_on_design(
    world: &ClosedLoopWorld,
    placed: &[BrickPose],
    held: &Isometry3<f64>,
) -> Result<SettleOutcome, String> {
    settle(placed, &brick_frame_at_tcp(held), &world.settle).map_err(|e| e.to_string())
}

/// The result at `tol` of a motion that ended without a release, or of a
/// release whose brick settled as `settled` (against `design`, the brick frame
/// of the design's pose).
pub fn score(
    tol: &Tolerance,
    motion: &Motion,
    settled: Option<Result<&Isometry3<f64>, String>>,
    design: &Isometry3<f64>,
) -> SettingResult {
    let mut out = SettingResult::unfinished(tol, Ending::NotGrasped);
    match (motion, settled) {
        (Motion::NotGrasped, _) => {}
        (Motion::Missed { frame, why }, _) => {
            out.ending = Ending::MissedGrasp;
            out.frame = Some(*frame);
            out.contact = Some(why.clone());
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::links::gripper;
    use crate::trial::{run_trial, TrialConfig};
    use crate::wall::WallParams;
    use bricklay_schema::meta::default_tolerances;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// The default scene's world, with the feeder's brick moved by `shift` (m,
    /// world frame) from where the expert's trials expect it.
    fn world_with_feeder_shifted(shift: Vector3<f64>) -> ClosedLoopWorld {
        let mut layout = SceneLayout::default();
        for (p, d) in layout.feeder_pick.iter_mut().zip(shift.iter()) {
            *p += d;
        }
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let camera = layout.camera(32, 18);
        let depth = DepthQuantisation::linear8(layout.depth_near_m, layout.depth_far_m);
        ClosedLoopWorld::new(layout, robot, SettleConfig::default(), gripper(), camera, depth, default_tolerances())
            .unwrap()
    }

    const WALL: [f64; 8] = [0.0, 1.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.08];

    /// Replays the expert trial of brick `k` in `world` at `setting`; the trace
    /// and, if released, the settled brick frame.
    fn replay(
        world: &ClosedLoopWorld,
        k: usize,
        setting: &str,
    ) -> (crate::trial::Trial, Trace, Option<Isometry3<f64>>) {
        let wall = WallParams::from_array(WALL);
        let trial = run_trial(
            &SceneLayout::default(),
            &RobotDescription::irb2600_12_185(),
            &wall,
            k,
            1,
            0,
            &TrialConfig::default(),
        )
        .unwrap();
        let bricks = wall.bricks();
        let collision = CollisionWorld::for_trial(&world.layout, &world.robot, &world.gripper, &bricks, k);
        let scene = SceneSnapshot::new(&world.layout, &bricks[..k]);
        let tol = world.tolerances.iter().find(|t| t.name == setting).unwrap().clone();
        let mut attempt = Attempt::new(collision, scene, tol, trial.frames[0].joints, trial.target);
        for (t, w) in trial.frames.windows(2).enumerate() {
            let inc: Joints = std::array::from_fn(|j| w[1].joints[j] - w[0].joints[j]);
            attempt.step(world, &inc, t + 1);
        }
        let trace = attempt.into_trace();
        let settled = match &trace.motion {
            Motion::Released { held, .. } => Some(settle_on_design(world, &bricks[..k], held).unwrap().final_pose),
            _ => None,
        };
        (trial, trace, settled)
    }

    /// The expert's replay closes the gripper where its recording does: at the
    /// recorded grasp pose (the first frame whose TCP is at the pick pose, one
    /// frame before the recorded flag, which turns during the dwell there), with
    /// the brick centred in the fingers (0 mm), and places every brick.
    #[test]
    fn the_expert_replay_grasps_at_its_recorded_grasp() {
        let world = world_with_feeder_shifted(Vector3::zeros());
        for k in [0, 7, 14] {
            let (trial, trace, settled) = replay(&world, k, "strict");
            let (frame, offset) = trace.grasp.expect("grasped");
            let recorded = trial.frames.iter().position(|f| f.gripper_closed).unwrap();
            // The recorded gripper closes at the first frame at the pick pose.
            let at_pick = trial.frames.iter().position(|f| {
                let d = nalgebra::Vector3::from(f.tcp_xyz) - world.layout.pick_pose().translation.vector;
                d.norm() < 1e-6
            });
            assert_eq!(Some(frame), at_pick, "brick {k}");
            // The recording's gripper flag turns closed one frame later, during
            // the dwell at that very pose: the rule closes at the recorded grasp pose.
            assert_eq!(frame + 1, recorded, "brick {k}: closed at {frame}, recorded {recorded}");
            assert_eq!(trial.frames[frame].joints, trial.frames[recorded].joints, "brick {k}: dwell");
            for v in [offset.along_mm, offset.height_mm, offset.across_mm, offset.yaw_deg, offset.tilt_deg] {
                assert!(v.abs() < 1e-3, "brick {k}: {offset:?}");
            }
            let design = WallParams::from_array(WALL).bricks()[k].isometry();
            let e = PoseError::between(&settled.expect("released"), &design);
            assert!(e.within(&world.tolerances[0]), "brick {k}: {e:?}");
        }
    }

    /// A grasp 20 mm off the brick's centre along its length keeps the offset:
    /// the settled brick lies 20 mm off its design pose, along its length.
    #[test]
    fn the_grasp_keeps_the_bricks_offset_to_the_wall() {
        let pick = SceneLayout::default().pick_pose();
        let along = pick.rotation * Vector3::y();
        let world = world_with_feeder_shifted(along * 0.020);
        let (_, trace, settled) = replay(&world, 0, "strict");
        let (_, offset) = trace.grasp.unwrap();
        assert!((offset.along_mm.abs() - 20.0).abs() < 1e-6 && offset.across_mm.abs() < 1e-6, "{offset:?}");
        let design = WallParams::from_array(WALL).bricks()[0].isometry();
        let settled = settled.expect("released");
        let d = settled.translation.vector - design.translation.vector;
        let length_axis = design.rotation * Vector3::y();
        assert!((d.dot(&length_axis).abs() - 0.020).abs() < 0.003, "moved {d:?} along {length_axis:?}");
        assert!(d.xy().norm() < 0.023, "{d:?}");
    }

    /// The brick 30 mm off across the fingers (the open fingers leave 20 mm): a
    /// miss, ending the attempt, recorded as `missed-grasp`.
    #[test]
    fn a_closing_outside_the_fingers_is_a_miss() {
        let pick = SceneLayout::default().pick_pose();
        let across = pick.rotation * Vector3::x();
        let world = world_with_feeder_shifted(across * 0.030);
        let (trial, trace, settled) = replay(&world, 0, "strict");
        let Motion::Missed { frame, why } = &trace.motion else { panic!("{:?}", trace.motion) };
        assert!(why.contains("not between the open fingers"), "{why}");
        assert!(*frame < trial.frames.len() && settled.is_none());
        let r = score(&world.tolerances[0], &trace.motion, None, &Isometry3::identity());
        assert_eq!((r.ending, r.success, r.ending.as_str()), (Ending::MissedGrasp, false, "missed-grasp"));
    }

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
    fn ending_names_are_those_of_eval_json() {
        for e in Ending::ALL {
            assert_eq!(serde_json::to_value(e).unwrap(), serde_json::Value::String(e.as_str().into()));
        }
    }
}
