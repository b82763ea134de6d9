//! The training loss: behaviour cloning on normalised joint increments plus a
//! pose loss on the TCP pose that the predicted increment reaches.
//!
//! * BC: mean squared error between predicted and expert normalised increments.
//! * Pose: with `q` the current joints and `a` the de-normalised prediction, the
//!   reached pose is `FK(q + a)` and the expert's is `FK(q + a_expert)` (both by
//!   [`TensorFk`]). Position error: squared distance in units of
//!   `position_unit_m`; orientation error: `‖R − R_expert‖²_F / 2` (≈ θ² for a
//!   small rotation θ between them) in units of `orientation_unit_rad`; each
//!   averaged over the batch and weighted by `position_weight` and
//!   `orientation_weight` (Table 1: 1.482 and 1.054).

use candle_core::{Device, Result, Tensor};

use crate::config::TrainConfig;
use crate::data::Batch;
use crate::fk::TensorFk;
use crate::inputs::FeatureNorm;

/// The loss of one configuration and dataset.
#[derive(Debug, Clone)]
pub struct Loss {
    fk: TensorFk,
    action_mean: Vec<f32>,
    action_std: Vec<f32>,
    pose: bool,
    position_weight: f64,
    orientation_weight: f64,
    position_unit: f64,
    orientation_unit: f64,
}

/// The parts of a loss, as scalar tensors.
#[derive(Debug, Clone)]
pub struct LossParts {
    /// Behaviour cloning: the mean squared error of the normalised increments.
    pub bc: Tensor,
    /// Weighted position + orientation terms (zero when the pose loss is off).
    pub pose: Tensor,
    /// `bc + pose`.
    pub total: Tensor,
}

impl Loss {
    /// The loss of `cfg` (pose loss on or off, its weights and units) with the
    /// dataset's forward kinematics `fk` and action normalisation `action`
    /// (to de-normalise predicted increments).
    pub fn new(cfg: &TrainConfig, fk: TensorFk, action: &FeatureNorm) -> Self {
        Self {
            fk,
            action_mean: action.mean.clone(),
            action_std: action.std.clone(),
            pose: cfg.pose_loss,
            position_weight: cfg.position_weight,
            orientation_weight: cfg.orientation_weight,
            position_unit: cfg.position_unit_m,
            orientation_unit: cfg.orientation_unit_rad,
        }
    }

    /// Behaviour cloning: MSE on normalised increments.
    pub fn bc(&self, pred: &Tensor, batch: &Batch) -> Result<Tensor> {
        candle_nn::loss::mse(pred, &batch.action_norm)
    }

    /// De-normalised joint increments (rad) of a prediction.
    pub fn increments(&self, pred: &Tensor) -> Result<Tensor> {
        let c =
            |v: &[f32]| Tensor::from_slice(v, (1, 6), &Device::Cpu)?.to_dtype(pred.dtype())?.to_device(pred.device());
        pred.broadcast_mul(&c(&self.action_std)?)?.broadcast_add(&c(&self.action_mean)?)
    }

    /// Weighted pose error of the pose reached by `q + increment(pred)`.
    pub fn pose(&self, pred: &Tensor, batch: &Batch) -> Result<Tensor> {
        let reached = self.fk.tcp(&(&batch.q + self.increments(pred)?)?)?;
        let expert = self.fk.tcp(&(&batch.q + &batch.action)?.detach())?;
        let n = pred.dim(0)? as f64;
        let dp = (reached.position - expert.position.detach())?.sqr()?.sum_all()?;
        let dr = (reached.rotation - expert.rotation.detach())?.sqr()?.sum_all()?;
        let pos = (dp * (self.position_weight / (n * self.position_unit * self.position_unit)))?;
        let ori = (dr * (self.orientation_weight / (2.0 * n * self.orientation_unit * self.orientation_unit)))?;
        pos + ori
    }

    /// BC plus (if enabled) the pose loss.
    pub fn parts(&self, pred: &Tensor, batch: &Batch) -> Result<LossParts> {
        let bc = self.bc(pred, batch)?;
        let pose = if self.pose { self.pose(pred, batch)? } else { bc.zeros_like()? };
        let total = (&bc + &pose)?;
        Ok(LossParts { bc, pose, total })
    }
}
