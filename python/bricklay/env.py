"""`BricklayEnv`: the bricklay world as a Gymnasium environment.

One episode is one closed-loop attempt to lay one brick of a wall (or, with
``whole_wall=True``, all 15 bricks of a wall in turn). The world — renderer and
GIF quantisation, collision checks, gripper rule, rapier settling — is the Rust
simulator's (``bricklay._bricklay.Simulator``), the same code as
``trainer eval --mode closed-loop`` / ``--mode wall``.

Observations (``obs_type="dataset"``, the default) are a ``Dict`` whose keys,
dtypes and shapes are the dataset's features; images are quantised exactly as
the dataset's GIFs decode, so a policy trained on the dataset sees the same
inputs; at a reset to a recorded episode the first observation equals the
recorded frame 0 byte for byte (its ``observation.ee_pose`` is the recorded
one until the first step: forward kinematics of the float32 joint state can
differ from it in the last bit). ``obs_type="lerobot"`` gives the same values in the layout LeRobot's
``preprocess_observation`` expects (``pixels``/``agent_pos``/...; see
:data:`bricklay.lerobot.FEATURES_MAP`).

Action: ``Box(6)`` joint increments (rad) as the dataset's ``action``, clipped
to each joint's maximum speed over the frame rate (``info["clipped"]`` says
when). The gripper is not an action; it follows the closed-loop rule: it
closes the first time the TCP is within the widest tolerance setting of the
pick pose, and opens the first time, holding the brick, the TCP is within the
episode's setting of the target; the released brick is settled by physics.

Endings (``info["ending"]``): ``placed`` (reward 1: the settled brick is within
the setting's tolerance of its design pose), ``misplaced``, ``collision`` (an
edge of the motion touched the scene), ``physics-failed`` — each ends the
episode (``terminated``) — or, at the step limit (``truncated``),
``not-grasped`` / ``no-release``.

``info`` keeps one type per key, so that vector environments can batch it: a
value that does not exist (no closest approach yet, no error, settled pose or
contact for a brick not released, no frame for an unfinished attempt) is left
out rather than None.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._bricklay import BRICKS, Simulator
from ._bricklay import VECTOR_FEATURES as _VECTOR_FEATURES

#: Step limit of an attempt that has no recorded episode (the sample's episodes
#: have 40–80 frames).
DEFAULT_MAX_STEPS = 200

#: The dataset's vector features in the order of ``Simulator.observe``'s
#: vectors, ``(name, width)`` each: the extension's own layout.
VECTOR_FEATURES = tuple((name, width) for name, width in _VECTOR_FEATURES)
#: The option LeRobot's rollout passes to every reset (ignored here).
LEROBOT_NEW_ROLLOUT = "lerobot_new_rollout"
RGB = "observation.images.rgb"
DEPTH = "observation.images.depth"

#: ``obs_type="lerobot"``: the key of each dataset feature in the observation.
LEROBOT_KEYS = {
    RGB: ("pixels", "rgb"),
    DEPTH: ("pixels", "depth"),
    "observation.state": ("agent_pos",),
    "observation.ee_pose": ("ee_pose",),
    "observation.target_pose": ("target_pose",),
    "observation.wall_params": ("wall_params",),
    "observation.gripper": ("gripper",),
}


def vector_features(v: np.ndarray):
    """``(name, values)`` of each vector feature in ``v``, whose last axis holds
    the float32 values of ``Simulator.observe`` (views, not copies)."""
    at = 0
    for name, n in VECTOR_FEATURES:
        yield name, v[..., at : at + n]
        at += n


def _present(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` without the entries that are None: an info key has one type
    (so a vector environment can batch the infos of its sub-environments) and
    is left out where it has no value."""
    return {k: v for k, v in values.items() if v is not None}



def _whole(name: str, value: Any) -> int:
    """``value`` as an int if it is one (a Python or NumPy integer, not a bool);
    anything else is refused rather than coerced (``1.7`` is not task 1)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r}: must be a whole number (an int), not {type(value).__name__}")
    return int(value)

class BricklayEnv(gym.Env):
    """Lay brick ``brick`` of wall ``task`` of a dataset (or of ``wall_params``).

    Args:
        dataset: a bricklay dataset folder. Its ``meta/`` gives the scene,
            robot, camera, physics and tolerance settings; ``task``/``brick``
            pick the recorded episode whose start state and target are used,
            and whose ``length − 1`` is the step limit (as in the trainer).
        task, brick: the wall (a task index of the dataset) and the brick (0–14).
        wall_params: the 8 wall parameters of a design (``start_x, start_y,
            rotation, amplitude, frequency, displacement, rot_offset,
            spacing``); with no dataset, the world is the default preset's at
            ``image_size``, the robot starts at home and aims at the design's
            place pose.
        tolerance: the setting of the release rule and of success
            (``strict``, ``medium`` or ``relaxed`` in the paper's datasets).
        whole_wall: build all 15 bricks in one episode, each released brick
            kept where it came to rest (rendered and collision-checked there),
            brick k starting at its recorded start state (or home); reward 1
            per brick placed.
        max_episode_steps: step limit per brick (default: the recorded
            episode's length − 1, or :data:`DEFAULT_MAX_STEPS`).
        episodes: ``[(task, brick), ...]`` to cycle through: ``reset(seed=s)``
            without options picks ``episodes[s % len(episodes)]``, ``reset()``
            the next one (how the LeRobot entry point spreads a vector env over
            the test walls).
        obs_type: ``"dataset"`` (keys as the dataset's features) or
            ``"lerobot"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        dataset: str | None = None,
        task: int = 0,
        brick: int = 0,
        *,
        wall_params: list[float] | None = None,
        tolerance: str = "strict",
        whole_wall: bool = False,
        max_episode_steps: int | None = None,
        episodes: list[tuple[int, int]] | None = None,
        obs_type: str = "dataset",
        image_size: tuple[int, int] = (128, 72),
        render_mode: str | None = "rgb_array",
    ):
        if obs_type not in ("dataset", "lerobot"):
            raise ValueError(f"obs_type {obs_type!r}: allowed are 'dataset' and 'lerobot'")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: allowed are None and 'rgb_array'")
        if dataset is None and wall_params is None:
            raise ValueError("BricklayEnv needs a dataset folder or wall_params")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps = {max_episode_steps!r}: must be a positive integer")
        if dataset is not None:
            self.sim = Simulator.open(str(dataset))
        else:
            self.sim = Simulator.default_world(_whole("image_size[0]", image_size[0]), _whole("image_size[1]", image_size[1]))
        self.dataset = None if dataset is None else str(dataset)
        names = [t[0] for t in self.sim.tolerances]
        if tolerance not in names:
            raise ValueError(f"tolerance {tolerance!r} is not one of the dataset's settings {names}")
        self.tolerance = tolerance
        self.whole_wall = bool(whole_wall)
        self.obs_type = obs_type
        self.render_mode = render_mode
        self._fixed_params = None if wall_params is None else [float(x) for x in wall_params]
        self._recorded_episodes: dict[tuple[int, int], dict | None] = {}
        self._limit = max_episode_steps
        self._episodes = [self._check_choice(_whole("episodes task", t), _whole("episodes brick", b)) for t, b in (episodes or [])]
        self._next_episode = 0
        self.task, self.brick = self._check_choice(_whole("task", task), _whole("brick", brick))
        self.metadata = dict(self.metadata, render_fps=self.sim.fps)

        h, w = self.sim.height, self.sim.width
        image = spaces.Box(0, 255, (h, w, 3), np.uint8)
        vec = {name: spaces.Box(-np.inf, np.inf, (n,), np.float32) for name, n in VECTOR_FEATURES}
        vec["observation.gripper"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        features = {RGB: image, DEPTH: image, **vec}
        self.features = features
        if obs_type == "dataset":
            self.observation_space = spaces.Dict(features)
        else:
            self.observation_space = spaces.Dict(
                {
                    "pixels": spaces.Dict({"rgb": features[RGB], "depth": features[DEPTH]}),
                    **{LEROBOT_KEYS[k][0]: v for k, v in vec.items()},
                }
            )
        self._max_increment = np.asarray(self.sim.max_increment, dtype=np.float64)
        limit = self._max_increment.astype(np.float32)
        self.action_space = spaces.Box(-limit, limit, (6,), np.float32)
        self._rgb = np.zeros((h, w, 3), np.uint8)
        self._steps = 0
        self._started = False
        # LeRobot's rollout reads the loop bound from this attribute.
        self._max_episode_steps = self._episode_limit_bound()

    # ------------------------------------------------------------------ choice
    def _check_choice(self, task: int, brick: int) -> tuple[int, int]:
        if not 0 <= brick < BRICKS:
            raise ValueError(f"brick {brick} is not on the wall: allowed are 0..{BRICKS - 1}")
        if self._fixed_params is None and self.sim.task_count and not 0 <= task < self.sim.task_count:
            raise ValueError(f"task {task} is not in the dataset: allowed are 0..{self.sim.task_count - 1}")
        return task, brick

    def _params(self, task: int) -> list[float]:
        return self._fixed_params if self._fixed_params is not None else self.sim.task_params(task)

    def _recorded(self, task: int, brick: int) -> dict | None:
        if self._fixed_params is not None or self.dataset is None:
            return None
        # Read once per episode (it decodes the episode's frames): resets come often.
        key = (task, brick)
        if key not in self._recorded_episodes:
            self._recorded_episodes[key] = self.sim.recorded(task, brick)
        return self._recorded_episodes[key]

    def _episode_limit_bound(self) -> int:
        if self._limit is not None:
            per_brick = self._limit
        elif self.dataset is not None and self._fixed_params is None:
            lengths = [length for (_, _, _, length) in self.sim.episodes()]
            per_brick = max(lengths) - 1 if lengths else DEFAULT_MAX_STEPS
        else:
            per_brick = DEFAULT_MAX_STEPS
        return per_brick * (BRICKS if self.whole_wall else 1)

    @property
    def task_description(self) -> str:
        """What the episode asks, in words (LeRobot reads it)."""
        what = "the whole wall" if self.whole_wall else f"brick {self.brick}"
        source = "given wall parameters" if self._fixed_params is not None else f"task {self.task}"
        return f"lay {what} of the wall of {source} at the {self.tolerance} setting"

    # ------------------------------------------------------------------- reset
    def _begin(self, brick: int, continue_wall: bool) -> None:
        rec = self._recorded(self.task, brick)
        start = rec["start"] if rec else self.sim.home
        target = rec["target"] if rec else None
        if self._limit is not None:
            self._brick_limit = self._limit
        elif rec is not None:
            self._brick_limit = max(int(rec["length"]) - 1, 1)
        else:
            self._brick_limit = DEFAULT_MAX_STEPS
        ee_pose = rec["ee_pose"] if rec else None
        self.sim.begin(self._params(self.task), brick, start, self.tolerance, target, self.whole_wall, ee_pose)
        self.brick = brick
        self._brick_steps = 0
        if not continue_wall:
            self._wall_results = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        if "task" in options or "brick" in options:
            task = _whole("options['task']", options.get("task", self.task))
            brick = _whole("options['brick']", options.get("brick", 0 if self.whole_wall else self.brick))
            self.task, self.brick = self._check_choice(task, brick)
        elif self._episodes:
            i = seed % len(self._episodes) if seed is not None else self._next_episode % len(self._episodes)
            self.task, self.brick = self._episodes[i]
            self._next_episode = i + 1
        unknown = set(options) - {"task", "brick", LEROBOT_NEW_ROLLOUT}
        if unknown:
            raise ValueError(f"reset options {sorted(unknown)}: allowed are 'task' and 'brick'")
        self._begin(0 if self.whole_wall else self.brick, continue_wall=False)
        self._steps = 0
        self._started = True
        return self._observation(), self._info(None)

    # -------------------------------------------------------------------- step
    def step(self, action):
        a, clipped = self._checked_action(action)
        ended, *frame = self.sim.step_observe(a)
        return self._after_step(ended, frame, clipped)

    def _checked_action(self, action) -> tuple[list[float], bool]:
        """``action`` as 6 finite floats, and whether it exceeds the speed limits."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action has shape {a.shape}: it must be (6,) joint increments in radians")
        bad = [i for i, x in enumerate(a) if not math.isfinite(x)]
        if bad:
            raise ValueError(f"action[{bad[0]}] = {a[bad[0]]}: every entry must be finite")
        return a.tolist(), bool(np.any(np.abs(a) > self._max_increment))

    def _after_step(self, ended, frame, clipped: bool):
        """The step's result once the simulator has stepped: ``ended`` as
        ``Simulator.step`` returns it, ``frame`` the observation after it."""
        self._steps += 1
        self._brick_steps += 1
        limit_hit = ended is None and self._brick_steps >= self._brick_limit
        if limit_hit:
            ended = self.sim.unfinished()
        reward = 1.0 if ended is not None and ended["success"] else 0.0
        terminated = truncated = False
        brick_info = ended
        if ended is not None:
            if self.whole_wall:
                self._wall_results.append(dict(ended, brick=self.brick))
                if self.brick + 1 < BRICKS:
                    info = self._info(brick_info)
                    self._begin(self.brick + 1, continue_wall=True)
                    # The next brick's first view replaces the last one of this brick.
                    return self._observation(), reward, False, False, info | {"next_brick": self.brick, "clipped": clipped}
                terminated = not limit_hit
                truncated = limit_hit
            else:
                terminated = not limit_hit
                truncated = limit_hit
        if terminated or truncated:
            self._started = False
        return self._observation(frame), reward, terminated, truncated, self._info(brick_info) | {"clipped": clipped}

    # ------------------------------------------------------------ observations
    def _observation(self, frame=None) -> dict[str, Any]:
        rgb, depth, vectors = frame if frame is not None else self.sim.observe()
        h, w = self.sim.height, self.sim.width
        # Fresh writable buffers from Rust each call: no copy needed.
        self._rgb = np.frombuffer(rgb, np.uint8).reshape(h, w, 3)
        v = np.frombuffer(vectors, "<f4")
        values: dict[str, np.ndarray] = {RGB: self._rgb, DEPTH: np.frombuffer(depth, np.uint8).reshape(h, w, 3)}
        values.update(vector_features(v))
        if self.obs_type == "dataset":
            return values
        out: dict[str, Any] = {"pixels": {}}
        for name, value in values.items():
            key = LEROBOT_KEYS[name]
            if len(key) == 2:
                out[key[0]][key[1]] = value
            else:
                out[key[0]] = value
        return out

    def _info(self, ended: dict | None) -> dict[str, Any]:
        closest, closest_to_pick = self.sim.closest()
        info: dict[str, Any] = {
            "task": self.task,
            "brick": self.brick,
            "tolerance": self.tolerance,
            "steps": self._steps,
            "is_success": bool(ended is not None and ended["success"]),
        }
        info |= _present({"closest_mm": closest, "closest_to_pick_mm": closest_to_pick})
        if ended is not None:
            info["ending"] = ended["ending"]
            errors = _present(
                {"position_mm": ended["error_mm"], "yaw_deg": ended["error_yaw_deg"], "height_mm": ended["height_mm"]}
            )
            if errors:
                info["errors"] = errors
            info |= _present(
                {"frame": ended["frame"], "contact": ended["contact"], "settled_pose": ended["settled_pose"]}
            )
        if self.whole_wall:
            bricks, stands = self.sim.wall_state()
            info["wall"] = {
                "endings": [r["ending"] for r in self._wall_results],
                "placed": sum(1 for r in self._wall_results if r["success"]),
                "stands": stands,
                "bricks_in_world": len(bricks),
            }
            # LeRobot's success: the whole wall placed and standing.
            info["is_success"] = bool(
                len(self._wall_results) == BRICKS and all(r["success"] for r in self._wall_results) and stands
            )
        return info

    def render(self):
        """The RGB frame the camera saw last (``height × width × 3`` uint8)."""
        return self._rgb.copy()

    def close(self):
        self._started = False

