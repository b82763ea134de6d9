#!/usr/bin/env python3
"""Peer pipeline for the throughput comparison: bricklay's per-episode work on
the paper's stack (PyBullet 3.2.7 + Python), written the way a careful
PyBullet user would write it.

Per task (one wall design, DESIGN.md §2) and trial k = 0..14 (brick k placed,
bricks 0..k-1 already on the wall):

* IK (p.calculateInverseKinematics, refined until the FK error is < 0.5 mm /
  1e-3 rad) to home, pre-grasp, grasp, lift, target and pre-place poses, tool
  pointing down; straight-line Cartesian motions as IK chains at 5 mm steps.
* Collision queries with p.getClosestPoints: robot vs environment (floor,
  feeder, placed bricks), carried brick vs environment and robot, gripper vs
  the first links; 1 cm clearance in free motion, contact allowed where the
  grasp/placement needs it. Joint-space edges are checked at ~1 cm TCP
  resolution (bisection order), like ours.
* RRT-Connect in joint space (step 0.35 rad, goal bias 0.1, <= 2000
  iterations, <= 4000 nodes) with 60 random-shortcut smoothing iterations.
* Time-parameterisation at 10 fps within half the joint speed limits and a
  0.25 m/s TCP speed on Cartesian segments; dwell frames at grasp/release.
* Settling: at release the brick becomes dynamic and p.stepSimulation runs at
  240 Hz until it is at rest (speed < 5 mm/s for 0.2 s, <= 2 s).
* Rendering: p.getCameraImage 128x72, ER_TINY_RENDERER, RGB + depth, every
  frame; one RGB GIF and one 8-bit depth GIF per episode (Pillow, 100 ms).
* Frames written to parquet with pyarrow (one row group per episode):
  observation.state(6), observation.ee_pose(7), observation.target_pose(7),
  observation.wall_params(8), observation.gripper(1), action(6) as
  fixed_size_list<float32>, plus timestamp, frame_index, episode_index,
  index, task_index.

Usage: pybullet_pipeline.py --episodes N --out DIR [--designs tasks.parquet]
Prints one JSON object (episodes, frames, seconds, episodes/s, frames/s and a
per-stage time breakdown) on stdout.
"""

import argparse
import json
import math
import os
import sys
import time
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pybullet as p
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
URDF = os.path.join(HERE, "irb2600.urdf")

# ------------------------------------------------------------------ constants
BASE = (0.60, -0.24, 0.30)
FEEDER_PICK = (1.45, -0.28, 0.30)
FEEDER_YAW = math.radians(90.0)
BRICK = (0.230, 0.113, 0.059)  # long side along the wall normal (headers)
BRICK_HALF = (0.113 / 2, 0.230 / 2, 0.059 / 2)  # in the brick frame: x = 113 mm side
BRICK_MASS = 2.9
COURSES, COLUMNS = 3, 5
BRICKS = COURSES * COLUMNS

FPS = 10.0
SPEED_FRACTION = 0.5
CARTESIAN_SPEED = 0.25
HOME_HEIGHT = 0.45
GRASP_APPROACH = 0.15
PLACE_APPROACH = 0.15
RETREAT = 0.15
DWELL_FRAMES = 3
CARTESIAN_STEP = 0.005
MAX_ATTEMPTS = 5
APPROACH_FRACTIONS = (1.0, 2.0 / 3.0, 1.0 / 3.0)
MAX_IK_STEP = 0.25

RRT_MAX_ITER = 2000
RRT_MAX_NODES = 4000
RRT_STEP = 0.35
RRT_GOAL_BIAS = 0.1
SMOOTHING_ITERS = 60

CLEARANCE = 0.01
CONTACT_EPS = 0.001
RESOLUTION = 0.01  # TCP metres per edge sample

SETTLE_DT = 1.0 / 240.0
SETTLE_MAX = 2.0
REST_SPEED = 0.005
REST_WINDOW = 0.2

WIDTH, HEIGHT = 128, 72
CAM_EYE = (0.2, 1.8, 1.5)
CAM_TARGET = (0.2, 0.72, 0.0)
VFOV_DEG = 58.0
NEAR, FAR = 0.3, 4.0

DEG = math.pi / 180.0
LIMITS = np.array([
    (-180, 180), (-95, 155), (-180, 75), (-400, 400), (-120, 120), (-400, 400)
], dtype=float) * DEG
MAX_SPEEDS = np.array([175, 175, 175, 360, 360, 500], dtype=float) * DEG
OPW = dict(a1=0.150, a2=-0.115, b=0.0, c1=0.445, c2=0.900, c3=0.795, c4=0.085)
TCP_DEPTH = 0.16

CLASSES = ("straight", "staggered", "rotated", "wave", "wave-rotated")
RANGES = [  # start_x, start_y, rotation(deg), amplitude, frequency, displacement, rot_offset(mrad), spacing
    (-0.25, 0.10), (0.90, 1.10), (-100.0, 10.0), (-0.15, 0.15), (0.2, 0.5),
    (-0.05, 0.05), (-200.0, 200.0), (0.06, 0.11),
]
ACTIVE = {
    "straight": (0, 1, 2, 7),
    "staggered": (0, 1, 2, 5, 7),
    "rotated": (0, 1, 2, 6, 7),
    "wave": (0, 1, 2, 3, 4, 7),
    "wave-rotated": (0, 1, 2, 3, 4, 5, 6, 7),
}

# Robot link indices in irb2600.urdf (-1 = base with pedestal).
L_BASE, L1, L2, L3, L4, L5, L6, L_TOOL, L_TCP = -1, 0, 1, 2, 3, 4, 5, 6, 7
TOOL_LINKS = (L5, L6, L_TOOL)


# ------------------------------------------------------------------ designs
def lhs_designs(n_tasks, seed):
    """Tasks balanced across classes; per class a Latin hypercube over its
    active parameters; inactive ones 0 (frequency keeps its value)."""
    rng = np.random.default_rng(seed)
    per_class = defaultdict(int)
    order = [CLASSES[i % len(CLASSES)] for i in range(n_tasks)]
    for c in order:
        per_class[c] += 1
    samples = {}
    for c, n in per_class.items():
        u = np.empty((n, 8))
        for d in range(8):
            u[:, d] = (rng.permutation(n) + rng.random(n)) / n
        lo = np.array([r[0] for r in RANGES])
        hi = np.array([r[1] for r in RANGES])
        x = lo + u * (hi - lo)
        for d in range(8):
            if d not in ACTIVE[c] and d != 4:
                x[:, d] = 0.0
        samples[c] = list(x)
    return [(c, samples[c].pop(0)) for c in order]


def read_designs(path):
    if path.endswith(".parquet"):
        t = pq.read_table(path).to_pylist()
        t.sort(key=lambda r: r["task_index"])
        names = ("start_x", "start_y", "rotation", "amplitude", "frequency", "displacement", "rot_offset", "spacing")
        return [(r.get("design_class", "?"),
                 np.array(r["params"] if "params" in r else [r[n] for n in names], dtype=float)) for r in t]
    with open(path) as f:
        return [(d.get("class", "?"), np.array(d["params"], dtype=float)) for d in json.load(f)]


def wall_bricks(params):
    """(centre xyz, yaw) of the 15 bricks, DESIGN.md §2 geometry."""
    sx, sy, rot, amp, freq, disp, rot_off, spacing = params
    th = math.radians(rot)
    u = np.array([math.cos(th), math.sin(th), 0.0])
    v = np.array([-math.sin(th), math.cos(th), 0.0])
    pitch = 0.113 + spacing
    out = []
    for k in range(BRICKS):
        course, i = divmod(k, COLUMNS)
        s = i * pitch
        sign = -1.0 if i % 2 else 1.0
        n = amp * math.sin(2 * math.pi * freq * s) + disp * sign
        dn = 2 * math.pi * freq * amp * math.cos(2 * math.pi * freq * s)
        c = np.array([sx, sy, 0.0]) + s * u + n * v + np.array([0, 0, 0.0295 + 0.059 * course])
        yaw = th + math.atan(dn) + rot_off * 1e-3 * sign
        out.append((c, yaw))
    return out


# ------------------------------------------------------------------ helpers
def tool_down(yaw):
    # Rz(yaw) * Rx(pi)
    return p.multiplyTransforms([0, 0, 0], p.getQuaternionFromEuler([0, 0, yaw]),
                                [0, 0, 0], p.getQuaternionFromEuler([math.pi, 0, 0]))[1]


def quat_angle(a, b):
    d = abs(sum(x * y for x, y in zip(a, b)))
    return 2 * math.acos(min(1.0, d))


class Timer:
    def __init__(self):
        self.t = defaultdict(float)

    def add(self, k, dt):
        self.t[k] += dt


class World:
    """One PyBullet client: robot, floor + feeder + placed bricks (one static
    multibody per trial), the brick being placed."""

    def __init__(self, timer):
        self.timer = timer
        self.cid = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(SETTLE_DT)
        p.setPhysicsEngineParameter(numSolverIterations=4)
        self.robot = p.loadURDF(URDF, BASE, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE)
        # The robot is moved kinematically: keep it out of the dynamics (the
        # closest-point queries below ignore these masks).
        for link in range(-1, p.getNumJoints(self.robot)):
            p.setCollisionFilterGroupMask(self.robot, link, 0, 0)
        self.joints = list(range(6))
        self.q = np.zeros(6)
        self.brick_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=BRICK_HALF)
        self.brick_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=BRICK_HALF, rgbaColor=[0.72, 0.3, 0.2, 1])
        self.floor_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[3, 3, 0.005])
        self.floor_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[3, 3, 0.005], rgbaColor=[0.6, 0.6, 0.6, 1])
        fh = FEEDER_PICK[2] - BRICK_HALF[2]
        self.feeder_half = [0.2, 0.2, fh / 2]
        self.feeder_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=self.feeder_half)
        self.feeder_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=self.feeder_half, rgbaColor=[0.3, 0.5, 0.3, 1])
        self.env = None
        self.carried = p.createMultiBody(BRICK_MASS, self.brick_col, self.brick_vis, basePosition=FEEDER_PICK,
                                         baseOrientation=p.getQuaternionFromEuler([0, 0, FEEDER_YAW]))
        p.changeDynamics(self.carried, -1, lateralFriction=0.6, restitution=0.0)
        self.carrying = False
        self.view = p.computeViewMatrix(CAM_EYE, CAM_TARGET, [0, 0, 1])
        self.proj = p.computeProjectionMatrixFOV(VFOV_DEG, WIDTH / HEIGHT, NEAR, FAR)
        self.checks = 0
        self.radii = self._axis_radii()

    def _axis_radii(self):
        tool = max(math.sqrt(sum(h * h for h in BRICK_HALF)) + TCP_DEPTH, math.hypot(0.08, 0.045, 0.1))
        kappa = math.hypot(OPW["a2"], OPW["c3"])
        r3 = kappa + OPW["c4"] + tool
        r2 = OPW["c2"] + r3
        return np.array([OPW["a1"] + r2, r2, r3, OPW["c4"] + tool, OPW["c4"] + tool, tool])

    def set_trial(self, bricks, k):
        """Static environment: floor (base), feeder, bricks 0..k-1 (links)."""
        if self.env is not None:
            p.removeBody(self.env)
        n = 1 + k
        pos = [[FEEDER_PICK[0], FEEDER_PICK[1], self.feeder_half[2] + 0.005]]
        orn = [[0, 0, 0, 1]]
        for c, yaw in bricks[:k]:
            pos.append([c[0], c[1], c[2] + 0.005])
            orn.append(p.getQuaternionFromEuler([0, 0, yaw]))
        self.env = p.createMultiBody(
            0, self.floor_col, self.floor_vis, basePosition=[0, 0, -0.005],
            linkMasses=[0] * n, linkCollisionShapeIndices=[self.feeder_col] + [self.brick_col] * k,
            linkVisualShapeIndices=[self.feeder_vis] + [self.brick_vis] * k,
            linkPositions=pos, linkOrientations=orn,
            linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n, linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n)
        self.place_carried(FEEDER_PICK, p.getQuaternionFromEuler([0, 0, FEEDER_YAW]))
        self.carrying = False

    def place_carried(self, pos, orn):
        p.resetBasePositionAndOrientation(self.carried, pos, orn)

    def set_q(self, q):
        for i in self.joints:
            p.resetJointState(self.robot, i, q[i])
        self.q = np.asarray(q, dtype=float)
        if self.carrying:
            s = p.getLinkState(self.robot, L_TCP, computeForwardKinematics=True)
            self.place_carried(s[4], s[5])

    def tcp(self, q=None):
        if q is not None:
            self.set_q(q)
        s = p.getLinkState(self.robot, L_TCP, computeForwardKinematics=True)
        return s[4], s[5]

    # ---------------------------------------------------------- collision
    def in_collision(self, q, phase):
        """phase: 'transit' (1 cm everywhere), 'grasp' (tool and brick may
        touch the feeder), 'place' (carried brick may touch the wall)."""
        t0 = time.perf_counter()
        self.checks += 1
        self.set_q(q)
        hit = self._hit(phase)
        self.timer.add("collision", time.perf_counter() - t0)
        return hit

    def _hit(self, phase):
        free_margin = CLEARANCE if phase == "transit" else 0.0
        for c in p.getClosestPoints(self.robot, self.env, CLEARANCE):
            la, lb, d = c[3], c[4], c[8]
            if la == L_BASE and lb == -1:
                continue  # pedestal stands on the floor
            if phase == "grasp" and lb == 0 and la in TOOL_LINKS:
                continue
            if d < free_margin:
                return True
        for c in p.getClosestPoints(self.robot, self.carried, CLEARANCE):
            la, d = c[3], c[8]
            if self.carrying and la in TOOL_LINKS:
                continue  # the gripper holds it
            if not self.carrying and phase != "transit" and la in TOOL_LINKS:
                continue  # grasping it / just released it
            if d < (CLEARANCE if phase == "transit" else 0.0):
                return True
        if self.carrying:
            for c in p.getClosestPoints(self.carried, self.env, CLEARANCE):
                lb, d = c[4], c[8]
                if phase == "grasp" and lb == 0:
                    continue
                limit = -CONTACT_EPS if phase == "place" else free_margin  # set down on floor/wall
                if d < limit:
                    return True
        for la in (L_TOOL, L5):
            for lb in (L_BASE, L1, L2):
                if p.getClosestPoints(self.robot, self.robot, 0.0, la, lb):
                    return True
        return False

    def subdivisions(self, a, b):
        return max(1, int(math.ceil(float(np.dot(self.radii, np.abs(b - a))) / RESOLUTION)))

    def edge_free(self, a, b, phase):
        n = self.subdivisions(a, b)
        for j in bisection_order(n):
            if self.in_collision(a + (b - a) * (j / n), phase):
                return False
        return True

    # ---------------------------------------------------------- IK
    def ik(self, pos, orn, seed_q):
        """IK nearest seed_q: start from seed_q, iterate until the FK error
        is below 0.5 mm / 1e-3 rad; None when it does not converge or leaves
        the joint limits."""
        t0 = time.perf_counter()
        carrying = self.carrying
        self.carrying = False
        q = np.asarray(seed_q, dtype=float)
        out = None
        for _ in range(20):
            self.set_q(q)
            sol = p.calculateInverseKinematics(self.robot, L_TCP, pos, orn, maxNumIterations=100,
                                               residualThreshold=1e-6)
            q = np.array(sol[:6])
            fp, fo = self.tcp(q)
            if math.dist(fp, pos) < 5e-4 and quat_angle(fo, orn) < 1e-3:
                out = q
                break
        if out is not None:
            # J4/J6 may wrap by 2 pi: take the turn nearest the seed.
            for i in (3, 5):
                out[i] += 2 * math.pi * round((seed_q[i] - out[i]) / (2 * math.pi))
            if np.any(out < LIMITS[:, 0]) or np.any(out > LIMITS[:, 1]):
                out = None
        self.carrying = carrying
        self.set_q(seed_q)
        self.timer.add("ik", time.perf_counter() - t0)
        return out

    # ---------------------------------------------------------- rendering
    def render(self):
        t0 = time.perf_counter()
        _, _, rgba, depth, _ = p.getCameraImage(WIDTH, HEIGHT, self.view, self.proj,
                                                renderer=p.ER_TINY_RENDERER)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(HEIGHT, WIDTH, 4)[:, :, :3]
        zb = np.asarray(depth, dtype=np.float32).reshape(HEIGHT, WIDTH)
        metres = FAR * NEAR / (FAR - (FAR - NEAR) * zb)
        code = np.clip(np.rint((metres - NEAR) / (FAR - NEAR) * 255.0), 0, 255).astype(np.uint8)
        self.timer.add("render", time.perf_counter() - t0)
        return rgb.copy(), code

    # ---------------------------------------------------------- physics
    def settle(self):
        """The released brick falls/settles on what is below it; returns
        (displacement m, yaw change rad, steps)."""
        t0 = time.perf_counter()
        pos0, orn0 = p.getBasePositionAndOrientation(self.carried)
        p.resetBaseVelocity(self.carried, [0, 0, 0], [0, 0, 0])
        quiet = 0.0
        steps = 0
        while steps * SETTLE_DT < SETTLE_MAX:
            p.stepSimulation()
            steps += 1
            v, _ = p.getBaseVelocity(self.carried)
            quiet = quiet + SETTLE_DT if math.sqrt(sum(x * x for x in v)) < REST_SPEED else 0.0
            if quiet >= REST_WINDOW:
                break
        pos1, orn1 = p.getBasePositionAndOrientation(self.carried)
        yaw0 = p.getEulerFromQuaternion(orn0)[2]
        yaw1 = p.getEulerFromQuaternion(orn1)[2]
        self.timer.add("settle", time.perf_counter() - t0)
        return math.dist(pos0, pos1), abs(math.remainder(yaw1 - yaw0, 2 * math.pi)), steps


def bisection_order(n):
    out = [0, n] if n > 0 else [0]
    seen = set(out)
    step = n
    while step > 1:
        half = step // 2
        for j in range(half, n, step):
            if j not in seen:
                seen.add(j)
                out.append(j)
        step = half
    for j in range(n + 1):
        if j not in seen:
            out.append(j)
    return out


# ------------------------------------------------------------------ planner
def rrt_connect(world, start, goal, rng, phase="transit"):
    t0 = time.perf_counter()
    c0 = world.timer.t["collision"]
    free = lambda a, b: world.edge_free(a, b, phase)
    try:
        if world.in_collision(start, phase) or world.in_collision(goal, phase):
            return None
        if free(start, goal):
            raw = [start, goal]
        else:
            raw = _connect(free, start, goal, rng)
            if raw is None:
                return None
        return shortcut(raw, rng, free)
    finally:  # "plan" = the planner's own work; its collision queries count under "collision"
        world.timer.add("plan", time.perf_counter() - t0 - (world.timer.t["collision"] - c0))


class Tree:
    def __init__(self, root):
        self.nodes = np.empty((RRT_MAX_NODES + 2, 6))
        self.nodes[0] = root
        self.parent = [-1]
        self.n = 1

    def nearest(self, q):
        d = np.sum((self.nodes[: self.n] - q) ** 2, axis=1)
        return int(np.argmin(d))

    def add(self, q, parent):
        self.nodes[self.n] = q
        self.parent.append(parent)
        self.n += 1
        return self.n - 1

    def path_to(self, i):
        out = []
        while i >= 0:
            out.append(self.nodes[i].copy())
            i = self.parent[i]
        out.reverse()
        return out


def _extend(tree, target, free):
    near = tree.nearest(target)
    qn = tree.nodes[near]
    d = float(np.linalg.norm(target - qn))
    reached = d <= RRT_STEP
    q_new = target.copy() if reached else qn + (target - qn) * (RRT_STEP / d)
    if not free(qn, q_new):
        return "trapped", None
    i = tree.add(q_new, near)
    return ("reached" if reached else "advanced"), i


def _connect(free, start, goal, rng):
    a, b = Tree(start), Tree(goal)
    a_is_start = True
    for _ in range(RRT_MAX_ITER):
        if a.n + b.n >= RRT_MAX_NODES:
            break
        target = b.nodes[0].copy() if rng.random() < RRT_GOAL_BIAS else rng.uniform(LIMITS[:, 0], LIMITS[:, 1])
        status, new = _extend(a, target, free)
        if status != "trapped":
            q_new = a.nodes[new].copy()
            while True:
                s2, meet = _extend(b, q_new, free)
                if s2 == "reached":
                    path_a, path_b = a.path_to(new), b.path_to(meet)  # root → meeting point
                    to_start, to_goal = (path_a, path_b) if a_is_start else (path_b, path_a)
                    return to_start + to_goal[:-1][::-1]
                if s2 == "trapped" or a.n + b.n >= RRT_MAX_NODES:
                    break
        a, b = b, a
        a_is_start = not a_is_start
    return None


def path_length(path):
    return sum(float(np.linalg.norm(b - a)) for a, b in zip(path, path[1:]))


def shortcut(path, rng, free):
    for _ in range(SMOOTHING_ITERS):
        if len(path) < 3:
            break
        segs = len(path) - 1
        s1, s2 = int(rng.integers(segs)), int(rng.integers(segs))
        t1, t2 = rng.random(), rng.random()
        if s1 == s2:
            continue
        if s1 > s2:
            s1, s2, t1, t2 = s2, s1, t2, t1
        p1 = path[s1] + (path[s1 + 1] - path[s1]) * t1
        p2 = path[s2] + (path[s2 + 1] - path[s2]) * t2
        old = path_length(path[s1:s2 + 2]) - np.linalg.norm(p1 - path[s1]) - np.linalg.norm(path[s2 + 1] - p2)
        if np.linalg.norm(p2 - p1) + 1e-9 >= old:
            continue
        if free(p1, p2):
            path = path[: s1 + 1] + [p1, p2] + path[s2 + 1:]
    return path


# ------------------------------------------------------------------ trial
class TrialFailed(Exception):
    pass


def above(pose, h):
    return (pose[0][0], pose[0][1], pose[0][2] + h), pose[1]


def line(world, q0, a, b, phase):
    """IK chain along the straight line a → b from q0 (which puts the TCP at
    a), each piece collision-checked."""
    dist = math.dist(a[0], b[0])
    n = max(1, int(math.ceil(dist / CARTESIAN_STEP)))
    out = [np.asarray(q0, dtype=float)]
    for j in range(1, n + 1):
        t = j / n
        pos = [a[0][i] + t * (b[0][i] - a[0][i]) for i in range(3)]
        orn = p.getQuaternionSlerp(a[1], b[1], t)
        prev = out[-1]
        q = world.ik(pos, orn, prev)
        if q is None:
            raise TrialFailed("unreachable")
        if np.any(np.abs(q - prev) > MAX_IK_STEP):
            raise TrialFailed("discontinuous")
        if not world.edge_free(prev, q, phase):
            raise TrialFailed("blocked")
        out.append(q)
    return out


def up_from_target(world, q, target, height, carrying):
    world.carrying = carrying
    if not carrying:  # released: the brick stays at the target
        world.place_carried(target[0], target[1])
    last = None
    for f in APPROACH_FRACTIONS:
        try:
            chain = line(world, q, target, above(target, height * f), "place")
        except TrialFailed as e:
            last = e
            continue
        if not world.in_collision(chain[-1], "transit"):
            return chain
        last = TrialFailed("blocked")
    raise last


def timeline_polyline(world, joints, marks, path, cartesian, closed):
    speeds = MAX_SPEEDS * SPEED_FRACTION
    durs = []
    tcps = [np.array(world.tcp(q)[0]) for q in path] if cartesian else None
    for j in range(len(path) - 1):
        d = float(np.max(np.abs(path[j + 1] - path[j]) / speeds))
        if cartesian:
            d = max(d, float(np.linalg.norm(tcps[j + 1] - tcps[j])) / CARTESIAN_SPEED)
        durs.append(d)
    total = sum(durs)
    if total <= 0:
        return
    n = max(1, int(math.ceil(total * FPS - 1e-9)))
    scale = total / n
    piece, piece_start = 0, 0.0
    for m in range(1, n + 1):
        if m == n:
            q = path[-1]
        else:
            t = m * scale
            while piece + 1 < len(durs) and piece_start + durs[piece] < t:
                piece_start += durs[piece]
                piece += 1
            s = min(1.0, max(0.0, (t - piece_start) / durs[piece])) if durs[piece] > 0 else 1.0
            q = path[piece] + (path[piece + 1] - path[piece]) * s
        joints.append(np.array(q))
        marks.append(closed)


def dwell(joints, marks, closed):
    for _ in range(max(1, DWELL_FRAMES)):
        joints.append(joints[-1].copy())
        marks.append(closed)


def plan_trial(world, bricks, k, seed, task_index):
    """Joint frames + gripper flags + target pose for trial k."""
    world.set_trial(bricks, k)
    pick = (FEEDER_PICK, tool_down(FEEDER_YAW))
    pre_grasp = above(pick, GRASP_APPROACH)
    ref = np.array([math.atan2(FEEDER_PICK[1] - BASE[1], FEEDER_PICK[0] - BASE[0]), 0, 0, 0, math.pi / 2, 0])
    home_pose = above(pick, HOME_HEIGHT)
    home = world.ik(home_pose[0], home_pose[1], ref)
    if home is None:
        raise TrialFailed("home unreachable")
    world.carrying = False
    if world.in_collision(home, "transit"):
        raise TrialFailed("home blocked")
    approach = line(world, home, home_pose, pre_grasp, "transit")
    descent = line(world, approach[-1], pre_grasp, pick, "grasp")
    world.carrying = True
    world.set_q(descent[-1])
    lift = line(world, descent[-1], pick, pre_grasp, "grasp")
    q_lift = lift[-1]

    # Target: both yaws of the symmetric brick, nearest q_lift first.
    c, yaw = bricks[k]
    cands = []
    for y in (yaw, yaw + math.pi):
        tgt = (tuple(c), tool_down(y))
        q = world.ik(tgt[0], tgt[1], q_lift)
        restarts = np.random.default_rng([seed, task_index, k, 99])
        for _ in range(8):  # our analytic IK finds every solution: restart from random seeds
            if q is not None:
                break
            q = world.ik(tgt[0], tgt[1], restarts.uniform(LIMITS[:, 0], LIMITS[:, 1]))
        if q is not None:
            cands.append((float(np.sum((q - q_lift) ** 2)), tgt, q))
    if not cands:
        raise TrialFailed("target unreachable")
    cands.sort(key=lambda x: x[0])
    placement = None
    last = None
    for _, tgt, q in cands:
        try:
            world.carrying = True
            if world.in_collision(q, "place"):
                raise TrialFailed("target blocked")
            down = up_from_target(world, q, tgt, PLACE_APPROACH, True)[::-1]
            retreat = up_from_target(world, q, tgt, RETREAT, False)
            placement = (tgt, down, retreat)
            break
        except TrialFailed as e:
            last = e
    if placement is None:
        raise last
    tgt, down, retreat = placement

    world.carrying = True
    plan = None
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, task_index, k, attempt])
        plan = rrt_connect(world, q_lift, down[0], rng)
        if plan is not None:
            break
    if plan is None:
        raise TrialFailed("planning failed")

    t0 = time.perf_counter()
    joints, marks = [home.copy()], [False]
    world.carrying = False
    timeline_polyline(world, joints, marks, approach, True, False)
    timeline_polyline(world, joints, marks, descent, True, False)
    dwell(joints, marks, True)
    timeline_polyline(world, joints, marks, lift, True, True)
    for a, b in zip(plan, plan[1:]):
        timeline_polyline(world, joints, marks, [a, b], False, True)
    timeline_polyline(world, joints, marks, down, True, True)
    dwell(joints, marks, False)
    timeline_polyline(world, joints, marks, retreat, True, False)
    world.timer.add("timeparam", time.perf_counter() - t0)
    return joints, marks, tgt


def record_episode(world, bricks, params, k, seed, task_index, episode_index, index0, out):
    joints, marks, tgt = plan_trial(world, bricks, k, seed, task_index)
    n = len(joints)
    state = np.array(joints, dtype=np.float32)
    action = np.zeros_like(state)
    action[:-1] = state[1:] - state[:-1]
    ee = np.empty((n, 7), dtype=np.float32)
    rgbs, depths = [], []
    world.set_trial(bricks, k)
    grasped = False
    released = False
    for f in range(n):
        closed = marks[f]
        if closed and not grasped:
            grasped = True
        world.carrying = closed
        world.set_q(joints[f])
        if grasped and not closed and not released:
            released = True
            world.settle()
        pos, orn = world.tcp()
        ee[f, :3], ee[f, 3:] = pos, orn
        rgb, depth = world.render()
        rgbs.append(rgb)
        depths.append(depth)

    t0 = time.perf_counter()
    name = f"file-{episode_index:03d}.gif"
    for key, frames, mode in (("rgb", rgbs, "RGB"), ("depth", depths, "L")):
        d = os.path.join(out, "videos", f"observation.images.{key}", "chunk-000")
        os.makedirs(d, exist_ok=True)
        ims = [Image.fromarray(a, mode) for a in frames]
        ims[0].save(os.path.join(d, name), save_all=True, append_images=ims[1:], duration=int(1000 / FPS), loop=0)
    world.timer.add("gif", time.perf_counter() - t0)

    t0 = time.perf_counter()
    target = np.array(list(tgt[0]) + list(tgt[1]), dtype=np.float32)

    def fsl(a):
        a = np.ascontiguousarray(a, dtype=np.float32)
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])

    fi = np.arange(n, dtype=np.int64)
    table = pa.table({
        "observation.state": fsl(state),
        "observation.ee_pose": fsl(ee),
        "observation.target_pose": fsl(np.tile(target, (n, 1))),
        "observation.wall_params": fsl(np.tile(np.asarray(params, dtype=np.float32), (n, 1))),
        "observation.gripper": fsl(np.array(marks, dtype=np.float32).reshape(n, 1)),
        "action": fsl(action),
        "timestamp": pa.array((fi / FPS).astype(np.float32)),
        "frame_index": pa.array(fi),
        "episode_index": pa.array(np.full(n, episode_index, dtype=np.int64)),
        "index": pa.array(index0 + fi),
        "task_index": pa.array(np.full(n, task_index, dtype=np.int64)),
    })
    world.timer.add("parquet", time.perf_counter() - t0)
    return table


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=BRICKS, help="trials per task (default 15)")
    ap.add_argument("--designs", help="wall designs: a bricklay meta/tasks.parquet (task_index + the eight "
                                      "parameter columns) or a JSON list of {class, params}; default: own "
                                      "seeded LHS")
    args = ap.parse_args()

    t_start = time.perf_counter()
    timer = Timer()
    n_tasks = -(-args.episodes // args.trials)
    designs = read_designs(args.designs) if args.designs else lhs_designs(n_tasks, args.seed)
    if len(designs) < n_tasks:
        sys.exit(f"need {n_tasks} designs, got {len(designs)}")
    world = World(timer)
    data_dir = os.path.join(args.out, "data", "chunk-000")
    os.makedirs(data_dir, exist_ok=True)
    writer = None
    episodes = frames = failures = 0
    failure_reasons = defaultdict(int)
    trials = 0
    for task in range(n_tasks):
        _, params = designs[task]
        bricks = wall_bricks(params)
        for k in range(args.trials):
            if trials >= args.episodes:
                break
            trials += 1
            try:
                table = record_episode(world, bricks, params, k, args.seed, task, episodes, frames, args.out)
            except TrialFailed as e:
                failures += 1
                failure_reasons[str(e)] += 1
                continue
            t0 = time.perf_counter()
            if writer is None:
                writer = pq.ParquetWriter(os.path.join(data_dir, "file-000.parquet"), table.schema,
                                          compression="zstd")
            writer.write_table(table, row_group_size=table.num_rows)
            timer.add("parquet", time.perf_counter() - t0)
            episodes += 1
            frames += table.num_rows
    if writer is not None:
        writer.close()
    seconds = time.perf_counter() - t_start
    stages = dict(sorted(timer.t.items()))  # exclusive stages
    other = seconds - sum(stages.values())
    report = {
        "pipeline": "pybullet " + ("3.2.7" if hasattr(p, "getAPIVersion") else "?") + " + python "
                    + ".".join(map(str, sys.version_info[:3])),
        "trials": trials,
        "episodes": episodes,
        "failures": failures,
        "failures_by_reason": dict(failure_reasons),
        "frames": frames,
        "frames_per_episode": frames / episodes if episodes else 0.0,
        "collision_checks": world.checks,
        "seconds": seconds,
        "episodes_per_second": episodes / seconds,
        "trials_per_second": trials / seconds,
        "frames_per_second": frames / seconds,
        "stage_seconds": {**{k: round(v, 4) for k, v in stages.items()}, "other": round(other, 4)},
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
