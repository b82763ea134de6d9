//! A run folder and its checkpoints: a run's state after each epoch, as two
//! files per epoch.
//!
//! `checkpoint-EEEE.safetensors` holds the policy's parameters (`policy.NAME`)
//! and Adam's moments (`adam.m.NAME`, `adam.v.NAME`); `checkpoint-EEEE.json`,
//! the sidecar, holds everything else ([`CheckpointMeta`]: config, seed,
//! dataset, input layout, metrics so far, Adam's state ([`AdamState`]), the
//! tensors file's SHA-256). The sidecar is written last, so a checkpoint exists
//! once its sidecar does.
//!
//! A [`RunDir`] is the one way in: training writes checkpoints
//! ([`RunDir::save`]); `--resume`, evaluation, tuning and the plots find
//! ([`RunDir::latest`], [`RunDir::choose`]) and open ([`RunDir::open`]) them —
//! the sidecar read once — and load the tensors ([`Checkpoint::load`]); all of
//! them refuse a checkpoint whose inputs this trainer cannot feed through the
//! one check, [`Checkpoint::check_inputs`].
//!
//! ```no_run
//! use bricklay_trainer::RunDir;
//! let run = RunDir::new("runs/demo");
//! let checkpoint = run.open(run.choose(None)?)?;
//! checkpoint.check_inputs(None)?;
//! println!("epoch {} of seed {}", checkpoint.meta.epoch, checkpoint.meta.seed);
//! # Ok::<(), anyhow::Error>(())
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::checksums;
use candle_core::{DType, Device, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::config::{TaskSampling, TrainConfig};
use crate::inputs::{input_scaling_name, INPUT_SCALING, LOW_DIM};
use crate::maml::Adam;
use crate::model::Policy;
use bricklay_schema::files::{write_atomic, Temporary};

/// One row of `metrics.csv`. In a checkpoint's JSON sidecar a loss that is not
/// finite (a diverged run) is written as `null` (JSON has no NaN) and read back
/// as NaN, so such a checkpoint still loads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// The epoch (1-based: epochs completed when the row was written).
    pub epoch: usize,
    /// Mean over meta-steps of the meta-objective (query BC + pose after adaptation).
    #[serde(deserialize_with = "null_as_nan")]
    pub meta_loss: f32,
    /// Mean support BC loss before adaptation.
    #[serde(deserialize_with = "null_as_nan")]
    pub support_loss: f32,
    /// Mean query BC loss after adaptation.
    #[serde(deserialize_with = "null_as_nan")]
    pub query_loss: f32,
    /// Mean validation query loss (BC + pose) after adaptation on the validation support sets.
    #[serde(deserialize_with = "null_as_nan")]
    pub val_query_loss: f32,
    /// The same validation query loss at the parameters before adaptation (the
    /// inner loop's effect is the difference; equal to `val_query_loss` for
    /// multi-task BC; NaN in checkpoints written before the field).
    #[serde(default = "not_recorded", deserialize_with = "null_as_nan")]
    pub val_query_loss_unadapted: f32,
    /// Mean global L2 norm of the meta-gradient before clipping.
    #[serde(default, deserialize_with = "null_as_nan")]
    pub meta_grad_norm: f32,
    /// Wall-clock seconds per meta-step (not stored in checkpoints: it varies run to run).
    #[serde(skip)]
    pub seconds_per_step: f64,
}

fn not_recorded() -> f32 {
    f32::NAN
}

fn scaling_before_the_field() -> u32 {
    1
}

/// A number, or `null` (what serde_json writes for NaN and ±∞) as NaN.
fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f32, D::Error> {
    Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NAN))
}

/// The JSON sidecar of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Always `"bricklay-trainer checkpoint"`.
    pub format: String,
    /// The version of this format (1).
    pub format_version: u32,
    /// The version of the trainer crate that wrote it.
    pub trainer_version: String,
    /// Epochs completed (the `EEEE` of the file names).
    pub epoch: usize,
    /// The run's training seed.
    pub seed: u64,
    /// The thread count candle reports when it was written (`RAYON_NUM_THREADS`,
    /// else the machine's); recorded only: the tensors do not depend on it.
    pub threads: usize,
    /// The run's full config.
    pub config: TrainConfig,
    /// The content hash of the dataset it was trained on.
    pub dataset_content_hash: String,
    /// The publisher's `dataset_version` (semver) of that dataset.
    pub dataset_version: String,
    /// The dataset's `schema_version` (what its features mean).
    pub dataset_schema_version: u64,
    /// Width of the low-dimensional input the policy was trained on.
    pub low_dim: usize,
    /// How those inputs were scaled ([`crate::inputs::INPUT_SCALING`]); 1 in
    /// checkpoints from before the field.
    #[serde(default = "scaling_before_the_field")]
    pub input_scaling: u32,
    /// Width (pixels) of the images the policy was trained on (after `image_downscale`).
    pub image_width: usize,
    /// Height (pixels) of those images.
    pub image_height: usize,
    /// Number of scalar parameters of the policy.
    pub parameters: usize,
    /// The meta-batch size that ran: `config.meta_batch`, or the number of
    /// train tasks where that is smaller (absent in checkpoints from before the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub meta_batch_used: Option<usize>,
    /// Adam's hyper-parameters and step count (its moments are in the tensors file).
    pub optimiser: AdamState,
    /// Every epoch's metrics so far, epoch 1 first (`seconds_per_step` is
    /// not stored: it reads back as 0).
    pub metrics: Vec<EpochMetrics>,
    /// The tensors file beside this one.
    pub tensors: String,
    /// The SHA-256 of the tensors file, checked whenever it is loaded (a
    /// sidecar without it is refused).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tensors_sha256: Option<String>,
}

/// Adam's state in a sidecar: its hyper-parameters and the updates taken (its
/// moments are tensors, in the tensors file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// Always `"adam"`.
    pub kind: String,
    /// Learning rate.
    pub lr: f64,
    /// Decay rate of the first moment.
    pub beta1: f64,
    /// Decay rate of the second moment.
    pub beta2: f64,
    /// Added to the denominator.
    pub eps: f64,
    /// Updates taken so far (0 in checkpoints from before the field).
    #[serde(default)]
    pub step: u64,
}

impl AdamState {
    /// The state of `adam` (without its moments).
    pub fn of(adam: &Adam) -> Self {
        Self { kind: "adam".into(), lr: adam.lr, beta1: adam.beta1, beta2: adam.beta2, eps: adam.eps, step: adam.step }
    }
}

/// A checkpoint's tensors: the policy's parameters and Adam's moments, each
/// in [`Policy::params`] order.
#[derive(Debug, Clone)]
pub struct Parameters {
    /// The policy's parameters.
    pub policy: Vec<Tensor>,
    /// Adam's first moments.
    pub adam_m: Vec<Tensor>,
    /// Adam's second moments.
    pub adam_v: Vec<Tensor>,
}

/// A run folder (`trainer train --out`): its checkpoints, metrics and plots.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// The run folder at `path` (nothing is read yet).
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The checkpoint files of epoch `epoch`: tensors and sidecar.
    pub fn files(&self, epoch: usize) -> (PathBuf, PathBuf) {
        let at = |ext: &str| self.path.join(format!("checkpoint-{epoch:04}.{ext}"));
        (at("safetensors"), at("json"))
    }

    /// The epochs of its checkpoints, in order.
    pub fn epochs(&self) -> Vec<usize> {
        let mut epochs: Vec<usize> = std::fs::read_dir(&self.path)
            .into_iter()
            .flatten()
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                name.strip_prefix("checkpoint-")?.strip_suffix(".json")?.parse().ok()
            })
            .collect();
        epochs.sort_unstable();
        epochs
    }

    /// The epoch of its last checkpoint, if any.
    pub fn latest(&self) -> Option<usize> {
        self.epochs().last().copied()
    }

    /// `epoch` if it has that checkpoint, else (for `None`) its last one; the
    /// error names the folder and lists the epochs there are.
    pub fn choose(&self, epoch: Option<usize>) -> Result<usize> {
        let epochs = self.epochs();
        let Some(epoch) = epoch else {
            return epochs.last().copied().with_context(|| format!("{}: no checkpoint in it", self.path.display()));
        };
        if epochs.contains(&epoch) {
            return Ok(epoch);
        }
        let there: Vec<String> = epochs.iter().map(usize::to_string).collect();
        bail!(
            "--epoch {epoch}: {} has no checkpoint of that epoch (allowed: {})",
            self.path.display(),
            if there.is_empty() { "none: the folder holds no checkpoint".into() } else { there.join(", ") }
        )
    }

    /// Read the sidecar of epoch `epoch` (once: [`Checkpoint::load`] checks
    /// the tensors against the text read here).
    pub fn open(&self, epoch: usize) -> Result<Checkpoint> {
        let (tensors, sidecar) = self.files(epoch);
        let text = bricklay_schema::bounded::read_regular_text(&sidecar, MAX_SIDECAR_BYTES)?;
        let value: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", sidecar.display()))?;
        // Checkpoints from before class-balanced meta-batches were trained with all
        // tasks shuffled together (a missing key would read as today's default).
        let before_sampling = value.get("config").is_some_and(|c| c.get("task_sampling").is_none());
        let mut meta: CheckpointMeta =
            serde_json::from_value(value).with_context(|| format!("parsing {}", sidecar.display()))?;
        if before_sampling {
            meta.config.task_sampling = TaskSampling::Shuffled;
        }
        Ok(Checkpoint { meta, tensors, sidecar, text })
    }

    /// Write the checkpoint of epoch `epoch`: the policy's parameters `vars` and
    /// Adam's moments into the tensors file, then `meta` (with the tensors file's
    /// name and SHA-256) into the sidecar, which marks the checkpoint as there;
    /// each under a temporary name until complete. Returns the sidecar's path.
    pub fn save(
        &self,
        epoch: usize,
        policy: &Policy,
        vars: &[Var],
        adam: &Adam,
        meta: &CheckpointMeta,
    ) -> Result<PathBuf> {
        let (tensors, sidecar) = self.files(epoch);
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for (i, (name, _)) in policy.params.iter().enumerate() {
            map.insert(format!("policy.{name}"), vars[i].as_tensor().detach());
            map.insert(format!("adam.m.{name}"), adam.m[i].clone());
            map.insert(format!("adam.v.{name}"), adam.v[i].clone());
        }
        let meta = CheckpointMeta {
            tensors: tensors.file_name().unwrap_or_default().to_string_lossy().into_owned(),
            tensors_sha256: None,
            ..meta.clone()
        };
        // The tensors file carries the hash of the sidecar's identity, so that an
        // edited sidecar (config, seed, protocol, dataset) is refused on load.
        let identity = sidecar_identity(&(serde_json::to_string_pretty(&meta)? + "\n"))?;
        map.insert(SIDECAR_BINDING.into(), Tensor::from_vec(identity.into_bytes(), 64, &Device::Cpu)?);
        let tmp = Temporary::beside(&tensors);
        candle_core::safetensors::save(&map, tmp.path())
            .with_context(|| format!("writing {}", tmp.path().display()))?;
        let hash = checksums::sha256_file(tmp.path()).with_context(|| format!("reading {}", tmp.path().display()))?;
        tmp.commit(&tensors)?;
        let meta = CheckpointMeta { tensors_sha256: Some(hash), ..meta };
        write_atomic(&sidecar, serde_json::to_string_pretty(&meta)? + "\n")?;
        Ok(sidecar)
    }
}

/// One checkpoint of a run, its sidecar read ([`RunDir::open`]).
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// What the sidecar says.
    pub meta: CheckpointMeta,
    /// The tensors file.
    pub tensors: PathBuf,
    /// The sidecar.
    pub sidecar: PathBuf,
    /// The sidecar's text as read.
    text: String,
}

impl Checkpoint {
    /// The one compatibility check of a checkpoint's inputs, used by `--resume`,
    /// evaluation and tuning: the low-dimensional input width and its scaling must
    /// be this trainer's, and, where the caller knows the images it will feed
    /// (`images`: width × height), the image size too. The error names the
    /// sidecar and the epoch, both values and what to do.
    pub fn check_inputs(&self, images: Option<(usize, usize)>) -> Result<()> {
        let meta = &self.meta;
        let which = format!("{} (checkpoint {})", self.sidecar.display(), meta.epoch);
        if meta.low_dim != LOW_DIM {
            bail!(
                "{which}: the policy was trained on {} low-dimensional inputs, this trainer has {LOW_DIM} (it was \
                 trained by another trainer version: use that version, or train again)",
                meta.low_dim
            );
        }
        if meta.input_scaling != INPUT_SCALING {
            bail!(
                "{which}: the low-dimensional inputs were scaled with input_scaling {} ({}); this trainer uses {} \
                 ({}): use the trainer version that trained it, or train again",
                meta.input_scaling,
                input_scaling_name(meta.input_scaling),
                INPUT_SCALING,
                input_scaling_name(INPUT_SCALING)
            );
        }
        if let Some((w, h)) = images {
            if (meta.image_width, meta.image_height) != (w, h) {
                bail!(
                    "{which}: the policy was trained on {}×{} images; the dataset gives {w}×{h} at image_downscale {}",
                    meta.image_width,
                    meta.image_height,
                    meta.config.image_downscale
                );
            }
        }
        Ok(())
    }

    /// Load its tensors for `policy` onto `device`. The tensors file must have
    /// the SHA-256 its sidecar records and carry the hash of the sidecar's
    /// identity, and every tensor must have the policy's shape and be finite.
    pub fn load(&self, policy: &Policy, device: &Device) -> Result<Parameters> {
        let map = self.verified_tensors(device)?;
        let tensors = &self.tensors;
        let get = |key: String, shape: &[usize]| -> Result<Tensor> {
            let t = map.get(&key).with_context(|| format!("{}: no tensor `{key}`", tensors.display()))?;
            if t.dims() != shape {
                bail!("{}: `{key}` has shape {:?}, the policy needs {shape:?}", tensors.display(), t.dims());
            }
            if let Some(bad) = first_non_finite(t)? {
                bail!(
                    "{}: tensor `{key}` holds a non-finite value ({bad}): the checkpoint is unusable (use an \
                     earlier epoch's)",
                    tensors.display()
                );
            }
            Ok(t.clone())
        };
        let mut out = Parameters { policy: Vec::new(), adam_m: Vec::new(), adam_v: Vec::new() };
        for (name, shape) in &policy.params {
            out.policy.push(get(format!("policy.{name}"), shape)?);
            out.adam_m.push(get(format!("adam.m.{name}"), shape)?);
            out.adam_v.push(get(format!("adam.v.{name}"), shape)?);
        }
        Ok(out)
    }

    /// The tensors file, read and checked against the sidecar: its SHA-256 and
    /// the sidecar identity it is bound to.
    fn verified_tensors(&self, device: &Device) -> Result<HashMap<String, Tensor>> {
        let (tensors, sidecar) = (&self.tensors, &self.sidecar);
        let bytes = bricklay_schema::bounded::read_regular(tensors, bricklay_schema::bounded::MAX_VIDEO_BYTES)?;
        let Some(listed) = &self.meta.tensors_sha256 else {
            bail!(
                "{}: records no `tensors_sha256`, so {} cannot be verified and is not loaded (use a checkpoint \
                 written by this trainer, or train again)",
                sidecar.display(),
                tensors.display()
            );
        };
        let found = checksums::sha256_bytes(&bytes);
        if &found != listed {
            bail!(
                "{}: SHA-256 {found} differs from {listed} recorded in {} (the checkpoint is damaged: use \
                 another epoch's, or train again)",
                tensors.display(),
                sidecar.display()
            );
        }
        let map = candle_core::safetensors::load_buffer(&bytes, device)
            .with_context(|| format!("reading {}", tensors.display()))?;
        let bound = match map.get(SIDECAR_BINDING) {
            Some(t) => String::from_utf8(t.to_vec1::<u8>()?).unwrap_or_default(),
            None => bail!(
                "{}: carries no `{SIDECAR_BINDING}` (written before checkpoints were bound to their sidecars): train \
                 again",
                tensors.display()
            ),
        };
        if bound != sidecar_identity(&self.text)? {
            bail!(
                "{}: its config, seed, dataset or protocol are not those {} was trained with (the sidecar was \
                 edited after training); restore it, or train again",
                sidecar.display(),
                tensors.display()
            );
        }
        Ok(map)
    }
}

/// The tensor that binds a tensors file to its sidecar: the SHA-256 (64 hex
/// digits, as bytes) of [`sidecar_identity`].
pub const SIDECAR_BINDING: &str = "bricklay.sidecar_sha256";

/// The largest sidecar read (a 60-epoch run's is tens of kB).
const MAX_SIDECAR_BYTES: u64 = 16 << 20;

/// The SHA-256 of what a sidecar says the checkpoint is: every field but the
/// thread count and the tensors file's own hash, as the JSON
/// text parsed and written again (so that the hash is that of the values a
/// reader sees, whatever the formatting).
pub fn sidecar_identity(sidecar_text: &str) -> Result<String> {
    let mut v: serde_json::Value = serde_json::from_str(sidecar_text)?;
    if let Some(o) = v.as_object_mut() {
        for key in ["threads", "tensors_sha256"] {
            o.remove(key);
        }
    }
    Ok(checksums::sha256_bytes(serde_json::to_string(&v)?.as_bytes()))
}

/// The first NaN or infinite value of a tensor, if any.
pub(crate) fn first_non_finite(t: &Tensor) -> Result<Option<f32>> {
    let v = t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?;
    Ok(v.into_iter().find(|x| !x.is_finite()))
}
