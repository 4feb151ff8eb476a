"""Running the scoreboard: one evaluation per (row, policy) cell, each saved as it finishes.

A cell's result is written atomically to ``OUT/cells/<row>__<policy>.json`` with the settings it
ran under (trials, repeats, seed); a second run on the same folder with the same settings skips
the cells already there, so an interrupted scoreboard resumes where it stopped. A cell whose
policy refuses the scene (one line: e.g. more robots than it supports) is recorded as not run,
with that line.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.io import atomic_write_text
from lrcam.policies import Policy
from lrcam.scoreboard.matrix import Row


@dataclass(frozen=True)
class Settings:
    """What every cell runs under. trials x repeats episodes per cell, on ``seed``."""

    trials: int = 100
    repeats: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("trials", "repeats"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


def cell_path(out: Path, row: Row, policy: str) -> Path:
    return out / "cells" / f"{row.slug()}__{policy}.json"


def read_cell(path: Path, settings: Settings) -> dict[str, Any] | None:
    """A saved cell run under ``settings``; None if there is none (or it ran under others)."""
    if not path.is_file():
        return None
    try:
        cell = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None  # a damaged cell is run again
    if not isinstance(cell, dict) or cell.get("settings") != asdict(settings):
        return None
    return cell


def run_cell(row: Row, name: str, policy: Policy, sim: SimConfig, settings: Settings
             ) -> dict[str, Any]:
    """Evaluate ``policy`` (shown as ``name``) on ``row``: the cell record (``result`` as
    ``lrcam evaluate --json`` writes it, or ``not_run`` with the policy's one-line refusal),
    with its wall time and the 1-minute load average at its end (what the timing ran beside)."""
    record: dict[str, Any] = {"row": row.name, "family": row.family, "policy": name,
                              "settings": asdict(settings)}
    start = time.perf_counter()
    try:
        cfg = scenarios.make_config(row.scenario, **row.scenario_options())
        result = evaluate(policy, row.scenario, cfg, sim, trials=settings.trials,
                          repeats=settings.repeats, seed=settings.seed, progress=False)
    except ValueError as err:
        record["not_run"] = str(err)
        return record
    record["result"] = result.as_dict()
    record["wall_s"] = round(time.perf_counter() - start, 1)
    record["load_1min"] = round(os.getloadavg()[0], 2)
    return record


def cells(rows: list[Row], policies: list[str]) -> Iterator[tuple[Row, str]]:
    """Every (row, policy) pair, row by row."""
    for row in rows:
        for name in policies:
            yield row, name


def run_all(out: Path, rows: list[Row], policies: dict[str, Policy], sim: SimConfig,
            settings: Settings, done: Callable[[dict[str, Any], bool], None] | None = None,
            ) -> list[dict[str, Any]]:
    """Run (or reuse) every cell in order; ``done(cell, reused)`` after each. Returns the cells
    finished so far (all of them unless interrupted, in which case the exception propagates
    after the finished ones were saved)."""
    finished: list[dict[str, Any]] = []
    for row, name in cells(rows, list(policies)):
        path = cell_path(out, row, name)
        cell = read_cell(path, settings)
        reused = cell is not None
        if cell is None:
            cell = run_cell(row, name, policies[name], sim, settings)
            atomic_write_text(path, json.dumps(cell, indent=1) + "\n")
        finished.append(cell)
        if done is not None:
            done(cell, reused)
    return finished


def saved_cells(out: Path, rows: list[Row], policies: list[str], settings: Settings
                ) -> list[dict[str, Any]]:
    """The cells of the matrix already saved under ``settings`` (in matrix order)."""
    found = (read_cell(cell_path(out, r, p), settings) for r, p in cells(rows, policies))
    return [c for c in found if c is not None]
