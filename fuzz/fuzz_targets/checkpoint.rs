//! The checkpoint loader behind `train --resume` and `eval`: a run folder's
//! sidecar (JSON) and tensors file (safetensors) give the policy's parameters
//! or an error, never a panic.
//!
//! The first input byte chooses what the rest is: 0, the sidecar's text
//! (`RunDir::open`); otherwise the tensors file, beside a sidecar that
//! records its SHA-256, so the bytes reach the safetensors parser and the name,
//! shape and finiteness checks of `Checkpoint::load`. The policy is the small
//! one of scripts/fuzz.sh's seed run (channels 2, hidden 4, SE reduction 2, 16 × 9 images).
#![no_main]
use bricklay_schema::checksums::sha256_bytes;
use bricklay_trainer::{PolicyConfig, TrainConfig};
use bricklay_trainer::Policy;
use bricklay_trainer::{AdamState, CheckpointMeta, RunDir};
use candle_core::Device;
use libfuzzer_sys::fuzz_target;

fn policy_config() -> PolicyConfig {
    PolicyConfig { channels: [2, 2, 2, 2], hidden: 4, se_reduction: 2, ..PolicyConfig::default() }
}

fuzz_target!(|data: &[u8]| {
    let Some((&kind, body)) = data.split_first() else { return };
    let tmp = std::env::var_os("BRICKLAY_FUZZ_TMP").map(std::path::PathBuf::from).unwrap_or_else(std::env::temp_dir);
    let dir = tempfile::tempdir_in(tmp).unwrap();
    let run = RunDir::new(dir.path());
    let (tensors, sidecar) = run.files(1);
    if kind == 0 {
        std::fs::write(&sidecar, body).unwrap();
        let _ = run.open(1);
        return;
    }
    let policy = Policy::new(&policy_config(), 16, 9).unwrap();
    let meta = CheckpointMeta {
        format: "bricklay-trainer checkpoint".into(),
        format_version: 1,
        trainer_version: "fuzz".into(),
        epoch: 1,
        seed: 0,
        threads: 1,
        config: TrainConfig { policy: policy_config(), ..TrainConfig::default() },
        dataset_content_hash: String::new(),
        dataset_version: String::new(),
        dataset_schema_version: 1,
        low_dim: bricklay_trainer::inputs::LOW_DIM,
        input_scaling: bricklay_trainer::inputs::INPUT_SCALING,
        image_width: 16,
        image_height: 9,
        parameters: policy.num_parameters(),
        meta_batch_used: None,
        optimiser: AdamState { kind: "adam".into(), lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, step: 0 },
        metrics: Vec::new(),
        tensors: "checkpoint-0001.safetensors".into(),
        tensors_sha256: Some(sha256_bytes(body)),
    };
    std::fs::write(&sidecar, serde_json::to_string(&meta).unwrap()).unwrap();
    std::fs::write(&tensors, body).unwrap();
    if let Ok(p) = run.open(1).and_then(|c| c.load(&policy, &Device::Cpu)) {
        let n = policy.params.len();
        assert_eq!((p.policy.len(), p.adam_m.len(), p.adam_v.len()), (n, n, n));
    }
});
