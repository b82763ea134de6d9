//! Camera description: a pinhole model with RGB aligned to depth (one set of
//! intrinsics), its pose in the world, and the 8-bit depth quantisation used by the
//! depth GIFs. Enough to back-project a depth frame into a world point cloud.

use serde::{Deserialize, Serialize};

use crate::robot::PoseXyzQuat;

/// Pinhole intrinsics in pixels (OpenCV convention: x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Focal length along x (pixels).
    pub fx: f64,
    /// Focal length along y (pixels).
    pub fy: f64,
    /// Principal point, x (pixels from the left image edge; `width / 2` for
    /// [`Intrinsics::from_fov`]).
    pub cx: f64,
    /// Principal point, y (pixels from the top image edge; `height / 2` for
    /// [`Intrinsics::from_fov`]).
    pub cy: f64,
}

impl Intrinsics {
    /// Intrinsics of an image of `width × height` pixels spanning the given full
    /// horizontal and vertical fields of view (degrees).
    pub fn from_fov(width: u32, height: u32, hfov_deg: f64, vfov_deg: f64) -> Self {
        let fx = width as f64 / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        let fy = height as f64 / 2.0 / (vfov_deg.to_radians() / 2.0).tan();
        Self { width, height, fx, fy, cx: width as f64 / 2.0, cy: height as f64 / 2.0 }
    }

    /// The camera-frame ray through pixel centre (u, v) scaled to depth z (m).
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u + 0.5 - self.cx) / self.fx * z, (v + 0.5 - self.cy) / self.fy * z, z]
    }
}

/// How metric depth (m, along the optical axis) maps to the 8-bit depth GIF:
/// 0 means no return (nothing hit, or outside `[near_m, far_m]`); 1…255 spread
/// `near_m…far_m` linearly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthQuantisation {
    /// The code mapping (today only [`DepthEncoding::Linear8`]).
    pub encoding: DepthEncoding,
    /// Nearest depth that gets a code (m); it maps to code 1.
    pub near_m: f64,
    /// Farthest depth that gets a code (m); it maps to code 255.
    pub far_m: f64,
}

/// How depth values are coded into the 8-bit depth GIF (serialised in snake case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthEncoding {
    /// `code = 1 + round((z − near) / (far − near) · 254)`, 0 = invalid.
    Linear8,
}

impl DepthQuantisation {
    /// A linear 8-bit quantisation of depths in `[near_m, far_m]` (m).
    pub fn linear8(near_m: f64, far_m: f64) -> Self {
        Self { encoding: DepthEncoding::Linear8, near_m, far_m }
    }

    /// Metric depth (m) to its 8-bit code.
    pub fn encode(&self, z: f64) -> u8 {
        if !z.is_finite() || z < self.near_m || z > self.far_m {
            return 0;
        }
        1 + ((z - self.near_m) / (self.far_m - self.near_m) * 254.0).round() as u8
    }

    /// An 8-bit code back to metric depth (m); `None` for 0 (no return).
    pub fn decode(&self, code: u8) -> Option<f64> {
        (code != 0).then(|| self.near_m + (code - 1) as f64 / 254.0 * (self.far_m - self.near_m))
    }

    /// The largest error the quantisation adds to a depth in range (m).
    pub fn resolution_m(&self) -> f64 {
        (self.far_m - self.near_m) / 254.0 / 2.0
    }
}

/// The fixed RGB-D camera of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraDescription {
    /// Which device it imitates, e.g. `"Intel RealSense D456 (virtual)"`.
    pub model: String,
    /// Full horizontal field of view (degrees; 87 for the D456).
    pub hfov_deg: f64,
    /// Full vertical field of view (degrees; 58 for the D456).
    pub vfov_deg: f64,
    /// Pinhole intrinsics of the rendered images (RGB and depth share them).
    pub intrinsics: Intrinsics,
    /// Pose of the camera frame (OpenCV axes) in the world: `world_from_camera`.
    pub extrinsics: PoseXyzQuat,
    /// How the depth GIF codes metric depth.
    pub depth_quantisation: DepthQuantisation,
    /// Depth range of the real device (m), for reference.
    pub device_depth_range_m: [f64; 2],
}

impl CameraDescription {
    /// A D456-like camera (87° × 58°) at the given image size and pose.
    pub fn d456(width: u32, height: u32, extrinsics: PoseXyzQuat, depth: DepthQuantisation) -> Self {
        let (hfov_deg, vfov_deg) = (87.0, 58.0);
        Self {
            model: "Intel RealSense D456 (virtual)".to_string(),
            hfov_deg,
            vfov_deg,
            intrinsics: Intrinsics::from_fov(width, height, hfov_deg, vfov_deg),
            extrinsics,
            depth_quantisation: depth,
            device_depth_range_m: [0.6, 6.0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_codes_round_trip_within_half_a_step() {
        let q = DepthQuantisation::linear8(0.5, 3.0);
        for i in 0..=1000 {
            let z = 0.5 + 2.5 * i as f64 / 1000.0;
            let back = q.decode(q.encode(z)).unwrap();
            assert!((back - z).abs() <= q.resolution_m() + 1e-12, "z={z} back={back}");
        }
        assert_eq!(q.encode(0.4), 0);
        assert_eq!(q.encode(f64::INFINITY), 0);
        assert_eq!(q.decode(0), None);
        assert_eq!(q.encode(0.5), 1);
        assert_eq!(q.encode(3.0), 255);
    }

    #[test]
    fn fov_intrinsics_span_the_field_of_view() {
        let k = Intrinsics::from_fov(128, 72, 87.0, 58.0);
        // The left image edge is at half the horizontal FOV.
        let edge = (k.cx / k.fx).atan().to_degrees() * 2.0;
        assert!((edge - 87.0).abs() < 1e-9);
        let edge = (k.cy / k.fy).atan().to_degrees() * 2.0;
        assert!((edge - 58.0).abs() < 1e-9);
    }
}
