//! The one boundary between bricklay's f64 nalgebra geometry and parry3d's f32
//! glam types. Nothing else in the crate names a parry math type.
//!
//! parry3d (default features) computes in f32; the world spans a few metres, so
//! the rounding of a converted coordinate is below 0.3 µm, far under the
//! millimetre margins the collision rules use.

use nalgebra::{Isometry3, Vector3};
use parry3d::math::{Pose, Rot3, Vec3};
use parry3d::shape::Cuboid;

/// A rigid transform as parry's pose.
pub fn pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    let rotation = Rot3::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize();
    Pose::from_parts(Vec3::new(t.x as f32, t.y as f32, t.z as f32), rotation)
}

/// A box with half extents `half` grown by `inflate` on every face (shrunk when
/// negative; never below 0.1 mm).
pub fn cuboid(half: &Vector3<f64>, inflate: f64) -> Cuboid {
    let h = |v: f64| ((v + inflate).max(1e-4)) as f32;
    Cuboid::new(Vec3::new(h(half.x), h(half.y), h(half.z)))
}

/// Whether two boxes (parry cuboids at parry poses) overlap or touch.
pub fn boxes_intersect(pose_a: &Pose, a: &Cuboid, pose_b: &Pose, b: &Cuboid) -> bool {
    let pos12 = pose_a.inv_mul(pose_b);
    parry3d::query::details::intersection_test_cuboid_cuboid(&pos12, a, b)
}
