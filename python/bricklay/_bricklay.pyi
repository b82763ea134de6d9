"""Type stubs of the Rust extension ``bricklay._bricklay`` (python/src/lib.rs):
the simulated world of a bricklay dataset, stepped by joint increments."""

from os import PathLike
from typing import Any, Optional, Sequence

#: Bricks per wall.
BRICKS: int
#: The dataset schema versions this build reads.
SUPPORTED_SCHEMA_VERSIONS: list[int]
#: ``(feature, width)`` of each vector feature, in the order of ``Simulator.observe``'s vectors.
VECTOR_FEATURES: list[tuple[str, int]]

#: ``Simulator.step``'s ending: ``ending``, ``success``, ``frame``, ``error_mm``,
#: ``error_yaw_deg``, ``height_mm``, ``contact``, ``settled_pose``, ``clipped``.
Ending = dict[str, Any]

class Simulator:
    """The closed-loop world: scene, robot, gripper rule, camera, physics and
    tolerance settings, and one attempt at a brick at a time."""

    @staticmethod
    def open(path: str | PathLike[str]) -> Simulator:
        """The world a dataset was recorded in (its ``meta/`` files checked against ``SHA256SUMS``)."""
    @staticmethod
    def default_world(width: int, height: int) -> Simulator:
        """The default preset's world at ``width × height`` (16–4096 pixels each)."""
    @staticmethod
    def wall_parameter_ranges() -> list[tuple[str, float, float]]:
        """The allowed range of each wall parameter: ``(name, min, max)``."""
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def fps(self) -> int: ...
    @property
    def tolerances(self) -> list[tuple[str, float, float]]:
        """``(name, position_mm, yaw_deg)`` of each setting."""
    @property
    def grasp(self) -> dict[str, float]:
        """The gripper rule's figures."""
    @property
    def max_increment(self) -> list[float]:
        """The largest joint increment per step (rad), per joint."""
    @property
    def joint_limits(self) -> list[tuple[float, float]]: ...
    @property
    def home(self) -> list[float]: ...
    @property
    def task_count(self) -> int: ...
    @property
    def schema_version(self) -> Optional[int]: ...
    def task_split(self, task: int) -> str:
        """``"train"``, ``"val"`` or ``"test"``."""
    def task_params(self, task: int) -> list[float]:
        """The 8 wall parameters of a task."""
    def episodes(self) -> list[tuple[int, int, int, int]]:
        """``(episode_index, task_index, brick_index, length)`` of every recorded episode."""
    def recorded(self, task: int, brick: int) -> Optional[dict[str, Any]]:
        """The recorded episode of a brick: ``episode_index``, ``length``, ``start``, ``target``, ``ee_pose``."""
    def begin(
        self,
        params: Sequence[float],
        brick: int,
        start: Sequence[float],
        tolerance: str,
        target: Optional[Sequence[float]] = None,
        wall: bool = False,
        start_ee_pose: Optional[Sequence[float]] = None,
    ) -> None:
        """Start an attempt at brick ``brick`` of the wall ``params`` from joint state ``start``."""
    def observe(self) -> tuple[bytearray, bytearray, bytearray]:
        """``(rgb, depth, vectors)``: ``height × width × 3`` bytes each, then the float32 vectors."""
    def step(self, action: Sequence[float]) -> Optional[Ending]:
        """One step by a joint increment (rad); None while the attempt goes on."""
    def step_observe(self, action: Sequence[float]) -> tuple[Optional[Ending], bytearray, bytearray, bytearray]:
        """``step`` then ``observe`` in one call."""
    def unfinished(self) -> Ending:
        """How the attempt would be scored if it stopped now."""
    def closest(self) -> tuple[Optional[float], Optional[float]]:
        """Closest approach to the target while holding the brick, and to the pick pose before the grasp (mm)."""
    def wall_state(self) -> tuple[list[tuple[int, list[float], bool]], bool]:
        """Whole-wall mode: ``(index, settled pose, came to rest)`` per brick, and whether the wall stands."""

def step_many(
    sims: Sequence[Simulator], actions: Sequence[Sequence[float]]
) -> tuple[list[Optional[Ending]], list[bool], bytearray, bytearray, bytearray]:
    """Step several simulators at once, each by its own action, and observe each."""
