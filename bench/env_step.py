#!/usr/bin/env python3
"""Throughput of one environment step: bricklay's Gymnasium environment
(``BricklayEnv.step``: collision-checked edge, gripper rule, render 128 × 72,
GIF quantisation, observation as numpy) against the same step on the paper's
stack (PyBullet 3.2.7: the collision-checked edge with ``getClosestPoints``
at the same 1 cm TCP resolution, ``getCameraImage`` 128 × 72 RGB + depth with
ER_TINY_RENDERER, the TCP from ``getLinkState``). Run by bench/env_compare.sh.

    env_step.py ours [--steps N] [--dataset D] [--vector K]
    env_step.py peer [--steps N]

Both sides take the same seeded random joint increments (uniform within ±0.3 of
each joint's per-step speed limit) from the home configuration, and go back to
it when an episode ends (ours: collision, release or the step limit; the peer
has no episodes and just steps). ``--vector K`` (ours) also times K
environments each stepped by its own thread (``step`` releases the GIL),
Gymnasium's SyncVectorEnv and AsyncVectorEnv of K, and bricklay's
BricklayVectorEnv of K (one call steps all K in parallel) and of 1.
Prints one JSON object.
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
FPS = 10
# The IRB 2600's joint speeds (deg/s), as schema::robot and the peer use them.
MAX_SPEEDS = np.radians([175, 175, 175, 360, 360, 500])


def actions(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.3, 0.3, (n, 6)) * (MAX_SPEEDS / FPS)


def time_ours(dataset, steps, task=0, brick=3):
    from bricklay import BricklayEnv

    env = BricklayEnv(dataset, task=task, brick=brick, max_episode_steps=100)
    env.reset()
    acts = actions(steps)
    resets = 0
    t0 = time.perf_counter()
    for a in acts:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
            resets += 1
    dt = time.perf_counter() - t0
    return {"steps": steps, "seconds": dt, "steps_per_second": steps / dt, "resets": resets}


def time_threads(dataset, steps, k):
    from concurrent.futures import ThreadPoolExecutor

    from bricklay import BricklayEnv

    envs = [BricklayEnv(dataset, task=0, brick=3, max_episode_steps=100) for _ in range(k)]
    for e in envs:
        e.reset()
    acts = actions(steps)

    def run(e):
        for a in acts:
            _, _, terminated, truncated, _ = e.step(a)
            if terminated or truncated:
                e.reset()

    with ThreadPoolExecutor(k) as pool:
        t0 = time.perf_counter()
        list(pool.map(run, envs))
        dt = time.perf_counter() - t0
    return {"envs": k, "steps": k * steps, "seconds": dt, "steps_per_second": k * steps / dt}


def time_vector(dataset, steps, k, cls, **kwargs):
    """A Gymnasium vector env class ``cls`` of ``k`` environments."""
    from bricklay import BricklayEnv

    make = lambda: BricklayEnv(dataset, task=0, brick=3, max_episode_steps=100)  # noqa: E731
    vec = cls(env_fns=[make] * k, **kwargs)
    vec.reset(seed=list(range(k)))
    acts = actions(steps)
    t0 = time.perf_counter()
    for a in acts:
        vec.step(np.repeat(a[None, :], k, axis=0).astype(np.float32))
    dt = time.perf_counter() - t0
    vec.close()
    return {"envs": k, "steps": k * steps, "seconds": dt, "steps_per_second": k * steps / dt}


def time_peer(steps):
    sys.path.insert(0, HERE)
    import pybullet_pipeline as pb

    world = pb.World(pb.Timer())
    params = [0.0, 0.95, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02]
    bricks = pb.wall_bricks(params)
    k = 3
    world.set_trial(bricks, k)
    pick = (pb.FEEDER_PICK, pb.tool_down(pb.FEEDER_YAW))
    ref = np.array([math.atan2(pb.FEEDER_PICK[1] - pb.BASE[1], pb.FEEDER_PICK[0] - pb.BASE[0]), 0, 0, 0, math.pi / 2, 0])
    home_pose = pb.above(pick, pb.HOME_HEIGHT)
    home = world.ik(home_pose[0], home_pose[1], ref)
    if home is None:
        raise SystemExit("peer: home unreachable")
    q = home.copy()
    resets = 0
    acts = actions(steps)
    t0 = time.perf_counter()
    for a in acts:
        nxt = q + a
        if world.edge_free(q, nxt, "place"):
            q = nxt
        else:
            q = home.copy()
            resets += 1
        world.set_q(q)
        world.render()
        world.tcp()
    dt = time.perf_counter() - t0
    return {"steps": steps, "seconds": dt, "steps_per_second": steps / dt, "resets": resets}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("side", choices=["ours", "peer"])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--dataset", default=os.path.join(HERE, "..", "datasets", "sample"))
    ap.add_argument("--vector", type=int, default=0, help="ours: also time K envs in threads and in processes")
    a = ap.parse_args()
    if a.side == "peer":
        out = {"side": "peer", **time_peer(a.steps)}
    else:
        out = {"side": "ours", **time_ours(a.dataset, a.steps)}
        if a.vector:
            out["threads"] = time_threads(a.dataset, a.steps, a.vector)
            import gymnasium as gym
            from gymnasium.vector import AutoresetMode

            sync = gym.vector.SyncVectorEnv
            out["sync"] = time_vector(a.dataset, a.steps, a.vector, sync, autoreset_mode=AutoresetMode.SAME_STEP)
            out["async"] = time_vector(a.dataset, a.steps, a.vector, gym.vector.AsyncVectorEnv)
            from bricklay import BricklayVectorEnv

            batched = BricklayVectorEnv
            out["batched"] = time_vector(a.dataset, a.steps, a.vector, batched, autoreset_mode=AutoresetMode.SAME_STEP)
            out["batched1"] = time_vector(a.dataset, a.steps, 1, batched, autoreset_mode=AutoresetMode.SAME_STEP)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
