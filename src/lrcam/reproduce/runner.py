"""``lrcam reproduce``: run a plan's parts in order (experiment, then its figures and report
section) and rewrite the report after each one. Every number in the report is written beside
the command that reproduces it alone; docs/results/reproduce/report.md is a full run. The
report is written before the first part too, so a run stopped at any point (Ctrl-C, an error,
kill -9) leaves a report that says it is partial, never an earlier run's complete one.

With a parallel :data:`lrcam.cluster.jobs.JobMap` (``--workers``, ``--address``) the parts run
at once, each in its own lab (so an evaluation two parts share runs twice), and are presented
here as each comes back; a part that fails is reported and the others go on (docs/cluster.md).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lrcam.cluster.jobs import Job, JobMap, serial, tally
from lrcam.config import SimConfig
from lrcam.io import atomic_write_bytes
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


class PartsFailed(RuntimeError):
    """Parts of a parallel run failed (the others finished and are in the report)."""


def run_part(key: str, lab: Lab) -> Section:
    """Run one part: its experiment, its figures into ``lab.out``, its section (timed)."""
    t0 = time.perf_counter()
    done = present(key, STEPS[key][0](lab), lab)
    done.wall_s = time.perf_counter() - t0
    return done


def present(key: str, record: Any, lab: Lab) -> Section:
    """A part's figures (into ``lab.out``) and section, from its experiment's record."""
    _, draw, section = STEPS[key]
    if draw is not None:
        draw(record, lab.plan, lab.out)
    return section(record, lab.plan)


def measure_alone(key: str, plan: Plan, sim: SimConfig, training_logs: Path | None
                  ) -> tuple[Any, list[dict[str, Any]], dict[str, bytes], float]:
    """One part's experiment in a lab of its own, in any process on any machine: its record,
    its evaluations, the files it wrote (name -> bytes) and its wall time."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="lrcam-part-") as tmp:
        lab = Lab(Path(tmp), plan, sim, False, training_logs or TRAINING_LOGS)
        record = STEPS[key][0](lab)
        files = {f.name: f.read_bytes() for f in Path(tmp).iterdir() if f.is_file()}
    return record, lab.results, files, time.perf_counter() - t0


def _run_parallel(lab: Lab, map_jobs: JobMap, done: list[Section],
                  write: Callable[[str], None], log: Callable[[str], None],
                  training_logs: Path | None) -> None:
    """Every part through ``map_jobs``; each presented (and the report rewritten) as it comes
    back, in the plan's order in the report. Raises :class:`PartsFailed` after the others."""
    keys = list(lab.plan.planned)
    jobs = [Job(key, (key, lab.plan, lab.sim, training_logs)) for key in keys]
    finished: dict[str, tuple[Section, list[dict[str, Any]]]] = {}
    failures: list[str] = []
    log(f"reproduce: {', '.join(keys)} at once ...")
    for result in map_jobs(measure_alone, jobs):
        key = keys[result.index]
        if result.error is not None:
            failures.append(f"{key} ({result.error})")
            log(f"reproduce: {key} failed: {result.error}")
        else:
            t0 = time.perf_counter()
            record, results, files, wall_s = result.value
            for name, data in files.items():
                atomic_write_bytes(lab.out / name, data)
            section = present(key, record, lab)
            section.wall_s = wall_s + time.perf_counter() - t0
            finished[key] = (section, results)
            done[:] = [finished[k][0] for k in keys if k in finished]
            lab.results[:] = [r for k in keys if k in finished for r in finished[k][1]]
            log(f"reproduce: {key} done in {section.wall_s:.0f} s")
        log(f"reproduce: {tally(result.running, len(finished), len(failures))}")
        write("")
    if failures:
        reason = " ".join("; ".join(failures).split())[:300]
        write(f"failed during {reason}")
        raise PartsFailed(f"{len(failures)} of {len(keys)} parts failed: {reason}")


def run(out: str | Path, plan: Plan, sim: SimConfig | None = None, progress: bool = True,
        training_logs: str | Path | None = None, command: str = "",
        log: Callable[[str], None] = print, map_jobs: JobMap = serial) -> Path:
    """Run the plan's parts into ``out`` and write ``out/report.md`` (returned) and
    ``out/results.json`` (every evaluation, as ``lrcam evaluate --json`` writes it).
    ``map_jobs``: the default runs the parts here in order; another runs them through it
    (:func:`_run_parallel`)."""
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
    if map_jobs is not serial:
        try:
            _run_parallel(lab, map_jobs, done, write, log,
                          Path(training_logs) if training_logs else None)
        except KeyboardInterrupt:
            write("was interrupted")
            raise
        return out / "report.md"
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
