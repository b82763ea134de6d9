//! Collision and render geometry of the robot, its gripper and a carried brick as
//! boxes, placed by the OPW kinematics of [`bricklay_schema::kinematics`].
//!
//! The arm is drawn as: a fixed base, a turret turning with J1, the upper arm from
//! the J2 axis to the elbow (length c2), the elbow offset (a2), the forearm to the
//! wrist centre (c3), the wrist to the flange (c4), then the gripper body and two
//! fingers in the flange frame.

use bricklay_schema::kinematics::{arm_rotation, model_angles, pose_to_isometry, wrist_centre, Joints};
use bricklay_schema::meta::{BoxPart, GripperDescription};
use bricklay_schema::robot::{PoseXyzQuat, RobotDescription};
use nalgebra::{Isometry3, Vector3};

use crate::shapes::{Material, Obb};
use crate::wall::{BRICK_HEIGHT, BRICK_LENGTH, BRICK_WIDTH};

/// Brick size (m): along the gripper's closing direction (113 mm), across (230 mm),
/// height (59 mm).
pub const BRICK_GRIP: [f64; 3] = [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT];

/// Flange to TCP: the TCP is the centre of the grasped brick, 0.16 m out along the
/// tool z axis.
pub const TCP_DEPTH: f64 = 0.16;

/// The gripper: a body box on the flange and two fingers that close across the
/// brick's 113 mm side (the tool x axis).
pub fn gripper() -> GripperDescription {
    let finger = 0.012;
    let part = |name: &str, size: [f64; 3], xyz: [f64; 3]| BoxPart {
        name: name.into(),
        size,
        pose: PoseXyzQuat::translation(xyz[0], xyz[1], xyz[2]),
    };
    let finger_x = BRICK_GRIP[0] / 2.0 + finger / 2.0;
    // The fingers span 0.10–0.18 m below the flange: they hold the top 50 mm of
    // the brick (0.1305–0.1895 m) and end 9.5 mm above its bottom face, so a
    // brick can be set down on the feeder, the floor or the brick below without
    // the fingers touching them.
    let finger_len = 0.08;
    let finger_z = 0.10 + finger_len / 2.0;
    GripperDescription {
        model: "two-finger parallel gripper (OnRobot 2FGP20 stand-in)".into(),
        parts: vec![
            part("body", [0.16, 0.09, 0.10], [0.0, 0.0, 0.05]),
            part("finger_left", [finger, 0.05, finger_len], [-finger_x, 0.0, finger_z]),
            part("finger_right", [finger, 0.05, finger_len], [finger_x, 0.0, finger_z]),
        ],
        grip_width_m: BRICK_GRIP[0],
    }
}

/// The robot description with the gripper's TCP.
pub fn robot_with_gripper(mut robot: RobotDescription, base: PoseXyzQuat) -> RobotDescription {
    robot.base_pose = base;
    robot.tcp_offset = PoseXyzQuat::translation(0.0, 0.0, TCP_DEPTH);
    robot
}

/// Indices into the box list of [`robot_boxes`], for self-collision rules.
pub mod part {
    /// The base (fixed).
    pub const BASE: usize = 0;
    /// The turret (joint 1).
    pub const TURRET: usize = 1;
    /// The upper arm (joint 2).
    pub const UPPER_ARM: usize = 2;
    /// The elbow housing (joint 3).
    pub const ELBOW: usize = 3;
    /// The forearm (joint 4).
    pub const FOREARM: usize = 4;
    /// The wrist (joint 5).
    pub const WRIST: usize = 5;
    /// Gripper body and fingers follow the wrist.
    pub const GRIPPER: usize = 6;
    /// The number of boxes (robot and gripper).
    pub const COUNT: usize = 9;
}

/// Boxes of the robot and gripper at joint angles `q`, world frame, in the order
/// of [`part`].
pub fn robot_boxes(robot: &RobotDescription, gripper: &GripperDescription, q: &Joints) -> Vec<Obb> {
    let mut out = Vec::with_capacity(part::COUNT);
    robot_boxes_into(robot, gripper, q, &mut out);
    out
}

/// As [`robot_boxes`], into a reused vector (cleared first).
pub fn robot_boxes_into(robot: &RobotDescription, gripper: &GripperDescription, q: &Joints, out: &mut Vec<Obb>) {
    out.clear();
    let base = pose_to_isometry(&robot.base_pose);
    let o = &robot.opw;
    let t = model_angles(robot, q);
    let rz1 = arm_rotation(t[0], 0.0);
    let shoulder = rz1 * Vector3::new(o.a1, o.b, 0.0) + Vector3::new(0.0, 0.0, o.c1);
    let elbow = shoulder + rz1 * Vector3::new(o.c2 * t[1].sin(), 0.0, o.c2 * t[1].cos());
    let r_arm = arm_rotation(t[0], t[1] + t[2]);
    let elbow_offset = elbow + r_arm * Vector3::new(o.a2, 0.0, 0.0);
    let wrist = wrist_centre(o, t[0], t[1], t[2]);
    let flange = bricklay_schema::kinematics::opw_forward(o, &t);
    let flange_pos = flange.translation.vector;
    let side = rz1 * Vector3::y();
    let w = |p: Vector3<f64>| (base * nalgebra::Point3::from(p)).coords;
    let ws = |v: Vector3<f64>| base.rotation * v;
    let seg = |a, b, width, depth, over| Obb::segment(w(a), w(b), width, depth, over, ws(side), Material::Robot);

    let base_h = 0.24;
    out.push(Obb::new(
        base * Isometry3::translation(0.0, 0.0, base_h / 2.0),
        [0.42, 0.42, base_h],
        Material::RobotBase,
    ));
    let turret_bottom = rz1 * Vector3::new(o.a1 * 0.5, 0.0, 0.0) + Vector3::new(0.0, 0.0, base_h);
    let turret_top = rz1 * Vector3::new(o.a1 * 0.5, 0.0, 0.0) + Vector3::new(0.0, 0.0, o.c1);
    out.push(Obb::segment(w(turret_bottom), w(turret_top), 0.30, 0.36, 0.05, ws(rz1 * Vector3::x()), Material::Robot));
    out.push(seg(shoulder, elbow, 0.16, 0.20, 0.06));
    out.push(seg(elbow, elbow_offset, 0.16, 0.18, 0.07));
    out.push(seg(elbow_offset, wrist, 0.12, 0.13, 0.0));
    out.push(seg(wrist, flange_pos, 0.10, 0.10, 0.04));
    let flange_world = base * flange;
    for p in &gripper.parts {
        let pose = flange_world * pose_to_isometry(&p.pose);
        out.push(Obb::new(pose, p.size, Material::Gripper));
    }
}

/// The carried brick at the TCP pose.
pub fn carried_brick(tcp: &Isometry3<f64>) -> Obb {
    Obb::new(*tcp, BRICK_GRIP, Material::Brick)
}
