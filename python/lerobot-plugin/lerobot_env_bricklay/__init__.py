"""The bricklay environment as a LeRobot environment type.

Importing this module (LeRobot does it for every installed ``lerobot_env_*``
distribution) registers ``EnvConfig`` subclass ``bricklay``::

    lerobot-eval --policy.path=RUN/checkpoints/last/pretrained_model \\
        --env.type=bricklay --env.dataset=DATASET [--env.split=test] [--env.tolerance=strict] \\
        --eval.n_episodes=4 --eval.batch_size=1

The environment's features are read from the dataset's ``meta/info.json`` (its
image size), and ``create_envs`` is :func:`bricklay.lerobot.make_env`.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from bricklay.lerobot import FEATURES_MAP, make_env


@EnvConfig.register_subclass("bricklay")
@dataclass
class BricklayEnvConfig(EnvConfig):
    """A bricklay dataset's walls of one split, at one tolerance setting."""

    dataset: str = ""
    split: str = "test"
    tolerance: str = "strict"
    fps: int = 10
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: dict(FEATURES_MAP))

    def __post_init__(self):
        if not self.dataset:
            return  # filled in by the command line (draccus sets fields after construction)
        info_path = Path(self.dataset) / "meta" / "info.json"
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"--env.dataset={self.dataset}: cannot read {info_path}: {e}") from e
        feats = info["features"]
        self.fps = int(info["fps"])
        h, w, c = feats["observation.images.rgb"]["shape"]
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(6,)),
            "pixels/rgb": PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, c)),
            "pixels/depth": PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, c)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(6,)),
            "ee_pose": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
            "target_pose": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
            "wall_params": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
            "gripper": PolicyFeature(type=FeatureType.STATE, shape=(1,)),
        }

    @property
    def gym_kwargs(self) -> dict:
        return {"dataset": self.dataset, "tolerance": self.tolerance, "obs_type": "lerobot"}

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        if not self.dataset:
            raise ValueError("--env.dataset is required: the bricklay dataset whose walls to evaluate on")
        return make_env(n_envs, use_async_envs, dataset=self.dataset, split=self.split, tolerance=self.tolerance)
