//! Parametric walls: the 8-float design vector, the five design classes and the
//! geometry that turns a design into 15 brick poses.
//!
//! # Geometry
//!
//! With θ = `rotation`, u = (cos θ, sin θ, 0) and v = (−sin θ, cos θ, 0), column
//! `i` (0…4) lies at s_i = i·p along u, with pitch p = 0.113 m + `spacing`. The wall
//! curve is n(s) = A·sin(2π f s) and column `i`'s normal offset is
//! n_i = n(s_i) + `displacement`·(−1)^i. Brick (course c, column i) has
//!
//! ```text
//! centre = start + s_i·u + n_i·v + (0, 0, 0.0295 + 0.059·c)
//! yaw    = θ + atan(n'(s_i)) + rot_offset·(−1)^i,   n'(s) = 2π f A·cos(2π f s)
//! ```
//!
//! where the yaw is the direction of the brick's 113 mm side (bricks are laid as
//! headers, their 230 mm side along v). Courses are stacked without offset (stack
//! bond), and brick index k = 5·course + column is the order of placement.

use std::fmt;

use bricklay_schema::robot::Range;
pub use bricklay_schema::DesignClass;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use thiserror::Error;

/// Brick length (its long side, along the wall normal when laid), metres.
pub const BRICK_LENGTH: f64 = 0.230;
/// Brick width (its short side, along the wall), metres.
pub const BRICK_WIDTH: f64 = 0.113;
/// Brick height, metres.
pub const BRICK_HEIGHT: f64 = 0.059;
/// Brick mass, kilograms.
pub const BRICK_MASS: f64 = 2.9;
/// Courses per wall.
pub const COURSES: usize = 3;
/// Bricks per course.
pub const COLUMNS: usize = 5;
/// Bricks per wall.
pub const BRICKS: usize = COURSES * COLUMNS;
/// Number of floats in a wall design vector.
pub const PARAM_COUNT: usize = 8;
/// Clearance between neighbouring bricks below which a design is reported as
/// tight (metres).
pub const REQUIRED_CLEARANCE: f64 = 0.01;

/// One entry of the wall design vector, in storage order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Param {
    /// The wall's start point, x (m).
    StartX,
    /// The wall's start point, y (m).
    StartY,
    /// The wall's direction θ from +x towards +y (deg).
    Rotation,
    /// The curvature amplitude A (m).
    Amplitude,
    /// The wave factor f (cycles per metre).
    Frequency,
    /// The alternating brick offset along the wall's normal (m).
    Displacement,
    /// The alternating brick yaw offset (mrad).
    RotOffset,
    /// The clear gap between neighbouring bricks (m).
    Spacing,
}

impl Param {
    /// All entries, in storage order.
    pub const ALL: [Param; PARAM_COUNT] = [
        Param::StartX,
        Param::StartY,
        Param::Rotation,
        Param::Amplitude,
        Param::Frequency,
        Param::Displacement,
        Param::RotOffset,
        Param::Spacing,
    ];

    /// Position in the design vector.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The name used in files and messages (`start_x`, …, `spacing`).
    pub const fn name(self) -> &'static str {
        match self {
            Param::StartX => "start_x",
            Param::StartY => "start_y",
            Param::Rotation => "rotation",
            Param::Amplitude => "amplitude",
            Param::Frequency => "frequency",
            Param::Displacement => "displacement",
            Param::RotOffset => "rot_offset",
            Param::Spacing => "spacing",
        }
    }

    /// The unit the value is stored in (as in the dataset metadata).
    pub const fn unit(self) -> &'static str {
        match self {
            Param::Rotation => "deg",
            Param::Frequency => "1/m",
            Param::RotOffset => "mrad",
            _ => "m",
        }
    }

    /// The sampling range (from the paper), inclusive.
    pub const fn range(self) -> Range {
        match self {
            Param::StartX => Range::new(-0.25, 0.10),
            Param::StartY => Range::new(0.90, 1.10),
            Param::Rotation => Range::new(-100.0, 10.0),
            Param::Amplitude => Range::new(-0.15, 0.15),
            Param::Frequency => Range::new(0.2, 0.5),
            Param::Displacement => Range::new(-0.05, 0.05),
            Param::RotOffset => Range::new(-200.0, 200.0),
            Param::Spacing => Range::new(0.06, 0.11),
        }
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A design vector that breaks the rules.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WallParamError {
    /// A value (possibly NaN or infinite) outside its range.
    #[error("wall parameter `{param}` = {value} {unit} is outside its range [{min}, {max}] {unit}", unit = param.unit())]
    OutOfRange {
        /// The parameter.
        param: Param,
        /// Its value.
        value: f64,
        /// The smallest value allowed.
        min: f64,
        /// The largest value allowed.
        max: f64,
    },
    /// A parameter that the class does not sample is not stored as 0.
    #[error("wall parameter `{param}` = {value} {unit} must be 0 in class `{class}`, which does not use it", unit = param.unit())]
    InactiveNotZero {
        /// The parameter.
        param: Param,
        /// Its value.
        value: f64,
        /// The design class.
        class: DesignClass,
    },
}

/// The wall design vector: `start_x, start_y, rotation, amplitude, frequency,
/// displacement, rot_offset, spacing`, in the units of [`Param::unit`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WallParams {
    /// Wall start point, x (m).
    pub start_x: f64,
    /// Wall start point, y (m).
    pub start_y: f64,
    /// Wall direction θ from +x towards +y (deg).
    pub rotation: f64,
    /// Curvature amplitude A (m).
    pub amplitude: f64,
    /// Wave factor f (cycles per metre, stored unit `1/m`).
    pub frequency: f64,
    /// Alternating brick offset along the wall normal (m).
    pub displacement: f64,
    /// Alternating brick yaw offset (mrad).
    pub rot_offset: f64,
    /// Clear gap between neighbouring bricks (m).
    pub spacing: f64,
}

impl WallParams {
    /// The vector in storage order.
    pub fn to_array(&self) -> [f64; PARAM_COUNT] {
        [
            self.start_x,
            self.start_y,
            self.rotation,
            self.amplitude,
            self.frequency,
            self.displacement,
            self.rot_offset,
            self.spacing,
        ]
    }

    /// From a vector in storage order, unchecked (see [`WallParams::validate`]).
    pub fn from_array(v: [f64; PARAM_COUNT]) -> Self {
        let [start_x, start_y, rotation, amplitude, frequency, displacement, rot_offset, spacing] = v;
        Self { start_x, start_y, rotation, amplitude, frequency, displacement, rot_offset, spacing }
    }

    /// From a vector in storage order, checked against the ranges.
    pub fn try_from_array(v: [f64; PARAM_COUNT]) -> Result<Self, WallParamError> {
        let params = Self::from_array(v);
        params.validate()?;
        Ok(params)
    }

    /// One entry.
    pub fn get(&self, param: Param) -> f64 {
        self.to_array()[param.index()]
    }

    /// Sets one entry.
    pub fn set(&mut self, param: Param, value: f64) {
        let mut v = self.to_array();
        v[param.index()] = value;
        *self = Self::from_array(v);
    }

    /// Checks every entry against its range; the first one outside (in storage
    /// order) is named in the error. Non-finite values are always outside.
    pub fn validate(&self) -> Result<(), WallParamError> {
        for param in Param::ALL {
            let value = self.get(param);
            let range = param.range();
            if !range.contains(value) {
                return Err(WallParamError::OutOfRange { param, value, min: range.min, max: range.max });
            }
        }
        Ok(())
    }

    /// Checks the ranges and that the parameters `class` does not draw are 0.
    pub fn validate_for(&self, class: DesignClass) -> Result<(), WallParamError> {
        self.validate()?;
        for param in Param::ALL {
            let value = self.get(param);
            if !class.draws(param) && value != 0.0 {
                return Err(WallParamError::InactiveNotZero { param, value, class });
            }
        }
        Ok(())
    }

    /// Wall direction θ in radians.
    pub fn theta(&self) -> f64 {
        self.rotation.to_radians()
    }

    /// Column pitch p = brick width + spacing (m).
    pub fn pitch(&self) -> f64 {
        BRICK_WIDTH + self.spacing
    }

    /// Along-wall direction u (unit, horizontal).
    pub fn u(&self) -> Vector2<f64> {
        let (s, c) = self.theta().sin_cos();
        Vector2::new(c, s)
    }

    /// Wall normal v (u turned by +90°).
    pub fn v(&self) -> Vector2<f64> {
        let (s, c) = self.theta().sin_cos();
        Vector2::new(-s, c)
    }

    /// The wall curve n(s) = A·sin(2π f s) (m).
    pub fn curve(&self, s: f64) -> f64 {
        self.amplitude * (std::f64::consts::TAU * self.frequency * s).sin()
    }

    /// Its slope n'(s) = 2π f A·cos(2π f s).
    pub fn curve_slope(&self, s: f64) -> f64 {
        let w = std::f64::consts::TAU * self.frequency;
        w * self.amplitude * (w * s).cos()
    }

    /// The pose of brick `index` (0…14), see the module documentation.
    pub fn brick(&self, index: usize) -> BrickPose {
        let course = index / COLUMNS;
        let column = index % COLUMNS;
        let alternate = if column.is_multiple_of(2) { 1.0 } else { -1.0 };
        let s = column as f64 * self.pitch();
        let n = self.curve(s) + self.displacement * alternate;
        let xy = Vector2::new(self.start_x, self.start_y) + s * self.u() + n * self.v();
        let z = 0.5 * BRICK_HEIGHT + BRICK_HEIGHT * course as f64;
        let yaw = self.theta() + self.curve_slope(s).atan() + self.rot_offset * 1e-3 * alternate;
        BrickPose { index, course, column, centre: [xy.x, xy.y, z], yaw }
    }

    /// All 15 brick poses in placement order.
    pub fn bricks(&self) -> [BrickPose; BRICKS] {
        std::array::from_fn(|k| self.brick(k))
    }
}

/// The parameters of each design class, as typed [`Param`]s. The classes
/// themselves are the dataset's ([`DesignClass`], from `bricklay-schema`).
pub trait ClassParams: Copy {
    /// Position in [`DesignClass::ALL`] (names the class's sampling stream).
    fn index(self) -> usize;

    /// The parameters that shape this class's walls (DESIGN §2's table, the
    /// schema's `sampled_parameters`), in storage order.
    fn active_params(self) -> &'static [Param];

    /// The parameters the sampler draws, in storage order: the active ones plus
    /// `frequency`, which every class draws (it keeps its value and has no effect
    /// when the amplitude is 0). All others are stored as 0.
    fn drawn_params(self) -> &'static [Param];

    /// Whether the sampler draws `param` for this class.
    fn draws(self, param: Param) -> bool {
        self.drawn_params().contains(&param)
    }
}

impl ClassParams for DesignClass {
    fn index(self) -> usize {
        DesignClass::ALL.iter().position(|c| *c == self).unwrap_or(0)
    }

    fn active_params(self) -> &'static [Param] {
        use Param::*;
        match self {
            DesignClass::Straight => &[StartX, StartY, Rotation, Spacing],
            DesignClass::Staggered => &[StartX, StartY, Rotation, Displacement, Spacing],
            DesignClass::Rotated => &[StartX, StartY, Rotation, RotOffset, Spacing],
            DesignClass::Wave => &[StartX, StartY, Rotation, Amplitude, Frequency, Spacing],
            DesignClass::WaveRotated => &Param::ALL,
        }
    }

    fn drawn_params(self) -> &'static [Param] {
        use Param::*;
        match self {
            DesignClass::Straight => &[StartX, StartY, Rotation, Frequency, Spacing],
            DesignClass::Staggered => &[StartX, StartY, Rotation, Frequency, Displacement, Spacing],
            DesignClass::Rotated => &[StartX, StartY, Rotation, Frequency, RotOffset, Spacing],
            DesignClass::Wave => &[StartX, StartY, Rotation, Amplitude, Frequency, Spacing],
            DesignClass::WaveRotated => &Param::ALL,
        }
    }
}

/// Where one brick goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrickPose {
    /// Placement order, 5·course + column.
    pub index: usize,
    /// The course (row) from the bottom, 0–2.
    pub course: usize,
    /// The column along the course, 0–4.
    pub column: usize,
    /// Centre of the brick in the world (m).
    pub centre: [f64; 3],
    /// Direction of the brick's 113 mm side, from +x towards +y (rad).
    pub yaw: f64,
}

impl BrickPose {
    /// The brick frame in the world: origin at the centre, x along the 113 mm
    /// side (the yaw direction), y along the 230 mm side, z up.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.centre;
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw))
    }

    /// The corners of the brick's footprint on the floor, counter-clockwise.
    pub fn footprint(&self) -> [Vector2<f64>; 4] {
        let (s, c) = self.yaw.sin_cos();
        let along = Vector2::new(c, s) * (0.5 * BRICK_WIDTH);
        let across = Vector2::new(-s, c) * (0.5 * BRICK_LENGTH);
        let o = Vector2::new(self.centre[0], self.centre[1]);
        [o + along + across, o - along + across, o - along - across, o + along - across]
    }
}

/// Signed gap between the footprints of two bricks, as oriented rectangles: the
/// Euclidean distance between them when they are apart, 0 when they touch, and
/// minus the penetration depth (the shortest push that separates them) when they
/// overlap.
pub fn footprint_gap(a: &BrickPose, b: &BrickPose) -> f64 {
    let pa = a.footprint();
    let pb = b.footprint();
    // Separating-axis test over the edge normals of both rectangles: exact for
    // convex polygons in the plane.
    let mut max_separation = f64::NEG_INFINITY;
    for axis in [pa[0] - pa[1], pa[0] - pa[3], pb[0] - pb[1], pb[0] - pb[3]] {
        let axis = axis.normalize();
        let (a_min, a_max) = project(&pa, &axis);
        let (b_min, b_max) = project(&pb, &axis);
        max_separation = max_separation.max((b_min - a_max).max(a_min - b_max));
    }
    if max_separation <= 0.0 {
        return max_separation;
    }
    // Apart: the closest points include a corner of one rectangle.
    let mut best = f64::INFINITY;
    for (corners, edges) in [(&pa, &pb), (&pb, &pa)] {
        for p in corners {
            for i in 0..4 {
                best = best.min(point_segment_distance(p, &edges[i], &edges[(i + 1) % 4]));
            }
        }
    }
    best
}

/// Signed gap between two convex polygons in the plane (vertices in order,
/// either orientation, e.g. [`crate::shapes::Obb::footprint`]), with the
/// meaning of [`footprint_gap`]: the distance when apart, 0 when touching,
/// minus the penetration depth when they overlap. For two rectangles it is
/// [`footprint_gap`] up to rounding.
pub fn polygon_gap(a: &[Vector2<f64>], b: &[Vector2<f64>]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::INFINITY;
    }
    let edges = |p: &[Vector2<f64>]| -> Vec<Vector2<f64>> {
        (0..p.len()).map(|i| p[(i + 1) % p.len()] - p[i]).filter(|e| e.norm() > 1e-12).collect()
    };
    let range = |p: &[Vector2<f64>], axis: &Vector2<f64>| {
        p.iter().map(|c| c.dot(axis)).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| (lo.min(d), hi.max(d)))
    };
    let mut max_separation = f64::NEG_INFINITY;
    for e in edges(a).into_iter().chain(edges(b)) {
        let axis = Vector2::new(-e.y, e.x).normalize();
        let (a_min, a_max) = range(a, &axis);
        let (b_min, b_max) = range(b, &axis);
        max_separation = max_separation.max((b_min - a_max).max(a_min - b_max));
    }
    if max_separation <= 0.0 {
        return max_separation;
    }
    let mut best = f64::INFINITY;
    for (corners, poly) in [(a, b), (b, a)] {
        for p in corners {
            for i in 0..poly.len() {
                best = best.min(point_segment_distance(p, &poly[i], &poly[(i + 1) % poly.len()]));
            }
        }
    }
    best
}

fn project(corners: &[Vector2<f64>; 4], axis: &Vector2<f64>) -> (f64, f64) {
    corners.iter().map(|c| c.dot(axis)).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| (lo.min(d), hi.max(d)))
}

fn point_segment_distance(p: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    let ab = b - a;
    if ab.norm_squared() == 0.0 {
        return (p - a).norm();
    }
    let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (p - (a + t * ab)).norm()
}

/// The tightest pair of neighbours in a wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// Smallest signed footprint gap between adjacent bricks of a course (m);
    /// negative when they overlap.
    pub min_gap: f64,
    /// Indices of the two bricks with that gap.
    pub bricks: (usize, usize),
}

impl Clearance {
    /// Whether some neighbours overlap.
    pub fn overlaps(&self) -> bool {
        self.min_gap < 0.0
    }

    /// Whether some neighbours are closer than `clearance` (m), e.g.
    /// [`REQUIRED_CLEARANCE`].
    pub fn is_tighter_than(&self, clearance: f64) -> bool {
        self.min_gap < clearance
    }
}

/// The smallest gap between the footprints of adjacent bricks (columns i and
/// i + 1 of one course) over a set of bricks; pairs are found by course and
/// column, so any subset of a wall's bricks may be passed. `None` when no two
/// given bricks are neighbours.
pub fn neighbour_clearance(bricks: &[BrickPose]) -> Option<Clearance> {
    let mut best: Option<Clearance> = None;
    for a in bricks {
        for b in bricks.iter().filter(|b| b.course == a.course && b.column == a.column + 1) {
            let gap = footprint_gap(a, b);
            if best.is_none_or(|c| gap < c.min_gap) {
                best = Some(Clearance { min_gap: gap, bricks: (a.index, b.index) });
            }
        }
    }
    best
}

impl WallParams {
    /// The tightest neighbours of this wall (every course is checked; in stack
    /// bond they are alike). Meaningful for validated parameters only.
    pub fn clearance(&self) -> Clearance {
        let bricks = self.bricks();
        let mut best = Clearance { min_gap: f64::INFINITY, bricks: (0, 1) };
        for course in 0..COURSES {
            for column in 0..COLUMNS - 1 {
                let k = course * COLUMNS + column;
                let gap = footprint_gap(&bricks[k], &bricks[k + 1]);
                if gap < best.min_gap {
                    best = Clearance { min_gap: gap, bricks: (k, k + 1) };
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI, TAU};

    fn straight(start_x: f64, start_y: f64, rotation: f64, spacing: f64) -> WallParams {
        WallParams { start_x, start_y, rotation, frequency: 0.3, spacing, ..WallParams::default() }
    }

    fn assert_close(a: f64, b: f64, what: &str) {
        assert!((a - b).abs() < 1e-12, "{what}: {a} vs {b}");
    }

    #[test]
    fn straight_wall_along_x() {
        let wall = straight(-0.1, 1.0, 0.0, 0.08);
        let bricks = wall.bricks();
        for (k, b) in bricks.iter().enumerate() {
            assert_eq!((b.index, b.course, b.column), (k, k / 5, k % 5));
            // Pitch 0.113 + 0.08 = 0.193 m along +x, courses 59 mm apart.
            assert_close(b.centre[0], -0.1 + 0.193 * (k % 5) as f64, "x");
            assert_close(b.centre[1], 1.0, "y");
            assert_close(b.centre[2], 0.0295 + 0.059 * (k / 5) as f64, "z");
            assert_close(b.yaw, 0.0, "yaw");
        }
        // Neighbours are parallel, so the clear gap is the spacing itself.
        let c = wall.clearance();
        assert_close(c.min_gap, 0.08, "gap");
        assert!(!c.overlaps() && !c.is_tighter_than(REQUIRED_CLEARANCE));
    }

    #[test]
    fn rotated_straight_wall_runs_along_its_direction() {
        // θ = −90°: the wall runs along −y, bricks' 113 mm side along −y too.
        let wall = straight(0.0, 1.1, -90.0, 0.1);
        let b = wall.brick(3);
        assert_close(b.centre[0], 0.0, "x");
        assert_close(b.centre[1], 1.1 - 3.0 * 0.213, "y");
        assert_close(b.yaw, -FRAC_PI_2, "yaw");
        // Its footprint is 113 mm along y and 230 mm along x.
        let f = b.footprint();
        let xs = f.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max)
            - f.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
        let ys = f.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max)
            - f.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
        assert_close(xs, 0.230, "extent x");
        assert_close(ys, 0.113, "extent y");
        assert_close(wall.clearance().min_gap, 0.1, "gap");
    }

    #[test]
    fn staggered_bricks_alternate_along_the_normal() {
        // θ = 30°: v = (−1/2, √3/2).
        let mut wall = straight(0.0, 1.0, 30.0, 0.07);
        wall.displacement = 0.04;
        let (v_x, v_y) = (-0.5, 3f64.sqrt() / 2.0);
        let (u_x, u_y) = (3f64.sqrt() / 2.0, 0.5);
        for i in 0..5 {
            let b = wall.brick(5 + i);
            let s = 0.183 * i as f64;
            let n = if i % 2 == 0 { 0.04 } else { -0.04 };
            assert_close(b.centre[0], s * u_x + n * v_x, "x");
            assert_close(b.centre[1], 1.0 + s * u_y + n * v_y, "y");
            assert_close(b.yaw, PI / 6.0, "yaw");
        }
    }

    #[test]
    fn wave_offsets_and_yaws_at_known_arc_lengths() {
        // Spacing 0.06 → pitch 0.173; f = 1/(16·0.173) puts column 4 at a quarter
        // period (the crest), column 2 at an eighth, column 0 at a zero crossing.
        let pitch: f64 = 0.173;
        let f = 1.0 / (16.0 * pitch);
        let a = 0.12;
        let wall = WallParams {
            start_x: 0.0,
            start_y: 1.0,
            rotation: 0.0,
            amplitude: a,
            frequency: f,
            spacing: 0.06,
            ..WallParams::default()
        };
        wall.validate_for(DesignClass::Wave).unwrap();
        let b0 = wall.brick(0);
        let b2 = wall.brick(2);
        let b4 = wall.brick(14);
        assert_close(b0.centre[1], 1.0, "n(0)");
        assert_close(b0.yaw, (TAU * f * a).atan(), "yaw at s = 0");
        assert_close(b2.centre[1], 1.0 + a / 2f64.sqrt(), "n at an eighth period");
        assert_close(b2.yaw, (TAU * f * a / 2f64.sqrt()).atan(), "yaw at an eighth period");
        assert_close(b4.centre[0], 4.0 * pitch, "x at the crest");
        assert_close(b4.centre[1], 1.0 + a, "n at the crest");
        assert_close(b4.yaw, 0.0, "yaw at the crest");
        assert_close(b4.centre[2], 0.0295 + 2.0 * 0.059, "third course");
    }

    #[test]
    fn rot_offset_alternates_the_yaw_and_closes_the_corner_gap() {
        let mut wall = straight(0.0, 1.0, 0.0, 0.06);
        wall.rot_offset = 200.0;
        assert_close(wall.brick(0).yaw, 0.2, "even column");
        assert_close(wall.brick(1).yaw, -0.2, "odd column");
        // Mirror-image neighbours meet corner to corner:
        // gap = pitch − 0.113·cos r − 0.230·sin r.
        let r: f64 = 0.2;
        let expected = 0.173 - 0.113 * r.cos() - 0.230 * r.sin();
        assert_close(wall.clearance().min_gap, expected, "corner gap");
    }

    #[test]
    fn overlapping_footprints_give_minus_the_penetration_depth() {
        let a = BrickPose { index: 0, course: 0, column: 0, centre: [0.0, 0.0, 0.0295], yaw: 0.0 };
        let b = BrickPose { index: 1, course: 0, column: 1, centre: [0.1, 0.02, 0.0295], yaw: 0.0 };
        assert_close(footprint_gap(&a, &b), 0.1 - 0.113, "overlap along the wall");
        // Apart diagonally: the gap is the corner-to-corner distance.
        let c = BrickPose { centre: [0.113 + 0.03, 0.230 + 0.04, 0.0295], ..b };
        assert_close(footprint_gap(&a, &c), 0.05, "diagonal");
        assert_close(footprint_gap(&a, &a), -0.113, "identical bricks");
        let found = neighbour_clearance(&[a, b]).unwrap();
        assert!(found.overlaps());
        assert_eq!(found.bricks, (0, 1));
        // Only neighbours in one course count: b moved up a course is ignored.
        let found = neighbour_clearance(&[a, c, BrickPose { course: 1, ..b }]).unwrap();
        assert_close(found.min_gap, 0.05, "same-course pair only");
        assert_eq!(neighbour_clearance(&[a]), None);
    }

    #[test]
    fn validation_names_the_parameter_value_and_range() {
        let mut wall = straight(0.0, 1.0, 0.0, 0.08);
        wall.validate().unwrap();
        wall.validate_for(DesignClass::Straight).unwrap();
        wall.spacing = 0.12;
        let err = wall.validate().unwrap_err();
        assert_eq!(err, WallParamError::OutOfRange { param: Param::Spacing, value: 0.12, min: 0.06, max: 0.11 });
        let message = err.to_string();
        assert!(
            message.contains("spacing") && message.contains("0.12") && message.contains("[0.06, 0.11]"),
            "{message}"
        );

        wall.spacing = 0.08;
        wall.rotation = f64::NAN;
        assert!(matches!(wall.validate(), Err(WallParamError::OutOfRange { param: Param::Rotation, .. })));

        // Range ends are inside.
        let lows = WallParams::from_array(Param::ALL.map(|p| p.range().min));
        let highs = WallParams::from_array(Param::ALL.map(|p| p.range().max));
        lows.validate().unwrap();
        highs.validate().unwrap();
        assert!(WallParams::try_from_array([0.0; 8]).is_err(), "start_y and frequency exclude 0");

        // A staggered value stored in a straight design.
        let mut wall = straight(0.0, 1.0, 0.0, 0.08);
        wall.displacement = 0.01;
        let err = wall.validate_for(DesignClass::Straight).unwrap_err();
        assert_eq!(
            err,
            WallParamError::InactiveNotZero { param: Param::Displacement, value: 0.01, class: DesignClass::Straight }
        );
        assert!(err.to_string().contains("displacement") && err.to_string().contains("straight"));
        wall.validate_for(DesignClass::Staggered).unwrap();
    }

    #[test]
    fn classes_draw_what_the_design_table_says() {
        use Param::*;
        for class in DesignClass::ALL {
            assert_eq!(DesignClass::ALL[class.index()], class);
            // Start, rotation, spacing and frequency are always drawn.
            for p in [StartX, StartY, Rotation, Spacing, Frequency] {
                assert!(class.draws(p), "{class} {p}");
            }
            // The active parameters are the schema's `sampled_parameters`.
            let mut ours: Vec<&str> = class.active_params().iter().map(|p| p.name()).collect();
            let mut schema: Vec<&str> = class.sampled_parameters().to_vec();
            ours.sort_unstable();
            schema.sort_unstable();
            assert_eq!(ours, schema, "{class}");
            assert!(class.active_params().iter().all(|p| class.draws(*p)));
        }
        assert!(!DesignClass::Straight.draws(Amplitude) && !DesignClass::Straight.draws(Displacement));
        assert!(DesignClass::Staggered.draws(Displacement) && !DesignClass::Staggered.draws(RotOffset));
        assert!(DesignClass::Rotated.draws(RotOffset) && !DesignClass::Rotated.draws(Displacement));
        assert!(DesignClass::Wave.draws(Amplitude) && !DesignClass::Wave.draws(RotOffset));
        assert_eq!(DesignClass::WaveRotated.drawn_params().len(), 8);
        for p in Param::ALL {
            assert_eq!(Param::ALL[p.index()], p);
        }
    }

    /// The typed parameters agree with the dataset's description of the design box.
    #[test]
    fn parameters_match_the_schema_description() {
        let schema = bricklay_schema::paper_wall_parameters();
        assert_eq!(schema.len(), PARAM_COUNT);
        for (p, s) in Param::ALL.iter().zip(&schema) {
            assert_eq!((p.name(), p.unit(), p.range()), (s.name.as_str(), s.unit.as_str(), s.range));
        }
    }
}
