"""Write a suite of varied custom layouts (TOML) for `lrcam evaluate --scenario-file DIR`.

A check of generality on scenes no training, validation or scoreboard row holds: eight layout
families, 2 to 20 robots, starts and goals at least `--spacing` apart, some robots frozen, some
following a path through one waypoint. The families (docs/results/lrcam-history.md, "A suite
of layouts"):

- square: starts and goals uniform in a square (0.1 to 0.3 robots per m^2), facing the goal or not
- swap: two facing lines exchange sides (goals mirrored, possibly shuffled along the line)
- cross: two streams cross at 60 to 120 degrees
- pairs: head-on pairs at random places and angles, lateral offsets up to 0.4 m
- circle: antipodal goals on a circle of radius 1.5 to 3.5 m, angles and radii jittered
- grid: robots on a grid, goals a random permutation of the grid's cells
- blocks: four groups in the corners of a square cross to the opposite corners
- crowd: a square with 10 to 30 % of its robots frozen in the way

    python scripts/layout_suite.py --out /tmp/suite --layouts 240 --seed 1
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

Layout = tuple[np.ndarray, np.ndarray, np.ndarray]  # starts (N, 3), goals (N, 2), frozen (N,)


def _far_apart(p: np.ndarray, spacing: float) -> bool:
    diff = p[:, None, :] - p[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1]) + np.eye(len(p)) * 1e9
    return bool(dist.min() >= spacing)


def _heading(rng: np.random.Generator, starts: np.ndarray, goals: np.ndarray, jitter: float
             ) -> np.ndarray:
    to_goal = np.arctan2(goals[:, 1] - starts[:, 1], goals[:, 0] - starts[:, 0])
    return to_goal + rng.uniform(-jitter, jitter, len(starts))


def _uniform(rng: np.random.Generator, n: int, side: float, spacing: float) -> np.ndarray:
    for _ in range(10_000):
        p = rng.uniform(-side / 2, side / 2, (n, 2))
        if _far_apart(p, spacing):
            return p
    raise RuntimeError(f"cannot place {n} robots {spacing} m apart in a {side:.1f} m square")


def square(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    side = max(3.0, math.sqrt(n / rng.uniform(0.1, 0.3)))
    s, g = _uniform(rng, n, side, spacing), _uniform(rng, n, side, spacing)
    jitter = math.pi if rng.random() < 0.5 else 0.3
    return np.c_[s, _heading(rng, s, g, jitter)], g, np.zeros(n, bool)


def swap(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    half = (n + 1) // 2
    along = (np.arange(half) - (half - 1) / 2) * rng.uniform(spacing, 1.2 * spacing)
    end = rng.uniform(1.5, 3.0)
    shift = rng.uniform(-0.2, 0.2)
    left = np.c_[np.full(half, -end), along]
    right = np.c_[np.full(n - half, end), along[: n - half] + shift]
    starts = np.r_[left, right]
    goals = np.r_[np.c_[np.full(half, end), along], np.c_[np.full(n - half, -end),
                                                         along[: n - half] + shift]]
    if rng.random() < 0.5:  # each line arrives in another order
        goals[:half] = goals[:half][rng.permutation(half)]
    return np.c_[starts, _heading(rng, starts, goals, 0.2)], goals, np.zeros(n, bool)


def cross(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    half = max(1, n // 2)
    angle = math.radians(rng.uniform(60, 120))
    length = rng.uniform(4.0, 7.0) + n * spacing / 2  # the streams meet past their width
    starts, goals = [], []
    for k, count in enumerate((half, n - half)):
        a = k * angle
        u, w = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        off = (np.arange(count) - (count - 1) / 2) * rng.uniform(spacing, 1.3 * spacing)
        back = rng.uniform(0, 0.5, count)
        starts.append(-(length / 2 + back)[:, None] * u + off[:, None] * w)
        goals.append(length / 2 * u + off[:, None] * w)
    s, g = np.concatenate(starts), np.concatenate(goals)
    return np.c_[s, _heading(rng, s, g, 0.1)], g, np.zeros(n, bool)


def pairs(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    side = max(4.0, math.sqrt(n / 0.12))
    for _ in range(10_000):
        centres = rng.uniform(-side / 3, side / 3, (max(1, n // 2), 2))
        a = rng.uniform(-math.pi, math.pi, len(centres))
        half = rng.uniform(1.2, 2.5, len(centres))
        u = np.c_[np.cos(a), np.sin(a)]
        w = np.c_[-np.sin(a), np.cos(a)] * rng.uniform(-0.4, 0.4, len(centres))[:, None] / 2
        s = np.r_[centres - half[:, None] * u + w, centres + half[:, None] * u - w][:n]
        g = np.r_[centres + half[:, None] * u + w, centres - half[:, None] * u - w][:n]
        if n % 2:
            s = np.r_[s, rng.uniform(-side / 2, side / 2, (1, 2))]
            g = np.r_[g, rng.uniform(-side / 2, side / 2, (1, 2))]
        if _far_apart(s, spacing) and _far_apart(g, spacing):
            return np.c_[s, _heading(rng, s, g, 0.1)], g, np.zeros(n, bool)
    raise RuntimeError(f"cannot place {n} robots in pairs")


def circle(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    r = max(rng.uniform(1.5, 3.5), 1.4 * spacing / (2 * math.sin(math.pi / n)))
    for _ in range(10_000):
        a = 2 * math.pi * (np.arange(n) + rng.uniform(-0.2, 0.2, n)) / n
        rad = r + rng.uniform(-0.2, 0.2, n)
        s = np.c_[rad * np.cos(a), rad * np.sin(a)]
        g = -s + rng.uniform(-0.2, 0.2, (n, 2))
        if _far_apart(s, spacing) and _far_apart(g, spacing):
            return np.c_[s, _heading(rng, s, g, 0.3)], g, np.zeros(n, bool)
    raise RuntimeError(f"cannot place {n} robots on a circle")


def grid(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    cols = math.ceil(math.sqrt(n))
    step = rng.uniform(spacing, 1.6 * spacing)
    cells = np.array([(i % cols, i // cols) for i in range(n)], float) * step
    cells -= cells.mean(axis=0)
    goals = cells[rng.permutation(n)]
    heading = rng.uniform(-math.pi, math.pi, n)
    return np.c_[cells, heading], goals, np.zeros(n, bool)


def blocks(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    corner = rng.uniform(2.0, 3.5)
    per = [n // 4 + (k < n % 4) for k in range(4)]
    starts, goals = [], []
    for k, count in enumerate(per):
        if count == 0:
            continue
        c = corner * np.array([math.cos(math.pi / 4 + k * math.pi / 2),
                               math.sin(math.pi / 4 + k * math.pi / 2)])
        cols = math.ceil(math.sqrt(count))
        off = np.array([(i % cols, i // cols) for i in range(count)], float) * spacing
        off -= off.mean(axis=0)
        starts.append(c + off)
        goals.append(-c + off)
    s, g = np.concatenate(starts), np.concatenate(goals)
    return np.c_[s, _heading(rng, s, g, 0.2)], g, np.zeros(n, bool)


def crowd(rng: np.random.Generator, n: int, spacing: float) -> Layout:
    starts, goals, _ = square(rng, n, spacing)
    frozen = np.zeros(n, bool)
    frozen[rng.permutation(n)[: max(1, round(n * rng.uniform(0.1, 0.3)))]] = True
    return starts, goals, frozen


FAMILIES: dict[str, Callable[[np.random.Generator, int, float], Layout]] = {
    "square": square, "swap": swap, "cross": cross, "pairs": pairs, "circle": circle,
    "grid": grid, "blocks": blocks, "crowd": crowd}


def _clear_of_frozen(starts: np.ndarray, goals: np.ndarray, frozen: np.ndarray, d: float
                     ) -> bool:
    moving_goals = goals[~frozen]
    diff = moving_goals[:, None, :] - starts[frozen][None, :, :2]
    return bool(np.hypot(diff[..., 0], diff[..., 1]).min(initial=1e9) > d + 0.05)


def toml(starts: np.ndarray, goals: np.ndarray, frozen: np.ndarray, paths: np.ndarray,
         rng: np.random.Generator) -> str:
    lines = ["stop_and_stay = true", ""]
    for k in range(len(starts)):
        x, y, h = starts[k]
        h = math.remainder(h, 2 * math.pi)
        lines += ["[[robot]]", f"start = [{x:.4f}, {y:.4f}, {h:.4f}]"]
        if frozen[k]:
            lines.append("frozen = true")
        elif paths[k]:
            mid = (starts[k, :2] + goals[k]) / 2 + rng.uniform(-0.8, 0.8, 2)
            lines += ['controller = "path"',
                      f"waypoints = [[{mid[0]:.4f}, {mid[1]:.4f}], "
                      f"[{goals[k, 0]:.4f}, {goals[k, 1]:.4f}]]"]
        else:
            lines.append(f"goal = [{goals[k, 0]:.4f}, {goals[k, 1]:.4f}]")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder to write the *.toml files to")
    ap.add_argument("--layouts", type=int, default=240, help="layouts, spread over the families")
    ap.add_argument("--min-agents", type=int, default=2, help="fewest robots in a layout")
    ap.add_argument("--max-agents", type=int, default=20, help="most robots in a layout")
    ap.add_argument("--spacing", type=float, default=0.7, help="least start (and goal) gap [m]")
    ap.add_argument("--paths", type=float, default=0.2, help="share of path followers")
    ap.add_argument("--seed", type=int, default=1, help="random seed")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(FAMILIES)
    for i in range(args.layouts):
        family = names[i % len(names)]
        low = 3 if family == "crowd" else args.min_agents
        while True:
            n = int(rng.integers(low, args.max_agents + 1))
            starts, goals, frozen = FAMILIES[family](rng, n, args.spacing)
            if (_far_apart(starts[:, :2], args.spacing) and _far_apart(goals, args.spacing)
                    and _clear_of_frozen(starts, goals, frozen, 0.3)):
                break
        paths = (rng.random(n) < args.paths) & ~frozen
        (out / f"{family}_{i:03d}_n{n:02d}.toml").write_text(toml(starts, goals, frozen, paths,
                                                                  rng))
    print(f"{args.layouts} layouts in {out}")


if __name__ == "__main__":
    main()
