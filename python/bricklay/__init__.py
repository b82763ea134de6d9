"""bricklay: the bricklay world as a Gymnasium environment.

>>> import gymnasium as gym
>>> import bricklay  # registers bricklay/Bricklay-v0
>>> env = gym.make("bricklay/Bricklay-v0", dataset="datasets/sample", task=0, brick=3)
>>> obs, info = env.reset()
>>> obs["observation.images.rgb"].shape
(72, 128, 3)

The simulator is Rust (``bricklay._bricklay``): the renderer, collision world,
gripper rule and rapier settling of ``trainer eval --mode closed-loop``.
:class:`BricklayVectorEnv` steps several environments in one call, in parallel
(``gym.make_vec("bricklay/Bricklay-v0", num_envs=4, vectorization_mode="vector_entry_point", ...)``).
``bricklay.lerobot`` has LeRobot's EnvHub entry point (``make_env``) and an
evaluation of a LeRobot policy with LeRobot's own evaluation code.
"""

import gymnasium as _gym

from ._bricklay import BRICKS, SUPPORTED_SCHEMA_VERSIONS, Simulator
from .env import DEFAULT_MAX_STEPS, BricklayEnv
from .vector import BricklayVectorEnv

ENV_ID = "bricklay/Bricklay-v0"

__all__ = ["BRICKS", "DEFAULT_MAX_STEPS", "ENV_ID", "SUPPORTED_SCHEMA_VERSIONS", "BricklayEnv", "BricklayVectorEnv", "Simulator"]

if ENV_ID not in _gym.registry:
    # No TimeLimit wrapper: the environment truncates itself (its step limit is
    # the recorded episode's, as in the trainer's closed loop).
    _gym.register(
        id=ENV_ID,
        entry_point="bricklay.env:BricklayEnv",
        vector_entry_point="bricklay.vector:BricklayVectorEnv",
        max_episode_steps=None,
    )
