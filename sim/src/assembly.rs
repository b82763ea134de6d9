//! Whole-wall assembly: a wall built brick by brick from an empty scene, every
//! released brick settled by physics and kept where it came to rest.
//!
//! A trial of the dataset places brick k on a wall whose bricks 0..k−1 stand
//! exactly at their design poses. A [`WallAssembly`] is the world in which
//! those bricks are instead wherever earlier releases left them: the camera
//! sees them there ([`WallAssembly::snapshot`]), the collision checks test
//! against them there ([`WallAssembly::collision_world`]) and the next release
//! lands on them there ([`WallAssembly::release`]).
//!
//! # Settling
//!
//! Every release is settled by [`settle`] with the bricks already in the world
//! as **dynamic** bodies ([`PlacedMode::Dynamic`], whatever the given config
//! says): a release that lands on a brick, or next to one, may push it, and
//! the pushed brick's new pose is kept. A brick that was never released is not
//! in the world; a released one is wherever it settled, on the wall or off it.
//! A release that the physics refuses ([`PhysicsError`]) leaves the world as it
//! was.
//!
//! # Whether the wall stands
//!
//! With the settle config's [`StabilityThresholds`] (by default 5 mm, 1°, 2°):
//!
//! * a brick **came to rest** when its own settle ended with every body at rest
//!   (no corner faster than `rest_speed`, 5 mm/s, for `rest_window`, 0.2 s),
//!   touching something, and tilted less than `max_tilt_deg` (2°) from level.
//!   (A brick dropped a few centimetres onto its place comes to rest; it need
//!   not rest where it was released, unlike [`crate::physics::SettleOutcome::stable`].)
//! * a brick **was moved** when, since its own settle, later releases moved its
//!   centre by `max_displacement_m` (5 mm) or more, turned its yaw by
//!   `max_yaw_change_deg` (1°) or more, or tilted it by `max_tilt_deg` or more.
//!
//! [`WallAssembly::stands`]: every brick in the world came to rest and none
//! was moved.
//!
//! Determinism: the settles are [`settle`]'s (bit-identical for the same
//! inputs), run in release order; nothing else is computed.

use bricklay_schema::meta::GripperDescription;
use bricklay_schema::robot::RobotDescription;
use nalgebra::{Isometry3, Vector3};
use thiserror::Error;

use crate::collision::CollisionWorld;
use crate::physics::{settle, PhysicsError, PlacedMode, SettleConfig, SettleOutcome, StabilityThresholds};
use crate::scene::SceneLayout;
use crate::shapes::{Material, Obb};
use crate::snapshot::SceneSnapshot;
use crate::wall::{BrickPose, BRICK_HEIGHT, BRICK_LENGTH, BRICK_WIDTH};

/// A brick in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct AssembledBrick {
    /// Its design index (placement order 5·course + column).
    pub index: usize,
    /// Where its own release came to rest (the brick frame of [`BrickPose::isometry`]).
    pub settled: Isometry3<f64>,
    /// Where it is now: later releases may have pushed it.
    pub pose: Isometry3<f64>,
    /// Its own settle came to rest, touching something, level (module docs).
    pub came_to_rest: bool,
}

impl AssembledBrick {
    /// The brick as a box at its current pose.
    pub fn placed_box(&self) -> Obb {
        Obb::new(self.pose, [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT], Material::PlacedBrick)
    }

    /// How far later releases moved it since its own settle.
    pub fn moved(&self) -> PoseChange {
        PoseChange::between(&self.settled, &self.pose)
    }
}

/// The change from one brick pose to another.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseChange {
    /// Distance the centre moved (m).
    pub displacement: f64,
    /// |Change of yaw| of the brick's x axis, modulo a half turn (deg, 0–90).
    pub yaw_deg: f64,
    /// Change of tilt from level (deg).
    pub tilt_deg: f64,
}

impl PoseChange {
    /// The change from pose `from` to pose `to` (yaw taken modulo a half turn).
    pub fn between(from: &Isometry3<f64>, to: &Isometry3<f64>) -> Self {
        let yaw = |p: &Isometry3<f64>| {
            let x = p.rotation * Vector3::x();
            x.y.atan2(x.x)
        };
        let tilt = |p: &Isometry3<f64>| (p.rotation * Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees();
        let half = 180.0;
        let mut d = (yaw(to) - yaw(from)).to_degrees().rem_euclid(half);
        if d > half / 2.0 {
            d = half - d;
        }
        Self {
            displacement: (to.translation.vector - from.translation.vector).norm(),
            yaw_deg: d,
            tilt_deg: (tilt(to) - tilt(from)).abs(),
        }
    }

    /// Whether the change reaches any of the thresholds.
    pub fn exceeds(&self, t: &StabilityThresholds) -> bool {
        !(self.displacement < t.max_displacement_m
            && self.yaw_deg < t.max_yaw_change_deg
            && self.tilt_deg < t.max_tilt_deg)
    }
}

/// A release the assembly cannot take.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AssemblyError {
    #[error("brick {index} is not on the wall (it has {count} bricks)")]
    /// The brick index is past the wall's last brick.
    UnknownBrick {
        /// The brick asked for.
        index: usize,
        /// The wall's number of bricks.
        count: usize,
    },
    #[error("brick {index} is already in the world")]
    /// The brick was released before.
    AlreadyPlaced {
        /// The brick.
        index: usize,
    },
    #[error("settling brick {index}: {source}")]
    /// Settling the brick failed.
    Physics {
        /// The brick.
        index: usize,
        /// Why.
        source: PhysicsError,
    },
}

/// A wall being built (see the module documentation).
#[derive(Debug, Clone)]
pub struct WallAssembly {
    design: Vec<BrickPose>,
    settle: SettleConfig,
    bricks: Vec<AssembledBrick>,
}

impl WallAssembly {
    /// An empty scene for the wall `design`; releases settle with `settle`, the
    /// placed bricks always dynamic.
    pub fn new(design: &[BrickPose], settle: &SettleConfig) -> Self {
        Self {
            design: design.to_vec(),
            settle: SettleConfig { placed: PlacedMode::Dynamic, ..*settle },
            bricks: Vec::new(),
        }
    }

    /// The design poses, by index.
    pub fn design(&self) -> &[BrickPose] {
        &self.design
    }

    /// The settle config of the releases (placed bricks dynamic).
    pub fn settle_config(&self) -> &SettleConfig {
        &self.settle
    }

    /// The bricks in the world, in release order.
    pub fn bricks(&self) -> &[AssembledBrick] {
        &self.bricks
    }

    /// Brick `index` if it is in the world.
    pub fn brick(&self, index: usize) -> Option<&AssembledBrick> {
        self.bricks.iter().find(|b| b.index == index)
    }

    /// The bricks in the world as boxes, in release order.
    pub fn boxes(&self) -> Vec<Obb> {
        self.bricks.iter().map(AssembledBrick::placed_box).collect()
    }

    /// What the camera sees: the scene with the bricks where they are.
    pub fn snapshot(&self, layout: &SceneLayout) -> SceneSnapshot {
        SceneSnapshot::with_boxes(layout, &self.boxes())
    }

    /// The collision world of placing brick `target` now
    /// ([`CollisionWorld::for_placement`] with the bricks where they are).
    pub fn collision_world(
        &self,
        layout: &SceneLayout,
        robot: &RobotDescription,
        gripper: &GripperDescription,
        target: usize,
    ) -> Result<CollisionWorld, AssemblyError> {
        let goal =
            self.design.get(target).ok_or(AssemblyError::UnknownBrick { index: target, count: self.design.len() })?;
        let placed: Vec<(usize, Obb)> = self.bricks.iter().map(|b| (b.index, b.placed_box())).collect();
        Ok(CollisionWorld::for_placement(layout, robot, gripper, &placed, goal))
    }

    /// Releases brick `index` at `release` (the brick frame) and settles it with
    /// the bricks in the world dynamic; keeps every brick where it came to rest.
    pub fn release(&mut self, index: usize, release: &Isometry3<f64>) -> Result<SettleOutcome, AssemblyError> {
        if index >= self.design.len() {
            return Err(AssemblyError::UnknownBrick { index, count: self.design.len() });
        }
        if self.brick(index).is_some() {
            return Err(AssemblyError::AlreadyPlaced { index });
        }
        let outcome =
            settle(&self.boxes(), release, &self.settle).map_err(|source| AssemblyError::Physics { index, source })?;
        for (b, pose) in self.bricks.iter_mut().zip(&outcome.placed_poses) {
            b.pose = *pose;
        }
        let came_to_rest = outcome.resting() && outcome.tilt_deg < self.settle.stability.max_tilt_deg;
        self.bricks.push(AssembledBrick { index, settled: outcome.final_pose, pose: outcome.final_pose, came_to_rest });
        Ok(outcome)
    }

    /// Whether the brick was moved by later releases (module docs).
    pub fn was_moved(&self, brick: &AssembledBrick) -> bool {
        brick.moved().exceeds(&self.settle.stability)
    }

    /// Every brick in the world came to rest and none was moved by a later one.
    pub fn stands(&self) -> bool {
        self.bricks.iter().all(|b| b.came_to_rest && !self.was_moved(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collision::{CheckPhase, Part};
    use crate::lhs::sample_class;
    use crate::render::Renderer;
    use crate::snapshot::BrickState;
    use crate::trial::{home_configuration, TrialConfig};
    use crate::wall::{footprint_gap, polygon_gap, DesignClass, BRICKS};
    use nalgebra::{Translation3, UnitQuaternion};

    fn design() -> [BrickPose; BRICKS] {
        sample_class(11, DesignClass::WaveRotated, 1)[0].bricks()
    }

    fn lifted(b: &BrickPose, dz: f64) -> Isometry3<f64> {
        Translation3::new(0.0, 0.0, dz) * b.isometry()
    }

    #[test]
    fn a_wall_released_just_above_its_design_stands_where_it_was_designed() {
        let bricks = design();
        let mut wall = WallAssembly::new(&bricks, &SettleConfig::default());
        for b in &bricks {
            let out = wall.release(b.index, &lifted(b, 0.002)).unwrap();
            assert!(out.resting(), "brick {}: {out:?}", b.index);
        }
        assert_eq!(wall.bricks().len(), BRICKS);
        assert!(wall.stands());
        for a in wall.bricks() {
            let off = PoseChange::between(&bricks[a.index].isometry(), &a.pose);
            assert!(off.displacement < 1e-3 && off.yaw_deg < 0.1, "brick {}: {off:?}", a.index);
        }
        assert_eq!(wall.release(3, &lifted(&bricks[3], 0.1)), Err(AssemblyError::AlreadyPlaced { index: 3 }));
        assert!(matches!(wall.release(15, &bricks[0].isometry()), Err(AssemblyError::UnknownBrick { index: 15, .. })));
    }

    /// A release that overlaps an earlier brick pushes it: the world keeps it
    /// where it was pushed, and the wall does not stand.
    #[test]
    fn a_brick_pushed_by_a_later_release_is_seen() {
        let bricks = design();
        let mut wall = WallAssembly::new(&bricks, &SettleConfig::default());
        wall.release(0, &lifted(&bricks[0], 0.001)).unwrap();
        assert!(wall.stands());
        // Brick 1 released on the floor overlapping brick 0 by 16 mm across its 113 mm side.
        let beside = bricks[0].isometry() * Translation3::new(BRICK_WIDTH - 0.016, 0.0, 0.001);
        let out = wall.release(1, &beside).unwrap();
        let first = wall.brick(0).unwrap();
        eprintln!("{out:?}\n{:?}", first.moved());
        assert!(out.placed_max_displacement > 0.005, "{out:?}");
        assert!(first.moved().displacement > 0.005 && wall.was_moved(first), "{:?}", first.moved());
        assert_eq!(first.settled, wall.bricks()[0].settled, "its own settled pose is kept");
        assert!(!wall.stands());
    }

    #[test]
    fn a_level_box_footprint_is_its_rectangle() {
        let bricks = design();
        for (a, b) in [(0, 1), (1, 2), (0, 5), (3, 9), (0, 14)] {
            let (a, b) = (&bricks[a], &bricks[b]);
            let boxed = Obb::new(b.isometry(), [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT], Material::PlacedBrick);
            let footprint = boxed.footprint();
            assert_eq!(footprint.len(), 4, "{footprint:?}");
            let g = polygon_gap(&a.footprint(), &footprint);
            assert!((g - footprint_gap(a, b)).abs() < 1e-12, "{} {}: {g} vs {}", a.index, b.index, footprint_gap(a, b));
        }
        // Tilted by 0.5 rad about a horizontal diagonal: a wider footprint, six corners.
        let tilt = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)), 0.5);
        let tilted = Obb::new(bricks[0].isometry() * tilt, [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT], Material::Brick);
        let f = tilted.footprint();
        assert_eq!(f.len(), 6, "{f:?}");
        assert!(polygon_gap(&bricks[1].footprint(), &f) < footprint_gap(&bricks[1], &bricks[0]));
    }

    /// A brick displaced in the world is where the collision checks and the
    /// camera find it, not at its design pose.
    #[test]
    fn a_displaced_brick_is_in_the_collision_world_and_the_render() {
        let bricks = design();
        let layout = SceneLayout::default();
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let gripper = crate::links::gripper();
        let mut wall = WallAssembly::new(&bricks, &SettleConfig::default());
        // Brick 0 lands 30 cm to the side of its design pose (clear of it).
        let b = &bricks[0];
        let shifted = Translation3::new(0.30, 0.0, 0.001) * b.isometry();
        wall.release(0, &shifted).unwrap();
        let at = wall.brick(0).unwrap().pose;
        assert!((at.translation.x - b.centre[0] - 0.30).abs() < 1e-3, "{at:?}");

        let mut world = wall.collision_world(&layout, &robot, &gripper, 1).unwrap();
        let home = home_configuration(&layout, &robot, &TrialConfig::default()).unwrap();
        world.set_carrying(true);
        assert_eq!(world.in_collision(&home, CheckPhase::Transit), None);
        // Move the TCP (with the carried brick) onto the brick's actual place,
        // and onto its design place.
        let ik = crate::ik::IkSolver::new(&robot);
        let above = |iso: &Isometry3<f64>, dz: f64| {
            let t = iso.translation.vector;
            let tcp = Isometry3::from_parts(Translation3::new(t.x, t.y, t.z + dz), SceneLayout::place_pose(b).rotation);
            ik.nearest(&tcp, &home).expect("reachable")
        };
        let on_actual = above(&at, 0.03);
        let on_design = above(&b.isometry(), 0.03);
        let hit = world.in_collision(&on_actual, CheckPhase::Transit).expect("the displaced brick is hit");
        assert_eq!(hit.b, Part::PlacedBrick(0), "{hit}");
        assert!(
            world.in_collision(&on_design, CheckPhase::Transit).is_none_or(|c| c.b != Part::PlacedBrick(0)),
            "the design pose is empty"
        );

        // The camera sees it there: the render differs from one with the brick at its design pose.
        let camera = layout.camera(128, 72);
        let mut r = Renderer::new(128, 72);
        let mut render = |snap: &mut SceneSnapshot| {
            r.render(&camera, snap.at(&robot, &gripper, &home, BrickState::OnFeeder));
            r.rgb().to_vec()
        };
        let actual = render(&mut wall.snapshot(&layout));
        let designed = render(&mut SceneSnapshot::new(&layout, &bricks[..1]));
        let empty = render(&mut SceneSnapshot::new(&layout, &[]));
        assert_ne!(actual, designed);
        assert_ne!(actual, empty);
        let placed_box = wall.boxes()[0];
        let same = render(&mut SceneSnapshot::with_boxes(&layout, &[placed_box]));
        assert_eq!(actual, same);
    }
}
