//! RGB-D rendering of a scene of boxes from a pinhole camera: a small z-buffer
//! rasteriser. RGB is aligned with depth (one set of intrinsics); depth is metric
//! distance along the optical axis, as a RealSense reports it, and infinite where
//! nothing is hit. Faces are flat-shaded with a fixed light, so a material keeps a
//! few distinct colours (which a fixed GIF palette reproduces well).
//!
//! Pixel `(u, v)` covers `[u, u+1) × [v, v+1)` in image coordinates and is sampled
//! at its centre, matching [`Intrinsics::back_project`].

use bricklay_schema::camera::{DepthQuantisation, Intrinsics};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::shapes::Obb;

/// Background colour where no surface is hit.
const BACKGROUND: [u8; 3] = [200, 214, 230];
/// Nothing closer than this to the camera is drawn (m).
const NEAR: f64 = 0.02;

/// A camera: intrinsics and its pose in the world (`world_from_camera`, OpenCV
/// axes: x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image size, focal lengths and principal point.
    pub intrinsics: Intrinsics,
    /// The camera's pose in the world.
    pub world_from_camera: Isometry3<f64>,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with image "up" as close to world +z
    /// as the view direction allows.
    pub fn look_at(intrinsics: Intrinsics, eye: Point3<f64>, target: Point3<f64>) -> Self {
        let z = (target - eye).normalize();
        let up = Vector3::z();
        let mut x = z.cross(&up);
        if x.norm() < 1e-9 {
            x = Vector3::x();
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rot = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
        let world_from_camera = Isometry3::from_parts(
            nalgebra::Translation3::from(eye.coords),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
        );
        Self { intrinsics, world_from_camera }
    }

    /// Pixel coordinates (continuous) and depth of a world point, if in front.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64, f64)> {
        let c = self.world_from_camera.inverse_transform_point(p);
        (c.z > NEAR).then(|| {
            let k = &self.intrinsics;
            (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy, c.z)
        })
    }

    /// Whether a world point projects inside the image, in front of the camera.
    pub fn sees(&self, p: &Point3<f64>) -> bool {
        let k = &self.intrinsics;
        self.project(p).is_some_and(|(u, v, _)| u >= 0.0 && v >= 0.0 && u <= k.width as f64 && v <= k.height as f64)
    }
}

/// A reusable frame buffer; `render` overwrites it.
#[derive(Debug, Clone)]
pub struct Renderer {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    depth: Vec<f32>,
}

/// The light direction (towards the light) in the world.
fn light() -> Vector3<f64> {
    Vector3::new(0.35, -0.45, 0.82).normalize()
}

impl Renderer {
    /// A renderer of `width` × `height` frames.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self { width: width as usize, height: height as usize, rgb: vec![0; n * 3], depth: vec![f32::INFINITY; n] }
    }

    /// RGB bytes, row-major, 3 per pixel.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// Metric depth per pixel (m); infinite where nothing is hit.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// The depth frame as 8-bit codes.
    pub fn depth_codes(&self, q: &DepthQuantisation) -> Vec<u8> {
        self.depth.iter().map(|&z| q.encode(z as f64)).collect()
    }

    /// Draw `boxes` as seen by `camera`.
    pub fn render(&mut self, camera: &Camera, boxes: &[Obb]) {
        assert_eq!(
            (camera.intrinsics.width as usize, camera.intrinsics.height as usize),
            (self.width, self.height),
            "camera and renderer sizes differ"
        );
        for px in self.rgb.chunks_exact_mut(3) {
            px.copy_from_slice(&BACKGROUND);
        }
        self.depth.fill(f32::INFINITY);
        let camera_from_world = camera.world_from_camera.inverse();
        let eye = camera.world_from_camera.translation.vector;
        let light = light();
        for b in boxes {
            let corners = b.corners().map(|p| camera_from_world * p);
            let rot = b.pose.rotation;
            for axis in 0..3 {
                for positive in [false, true] {
                    let mut n = Vector3::zeros();
                    n[axis] = if positive { 1.0 } else { -1.0 };
                    let n_world = rot * n;
                    let face_centre = b.pose.translation.vector + n_world * b.half[axis];
                    if n_world.dot(&(face_centre - eye)) >= 0.0 {
                        continue; // back face
                    }
                    let shade = 0.38 + 0.62 * n_world.dot(&light).max(0.0);
                    let c = b.material.colour();
                    let colour = c.map(|v| (v as f64 * shade * 255.0).round().clamp(0.0, 255.0) as u8);
                    let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
                    let bit = |i: usize, a: usize| if i != 0 { 1 << a } else { 0 };
                    let base = if positive { 1 << axis } else { 0 };
                    let quad = [(0, 0), (1, 0), (1, 1), (0, 1)].map(|(i, j)| corners[base | bit(i, a1) | bit(j, a2)]);
                    self.draw_polygon(&camera.intrinsics, &quad, colour);
                }
            }
        }
    }

    /// Clip a camera-frame polygon at the near plane and rasterise it.
    fn draw_polygon(&mut self, k: &Intrinsics, poly: &[Point3<f64>; 4], colour: [u8; 3]) {
        let mut clipped: [Point3<f64>; 8] = [Point3::origin(); 8];
        let mut n = 0;
        for i in 0..4 {
            let (p, q) = (poly[i], poly[(i + 1) % 4]);
            let (pin, qin) = (p.z >= NEAR, q.z >= NEAR);
            if pin {
                clipped[n] = p;
                n += 1;
            }
            if pin != qin {
                let t = (NEAR - p.z) / (q.z - p.z);
                clipped[n] = p + (q - p) * t;
                n += 1;
            }
        }
        if n < 3 {
            return;
        }
        let screen: Vec<[f64; 3]> =
            clipped[..n].iter().map(|p| [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy, 1.0 / p.z]).collect();
        for i in 1..n - 1 {
            self.draw_triangle(screen[0], screen[i], screen[i + 1], colour);
        }
    }

    fn draw_triangle(&mut self, a: [f64; 3], b: [f64; 3], c: [f64; 3], colour: [u8; 3]) {
        let edge = |p: [f64; 3], q: [f64; 3], x: f64, y: f64| (q[0] - p[0]) * (y - p[1]) - (q[1] - p[1]) * (x - p[0]);
        let area = edge(a, b, c[0], c[1]);
        if area.abs() < 1e-12 {
            return;
        }
        let (w, h) = (self.width as f64, self.height as f64);
        let min_x = a[0].min(b[0]).min(c[0]).floor().max(0.0);
        let max_x = a[0].max(b[0]).max(c[0]).ceil().min(w);
        let min_y = a[1].min(b[1]).min(c[1]).floor().max(0.0);
        let max_y = a[1].max(b[1]).max(c[1]).ceil().min(h);
        if min_x >= max_x || min_y >= max_y {
            return;
        }
        let inv_area = 1.0 / area;
        for y in min_y as usize..max_y as usize {
            let py = y as f64 + 0.5;
            let row = y * self.width;
            for x in min_x as usize..max_x as usize {
                let px = x as f64 + 0.5;
                let w0 = edge(b, c, px, py) * inv_area;
                let w1 = edge(c, a, px, py) * inv_area;
                let w2 = edge(a, b, px, py) * inv_area;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let inv_z = w0 * a[2] + w1 * b[2] + w2 * c[2];
                let z = (1.0 / inv_z) as f32;
                let i = row + x;
                if z < self.depth[i] {
                    self.depth[i] = z;
                    self.rgb[i * 3..i * 3 + 3].copy_from_slice(&colour);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::Material;
    use nalgebra::Translation3;

    fn camera(width: u32, height: u32) -> Camera {
        // Looking straight down from 2 m: image x = world x, image y = world −y.
        let k = Intrinsics::from_fov(width, height, 87.0, 58.0);
        Camera::look_at(k, Point3::new(0.0, 0.0, 2.0), Point3::new(0.0, 1e-9, 0.0))
    }

    #[test]
    fn depth_of_a_plane_is_its_distance_along_the_axis() {
        let cam = camera(64, 36);
        let floor = Obb::new(Isometry3::translation(0.0, 0.0, -0.5), [10.0, 10.0, 1.0], Material::Floor);
        let mut r = Renderer::new(64, 36);
        r.render(&cam, &[floor]);
        // Every pixel sees the floor top at z = 0, 2 m below the camera.
        assert!(r.depth().iter().all(|&z| (z - 2.0).abs() < 1e-5), "{:?}", &r.depth()[..4]);
    }

    #[test]
    fn a_box_appears_where_the_pinhole_model_projects_it_and_occludes_the_floor() {
        let cam = camera(128, 72);
        let floor = Obb::new(Isometry3::translation(0.0, 0.0, -0.5), [10.0, 10.0, 1.0], Material::Floor);
        let brick = Obb::new(
            Isometry3::from_parts(Translation3::new(0.3, 0.2, 0.0295), Default::default()),
            [0.23, 0.113, 0.059],
            Material::Brick,
        );
        let mut r = Renderer::new(128, 72);
        r.render(&cam, &[floor, brick]);
        // The brick's top centre projects to this pixel; its depth is 2 − 0.059.
        let (u, v, z) = cam.project(&Point3::new(0.3, 0.2, 0.059)).unwrap();
        let i = v as usize * 128 + u as usize;
        assert!((r.depth()[i] as f64 - z).abs() < 1e-5);
        assert!((z - (2.0 - 0.059)).abs() < 1e-9);
        let top = Material::Brick.colour();
        assert!(r.rgb()[i * 3] as f32 > top[0] * 255.0 * 0.38 - 1.0);
        // Back-projecting every brick pixel lands on the brick's top face.
        let k = cam.intrinsics;
        let mut hits = 0;
        for v in 0..72 {
            for u in 0..128 {
                let z = r.depth()[v * 128 + u] as f64;
                if (z - 1.941).abs() < 1e-4 {
                    let p = cam.world_from_camera * Point3::from(k.back_project(u as f64, v as f64, z));
                    assert!((p.x - 0.3).abs() <= 0.115 + 0.02 && (p.y - 0.2).abs() <= 0.0565 + 0.02, "{p}");
                    hits += 1;
                }
            }
        }
        // Area check: 0.23 × 0.113 m at 1.941 m covers about fx·fy·A/z² pixels.
        let expected = k.fx * k.fy * 0.23 * 0.113 / (1.941 * 1.941);
        assert!((hits as f64 - expected).abs() < 0.25 * expected, "{hits} vs {expected}");
    }

    #[test]
    fn boxes_behind_the_camera_or_crossing_the_near_plane_do_not_break_rendering() {
        let cam = camera(32, 18);
        let around = Obb::new(Isometry3::translation(0.0, 0.0, 2.0), [0.5, 0.5, 0.5], Material::Robot);
        let behind = Obb::new(Isometry3::translation(0.0, 0.0, 3.0), [0.2, 0.2, 0.2], Material::Robot);
        let mut r = Renderer::new(32, 18);
        r.render(&cam, &[around, behind]);
        // Inside a box, only its far (bottom) face is visible: back-face culling
        // removes it, so the view is empty.
        assert!(r.depth().iter().all(|z| z.is_infinite()));
    }
}
