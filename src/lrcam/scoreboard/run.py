"""Running the scoreboard: one evaluation per (row, policy) cell, each saved as it finishes.

A cell's result is written atomically to ``OUT/cells/<row>__<policy>.json`` with the settings it
ran under (trials, repeats, seed) and its simulator (``sim``: the robot, the delays, the rate
limits and the noise, :meth:`lrcam.config.SimConfig.timing_record`; each row's own,
:meth:`lrcam.scoreboard.matrix.Row.sim_config` of the scoreboard's); a second run on the same
folder with the same settings and simulator skips the cells already there, so an interrupted
scoreboard resumes where it stopped, and a cell of another timing is never reused (a cell
saved before cells recorded ``sim`` counts as run on the default SimConfig). A cell whose
policy refuses the scene (one line: e.g. more robots than it supports) is recorded as not run,
with that line. The cells that are not saved yet are dispatched through a
:data:`lrcam.cluster.jobs.JobMap` (default: one after another in this process; ``--workers`` or
``--address``: as Ray tasks, docs/cluster.md), each saved as its result comes back.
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
from lrcam.cluster.jobs import Job, JobMap, serial
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.io import atomic_write_text
from lrcam.policies import Policy, make_policy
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


# What a cell saved without a ``sim`` record ran on: every cell before timing rows existed.
_UNRECORDED_SIM = SimConfig().timing_record()


def read_cell(path: Path, settings: Settings, sim: SimConfig | None = None
              ) -> dict[str, Any] | None:
    """A saved cell run under ``settings`` on ``sim`` (the row's own; default: SimConfig());
    None if there is none (or it ran under other settings or another simulator)."""
    if not path.is_file():
        return None
    try:
        cell = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None  # a damaged cell is run again
    if not isinstance(cell, dict) or cell.get("settings") != asdict(settings):
        return None
    want = (sim or SimConfig()).timing_record()
    if cell.get("sim", _UNRECORDED_SIM) != want:
        return None
    return cell


def run_cell(row: Row, name: str, policy: Policy, sim: SimConfig, settings: Settings
             ) -> dict[str, Any]:
    """Evaluate ``policy`` (shown as ``name``) on ``row`` with ``sim``, the row's own
    simulator (:meth:`Row.sim_config`): the cell record (``result`` as ``lrcam evaluate
    --json`` writes it, or ``not_run`` with the policy's one-line refusal), with ``sim`` as
    run, its wall time and the 1-minute load average at its end (what the timing ran
    beside)."""
    record: dict[str, Any] = {"row": row.name, "family": row.family, "policy": name,
                              "settings": asdict(settings), "sim": sim.timing_record()}
    start = time.perf_counter()
    trials, repeats = row.episodes(settings.trials, settings.repeats)
    if (trials, repeats) != (settings.trials, settings.repeats):
        record["episodes"] = [trials, repeats]
    try:
        cfg = scenarios.make_config(row.scenario, **row.scenario_options())
        result = evaluate(policy, row.scenario, cfg, sim, trials=trials, repeats=repeats,
                          seed=settings.seed, progress=False)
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


_BUILT: dict[tuple[Any, ...], Policy] = {}


def built_policy(name: str, options: dict[str, Any], sim: SimConfig) -> Policy:
    """The policy ``name`` with ``options``, built once per process (a worker that runs several
    cells of one policy builds and compiles it once)."""
    key = (name, tuple(sorted(options.items())), sim)
    if key not in _BUILT:
        _BUILT[key] = make_policy(name, sim, **options)
    return _BUILT[key]


def cell_job(row: Row, name: str, options: dict[str, Any], sim: SimConfig,
             settings: Settings) -> dict[str, Any]:
    """One cell, wherever it runs: :func:`run_cell` on the row's simulator (``sim``, the
    scoreboard's, with the row's overrides) with the policy built from its name and options
    for it (what a Ray task receives instead of the policy itself)."""
    row_sim = row.sim_config(sim)
    return run_cell(row, name, built_policy(name, options, row_sim), row_sim, settings)


def run_all(out: Path, rows: list[Row], policies: dict[str, dict[str, Any]], sim: SimConfig,
            settings: Settings, done: Callable[[dict[str, Any], bool, int], None] | None = None,
            map_jobs: JobMap = serial,
            failed: Callable[[str, str, int], None] | None = None) -> list[dict[str, Any]]:
    """Run (or reuse) every cell; ``policies`` maps each name to its options, ``sim`` is the
    scoreboard's simulator (each row's cells run on :meth:`Row.sim_config` of it). Saved cells are
    reported first, then each new one as it is saved: ``done(cell, reused, running)``; a cell
    that failed (only a parallel ``map_jobs`` reports one, the others go on) is
    ``failed(label, error, running)`` and is not saved. Returns the cells finished, in matrix
    order (all of them unless one failed or the run was interrupted; an interrupt propagates
    after the finished cells were saved)."""
    order = list(cells(rows, list(policies)))
    finished: dict[int, dict[str, Any]] = {}
    todo: list[int] = []
    for k, (row, name) in enumerate(order):
        cell = read_cell(cell_path(out, row, name), settings, row.sim_config(sim))
        if cell is None:
            todo.append(k)
            continue
        finished[k] = cell
        if done is not None:
            done(cell, True, 0)
    jobs = [Job(f"{order[k][0].name} / {order[k][1]}",
                (order[k][0], order[k][1], policies[order[k][1]], sim, settings)) for k in todo]
    for result in map_jobs(cell_job, jobs):
        k = todo[result.index]
        if result.error is not None:
            if failed is not None:
                failed(jobs[result.index].label, result.error, result.running)
            continue
        row, name = order[k]
        atomic_write_text(cell_path(out, row, name), json.dumps(result.value, indent=1) + "\n")
        finished[k] = result.value
        if done is not None:
            done(result.value, False, result.running)
    return [finished[k] for k in sorted(finished)]


def saved_cells(out: Path, rows: list[Row], policies: list[str], settings: Settings,
                sim: SimConfig | None = None) -> list[dict[str, Any]]:
    """The cells of the matrix already saved under ``settings`` on the scoreboard's ``sim``
    (default: SimConfig(); each row's own overrides applied), in matrix order."""
    base = sim or SimConfig()
    found = (read_cell(cell_path(out, r, p), settings, r.sim_config(base))
             for r, p in cells(rows, policies))
    return [c for c in found if c is not None]
