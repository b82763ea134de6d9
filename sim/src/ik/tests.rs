//! IK and FK checked against `rs-opw-kinematics`, an independent implementation
//! of the same OPW model, and against each other.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use bricklay_schema::kinematics::{flange_pose_in_base, model_angles, tcp_pose};
use bricklay_schema::robot::{OpwParameters, PoseXyzQuat, Range, RobotDescription};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rs_opw_kinematics::glam::{DQuat, DVec3};
use rs_opw_kinematics::kinematic_traits::{Kinematics, Pose};
use rs_opw_kinematics::kinematics_impl::OPWKinematics;
use rs_opw_kinematics::parameters::opw_kinematics::Parameters;

use super::*;
use crate::rng::{self, StreamRng};

fn oracle(robot: &RobotDescription) -> OPWKinematics {
    let o = robot.opw;
    OPWKinematics::new(Parameters {
        a1: o.a1,
        a2: o.a2,
        b: o.b,
        c1: o.c1,
        c2: o.c2,
        c3: o.c3,
        c4: o.c4,
        offsets: robot.joint_offsets,
        sign_corrections: robot.joint_signs.map(|s| s as i8),
        dof: 6,
    })
}

fn to_oracle_pose(pose: &Isometry3<f64>) -> Pose {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    Pose::from_parts(DVec3::new(t.x, t.y, t.z), DQuat::from_xyzw(q.i, q.j, q.k, q.w))
}

fn from_oracle_pose(pose: &Pose) -> Isometry3<f64> {
    let t = pose.translation;
    let q = pose.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
    )
}

/// Position error (m) and rotation error (rad) between two poses.
fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    ((a.translation.vector - b.translation.vector).norm(), a.rotation.angle_to(&b.rotation))
}

fn random_in(rng: &mut StreamRng, limits: &[Range; 6]) -> Joints {
    std::array::from_fn(|i| rng::uniform(rng, limits[i].min, limits[i].max))
}

fn wide() -> [Range; 6] {
    [Range::new(-PI, PI); 6]
}

/// A robot unlike the IRB 2600 in every respect the convention touches: lateral
/// offset b, positive a2, mirrored joints and unusual offsets.
fn odd_robot() -> RobotDescription {
    let mut robot = RobotDescription::irb2600_12_185();
    robot.model = "test arm".into();
    robot.opw = OpwParameters { a1: 0.2, a2: 0.05, b: 0.08, c1: 0.5, c2: 0.75, c3: 0.6, c4: 0.12 };
    robot.joint_signs = [1.0, -1.0, 1.0, -1.0, -1.0, 1.0];
    robot.joint_offsets = [0.3, -0.4, -FRAC_PI_2, 1.0, -0.2, 2.5];
    robot.joint_limits = [Range::new(-TAU, TAU); 6];
    robot
}

fn robots() -> [RobotDescription; 3] {
    [RobotDescription::irb2600_12_185(), RobotDescription::irb2600_12_165(), odd_robot()]
}

/// Angular distance between two joint vectors, modulo 2π per joint.
fn wrapped_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| wrap_pi(x - y).abs()).fold(0.0, f64::max)
}

/// |sin θ5| of the model: how far from the wrist singularity.
fn wrist_sine(robot: &RobotDescription, q: &Joints) -> f64 {
    model_angles(robot, q)[4].sin().abs()
}

#[test]
fn forward_kinematics_matches_rs_opw_kinematics() {
    for (r, robot) in robots().iter().enumerate() {
        let kin = oracle(robot);
        let mut rng = rng::stream(1, r as u64, 0);
        for _ in 0..3000 {
            let q = random_in(&mut rng, &wide());
            let ours = flange_pose_in_base(robot, &q);
            let theirs = from_oracle_pose(&kin.forward(&q));
            let (dp, dr) = pose_error(&ours, &theirs);
            assert!(dp < 1e-12 && dr < 1e-7, "{}: q = {q:?}: {dp} m, {dr} rad", robot.model);
            // Rotation compared through the matrices, which avoids acos' poor
            // resolution near zero angle.
            let dm =
                (ours.rotation.to_rotation_matrix().matrix() - theirs.rotation.to_rotation_matrix().matrix()).amax();
            assert!(dm < 1e-12, "{}: q = {q:?}: rotation differs by {dm}", robot.model);
        }
    }
}

#[test]
fn inverse_kinematics_matches_rs_opw_kinematics() {
    let mut compared = 0;
    for (r, robot) in robots().iter().enumerate() {
        let kin = oracle(robot);
        let solver = IkSolver::new(robot);
        let mut rng = rng::stream(2, r as u64, 0);
        for _ in 0..3000 {
            let q = random_in(&mut rng, &wide());
            if wrist_sine(robot, &q) < 1e-3 {
                continue;
            }
            let pose = flange_pose_in_base(robot, &q);
            let ours = solver.solve_flange_in_base(&pose, 0.0).unwrap();
            let theirs = kin.inverse(&to_oracle_pose(&pose));
            // 4 solutions per shoulder branch that reaches (the backward branch may not).
            assert!(ours.len() == 4 || ours.len() == 8, "{}: q = {q:?}: {} solutions", robot.model, ours.len());
            assert!(!theirs.is_empty(), "{}: oracle found nothing for q = {q:?}", robot.model);
            // Every oracle solution is one of ours (modulo 2π), and the generating
            // configuration is among ours.
            for t in &theirs {
                let d = ours.iter().map(|o| wrapped_distance(o, t)).fold(f64::INFINITY, f64::min);
                assert!(d < 1e-7, "{}: q = {q:?}: oracle solution {t:?} missing (nearest {d})", robot.model);
            }
            for o in ours.iter() {
                let d = theirs.iter().map(|t| wrapped_distance(o, t)).fold(f64::INFINITY, f64::min);
                assert!(d < 1e-7, "{}: q = {q:?}: our solution {o:?} unknown to the oracle (nearest {d})", robot.model);
            }
            let d = ours.iter().map(|o| wrapped_distance(o, &q)).fold(f64::INFINITY, f64::min);
            assert!(d < 1e-9, "{}: q = {q:?} not recovered ({d})", robot.model);
            compared += theirs.len();
        }
    }
    assert!(compared > 3 * 2900 * 4, "only {compared} oracle solutions compared");
}

#[test]
fn every_solution_reproduces_the_pose_and_nearest_recovers_the_configuration() {
    let mut robot = RobotDescription::irb2600_12_185();
    robot.base_pose = PoseXyzQuat { xyz: [0.65, -0.28, 0.0], quat: [0.0, 0.0, 0.3826834323650898, 0.9238795325112867] };
    robot.tcp_offset = PoseXyzQuat { xyz: [0.01, -0.02, 0.21], quat: [1.0, 0.0, 0.0, 0.0] };
    let solver = IkSolver::new(&robot);
    let mut rng = rng::stream(3, 0, 0);
    let (mut worst_pose, mut worst_joint) = (0.0_f64, 0.0_f64);
    for _ in 0..5000 {
        let q = random_in(&mut rng, &robot.joint_limits);
        let target = tcp_pose(&robot, &q);
        for s in solver.solve(&target).unwrap().iter() {
            let (dp, _) = pose_error(&tcp_pose(&robot, s), &target);
            let dm = (tcp_pose(&robot, s).rotation.to_rotation_matrix().matrix()
                - target.rotation.to_rotation_matrix().matrix())
            .amax();
            worst_pose = worst_pose.max(dp).max(dm);
        }
        if wrist_sine(&robot, &q) > 1e-3 {
            let found = solver.nearest(&target, &q).unwrap();
            let d = q.iter().zip(&found).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            worst_joint = worst_joint.max(d);
        }
    }
    eprintln!("IK∘FK round trip: worst pose error {worst_pose:.2e}, worst joint error {worst_joint:.2e} rad");
    assert!(worst_pose < 1e-9, "{worst_pose}");
    assert!(worst_joint < 1e-9, "{worst_joint}");
}

#[test]
fn wide_wrist_limits_admit_the_2pi_equivalents() {
    let robot = RobotDescription::irb2600_12_185();
    let solver = IkSolver::new(&robot);
    let q = [0.3, 0.2, -0.4, 5.5, 0.7, -5.0];
    assert!(solver.within_limits(&q));
    let target = tcp_pose(&robot, &q);

    // From q itself: q, although J4 and J6 lie beyond ±π.
    let found = solver.nearest(&target, &q).unwrap();
    assert!(wrapped_distance(&found, &q) < 1e-9 && (found[3] - 5.5).abs() < 1e-9 && (found[5] + 5.0).abs() < 1e-9);

    // From a configuration near the other equivalents: those.
    let current = [0.3, 0.2, -0.4, -0.5, 0.7, 1.0];
    let found = solver.nearest(&target, &current).unwrap();
    assert!((found[3] - (5.5 - TAU)).abs() < 1e-9, "{found:?}");
    assert!((found[5] - (-5.0 + TAU)).abs() < 1e-9, "{found:?}");

    // Listing: J4 ∈ {5.5 − 2π, 5.5} and J6 ∈ {−5.0, −5.0 + 2π} all appear
    // (5.5 + 2π and −5.0 − 2π exceed ±400°).
    let all = solver.solve_within_limits(&target).unwrap();
    for (j4, j6) in [(5.5, -5.0), (5.5 - TAU, -5.0), (5.5, -5.0 + TAU), (5.5 - TAU, -5.0 + TAU)] {
        let expected = [q[0], q[1], q[2], j4, q[4], j6];
        assert!(all.iter().any(|s| s.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-9)), "{expected:?} missing");
    }
    assert!(all.iter().all(|s| solver.within_limits(s)));
}

/// The listing within limits is exactly the set of 2π equivalents of the raw
/// solutions that the limits admit, counted by brute force.
#[test]
fn listing_within_limits_is_exactly_the_admissible_equivalents() {
    let robot = RobotDescription::irb2600_12_185();
    let solver = IkSolver::new(&robot);
    let mut rng = rng::stream(4, 0, 0);
    let mut nonempty = 0;
    for _ in 0..500 {
        let q = random_in(&mut rng, &wide());
        let target = tcp_pose(&robot, &q);
        let raw = solver.solve(&target).unwrap();
        let expected: usize = raw
            .iter()
            .map(|s| {
                (0..6)
                    .map(|i| (-3..=3).filter(|k| robot.joint_limits[i].contains(s[i] + TAU * *k as f64)).count())
                    .product::<usize>()
            })
            .sum();
        match solver.solve_within_limits(&target) {
            Ok(all) => {
                nonempty += 1;
                assert_eq!(all.len(), expected);
                assert!(all.iter().all(|s| solver.within_limits(s)));
                let nearest = solver.nearest(&target, &q).unwrap();
                assert!(solver.within_limits(&nearest));
                // No listed solution is closer to q than the chosen one.
                let cost = |s: &Joints| s.iter().zip(&q).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
                assert!(all.iter().all(|s| cost(s) >= cost(&nearest) - 1e-12));
            }
            Err(IkError::NoSolutionWithinLimits { violations }) => {
                assert_eq!(expected, 0);
                assert_eq!(violations.len(), raw.len());
                for v in &violations {
                    assert!(!v.limits.contains(v.value));
                }
            }
            Err(e) => panic!("unexpected {e}"),
        }
    }
    assert!(nonempty > 100, "{nonempty}");
}

#[test]
fn a_pose_whose_solutions_all_break_a_limit_is_reported() {
    let mut robot = RobotDescription::irb2600_12_185();
    robot.joint_limits[0] = Range::new(0.0, 0.1);
    let solver = IkSolver::new(&robot);
    let target = tcp_pose(&robot, &[1.0, 0.2, -0.3, 0.4, 0.5, 0.6]);
    let err = solver.nearest(&target, &[0.0; 6]).unwrap_err();
    let IkError::NoSolutionWithinLimits { violations } = &err else { panic!("{err}") };
    assert_eq!(violations.len(), 8);
    assert!(violations.iter().all(|v| v.joint == 0));
    assert!(err.to_string().contains("J1"), "{err}");
    assert_eq!(solver.solve_within_limits(&target).unwrap_err(), err);
}

#[test]
fn unreachable_and_non_finite_inputs_are_errors() {
    let robot = RobotDescription::irb2600_12_185();
    let solver = IkSolver::new(&robot);
    let far = Isometry3::translation(4.0, 0.0, 0.5);
    assert!(matches!(solver.solve(&far), Err(IkError::Unreachable { .. })));
    assert!(matches!(solver.nearest(&far, &[0.0; 6]), Err(IkError::Unreachable { .. })));
    let nan = Isometry3::translation(f64::NAN, 0.0, 0.5);
    assert!(matches!(solver.solve(&nan), Err(IkError::NonFinite { .. })));
    let home = tcp_pose(&robot, &[0.0; 6]);
    assert!(matches!(solver.nearest(&home, &[0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0]), Err(IkError::NonFinite { .. })));
}

#[test]
fn wrist_singularity_keeps_the_current_j4() {
    let robot = RobotDescription::irb2600_12_185();
    let solver = IkSolver::new(&robot);
    let q = [0.2, 0.1, 0.3, 0.7, 0.0, 0.4];
    let target = tcp_pose(&robot, &q);
    let current = [0.2, 0.1, 0.3, 1.1, 0.0, 0.0];
    let found = solver.nearest(&target, &current).unwrap();
    assert!((found[3] - 1.1).abs() < 1e-12, "{found:?}");
    assert!((found[3] + found[5] - (q[3] + q[5])).abs() < 1e-9, "{found:?}");
    let (dp, dr) = pose_error(&tcp_pose(&robot, &found), &target);
    assert!(dp < 1e-12 && dr < 1e-7);
}
