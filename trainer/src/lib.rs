//! # bricklay-trainer — meta-imitation learning of bricklaying policies
//!
//! Reads a bricklay dataset (only through `bricklay-schema`) and meta-trains the
//! paper's policy with MAML, behaviour cloning in the inner loop, in candle.
//!
//! * [`inputs`]: the policy's low-dimensional input as one table of segments
//!   (name, width, source, scaling, the protocols that remove it) and the
//!   normalisation from `meta/stats.json`.
//! * `data`: partitions from the tasks, the inputs of every frame, RGB-D frames as 4-channel `[0, 1]` images at the model's input size, and a
//!   decoded-frame cache keyed by the dataset's content hash.
//! * `model`: the policy — four conv layers, Squeeze-and-Excitation after the
//!   first, spatial attention after the second, two fully connected layers; the
//!   image features fused with wall parameters, TCP pose, target pose and joint
//!   state; output the next joint increment.
//!   Its CPU ops (fused conv, attention, the whole trunk) are the
//!   `bricklay-cpu-kernels` crate's.
//! * [`fk`]: differentiable OPW forward kinematics from the dataset's robot.
//! * [`loss`]: BC + weighted pose loss.
//! * [`maml`]: functional inner loop (first or second order), Adam, the
//!   multi-task BC baseline.
//! * [`rollout`]: open-loop and closed-loop rollouts with the gripper
//!   activation rule and the tolerance settings.
//! * `eval`: adaptation on held-out tasks, the baselines, scores; writes
//!   `eval.json`, `eval.md` and plots (their types, intervals, figures and the
//!   HTML page are `bricklay-eval-report`'s).
//! * `steplog`: `eval --log-steps`, every closed-loop step as the policy saw
//!   it (inputs, TCP, the brick in the tool frame, its increment) in a CSV.
//! * `strip`: frame strips of one closed-loop rollout per policy beside the
//!   recorded trial (`frames-*.png`, `frames.md`).
//! * [`wall`]: whole-wall assembly (`eval --mode wall`): each wall built brick
//!   by brick in closed loop, settled bricks kept; per-wall and aggregate scores.
//! * `run`: a run folder ([`RunDir`]) and its checkpoints (`.safetensors` +
//!   JSON sidecar): save, find, open once, load, and the one compatibility
//!   check of resume, eval and tune.
//! * [`train()`]: the run — metrics CSV, loss plot, a checkpoint per epoch,
//!   resume; [`train_with_data`] trains from a dataset
//!   already in memory.
//! * [`tune()`]: hyper-parameter search over Table 1's ranges
//!   ([`SearchSpace`]), scored on the validation partition.
//!
//! ```no_run
//! use bricklay_trainer::{train, TrainConfig, TrainOptions};
//! let summary = train(&TrainOptions {
//!     dataset: "datasets/sample".into(),
//!     out: "runs/demo".into(),
//!     config: TrainConfig { support: 1, query: 1, epochs: 3, ..TrainConfig::default() },
//!     seed: 0,
//!     resume: false,
//!     cache_dir: None,
//!     progress: true,
//!     cuda: false,
//! })?;
//! println!("{:?}", summary.metrics.last());
//! # Ok::<(), anyhow::Error>(())
//! ```
//!
//! Reproducibility: the same dataset, config and seed give byte-identical
//! checkpoints; the thread count (`RAYON_NUM_THREADS`) does not change them
//! (every parallel reduction is split and summed in an order fixed by the
//! shapes; tested for 1 and 3 threads).

#![deny(missing_docs)]

// The concepts a user names are re-exported here, each with this one path;
// the modules that hold them are private. The public modules are namespaces
// of their own (the input table, rollouts, kinematics, losses, the MAML step,
// whole walls, the stop flag, the process set-up, the benchmark).
pub mod bench;
mod config;
mod data;
mod eval;
pub mod fk;
pub mod inputs;
mod integrity;
pub mod loss;
pub mod maml;
mod model;
pub mod rollout;
mod run;
pub mod runtime;
mod steplog;
pub mod stop;
mod strip;
mod train;
mod tune;
pub mod wall;

pub use config::{
    Activation, ConfigError, InnerParams, Mode, NormaliserStats, PickInputs, PolicyConfig, PolicyInputs, TaskSampling,
    TrainConfig, MAX_CONFIG_BYTES,
};
pub use data::{open_checked, EpisodeData, StateNoise, TaskData, TrainingData, CHANNELS};
pub use eval::{evaluate, EvalOptions};
pub use model::{Policy, ACTION_DIM};
pub use run::{AdamState, Checkpoint, CheckpointMeta, EpochMetrics, Parameters, RunDir};
pub use train::{train, train_with_data, TrainOptions, TrainSummary};
pub use tune::{
    results_table, trial_dir, tune, SearchSpace, TrialParams, TrialResult, TuneOptions, TuneSummary, MAX_TRIALS,
};
