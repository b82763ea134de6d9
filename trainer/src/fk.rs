//! Differentiable forward kinematics: the closed-form OPW formula of
//! [`bricklay_schema::kinematics`] written in candle tensor ops, batched.
//!
//! Built from the dataset's [`RobotDescription`] alone (OPW parameters, joint
//! signs and offsets, base pose, TCP offset), so gradients of a pose error flow
//! back to the joint angles. The dtype follows the input (f32 for training, f64
//! where tests need precision).

use bricklay_schema::kinematics::pose_to_isometry;
use bricklay_schema::robot::{PoseXyzQuat, RobotDescription};
use candle_core::{Device, Result, Tensor};

/// Batched TCP forward kinematics of one robot.
#[derive(Debug, Clone)]
pub struct TensorFk {
    robot: RobotDescription,
    base: ([f64; 9], [f64; 3]),
    tcp: ([f64; 9], [f64; 3]),
}

/// A batch of poses: `position` `[B, 3]` (m) and `rotation` `[B, 3, 3]` (row-major).
#[derive(Debug, Clone)]
pub struct Poses {
    /// TCP positions in the world frame, `[B, 3]` (m).
    pub position: Tensor,
    /// TCP orientations, `[B, 3, 3]` rotation matrices (world from TCP).
    pub rotation: Tensor,
}

/// Row-major rotation matrix and translation of a stored pose.
fn rotation_translation(pose: &PoseXyzQuat) -> ([f64; 9], [f64; 3]) {
    let iso = pose_to_isometry(pose);
    let m = iso.rotation.to_rotation_matrix();
    let r = std::array::from_fn(|k| m[(k / 3, k % 3)]);
    let t = iso.translation.vector;
    (r, [t.x, t.y, t.z])
}

/// `[B, 3, 3]` rotation about z (`axis_z`) or y from `[B, 1]` angle tensors.
fn elementary(angle: &Tensor, axis_z: bool) -> Result<Tensor> {
    let (s, c) = (angle.sin()?, angle.cos()?);
    let zero = angle.zeros_like()?;
    let one = angle.ones_like()?;
    let ns = s.neg()?;
    let entries = if axis_z {
        [&c, &ns, &zero, &s, &c, &zero, &zero, &zero, &one]
    } else {
        [&c, &zero, &s, &zero, &one, &zero, &ns, &zero, &c]
    };
    let b = angle.dim(0)?;
    Tensor::cat(&entries, 1)?.reshape((b, 3, 3))
}

fn constant(values: &[f64], shape: &[usize], like: &Tensor) -> Result<Tensor> {
    Tensor::from_slice(values, shape, &Device::Cpu)?.to_dtype(like.dtype())?.to_device(like.device())
}

impl TensorFk {
    /// The forward kinematics of `robot` (its OPW parameters, joint signs and
    /// offsets, base pose and TCP offset).
    pub fn new(robot: &RobotDescription) -> Self {
        Self {
            robot: robot.clone(),
            base: rotation_translation(&robot.base_pose),
            tcp: rotation_translation(&robot.tcp_offset),
        }
    }

    /// The robot it was built from.
    pub fn robot(&self) -> &RobotDescription {
        &self.robot
    }

    /// TCP poses in the world for joint angles `q` `[B, 6]` (rad):
    /// `base_pose ∘ FK(q) ∘ tcp_offset`, as `bricklay_schema::kinematics::tcp_pose`.
    pub fn tcp(&self, q: &Tensor) -> Result<Poses> {
        let r = &self.robot;
        let o = r.opw;
        let b = q.dim(0)?;
        // θ = sign·q − offset
        let signs = constant(&r.joint_signs, &[1, 6], q)?;
        let offsets = constant(&r.joint_offsets, &[1, 6], q)?;
        let theta = q.broadcast_mul(&signs)?.broadcast_sub(&offsets)?;
        let th = |i: usize| theta.narrow(1, i, 1);
        let (t1, t2, t3, t4, t5, t6) = (th(0)?, th(1)?, th(2)?, th(3)?, th(4)?, th(5)?);
        // Wrist centre in the arm plane, then turned by θ1 and lifted by c1.
        let psi3 = o.a2.atan2(o.c3);
        let kappa = o.a2.hypot(o.c3);
        let elbow = ((&t2 + &t3)? + psi3)?;
        let wx = ((t2.sin()? * o.c2)? + (elbow.sin()? * kappa)?)? + o.a1;
        let wz = (t2.cos()? * o.c2)? + (elbow.cos()? * kappa)?;
        let wy = (t2.zeros_like()? + o.b)?;
        let w = Tensor::cat(&[&wx?, &wy, &wz?], 1)?.reshape((b, 3, 1))?;
        let rz1 = elementary(&t1, true)?;
        let lift = constant(&[0.0, 0.0, o.c1], &[1, 3], q)?;
        let centre = rz1.matmul(&w)?.reshape((b, 3))?.broadcast_add(&lift)?;
        // Flange orientation Rz(θ1)·Ry(θ2+θ3)·Rz(θ4)·Ry(θ5)·Rz(θ6).
        let rot = rz1
            .matmul(&elementary(&(&t2 + &t3)?, false)?)?
            .matmul(&elementary(&t4, true)?)?
            .matmul(&elementary(&t5, false)?)?
            .matmul(&elementary(&t6, true)?)?;
        let z_axis = rot.narrow(2, 2, 1)?.reshape((b, 3))?;
        let flange_p = (centre + (z_axis * o.c4)?)?;
        // World: base ∘ flange ∘ tcp.
        let base_r = constant(&self.base.0, &[1, 3, 3], q)?;
        let base_t = constant(&self.base.1, &[1, 3], q)?;
        let world_r = base_r.broadcast_matmul(&rot)?;
        let world_p =
            base_r.broadcast_matmul(&flange_p.reshape((b, 3, 1))?)?.reshape((b, 3))?.broadcast_add(&base_t)?;
        let tcp_r = constant(&self.tcp.0, &[1, 3, 3], q)?;
        let tcp_t = constant(&self.tcp.1, &[1, 3, 1], q)?;
        let rotation = world_r.broadcast_matmul(&tcp_r)?;
        let position = (world_p + world_r.broadcast_matmul(&tcp_t)?.reshape((b, 3))?)?;
        Ok(Poses { position, rotation })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bricklay_schema::kinematics::tcp_pose;
    use bricklay_schema::splitmix::SplitMix64;
    use candle_core::DType;

    fn robot() -> RobotDescription {
        let mut r = RobotDescription::irb2600_12_185();
        let h = 0.3f64;
        r.base_pose = PoseXyzQuat { xyz: [0.65, -0.28, 0.05], quat: [0.1 * h.sin(), 0.0, h.sin(), h.cos()] };
        r.tcp_offset = PoseXyzQuat { xyz: [0.01, -0.02, 0.2], quat: [0.0, (0.2f64).sin(), 0.0, (0.2f64).cos()] };
        r.joint_signs = [1.0, -1.0, 1.0, 1.0, -1.0, 1.0];
        r
    }

    /// The tensor FK matches the schema's f64 reference on random configurations.
    #[test]
    fn tensor_fk_matches_schema_kinematics() {
        let robot = robot();
        let fk = TensorFk::new(&robot);
        let mut rng = SplitMix64::new(11);
        let n = 64;
        let qs: Vec<[f64; 6]> = (0..n)
            .map(|_| {
                std::array::from_fn(|j| {
                    let l = robot.joint_limits[j];
                    let (lo, hi) = (l.min.max(-3.0), l.max.min(3.0));
                    lo + (hi - lo) * rng.next_f64()
                })
            })
            .collect();
        let flat: Vec<f64> = qs.iter().flatten().copied().collect();
        for (dtype, tol) in [(DType::F64, 1e-9), (DType::F32, 1e-5)] {
            let q = Tensor::from_slice(&flat, (n, 6), &Device::Cpu).unwrap().to_dtype(dtype).unwrap();
            let poses = fk.tcp(&q).unwrap();
            let p: Vec<Vec<f64>> = poses.position.to_dtype(DType::F64).unwrap().to_vec2().unwrap();
            let r: Vec<f64> = poses.rotation.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            for (i, q) in qs.iter().enumerate() {
                let want = tcp_pose(&robot, q);
                let t = want.translation.vector;
                for k in 0..3 {
                    assert!((p[i][k] - t[k]).abs() < tol, "{dtype:?} position {i}/{k}: {} vs {}", p[i][k], t[k]);
                }
                let m = want.rotation.to_rotation_matrix();
                for k in 0..9 {
                    let got = r[i * 9 + k];
                    assert!((got - m[(k / 3, k % 3)]).abs() < tol, "{dtype:?} rotation {i}/{k}");
                }
            }
        }
    }

    #[test]
    fn fk_is_differentiable_in_q() {
        let fk = TensorFk::new(&robot());
        let q =
            candle_core::Var::from_tensor(&Tensor::new(&[[0.1f64, -0.3, 0.2, 0.5, 0.7, -0.4]], &Device::Cpu).unwrap())
                .unwrap();
        let poses = fk.tcp(q.as_tensor()).unwrap();
        let loss = (poses.position.sum_all().unwrap() + poses.rotation.sum_all().unwrap()).unwrap();
        let g = loss.backward().unwrap();
        let g: Vec<f64> = g.get(q.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert!(g.iter().all(|v| v.is_finite()) && g.iter().filter(|v| v.abs() > 1e-6).count() >= 5, "{g:?}");
    }
}
