//! Collision rules and edge subdivision, checked on real scenes.

use bricklay_schema::kinematics::{flange_pose, tcp_pose};
use nalgebra::{Point3, Translation3};

use super::*;
use crate::ik::IkSolver;
use crate::lhs::sample_balanced;
use crate::rng::{self, StreamRng};
use crate::scene::tool_down;
use crate::trial::{home_configuration, TrialConfig};
use crate::wall::{WallParams, BRICKS};

struct Setup {
    layout: SceneLayout,
    robot: RobotDescription,
    gripper: GripperDescription,
    ik: IkSolver,
}

fn setup() -> Setup {
    let layout = SceneLayout::default();
    let robot = layout.robot(RobotDescription::irb2600_12_185());
    Setup { ik: IkSolver::new(&robot), gripper: links::gripper(), layout, robot }
}

fn wall() -> WallParams {
    sample_balanced(3, 5)[4].1
}

fn world(s: &Setup, w: &WallParams, k: usize) -> CollisionWorld {
    CollisionWorld::for_trial(&s.layout, &s.robot, &s.gripper, &w.bricks(), k)
}

fn random_q(rng: &mut StreamRng, robot: &RobotDescription) -> Joints {
    std::array::from_fn(|i| rng::uniform(rng, robot.joint_limits[i].min, robot.joint_limits[i].max))
}

#[test]
fn home_is_free_for_every_design_and_trial() {
    let s = setup();
    let home = home_configuration(&s.layout, &s.robot, &TrialConfig::default()).unwrap();
    for (_, w) in sample_balanced(11, 25) {
        for k in [0, 7, BRICKS - 1] {
            let mut world = world(&s, &w, k);
            for carrying in [false, true] {
                world.set_carrying(carrying);
                for phase in [CheckPhase::Transit, CheckPhase::Grasp, CheckPhase::Place] {
                    assert_eq!(world.in_collision(&home, phase), None);
                }
            }
        }
    }
}

/// At the zero pose the upper arm and forearm boxes overlap in the elbow (an
/// allowed pair), the wrist and the gripper body touch at the flange, and
/// nothing is reported.
#[test]
fn joined_links_are_not_flagged() {
    let s = setup();
    let world = world(&s, &wall(), 0);
    let q = [0.0; 6];
    let boxes = world.moving_boxes(&q);
    let overlap = |i: usize, j: usize| {
        let (a, b) = (&boxes[i], &boxes[j]);
        convert::boxes_intersect(
            &convert::pose(&a.pose),
            &convert::cuboid(&a.half, 0.0),
            &convert::pose(&b.pose),
            &convert::cuboid(&b.half, 0.0),
        )
    };
    assert!(overlap(part::UPPER_ARM, part::FOREARM));
    assert!(overlap(part::ELBOW, part::FOREARM));
    assert!(overlap(part::WRIST, part::GRIPPER));
    assert_eq!(world.in_collision(&q, CheckPhase::Transit), None);
}

#[test]
fn folded_arm_hits_itself() {
    let s = setup();
    let world = world(&s, &wall(), 0);
    // J5 folded fully back at a bent elbow brings the gripper onto the forearm;
    // search a small grid for a self-contact and check it names two robot
    // parts that are not joined.
    let mut found = None;
    'search: for j3 in [-3.0, -2.5, -2.0] {
        for j5 in [-2.09, 2.09] {
            let q = [0.0, 0.5, j3, 0.0, j5, 0.0];
            if let Some(c) = world.in_collision(&q, CheckPhase::Transit) {
                if let (Part::Robot(a), Part::Robot(b)) = (c.a, c.b) {
                    found = Some((a, b));
                    break 'search;
                }
            }
        }
    }
    let (a, b) = found.expect("no self-collision in a folded arm");
    assert!(!self_pair_allowed(a, b), "{a} {b}");
}

/// The carried brick at a placed brick's own pose overlaps it; lifted 5 mm it
/// is inside the clearance in transit (a contact) but free under the placing
/// rules, where the brick below may be touched.
#[test]
fn placed_bricks_block_with_clearance() {
    let s = setup();
    let w = wall();
    let bricks = w.bricks();
    let mut world = world(&s, &w, 10);
    world.set_carrying(true);
    let current = [0.3, 0.3, 0.0, 0.0, 1.2, 0.0];
    // Brick 5 is on the wall, directly under the target brick 10.
    let at = SceneLayout::place_pose(&bricks[5]);
    let q = s.ik.nearest(&at, &current).unwrap();
    let c = world.in_collision(&q, CheckPhase::Transit).expect("brick inside a placed brick");
    assert!(matches!(c.b, Part::PlacedBrick(0 | 5)), "{c}");
    assert!(world.in_collision(&q, CheckPhase::Place).is_some());
    let target = SceneLayout::place_pose(&bricks[10]);
    let q_target = s.ik.nearest(&target, &current).unwrap();
    assert_eq!(world.in_collision(&q_target, CheckPhase::Place), None);
    let c = world.in_collision(&q_target, CheckPhase::Transit).expect("resting on brick 5 violates the clearance");
    assert_eq!(c.b, Part::PlacedBrick(5), "{c}");
    let raised = Translation3::new(0.0, 0.0, 0.005) * target;
    let q_raised = s.ik.nearest(&raised, &q_target).unwrap();
    assert!(world.in_collision(&q_raised, CheckPhase::Transit).is_some());
    assert_eq!(world.in_collision(&q_raised, CheckPhase::Place), None);
    // 3 cm up, the clearance is kept.
    let high = Translation3::new(0.0, 0.0, 0.03) * target;
    let q_high = s.ik.nearest(&high, &q_target).unwrap();
    assert_eq!(world.in_collision(&q_high, CheckPhase::Transit), None);
}

/// Sweeping the arm down through the placed course is a collision.
#[test]
fn arm_through_placed_bricks_is_a_collision() {
    let s = setup();
    let w = wall();
    let bricks = w.bricks();
    let mut world = world(&s, &w, BRICKS - 1);
    world.set_carrying(false);
    let current = [0.3, 0.3, 0.0, 0.0, 1.2, 0.0];
    // Brick 12 is on the top course.
    let b = &bricks[12];
    let above = SceneLayout::place_pose(b);
    let a = s.ik.nearest(&(Translation3::new(0.0, 0.0, 0.3) * above), &current).unwrap();
    let through = s.ik.nearest(&(Translation3::new(0.0, 0.0, -0.03) * above), &a).unwrap();
    assert_eq!(world.in_collision(&a, CheckPhase::Transit), None);
    let c = world.edge_free(&a, &through, CheckPhase::Transit).unwrap_err();
    assert!(matches!(c.b, Part::PlacedBrick(_)), "{c}");
    assert!(matches!(c.a, Part::Robot(i) if i >= part::GRIPPER), "{c}");
}

#[test]
fn floor_and_feeder_are_obstacles() {
    let s = setup();
    let world = world(&s, &wall(), 0);
    let current = [-0.05, 0.5, 0.0, 0.0, 1.0, 0.0];
    // TCP on the floor in front of the robot: the fingers are below z = 0.
    let low = Isometry3::from_parts(Translation3::new(1.3, 0.4, 0.02), tool_down(0.0));
    let q = s.ik.nearest(&low, &current).unwrap();
    assert_eq!(world.in_collision(&q, CheckPhase::Transit).map(|c| c.b), Some(Part::Floor));
    // TCP 3 cm inside the feeder table.
    let mut pick = s.layout.pick_pose();
    pick.translation.vector.z -= 0.06;
    let q = s.ik.nearest(&pick, &current).unwrap();
    assert_eq!(world.in_collision(&q, CheckPhase::Grasp).map(|c| c.b), Some(Part::Feeder));
    // At the pick pose the fingers clear the table top and the brick rests on it.
    let mut world = world;
    world.set_carrying(true);
    let q = s.ik.nearest(&s.layout.pick_pose(), &current).unwrap();
    assert_eq!(world.in_collision(&q, CheckPhase::Grasp), None);
    // Free motion keeps the clearance from the feeder too.
    assert_eq!(world.in_collision(&q, CheckPhase::Transit).map(|c| c.b), Some(Part::Feeder));
    let lifted = Translation3::new(0.0, 0.0, 0.02) * s.layout.pick_pose();
    let q = s.ik.nearest(&lifted, &q).unwrap();
    assert_eq!(world.in_collision(&q, CheckPhase::Transit), None);
}

/// Along random edges, consecutive tested configurations move the TCP, every
/// corner of the carried brick and of the gripper by less than 1 cm.
#[test]
fn edge_subdivision_bounds_tool_motion() {
    let s = setup();
    let mut world = world(&s, &wall(), 0);
    world.set_carrying(true);
    let mut rng = rng::stream(99, 0, 0);
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let a = random_q(&mut rng, &s.robot);
        let b = random_q(&mut rng, &s.robot);
        // Also short edges, like planner steps.
        let b = if rng::uniform01(&mut rng) < 0.5 { lerp(&a, &b, 0.05) } else { b };
        let samples = world.edge_samples(&a, &b);
        assert_eq!(samples.len(), world.subdivisions(&a, &b) + 1);
        let points = |q: &Joints| -> Vec<Point3<f64>> {
            let tcp = tcp_pose(&s.robot, q);
            let mut p = vec![Point3::from(tcp.translation.vector)];
            p.extend(links::carried_brick(&tcp).corners());
            let flange = flange_pose(&s.robot, q);
            for part in &s.gripper.parts {
                let obb = Obb::new(
                    flange * bricklay_schema::kinematics::pose_to_isometry(&part.pose),
                    part.size,
                    Material::Gripper,
                );
                p.extend(obb.corners());
            }
            p
        };
        // Finer samples inside each interval too: the bound is on the path.
        for pair in samples.windows(2) {
            let start = points(&pair[0]);
            for t in [0.25, 0.5, 0.75, 1.0] {
                let mid = points(&lerp(&pair[0], &pair[1], t));
                for (p, q) in start.iter().zip(&mid) {
                    worst = worst.max((p - q).norm());
                }
            }
        }
    }
    assert!(worst < RESOLUTION, "a tool point moved {worst} m between checks");
    assert!(worst > 0.3 * RESOLUTION, "the bound is far too loose: {worst} m");
}

#[test]
fn edge_with_a_blocked_middle_is_not_free() {
    let s = setup();
    let mut world = world(&s, &wall(), 0);
    let a = [-0.6, 0.2, 0.0, 0.0, 1.3, 0.0];
    let b = [0.6, 0.2, 0.0, 0.0, 1.3, 0.0];
    assert!(world.edge_free(&a, &b, CheckPhase::Transit).is_ok());
    let mid = tcp_pose(&s.robot, &lerp(&a, &b, 0.5));
    let obstacle =
        Obb::new(Isometry3::from_parts(mid.translation, Default::default()), [0.2, 0.2, 0.2], Material::Feeder);
    let part = world.add_obstacle(&obstacle, 0.0);
    assert_eq!(world.in_collision(&a, CheckPhase::Transit), None);
    assert_eq!(world.in_collision(&b, CheckPhase::Transit), None);
    assert_eq!(world.edge_free(&a, &b, CheckPhase::Transit).unwrap_err().b, part);
}
