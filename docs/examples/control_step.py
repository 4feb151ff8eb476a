"""Four TurtleBots swap places across a circle, lrcam filtering their own controllers' commands.

Every 0.1 s the team's poses (one shared frame) and what each robot's own controller wants go
through ``ControlStep``; it returns the commands to send: a robot's own where that is safe, the
safety layer's where a collision is coming. The loop then moves each robot along the command
it was sent, as its motors would.

    .venv/bin/python docs/examples/control_step.py         # lrcam (the default policy)
    .venv/bin/python docs/examples/control_step.py none    # the same robots, unfiltered
"""

import sys

import numpy as np

from lrcam.config import SimConfig
from lrcam.control import ControlStep
from lrcam.dynamics import unicycle_step

N, RADIUS, SECONDS = 4, 1.2, 15.0
_angle = 2 * np.pi * np.arange(N) / N
START = np.c_[RADIUS * np.cos(_angle), RADIUS * np.sin(_angle), _angle + np.pi]  # facing in
GOALS = -START[:, :2]  # the opposite side: every path crosses the centre


def go_to_goal(poses, v_max, w_max):
    """Each robot's own controller: full speed, turn towards the goal, stop within 0.1 m of it."""
    dx, dy = (GOALS - poses[:, :2]).T
    error = np.angle(np.exp(1j * (np.arctan2(dy, dx) - poses[:, 2])))  # wrapped to [-pi, pi]
    moving = np.hypot(dx, dy) > 0.1
    turn = np.clip(2.0 * error, -w_max, w_max)
    return np.c_[np.where(moving, v_max, 0.0), np.where(moving, turn, 0.0)]


def run(policy="lrcam"):
    """The episode under ``policy``: the smallest centre distance, each robot's overridden
    steps and its final distance to its goal."""
    sim = SimConfig()  # burger: 0.22 m/s, 2.84 rad/s; danger radius 0.3 m; 10 Hz
    step = ControlStep(sim, policy=policy, num_robots=N)
    poses, closest, overridden = START.copy(), np.inf, np.zeros(N, int)
    for _ in range(round(SECONDS / sim.dt)):
        default = go_to_goal(poses, sim.profile.v_max, sim.profile.w_max)
        command, overriding, _safety = step(poses, default)
        overridden += overriding
        poses = np.asarray(unicycle_step(poses, command[:, 0], command[:, 1], sim.dt), float)
        gaps = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
        closest = min(closest, gaps[~np.eye(N, dtype=bool)].min())
    return {"closest": closest, "overridden": overridden,
            "to_goal": np.linalg.norm(GOALS - poses[:, :2], axis=1), "danger": sim.danger_radius}


if __name__ == "__main__":
    result = run(sys.argv[1] if len(sys.argv) > 1 else "lrcam")
    print(f"smallest distance {result['closest']:.3f} m (danger radius {result['danger']} m)")
    print("control steps overridden per robot:", result["overridden"].tolist())
    print("distance to goal at the end [m]:", np.round(result["to_goal"], 2).tolist())
