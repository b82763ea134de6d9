"""A LeRobot policy, trained by LeRobot's own `lerobot-train` for a few steps on
the committed sample (ACT, no pretrained backbone, tiny dimensions, CPU), is
rolled out in the bricklay environment by LeRobot's evaluation code
(`eval_policy_all`, through `python -m bricklay.lerobot`): end to end, with a
result. Success is not expected of a 3-step policy."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def trained(root, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "train"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--dataset.repo_id=bricklay/sample",
        f"--dataset.root={root}",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.chunk_size=10",
        "--policy.n_action_steps=10",
        "--policy.use_vae=false",
        "--policy.push_to_hub=false",
        "--steps=3",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=3",
        "--wandb.enable=false",
        f"--output_dir={out}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy(), timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert (model / "model.safetensors").is_file(), list(out.rglob("*"))
    return model


def test_a_lerobot_policy_runs_in_the_environment_through_lerobots_eval(root, trained, tmp_path):
    from bricklay.lerobot import main, split_episodes

    test_episodes = split_episodes(str(root), "test")
    report = tmp_path / "eval.json"
    assert main(["--policy", str(trained), "--dataset", str(root), "--out", str(report)]) == 0
    result = json.loads(report.read_text())
    overall = result["overall"]
    assert overall["n_episodes"] == len(test_episodes) > 0
    assert 0.0 <= overall["pc_success"] <= 100.0
    assert overall["avg_sum_reward"] >= 0.0


def test_lerobot_eval_runs_the_policy_with_env_type_bricklay(root, trained, tmp_path):
    """LeRobot's own CLI: the installed plugin lerobot_env_bricklay registers
    `--env.type=bricklay` (LeRobot imports `lerobot_env_*` distributions)."""
    out = tmp_path / "eval"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-eval")),
        f"--policy.path={trained}",
        "--policy.device=cpu",
        "--env.type=bricklay",
        f"--env.dataset={root}",
        "--env.split=test",
        "--eval.n_episodes=2",
        "--eval.batch_size=1",
        f"--output_dir={out}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy(), timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2, info["overall"]
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    # It rendered the rollouts (BricklayEnv.render) into videos.
    assert len(list(out.rglob("*.mp4"))) == 2
