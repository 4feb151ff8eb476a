"""Fixed test suites: many custom layout files (a folder of them, as other projects publish their
500-case test sets) evaluated together, with results per file and pooled over the suite.

- Files: :func:`find_files` takes files (each a ``*.toml``) and folders (searched recursively for
  ``*.toml``, in sorted order); every file is a custom scene (:mod:`lrcam.scenarios.custom`).
- Batches: the layouts of one team size run as one batch, their paths padded to the longest by
  repeating the last waypoint (which changes nothing a robot does), so there is one compilation
  per team size, not per file. Each file keeps its own time limit (the spec's limits are per
  episode).
- Trials: each layout runs ``trials`` times per repeat. Trial t of every layout draws its
  observation noise from its own key, ``fold_in(fold_in(rollout key of the repeat, 1), t)``
  (:func:`trial_keys`; the rollout key is that of ``lrcam evaluate``,
  :func:`lrcam.evaluation.repeat_keys`), so a file's numbers depend neither on the other files
  of the suite nor on their order: a suite of that file alone gives the same numbers.
- Results: per file the metrics of ``lrcam evaluate`` (mean and std over the repeats), and
  ``pooled``: the same metrics over every robot of the suite (rates weighted by robots,
  restrictiveness by travelled steps, :class:`lrcam.metrics.Tally`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from lrcam.config import SimConfig
from lrcam.controllers import WANDERER
from lrcam.evaluation import (
    METRICS,
    BatchHook,
    EvaluatedBatch,
    cell,
    metric_block,
    repeat_keys,
    run_policy,
    text_table,
)
from lrcam.limits import MAX_AGENTS
from lrcam.metrics import Summary, Tally, tally
from lrcam.policies import Policy
from lrcam.scenarios import custom
from lrcam.scenarios.base import EpisodeSpec, ScenarioConfig, choose_filtered, finish_spec


def find_files(paths: Sequence[str | Path]) -> list[Path]:
    """The layout files of ``paths``: files as given, folders searched recursively for
    ``*.toml`` (sorted). Raises ValueError (one line, naming it) for a path that does not
    exist, a file that is not ``*.toml``, a folder without one, and a file met twice."""
    if not paths:
        raise ValueError("no scenario files given")
    found: list[Path] = []
    for given in paths:
        p = Path(given)
        if p.is_dir():
            inside = sorted(q for q in p.rglob("*.toml") if q.is_file())
            if not inside:
                raise ValueError(f"scenario folder {str(p)!r} holds no *.toml files")
            found.extend(inside)
        elif p.is_file():
            if p.suffix.lower() != ".toml":
                raise ValueError(f"scenario file {str(p)!r} is not a TOML file (*.toml)")
            found.append(p)
        else:
            raise ValueError(f"scenario file {str(p)!r} does not exist")
    seen: dict[Path, Path] = {}
    for p in found:
        key = p.resolve()
        if key in seen:
            raise ValueError(f"scenario file {str(p)!r} is given twice")
        seen[key] = p
    return found


@dataclass(frozen=True)
class SuiteBatch:
    """The episodes of every file of one team size: ``trials`` rows per file, in file order."""

    agents: int
    files: list[str]
    spec: EpisodeSpec
    trials: int

    def rows(self, k: int) -> np.ndarray:
        """Rows [B] bool of the k-th file of the batch."""
        out = np.zeros(len(self.files) * self.trials, bool)
        out[k * self.trials:(k + 1) * self.trials] = True
        return out

    def labels(self) -> list[dict[str, Any]]:
        return [{"file": f, "trial": t} for f in self.files for t in range(self.trials)]


def build_batches(paths: Sequence[str | Path], sim: SimConfig, trials: int,
                  num_agents: int = 0, stop_and_stay: bool = True) -> list[SuiteBatch]:
    """The suite's batches, one per team size (ascending; layouts with a wanderer: one per team
    size and waypoint count). ``num_agents`` > 0: every file must hold that many robots. Every
    file is validated first (one line naming the file).

    Built on the host: the derived fields (nominal times, time limits) of every layout come
    from one :func:`~lrcam.scenarios.base.finish_spec` call over all of them (each padded to the
    largest team with absent robots and to the longest path; both change nothing in a layout's
    own fields), so building costs no compilation per layout shape."""
    layouts = []
    for p in find_files(paths):
        lay = custom.load_layout(p)
        custom.check_file(lay, str(p), num_agents, stop_and_stay, sim)
        if len(lay.start) > MAX_AGENTS:
            raise ValueError(f"{p}: at most {MAX_AGENTS} robots are supported, got "
                             f"{len(lay.start)}")
        layouts.append((str(p), lay))
    derived = _derived(sim, [lay for _, lay in layouts], stop_and_stay)
    # A wanderer cycles through every waypoint of its ring, padding included: a layout with one
    # runs only with layouts of its own waypoint count (key (N, W)); the others pad (N, 0).
    by_shape: dict[tuple[int, int], list[int]] = {}
    for k, (_, lay) in enumerate(layouts):
        ring = bool(np.any(lay.controller == WANDERER))
        by_shape.setdefault((len(lay.start), lay.waypoints.shape[1] if ring else 0), []).append(k)
    batches = []
    for key in sorted(by_shape):
        n, ks = key[0], by_shape[key]
        w = max(layouts[k][1].waypoints.shape[1] for k in ks)
        rows = np.repeat(np.asarray(ks), trials)  # trials rows per file, in file order

        def take(a: Any, n: int = n, w: int = w, rows: np.ndarray = rows) -> Any:
            a = np.asarray(a)[rows]
            a = a[:, :n] if a.ndim >= 2 else a
            return jnp.asarray(a[:, :, :w] if a.ndim == 4 else a)

        batches.append(SuiteBatch(n, [layouts[k][0] for k in ks],
                                  jax.tree_util.tree_map(take, derived), trials))
    return batches


def _derived(sim: SimConfig, layouts: list[custom.Layout], stop_and_stay: bool) -> EpisodeSpec:
    """One episode per layout, all padded to the largest team (absent robots) and the longest
    path (the last waypoint repeated)."""
    f = len(layouts)
    n = max(len(lay.start) for lay in layouts)
    w = max(lay.waypoints.shape[1] for lay in layouts)
    start = np.zeros((f, n, 3), np.float32)
    waypoints = np.zeros((f, n, w, 2), np.float32)
    goal = np.zeros((f, n, 2), np.float32)
    controller = np.zeros((f, n), np.int32)
    frozen = np.zeros((f, n), bool)
    present = np.zeros((f, n), bool)
    for k, lay in enumerate(layouts):
        m, lw = len(lay.start), lay.waypoints.shape[1]
        start[k, :m] = lay.start
        goal[k, :m] = lay.goal
        waypoints[k, :m, :lw] = lay.waypoints
        waypoints[k, :m, lw:] = lay.waypoints[:, -1:]
        controller[k, :m] = lay.controller
        frozen[k, :m] = lay.frozen
        present[k, :m] = True
    limits = np.array([np.nan if lay.time_limit is None else lay.time_limit for lay in layouts])
    stay = np.array([lay.stop_and_stay and stop_and_stay for lay in layouts])
    return finish_spec(sim, jnp.asarray(start), jnp.asarray(goal),
                       jnp.asarray(controller), jnp.asarray(frozen), jnp.asarray(stay),
                       waypoints=jnp.asarray(waypoints), present=jnp.asarray(present),
                       time_limit=limits)


def trial_keys(rollout_key: jax.Array, trials: int, files: int, stream: int = 1) -> jax.Array:
    """Keys [files * trials] of a batch, trial t's for every file: ``fold_in(fold_in(rollout
    key, stream), t)``; stream 1 draws the observation noise, 2 the robots of a mixed team."""
    base = jax.random.fold_in(rollout_key, stream)
    keys = jax.vmap(lambda t: jax.random.fold_in(base, t))(jnp.arange(trials))
    return keys[jnp.tile(jnp.arange(trials), files)]


@dataclass
class SuiteResult:
    """Per file and pooled summaries, one per repeat; ``groups``: with a mixed team, the pooled
    summaries of the robots that ran the safety layer ("filtered") and the others."""

    policy: str
    trials: int
    repeats: int
    seed: int
    files: dict[str, list[Summary]]
    agents: dict[str, int]
    pooled: list[Summary]
    batches: list[dict[str, int]]
    wall_time_s: float
    options: dict[str, Any] = field(default_factory=dict)
    groups: dict[str, list[Summary]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = {
            "policy": self.policy,
            "scenario": "custom",
            "suite_files": len(self.files),
            "agents": sorted(set(self.agents.values())),
            "trials": self.trials,
            "repeats": self.repeats,
            "seed": self.seed,
            "pooled": metric_block(self.pooled),
            "files": {f: {"agents": self.agents[f], **metric_block(s)}
                      for f, s in self.files.items()},
            "batches": self.batches,
            "wall_time_s": self.wall_time_s,
            "options": self.options,
        }
        if self.groups:
            out["groups"] = {g: metric_block(s) for g, s in self.groups.items()}
        return out


def evaluate_suite(
    policy: Policy,
    paths: Sequence[str | Path],
    sim: SimConfig,
    trials: int = 100,
    repeats: int = 5,
    seed: int = 0,
    progress: bool = True,
    num_agents: int = 0,
    stop_and_stay: bool = True,
    num_filtered: int | None = None,
    filtered_random: bool = False,
    on_batch: BatchHook | None = None,
) -> SuiteResult:
    """Run every layout of the suite ``trials`` times per repeat (module docstring).

    ``num_filtered`` K: a mixed team, only K of each episode's moving robots run the safety
    layer (:func:`lrcam.scenarios.base.choose_filtered`; with ``filtered_random`` drawn per
    trial from its own key, :func:`trial_keys`). ``on_batch`` sees each batch once it has run,
    its episodes labelled by file and trial."""
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    team = ScenarioConfig(num_agents=0, num_filtered=num_filtered,
                          filtered_random=filtered_random)
    team.validate_team()
    batches = build_batches(paths, sim, trials, num_agents, stop_and_stay)
    files: dict[str, list[Summary]] = {f: [] for b in batches for f in b.files}
    pooled: list[Summary] = []
    groups: dict[str, list[Summary]] = (
        {} if num_filtered is None else {"filtered": [], "unfiltered": []})
    t0 = time.perf_counter()
    with tqdm(total=repeats * len(batches), desc=f"{policy.name} suite of {len(files)}",
              disable=not progress, leave=False, unit="batch") as bar:
        for r in range(repeats):
            _, k_run = repeat_keys(seed, r)
            totals: dict[str, Tally] = {}
            for b in batches:
                spec = b.spec if num_filtered is None else choose_filtered(
                    trial_keys(k_run, trials, len(b.files), 2), team, b.spec)
                keys = trial_keys(k_run, trials, len(b.files))
                state, _ = run_policy(policy, sim, spec, k_run, noise_keys=keys)
                for k, f in enumerate(b.files):
                    t = tally(spec, state, episodes=b.rows(k))
                    files[f].append(t.summary())
                    _add(totals, "all", t)
                for g, mask in _group_masks(spec, groups):
                    _add(totals, g, tally(spec, state, mask))
                if on_batch is not None:
                    on_batch(EvaluatedBatch(r, spec, state, k_run, keys, b.labels()))
                bar.update(1)
            pooled.append(totals["all"].summary())
            for g in groups:
                groups[g].append(totals[g].summary())
    return SuiteResult(
        policy=policy.name, trials=trials, repeats=repeats, seed=seed, files=files,
        agents={f: b.agents for b in batches for f in b.files}, pooled=pooled,
        batches=[{"agents": b.agents, "files": len(b.files),
                  "waypoints": int(b.spec.waypoints.shape[2]), "episodes": b.spec.num_envs}
                 for b in batches],
        wall_time_s=time.perf_counter() - t0,
        options={"stop_and_stay": stop_and_stay, "num_filtered": num_filtered,
                 "filtered_random": filtered_random},
        groups=groups,
    )


def _add(totals: dict[str, Tally], name: str, t: Tally) -> None:
    totals[name] = t if name not in totals else totals[name] + t


def _group_masks(spec: EpisodeSpec, groups: dict[str, list[Summary]]
                 ) -> list[tuple[str, np.ndarray]]:
    if not groups:
        return []
    filtered = np.asarray(spec.filtered)
    return [("filtered", filtered), ("unfiltered", ~filtered)]


def format_suite_table(result: SuiteResult, worst: int = 5) -> str:
    """The pooled row and the ``worst`` files (lowest mean success, then most collisions)."""
    head = ["", "N", "success", "team succ.", "collision", "timeout", "restrict.", "extra t [s]",
            "min sep [m]"]
    sizes = sorted(set(result.agents.values()))
    span = str(sizes[0]) if len(sizes) == 1 else f"{sizes[0]}..{sizes[-1]}"
    rows = [head, [f"pooled ({len(result.files)} files)", span,
                   *[cell(result.pooled, m) for m in METRICS]]]

    def mean(values: list[float], empty: float) -> float:
        finite = [v for v in values if math.isfinite(v)]
        return float(np.mean(finite)) if finite else empty

    def badness(f: str) -> tuple[float, float]:
        s = result.files[f]
        return (mean([x.success_rate for x in s], 1.0), -mean([x.collision_rate for x in s], 0.0))

    for f in sorted(result.files, key=badness)[:worst]:
        rows.append([f, str(result.agents[f]), *[cell(result.files[f], m) for m in METRICS]])
    title = (f"{result.policy}, {len(result.files)} layouts in {len(result.batches)} batches, "
             f"{result.trials} trials x {result.repeats} repeats, seed {result.seed}, "
             f"{result.wall_time_s:.1f} s; worst {min(worst, len(result.files))} files:")
    return title + "\n" + text_table(rows)
