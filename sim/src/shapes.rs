//! Oriented boxes: the one primitive the world is made of. Bricks, the floor, the
//! feeder, the robot's links and the gripper are all boxes; the renderer draws
//! them and the collision checker tests them.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};

/// What a box is, for its colour and for collision rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Material {
    /// The floor.
    Floor,
    /// The feeder.
    Feeder,
    /// The brick being carried or placed in this trial.
    Brick,
    /// Bricks already on the wall.
    PlacedBrick,
    /// The robot's links.
    Robot,
    /// The robot's base and pedestal.
    RobotBase,
    /// The gripper's body and fingers.
    Gripper,
}

impl Material {
    /// Base colour (linear-ish sRGB, 0–1).
    pub fn colour(self) -> [f32; 3] {
        match self {
            Material::Floor => [0.55, 0.57, 0.60],
            Material::Feeder => [0.20, 0.40, 0.75],
            Material::Brick => [0.86, 0.36, 0.18],
            Material::PlacedBrick => [0.62, 0.24, 0.16],
            Material::Robot => [0.95, 0.60, 0.10],
            Material::RobotBase => [0.30, 0.30, 0.32],
            Material::Gripper => [0.15, 0.15, 0.17],
        }
    }
}

/// A box: pose of its centre (its axes are the box axes) and half extents (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// The pose of the box's centre (its axes are the box's).
    pub pose: Isometry3<f64>,
    /// Half extents along the box's axes (m).
    pub half: Vector3<f64>,
    /// What the box is.
    pub material: Material,
}

impl Obb {
    /// A box of full `size` (m) at `pose`.
    pub fn new(pose: Isometry3<f64>, size: [f64; 3], material: Material) -> Self {
        Self { pose, half: Vector3::new(size[0] / 2.0, size[1] / 2.0, size[2] / 2.0), material }
    }

    /// A box whose z axis runs from `a` to `b` (extended by `overhang` at both
    /// ends), `width × depth` in cross-section; its x axis is as close to `x_hint`
    /// as the direction allows.
    pub fn segment(
        a: Vector3<f64>,
        b: Vector3<f64>,
        width: f64,
        depth: f64,
        overhang: f64,
        x_hint: Vector3<f64>,
        material: Material,
    ) -> Self {
        let d = b - a;
        let len = d.norm();
        let z = if len > 1e-12 { d / len } else { Vector3::z() };
        let mut x = x_hint - z * z.dot(&x_hint);
        if x.norm() < 1e-9 {
            x = if z.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
            x -= z * z.dot(&x);
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
        let centre = (a + b) / 2.0;
        Self {
            pose: Isometry3::from_parts(Translation3::from(centre), UnitQuaternion::from_rotation_matrix(&rot)),
            half: Vector3::new(width / 2.0, depth / 2.0, len / 2.0 + overhang),
            material,
        }
    }

    /// The 8 corners in the world frame; corner `i` has signs from bits of `i`
    /// (bit 0 → x, bit 1 → y, bit 2 → z; set = +).
    pub fn corners(&self) -> [Point3<f64>; 8] {
        std::array::from_fn(|i| {
            let s = |bit: usize, h: f64| if i & (1 << bit) != 0 { h } else { -h };
            self.pose * Point3::new(s(0, self.half.x), s(1, self.half.y), s(2, self.half.z))
        })
    }

    /// The box's footprint: the convex hull of its corners projected on the
    /// floor, counter-clockwise, without repeated or collinear vertices (a
    /// rectangle for a level box; up to a hexagon for a tilted one).
    pub fn footprint(&self) -> Vec<Vector2<f64>> {
        let mut points: Vec<Vector2<f64>> = self.corners().iter().map(|c| Vector2::new(c.x, c.y)).collect();
        points.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        // Andrew's monotone chain; turns under 1e-14 m² (rounding of the
        // coinciding top and bottom corners of a level box) count as straight.
        let cross = |o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>| (a - o).perp(&(b - o));
        let mut hull: Vec<Vector2<f64>> = Vec::with_capacity(9);
        for pass in 0..2 {
            let start = hull.len();
            let ordered: Box<dyn Iterator<Item = &Vector2<f64>>> =
                if pass == 0 { Box::new(points.iter()) } else { Box::new(points.iter().rev()) };
            for p in ordered {
                while hull.len() >= start + 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 1e-14 {
                    hull.pop();
                }
                hull.push(*p);
            }
            // The last point of each chain starts the other one.
            hull.pop();
        }
        hull
    }

    /// Whether a world point lies inside (or on) the box.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let local = self.pose.inverse_transform_point(p);
        local.x.abs() <= self.half.x && local.y.abs() <= self.half.y && local.z.abs() <= self.half.z
    }
}
