"""LeRobot integration: an EnvHub-style ``make_env`` and the evaluation of a
LeRobot policy on a dataset's walls with LeRobot's own evaluation code.

``make_env(n_envs, use_async_envs)`` returns LeRobot's ``{suite: {task_id:
VectorEnv}}`` shape: one suite ``"bricklay"`` with one vector env
(:class:`bricklay.BricklayVectorEnv`, or Gymnasium's ``AsyncVectorEnv`` with
``use_async_envs``) whose sub-environments are :class:`bricklay.BricklayEnv` in ``obs_type="lerobot"``,
cycling over the recorded episodes of one split (``reset(seed=s)`` takes
episode ``s mod n``; LeRobot's ``eval_policy`` seeds rollout ``i`` with
``start_seed + i``), each starting where the recorded episode starts and
limited to its length − 1 steps, as the trainer's closed loop.

LeRobot's ``preprocess_observation`` turns those observations into the
dataset's feature names (:data:`FEATURES_MAP`): ``pixels/rgb`` →
``observation.images.rgb`` (float CHW in [0, 1], as LeRobot decodes the GIF),
``agent_pos`` → ``observation.state``, and the other vectors pass through as
``observation.<key>``. A policy trained by ``lerobot-train`` on a bricklay
dataset therefore gets exactly the inputs it was trained on.

Command line (what the README runs)::

    python -m bricklay.lerobot --policy OUT/checkpoints/last/pretrained_model \\
        --dataset datasets/sample --split test --episodes 4 --out eval.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym

from . import BricklayEnv, BricklayVectorEnv, Simulator

SUITE = "bricklay"

#: Environment key → policy feature, as LeRobot's ``EnvConfig.features_map``.
FEATURES_MAP = {
    "action": "action",
    "agent_pos": "observation.state",
    "pixels/rgb": "observation.images.rgb",
    "pixels/depth": "observation.images.depth",
    "ee_pose": "observation.ee_pose",
    "target_pose": "observation.target_pose",
    "wall_params": "observation.wall_params",
    "gripper": "observation.gripper",
}


def split_episodes(dataset: str, split: str) -> list[tuple[int, int]]:
    """The (task, brick) of every recorded episode of a split, in episode order."""
    sim = Simulator.open(str(dataset))
    splits = {"train", "val", "test"}
    if split not in splits:
        raise ValueError(f"split {split!r}: allowed are {sorted(splits)}")
    out = [(t, b) for (_, t, b, _) in sim.episodes() if sim.task_split(t) == split]
    if not out:
        raise ValueError(f"{dataset}: the {split} split has no episodes")
    return out


def make_env(
    n_envs: int = 1,
    use_async_envs: bool = False,
    cfg: Any = None,
    *,
    dataset: str | None = None,
    split: str = "test",
    tolerance: str = "strict",
) -> dict[str, dict[int, gym.vector.VectorEnv]]:
    """LeRobot's EnvHub entry point: ``{"bricklay": {0: VectorEnv}}``.

    ``dataset`` defaults to ``$BRICKLAY_DATASET`` (EnvHub calls this with
    ``n_envs`` and ``use_async_envs`` only). ``cfg`` is accepted for LeRobot's
    signature and ignored.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs = {n_envs}: must be at least 1")
    dataset = dataset or os.environ.get("BRICKLAY_DATASET")
    if not dataset:
        raise ValueError("make_env needs a dataset folder (argument `dataset` or $BRICKLAY_DATASET)")
    episodes = split_episodes(dataset, split)

    def one():
        return BricklayEnv(dataset, obs_type="lerobot", episodes=episodes, tolerance=tolerance)

    from gymnasium.vector import AutoresetMode

    if use_async_envs and n_envs > 1:
        vec = gym.vector.AsyncVectorEnv(
            [one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, context="forkserver"
        )
    else:
        # One call steps every sub-environment (in parallel): SyncVectorEnv's results, faster.
        vec = BricklayVectorEnv(env_fns=[one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    return {SUITE: {0: vec}}


def evaluate(
    policy_path: str,
    dataset: str,
    *,
    split: str = "test",
    tolerance: str = "strict",
    n_episodes: int | None = None,
    n_envs: int = 1,
    use_async_envs: bool = False,
    seed: int = 0,
    device: str = "cpu",
) -> dict[str, Any]:
    """Rolls a pretrained LeRobot policy out on a split's walls with LeRobot's
    ``eval_policy_all`` and returns its metrics (per suite and overall)."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.factory import get_policy_class
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import eval_policy_all

    cfg = PreTrainedConfig.from_pretrained(policy_path)
    cfg.pretrained_path = Path(policy_path)
    cfg.device = device
    policy = get_policy_class(cfg.type).from_pretrained(policy_path, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=cfg,
        pretrained_path=policy_path,
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    episodes = split_episodes(dataset, split)
    envs = make_env(n_envs, use_async_envs, dataset=dataset, split=split, tolerance=tolerance)
    identity_in, identity_out = PolicyProcessorPipeline(steps=[]), PolicyProcessorPipeline(steps=[])
    try:
        with torch.no_grad():
            info = eval_policy_all(
                envs=envs,
                policy=policy,
                env_preprocessor=identity_in,
                env_postprocessor=identity_out,
                preprocessor=pre,
                postprocessor=post,
                n_episodes=n_episodes or len(episodes),
                start_seed=seed,
            )
    finally:
        for group in envs.values():
            for vec in group.values():
                vec.close()
    return info


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bricklay.lerobot",
        description="Evaluate a LeRobot policy in the bricklay environment with LeRobot's eval_policy.",
    )
    p.add_argument("--policy", required=True, help="a pretrained_model folder written by lerobot-train")
    p.add_argument("--dataset", required=True, help="the bricklay dataset whose walls to evaluate on")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--tolerance", default="strict", help="tolerance setting (default strict)")
    p.add_argument("--episodes", type=int, default=None, help="rollouts (default: one per episode of the split)")
    p.add_argument("--envs", type=int, default=1, help="sub-environments of the vector env")
    p.add_argument("--async-envs", action="store_true", help="AsyncVectorEnv (one process per sub-environment)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first rollout (rollout i: seed + i)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=None, help="write the metrics as JSON here")
    a = p.parse_args(argv)
    if a.episodes is not None and a.episodes < 1:
        p.error(f"--episodes {a.episodes}: must be at least 1")
    info = evaluate(
        a.policy,
        a.dataset,
        split=a.split,
        tolerance=a.tolerance,
        n_episodes=a.episodes,
        n_envs=a.envs,
        use_async_envs=a.async_envs,
        seed=a.seed,
        device=a.device,
    )
    overall = _jsonable(info.get("overall", info))
    text = json.dumps({"dataset": a.dataset, "policy": a.policy, "split": a.split, "tolerance": a.tolerance,
                       "overall": overall}, indent=2)
    if a.out:
        tmp = a.out.with_name(a.out.name + ".partial")
        tmp.write_text(text + "\n")
        tmp.replace(a.out)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
