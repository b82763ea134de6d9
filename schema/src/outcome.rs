//! What became of one attempt at placing a brick, in the plain types that the
//! simulator produces, the evaluation report records (`eval.json`) and the
//! Python environment returns: how it ended ([`Ending`]), how far from its
//! target it came to rest ([`PoseError`]) and both at one tolerance setting
//! ([`SettingResult`]); and the figures of the gripper rule that judged it
//! ([`GraspRule`]; its geometry is the simulator's `grasp` module).
//!
//! Errors: the position error is the distance between the two poses' origins;
//! the yaw error is the angle between the horizontal directions of their x
//! axes, modulo a half turn (a brick is symmetric under it).

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::meta::Tolerance;

/// Position and yaw error of a pose against a target (see the module docs).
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
    /// The gripper never closed on the brick (closed loop).
    NotGrasped,
    /// The gripper closed, but the brick was not between its fingers (closed loop).
    MissedGrasp,
    /// Hit something (closed loop).
    Collision,
    /// The released brick could not be simulated (closed loop).
    PhysicsFailed,
    /// Not attempted: a wall build stopped after an earlier brick's fault
    /// (wall mode with `stop_on_failure`).
    Skipped,
}

impl Ending {
    /// Every ending, in declaration order (from placed to skipped).
    pub const ALL: [Ending; 8] = [
        Ending::Placed,
        Ending::Misplaced,
        Ending::NoRelease,
        Ending::NotGrasped,
        Ending::MissedGrasp,
        Ending::Collision,
        Ending::PhysicsFailed,
        Ending::Skipped,
    ];

    /// The name used in `eval.json` (kebab-case, e.g. `not-grasped`).
    pub fn as_str(self) -> &'static str {
        match self {
            Ending::Placed => "placed",
            Ending::Misplaced => "misplaced",
            Ending::NoRelease => "no-release",
            Ending::NotGrasped => "not-grasped",
            Ending::MissedGrasp => "missed-grasp",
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
}

/// The figures of the gripper rule of closed-loop attempts (the simulator's
/// `grasp` module applies them): when the gripper closes and what it can hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspRule {
    /// The inner gap between the open fingers (m).
    pub open_width_m: f64,
    /// The gripper closes at most this far above the pick height (m).
    pub close_above_m: f64,
    /// ... and at most this far from the pick point horizontally (m).
    pub reach_m: f64,
    /// The least height of the brick's sides the fingers must cover (m).
    pub min_contact_m: f64,
    /// The largest tilt of the tool from the brick's vertical (deg).
    pub max_tilt_deg: f64,
    /// The finger's width along the brick's length (m).
    pub finger_width_m: f64,
    /// The fingers' span along the tool z axis, relative to the TCP (m; tool z
    /// points down, so the first is above the TCP, negative).
    pub finger_span_m: [f64; 2],
    /// The brick's size across the fingers, along them and in height (m).
    pub brick_m: [f64; 3],
}
