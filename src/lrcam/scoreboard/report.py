"""The scoreboard's outputs: results.json, scoreboard.md (one table per metric, the best policy
of each row in bold) and the success heat map.

Which figure a cell shows: the metric's mean over repeats, over the robots that run the safety
layer (in a mixed-team row the others' success has its own table). "Best" is the highest
success, team success and minimum separation, and the lowest collision and timeout rate; the
lowest restrictiveness and extra time to goal are sought only among the policies whose success is
within :data:`SAFE_MARGIN` of the row's best (a policy that lets robots collide is not "least
restrictive"), and ``none`` never counts for those two.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from lrcam.config import SimConfig
from lrcam.scoreboard.matrix import Row
from lrcam.scoreboard.run import Settings

# (metric, title, higher is better)
TABLES = (
    ("success_rate", "Success rate (per robot)", True),
    ("team_success_rate", "Team success (share of episodes in which every robot succeeded)",
     True),
    ("collision_rate", "Collision rate (per robot)", False),
    ("obstacle_collision_rate", "Obstacle collision rate (per robot; within the collision rate; "
     "- for cells run before obstacles existed)", False),
    ("timeout_rate", "Timeout rate (per robot)", False),
    ("restrictiveness", "Restrictiveness factor", False),
    ("extra_time_to_goal_s", "Extra time to goal [s]", False),
    ("min_separation_m", "Minimum separation [m]", True),
)
# Restrictiveness and extra time are compared among policies this close to the best success.
SAFE_MARGIN = 0.01
_AMONG_SAFE = {"restrictiveness", "extra_time_to_goal_s"}


def metric_of(cell: dict[str, Any] | None, metric: str, group: str = "filtered"
              ) -> float | None:
    """The cell's mean of ``metric``: over its filtered robots when the row has groups (a mixed
    team), else over all robots; None when not run or undefined."""
    mean = _stat_of(cell, metric, group).get("mean")
    return None if mean is None else float(mean)


def _stat_of(cell: dict[str, Any] | None, metric: str, group: str = "filtered"
             ) -> dict[str, Any]:
    """The cell's {mean, std} of ``metric`` for ``group`` (or all robots without groups); {}
    when the cell did not run."""
    if cell is None or "result" not in cell:
        return {}
    result = cell["result"]
    return result.get("groups", {}).get(group, result).get(metric) or {}


def _at_least(value: float | None, bound: float) -> bool:
    return value is not None and value >= bound


def best_policies(by_policy: dict[str, dict[str, Any] | None], metric: str, higher: bool
                  ) -> set[str]:
    """The policies holding the row's best value of ``metric`` (ties all count)."""
    values = {p: metric_of(c, metric) for p, c in by_policy.items()}
    if metric in _AMONG_SAFE:
        succ = {p: metric_of(c, "success_rate") for p, c in by_policy.items()}
        known = [s for s in succ.values() if s is not None]
        top = max(known) if known else math.inf
        values = {p: v for p, v in values.items()
                  if p != "none" and _at_least(succ[p], top - SAFE_MARGIN)}
    finite = {p: v for p, v in values.items() if v is not None and math.isfinite(v)}
    if not finite:
        return set()
    best = max(finite.values()) if higher else min(finite.values())
    return {p for p, v in finite.items() if round(v, 3) == round(best, 3)}


def _text(cell: dict[str, Any] | None, metric: str, group: str = "filtered") -> str:
    if cell is None:
        return "…"
    if "not_run" in cell:
        return "n/a"
    v = metric_of(cell, metric, group)
    if v is None:
        return "-"
    std = _stat_of(cell, metric).get("std") if group == "filtered" else None
    return f"{v:.3f}" + (f" ± {std:.3f}" if std else "")


def table(rows: list[Row], policies: list[str], grid: dict[tuple[str, str], dict[str, Any]],
          metric: str, higher: bool, group: str = "filtered") -> str:
    """One markdown table: a line per row, a column per policy, the best in bold."""
    lines = ["| scene | " + " | ".join(policies) + " |",
             "|---|" + "---|" * len(policies)]
    for row in rows:
        by_policy = {p: grid.get((row.name, p)) for p in policies}
        best = best_policies(by_policy, metric, higher) if group == "filtered" else set()
        texts = [_text(by_policy[p], metric, group) for p in policies]
        texts = [f"**{t}**" if p in best else t for p, t in zip(policies, texts, strict=True)]
        lines.append(f"| {row.name} | " + " | ".join(texts) + " |")
    return "\n".join(lines) + "\n"


def markdown(rows: list[Row], policies: list[str], cells: list[dict[str, Any]],
             settings: Settings, complete: bool, wall_s: float | None) -> str:
    grid = {(c["row"], c["policy"]): c for c in cells}
    head = [f"# Scoreboard: {len(rows)} scenes x {len(policies)} policies",
            "",
            f"{settings.trials} trials x {settings.repeats} repeats per cell, seed "
            f"{settings.seed}; mean ± std over repeats; the best of each row in bold (see "
            "docs/scoreboard.md for the rules). `n/a`: the policy refuses the scene (see "
            "results.json). In mixed-team rows every figure is over the robots that run the "
            "safety layer; the others' success has its own table. A row whose name ends in "
            "(T x R) runs at most T trials x R repeats per cell (the fleets)."]
    if not complete:
        head += ["", f"**Partial: {len(cells)} of {len(rows) * len(policies)} cells** "
                 "(`…` = not run yet); run the same command again to finish it."]
    elif wall_s is not None:
        head += ["", f"Wall time of this run: {wall_s / 60:.1f} min."]
    head += cells_time(cells)
    parts = ["\n".join(head) + "\n"]
    for metric, title, higher in TABLES:
        parts.append(f"## {title}\n\n" + table(rows, policies, grid, metric, higher))
    mixed = [r for r in rows if r.filtered]
    if mixed:
        parts.append("## Mixed teams: success of the robots that do not run the safety layer\n\n"
                     + table(mixed, policies, grid, "success_rate", True, group="unfiltered"))
    return "\n".join(parts)


def cells_time(cells: list[dict[str, Any]]) -> list[str]:
    """A line on the cells' own evaluation time (their sum: what a resumed run took in all)."""
    timed = [c for c in cells if "wall_s" in c]
    if not timed:
        return []
    loads = [c["load_1min"] for c in timed]
    return ["", f"Evaluation time of the {len(timed)} timed cells: "
            f"{sum(c['wall_s'] for c in timed) / 60:.1f} min in all (the sum of each cell's "
            f"wall time; 1-minute load average at a cell's end {min(loads):.1f} to "
            f"{max(loads):.1f} on this machine)."]


def results_json(rows: list[Row], policies: list[str], cells: list[dict[str, Any]],
                 settings: Settings, complete: bool, wall_s: float | None,
                 sim: SimConfig | None = None) -> dict[str, Any]:
    """The settings, the scoreboard's simulator (``sim``, default SimConfig(); a row's ``sim``
    overrides it, and each cell records the simulator it ran on), the rows and the cells."""
    return {
        "settings": asdict(settings),
        "sim": (sim or SimConfig()).timing_record(),
        "complete": complete,
        "wall_time_s": wall_s,
        "policies": policies,
        "rows": [{"name": r.name, "family": r.family, "scenario": r.scenario,
                  "agents": r.agents, "options": dict(r.options), "sim": dict(r.sim)}
                 for r in rows],
        "cells": cells,
    }


def heat_map(rows: list[Row], policies: list[str], cells: list[dict[str, Any]], path: Path,
             title: str) -> None:
    """Success per scene (lines) and policy (columns), written to ``path``."""
    import numpy as np

    from lrcam import plotting

    grid = {(c["row"], c["policy"]): c for c in cells}
    values = np.array([[metric_of(grid.get((r.name, p)), "success_rate") for p in policies]
                       for r in rows], dtype=float)
    plotting.plot_heat_map(values, [r.name for r in rows], policies, path, title,
                           label="success rate")
