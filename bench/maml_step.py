#!/usr/bin/env python3
"""Peer of `trainer bench`: one first-order MAML meta-step of bricklay's default
training config, written in PyTorch the way a careful PyTorch user would write
it, on synthetic data of the exact default shapes.

Same network (trainer/src/model.rs: conv1 5x5/2 4->16, Squeeze-and-Excitation
16->4->16, conv2 3x3/2 16->32, spatial attention 7x7 2->1 on channel mean and
max, conv3 and conv4 3x3/2 32->32, fc1 (32*5*8 + 42)->128, fc2 128->6, ReLU),
same loss (trainer/src/loss.rs: MSE on normalised increments plus the weighted
pose loss through differentiable OPW forward kinematics of the IRB 2600-12/1.85,
trainer/src/fk.rs), same meta-step (trainer/src/train.rs): for each of the 7
tasks, sample 5 support + 5 query trajectories x 8 frames from uint8 RGB-D
frames (converted to float32 in [0, 1] per step, as the trainer does), one
inner SGD step on the support BC loss with the inner gradient detached, the
query BC + pose loss at the adapted parameters, its gradient (scaled by 1/7)
accumulated over the tasks, then one Adam update; inner gradients and the
meta-gradient clipped to global norm 2 (`max_grad_norm`). float32, CPU.

Usage: maml_step.py [--steps N] [--warmup N] [--threads N] [--seed N]
Prints one JSON object on stdout: per-step wall and CPU seconds, their medians,
peak RSS.
"""

import argparse
import json
import math
import resource
import statistics
import sys
import time

import torch
import torch.nn.functional as F

# TrainConfig::default and PolicyConfig::default.
META_BATCH, SUPPORT, QUERY, FRAMES = 7, 5, 5, 8
WIDTH, HEIGHT, CHANNELS, LOW_DIM, ACTION_DIM = 128, 72, 4, 42, 6
CONV_CHANNELS, KERNELS, SE_REDUCTION, ATTENTION_KERNEL, HIDDEN = [16, 32, 32, 32], [5, 3, 3, 3], 4, 7, 128
INNER_LR, OUTER_LR, MAX_GRAD_NORM = 0.0011, 0.00078, 2.0
POSITION_WEIGHT, ORIENTATION_WEIGHT, POSITION_UNIT, ORIENTATION_UNIT = 1.482, 1.054, 0.1, 0.1
# Synthetic dataset: as `trainer bench` builds it.
TASKS, EPISODES_PER_TASK, EPISODE_LEN = 2 * META_BATCH, SUPPORT + QUERY, 32
# RobotDescription::irb2600_12_185 (identity base pose and TCP offset).
OPW = dict(a1=0.150, a2=-0.115, b=0.0, c1=0.445, c2=0.900, c3=0.795, c4=0.085)
JOINT_OFFSETS = [0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0]


def conv_out(n, k):
    n = n + n % 2
    return (n + 2 * (k // 2) - k) // 2 + 1


def init_params(gen):
    """Parameters in trainer order, uniform in +-sqrt(3 gain^2 / fan_in), biases zero."""
    h, w = HEIGHT, WIDTH
    for k in KERNELS:
        h, w = conv_out(h, k), conv_out(w, k)
    c, k, se = CONV_CHANNELS, KERNELS, CONV_CHANNELS[0] // SE_REDUCTION
    shapes = [
        ("conv1.weight", [c[0], CHANNELS, k[0], k[0]]), ("conv1.bias", [c[0]]),
        ("se.fc1.weight", [se, c[0]]), ("se.fc1.bias", [se]),
        ("se.fc2.weight", [c[0], se]), ("se.fc2.bias", [c[0]]),
        ("conv2.weight", [c[1], c[0], k[1], k[1]]), ("conv2.bias", [c[1]]),
        ("attention.weight", [1, 2, ATTENTION_KERNEL, ATTENTION_KERNEL]), ("attention.bias", [1]),
        ("conv3.weight", [c[2], c[1], k[2], k[2]]), ("conv3.bias", [c[2]]),
        ("conv4.weight", [c[3], c[2], k[3], k[3]]), ("conv4.bias", [c[3]]),
        ("fc1.weight", [HIDDEN, c[3] * h * w + LOW_DIM]), ("fc1.bias", [HIDDEN]),
        ("fc2.weight", [ACTION_DIM, HIDDEN]), ("fc2.bias", [ACTION_DIM]),
    ]
    params = []
    for name, shape in shapes:
        if name.endswith(".bias"):
            t = torch.zeros(shape)
        else:
            fan_in = math.prod(shape[1:])
            gain = 1.0 if name.startswith(("fc2", "attention", "se.fc2")) else math.sqrt(2.0)
            bound = gain * math.sqrt(3.0 / fan_in)
            t = (torch.rand(shape, generator=gen) * 2 - 1) * bound
        params.append(t.requires_grad_())
    return params


def forward(p, images, low_dim):
    conv = lambda x, w, b, s: F.conv2d(x, w, b, stride=s, padding=w.shape[-1] // 2)
    x = F.relu(conv(images, p[0], p[1], 2))
    e = F.relu(F.linear(x.mean(dim=(2, 3)), p[2], p[3]))
    x = x * torch.sigmoid(F.linear(e, p[4], p[5]))[:, :, None, None]
    x = F.relu(conv(x, p[6], p[7], 2))
    pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], 1)
    x = x * torch.sigmoid(conv(pooled, p[8], p[9], 1))
    x = F.relu(conv(x, p[10], p[11], 2))
    x = F.relu(conv(x, p[12], p[13], 2))
    h = F.relu(F.linear(torch.cat([x.flatten(1), low_dim], 1), p[14], p[15]))
    return F.linear(h, p[16], p[17])


def elementary(angle, axis_z):
    s, c = torch.sin(angle), torch.cos(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    rows = [c, -s, z, s, c, z, z, z, o] if axis_z else [c, z, s, z, o, z, -s, z, c]
    return torch.stack(rows, 1).reshape(-1, 3, 3)


def tcp(q):
    """OPW forward kinematics, batched: positions [B, 3], rotations [B, 3, 3]."""
    o = OPW
    theta = q - torch.tensor(JOINT_OFFSETS)
    t1, t2, t3, t4, t5, t6 = theta.unbind(1)
    psi3, kappa = math.atan2(o["a2"], o["c3"]), math.hypot(o["a2"], o["c3"])
    elbow = t2 + t3 + psi3
    wx = torch.sin(t2) * o["c2"] + torch.sin(elbow) * kappa + o["a1"]
    wz = torch.cos(t2) * o["c2"] + torch.cos(elbow) * kappa
    w = torch.stack([wx, torch.full_like(wx, o["b"]), wz], 1)[:, :, None]
    rz1 = elementary(t1, True)
    centre = (rz1 @ w)[:, :, 0] + torch.tensor([0.0, 0.0, o["c1"]])
    rot = rz1 @ elementary(t2 + t3, False) @ elementary(t4, True) @ elementary(t5, False) @ elementary(t6, True)
    return centre + rot[:, :, 2] * o["c4"], rot


def losses(p, batch, action_std, action_mean, pose):
    pred = forward(p, batch["images"], batch["low_dim"])
    bc = F.mse_loss(pred, batch["action_norm"])
    if not pose:
        return bc
    n = pred.shape[0]
    reached_p, reached_r = tcp(batch["q"] + pred * action_std + action_mean)
    with torch.no_grad():
        expert_p, expert_r = tcp(batch["q"] + batch["action"])
    dp = (reached_p - expert_p).square().sum()
    dr = (reached_r - expert_r).square().sum()
    return (
        bc
        + dp * (POSITION_WEIGHT / (n * POSITION_UNIT**2))
        + dr * (ORIENTATION_WEIGHT / (2 * n * ORIENTATION_UNIT**2))
    )


class Data:
    """Synthetic episodes of the trainer's layout: uint8 RGB-D frames and float32 low-dimensional rows."""

    def __init__(self, gen):
        n = TASKS * EPISODES_PER_TASK
        self.pixels = torch.randint(0, 256, (n, EPISODE_LEN, CHANNELS, HEIGHT, WIDTH), dtype=torch.uint8, generator=gen)
        self.low_dim = torch.randn(n, EPISODE_LEN, LOW_DIM, generator=gen)
        self.action_norm = torch.randn(n, EPISODE_LEN, 6, generator=gen)
        self.q = torch.rand(n, EPISODE_LEN, 6, generator=gen) * 2 - 1
        self.action = (torch.rand(n, EPISODE_LEN, 6, generator=gen) * 2 - 1) * 0.02

    def sample_task(self, task, gen):
        eps = task * EPISODES_PER_TASK + torch.randperm(EPISODES_PER_TASK, generator=gen)[: SUPPORT + QUERY]
        frames = torch.stack([torch.randperm(EPISODE_LEN, generator=gen)[:FRAMES].sort().values for _ in eps])
        def batch(e, f):
            e = e[:, None].expand_as(f).reshape(-1)
            f = f.reshape(-1)
            return {
                "images": self.pixels[e, f].float() / 255.0,
                "low_dim": self.low_dim[e, f],
                "action_norm": self.action_norm[e, f],
                "q": self.q[e, f],
                "action": self.action[e, f],
            }
        return batch(eps[:SUPPORT], frames[:SUPPORT]), batch(eps[SUPPORT:], frames[SUPPORT:])


def meta_step(params, opt, data, gen, action_std, action_mean):
    opt.zero_grad(set_to_none=True)
    tasks = torch.randperm(TASKS, generator=gen)[:META_BATCH].tolist()
    for task in tasks:
        support, query = data.sample_task(task, gen)
        inner = losses(params, support, action_std, action_mean, pose=False)
        grads = torch.autograd.grad(inner, params)  # first order: no create_graph
        norm = torch.sqrt(sum((g * g).sum() for g in grads))
        if norm > MAX_GRAD_NORM:
            grads = [g * (MAX_GRAD_NORM / norm) for g in grads]
        adapted = [p - INNER_LR * g for p, g in zip(params, grads)]
        (losses(adapted, query, action_std, action_mean, pose=True) / len(tasks)).backward()
    torch.nn.utils.clip_grad_norm_(params, MAX_GRAD_NORM)
    opt.step()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.steps < 1 or a.warmup < 0 or a.threads < 1:
        sys.exit("maml_step.py: --steps >= 1, --warmup >= 0, --threads >= 1")
    torch.set_num_threads(a.threads)
    torch.set_num_interop_threads(1)
    gen = torch.Generator().manual_seed(a.seed)
    params = init_params(gen)
    data = Data(gen)
    action_std = torch.full((1, 6), 0.01)
    action_mean = torch.zeros(1, 6)
    opt = torch.optim.Adam(params, lr=OUTER_LR)
    times, cpu = [], []
    for i in range(a.warmup + a.steps):
        t0, c0 = time.perf_counter(), time.process_time()
        meta_step(params, opt, data, gen, action_std, action_mean)
        if i >= a.warmup:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    print(json.dumps({
        "impl": f"pytorch {torch.__version__}",
        "threads": a.threads,
        "steps": a.steps,
        "seconds_per_step": times,
        "median_s": statistics.median(times),
        "cpu_seconds_per_step": cpu,
        "median_cpu_s": statistics.median(cpu),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }))


if __name__ == "__main__":
    main()
