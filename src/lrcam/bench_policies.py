"""``lrcam bench policy``: the latency of one control step (:class:`lrcam.control.ControlStep`),
every policy side by side at several team sizes, in one run (ratios are fair on a noisy machine).
"""

from __future__ import annotations

import itertools
import math
import statistics
from dataclasses import fields
from typing import Any

import jax
import numpy as np

from lrcam import scenarios
from lrcam.bench import machine_info, time_calls
from lrcam.checks import positive_float, positive_int
from lrcam.config import SimConfig
from lrcam.control import ControlStep

# Robots per m^2 of the random poses: the random scenario's dense preset.
POLICY_DENSITY = scenarios.random.PRESETS["dense"]
_POSE_CANDIDATES = 64  # candidates drawn at once for one robot
_POSE_BATCHES = 64  # batches tried per robot before the density is refused


def policy_poses(n: int, density: float = POLICY_DENSITY, min_distance: float | None = None,
                 seed: int = 0) -> np.ndarray:
    """``n`` poses [x, y, heading] (shape [n, 3]): centres uniform in a square of side
    sqrt(n / density) m centred on the origin, no two closer than ``min_distance`` (default
    ``SimConfig().danger_radius``), headings uniform in [-pi, pi). Sequential rejection sampling
    with ``numpy.random.default_rng(seed)``, a batch of candidates per robot; a one-line
    ValueError where the density leaves no room."""
    positive_int(n, "number of robots")
    density = positive_float(density, "density [robots/m^2]")
    d = SimConfig().danger_radius if min_distance is None else float(min_distance)
    side = math.sqrt(n / density)
    rng = np.random.default_rng(seed)
    pts = np.empty((n, 2))
    for k in range(n):
        for _ in range(_POSE_BATCHES):
            cand = rng.uniform(-side / 2, side / 2, (_POSE_CANDIDATES, 2))
            gap = np.linalg.norm(cand[:, None, :] - pts[None, :k, :], axis=-1)  # [M, k]
            good = np.flatnonzero(np.all(gap >= d, axis=1))
            if good.size:
                pts[k] = cand[good[0]]
                break
        else:
            raise ValueError(f"could not place {n} robots at least {d:g} m apart at "
                             f"{density:g} robots/m^2 (a square of side {side:.3g} m); "
                             "give a lower density")
    return np.c_[pts, rng.uniform(-np.pi, np.pi, n)]


def check_policy_names(policies: Any) -> list[str]:
    """Registered policy names (:data:`lrcam.policies.REGISTRY`), at least one, duplicates
    dropped in order; a one-line ValueError naming an unknown one and listing the known."""
    from lrcam.policies import policy_names

    names = [policies] if isinstance(policies, str) else list(policies)
    if not names:
        raise ValueError("no policy to time: give at least one, e.g. lrcam,orca,hj-pairwise")
    known = policy_names()
    for name in names:
        if name not in known:
            raise ValueError(f"unknown policy {name!r} (known: {', '.join(known)})")
    return list(dict.fromkeys(names))


def check_agent_counts(agents: Any) -> list[int]:
    """Robot counts, each an integer >= 1, at least one, duplicates dropped in order; a
    one-line ValueError naming a bad one."""
    counts = [agents] if isinstance(agents, int | np.integer) else list(agents)
    if not counts:
        raise ValueError("no robot count to time: give at least one, e.g. 8,64,256")
    return list(dict.fromkeys(positive_int(n, "robot count") for n in counts))


def bench_policy(policies: Any = ("lrcam",), agents: Any = (8,), repeats: int = 30,
                 density: float = POLICY_DENSITY, checkpoint: str | None = None,
                 seed: int = 0, obstacles: int = 0) -> dict[str, Any]:
    """Latency of one :class:`~lrcam.control.ControlStep` call (``ControlStep(SimConfig(),
    policy=P, num_robots=N)``) for every policy P and robot count N, all in this process.

    Per N: start poses from :func:`policy_poses` (``density``, ``seed``), default commands
    (v_max, 0), and one random walk of the poses (0.01 per coordinate and call), the same for
    every policy, so no call repeats an input. Each policy's first call (on the start poses)
    compiles and is timed alone (``first_call_s``); then ``repeats`` timed calls per policy,
    the policies taking turns call by call so all see the same machine load. ``checkpoint``
    goes to the policies that take one (lrcam, lrcam-shield). ``obstacles``: that many solid
    rectangles (sides 0.3 to 1 m, any rotation: 4 wall segments each, the ``clutter`` scene's)
    strewn over the square, the same for every policy (:meth:`ControlStep.set_obstacles`).

    Returns ``cells`` (one per (policy, N): policy, agents, median_ms, p99_ms, first_call_s,
    repeats, in the order N then policy) with the policies, counts, repeats, density,
    ``min_distance_m``, ``machine`` and ``jax``. Bad names or counts: a one-line ValueError,
    before anything is built.
    """
    names = check_policy_names(policies)
    counts = check_agent_counts(agents)
    positive_int(repeats, "repeats")
    if isinstance(obstacles, bool) or not isinstance(obstacles, int) or obstacles < 0:
        raise ValueError(f"number of obstacles must be an integer >= 0, got {obstacles!r}")
    options = _checkpoint_options(names, checkpoint)
    sim = SimConfig()
    cells: list[dict[str, Any]] = []
    for n in counts:
        poses = policy_poses(n, density, sim.danger_radius, seed)
        walls = _rectangles(obstacles, math.sqrt(n / density), seed)
        cells.extend(_policy_cells(sim, names, poses, repeats, options, seed, walls))
    return {
        "cells": cells,
        "obstacles": obstacles,
        "policies": names,
        "agents": counts,
        "repeats": repeats,
        "density": density,
        "min_distance_m": sim.danger_radius,
        "machine": machine_info(),
        "jax": jax.__version__,
    }


def _checkpoint_options(names: list[str], checkpoint: str | None) -> dict[str, dict[str, Any]]:
    """Per policy name, the keyword options of its ControlStep: ``checkpoint`` for those whose
    options class has that field; a ValueError if one is given and no policy takes it."""
    from lrcam.policy_options import OPTIONS

    takes = [p for p in names
             if "checkpoint" in {f.name for f in fields(OPTIONS[p])}]
    if checkpoint is not None and not takes:
        raise ValueError(f"--checkpoint applies to lrcam and lrcam-shield, not to "
                         f"{', '.join(names)}")
    return {p: ({"checkpoint": checkpoint} if p in takes and checkpoint is not None else {})
            for p in names}


def _rectangles(k: int, side: float, seed: int) -> np.ndarray:
    """``k`` random solid rectangles in a square of ``side`` centred on the origin, as wall
    segments [4 k, 4]."""
    from lrcam.scenarios.indoor import rectangle

    rng = np.random.default_rng(seed + 2)
    size = rng.uniform(0.3, 1.0, (k, 2))
    centre = rng.uniform(-side / 2, side / 2, (k, 2))
    angle = rng.uniform(0, math.pi, k)
    parts = [rectangle(centre[i, 0], centre[i, 1], size[i, 0], size[i, 1], angle[i])
             for i in range(k)]
    return np.concatenate(parts) if parts else np.zeros((0, 4))


def _policy_cells(sim: SimConfig, names: list[str], poses: np.ndarray, repeats: int,
                  options: dict[str, dict[str, Any]], seed: int,
                  walls: np.ndarray) -> list[dict[str, Any]]:
    """The cells of one robot count: every policy's ControlStep built and its first call timed
    alone, then ``repeats`` timed calls each, the policies in turn (one :func:`time_calls`)."""
    n = len(poses)
    default = np.tile([sim.profile.v_max, 0.0], (n, 1))
    rng = np.random.default_rng(seed + 1)
    walk = [poses]
    for _ in range(repeats):
        walk.append(walk[-1] + rng.normal(0, 0.01, poses.shape))
    steps = [ControlStep(sim, policy=p, num_robots=n, **options[p]) for p in names]
    for step in steps:
        step.set_obstacles(walls)

    def first_call(step: ControlStep) -> float:  # it compiles: timed alone
        return time_calls(lambda: step(walk[0], default), 1, warmup=0).times[0]

    first = [first_call(step) for step in steps]
    turn = itertools.cycle(range(len(steps)))
    calls = [0] * len(steps)
    now = 0

    def setup() -> None:  # untimed: whose turn it is, and its next input
        nonlocal now
        now = next(turn)
        calls[now] += 1

    timing = time_calls(lambda: steps[now](walk[calls[now]], default), repeats * len(steps),
                        warmup=0, setup=setup)
    cells = []
    for i, p in enumerate(names):
        times = timing.times[i::len(names)]
        cells.append({"policy": p, "agents": n,
                      "median_ms": 1e3 * statistics.median(times),
                      "p99_ms": 1e3 * float(np.quantile(times, 0.99)),
                      "first_call_s": first[i], "repeats": len(times)})
    return cells


def policy_table(result: dict[str, Any]) -> str:
    """The text form of a :func:`bench_policy` result: a title line, an aligned markdown table
    (a row per robot count, a column per policy, each cell "median ms (p99 ms)"), the first
    calls' seconds and the machine."""
    names, counts = result["policies"], result["agents"]
    by = {(c["policy"], c["agents"]): c for c in result["cells"]}
    rows = [["robots", *names]]
    rows += [[str(n), *(f"{by[p, n]['median_ms']:.2f} ms ({by[p, n]['p99_ms']:.2f} ms)"
                        for p in names)] for n in counts]
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]

    def line(cols: list[str]) -> str:
        return "| " + " | ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True)) + " |"

    first = "; ".join(f"{n} robots: " + ", ".join(f"{p} {by[p, n]['first_call_s']:.2f}"
                                                 for p in names) for n in counts)
    m = result["machine"]
    return "\n".join([
        f"control-step latency, median (p99) of {result['repeats']} timed calls; random poses, "
        f"{result['density']:g} robots/m^2, at least {result['min_distance_m']:g} m apart"
        + (f"; {result['obstacles']} rectangles ({4 * result['obstacles']} wall segments)"
           if result.get("obstacles") else ""),
        line(rows[0]),
        "| " + " | ".join("-" * (w - 1) + ":" for w in widths) + " |",
        *(line(r) for r in rows[1:]),
        f"first call (compiles, not timed) [s]: {first}",
        f"machine: Python {m['python']}, jax {m['jax']}, {m['cpu_count']} cores, "
        f"XLA_FLAGS={m['xla_flags']!r}",
    ])
