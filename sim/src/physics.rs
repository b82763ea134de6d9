//! Settling a released brick under gravity (rapier3d).
//!
//! After the gripper opens, [`settle`] drops the 230 × 113 × 59 mm, 2.9 kg brick
//! from its release pose onto the floor and the bricks already on the wall, and
//! reports where it came to rest: the final pose, how far its centre moved, how
//! much its yaw changed, how far it tilts, what it touches, and whether it is
//! [`SettleOutcome::stable`].
//!
//! # Model
//!
//! * The floor is the plane z = 0 (a fixed box below it).
//! * The bricks already placed are **fixed** colliders by default
//!   ([`PlacedMode::Fixed`]): a wall course is laid on a rigid, mortared
//!   support, a trial asks only where the *new* brick ends up, and fixed supports
//!   keep every settle independent of the state of the rest of the wall (no slow
//!   creep of a 15-brick stack, no wall that topples because the solver jitters).
//!   [`PlacedMode::Dynamic`] makes them free bodies too (same mass and friction),
//!   for checking that a release does not knock the wall; the outcome then
//!   reports the largest displacement of a placed box.
//! * The released brick starts at rest at the release pose: it may be a few mm
//!   above its support, tilted, misplaced or even slightly inside another box (the
//!   depth is reported as [`SettleOutcome::initial_penetration`]; the solver pushes
//!   it out).
//! * The simulation steps at a fixed `dt` (default 1/240 s) until every dynamic
//!   body has been at rest for `rest_window` seconds, or `max_time` runs out.
//!   "At rest" is this module's own test, not rapier's sleeping (which is turned
//!   off for these bodies): over each step, no corner of the box moves faster than
//!   `rest_speed` (default 5 mm/s). Rapier's sleep threshold (5 cm/s for 0.5 s)
//!   would freeze a brick that starts from rest and tips slowly over an edge.
//!
//! * Every contact has the same friction (0.6, clay brick on brick or concrete)
//!   and restitution (0), and the same contact stiffness (60 Hz): a resting
//!   brick sinks about 0.1 mm into its support.
//!
//! The simulation runs in a local frame whose origin is the release point's
//! (x, y) on the floor, so rapier's `f32` arithmetic keeps sub-micrometre
//! resolution wherever the wall stands; poses go in and out through one private
//! conversion module (nalgebra `f64` ↔ rapier's glam `f32`).
//!
//! A typical settle (a brick released 2 mm above its place on a partial wall)
//! takes 54 steps, about 0.3 ms; one that tips off an edge about 1.5 ms
//! (`cargo run --release -p bricklay-sim --example bench_settle`).
//!
//! # Stability
//!
//! `stable` means **the brick rests where it was released**: it came to rest
//! within the time limit, it touches something (the floor or a placed box, within
//! `touch_tolerance`), and, with the default [`StabilityThresholds`],
//!
//! * its centre moved less than 5 mm (a release a few mm above the support
//!   drops by that much and stays stable; a brick that slides off, tips over an
//!   edge or falls 10 cm is not),
//! * its yaw changed by less than 1°, and
//! * it tilts less than 2° from level (a brick lying on a course or the floor is
//!   level; one leaning against an edge is not),
//!
//! and, in [`PlacedMode::Dynamic`], no placed box moved more than the same 5 mm.
//! A brick dropped from high up that lands flat is `at_rest` and `resting` but not
//! `stable`: it did not stay where the policy put it.
//!
//! # Determinism
//!
//! rapier3d is built with `enhanced-determinism` and without its `parallel`
//! feature, and the world is rebuilt from the inputs for every call in a fixed
//! order, so the same inputs give a bit-identical outcome on any thread, in any
//! order of calls, and with any number of threads running other settles.

use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::dynamics::SpringCoefficients;
use rapier3d::dynamics::{
    CCDSolver, ImpulseJointSet, IntegrationParameters, IslandManager, MultibodyJointSet, RigidBodyBuilder,
    RigidBodyHandle, RigidBodySet, SoftBodySet,
};
use rapier3d::geometry::{BroadPhaseBvh, ColliderBuilder, ColliderSet, NarrowPhase};
use rapier3d::pipeline::PhysicsPipeline;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::scene::brick_box;
use crate::shapes::{Material, Obb};
use crate::wall::{BrickPose, BRICK_HEIGHT, BRICK_LENGTH, BRICK_MASS, BRICK_WIDTH};

/// Brick density (kg/m³): 2.9 kg over 230 × 113 × 59 mm, about 1,890 kg/m³. Used
/// for placed boxes in [`PlacedMode::Dynamic`].
pub const BRICK_DENSITY: f64 = BRICK_MASS / (BRICK_LENGTH * BRICK_WIDTH * BRICK_HEIGHT);

/// Something already on the wall: a brick pose or any box.
pub trait PlacedBox {
    /// The box it occupies.
    fn placed_box(&self) -> Obb;
}

impl PlacedBox for BrickPose {
    fn placed_box(&self) -> Obb {
        brick_box(self, Material::PlacedBrick)
    }
}

impl PlacedBox for Obb {
    fn placed_box(&self) -> Obb {
        *self
    }
}

/// How the placed boxes take part in the simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlacedMode {
    /// Fixed colliders (the default): they support the brick and never move.
    #[default]
    Fixed,
    /// Dynamic bodies of brick density: the release may push them.
    Dynamic,
}

/// When a settled brick counts as stable (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StabilityThresholds {
    /// Largest displacement of the brick's centre (m).
    pub max_displacement_m: f64,
    /// Largest |yaw change| (deg).
    pub max_yaw_change_deg: f64,
    /// Largest tilt of the brick's z axis from vertical (deg).
    pub max_tilt_deg: f64,
}

impl Default for StabilityThresholds {
    fn default() -> Self {
        Self { max_displacement_m: 0.005, max_yaw_change_deg: 1.0, max_tilt_deg: 2.0 }
    }
}

/// Parameters of one settle. Every field has a default; a config file may give
/// any subset of them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleConfig {
    /// Fixed time step (s).
    pub dt: f64,
    /// Simulated time after which the settle stops even if the brick still moves (s).
    pub max_time: f64,
    /// Gravity, downwards (m/s²).
    pub gravity: f64,
    /// Coulomb friction coefficient of every contact (brick–brick and
    /// brick–floor). Clay brick on clay brick or concrete is about 0.6.
    pub friction: f64,
    /// Restitution of every contact (0: bricks do not bounce).
    pub restitution: f64,
    /// Solver iterations (substeps) per step (rapier's default is 4).
    pub solver_iterations: usize,
    /// Natural frequency of the soft contact constraints, every contact alike
    /// (Hz). Stiffer contacts sink less under load: a brick's weight presses a
    /// contact about g / (2π f)², 0.07 mm at 60 Hz (rapier's default for contacts
    /// with fixed bodies; its 30 Hz default between dynamic bodies lets a
    /// dynamic 3-course wall sink by millimetres). At most 1 / (2 dt).
    pub contact_frequency_hz: f64,
    /// A body is at rest over a step when no corner of it moves faster than this (m/s).
    pub rest_speed: f64,
    /// How long every dynamic body must stay at rest before the settle ends (s).
    pub rest_window: f64,
    /// A box counts as touched when the brick is within this distance of it (m).
    pub touch_tolerance: f64,
    /// Whether the placed boxes are fixed or dynamic.
    pub placed: PlacedMode,
    /// When the result counts as stable.
    pub stability: StabilityThresholds,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self {
            dt: 1.0 / 240.0,
            max_time: 2.0,
            gravity: 9.81,
            friction: 0.6,
            restitution: 0.0,
            solver_iterations: 4,
            contact_frequency_hz: 60.0,
            rest_speed: 0.005,
            rest_window: 0.2,
            touch_tolerance: 0.001,
            placed: PlacedMode::Fixed,
            stability: StabilityThresholds::default(),
        }
    }
}

/// Steps a settle may take at most (`max_time / dt`), a guard against configs
/// that would run for hours.
pub const MAX_STEPS: usize = 1_000_000;

impl SettleConfig {
    /// Checks every field; the first bad one is named.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(PhysicsError::InvalidConfig { field, value, reason })
        };
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                bad(field, value, "must be finite and > 0")
            }
        };
        let non_negative = |field: &'static str, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                bad(field, value, "must be finite and >= 0")
            }
        };
        positive("dt", self.dt)?;
        positive("max_time", self.max_time)?;
        if self.max_time / self.dt > MAX_STEPS as f64 {
            return bad("dt", self.dt, "must be at least max_time / 1,000,000 (a settle runs at most 1,000,000 steps)");
        }
        positive("gravity", self.gravity)?;
        non_negative("friction", self.friction)?;
        non_negative("restitution", self.restitution)?;
        if self.restitution > 1.0 {
            return bad("restitution", self.restitution, "must be <= 1");
        }
        if self.solver_iterations == 0 || self.solver_iterations > 1000 {
            return bad("solver_iterations", self.solver_iterations as f64, "must be in 1..=1000");
        }
        positive("contact_frequency_hz", self.contact_frequency_hz)?;
        if self.contact_frequency_hz > 0.5 / self.dt {
            return bad("contact_frequency_hz", self.contact_frequency_hz, "must be <= 1 / (2 dt)");
        }
        positive("rest_speed", self.rest_speed)?;
        positive("rest_window", self.rest_window)?;
        if self.rest_window > self.max_time {
            return bad("rest_window", self.rest_window, "must be <= max_time (the brick could never come to rest)");
        }
        non_negative("touch_tolerance", self.touch_tolerance)?;
        non_negative("stability.max_displacement_m", self.stability.max_displacement_m)?;
        non_negative("stability.max_yaw_change_deg", self.stability.max_yaw_change_deg)?;
        non_negative("stability.max_tilt_deg", self.stability.max_tilt_deg)?;
        Ok(())
    }
}

/// What the settled brick touches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Touch {
    /// The floor.
    Floor,
    /// A placed box, by its index in the `placed` slice.
    Placed(usize),
}

/// Where the released brick came to rest.
#[derive(Debug, Clone, PartialEq)]
pub struct SettleOutcome {
    /// The brick's final pose (brick frame as in [`BrickPose::isometry`]).
    pub final_pose: Isometry3<f64>,
    /// Distance its centre moved (m).
    pub displacement: f64,
    /// How far its centre went down (m; negative when pushed up).
    pub drop: f64,
    /// Change of yaw, the horizontal direction of the brick's x (113 mm) axis,
    /// wrapped to (−180°, 180°] (deg).
    pub yaw_change_deg: f64,
    /// Final angle between the brick's z axis and the vertical (deg): 0 when it
    /// lies flat, 90 on its side.
    pub tilt_deg: f64,
    /// Deepest overlap of the brick with the floor or a placed box at release (m; 0 if none).
    pub initial_penetration: f64,
    /// Largest displacement of a placed box's centre (m; always 0 in [`PlacedMode::Fixed`]).
    pub placed_max_displacement: f64,
    /// The final pose of every placed box, in the order of the `placed` slice
    /// (the inputs in [`PlacedMode::Fixed`]; where they ended in
    /// [`PlacedMode::Dynamic`]).
    pub placed_poses: Vec<Isometry3<f64>>,
    /// Whether every dynamic body came to rest before `max_time`.
    pub at_rest: bool,
    /// What the brick touches at the end, sorted (floor first, then placed boxes by index).
    pub touching: Vec<Touch>,
    /// Steps simulated.
    pub steps: usize,
    /// Simulated time (s).
    pub sim_time: f64,
    /// The brick rests where it was released (see the module documentation).
    pub stable: bool,
}

impl SettleOutcome {
    /// At rest and touching something (it is not still falling or sliding).
    pub fn resting(&self) -> bool {
        self.at_rest && !self.touching.is_empty()
    }
}

/// Bad input to [`settle`], or a simulation that blew up.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PhysicsError {
    /// The release pose has a non-finite entry or a rotation that is not a unit quaternion.
    #[error("release pose is invalid: {reason}")]
    InvalidRelease {
        /// What is wrong.
        reason: &'static str,
    },
    /// A placed box has a non-finite pose or a non-unit rotation.
    #[error("placed box {index} has an invalid pose: {reason}")]
    InvalidPlacedPose {
        /// The box.
        index: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A placed box has a half extent that is not finite and positive.
    #[error("placed box {index} has invalid half extents {half:?} (m): each must be finite and > 0")]
    InvalidPlacedSize {
        /// The box.
        index: usize,
        /// Its half extents (m).
        half: [f64; 3],
    },
    /// A config field is out of range.
    #[error("settle config `{field}` = {value} {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
    /// The simulation produced a non-finite pose.
    #[error("the simulation diverged after {steps} steps")]
    Diverged {
        /// Simulation steps run.
        steps: usize,
    },
}

/// Settles a brick released at `release` (the brick frame: centre, x along the
/// 113 mm side, y along the 230 mm side) on the floor and the `placed` boxes.
/// See the module documentation for the model and the meaning of the outcome.
pub fn settle<P: PlacedBox>(
    placed: &[P],
    release: &Isometry3<f64>,
    config: &SettleConfig,
) -> Result<SettleOutcome, PhysicsError> {
    config.validate()?;
    check_pose(release).map_err(|reason| PhysicsError::InvalidRelease { reason })?;
    let boxes: Vec<Obb> = placed.iter().map(PlacedBox::placed_box).collect();
    for (index, b) in boxes.iter().enumerate() {
        check_pose(&b.pose).map_err(|reason| PhysicsError::InvalidPlacedPose { index, reason })?;
        if !b.half.iter().all(|h| h.is_finite() && *h > 0.0) {
            return Err(PhysicsError::InvalidPlacedSize { index, half: [b.half.x, b.half.y, b.half.z] });
        }
    }

    let brick = Obb::new(*release, [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT], Material::Brick);
    let initial_penetration =
        boxes.iter().map(|b| convert::penetration(&brick, b)).fold(floor_penetration(&brick).max(0.0), f64::max);

    let mut world = World::new(release, &boxes, config);
    let (steps, at_rest) = run_until_rest(&mut world, config)?;
    let poses = world.poses();
    let final_pose = poses[0];
    let placed_max_displacement = boxes
        .iter()
        .zip(&poses[1..])
        .map(|(b, p)| (p.translation.vector - b.pose.translation.vector).norm())
        .fold(0.0, f64::max);
    let final_box = Obb { pose: final_pose, ..brick };
    let mut touching = Vec::new();
    if -floor_penetration(&final_box) <= config.touch_tolerance {
        touching.push(Touch::Floor);
    }
    for (index, (b, pose)) in boxes.iter().zip(&poses[1..]).enumerate() {
        if convert::within(&final_box, &Obb { pose: *pose, ..*b }, config.touch_tolerance) {
            touching.push(Touch::Placed(index));
        }
    }

    let displacement = (final_pose.translation.vector - release.translation.vector).norm();
    let drop = release.translation.z - final_pose.translation.z;
    let yaw_change_deg = wrap_deg((yaw(&final_pose) - yaw(release)).to_degrees());
    let tilt_deg = tilt(&final_pose).to_degrees();
    let t = &config.stability;
    let stable = at_rest
        && !touching.is_empty()
        && displacement < t.max_displacement_m
        && yaw_change_deg.abs() < t.max_yaw_change_deg
        && tilt_deg < t.max_tilt_deg
        && placed_max_displacement < t.max_displacement_m;
    Ok(SettleOutcome {
        final_pose,
        displacement,
        drop,
        yaw_change_deg,
        tilt_deg,
        initial_penetration,
        placed_max_displacement,
        placed_poses: poses[1..].to_vec(),
        at_rest,
        touching,
        steps,
        sim_time: steps as f64 * config.dt,
        stable,
    })
}

/// Step `world` until every body has moved at most `rest_speed · dt` per step
/// for `rest_window`, or for `max_time`; the steps taken and whether it came to
/// rest.
fn run_until_rest(world: &mut World, config: &SettleConfig) -> Result<(usize, bool), PhysicsError> {
    let window = ((config.rest_window / config.dt).ceil() as usize).max(1);
    let max_steps = ((config.max_time / config.dt).ceil() as usize).max(1);
    let mut previous = world.poses();
    let mut quiet = 0;
    let mut steps = 0;
    while steps < max_steps {
        world.step();
        steps += 1;
        let now = world.poses();
        if now.iter().any(|p| !p.translation.vector.iter().all(|v| v.is_finite())) {
            return Err(PhysicsError::Diverged { steps });
        }
        let max_step = config.rest_speed * config.dt;
        let still =
            world.half.iter().zip(now.iter().zip(&previous)).all(|(half, (a, b))| corner_shift(a, b, half) <= max_step);
        quiet = if still { quiet + 1 } else { 0 };
        previous = now;
        if quiet >= window {
            return Ok((steps, true));
        }
    }
    Ok((steps, false))
}

fn check_pose(pose: &Isometry3<f64>) -> Result<(), &'static str> {
    if !pose.translation.vector.iter().all(|v| v.is_finite()) {
        return Err("non-finite translation");
    }
    let q = pose.rotation.quaternion();
    if !q.coords.iter().all(|v| v.is_finite()) {
        return Err("non-finite rotation");
    }
    if (q.norm() - 1.0).abs() > 1e-6 {
        return Err("rotation is not a unit quaternion");
    }
    Ok(())
}

/// Largest distance a corner of a box of half extents `half` moves from pose `b` to pose `a`.
fn corner_shift(a: &Isometry3<f64>, b: &Isometry3<f64>, half: &Vector3<f64>) -> f64 {
    let mut worst: f64 = 0.0;
    for i in 0..8 {
        let s = |bit: usize, h: f64| if i & (1 << bit) != 0 { h } else { -h };
        let c = Point3::new(s(0, half.x), s(1, half.y), s(2, half.z));
        worst = worst.max((a * c - b * c).norm());
    }
    worst
}

/// Depth of the box's lowest corner below the floor (m; negative when it is above).
fn floor_penetration(b: &Obb) -> f64 {
    b.corners().iter().map(|c| -c.z).fold(f64::NEG_INFINITY, f64::max)
}

/// Horizontal direction of the pose's x axis (rad).
fn yaw(pose: &Isometry3<f64>) -> f64 {
    let x = pose.rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// Angle between the pose's z axis and the vertical (rad).
fn tilt(pose: &Isometry3<f64>) -> f64 {
    let z = pose.rotation * Vector3::z();
    z.z.clamp(-1.0, 1.0).acos()
}

fn wrap_deg(d: f64) -> f64 {
    let w = d.rem_euclid(360.0);
    if w > 180.0 {
        w - 360.0
    } else {
        w
    }
}

/// The rapier world of one settle: body 0 is the released brick, then the
/// placed boxes in order when they are dynamic.
struct World {
    origin: Vector3<f64>,
    gravity: rapier3d::math::Vector,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    /// Dynamic bodies (the brick first) and their half extents.
    dynamic: Vec<RigidBodyHandle>,
    half: Vec<Vector3<f64>>,
    /// The placed boxes' poses in [`PlacedMode::Fixed`] (empty when they are dynamic).
    fixed_poses: Vec<Isometry3<f64>>,
}

impl World {
    fn new(release: &Isometry3<f64>, boxes: &[Obb], config: &SettleConfig) -> Self {
        let origin = Vector3::new(release.translation.x, release.translation.y, 0.0);
        // Rapier's damping ratio (10, heavily overdamped) with our stiffness, for
        // contacts with fixed and with dynamic bodies alike.
        let softness = SpringCoefficients::new(config.contact_frequency_hz as f32, 10.0);
        let params = IntegrationParameters {
            dt: config.dt as f32,
            num_solver_iterations: config.solver_iterations,
            contact_softness: softness,
            static_contact_softness: softness,
            ..IntegrationParameters::default()
        };
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let friction = config.friction as f32;
        let restitution = config.restitution as f32;
        let dynamic_body = |pose| RigidBodyBuilder::dynamic().pose(pose).can_sleep(false);

        // The floor: a fixed slab whose top face is z = 0, wide enough for any wall.
        colliders.insert(
            ColliderBuilder::cuboid(50.0, 50.0, 0.5)
                .translation(rapier3d::math::Vector::new(0.0, 0.0, -0.5))
                .friction(friction)
                .restitution(restitution),
        );

        let brick = bodies.insert(dynamic_body(convert::pose(release, &origin)));
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(
                (BRICK_WIDTH / 2.0) as f32,
                (BRICK_LENGTH / 2.0) as f32,
                (BRICK_HEIGHT / 2.0) as f32,
            )
            .mass(BRICK_MASS as f32)
            .friction(friction)
            .restitution(restitution),
            brick,
            &mut bodies,
        );
        let mut dynamic = vec![brick];
        let mut half = vec![Vector3::new(BRICK_WIDTH / 2.0, BRICK_LENGTH / 2.0, BRICK_HEIGHT / 2.0)];

        for b in boxes {
            let shape = ColliderBuilder::cuboid(b.half.x as f32, b.half.y as f32, b.half.z as f32)
                .friction(friction)
                .restitution(restitution);
            let pose = convert::pose(&b.pose, &origin);
            match config.placed {
                PlacedMode::Fixed => colliders.insert(shape.position(pose)),
                PlacedMode::Dynamic => {
                    let body = bodies.insert(dynamic_body(pose));
                    dynamic.push(body);
                    half.push(b.half);
                    colliders.insert_with_parent(shape.density(BRICK_DENSITY as f32), body, &mut bodies)
                }
            };
        }

        Self {
            origin,
            gravity: rapier3d::math::Vector::new(0.0, 0.0, -config.gravity as f32),
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            dynamic,
            half,
            fixed_poses: match config.placed {
                PlacedMode::Fixed => boxes.iter().map(|b| b.pose).collect(),
                PlacedMode::Dynamic => Vec::new(),
            },
        }
    }

    fn step(&mut self) {
        self.pipeline.step(
            self.gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// World poses of the brick and then of every placed box.
    fn poses(&self) -> Vec<Isometry3<f64>> {
        let mut out: Vec<Isometry3<f64>> =
            self.dynamic.iter().map(|h| convert::isometry(self.bodies[*h].position(), &self.origin)).collect();
        // Fixed placed boxes never move: their poses are the inputs.
        out.extend_from_slice(&self.fixed_poses);
        out
    }
}

/// The one place where nalgebra `f64` poses meet rapier's glam `f32` ones.
mod convert {
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
    use rapier3d::math::{Pose, Rotation, Vector};
    use rapier3d::parry::query;
    use rapier3d::parry::shape::Cuboid;

    use crate::shapes::Obb;

    /// A world pose in the local frame whose origin is `origin`.
    pub fn pose(iso: &Isometry3<f64>, origin: &Vector3<f64>) -> Pose {
        let t = iso.translation.vector - origin;
        let q = iso.rotation.quaternion();
        Pose::from_parts(
            Vector::new(t.x as f32, t.y as f32, t.z as f32),
            Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
        )
    }

    /// A local pose back in the world.
    pub fn isometry(pose: &Pose, origin: &Vector3<f64>) -> Isometry3<f64> {
        let t = pose.translation;
        let r = pose.rotation;
        Isometry3::from_parts(
            Translation3::new(f64::from(t.x) + origin.x, f64::from(t.y) + origin.y, f64::from(t.z) + origin.z),
            UnitQuaternion::from_quaternion(Quaternion::new(
                f64::from(r.w),
                f64::from(r.x),
                f64::from(r.y),
                f64::from(r.z),
            )),
        )
    }

    fn cuboid(b: &Obb) -> Cuboid {
        Cuboid::new(Vector::new(b.half.x as f32, b.half.y as f32, b.half.z as f32))
    }

    /// Penetration depth of two boxes (m; 0 when apart or touching), computed in
    /// `f32` relative to `a`'s centre; depths under 1 µm (rounding) count as 0.
    pub fn penetration(a: &Obb, b: &Obb) -> f64 {
        let origin = a.pose.translation.vector;
        let contact = query::contact(&pose(&a.pose, &origin), &cuboid(a), &pose(&b.pose, &origin), &cuboid(b), 0.0);
        match contact {
            Ok(Some(c)) if -c.dist > 1e-6 => f64::from(-c.dist),
            _ => 0.0,
        }
    }

    /// Whether two boxes are within `tolerance` (m) of each other.
    pub fn within(a: &Obb, b: &Obb, tolerance: f64) -> bool {
        let origin = a.pose.translation.vector;
        let contact =
            query::contact(&pose(&a.pose, &origin), &cuboid(a), &pose(&b.pose, &origin), &cuboid(b), tolerance as f32);
        matches!(contact, Ok(Some(_)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lhs::sample_class;
    use crate::wall::{DesignClass, WallParams};
    use nalgebra::{Quaternion, Translation3, UnitQuaternion};

    fn lifted(b: &BrickPose, dz: f64) -> Isometry3<f64> {
        Translation3::new(0.0, 0.0, dz) * b.isometry()
    }

    fn floor_brick(x: f64, y: f64, yaw: f64) -> BrickPose {
        BrickPose { index: 0, course: 0, column: 0, centre: [x, y, BRICK_HEIGHT / 2.0], yaw }
    }

    fn design() -> WallParams {
        sample_class(11, DesignClass::WaveRotated, 1)[0]
    }

    fn run(placed: &[BrickPose], release: &Isometry3<f64>) -> SettleOutcome {
        settle(placed, release, &SettleConfig::default()).unwrap()
    }

    #[test]
    fn released_2mm_above_the_floor_drops_2mm_and_is_stable() {
        let release = lifted(&floor_brick(0.3, 1.0, 0.4), 0.002);
        let out = run(&[], &release);
        eprintln!("{out:?}");
        assert!(out.at_rest && out.resting() && out.stable, "{out:?}");
        assert_eq!(out.touching, vec![Touch::Floor]);
        assert!((out.displacement - 0.002).abs() < 5e-4, "displacement {}", out.displacement);
        assert!((out.drop - 0.002).abs() < 5e-4, "drop {}", out.drop);
        assert!(out.yaw_change_deg.abs() < 0.05, "yaw {}", out.yaw_change_deg);
        assert!(out.tilt_deg < 0.1, "tilt {}", out.tilt_deg);
        assert_eq!(out.initial_penetration, 0.0);
        assert_eq!(out.placed_max_displacement, 0.0);
        assert!(out.sim_time < 0.5, "took {} s", out.sim_time);
    }

    #[test]
    fn course_1_released_on_course_0_is_stable() {
        let wall = design();
        let bricks = wall.bricks();
        for column in 0..5 {
            let out = run(&bricks[column..=column], &bricks[5 + column].isometry());
            assert!(out.stable, "column {column}: {out:?}");
            assert_eq!(out.touching, vec![Touch::Placed(0)], "column {column}");
            assert!(out.displacement < 1e-3, "column {column}: {}", out.displacement);
            assert!(out.yaw_change_deg.abs() < 0.1 && out.tilt_deg < 0.1, "column {column}: {out:?}");
        }
    }

    #[test]
    fn half_overhanging_brick_tips_off_and_is_not_stable() {
        let support = floor_brick(0.2, 1.0, 0.3);
        // Course 1, shifted 70 mm along the 113 mm side: its centre is 13.5 mm
        // beyond the support's edge.
        let above = BrickPose { centre: [0.2, 1.0, 1.5 * BRICK_HEIGHT], ..support };
        let shift = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3) * Vector3::new(0.07, 0.0, 0.0);
        let release = Translation3::from(shift) * above.isometry();
        let out = run(&[support], &release);
        eprintln!("{out:?}");
        assert!(!out.stable, "{out:?}");
        assert!(out.displacement > 0.02, "{out:?}");
        assert!(out.final_pose.translation.z < above.centre[2] - 0.02, "it went down: {out:?}");
        assert!(out.tilt_deg > 10.0 || out.touching.contains(&Touch::Floor), "{out:?}");
    }

    #[test]
    fn brick_released_10cm_up_falls_lands_flat_and_is_not_stable() {
        let release = lifted(&floor_brick(-0.1, 0.95, -1.2), 0.1);
        let out = run(&[], &release);
        eprintln!("{out:?}");
        assert!(out.at_rest && out.resting(), "{out:?}");
        assert_eq!(out.touching, vec![Touch::Floor]);
        assert!((out.displacement - 0.1).abs() < 2e-3, "displacement {}", out.displacement);
        assert!(out.tilt_deg < 0.5 && out.yaw_change_deg.abs() < 0.5, "{out:?}");
        assert!(!out.stable, "it did not stay where it was released");
    }

    #[test]
    fn tilted_release_ends_flat_on_the_floor() {
        let b = floor_brick(0.1, 1.05, 0.2);
        // 15° about the brick's long (y) axis, lowest edge 2 mm above the floor.
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 15f64.to_radians());
        let mut release = b.isometry() * Isometry3::from_parts(Translation3::identity(), tilt);
        let brick = Obb::new(release, [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT], Material::Brick);
        let lowest = brick.corners().iter().map(|c| c.z).fold(f64::INFINITY, f64::min);
        release.translation.z += 0.002 - lowest;
        let out = run(&[], &release);
        eprintln!("{out:?}");
        assert!(out.resting(), "{out:?}");
        assert_eq!(out.touching, vec![Touch::Floor]);
        assert!(out.tilt_deg < 0.5, "tilt {}", out.tilt_deg);
        assert!((out.final_pose.translation.z - BRICK_HEIGHT / 2.0).abs() < 1e-3, "{out:?}");
    }

    #[test]
    fn settling_is_bit_identical_across_runs_and_threads() {
        let support = floor_brick(0.2, 1.0, 0.3);
        let above = BrickPose { centre: [0.21, 1.02, 1.5 * BRICK_HEIGHT + 0.01], yaw: 0.5, ..support };
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.2);
        let release = above.isometry() * Isometry3::from_parts(Translation3::new(0.06, 0.0, 0.0), tilt);
        let key = |o: &SettleOutcome| {
            let p = o.final_pose;
            let mut bits: Vec<u64> =
                p.translation.vector.iter().chain(p.rotation.coords.iter()).map(|v| v.to_bits()).collect();
            bits.extend([o.displacement, o.yaw_change_deg, o.tilt_deg].map(f64::to_bits));
            bits.push(o.steps as u64);
            bits
        };
        let first = key(&run(&[support], &release));
        assert_eq!(first, key(&run(&[support], &release)));
        let from_threads: Vec<Vec<u64>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4).map(|_| s.spawn(|| key(&run(&[support], &release)))).collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(from_threads.iter().all(|k| *k == first));
    }

    #[test]
    fn a_full_wall_settles_in_few_steps() {
        let bricks = design().bricks();
        // The last trial: brick 14 released 2 mm above its place on 14 bricks.
        let out = run(&bricks[..14], &lifted(&bricks[14], 0.002));
        assert!(out.stable, "{out:?}");
        assert_eq!(out.touching, vec![Touch::Placed(9)]);
        // A sixteenth brick on top of all 15.
        let top = BrickPose { centre: [bricks[12].centre[0], bricks[12].centre[1], 3.5 * BRICK_HEIGHT], ..bricks[12] };
        let out = run(&bricks, &lifted(&top, 0.002));
        assert!(out.stable, "{out:?}");
        assert_eq!(out.touching, vec![Touch::Placed(12)]);
        // Speed is measured by the bench_settle example; here only the step count,
        // which is deterministic.
        assert!(out.steps < 100, "{} steps", out.steps);
    }

    #[test]
    fn dynamic_placed_bricks_stay_put_under_a_gentle_release() {
        let bricks = design().bricks();
        let config = SettleConfig { placed: PlacedMode::Dynamic, ..SettleConfig::default() };
        let out = settle(&bricks[..14], &lifted(&bricks[14], 0.002), &config).unwrap();
        eprintln!("{out:?}");
        assert!(out.stable, "{out:?}");
        assert!(out.placed_max_displacement < 1e-3, "{out:?}");
        assert_eq!(out.touching, vec![Touch::Placed(9)]);
    }

    #[test]
    fn overlap_at_release_is_reported_and_pushed_out() {
        let support = floor_brick(0.0, 1.0, 0.0);
        let above = BrickPose { centre: [0.0, 1.0, 1.5 * BRICK_HEIGHT - 0.003], ..support };
        let out = run(&[support], &above.isometry());
        assert!((out.initial_penetration - 0.003).abs() < 1e-4, "{out:?}");
        assert!(out.resting(), "{out:?}");
        assert!((out.final_pose.translation.z - 1.5 * BRICK_HEIGHT).abs() < 1e-3, "{out:?}");
    }

    #[test]
    fn the_time_limit_stops_a_falling_brick() {
        // A 0.5 m fall takes 0.32 s; stop it at 0.25 s (60 steps).
        let config = SettleConfig { max_time: 0.25, ..SettleConfig::default() };
        let out = settle(&[] as &[Obb], &lifted(&floor_brick(0.0, 1.0, 0.0), 0.5), &config).unwrap();
        assert!(!out.at_rest && !out.resting() && !out.stable, "{out:?}");
        assert!(out.touching.is_empty());
        assert_eq!(out.steps, 60);
        assert!(out.drop > 0.25 && out.drop < 0.35, "fell {} m", out.drop);
    }

    #[test]
    fn bad_input_gives_typed_errors() {
        let good = floor_brick(0.0, 1.0, 0.0);
        let cfg = SettleConfig::default();
        let mut nan = good.isometry();
        nan.translation.x = f64::NAN;
        assert!(matches!(settle(&[good], &nan, &cfg), Err(PhysicsError::InvalidRelease { .. })));
        let skew = Isometry3::from_parts(
            Translation3::new(0.0, 1.0, 0.1),
            UnitQuaternion::new_unchecked(Quaternion::new(2.0, 0.0, 0.0, 0.0)),
        );
        assert!(matches!(settle(&[good], &skew, &cfg), Err(PhysicsError::InvalidRelease { .. })));
        let release = lifted(&good, 0.1);
        let bad_brick = BrickPose { centre: [0.0, f64::INFINITY, 0.0], ..good };
        assert_eq!(
            settle(&[good, bad_brick], &release, &cfg),
            Err(PhysicsError::InvalidPlacedPose { index: 1, reason: "non-finite translation" })
        );
        let flat = Obb::new(Isometry3::identity(), [0.1, 0.0, 0.1], Material::Feeder);
        assert!(matches!(settle(&[flat], &release, &cfg), Err(PhysicsError::InvalidPlacedSize { index: 0, .. })));
        for (field, config) in [
            ("dt", SettleConfig { dt: 0.0, ..cfg }),
            ("max_time", SettleConfig { max_time: f64::NAN, ..cfg }),
            ("dt", SettleConfig { max_time: 1e4, ..cfg }),
            ("friction", SettleConfig { friction: -0.1, ..cfg }),
            ("restitution", SettleConfig { restitution: 1.5, ..cfg }),
            ("solver_iterations", SettleConfig { solver_iterations: 0, ..cfg }),
            ("rest_window", SettleConfig { rest_window: 0.0, ..cfg }),
            ("rest_window", SettleConfig { rest_window: 3.0, ..cfg }),
            ("contact_frequency_hz", SettleConfig { contact_frequency_hz: 500.0, ..cfg }),
        ] {
            match settle(&[good], &release, &config) {
                Err(PhysicsError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
        let message = settle(&[good], &release, &SettleConfig { dt: -1.0, ..cfg }).unwrap_err().to_string();
        assert!(message.contains("dt") && message.contains("-1"), "{message}");
    }

    #[test]
    fn config_reads_partial_files_and_rejects_unknown_fields() {
        let c: SettleConfig = serde_json::from_str(r#"{"friction": 0.5, "stability": {"max_tilt_deg": 3.0}}"#).unwrap();
        assert_eq!(c.friction, 0.5);
        assert_eq!(c.stability.max_tilt_deg, 3.0);
        assert_eq!(c.stability.max_displacement_m, 0.005);
        assert_eq!(c.dt, SettleConfig::default().dt);
        assert!(serde_json::from_str::<SettleConfig>(r#"{"frictoin": 0.5}"#).is_err());
        assert!(serde_json::from_str::<SettleConfig>(r#"{"stability": {"tilt": 3.0}}"#).is_err());
        let c: SettleConfig = serde_json::from_str(r#"{"placed": "dynamic"}"#).unwrap();
        assert_eq!(c.placed, PlacedMode::Dynamic);
        let round: SettleConfig =
            serde_json::from_str(&serde_json::to_string(&SettleConfig::default()).unwrap()).unwrap();
        assert_eq!(round, SettleConfig::default());
    }
}
