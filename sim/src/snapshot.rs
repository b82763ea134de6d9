//! What the camera sees at one instant of a trial: the floor and feeder, the
//! bricks already on the wall, the robot with its gripper at a joint
//! configuration, and the brick being placed — waiting on the feeder, carried at
//! the TCP, or resting where physics settled it.
//!
//! The generator renders expert frames from it and the trainer's closed-loop
//! evaluation renders what a policy's own motion produces, so both see the same
//! world.
//!
//! ```
//! use bricklay_sim::links::gripper;
//! use bricklay_sim::render::Renderer;
//! use bricklay_sim::scene::SceneLayout;
//! use bricklay_sim::snapshot::{BrickState, SceneSnapshot};
//! use bricklay_sim::trial::{home_configuration, TrialConfig};
//! use bricklay_sim::wall::WallParams;
//!
//! let layout = SceneLayout::default();
//! let robot = layout.robot(bricklay_schema::robot::RobotDescription::irb2600_12_185());
//! let home = home_configuration(&layout, &robot, &TrialConfig::default()).unwrap();
//! let bricks = WallParams::from_array([0.0, 1.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.08]).bricks();
//! let mut snapshot = SceneSnapshot::new(&layout, &bricks[..3]);
//! let mut renderer = Renderer::new(64, 36);
//! renderer.render(&layout.camera(64, 36), snapshot.at(&robot, &gripper(), &home, BrickState::OnFeeder));
//! assert!(renderer.rgb().iter().any(|&v| v != 0));
//! ```

use bricklay_schema::kinematics::Joints;
use bricklay_schema::meta::GripperDescription;
use bricklay_schema::robot::RobotDescription;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::links::{carried_brick, robot_boxes_into, BRICK_GRIP};
use crate::scene::{brick_box, SceneLayout};
use crate::shapes::{Material, Obb};
use crate::wall::BrickPose;

/// Where the brick being placed is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BrickState {
    /// On the feeder, waiting to be picked.
    OnFeeder,
    /// In the gripper at this TCP pose.
    Carried(Isometry3<f64>),
    /// Released; at rest at this pose (the brick frame of [`BrickPose::isometry`]).
    Resting(Isometry3<f64>),
}

/// The brick frame (z up) of a brick held at `tcp` (z down): a half turn about
/// the tool's x axis.
pub fn brick_frame_at_tcp(tcp: &Isometry3<f64>) -> Isometry3<f64> {
    let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    Isometry3::from_parts(tcp.translation, tcp.rotation * flip)
}

/// The boxes of one scene, rebuilt cheaply for each instant.
#[derive(Debug, Clone)]
pub struct SceneSnapshot {
    boxes: Vec<Obb>,
    fixed: usize,
    on_feeder: Obb,
    arm: Vec<Obb>,
}

impl SceneSnapshot {
    /// The scene of `layout` with `placed` bricks on the wall.
    pub fn new(layout: &SceneLayout, placed: &[BrickPose]) -> Self {
        let placed: Vec<Obb> = placed.iter().map(|b| brick_box(b, Material::PlacedBrick)).collect();
        Self::with_boxes(layout, &placed)
    }

    /// The scene of `layout` with `placed` boxes on the wall wherever they are
    /// (e.g. bricks where physics settled them; drawn as given, so give them
    /// [`Material::PlacedBrick`] to look like the dataset's placed bricks).
    pub fn with_boxes(layout: &SceneLayout, placed: &[Obb]) -> Self {
        let mut boxes: Vec<Obb> = layout.static_boxes().to_vec();
        boxes.extend_from_slice(placed);
        let fixed = boxes.len();
        let on_feeder = Obb::new(brick_frame_at_tcp(&layout.pick_pose()), BRICK_GRIP, Material::Brick);
        Self { boxes, fixed, on_feeder, arm: Vec::new() }
    }

    /// Every box at configuration `q` of the placed robot `robot` (the one
    /// [`SceneLayout::robot`] returns) with the brick in `brick`'s state.
    pub fn at(
        &mut self,
        robot: &RobotDescription,
        gripper: &GripperDescription,
        q: &Joints,
        brick: BrickState,
    ) -> &[Obb] {
        self.boxes.truncate(self.fixed);
        robot_boxes_into(robot, gripper, q, &mut self.arm);
        self.boxes.extend_from_slice(&self.arm);
        self.boxes.push(match brick {
            BrickState::OnFeeder => self.on_feeder,
            BrickState::Carried(tcp) => carried_brick(&tcp),
            BrickState::Resting(pose) => Obb::new(pose, BRICK_GRIP, Material::Brick),
        });
        &self.boxes
    }
}
