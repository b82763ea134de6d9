//! Analytic inverse kinematics of an OPW robot (Brandstötter, Angerer and
//! Hofbaur, 2014), the inverse of [`bricklay_schema::kinematics`].
//!
//! A flange pose has up to 8 solutions: 2 shoulder (J1) branches × 2 elbow
//! branches × 2 wrist flips. The solver returns them in the principal range
//! (−π, π]; joint limits wider than that (J4 and J6 of the IRB 2600 reach ±400°)
//! admit the ±2π equivalents too, and [`IkSolver::nearest`] picks, over all
//! solutions and all their equivalents within the limits, the one closest to the
//! current configuration (smallest sum of squared joint differences).
//!
//! At a wrist singularity (sin θ5 ≈ 0) only θ4 ± θ6 is determined; the solver
//! keeps θ4 at its preferred value (the current J4 in [`IkSolver::nearest`], 0
//! otherwise) and solves θ6.

use std::f64::consts::{PI, TAU};
use std::ops::Deref;

use bricklay_schema::kinematics::{arm_rotation, pose_to_isometry, Joints};
use bricklay_schema::robot::{Range, RobotDescription};
use nalgebra::{Isometry3, Matrix3};
use thiserror::Error;

/// |sin θ5| below which the wrist is treated as singular.
const WRIST_SINGULARITY: f64 = 1e-9;
/// How far a law-of-cosines argument may leave [−1, 1] by rounding and still be
/// taken as a (stretched or folded) solution.
const COSINE_SLACK: f64 = 1e-10;

/// The first joint of one IK solution that is outside its limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// Index of the solution in [`IkSolver::solve`]'s order.
    pub solution: usize,
    /// Joint index, 0 for J1.
    pub joint: usize,
    /// The joint's angle in the principal range (rad); no 2π equivalent fits either.
    pub value: f64,
    /// The joint's limits (rad).
    pub limits: Range,
}

/// Why no joint configuration was returned.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IkError {
    /// The target pose or the current configuration contains NaN or infinity.
    #[error("inverse kinematics input is not finite: {what}")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// No arm configuration puts the wrist centre where the pose needs it.
    #[error(
        "pose out of reach: the wrist centre would be at ({:.4}, {:.4}, {:.4}) m in the robot base frame",
        wrist_centre[0], wrist_centre[1], wrist_centre[2]
    )]
    Unreachable {
        /// Where the wrist centre would have to be (m, robot base frame).
        wrist_centre: [f64; 3],
    },
    /// The pose has solutions, but each breaks a joint limit.
    #[error("{}", limits_message(violations))]
    NoSolutionWithinLimits {
        /// One entry per solution (never empty).
        violations: Vec<LimitViolation>,
    },
}

fn limits_message(violations: &[LimitViolation]) -> String {
    let mut message = format!("{} IK solution(s), none within the joint limits", violations.len());
    if let Some(v) = violations.first() {
        message += &format!(
            "; solution {} has J{} = {:.4} rad outside [{:.4}, {:.4}]",
            v.solution,
            v.joint + 1,
            v.value,
            v.limits.min,
            v.limits.max
        );
    }
    message
}

/// Up to 8 IK solutions, without allocation; dereferences to a slice of joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solutions {
    len: usize,
    joints: [Joints; 8],
}

impl Solutions {
    fn new() -> Self {
        Self { len: 0, joints: [[0.0; 6]; 8] }
    }

    fn push(&mut self, q: Joints) {
        self.joints[self.len] = q;
        self.len += 1;
    }
}

impl Deref for Solutions {
    type Target = [Joints];

    fn deref(&self) -> &[Joints] {
        &self.joints[..self.len]
    }
}

/// Inverse kinematics for one robot description (base pose and TCP offset
/// included). Cheap to clone; build once, call often.
#[derive(Debug, Clone)]
pub struct IkSolver {
    robot: RobotDescription,
    base_inv: Isometry3<f64>,
    tcp_inv: Isometry3<f64>,
    /// ψ3 = atan2(a2, c3).
    psi3: f64,
    /// κ² = a2² + c3².
    kappa_sq: f64,
    /// κ.
    kappa: f64,
}

impl IkSolver {
    /// The solver of `robot`'s arm (its OPW parameters, joint offsets and limits).
    pub fn new(robot: &RobotDescription) -> Self {
        let o = robot.opw;
        Self {
            robot: robot.clone(),
            base_inv: pose_to_isometry(&robot.base_pose).inverse(),
            tcp_inv: pose_to_isometry(&robot.tcp_offset).inverse(),
            psi3: o.a2.atan2(o.c3),
            kappa_sq: o.a2 * o.a2 + o.c3 * o.c3,
            kappa: o.a2.hypot(o.c3),
        }
    }

    /// The robot this solver was built for.
    pub fn robot(&self) -> &RobotDescription {
        &self.robot
    }

    /// Whether every joint of `q` is within its limits (as given, no wrapping).
    pub fn within_limits(&self, q: &Joints) -> bool {
        q.iter().zip(&self.robot.joint_limits).all(|(v, r)| r.contains(*v))
    }

    /// All solutions (up to 8) for a TCP pose in the world, joint angles in
    /// (−π, π], joint limits not applied.
    pub fn solve(&self, tcp_in_world: &Isometry3<f64>) -> Result<Solutions, IkError> {
        self.solve_flange_in_base(&self.flange_in_base(tcp_in_world), 0.0)
    }

    /// All solutions (up to 8) for a flange pose in the robot base frame, joint
    /// angles in (−π, π], joint limits not applied. `preferred_j4` (rad) is used
    /// for J4 at a wrist singularity.
    pub fn solve_flange_in_base(&self, flange: &Isometry3<f64>, preferred_j4: f64) -> Result<Solutions, IkError> {
        if !is_finite(flange) {
            return Err(IkError::NonFinite { what: "target pose" });
        }
        let mut out = Solutions::new();
        let preferred_theta4 = self.robot.joint_signs[3] * preferred_j4 - self.robot.joint_offsets[3];
        self.solve_model(flange, preferred_theta4, |theta| out.push(self.to_joints(theta)))?;
        Ok(out)
    }

    /// Every solution within the joint limits, ±2π equivalents included (a joint
    /// whose limits span more than 2π may contribute several angles per solution).
    pub fn solve_within_limits(&self, tcp_in_world: &Isometry3<f64>) -> Result<Vec<Joints>, IkError> {
        let solutions = self.solve(tcp_in_world)?;
        let mut all = Vec::new();
        let mut violations = Vec::new();
        for (index, q) in solutions.iter().enumerate() {
            match self.wrap_ranges(index, q) {
                Ok(ks) => expand(q, &ks, &mut all),
                Err(v) => violations.push(v),
            }
        }
        if all.is_empty() {
            return Err(IkError::NoSolutionWithinLimits { violations });
        }
        Ok(all)
    }

    /// The solution within the joint limits closest to `current` (smallest sum of
    /// squared joint differences, ±2π equivalents considered). At a wrist
    /// singularity J4 stays at `current[3]`.
    pub fn nearest(&self, tcp_in_world: &Isometry3<f64>, current: &Joints) -> Result<Joints, IkError> {
        if !current.iter().all(|v| v.is_finite()) {
            return Err(IkError::NonFinite { what: "current joint angles" });
        }
        let solutions = self.solve_flange_in_base(&self.flange_in_base(tcp_in_world), current[3])?;
        let mut best: Option<(f64, Joints)> = None;
        let mut violations = Vec::new();
        for (index, q) in solutions.iter().enumerate() {
            let ks = match self.wrap_ranges(index, q) {
                Ok(ks) => ks,
                Err(v) => {
                    violations.push(v);
                    continue;
                }
            };
            // The cost is a sum over joints, so each joint takes its own nearest
            // admissible equivalent: the unconstrained best k clamped to the range.
            let mut candidate = *q;
            let mut cost = 0.0;
            for i in 0..6 {
                let k = ((current[i] - q[i]) / TAU).round().clamp(ks[i].0 as f64, ks[i].1 as f64);
                candidate[i] = q[i] + TAU * k;
                cost += (candidate[i] - current[i]).powi(2);
            }
            if best.is_none_or(|(c, _)| cost < c) {
                best = Some((cost, candidate));
            }
        }
        best.map(|(_, q)| q).ok_or(IkError::NoSolutionWithinLimits { violations })
    }

    /// The flange pose in the base frame that puts the TCP at `tcp_in_world`.
    pub fn flange_in_base(&self, tcp_in_world: &Isometry3<f64>) -> Isometry3<f64> {
        self.base_inv * tcp_in_world * self.tcp_inv
    }

    /// Robot joint angles in (−π, π] for model angles `theta`.
    fn to_joints(&self, theta: &Joints) -> Joints {
        std::array::from_fn(|i| wrap_pi(self.robot.joint_signs[i] * (theta[i] + self.robot.joint_offsets[i])))
    }

    /// For each joint of `q`, the range `kmin..=kmax` of k with q + 2πk within
    /// the limits, or the first joint for which there is none.
    fn wrap_ranges(&self, solution: usize, q: &Joints) -> Result<[(i64, i64); 6], LimitViolation> {
        let mut ks = [(0, 0); 6];
        for (joint, (&value, limits)) in q.iter().zip(&self.robot.joint_limits).enumerate() {
            let mut lo = ((limits.min - value) / TAU).ceil() as i64;
            let mut hi = ((limits.max - value) / TAU).floor() as i64;
            // Guard the ends against rounding in the division.
            while lo <= hi && !limits.contains(value + TAU * lo as f64) {
                lo += 1;
            }
            while hi >= lo && !limits.contains(value + TAU * hi as f64) {
                hi -= 1;
            }
            if lo > hi {
                return Err(LimitViolation { solution, joint, value, limits: *limits });
            }
            ks[joint] = (lo, hi);
        }
        Ok(ks)
    }

    /// The OPW closed-form inverse in model angles; calls `emit` for each solution.
    fn solve_model(
        &self,
        flange: &Isometry3<f64>,
        preferred_theta4: f64,
        mut emit: impl FnMut(&Joints),
    ) -> Result<(), IkError> {
        let o = &self.robot.opw;
        let r = flange.rotation.to_rotation_matrix().into_inner();
        let p = flange.translation.vector;
        // Wrist centre: back from the flange along its z axis.
        let c = p - o.c4 * r.column(2);
        let unreachable = || IkError::Unreachable { wrist_centre: [c.x, c.y, c.z] };

        let radial_sq = c.x * c.x + c.y * c.y - o.b * o.b;
        if radial_sq < 0.0 {
            return Err(unreachable());
        }
        let radial = radial_sq.sqrt();
        // Horizontal and vertical distance of the wrist centre from J2, in the arm
        // plane, for the forward (i) and backward (ii) shoulder branches.
        let nx1 = radial - o.a1;
        let dz = c.z - o.c1;
        let heading = c.y.atan2(c.x);
        let lateral = o.b.atan2(radial);
        let branches = [(heading - lateral, nx1, 1.0), (heading + lateral - PI, radial + o.a1, -1.0)];

        let mut found = false;
        for (theta1, reach_x, side) in branches {
            let s_sq = reach_x * reach_x + dz * dz;
            let s = s_sq.sqrt();
            // Law of cosines in the triangle J2 – J3 – wrist centre.
            let (Some(shoulder), Some(elbow)) = (
                acos_checked((s_sq + o.c2 * o.c2 - self.kappa_sq) / (2.0 * s * o.c2)),
                acos_checked((s_sq - o.c2 * o.c2 - self.kappa_sq) / (2.0 * o.c2 * self.kappa)),
            ) else {
                continue;
            };
            found = true;
            let direction = side * reach_x.atan2(dz);
            for bend in [1.0, -1.0] {
                let theta2 = direction - bend * shoulder;
                let theta3 = bend * elbow - self.psi3;
                let m = arm_rotation(theta1, theta2 + theta3).transpose() * r;
                for (theta4, theta5, theta6) in wrist(&m, preferred_theta4) {
                    emit(&[theta1, theta2, theta3, theta4, theta5, theta6]);
                }
            }
        }
        if found {
            Ok(())
        } else {
            Err(unreachable())
        }
    }
}

/// The two wrist solutions (θ4, θ5, θ6) with Rz(θ4)·Ry(θ5)·Rz(θ6) = `m`.
fn wrist(m: &Matrix3<f64>, preferred_theta4: f64) -> [(f64, f64, f64); 2] {
    let sin5 = m[(0, 2)].hypot(m[(1, 2)]);
    let cos5 = m[(2, 2)];
    if sin5 > WRIST_SINGULARITY {
        let theta4 = m[(1, 2)].atan2(m[(0, 2)]);
        let theta5 = sin5.atan2(cos5);
        let theta6 = m[(2, 1)].atan2(-m[(2, 0)]);
        [(theta4, theta5, theta6), (theta4 + PI, -theta5, theta6 + PI)]
    } else if cos5 > 0.0 {
        // θ5 = 0: m = Rz(θ4 + θ6).
        let theta6 = m[(1, 0)].atan2(m[(0, 0)]) - preferred_theta4;
        [(preferred_theta4, 0.0, theta6), (preferred_theta4 + PI, 0.0, theta6 + PI)]
    } else {
        // θ5 = π: m = Rz(θ4 − θ6)·Ry(π).
        let theta6 = preferred_theta4 - (-m[(1, 0)]).atan2(-m[(0, 0)]);
        [(preferred_theta4, PI, theta6), (preferred_theta4 + PI, -PI, theta6 + PI)]
    }
}

/// acos of a cosine from the law of cosines, tolerating rounding just outside
/// [−1, 1]; `None` when the triangle does not close (or the value is NaN).
fn acos_checked(cosine: f64) -> Option<f64> {
    (cosine.abs() <= 1.0 + COSINE_SLACK).then(|| cosine.clamp(-1.0, 1.0).acos())
}

/// `angle` wrapped into (−π, π].
fn wrap_pi(angle: f64) -> f64 {
    let wrapped = angle - TAU * (angle / TAU).round();
    if wrapped <= -PI {
        wrapped + TAU
    } else if wrapped > PI {
        wrapped - TAU
    } else {
        wrapped
    }
}

fn is_finite(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite())
}

/// Pushes every combination of admissible 2π equivalents of `q`.
fn expand(q: &Joints, ks: &[(i64, i64); 6], out: &mut Vec<Joints>) {
    let mut k: [i64; 6] = std::array::from_fn(|i| ks[i].0);
    loop {
        out.push(std::array::from_fn(|i| q[i] + TAU * k[i] as f64));
        // Odometer increment, last joint fastest.
        let mut i = 6;
        loop {
            if i == 0 {
                return;
            }
            i -= 1;
            if k[i] < ks[i].1 {
                k[i] += 1;
                break;
            }
            k[i] = ks[i].0;
        }
    }
}

#[cfg(test)]
mod tests;
