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
//! attempt. The gripper closes the first time the TCP is within
//! [`ClosedLoopWorld::grasp`] of the pick pose, and opens the first time,
//! holding the brick, it is within the attempt's tolerance of the target — the
//! attempt ends at that release ([`Motion::Released`]). What becomes of the
//! released brick is the caller's: settled on the design's bricks
//! ([`settle_on_design`]) or in a wall being built
//! ([`crate::assembly::WallAssembly`]); [`SettingResult::of_motion`] scores it.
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
use bricklay_schema::robot::RobotDescription;
use bricklay_schema::video::quantise_rgb;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::collision::{CheckPhase, CollisionWorld};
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

/// Position and yaw error of a pose against a target (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseError {
    /// Distance between the two origins (mm).
    pub position_mm: f64,
    /// Angle between the horizontal directions of the x axes, modulo a half turn (deg, 0–90).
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

    /// Whether both errors are within `tol` (inclusive).
    pub fn within(&self, tol: &Tolerance) -> bool {
        self.position_mm <= tol.position_mm && self.yaw_deg <= tol.yaw_deg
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

/// Why a dataset's world cannot be simulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClosedLoopError {
    /// The recorded generator config lacks the scene or physics section, or it is malformed.
    #[error("meta/bricklay.json: {0} (closed-loop needs it)")]
    RecordedConfig(String),
    /// The dataset lists no tolerance setting, so there is no grasp rule.
    #[error("meta/bricklay.json lists no tolerance settings (closed-loop needs one for the grasp)")]
    NoTolerances,
    /// The recorded camera is not the one the recorded scene layout places.
    #[error("meta/bricklay.json: the camera intrinsics differ from the scene layout's camera")]
    CameraMismatch,
}

/// The simulated world of a dataset: its scene layout and physics settings (the
/// `scene` and `settle` sections of the recorded generator config), the
/// robot, gripper, camera and depth encoding, the tolerance settings and the
/// grasp rule's tolerance ([`grasp_tolerance`]).
#[derive(Debug, Clone)]
pub struct ClosedLoopWorld {
    /// Where the robot, feeder and camera stand.
    pub layout: SceneLayout,
    /// The placed robot (base at the layout's), as the dataset describes it.
    pub robot: RobotDescription,
    /// The gripper closes the first time the TCP is within this of the pick pose.
    pub grasp: Tolerance,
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
        let grasp = grasp_tolerance(&tolerances).ok_or(ClosedLoopError::NoTolerances)?;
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
    /// Never within tolerance of the pick pose.
    NotGrasped,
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
            trace: Trace { motion: Motion::NotGrasped, closest: None, closest_to_pick: None },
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
    /// `increment` unless its edge collides, then applies the gripper rule
    /// (module docs). Does nothing once the attempt is done.
    pub fn step(&mut self, world: &ClosedLoopWorld, increment: &Joints, frame: usize) {
        if self.done {
            return;
        }
        let next: Joints = std::array::from_fn(|j| self.q[j] + increment[j]);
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
            let to_pick = PoseError::between(&tcp, &world.layout.pick_pose());
            if self.trace.closest_to_pick.is_none_or(|c| to_pick.position_mm < c.position_mm) {
                self.trace.closest_to_pick = Some(to_pick);
            }
            if to_pick.within(&world.grasp) {
                self.brick = BrickState::Carried(tcp);
                collision.set_carrying(true);
                self.trace.motion = Motion::NoRelease;
            }
            return;
        }
        self.brick = BrickState::Carried(tcp);
        let err = PoseError::between(&tcp, &self.target);
        if self.trace.closest.is_none_or(|(c, _)| err.position_mm < c.position_mm) {
            self.trace.closest = Some((err, frame));
        }
        if err.within(&self.tolerance) {
            self.trace.motion = Motion::Released { frame, tcp };
            self.done = true;
        }
    }
}

/// Settles a brick released with the TCP at `tcp` on the design's bricks below
/// it (`placed`, fixed), with the world's settle config.
pub fn settle_on_design(
    world: &ClosedLoopWorld,
    placed: &[BrickPose],
    tcp: &Isometry3<f64>,
) -> Result<SettleOutcome, String> {
    settle(placed, &brick_frame_at_tcp(tcp), &world.settle).map_err(|e| e.to_string())
}

/// How an attempt ended at one tolerance setting.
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

impl Ending {
    /// The name used in `eval.json` (kebab-case, e.g. `not-grasped`).
    pub fn as_str(self) -> &'static str {
        match self {
            Ending::Placed => "placed",
            Ending::Misplaced => "misplaced",
            Ending::NoRelease => "no-release",
            Ending::NotGrasped => "not-grasped",
            Ending::Collision => "collision",
            Ending::PhysicsFailed => "physics-failed",
            Ending::Skipped => "skipped",
        }
    }
}

/// One attempt at one tolerance setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingResult {
    /// The setting's name.
    pub tolerance: String,
    /// Whether the brick was placed within the setting's tolerance.
    pub success: bool,
    /// How the attempt ended.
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

impl SettingResult {
    /// An attempt at `tol` that has not placed: `ending`, nothing else known.
    pub fn unfinished(tol: &Tolerance, ending: Ending) -> Self {
        Self { tolerance: tol.name.clone(), success: false, ending, frame: None, error: None, contact: None }
    }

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

    #[test]
    fn ending_names_are_those_of_eval_json() {
        for e in [
            Ending::Placed,
            Ending::Misplaced,
            Ending::NoRelease,
            Ending::NotGrasped,
            Ending::Collision,
            Ending::PhysicsFailed,
            Ending::Skipped,
        ] {
            assert_eq!(serde_json::to_value(e).unwrap(), serde_json::Value::String(e.as_str().into()));
        }
    }
}
