"""Fixed test suites: many custom layout files (a folder of them, as other projects publish their
500-case test sets) evaluated together, with results per file and pooled over the suite.

- Files: :func:`scan` takes files (each a ``*.toml``) and folders (searched recursively for
  ``*.toml``, in sorted order, following links to files and folders); every file is a custom
  scene (:mod:`lrcam.scenarios.custom`), named by its path as met (the folder as given, then the
  path inside it). Nothing is evaluated twice: a link back to a folder above it (a loop), or to
  a file or folder already in the suite, is skipped, and so is a dangling link; each skip is
  said (:class:`Skipped`: one warning line on stderr, ``skipped`` in the JSON). Every file is
  loaded and checked before any episode runs; a bad one stops the suite, with one line naming
  it by its path (and counting the other bad files): a suite scored without one of its scenes
  would read as complete.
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

import errno
import math
import os
import sys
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
from lrcam.obstacles import empty as empty_obstacles
from lrcam.obstacles import stack as stack_obstacles
from lrcam.policies import Policy
from lrcam.scenarios import custom
from lrcam.scenarios.base import EpisodeSpec, ScenarioConfig, choose_filtered, finish_spec


def find_files(paths: Sequence[str | Path]) -> list[Path]:
    """The layout files of ``paths`` (:func:`scan`, without what it skipped)."""
    return scan(paths)[0]


@dataclass(frozen=True)
class Skipped:
    """A path met in a suite's folder that is not evaluated, and why."""

    path: str
    reason: str

    def line(self) -> str:
        return f"skipped {self.path!r}: {self.reason}"


@dataclass
class _Met:
    """What a scan has met, by resolved path: the path it was met as and whether through a link;
    ``tomls`` counts the ``*.toml`` files met and the folders skipped as met already (both
    already in the suite or in it now), so a folder is empty only if it holds none of either."""

    files: dict[Path, tuple[Path, bool]] = field(default_factory=dict)
    folders: dict[Path, tuple[Path, bool]] = field(default_factory=dict)
    skipped: list[Skipped] = field(default_factory=list)
    tomls: int = 0


def scan(paths: Sequence[str | Path]) -> tuple[list[Path], list[Skipped]]:
    """The layout files of ``paths`` and what was skipped: files as given, folders searched
    recursively for ``*.toml`` (sorted), links to files and folders followed. Skipped (said, not
    evaluated): a dangling link, a link loop, a link to a folder above it, a link to a file or
    folder already met. Raises ValueError (one line, naming it) for a path that does not exist,
    a file that is not ``*.toml``, a folder without one or that cannot be read, and a file met
    twice without a link (given twice)."""
    if not paths:
        raise ValueError("no scenario files given")
    met = _Met()
    found: list[Path] = []
    for given in paths:
        p = Path(given)
        if p.is_dir():
            tomls, skips = met.tomls, len(met.skipped)
            found.extend(_walk(p, met, {}, False))
            if met.tomls == tomls:
                raise ValueError(f"scenario folder {str(p)!r} holds no *.toml files"
                                 + _skip_note(met.skipped[skips:]))
        elif p.is_file():
            if p.suffix.lower() != ".toml":
                raise ValueError(f"scenario file {str(p)!r} is not a TOML file (*.toml)")
            if _new_file(p, False, met):
                found.append(p)
        else:
            raise ValueError(f"scenario file {str(p)!r} does not exist")
    return found, met.skipped


def _walk(folder: Path, met: _Met, above: dict[Path, Path], linked: bool) -> list[Path]:
    """The new ``*.toml`` files under ``folder`` in sorted order; ``above``: the folders it lies
    in, resolved -> as met; ``linked``: met through a link."""
    key = folder.resolve()
    met.folders.setdefault(key, (folder, linked))
    above = {**above, key: folder}
    try:
        with os.scandir(folder) as it:
            entries = sorted(it, key=lambda e: e.name)
    except OSError as err:
        raise ValueError(f"scenario folder {str(folder)!r} cannot be read: "
                         f"{err.strerror}") from None
    found: list[Path] = []
    for e in entries:
        p, link = folder / e.name, linked or e.is_symlink()
        problem = _broken_link(p) if e.is_symlink() else None
        if problem is not None:
            met.skipped.append(Skipped(str(p), problem))
        elif e.is_dir():
            problem = _seen_folder(p, met, above, link)
            if problem is not None:
                met.skipped.append(Skipped(str(p), problem))
            else:
                found.extend(_walk(p, met, above, link))
        elif e.name.endswith(".toml") and e.is_file():
            met.tomls += 1
            if _new_file(p, link, met):
                found.append(p)
    return found


def _broken_link(p: Path) -> str | None:
    """Why the link ``p`` cannot be followed (None: it can)."""
    try:
        os.stat(p)
    except FileNotFoundError:
        return f"a dangling link: its target {os.readlink(p)!r} does not exist"
    except OSError as err:
        return "a symlink loop" if err.errno == errno.ELOOP else (
            f"a link that cannot be followed: {err.strerror}")
    return None


def _seen_folder(p: Path, met: _Met, above: dict[Path, Path], linked: bool) -> str | None:
    """Why the folder ``p`` is not walked (None: it is): a loop back to a folder above it, or,
    reached through a link, a folder met already. Met twice without a link (a folder and one in
    it, both given), it is walked, and its files are refused as given twice."""
    key = p.resolve()
    if key in above:
        return f"a symlink loop: it leads back to {str(above[key])!r}, a folder above it"
    if key in met.folders:
        first, first_linked = met.folders[key]
        if linked or first_linked:
            met.tomls += 1
            return f"the same folder as {str(first)!r}, already in the suite"
    return None


def _new_file(p: Path, linked: bool, met: _Met) -> bool:
    """Whether ``p`` is a file not met before; met before through a link it is skipped, met
    twice without one it is refused."""
    key = p.resolve()
    if key not in met.files:
        met.files[key] = (p, linked)
        return True
    first, first_linked = met.files[key]
    if not (linked or first_linked):
        also = "" if first == p else f" (also as {str(first)!r})"
        raise ValueError(f"scenario file {str(p)!r} is given twice{also}")
    met.skipped.append(Skipped(str(p), f"the same file as {str(first)!r}, already in the suite"))
    return False


def _skip_note(skipped: list[Skipped]) -> str:
    if not skipped:
        return ""
    more = ", ..." if len(skipped) > 1 else ""
    return f" (skipped {len(skipped)}: {skipped[0].path!r}: {skipped[0].reason}{more})"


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
    file is loaded and checked before any batch is built: a bad one is one line naming it by its
    path, counting and naming the other bad files.

    Built on the host: the derived fields (nominal times, time limits) of every layout come
    from one :func:`~lrcam.scenarios.base.finish_spec` call over all of them (each padded to the
    largest team with absent robots and to the longest path; both change nothing in a layout's
    own fields), so building costs no compilation per layout shape."""
    layouts, bad = [], []
    for p in find_files(paths):
        try:
            layouts.append((str(p), _checked_layout(p, sim, num_agents, stop_and_stay)))
        except ValueError as err:
            bad.append((p, str(err)))
    if bad:
        names = ", ".join(str(p) for p, _ in bad[1:6]) + (", ..." if len(bad) > 6 else "")
        more = len(bad) - 1
        raise ValueError(bad[0][1] + (f" (and {more} more bad file{'s' * (more > 1)}: {names})"
                                      if more else ""))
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

        obs = jax.tree_util.tree_map(lambda a, rows=rows: jnp.asarray(np.asarray(a)[rows]),
                                     derived.obstacles)
        bare = derived._replace(obstacles=empty_obstacles(derived.num_envs))
        spec = jax.tree_util.tree_map(take, bare)
        batches.append(SuiteBatch(n, [layouts[k][0] for k in ks],
                                  spec._replace(obstacles=obs), trials))
    return batches


def _checked_layout(p: Path, sim: SimConfig, num_agents: int,
                    stop_and_stay: bool) -> custom.Layout:
    """The layout of the file ``p``, checked as :func:`custom.validate` does; every message names
    the file by its path."""
    try:
        lay = custom.load_layout(p, name=str(p))
    except OSError as err:
        raise ValueError(f"scenario file {str(p)!r} cannot be read: {err.strerror}") from None
    custom.check_file(lay, str(p), num_agents, stop_and_stay, sim)
    if len(lay.start) > MAX_AGENTS:
        raise ValueError(f"{p}: at most {MAX_AGENTS} robots are supported, got "
                         f"{len(lay.start)}")
    return lay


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
                       time_limit=limits,
                       obstacles=stack_obstacles([lay.features() for lay in layouts]))


def trial_keys(rollout_key: jax.Array, trials: int, files: int, stream: int = 1) -> jax.Array:
    """Keys [files * trials] of a batch, trial t's for every file: ``fold_in(fold_in(rollout
    key, stream), t)``; stream 1 draws the observation noise, 2 the robots of a mixed team."""
    base = jax.random.fold_in(rollout_key, stream)
    keys = jax.vmap(lambda t: jax.random.fold_in(base, t))(jnp.arange(trials))
    return keys[jnp.tile(jnp.arange(trials), files)]


@dataclass
class SuiteResult:
    """Per file and pooled summaries, one per repeat; ``groups``: with a mixed team, the pooled
    summaries of the robots that ran the safety layer ("filtered") and the others; ``skipped``:
    the paths of the suite's folders not evaluated, and why (:func:`scan`)."""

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
    skipped: list[Skipped] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        out = {
            "policy": self.policy,
            "scenario": "custom",
            "suite_files": len(self.files),
            "suite_skipped": len(self.skipped),
            "skipped": [{"path": k.path, "reason": k.reason} for k in self.skipped],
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
    its episodes labelled by file and trial. What the scan of the folders skipped
    (:func:`scan`) is said on stderr, one warning line each, once every file has passed its
    checks and before any episode runs."""
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    team = ScenarioConfig(num_agents=0, num_filtered=num_filtered,
                          filtered_random=filtered_random)
    team.validate_team()
    found, skipped = scan(paths)
    batches = build_batches(found, sim, trials, num_agents, stop_and_stay)
    for skip in skipped:
        print(f"lrcam: warning: {skip.line()}", file=sys.stderr, flush=True)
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
        skipped=skipped,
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
    head = ["", "N", "success", "team succ.", "collision", "obstacle", "timeout", "restrict.",
            "extra t [s]", "min sep [m]"]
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
    skips = len(result.skipped)
    said = f" ({skips} path{'s' * (skips != 1)} skipped: see the warnings)" if skips else ""
    title = (f"{result.policy}, {len(result.files)} layouts in {len(result.batches)} batches"
             f"{said}, "
             f"{result.trials} trials x {result.repeats} repeats, seed {result.seed}, "
             f"{result.wall_time_s:.1f} s; worst {min(worst, len(result.files))} files:")
    return title + "\n" + text_table(rows)
