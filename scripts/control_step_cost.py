"""What one control step costs each policy, through the control-step API a robot integration calls.

For each team size and policy: ``ControlStep(SimConfig(), policy=P, num_robots=N)``, robots at
random poses in a square of side sqrt(N / density) (uniform, centres at least 2d = 0.6 m apart,
headings uniform), every default command (v_max, 0). Each call is one control step
``step(poses, default)``; between calls (untimed) the poses move one period along the commands
the policy returned, so the team is a live loop, not one frozen picture. ``--warmup`` untimed
calls (the first compiles), then the median and the largest of ``--calls`` timed calls. All
policies run in one process, one after the other, from the same start poses.

XLA_FLAGS is set as the ``lrcam`` command sets it (``lrcam.XLA_FLAGS``: one XLA thread, the older
CPU runtime) unless the caller set it. Figures and how to read them: docs/performance.md,
"Cost per control step".

    .venv/bin/python scripts/control_step_cost.py --agents 8,20,64 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import lrcam  # imports nothing: the flags can still be set before JAX loads

os.environ.setdefault("XLA_FLAGS", lrcam.XLA_FLAGS)

import numpy as np  # noqa: E402

from lrcam.config import SimConfig  # noqa: E402
from lrcam.control import ControlStep  # noqa: E402

POLICIES = "none,lrcam,hj-pairwise,hj-rule,hj-mip,orca"


def start_poses(n: int, density: float, spacing: float, seed: int) -> np.ndarray:
    """n poses uniform in a square of n / density m^2, centres at least ``spacing`` apart."""
    side = (n / density) ** 0.5
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:  # sequential rejection; 0.22 robots/m^2 covers a tenth of the square
        p = rng.uniform(-side / 2, side / 2, 2)
        if all(np.hypot(*(p - q)) >= spacing for q in pts):
            pts.append(p)
    return np.c_[np.array(pts), rng.uniform(-np.pi, np.pi, n)]


def advance(pose: np.ndarray, cmd: np.ndarray, dt: float) -> np.ndarray:
    """Each pose one period along its command (v, w), on the exact arc."""
    v, w, th = cmd[:, 0], cmd[:, 1], pose[:, 2]
    chord = v * dt * np.sinc(w * dt / 2 / np.pi)
    mid = th + w * dt / 2
    return np.c_[pose[:, 0] + chord * np.cos(mid), pose[:, 1] + chord * np.sin(mid),
                 (th + w * dt + np.pi) % (2 * np.pi) - np.pi]


def measure(policy: str, poses: np.ndarray, warmup: int, calls: int) -> dict[str, float]:
    sim = SimConfig()
    n = len(poses)
    step = ControlStep(sim, policy=policy, num_robots=n)
    default = np.tile([sim.profile.v_max, 0.0], (n, 1))
    pose, times, overridden = poses.copy(), [], 0
    for i in range(warmup + calls):
        t0 = time.perf_counter()
        cmd, over, _ = step(pose, default)  # returns numpy arrays: the work is done
        if i >= warmup:
            times.append(time.perf_counter() - t0)
            overridden += int(over.sum())
        pose = advance(pose, cmd, sim.dt)
    return {"median_ms": 1e3 * statistics.median(times), "max_ms": 1e3 * max(times),
            "overriding_share": overridden / (calls * n)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", default="20", help="comma-separated team sizes (20)")
    ap.add_argument("--policies", default=POLICIES, help=f"comma-separated ({POLICIES})")
    ap.add_argument("--density", type=float, default=0.22, help="robots per m^2 (0.22)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed calls first (3)")
    ap.add_argument("--calls", type=int, default=30, help="timed calls (30)")
    ap.add_argument("--seed", type=int, default=0, help="start poses (0)")
    ap.add_argument("--json", help="write every figure to this file")
    args = ap.parse_args()
    sim = SimConfig()
    sizes = [int(a) for a in args.agents.split(",")]
    policies = args.policies.split(",")
    rows = []
    t_all = time.perf_counter()
    print(f"XLA_FLAGS={os.environ['XLA_FLAGS']!r}; load average {os.getloadavg()[0]:.1f}")
    print("| policy | " + " | ".join(f"N = {n}: median (max) [ms]" for n in sizes) + " |")
    print("| --- |" + " --- |" * len(sizes))
    results = {p: {} for p in policies}
    for n in sizes:
        poses = start_poses(n, args.density, 2 * sim.danger_radius, args.seed)
        for p in policies:
            results[p][n] = measure(p, poses, args.warmup, args.calls)
    for p in policies:
        cells = [f"{results[p][n]['median_ms']:.2f} ({results[p][n]['max_ms']:.2f})"
                 for n in sizes]
        print(f"| {p} | " + " | ".join(cells) + " |")
        rows.extend({"policy": p, "agents": n, **results[p][n]} for n in sizes)
    wall = time.perf_counter() - t_all
    print(f"wall time {wall:.0f} s; load average {os.getloadavg()[0]:.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"density": args.density, "warmup": args.warmup, "calls": args.calls,
                       "seed": args.seed, "xla_flags": os.environ["XLA_FLAGS"],
                       "wall_s": wall, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
