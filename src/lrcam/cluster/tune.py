"""A sweep on Ray Tune: one trial per unfinished run (:func:`run_sweep`), one CPU each, in a
Ray session (:mod:`lrcam.cluster.session`). Each trial trains or continues its run folder with
:func:`lrcam.cluster.sweep.train_run`; Tune schedules the trials on the cluster's CPUs, keeps a
failed one from stopping the others and reports each run's last record. Its own files (trial
results, experiment state) go to ``DIR/tune``. Population-based training is not offered
(docs/cluster.md says why).
"""

from __future__ import annotations

import logging
import math
import os
import sys
from pathlib import Path
from typing import Any

from ray import tune
from tqdm.auto import tqdm

from lrcam.cluster.jobs import one_line, tally
from lrcam.cluster.sweep import RunSpec, run_folder, train_run

ERROR_KEY = "lrcam_error"


def _trial(config: dict[str, Any], specs: list[RunSpec], out: str) -> None:
    """One Tune trial: the run ``specs[config["run"]]``, reported to Tune when it ends. A run
    that raises reports its error as one line (:data:`ERROR_KEY`) before the trial fails."""
    spec = specs[config["run"]]
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        # One persistent compilation cache per sweep: a continued run, and every run after the
        # first of the same shapes, loads its programs instead of compiling them again.
        import jax

        jax.config.update("jax_compilation_cache_dir", str(Path(out) / "jax-cache"))
    try:
        last = train_run(str(run_folder(Path(out), spec)), spec.config, spec.init)
    except Exception as err:
        tune.report({ERROR_KEY: one_line(err)})
        raise
    tune.report({k: v for k, v in last.items() if isinstance(v, int | float)
                 and not isinstance(v, bool) and math.isfinite(v)})


class _Progress(tune.Callback):
    """One bar over the sweep's runs: running, done and failed (a failure as one line)."""

    def __init__(self, bar: tqdm, names: list[str], errors: dict[str, str]) -> None:
        self.bar, self.names, self.errors = bar, names, errors
        self.running = self.done = 0

    def _show(self) -> None:
        self.bar.set_postfix_str(tally(self.running, self.done, len(self.errors)))

    def _name(self, trial: Any) -> str:
        return self.names[trial.config["run"]]

    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self.running += 1
        self._show()

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self.running -= 1
        self.done += 1
        self.bar.update(1)
        self._show()

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict,
                        **info: Any) -> None:
        if ERROR_KEY in result:
            self.errors[self._name(trial)] = str(result[ERROR_KEY])

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self.running -= 1
        name = self._name(trial)
        error = self.errors.setdefault(name, "its worker failed (the trace is in DIR/tune)")
        tqdm.write(f"lrcam: run {name} failed: {error}", file=sys.stderr)
        self.bar.update(1)
        self._show()


def run_sweep(specs: list[RunSpec], todo: list[RunSpec], out: Path, progress: bool = True
              ) -> dict[str, str]:
    """Run the runs ``todo`` (of the sweep ``specs``) as Tune trials in the current Ray
    session; returns the failed runs' errors by name (the others finished)."""
    errors: dict[str, str] = {}
    if not todo:
        return errors
    names = [s.name for s in todo]
    os.environ["RAY_AIR_NEW_OUTPUT"] = "0"  # Tune's tables off: the bar below is the progress
    for logger in ("ray.tune", "ray.air", "ray.train"):  # a failure is one line, said below
        logging.getLogger(logger).setLevel(logging.CRITICAL)
    trainable = tune.with_resources(
        tune.with_parameters(_trial, specs=todo, out=str(out.resolve())), {"cpu": 1})
    with tqdm(total=len(specs), initial=len(specs) - len(todo), desc="sweep", unit="run",
              disable=not progress) as bar:
        tuner = tune.Tuner(
            trainable,
            param_space={"run": tune.grid_search(list(range(len(todo))))},
            tune_config=tune.TuneConfig(
                trial_name_creator=lambda t: names[t.config["run"]],
                trial_dirname_creator=lambda t: names[t.config["run"]]),
            run_config=tune.RunConfig(
                name="tune", storage_path=str(out.resolve()), verbose=0,
                failure_config=tune.FailureConfig(max_failures=0, fail_fast=False),
                callbacks=[_Progress(bar, names, errors)]),
        )
        grid = tuner.fit()
    for i in range(len(grid)):
        result = grid[i]
        name = names[(result.config or {})["run"]]
        if result.error is not None and name not in errors:
            cause = getattr(result.error, "cause", None)
            errors[name] = one_line(cause if isinstance(cause, BaseException) else result.error)
    return errors
