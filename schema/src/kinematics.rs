//! Forward kinematics of an OPW robot, computed from a [`RobotDescription`] alone.
//!
//! The model is the ortho-parallel arm with a spherical wrist of Brandstötter,
//! Angerer and Hofbaur (2014), "An analytical solution of the inverse kinematics
//! problem of industrial serial manipulators with an ortho-parallel basis and a
//! spherical wrist". In its zero position the arm points straight up along the base
//! z axis and every joint turns positively about its axis.
//!
//! # Joint convention
//!
//! The robot's joint angles `q` (what the controller reports and what the dataset
//! stores in `observation.state`) map to the model's angles `θ` joint by joint as
//!
//! ```text
//! θ_i = sign_i · q_i − offset_i        and back:   q_i = sign_i · (θ_i + offset_i)
//! ```
//!
//! which is the convention of `opw_kinematics` and `rs-opw-kinematics`. For the
//! ABB IRB 2600 the J3 offset is −π/2, so at q = 0 the model has θ3 = +π/2 and the
//! forearm points forward along the base x axis.
//!
//! # The closed form
//!
//! With `Rz(α)`, `Ry(α)` the elementary rotations about z and y, `e_z = (0, 0, 1)`,
//! `ψ3 = atan2(a2, c3)` and `κ = √(a2² + c3²)`:
//!
//! ```text
//! wrist centre in the arm plane (before the J1 rotation):
//!     w = ( a1 + c2·sin θ2 + κ·sin(θ2 + θ3 + ψ3),
//!           b,
//!           c2·cos θ2 + κ·cos(θ2 + θ3 + ψ3) )
//! wrist centre:        c = Rz(θ1)·w + (0, 0, c1)
//! flange orientation:  R = Rz(θ1) · Ry(θ2 + θ3) · Rz(θ4) · Ry(θ5) · Rz(θ6)
//! flange position:     p = c + c4 · R·e_z
//! ```
//!
//! Every step is a product of sines, cosines and sums, so the same formula can be
//! written in a tensor framework and differentiated. The world poses are then
//!
//! ```text
//! T_world_flange = base_pose ∘ (R, p)
//! T_world_tcp    = base_pose ∘ (R, p) ∘ tcp_offset
//! ```

use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::robot::{OpwParameters, PoseXyzQuat, RobotDescription};

/// Six joint angles in radians, J1 first.
pub type Joints = [f64; 6];

/// Rotation about z by `angle` (radians) as a matrix.
fn rot_z(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Rotation about y by `angle` (radians) as a matrix.
fn rot_y(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// The model angles `θ = sign · q − offset` for robot joint angles `q`.
pub fn model_angles(robot: &RobotDescription, q: &Joints) -> Joints {
    std::array::from_fn(|i| robot.joint_signs[i] * q[i] - robot.joint_offsets[i])
}

/// The robot joint angles `q = sign · (θ + offset)` for model angles `θ`
/// (the inverse of [`model_angles`]; signs are ±1).
pub fn joint_angles(robot: &RobotDescription, theta: &Joints) -> Joints {
    std::array::from_fn(|i| robot.joint_signs[i] * (theta[i] + robot.joint_offsets[i]))
}

/// Orientation of the forearm frame (before the wrist joints): `Rz(θ1)·Ry(θ2 + θ3)`.
pub fn arm_rotation(theta1: f64, theta23: f64) -> Matrix3<f64> {
    rot_z(theta1) * rot_y(theta23)
}

/// Orientation of the wrist relative to the forearm frame: `Rz(θ4)·Ry(θ5)·Rz(θ6)`.
pub fn wrist_rotation(theta4: f64, theta5: f64, theta6: f64) -> Matrix3<f64> {
    rot_z(theta4) * rot_y(theta5) * rot_z(theta6)
}

/// The wrist centre (intersection of the J4, J5 and J6 axes) in the base frame
/// for model angles θ1–θ3.
pub fn wrist_centre(opw: &OpwParameters, theta1: f64, theta2: f64, theta3: f64) -> Vector3<f64> {
    let psi3 = opw.a2.atan2(opw.c3);
    let kappa = opw.a2.hypot(opw.c3);
    let elbow = theta2 + theta3 + psi3;
    let w = Vector3::new(
        opw.a1 + opw.c2 * theta2.sin() + kappa * elbow.sin(),
        opw.b,
        opw.c2 * theta2.cos() + kappa * elbow.cos(),
    );
    rot_z(theta1) * w + Vector3::new(0.0, 0.0, opw.c1)
}

/// Flange pose in the robot base frame for model angles `theta` (the closed form
/// in the module documentation; offsets and signs already applied).
pub fn opw_forward(opw: &OpwParameters, theta: &Joints) -> Isometry3<f64> {
    let c = wrist_centre(opw, theta[0], theta[1], theta[2]);
    let r = arm_rotation(theta[0], theta[1] + theta[2]) * wrist_rotation(theta[3], theta[4], theta[5]);
    let p = c + opw.c4 * r.column(2);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::from(p), rotation)
}

/// Flange pose in the robot base frame for robot joint angles `q`.
pub fn flange_pose_in_base(robot: &RobotDescription, q: &Joints) -> Isometry3<f64> {
    opw_forward(&robot.opw, &model_angles(robot, q))
}

/// Flange pose in the world: `base_pose ∘ FK(q)`.
pub fn flange_pose(robot: &RobotDescription, q: &Joints) -> Isometry3<f64> {
    pose_to_isometry(&robot.base_pose) * flange_pose_in_base(robot, q)
}

/// TCP pose in the world: `base_pose ∘ FK(q) ∘ tcp_offset`.
pub fn tcp_pose(robot: &RobotDescription, q: &Joints) -> Isometry3<f64> {
    flange_pose(robot, q) * pose_to_isometry(&robot.tcp_offset)
}

/// TCP pose in the world as `(xyz, quat [x, y, z, w])`, the form stored in
/// `observation.ee_pose` (see [`to_xyz_quat`] for the quaternion's sign).
pub fn tcp_xyz_quat(robot: &RobotDescription, q: &Joints) -> ([f64; 3], [f64; 4]) {
    to_xyz_quat(&tcp_pose(robot, q))
}

/// Splits a pose into `(xyz, quat [x, y, z, w])`. Of the two quaternions that
/// describe the rotation, the one with `w ≥ 0` is returned (for `w = 0`, the one
/// whose first non-zero component is positive), so equal poses give equal numbers.
pub fn to_xyz_quat(pose: &Isometry3<f64>) -> ([f64; 3], [f64; 4]) {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    let mut quat = [q.i, q.j, q.k, q.w];
    let first_nonzero = [quat[3], quat[0], quat[1], quat[2]].into_iter().find(|v| *v != 0.0).unwrap_or(1.0);
    if first_nonzero < 0.0 {
        quat.iter_mut().for_each(|v| *v = -*v);
    }
    ([t.x, t.y, t.z], quat)
}

/// The rigid transform described by a stored pose. The quaternion is normalised
/// (a zero quaternion gives the identity rotation).
pub fn pose_to_isometry(pose: &PoseXyzQuat) -> Isometry3<f64> {
    let [x, y, z, w] = pose.quat;
    let q = Quaternion::new(w, x, y, z);
    let rotation = if q.norm() > 0.0 { UnitQuaternion::from_quaternion(q) } else { UnitQuaternion::identity() };
    Isometry3::from_parts(Translation3::new(pose.xyz[0], pose.xyz[1], pose.xyz[2]), rotation)
}

/// The stored form of a rigid transform (quaternion sign as in [`to_xyz_quat`]).
pub fn isometry_to_pose(pose: &Isometry3<f64>) -> PoseXyzQuat {
    let (xyz, quat) = to_xyz_quat(pose);
    PoseXyzQuat { xyz, quat }
}

impl From<&PoseXyzQuat> for Isometry3<f64> {
    fn from(pose: &PoseXyzQuat) -> Self {
        pose_to_isometry(pose)
    }
}

impl From<&Isometry3<f64>> for PoseXyzQuat {
    fn from(pose: &Isometry3<f64>) -> Self {
        isometry_to_pose(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    /// At q = 0 the IRB 2600 stands with its upper arm vertical and its forearm
    /// horizontal: the flange is at x = a1 + c3 + c4, z = c1 + c2 − a2, pointing
    /// along +x (flange z axis = base x axis).
    #[test]
    fn irb2600_home_pose_is_the_textbook_one() {
        let robot = RobotDescription::irb2600_12_185();
        let o = robot.opw;
        let pose = flange_pose(&robot, &[0.0; 6]);
        let t = pose.translation.vector;
        assert!(close(t.as_slice(), &[o.a1 + o.c3 + o.c4, 0.0, o.c1 + o.c2 - o.a2], 1e-12), "{t}");
        let z_axis = pose.rotation * Vector3::z();
        assert!(close(z_axis.as_slice(), &[1.0, 0.0, 0.0], 1e-12), "{z_axis}");
    }

    /// With all model angles zero the arm points straight up: the flange is at
    /// (a1 + a2, b, c1 + c2 + c3 + c4) with the base orientation.
    #[test]
    fn model_zero_points_straight_up() {
        let opw = OpwParameters { a1: 0.2, a2: -0.1, b: 0.05, c1: 0.5, c2: 0.8, c3: 0.7, c4: 0.1 };
        let pose = opw_forward(&opw, &[0.0; 6]);
        let t = pose.translation.vector;
        assert!(close(t.as_slice(), &[0.2 - 0.1, 0.05, 0.5 + 0.8 + 0.7 + 0.1], 1e-12), "{t}");
        assert!(pose.rotation.angle() < 1e-12);
    }

    #[test]
    fn signs_and_offsets_round_trip() {
        let mut robot = RobotDescription::irb2600_12_185();
        robot.joint_signs = [1.0, -1.0, 1.0, -1.0, -1.0, 1.0];
        robot.joint_offsets = [0.1, -0.2, -FRAC_PI_2, 0.3, 0.0, -0.4];
        let q = [0.3, -0.5, 0.7, 1.1, -0.9, 2.0];
        let theta = model_angles(&robot, &q);
        assert!(close(&joint_angles(&robot, &theta), &q, 1e-15));
        assert!((theta[2] - (0.7 + FRAC_PI_2)).abs() < 1e-15);
        assert!((theta[1] - 0.7).abs() < 1e-15); // −1·(−0.5) − (−0.2)
    }

    #[test]
    fn base_and_tcp_compose_in_order() {
        let mut robot = RobotDescription::irb2600_12_185();
        robot.base_pose =
            PoseXyzQuat { xyz: [0.65, -0.28, 0.0], quat: [0.0, 0.0, (FRAC_PI_2 / 2.0).sin(), (FRAC_PI_2 / 2.0).cos()] };
        robot.tcp_offset = PoseXyzQuat::translation(0.0, 0.0, 0.2);
        let q = [0.0; 6];
        // Base turned by +90° about z: the home flange (x forward) now points along +y.
        let flange = flange_pose(&robot, &q);
        let o = robot.opw;
        let reach = o.a1 + o.c3 + o.c4;
        assert!(close(flange.translation.vector.as_slice(), &[0.65, -0.28 + reach, o.c1 + o.c2 - o.a2], 1e-12));
        // The TCP is 0.2 m further along the flange z axis (= world +y).
        let tcp = tcp_pose(&robot, &q);
        let d = tcp.translation.vector - flange.translation.vector;
        assert!(close(d.as_slice(), &[0.0, 0.2, 0.0], 1e-12), "{d}");
    }

    #[test]
    fn xyz_quat_is_canonical_and_round_trips() {
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_quaternion(Quaternion::new(-0.5, 0.5, -0.5, 0.5)),
        );
        let (xyz, quat) = to_xyz_quat(&pose);
        assert_eq!(xyz, [1.0, 2.0, 3.0]);
        assert!(quat[3] >= 0.0);
        let back = pose_to_isometry(&PoseXyzQuat { xyz, quat });
        assert!((back.rotation.angle_to(&pose.rotation)) < 1e-12);
        assert_eq!(pose_to_isometry(&PoseXyzQuat::IDENTITY), Isometry3::identity());
    }
}
