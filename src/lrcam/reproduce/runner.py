"""``lrcam reproduce``: run a plan's parts in order (experiment, then its figures and report
section) and rewrite the report after each one. Every number in the report is written beside
the command that reproduces it alone; docs/results/reproduce/report.md is a full run. The
report is written before the first part too, so a run stopped at any point (Ctrl-C, an error,
kill -9) leaves a report that says it is partial, never an earlier run's complete one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lrcam.config import SimConfig
from lrcam.reproduce import experiments, figures, report, sections
from lrcam.reproduce.lab import CHECKPOINTS, TRAINING_LOGS, Lab, Plan
from lrcam.reproduce.sections import Section

# Each part of lab.PARTS, in the same order: the experiment that measures, the figures drawn
# from its record (or None), and the section that reports it.
STEPS: dict[str, tuple[Callable[[Lab], Any], Callable[[Any, Plan, Path], None] | None,
                       Callable[[Any, Plan], Section]]] = {
    "fig2": (experiments.fig2_baselines, figures.fig2, sections.fig2),
    "fig3": (experiments.fig3_partial, figures.fig3, sections.fig3),
    "table1": (experiments.table1_unseen, None, sections.table1),
    "reward": (experiments.tables23_reward, None, sections.ablation),
    "history": (experiments.table4_history, None, sections.ablation),
    "moderate": (experiments.moderate_and_variants, None, sections.moderate),
    "trajectories": (experiments.trajectories, figures.trajectories, sections.trajectories),
    "training": (experiments.training_cost, None, sections.training),
}


def run_part(key: str, lab: Lab) -> Section:
    """Run one part: its experiment, its figures into ``lab.out``, its section (timed)."""
    t0 = time.perf_counter()
    experiment, draw, section = STEPS[key]
    record = experiment(lab)
    if draw is not None:
        draw(record, lab.plan, lab.out)
    done = section(record, lab.plan)
    done.wall_s = time.perf_counter() - t0
    return done


def run(out: str | Path, plan: Plan, sim: SimConfig | None = None, progress: bool = True,
        training_logs: str | Path | None = None, command: str = "",
        log: Callable[[str], None] = print) -> Path:
    """Run the plan's parts into ``out`` and write ``out/report.md`` (returned) and
    ``out/results.json`` (every evaluation, as ``lrcam evaluate --json`` writes it)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sim = sim or SimConfig()
    missing = [str(p) for p in CHECKPOINTS.values() if not p.exists()]
    if missing:
        raise ValueError(f"shipped policy missing: {missing[0]}")
    lab = Lab(out, plan, sim, progress, Path(training_logs) if training_logs else TRAINING_LOGS)
    done: list[Section] = []
    sw = report.software()  # before the run: the code that made the numbers
    t_all = time.perf_counter()

    def write(stopped: str = "") -> None:
        report.write(out, plan, lab.results, done, time.perf_counter() - t_all, command, sw,
                     stopped)

    # At once (so an earlier run's report in ``out`` never stands for this one), after every
    # part (an interrupted or killed run keeps what it finished, marked partial), and when a
    # part is interrupted or fails (saying so).
    write()
    for key in plan.planned:
        try:
            log(f"reproduce: {key} ...")
            done.append(run_part(key, lab))
        except KeyboardInterrupt:
            write(f"was interrupted during {key}")
            raise
        except Exception as err:
            reason = " ".join(f"{type(err).__name__}: {err}".split())[:200]
            write(f"failed during {key} ({reason})")
            raise
        log(f"reproduce: {key} done in {done[-1].wall_s:.0f} s")
        write()
    return out / "report.md"
