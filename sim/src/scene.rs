//! The scene layout — where the robot base, the brick feeder and the camera stand
//! — and the boxes of a scene at a moment of a trial.
//!
//! # Layout study
//!
//! With the robot at the origin about 40 % of the design box is out of reach.
//! A base at (0.65, −0.28, 0) reaches almost every design by distance, but with
//! the tool pointing down the IRB 2600 cannot reach bricks closer than about
//! 0.50 m to its axis: of 3,000 LHS designs, 23 bricks failed there. A sweep of
//! the base over x 0.55–0.75, y −0.10…−0.70 (3,000 designs × 15 bricks each)
//! found a band with no failure at x 0.55–0.65, y −0.46…−0.40, bounded by the
//! inner limit on one side and the 1.85 m reach on the other — but the 256
//! corners of the design box still failed there (6–16 bricks), since the box's
//! extreme designs need both the inner and the outer limit. Raising the base on a
//! 0.30 m pedestal moves the inner limit in: over x 0.5–0.7, y −0.20…−0.28 at
//! z = 0.30 every brick of the 3,000 designs and of all box corners is reachable
//! (z = 0 and 0.15 fail near the base, 0.45 far away). The default takes the
//! centre of that region, (0.60, −0.24, 0.30). The feeder's pick point is
//! (1.45, −0.28, 0.30);
//! the camera stands behind the wall looking back at it and at the robot. `tests::layout_study` checks, for 1,000+ sampled
//! designs (all classes) and every corner of the design box, that all 15 bricks
//! are reachable by IK with the tool pointing down and that the camera sees every
//! brick; its result is recorded in the test and in the crate docs.

use bricklay_schema::camera::{CameraDescription, DepthQuantisation, Intrinsics};
use bricklay_schema::kinematics::{isometry_to_pose, pose_to_isometry};
use bricklay_schema::robot::{PoseXyzQuat, RobotDescription};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::render::Camera;
use crate::shapes::{Material, Obb};
use crate::wall::{BrickPose, BRICK_HEIGHT, BRICK_LENGTH, BRICK_WIDTH};

/// Where things stand. Every field can be set in a generation config.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneLayout {
    /// Robot base position on the floor (m).
    pub robot_base: [f64; 3],
    /// Centre of the brick waiting on the feeder (m).
    pub feeder_pick: [f64; 3],
    /// Yaw of the brick's 113 mm side on the feeder (deg).
    pub feeder_yaw_deg: f64,
    /// Camera position (m).
    pub camera_eye: [f64; 3],
    /// The point the camera looks at (m).
    pub camera_target: [f64; 3],
    /// Depth quantisation range (m).
    pub depth_near_m: f64,
    /// The far end of that range (m).
    pub depth_far_m: f64,
}

impl Default for SceneLayout {
    fn default() -> Self {
        Self {
            robot_base: [0.60, -0.24, 0.30],
            feeder_pick: [1.45, -0.28, 0.30],
            feeder_yaw_deg: 90.0,
            camera_eye: [0.20, 1.80, 1.50],
            camera_target: [0.20, 0.72, 0.0],
            depth_near_m: 0.3,
            depth_far_m: 4.0,
        }
    }
}

/// Tool orientation with z pointing down and x (the gripper's closing direction)
/// at `yaw` from +x.
pub fn tool_down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

impl SceneLayout {
    /// The robot description placed at this layout's base.
    pub fn robot(&self, model: RobotDescription) -> RobotDescription {
        let [x, y, z] = self.robot_base;
        crate::links::robot_with_gripper(model, PoseXyzQuat::translation(x, y, z))
    }

    /// The TCP pose that grasps the brick on the feeder.
    pub fn pick_pose(&self) -> Isometry3<f64> {
        let [x, y, z] = self.feeder_pick;
        Isometry3::from_parts(Translation3::new(x, y, z), tool_down(self.feeder_yaw_deg.to_radians()))
    }

    /// The TCP pose that places a brick where the wall wants it.
    pub fn place_pose(brick: &BrickPose) -> Isometry3<f64> {
        let [x, y, z] = brick.centre;
        Isometry3::from_parts(Translation3::new(x, y, z), tool_down(brick.yaw))
    }

    /// The camera at image size `width × height`.
    pub fn camera(&self, width: u32, height: u32) -> Camera {
        let k = Intrinsics::from_fov(width, height, 87.0, 58.0);
        Camera::look_at(k, Point3::from(self.camera_eye), Point3::from(self.camera_target))
    }

    /// The camera as the dataset describes it.
    pub fn camera_description(&self, width: u32, height: u32) -> CameraDescription {
        let cam = self.camera(width, height);
        CameraDescription::d456(
            width,
            height,
            isometry_to_pose(&cam.world_from_camera),
            DepthQuantisation::linear8(self.depth_near_m, self.depth_far_m),
        )
    }

    /// The floor and the feeder table.
    pub fn static_boxes(&self) -> [Obb; 2] {
        let floor = Obb::new(Isometry3::translation(0.0, 0.0, -0.05), [8.0, 8.0, 0.1], Material::Floor);
        let [x, y, z] = self.feeder_pick;
        let top = z - BRICK_HEIGHT / 2.0;
        let feeder = Obb::new(Isometry3::translation(x, y, top / 2.0), [0.36, 0.36, top], Material::Feeder);
        [floor, feeder]
    }
}

/// A placed brick as a box.
pub fn brick_box(brick: &BrickPose, material: Material) -> Obb {
    Obb::new(brick.isometry(), [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT], material)
}

/// A pose as stored in the metadata.
pub fn pose(iso: &Isometry3<f64>) -> PoseXyzQuat {
    isometry_to_pose(iso)
}

/// A stored pose as an isometry.
pub fn isometry(pose: &PoseXyzQuat) -> Isometry3<f64> {
    pose_to_isometry(pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::IkSolver;
    use crate::lhs::sample_balanced;
    use crate::wall::{Param, WallParams};

    fn box_corners() -> Vec<WallParams> {
        // Every corner of the box over the parameters that change geometry.
        let params = Param::ALL;
        let mut out = Vec::new();
        for mask in 0..(1u32 << params.len()) {
            let mut w = WallParams::from_array([0.0; 8]);
            for (i, p) in params.iter().enumerate() {
                let r = p.range();
                w.set(*p, if mask & (1 << i) != 0 { r.max } else { r.min });
            }
            out.push(w);
        }
        out
    }

    /// The scene layout study: every sampled design and every box corner has all
    /// 15 bricks reachable with the tool down, and all bricks inside the image.
    #[test]
    fn layout_study() {
        let layout = SceneLayout::default();
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let ik = IkSolver::new(&robot);
        let camera = layout.camera(128, 72);
        let mut designs: Vec<WallParams> = sample_balanced(7, 1000).into_iter().map(|(_, w)| w).collect();
        designs.extend(box_corners());
        let mut unreachable = Vec::new();
        let mut unseen = Vec::new();
        for (d, w) in designs.iter().enumerate() {
            for b in w.bricks() {
                let target = SceneLayout::place_pose(&b);
                let alt = Isometry3::from_parts(target.translation, tool_down(b.yaw + std::f64::consts::PI));
                if ik.solve_within_limits(&target).is_err() && ik.solve_within_limits(&alt).is_err() {
                    unreachable.push((d, b.index));
                }
                for c in brick_box(&b, Material::PlacedBrick).corners() {
                    if !camera.sees(&c) {
                        unseen.push((d, b.index));
                        break;
                    }
                }
            }
        }
        assert!(ik.solve_within_limits(&layout.pick_pose()).is_ok(), "the feeder is out of reach");
        assert!(
            unreachable.is_empty(),
            "{} of {} designs have unreachable bricks: {:?}",
            unreachable.len(),
            designs.len(),
            &unreachable[..unreachable.len().min(10)]
        );
        assert!(
            unseen.is_empty(),
            "{} bricks outside the image, e.g. {:?}",
            unseen.len(),
            &unseen[..unseen.len().min(10)]
        );
    }
}
