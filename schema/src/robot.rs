//! Robot description: the ABB IRB 2600 as data (OPW parameters, joint limits and
//! speeds, base pose, TCP offset). It is written into `meta/bricklay.json`, so a
//! dataset reader can rebuild the robot's kinematics without generator code.

use serde::{Deserialize, Serialize};

/// A rigid transform as stored in the metadata: translation in metres and a unit
/// quaternion in `[x, y, z, w]` order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseXyzQuat {
    /// Translation (m): x, y, z.
    pub xyz: [f64; 3],
    /// Rotation as a unit quaternion in `[x, y, z, w]` order.
    pub quat: [f64; 4],
}

impl PoseXyzQuat {
    /// The identity transform.
    pub const IDENTITY: Self = Self { xyz: [0.0; 3], quat: [0.0, 0.0, 0.0, 1.0] };

    /// A pure translation.
    pub fn translation(x: f64, y: f64, z: f64) -> Self {
        Self { xyz: [x, y, z], quat: [0.0, 0.0, 0.0, 1.0] }
    }
}

/// The seven OPW parameters of an ortho-parallel 6R arm with spherical wrist
/// (Brandstötter et al., 2014), in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OpwParameters {
    /// Shoulder offset (m): J2 axis from the J1 axis, along the base x axis in the zero
    /// position (0.150 for the IRB 2600).
    pub a1: f64,
    /// Elbow offset (m): offset of the forearm (the J4 axis) from the J3 axis,
    /// perpendicular to the forearm (−0.115 for the IRB 2600).
    pub a2: f64,
    /// Lateral offset (m) of the arm plane from the J1 axis, along base y (0 for the IRB 2600).
    pub b: f64,
    /// Height of the J2 axis above the base (m; 0.445 for the IRB 2600).
    pub c1: f64,
    /// Upper-arm length (m), J2 axis to J3 axis (0.900 for the 12/1.85, 0.700 for the 12/1.65).
    pub c2: f64,
    /// Forearm length (m), J3 axis to the wrist centre (0.795 for the IRB 2600).
    pub c3: f64,
    /// Wrist length (m), wrist centre to the flange (0.085 for the IRB 2600).
    pub c4: f64,
}

/// A lower and upper bound.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// Lower bound (inclusive).
    pub min: f64,
    /// Upper bound (inclusive).
    pub max: f64,
}

impl Range {
    /// A range from `min` to `max` (both inclusive; not checked that `min ≤ max`).
    pub const fn new(min: f64, max: f64) -> Self {
        Self { min, max }
    }

    /// Whether `value` lies in `[min, max]`.
    pub fn contains(&self, value: f64) -> bool {
        value >= self.min && value <= self.max
    }
}

/// Everything needed to compute the robot's kinematics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotDescription {
    /// Model name, e.g. `"ABB IRB 2600-12/1.85"`.
    pub model: String,
    /// The OPW geometry of the arm (m).
    pub opw: OpwParameters,
    /// Subtracted from the signed joint angles to give the OPW model's angles:
    /// θ = sign·q − offset (rad); see [`crate::kinematics`].
    pub joint_offsets: [f64; 6],
    /// Direction of each joint (+1 or −1) relative to the OPW model.
    pub joint_signs: [f64; 6],
    /// Joint limits (rad).
    pub joint_limits: [Range; 6],
    /// Maximum joint speeds (rad/s).
    pub max_joint_speeds: [f64; 6],
    /// Pose of the robot base in the world frame.
    pub base_pose: PoseXyzQuat,
    /// Pose of the tool centre point in the flange frame.
    pub tcp_offset: PoseXyzQuat,
}

fn deg(v: f64) -> f64 {
    v.to_radians()
}

impl RobotDescription {
    /// ABB IRB 2600-12/1.85 (reach 1.85 m), at the world origin with no tool.
    pub fn irb2600_12_185() -> Self {
        Self {
            model: "ABB IRB 2600-12/1.85".to_string(),
            opw: OpwParameters { a1: 0.150, a2: -0.115, b: 0.0, c1: 0.445, c2: 0.900, c3: 0.795, c4: 0.085 },
            joint_offsets: [0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0],
            joint_signs: [1.0; 6],
            joint_limits: [
                Range::new(deg(-180.0), deg(180.0)),
                Range::new(deg(-95.0), deg(155.0)),
                Range::new(deg(-180.0), deg(75.0)),
                Range::new(deg(-400.0), deg(400.0)),
                Range::new(deg(-120.0), deg(120.0)),
                Range::new(deg(-400.0), deg(400.0)),
            ],
            max_joint_speeds: [deg(175.0), deg(175.0), deg(175.0), deg(360.0), deg(360.0), deg(500.0)],
            base_pose: PoseXyzQuat::IDENTITY,
            tcp_offset: PoseXyzQuat::IDENTITY,
        }
    }

    /// ABB IRB 2600-12/1.65 (reach 1.65 m): as the 1.85 but with c2 = 0.700.
    pub fn irb2600_12_165() -> Self {
        let mut robot = Self::irb2600_12_185();
        robot.model = "ABB IRB 2600-12/1.65".to_string();
        robot.opw.c2 = 0.700;
        robot
    }
}
