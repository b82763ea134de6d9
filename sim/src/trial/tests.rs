//! The expert motion of whole trials, on sampled designs.

use bricklay_schema::kinematics::{pose_to_isometry, tcp_pose};
use bricklay_schema::robot::PoseXyzQuat;
use bricklay_schema::DesignClass;

use super::*;
use crate::collision::CheckPhase;
use crate::lhs::{sample_balanced, sample_class};

fn model() -> RobotDescription {
    RobotDescription::irb2600_12_185()
}

fn pose_of(xyz: [f64; 3], quat: [f64; 4]) -> Isometry3<f64> {
    pose_to_isometry(&PoseXyzQuat { xyz, quat })
}

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>, metres: f64, degrees: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() <= metres
        && a.rotation.angle_to(&b.rotation) <= degrees.to_radians()
}

fn trial(wall: &WallParams, k: usize, seed: u64) -> Trial {
    run_trial(&SceneLayout::default(), &model(), wall, k, seed, 3, &TrialConfig::default())
        .unwrap_or_else(|e| panic!("trial {k}: {e}"))
}

#[test]
fn same_seed_same_trial() {
    let wall = sample_balanced(5, 5)[4].1;
    for k in [0, 9, 14] {
        let a = trial(&wall, k, 21);
        let b = trial(&wall, k, 21);
        assert_eq!(a, b);
        // Another seed plans with other streams; it may or may not differ, but
        // it must succeed too.
        let _ = trial(&wall, k, 22);
    }
}

#[test]
fn frames_respect_speed_limits_and_the_script() {
    let layout = SceneLayout::default();
    let robot = layout.robot(model());
    let config = TrialConfig::default();
    let home = home_configuration(&layout, &robot, &config).unwrap();
    for (_, wall) in sample_balanced(8, 5) {
        for k in [0, 4, 7, 14] {
            let t = trial(&wall, k, 1);
            let f = &t.frames;
            assert_eq!(f[0].joints, home);
            assert_eq!(t.home, home);
            assert_eq!(f[0].phase, Phase::Approach);
            assert!(!f[0].gripper_closed);
            // Speeds: |Δq_i|·fps within the speed fraction of the limit.
            for w in f.windows(2) {
                for i in 0..6 {
                    let speed = (w[1].joints[i] - w[0].joints[i]).abs() * config.fps;
                    let limit = robot.max_joint_speeds[i];
                    assert!(speed <= limit * config.speed_fraction * (1.0 + 1e-9), "J{} at {speed} rad/s", i + 1);
                }
                assert!(robot.joint_limits.iter().zip(&w[1].joints).all(|(r, v)| r.contains(*v)));
            }
            // Closed exactly once, at the feeder; opened at the target.
            let grasp = f.iter().position(|x| x.gripper_closed).unwrap();
            let release = t.release_frame().unwrap();
            assert!(f[grasp..release].iter().all(|x| x.gripper_closed));
            assert!(f[release..].iter().all(|x| !x.gripper_closed));
            assert!(close(&pose_of(f[grasp].tcp_xyz, f[grasp].tcp_quat), &layout.pick_pose(), 1e-3, 0.1));
            let at_release = pose_of(f[release].tcp_xyz, f[release].tcp_quat);
            assert!(close(&at_release, &t.target, 1e-3, 0.1));
            assert!(close(&tcp_pose(&robot, &f[release].joints), &t.target, 1e-3, 0.1));
            assert!(close(&pose_of(f[release].target_xyz, f[release].target_quat), &t.target, 1e-9, 1e-6));
            // The target is the brick's pose, up to the brick's half-turn symmetry.
            assert!(
                close(&t.target, &SceneLayout::place_pose(&t.brick), 1e-9, 1e-6)
                    || close(
                        &t.target,
                        &Isometry3::from_parts(t.target.translation, tool_down(t.brick.yaw + PI)),
                        1e-9,
                        1e-6
                    )
            );
            assert_eq!(f[release - 1].joints, f[release].joints, "the release holds still");
            // Phases in script order.
            let order = [
                Phase::Approach,
                Phase::GraspDescent,
                Phase::Grasp,
                Phase::Lift,
                Phase::Transfer,
                Phase::PlaceDescent,
                Phase::Release,
                Phase::Retreat,
            ];
            let rank = |p: Phase| order.iter().position(|o| *o == p).unwrap();
            assert!(f.windows(2).all(|w| rank(w[0].phase) <= rank(w[1].phase)));
            assert_eq!(f.last().unwrap().phase, Phase::Retreat);
        }
    }
}

/// Replaying the frames as straight joint-space edges, under each phase's rules,
/// never collides.
#[test]
fn frame_to_frame_motion_is_collision_free() {
    let layout = SceneLayout::default();
    let robot = layout.robot(model());
    let gripper = crate::links::gripper();
    for (_, wall) in sample_balanced(9, 5) {
        for k in [3, 8, 13] {
            let t = trial(&wall, k, 2);
            let mut world = CollisionWorld::for_trial(&layout, &robot, &gripper, &wall.bricks(), k);
            for w in t.frames.windows(2) {
                let rules = match w[1].phase {
                    Phase::Approach | Phase::Transfer => CheckPhase::Transit,
                    Phase::GraspDescent | Phase::Grasp | Phase::Lift => CheckPhase::Grasp,
                    Phase::PlaceDescent | Phase::Release | Phase::Retreat => CheckPhase::Place,
                };
                world.set_carrying(w[0].gripper_closed && w[1].gripper_closed);
                if let Err(c) = world.edge_free(&w[0].joints, &w[1].joints, rules) {
                    panic!("trial {k}, {:?}: {c}", w[1].phase);
                }
            }
        }
    }
}

/// Every trial of sampled designs of every class is planned.
#[test]
fn feasibility_of_sampled_designs() {
    let designs = sample_balanced(2024, 25);
    let mut failures = Vec::new();
    let mut ok = 0;
    for (task, (class, wall)) in designs.iter().enumerate() {
        for k in 0..BRICKS {
            match run_trial(&SceneLayout::default(), &model(), wall, k, 2024, task as u64, &TrialConfig::default()) {
                Ok(_) => ok += 1,
                Err(e) => failures.push(format!("task {task} ({class:?}) brick {k}: {e}")),
            }
        }
    }
    assert!(failures.is_empty(), "{ok} of {} trials planned; failures: {failures:#?}", designs.len() * BRICKS);
}

/// Designs whose neighbours are closer than the 1 cm clearance can still be
/// placed: on the final descent the clearance shrinks to the real gap.
#[test]
fn tight_designs_are_placeable() {
    let tight: Vec<WallParams> = sample_class(77, DesignClass::WaveRotated, 6000)
        .into_iter()
        .filter(|w| {
            let c = w.clearance();
            c.min_gap > 0.0 && c.min_gap < crate::wall::REQUIRED_CLEARANCE
        })
        .take(3)
        .collect();
    assert!(!tight.is_empty(), "no design tighter than the clearance in the sample");
    for wall in &tight {
        for k in 0..BRICKS {
            if let Err(e) = run_trial(&SceneLayout::default(), &model(), wall, k, 5, 0, &TrialConfig::default()) {
                panic!("gap {:.4} m: trial {k}: {e}", wall.clearance().min_gap);
            }
        }
    }
}

#[test]
fn bad_requests_are_typed() {
    let wall = sample_balanced(1, 1)[0].1;
    let layout = SceneLayout::default();
    assert_eq!(
        run_trial(&layout, &model(), &wall, 15, 0, 0, &TrialConfig::default()),
        Err(TrialError::NoSuchBrick { k: 15 })
    );
    let config = TrialConfig { fps: 0.0, ..TrialConfig::default() };
    assert!(matches!(run_trial(&layout, &model(), &wall, 0, 0, 0, &config), Err(TrialError::InvalidConfig { .. })));
    let starved = TrialConfig {
        planner: PlannerConfig { max_iterations: 0, ..PlannerConfig::default() },
        ..TrialConfig::default()
    };
    // With no iterations only a free direct edge can succeed; either way the
    // answer is a trial or a typed planning failure.
    match run_trial(&layout, &model(), &wall, 14, 0, 0, &starved) {
        Ok(t) => assert_eq!(t.stats.plan.iterations, 0),
        Err(e) => assert!(matches!(e, TrialError::Planning { attempts: 5, .. }), "{e}"),
    }
}

#[test]
fn config_round_trips_and_rejects_unknown_fields() {
    let config = TrialConfig::default();
    let json = serde_json::to_string(&config).unwrap();
    assert_eq!(serde_json::from_str::<TrialConfig>(&json).unwrap(), config);
    assert!(serde_json::from_str::<TrialConfig>(r#"{"fps": 10, "speed": 1}"#).is_err());
    let partial: TrialConfig = serde_json::from_str(r#"{"fps": 15}"#).unwrap();
    assert_eq!(partial.fps, 15.0);
}

/// A `rotated` design whose last brick is 0.43 m from the base axis, on the top
/// course: 15 cm above it J3 would pass its +75° limit, so the approach is
/// lowered and the trial is still planned (found by the 400-design benchmark).
#[test]
fn close_high_brick_uses_a_lower_approach() {
    let (class, wall) = sample_balanced(11, 400)[307];
    assert_eq!(class, DesignClass::Rotated);
    let t = trial(&wall, 14, 11);
    let pre_place = t.frames.iter().rev().find(|f| f.phase == Phase::Transfer).unwrap();
    let height = pre_place.tcp_xyz[2] - t.target.translation.vector.z;
    assert!(height < TrialConfig::default().place_approach - 1e-3, "{height}");
}
