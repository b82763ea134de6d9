//! Joint-space motion planning: RRT-Connect (Kuffner and LaValle, 2000) with
//! goal bias and a bounded budget, then seeded shortcut smoothing.
//!
//! Every random number comes from the [`StreamRng`] the caller passes (a
//! [`crate::rng`] stream), and nearest neighbours are found by a linear scan in
//! insertion order with ties going to the older node, so a plan is a pure
//! function of (start, goal, world, config, stream).
//!
//! Samples are drawn uniformly within the joint limits (J4 and J6 span ±400°, so
//! their samples do too); the metric is the Euclidean joint distance (rad).

use bricklay_schema::kinematics::Joints;
use bricklay_schema::robot::Range;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::collision::{lerp, CheckPhase, CollisionWorld, Contact};
use crate::ik::{IkError, IkSolver};
use crate::rng::{self, StreamRng};

/// Planner settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Most RRT-Connect iterations (one extend of one tree and one connect of
    /// the other per iteration).
    pub max_iterations: usize,
    /// Most nodes in both trees together.
    pub max_nodes: usize,
    /// Longest extension step (rad, Euclidean in joint space).
    pub step: f64,
    /// Probability that a sample is the other tree's root.
    pub goal_bias: f64,
    /// Shortcut attempts after a path is found.
    pub smoothing_iterations: usize,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self { max_iterations: 2000, max_nodes: 4000, step: 0.35, goal_bias: 0.1, smoothing_iterations: 60 }
    }
}

/// Why no path was returned.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    #[error("start configuration {q:?} is in collision: {contact}")]
    /// The start configuration is in collision.
    StartInCollision {
        /// The configuration (rad).
        q: Joints,
        /// What touches.
        contact: Contact,
    },
    #[error("goal configuration {q:?} is in collision: {contact}")]
    /// The goal configuration is in collision.
    GoalInCollision {
        /// The configuration (rad).
        q: Joints,
        /// What touches.
        contact: Contact,
    },
    #[error("goal pose (xyz {xyz:?}, quat {quat:?}) has no IK solution: {source}")]
    /// The goal pose has no inverse-kinematics solution.
    GoalUnreachable {
        /// Its position (m).
        xyz: [f64; 3],
        /// Its orientation (quaternion x, y, z, w).
        quat: [f64; 4],
        /// Why.
        source: IkError,
    },
    #[error("budget exhausted after {iterations} iterations and {nodes} nodes")]
    /// The planner ran out of its iterations without joining the trees.
    BudgetExhausted {
        /// Iterations run.
        iterations: usize,
        /// Nodes in both trees.
        nodes: usize,
    },
}

/// Deterministic statistics of one plan.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PlanStats {
    /// RRT-Connect iterations run (0 when the direct edge was free).
    pub iterations: usize,
    /// Nodes in both trees when the trees met.
    pub nodes: usize,
    /// Joint-space length of the raw path (rad).
    pub raw_length: f64,
    /// Joint-space length after smoothing (rad).
    pub length: f64,
    /// Shortcuts that were accepted.
    pub shortcuts: usize,
    /// Configurations collision-checked while planning and smoothing.
    pub checks: u64,
}

/// A collision-free joint path from start to goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The joint configurations from start to goal (rad).
    pub path: Vec<Joints>,
    /// How the plan was found.
    pub stats: PlanStats,
}

/// Joint-space length of a path (rad).
pub fn path_length(path: &[Joints]) -> f64 {
    path.windows(2).map(|w| dist(&w[0], &w[1])).sum()
}

fn dist(a: &Joints, b: &Joints) -> f64 {
    (0..6).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

struct Tree {
    nodes: Vec<Joints>,
    parent: Vec<usize>,
}

impl Tree {
    fn new(root: Joints) -> Self {
        Self { nodes: vec![root], parent: vec![usize::MAX] }
    }

    fn nearest(&self, q: &Joints) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, n) in self.nodes.iter().enumerate() {
            let d: f64 = (0..6).map(|j| (n[j] - q[j]).powi(2)).sum();
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1
    }

    fn add(&mut self, q: Joints, parent: usize) -> usize {
        self.nodes.push(q);
        self.parent.push(parent);
        self.nodes.len() - 1
    }

    /// Root-to-node path.
    fn path_to(&self, mut i: usize) -> Vec<Joints> {
        let mut out = Vec::new();
        while i != usize::MAX {
            out.push(self.nodes[i]);
            i = self.parent[i];
        }
        out.reverse();
        out
    }
}

enum Extend {
    Reached(usize),
    Advanced(usize),
    Trapped,
}

/// Plans a path from `start` to `goal` in `world` under `phase`'s rules.
pub fn plan(
    world: &CollisionWorld,
    phase: CheckPhase,
    start: &Joints,
    goal: &Joints,
    config: &PlannerConfig,
    rng: &mut StreamRng,
) -> Result<Plan, PlanError> {
    let checks_before = world.checks();
    if let Some(contact) = world.in_collision(start, phase) {
        return Err(PlanError::StartInCollision { q: *start, contact });
    }
    if let Some(contact) = world.in_collision(goal, phase) {
        return Err(PlanError::GoalInCollision { q: *goal, contact });
    }
    let limits = world.robot().joint_limits;
    let free = |a: &Joints, b: &Joints| world.edge_free(a, b, phase).is_ok();

    let (raw, iterations, nodes) = if free(start, goal) {
        (vec![*start, *goal], 0, 2)
    } else {
        connect_trees(start, goal, &limits, config, rng, &free)?
    };

    let raw_length = path_length(&raw);
    let (path, shortcuts) = shortcut(raw, config.smoothing_iterations, rng, &free);
    Ok(Plan {
        stats: PlanStats {
            iterations,
            nodes,
            raw_length,
            length: path_length(&path),
            shortcuts,
            checks: world.checks() - checks_before,
        },
        path,
    })
}

/// RRT-Connect between `start` and `goal` (their straight edge blocked): the
/// raw path start → goal, the iterations it took and the trees' nodes.
fn connect_trees(
    start: &Joints,
    goal: &Joints,
    limits: &[Range; 6],
    config: &PlannerConfig,
    rng: &mut StreamRng,
    free: &impl Fn(&Joints, &Joints) -> bool,
) -> Result<(Vec<Joints>, usize, usize), PlanError> {
    let mut a = Tree::new(*start);
    let mut b = Tree::new(*goal);
    // Whether `a` is the start tree.
    let mut a_is_start = true;
    let mut found = None;
    let mut iterations = 0;
    while iterations < config.max_iterations && a.nodes.len() + b.nodes.len() < config.max_nodes {
        iterations += 1;
        let target = if rng::uniform01(rng) < config.goal_bias { b.nodes[0] } else { sample(rng, limits) };
        if let Extend::Advanced(new) | Extend::Reached(new) = extend(&mut a, &target, config.step, free) {
            let q_new = a.nodes[new];
            // Connect: extend b towards q_new until it gets there or is blocked.
            loop {
                match extend(&mut b, &q_new, config.step, free) {
                    Extend::Reached(meet) => {
                        found = Some((new, meet));
                        break;
                    }
                    Extend::Advanced(_) => {
                        if a.nodes.len() + b.nodes.len() >= config.max_nodes {
                            break;
                        }
                    }
                    Extend::Trapped => break,
                }
            }
            if found.is_some() {
                break;
            }
        }
        std::mem::swap(&mut a, &mut b);
        a_is_start = !a_is_start;
    }
    let nodes = a.nodes.len() + b.nodes.len();
    let Some((ia, ib)) = found else {
        return Err(PlanError::BudgetExhausted { iterations, nodes });
    };
    let (mut first, mut second) = (a.path_to(ia), b.path_to(ib));
    if !a_is_start {
        std::mem::swap(&mut first, &mut second);
    }
    // first: start → meet, second: goal → meet (same meeting configuration).
    second.pop();
    second.reverse();
    first.extend(second);
    Ok((first, iterations, nodes))
}

/// Solves IK for a goal TCP pose (the solution nearest `start`) and plans to it.
pub fn plan_to_pose(
    world: &CollisionWorld,
    ik: &IkSolver,
    phase: CheckPhase,
    start: &Joints,
    goal: &Isometry3<f64>,
    config: &PlannerConfig,
    rng: &mut StreamRng,
) -> Result<Plan, PlanError> {
    let q_goal = ik.nearest(goal, start).map_err(|source| {
        let (xyz, quat) = bricklay_schema::kinematics::to_xyz_quat(goal);
        PlanError::GoalUnreachable { xyz, quat, source }
    })?;
    plan(world, phase, start, &q_goal, config, rng)
}

fn sample(rng: &mut StreamRng, limits: &[Range; 6]) -> Joints {
    std::array::from_fn(|i| rng::uniform(rng, limits[i].min, limits[i].max))
}

fn extend(tree: &mut Tree, target: &Joints, step: f64, free: &impl Fn(&Joints, &Joints) -> bool) -> Extend {
    let near = tree.nearest(target);
    let q_near = tree.nodes[near];
    let d = dist(&q_near, target);
    let (q_new, reached) = if d <= step { (*target, true) } else { (lerp(&q_near, target, step / d), false) };
    if !free(&q_near, &q_new) {
        return Extend::Trapped;
    }
    let i = tree.add(q_new, near);
    if reached {
        Extend::Reached(i)
    } else {
        Extend::Advanced(i)
    }
}

/// Random shortcuts: pick two points on the path (at vertices or along its
/// segments), and replace what lies between by a straight edge when it is free.
fn shortcut(
    mut path: Vec<Joints>,
    iterations: usize,
    rng: &mut StreamRng,
    free: &impl Fn(&Joints, &Joints) -> bool,
) -> (Vec<Joints>, usize) {
    let mut accepted = 0;
    for _ in 0..iterations {
        if path.len() < 3 {
            break;
        }
        let segments = path.len() - 1;
        let mut s1 = rng::below(rng, segments as u64) as usize;
        let mut s2 = rng::below(rng, segments as u64) as usize;
        let mut t1 = rng::uniform01(rng);
        let mut t2 = rng::uniform01(rng);
        if s1 == s2 {
            continue;
        }
        if s1 > s2 {
            std::mem::swap(&mut s1, &mut s2);
            std::mem::swap(&mut t1, &mut t2);
        }
        let p1 = lerp(&path[s1], &path[s1 + 1], t1);
        let p2 = lerp(&path[s2], &path[s2 + 1], t2);
        if dist(&p1, &p2) + 1e-9 >= path_length(&path[s1..=s2 + 1]) - dist(&path[s1], &p1) - dist(&p2, &path[s2 + 1]) {
            continue;
        }
        if free(&p1, &p2) {
            let mut next = Vec::with_capacity(path.len());
            next.extend_from_slice(&path[..=s1]);
            next.push(p1);
            next.push(p2);
            next.extend_from_slice(&path[s2 + 1..]);
            next.dedup();
            path = next;
            accepted += 1;
        }
    }
    (path, accepted)
}

#[cfg(test)]
mod tests {
    use bricklay_schema::kinematics::tcp_pose;
    use bricklay_schema::robot::RobotDescription;
    use nalgebra::{Isometry3, UnitQuaternion};

    use super::*;
    use crate::links;
    use crate::scene::SceneLayout;
    use crate::shapes::{Material, Obb};
    use crate::wall::WallParams;

    /// A world whose straight edge from `A` to `B` is blocked by a box in the way
    /// of the tool.
    fn blocked() -> (CollisionWorld, Joints, Joints) {
        let layout = SceneLayout::default();
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let wall = WallParams::from_array([0.0, 1.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.08]);
        let mut world = CollisionWorld::for_trial(&layout, &robot, &links::gripper(), &wall.bricks(), 0);
        world.set_carrying(true);
        let a = [-0.7, 0.3, 0.0, 0.0, 1.2, 0.0];
        let b = [0.7, 0.3, 0.0, 0.0, 1.2, 0.0];
        let mid = tcp_pose(&robot, &lerp(&a, &b, 0.5));
        let obstacle = Obb::new(
            Isometry3::from_parts(mid.translation, UnitQuaternion::identity()),
            [0.5, 0.5, 0.5],
            Material::Feeder,
        );
        world.add_obstacle(&obstacle, 0.0);
        (world, a, b)
    }

    #[test]
    fn finds_a_path_around_an_obstacle() {
        let (world, a, b) = blocked();
        assert!(world.edge_free(&a, &b, CheckPhase::Transit).is_err());
        let plan = plan(&world, CheckPhase::Transit, &a, &b, &PlannerConfig::default(), &mut rng::stream(1, 2, 3))
            .expect("a path around the box");
        assert_eq!(plan.path.first(), Some(&a));
        assert_eq!(plan.path.last(), Some(&b));
        assert!(plan.stats.iterations > 0 && plan.stats.nodes > 2);
        assert!(plan.stats.length <= plan.stats.raw_length + 1e-9);
        assert!((plan.stats.length - path_length(&plan.path)).abs() < 1e-12);
        let limits = world.robot().joint_limits;
        for w in plan.path.windows(2) {
            assert_eq!(world.edge_free(&w[0], &w[1], CheckPhase::Transit), Ok(()));
        }
        for q in &plan.path {
            assert!(q.iter().zip(&limits).all(|(v, r)| r.contains(*v)), "{q:?}");
        }
    }

    #[test]
    fn same_stream_same_plan() {
        let (world, a, b) = blocked();
        let config = PlannerConfig::default();
        let p1 = plan(&world, CheckPhase::Transit, &a, &b, &config, &mut rng::stream(4, 0, 0)).unwrap();
        let p2 = plan(&world, CheckPhase::Transit, &a, &b, &config, &mut rng::stream(4, 0, 0)).unwrap();
        assert_eq!(p1.path, p2.path);
        assert_eq!(p1.stats, p2.stats);
    }

    #[test]
    fn typed_failures() {
        let (world, a, b) = blocked();
        let inside = [0.0, 0.3, 0.0, 0.0, 1.2, 0.0];
        let config = PlannerConfig::default();
        let mut r = rng::stream(0, 0, 0);
        assert!(matches!(
            plan(&world, CheckPhase::Transit, &inside, &b, &config, &mut r),
            Err(PlanError::StartInCollision { .. })
        ));
        assert!(matches!(
            plan(&world, CheckPhase::Transit, &a, &inside, &config, &mut r),
            Err(PlanError::GoalInCollision { .. })
        ));
        let tiny = PlannerConfig { max_iterations: 3, ..config };
        assert!(matches!(
            plan(&world, CheckPhase::Transit, &a, &b, &tiny, &mut r),
            Err(PlanError::BudgetExhausted { iterations: 3, .. })
        ));
        let ik = IkSolver::new(world.robot());
        let far = Isometry3::translation(5.0, 0.0, 1.0);
        assert!(matches!(
            plan_to_pose(&world, &ik, CheckPhase::Transit, &a, &far, &config, &mut r),
            Err(PlanError::GoalUnreachable { .. })
        ));
    }
}
