//! Run configuration: every hyper-parameter of a training run, its default
//! (Table 1 of the paper where the paper gives one) and its allowed range.
//!
//! A config is read from TOML ([`TrainConfig::from_toml`]); unknown keys are
//! refused, missing keys take their defaults. [`TrainConfig::validate`] checks
//! every value before anything is trained and names the field, the value and the
//! allowed range of the first one that is out of range.

use bricklay_schema::DesignClass;
use serde::{Deserialize, Serialize};

/// Activation of the conv and hidden layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(0, x)` (the default).
    Relu,
    /// Smooth; useful where second derivatives matter (tests of second-order MAML).
    Tanh,
}

/// The training algorithm (defined with the reports that record it).
pub use bricklay_eval_report::report::Mode;

/// The largest config (or search-space, or tune manifest) file read (a config is a few hundred bytes).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// How the train tasks of an epoch are dealt into meta-batches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskSampling {
    /// Each design class's train tasks shuffled, then dealt so that every
    /// meta-batch holds one task of every class (its other places from the
    /// classes with most tasks left; [`crate::train::epoch_order`]) — the
    /// paper's meta-batches sampled "uniformly across five design classes".
    ClassBalanced,
    /// All train tasks shuffled together, whatever their class (the trainer's
    /// behaviour before class balancing, and of checkpoints written before it).
    Shuffled,
}

/// Which low-dimensional inputs the policy sees (the image always).
///
/// The design reaches a policy through the wall parameters, the target pose
/// and the target seen from the TCP; a protocol that tests whether the design
/// is learnt *from the shots* takes them away. A removed input is held at 0
/// (its standardised mean) in training and in every rollout: the network's
/// shapes stay the same, and the value carries no information.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyInputs {
    /// Everything: wall parameters, target pose, own TCP pose, target seen from
    /// the TCP, joint state, gripper.
    All,
    /// Without the wall parameters and the target seen from the TCP; the target
    /// pose (where this brick goes) stays.
    NoDesignParams,
    /// Without the wall parameters, the target pose and the target seen from
    /// the TCP: the design (and the brick's goal) reaches the policy only
    /// through its images and the adaptation on the shots.
    NoDesign,
}

impl PolicyInputs {
    /// Every input protocol (which segments each removes: the table in
    /// [`crate::inputs::SEGMENTS`]).
    pub const ALL: [PolicyInputs; 3] = [PolicyInputs::All, PolicyInputs::NoDesignParams, PolicyInputs::NoDesign];

    /// The name used in configs, on the command line (`--policy-inputs`) and
    /// in protocols (`all`, `no-design-params`, `no-design`).
    pub fn as_str(self) -> &'static str {
        match self {
            PolicyInputs::All => "all",
            PolicyInputs::NoDesignParams => "no-design-params",
            PolicyInputs::NoDesign => "no-design",
        }
    }
}

/// What the policy sees while its gripper is open (before the grasp), on top
/// of [`PolicyInputs`]. Every demonstration's pick is the same motion (from the
/// same start, straight down to the same feeder), but a policy that sees the
/// design and the brick's target there can let them bend its descent on an
/// unseen wall; these take them away until the gripper closes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PickInputs {
    /// The same inputs as after the grasp.
    #[default]
    All,
    /// The wall parameters, the target pose and the target seen from the TCP
    /// are held at 0 while the gripper is open.
    NoDesign,
    /// Those, and the image features too: the pick sees the TCP pose, the
    /// joints and the gripper only.
    StateOnly,
}

impl PickInputs {
    /// The name used in configs and protocols (`all`, `no-design`, `state-only`).
    pub fn as_str(self) -> &'static str {
        match self {
            PickInputs::All => "all",
            PickInputs::NoDesign => "no-design",
            PickInputs::StateOnly => "state-only",
        }
    }
}

/// Which parameters the inner loop adapts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InnerParams {
    /// Every parameter (MAML).
    #[default]
    All,
    /// The two fully connected layers after the conv trunk only; the trunk
    /// is meta-learnt in the outer loop alone (ANIL, Raghu et al., ICLR 2020).
    Head,
}

impl InnerParams {
    /// The name used in configs (`all`, `head`).
    pub fn as_str(self) -> &'static str {
        match self {
            InnerParams::All => "all",
            InnerParams::Head => "head",
        }
    }
}

/// Where the normaliser's means and standard deviations come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NormaliserStats {
    /// The dataset's `meta/stats.json`: every episode, validation, test and a
    /// held-out class included (distribution statistics only; the behaviour of
    /// checkpoints written before this choice existed).
    #[default]
    Dataset,
    /// Computed from the frames of the run's training partition alone (its
    /// train tasks, a held-out class excluded), so that no statistic of a
    /// validation, test or held-out task reaches the policy.
    TrainPartition,
}

impl NormaliserStats {
    /// The name used in configs and protocols (`dataset`, `train-partition`).
    pub fn as_str(self) -> &'static str {
        match self {
            NormaliserStats::Dataset => "dataset",
            NormaliserStats::TrainPartition => "train-partition",
        }
    }
}

/// Sizes of the policy network (paper §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Output channels of the four conv layers.
    pub channels: [usize; 4],
    /// Kernel sizes of the four conv layers (odd; padding keeps them centred).
    pub kernels: [usize; 4],
    /// Reduction ratio of the Squeeze-and-Excitation block after conv 1.
    pub se_reduction: usize,
    /// Kernel size of the spatial-attention conv after conv 2 (odd).
    pub attention_kernel: usize,
    /// Width of the first fully connected layer (the second outputs the 6 joint increments).
    pub hidden: usize,
    /// Activation of the conv layers and the hidden fully connected layer.
    pub activation: Activation,
    /// The low-dimensional inputs the policy sees.
    pub inputs: PolicyInputs,
    /// What it sees while the gripper is open (default: the same).
    pub pick_inputs: PickInputs,
    /// Width of the bias transformation (Finn, Yu et al. 2017, one-shot
    /// visual imitation): a learnt vector, initialised to 0, concatenated to
    /// fc1's input and adapted in the inner loop with the rest, a direct
    /// channel through which a gradient step on the shots conditions the
    /// policy. 0 (the default): none.
    pub bias_transformation: usize,
    /// `mode = "contextual"`: the width of the context vector the shots are
    /// encoded into (a linear map of the mean over the shots' frames of the
    /// inputs the policy sees and the expert's normalised increments),
    /// concatenated to fc1's input. 0 for the other modes.
    pub context: usize,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            channels: [16, 32, 32, 32],
            kernels: [5, 3, 3, 3],
            se_reduction: 4,
            attention_kernel: 7,
            hidden: 128,
            activation: Activation::Relu,
            inputs: PolicyInputs::All,
            pick_inputs: PickInputs::All,
            bias_transformation: 0,
            context: 0,
        }
    }
}

/// Everything that determines a training run (with the dataset, the seed and the
/// thread count).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The training algorithm: MAML (the default) or multi-task BC.
    pub mode: Mode,
    /// Passes over the train tasks (each pass is split into meta-batches).
    pub epochs: usize,
    /// Tasks per meta-step (Table 1: 7, searched over 3–8).
    pub meta_batch: usize,
    /// Support trajectories per task (5-shot).
    pub support: usize,
    /// Query trajectories per task, disjoint from the support ones.
    pub query: usize,
    /// Frames sampled from each trajectory per meta-step (all of them if the
    /// trajectory is shorter).
    pub frames_per_trajectory: usize,
    /// Inner-loop SGD steps (Table 1: 1, searched over 1–5).
    pub inner_steps: usize,
    /// Inner-loop learning rate (Table 1: 0.0011).
    pub inner_lr: f64,
    /// Outer-loop Adam learning rate (Table 1: 0.00078).
    pub outer_lr: f64,
    /// First-order MAML (inner gradients detached). `false`: second order.
    pub first_order: bool,
    /// The parameters the inner loop adapts (default: all of them).
    pub inner_params: InnerParams,
    /// Add the pose loss to the behaviour-cloning loss of the query set.
    pub pose_loss: bool,
    /// Weight of the TCP position error (Table 1: 1.482).
    pub position_weight: f64,
    /// Weight of the TCP orientation error (Table 1: 1.054).
    pub orientation_weight: f64,
    /// The position error is measured in units of this many metres (squared).
    /// The paper gives weights but no units; 0.1 m makes the pose loss of an
    /// untrained policy about as large as its BC loss.
    pub position_unit_m: f64,
    /// The orientation error is measured in units of this many radians (squared).
    pub orientation_unit_rad: f64,
    /// Images are the dataset's frames box-downscaled by this integer factor.
    pub image_downscale: usize,
    /// Standard deviation (rad) of the joint-state perturbation of training
    /// frames, whose labels lead back to the expert's path (0: off; see
    /// `data::StateNoise`).
    pub state_noise_rad: f64,
    /// The fraction of training frames perturbed.
    pub state_noise_fraction: f64,
    /// Gradients (each inner-loop step's and the meta-gradient) whose global
    /// L2 norm is larger are scaled down to it (0: no clipping).
    pub max_grad_norm: f64,
    /// How an epoch's train tasks are dealt into meta-batches.
    pub task_sampling: TaskSampling,
    /// A design class held out of training and validation: the run trains and
    /// validates on the other four classes, and `eval --split test` evaluates
    /// on every task of this one (whatever its split in the dataset). None: the
    /// dataset's own partitions.
    pub holdout_class: Option<DesignClass>,
    /// Where the normaliser's statistics come from (default: the dataset's
    /// `meta/stats.json`).
    pub normaliser_stats: NormaliserStats,
    /// The policy network's sizes and inputs (the `[policy]` table).
    pub policy: PolicyConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Maml,
            epochs: 60,
            meta_batch: 7,
            support: 5,
            query: 5,
            frames_per_trajectory: 8,
            inner_steps: 1,
            inner_lr: 0.0011,
            outer_lr: 0.00078,
            first_order: true,
            inner_params: InnerParams::All,
            pose_loss: true,
            position_weight: 1.482,
            orientation_weight: 1.054,
            position_unit_m: 0.1,
            orientation_unit_rad: 0.1,
            image_downscale: 1,
            state_noise_rad: 0.05,
            state_noise_fraction: 1.0,
            max_grad_norm: 2.0,
            task_sampling: TaskSampling::ClassBalanced,
            holdout_class: None,
            normaliser_stats: NormaliserStats::Dataset,
            policy: PolicyConfig::default(),
        }
    }
}

/// A config or input value outside what the trainer accepts: the workspace's
/// one config-error type, shared with the generator.
pub use bricklay_schema::ConfigError;

fn int(field: &str, v: usize, lo: usize, hi: usize) -> Result<(), ConfigError> {
    if v < lo || v > hi {
        return Err(ConfigError::new(field, v, format!("{lo} ..= {hi}")));
    }
    Ok(())
}

fn float(field: &str, v: f64, lo_open: f64, hi: f64) -> Result<(), ConfigError> {
    if !(v.is_finite() && v > lo_open && v <= hi) {
        return Err(ConfigError::new(field, v, format!("greater than {lo_open} and at most {hi}")));
    }
    Ok(())
}

fn closed(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if !(v.is_finite() && (lo..=hi).contains(&v)) {
        return Err(ConfigError::new(field, v, format!("{lo} ..= {hi}")));
    }
    Ok(())
}

fn odd(field: &str, v: usize, hi: usize) -> Result<(), ConfigError> {
    if v.is_multiple_of(2) || v > hi {
        return Err(ConfigError::new(field, v, format!("an odd number 1 ..= {hi}")));
    }
    Ok(())
}

impl TrainConfig {
    /// Parse a TOML config; missing keys take their defaults, unknown keys are refused.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    /// The evaluation protocol, for messages and reports: the held-out class
    /// and the policy's inputs.
    pub fn protocol(&self) -> String {
        let mut p = format!(
            "holdout_class = {}, policy.inputs = {}",
            self.holdout_class.map_or("none", |c| c.as_str()),
            self.policy.inputs.as_str()
        );
        if self.policy.pick_inputs != PickInputs::All {
            p += &format!(", policy.pick_inputs = {}", self.policy.pick_inputs.as_str());
        }
        if self.normaliser_stats != NormaliserStats::Dataset {
            p += &format!(", normaliser_stats = {}", self.normaliser_stats.as_str());
        }
        p
    }

    /// The config as TOML, every field written (what [`Self::from_toml`] reads back).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config serialises")
    }

    /// Check every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        int("epochs", self.epochs, 1, 100_000)?;
        int("meta_batch", self.meta_batch, 1, 256)?;
        int("support", self.support, 1, 100)?;
        int("query", self.query, 1, 100)?;
        int("frames_per_trajectory", self.frames_per_trajectory, 1, 10_000)?;
        if self.mode == Mode::Maml {
            int("inner_steps", self.inner_steps, 1, 20)?;
        }
        float("inner_lr", self.inner_lr, 0.0, 1.0)?;
        float("outer_lr", self.outer_lr, 0.0, 1.0)?;
        closed("position_weight", self.position_weight, 0.0, 100.0)?;
        closed("orientation_weight", self.orientation_weight, 0.0, 100.0)?;
        float("position_unit_m", self.position_unit_m, 0.0, 10.0)?;
        float("orientation_unit_rad", self.orientation_unit_rad, 0.0, 10.0)?;
        int("image_downscale", self.image_downscale, 1, 16)?;
        closed("state_noise_rad", self.state_noise_rad, 0.0, 0.5)?;
        closed("state_noise_fraction", self.state_noise_fraction, 0.0, 1.0)?;
        closed("max_grad_norm", self.max_grad_norm, 0.0, 1e6)?;
        let p = &self.policy;
        for (i, &c) in p.channels.iter().enumerate() {
            int(&format!("policy.channels[{i}]"), c, 1, 1024)?;
        }
        for (i, &k) in p.kernels.iter().enumerate() {
            odd(&format!("policy.kernels[{i}]"), k, 15)?;
        }
        int("policy.se_reduction", p.se_reduction, 1, p.channels[0])?;
        odd("policy.attention_kernel", p.attention_kernel, 15)?;
        int("policy.hidden", p.hidden, 1, 65_536)?;
        int("policy.bias_transformation", p.bias_transformation, 0, 1024)?;
        match self.mode {
            Mode::Contextual => {
                int("policy.context", p.context, 1, 1024)?;
                if p.bias_transformation > 0 {
                    return Err(ConfigError::new(
                        "policy.bias_transformation",
                        p.bias_transformation,
                        "0 with mode = \"contextual\" (the context takes its place)",
                    ));
                }
            }
            _ if p.context > 0 => {
                return Err(ConfigError::new("policy.context", p.context, "0 unless mode = \"contextual\""));
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table_1_and_valid() {
        let c = TrainConfig::default();
        assert_eq!((c.epochs, c.meta_batch, c.inner_steps, c.support, c.query), (60, 7, 1, 5, 5));
        assert_eq!((c.inner_lr, c.outer_lr, c.first_order), (0.0011, 0.00078, true));
        assert_eq!((c.position_weight, c.orientation_weight), (1.482, 1.054));
        c.validate().unwrap();
        assert_eq!(TrainConfig::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn out_of_range_values_name_field_value_and_range() {
        let c = TrainConfig::from_toml("inner_lr = 5.0\n[policy]\nhidden = 8\n").unwrap();
        assert_eq!(c.policy.hidden, 8);
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "inner_lr");
        let msg = e.to_string();
        assert!(msg.contains("inner_lr") && msg.contains('5') && msg.contains("at most 1"), "{msg}");
        let mut c = TrainConfig::default();
        c.policy.kernels[1] = 4;
        assert_eq!(c.validate().unwrap_err().field, "policy.kernels[1]");
        assert!(TrainConfig::from_toml("no_such_key = 1").unwrap_err().contains("no_such_key"));
        // A loss weight may be 0 (that loss off), not negative; the range reads plainly.
        let c = TrainConfig { position_weight: -0.5, ..TrainConfig::default() };
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`position_weight` = -0.5 is out of range (allowed: 0 ..= 100)"
        );
        TrainConfig { orientation_weight: 0.0, ..TrainConfig::default() }.validate().unwrap();
    }
}
