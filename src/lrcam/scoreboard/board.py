"""``lrcam scoreboard``: every policy on every row of the matrix, resumable, then the reports.

:func:`run_scoreboard` builds each policy once, runs the cells that are not saved yet (see
:mod:`lrcam.scoreboard.run`) and writes results.json, scoreboard.md and success_heatmap.png,
also after an interrupt (then marked partial). docs/scoreboard.md has the matrix, the rules and
the measured cost.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from lrcam.cluster.jobs import JobMap, serial, tally
from lrcam.config import SimConfig
from lrcam.io import atomic_write_text
from lrcam.scoreboard import report
from lrcam.scoreboard.matrix import Row
from lrcam.scoreboard.run import Settings, built_policy, run_all, saved_cells

OUTPUTS = ("results.json", "scoreboard.md", "success_heatmap.png")


def write_reports(out: Path, rows: list[Row], policies: list[str], cells: list[dict[str, Any]],
                  settings: Settings, wall_s: float | None, sim: SimConfig | None = None
                  ) -> bool:
    """The three outputs from the cells there are (``sim``: the scoreboard's simulator, before
    each row's overrides); returns whether the matrix is complete."""
    complete = len(cells) == len(rows) * len(policies)
    data = report.results_json(rows, policies, cells, settings, complete, wall_s, sim)
    atomic_write_text(out / "results.json", json.dumps(data, indent=1) + "\n")
    atomic_write_text(out / "scoreboard.md",
                      report.markdown(rows, policies, cells, settings, complete, wall_s))
    title = (f"success, {settings.trials} x {settings.repeats} per cell, seed {settings.seed}"
             + ("" if complete else " (partial)"))
    report.heat_map(rows, policies, cells, out / "success_heatmap.png", title)
    return complete


def run_scoreboard(out: Path, rows: list[Row], policies: list[str], settings: Settings,
                   sim: SimConfig, progress: bool = True,
                   policy_options: dict[str, dict[str, Any]] | None = None,
                   map_jobs: JobMap = serial) -> bool:
    """Run the matrix into ``out`` and write the reports; True when every cell is done.
    ``policy_options``: options per policy name (e.g. a checkpoint for lrcam). ``map_jobs``
    runs the cells not saved yet (:mod:`lrcam.cluster.jobs`; default: here, in order)."""
    options = {name: (policy_options or {}).get(name, {}) for name in policies}
    for name in policies:  # a bad option is refused before any cell runs
        built_policy(name, options[name], sim)
    t0 = time.perf_counter()
    total = len(rows) * len(policies)
    cells: list[dict[str, Any]] = []
    counts = {"done": 0, "failed": 0}
    parallel = map_jobs is not serial
    with tqdm(total=total, desc="scoreboard", disable=not progress, unit="cell") as bar:
        def show(text: str, running: int) -> None:
            if parallel:
                text = f"{tally(running, counts['done'], counts['failed'])}; {text}"
            bar.set_postfix_str(text)
            bar.update(1)

        def done(cell: dict[str, Any], reused: bool, running: int) -> None:
            counts["done"] += 1
            show(f"{cell['row']} / {cell['policy']}" + (" (saved)" if reused else ""), running)

        def failed(label: str, error: str, running: int) -> None:
            counts["failed"] += 1
            tqdm.write(f"lrcam: cell {label} failed: {error}", file=sys.stderr)
            show(f"{label} failed", running)

        try:
            cells = run_all(out, rows, options, sim, settings, done, map_jobs, failed)
        finally:
            if len(cells) < total:  # interrupted or failed: report what is saved, as partial
                write_reports(out, rows, policies,
                              saved_cells(out, rows, policies, settings, sim), settings, None,
                              sim)
    if len(cells) < total:
        return False
    return write_reports(out, rows, policies, cells, settings, time.perf_counter() - t0, sim)
