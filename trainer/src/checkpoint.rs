//! Checkpoints: a run's state after an epoch, as two files.
//!
//! `checkpoint-EEEE.safetensors` holds the policy's parameters (`policy.NAME`)
//! and Adam's moments (`adam.m.NAME`, `adam.v.NAME`); `checkpoint-EEEE.json`,
//! the sidecar, holds everything else ([`CheckpointMeta`]: config, seed,
//! dataset, input layout, metrics so far, the tensors file's SHA-256). The
//! sidecar is written last, so a checkpoint exists once its sidecar does.
//!
//! Training writes them ([`save`]); `--resume`, evaluation and tuning find
//! ([`last_checkpoint_epoch`]), read ([`read_checkpoint_meta`]) and load
//! ([`load_policy_params`]) them, and all three refuse a checkpoint whose
//! inputs this trainer cannot feed through the one check, [`check_inputs`].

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
    /// Mean global L2 norm of the meta-gradient before clipping.
    #[serde(default, deserialize_with = "null_as_nan")]
    pub meta_grad_norm: f32,
    /// Wall-clock seconds per meta-step (not stored in checkpoints: it varies run to run).
    #[serde(skip)]
    pub seconds_per_step: f64,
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
    pub optimiser: serde_json::Value,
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

/// The checkpoint files of epoch `epoch` in `run`.
pub fn checkpoint_paths(run: &Path, epoch: usize) -> (PathBuf, PathBuf) {
    (run.join(format!("checkpoint-{epoch:04}.safetensors")), run.join(format!("checkpoint-{epoch:04}.json")))
}

/// The epochs of the checkpoints in `run`, in order.
pub fn checkpoint_epochs(run: &Path) -> Vec<usize> {
    let mut epochs: Vec<usize> = std::fs::read_dir(run)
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

/// The epoch of the last checkpoint in `run`, if any.
pub fn last_checkpoint_epoch(run: &Path) -> Option<usize> {
    checkpoint_epochs(run).last().copied()
}

/// Epoch `epoch` of `run` if it has that checkpoint; the error lists the epochs there are.
pub fn existing_epoch(run: &Path, epoch: usize) -> Result<usize> {
    let epochs = checkpoint_epochs(run);
    if epochs.contains(&epoch) {
        return Ok(epoch);
    }
    let there: Vec<String> = epochs.iter().map(usize::to_string).collect();
    bail!(
        "--epoch {epoch}: {} has no checkpoint of that epoch (allowed: {})",
        run.display(),
        if there.is_empty() { "none: the folder holds no checkpoint".into() } else { there.join(", ") }
    )
}

/// The one compatibility check of a checkpoint's inputs, used by `--resume`,
/// evaluation and tuning: the low-dimensional input width and its scaling must
/// be this trainer's, and, where the caller knows the images it will feed
/// (`images`: width × height), the image size too. The error names `sidecar`
/// and the epoch, both values and what to do.
pub fn check_inputs(meta: &CheckpointMeta, sidecar: &Path, images: Option<(usize, usize)>) -> Result<()> {
    let which = format!("{} (checkpoint {})", sidecar.display(), meta.epoch);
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

/// Write the checkpoint of epoch `epoch`: the policy's parameters `vars` and
/// Adam's moments into the tensors file, then `meta` (with the tensors file's
/// SHA-256) into the sidecar, which marks the checkpoint as there; each under a
/// temporary name until complete. Returns the sidecar's path.
pub fn save(
    run: &Path,
    epoch: usize,
    policy: &Policy,
    vars: &[Var],
    adam: &Adam,
    meta: &CheckpointMeta,
) -> Result<PathBuf> {
    let (tensors, sidecar) = checkpoint_paths(run, epoch);
    let mut map: HashMap<String, Tensor> = HashMap::new();
    for (i, (name, _)) in policy.params.iter().enumerate() {
        map.insert(format!("policy.{name}"), vars[i].as_tensor().detach());
        map.insert(format!("adam.m.{name}"), adam.m[i].clone());
        map.insert(format!("adam.v.{name}"), adam.v[i].clone());
    }
    // The tensors file carries the hash of the sidecar's identity, so that an
    // edited sidecar (config, seed, protocol, dataset) is refused on load.
    let identity = sidecar_identity(&(serde_json::to_string_pretty(meta)? + "\n"))?;
    map.insert(SIDECAR_BINDING.into(), Tensor::from_vec(identity.into_bytes(), 64, &Device::Cpu)?);
    let tmp = Temporary::beside(&tensors);
    candle_core::safetensors::save(&map, tmp.path()).with_context(|| format!("writing {}", tmp.path().display()))?;
    let hash = checksums::sha256_file(tmp.path()).with_context(|| format!("reading {}", tmp.path().display()))?;
    tmp.commit(&tensors)?;
    let meta = CheckpointMeta { tensors_sha256: Some(hash), ..meta.clone() };
    write_atomic(&sidecar, serde_json::to_string_pretty(&meta)? + "\n")?;
    Ok(sidecar)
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

/// Read a checkpoint's sidecar.
pub fn read_checkpoint_meta(run: &Path, epoch: usize) -> Result<CheckpointMeta> {
    let (_, sidecar) = checkpoint_paths(run, epoch);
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
    Ok(meta)
}

/// Load a checkpoint's policy parameters, in [`Policy::params`] order, and
/// Adam's moments. The tensors file must have the SHA-256 its sidecar records
/// (a sidecar from before the field: a warning) and every tensor must be finite.
pub fn load_policy_params(
    run: &Path,
    epoch: usize,
    policy: &Policy,
    device: &Device,
) -> Result<(Vec<Tensor>, Vec<Tensor>, Vec<Tensor>)> {
    let (tensors, sidecar) = checkpoint_paths(run, epoch);
    let meta = read_checkpoint_meta(run, epoch)?;
    let bytes = bricklay_schema::bounded::read_regular(&tensors, bricklay_schema::bounded::MAX_VIDEO_BYTES)?;
    let Some(listed) = &meta.tensors_sha256 else {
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
    let sidecar_text = bricklay_schema::bounded::read_regular_text(&sidecar, MAX_SIDECAR_BYTES)?;
    let bound = match map.get(SIDECAR_BINDING) {
        Some(t) => String::from_utf8(t.to_vec1::<u8>()?).unwrap_or_default(),
        None => bail!(
            "{}: carries no `{SIDECAR_BINDING}` (written before checkpoints were bound to their sidecars): train again",
            tensors.display()
        ),
    };
    if bound != sidecar_identity(&sidecar_text)? {
        bail!(
            "{}: its config, seed, dataset or protocol are not those {} was trained with (the sidecar was \
             edited after training); restore it, or train again",
            sidecar.display(),
            tensors.display()
        );
    }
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
    let mut p = Vec::new();
    let mut m = Vec::new();
    let mut v = Vec::new();
    for (name, shape) in &policy.params {
        p.push(get(format!("policy.{name}"), shape)?);
        m.push(get(format!("adam.m.{name}"), shape)?);
        v.push(get(format!("adam.v.{name}"), shape)?);
    }
    Ok((p, m, v))
}

/// The first NaN or infinite value of a tensor, if any.
pub(crate) fn first_non_finite(t: &Tensor) -> Result<Option<f32>> {
    let v = t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?;
    Ok(v.into_iter().find(|x| !x.is_finite()))
}
