"""Run policies on scenarios and report the paper's metrics over repeats of trials.

The paper repeats 100 trials 5 times and reports mean and spread. Here each repeat's trials run
as one batch; repeat r uses the key ``fold_in(key(seed), r)``, so every policy evaluated with the
same seed meets exactly the same episodes. The spread is the sample standard deviation over the
repeats (0 for a single repeat).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from lrcam import env, episodes, protocol, scenarios
from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.episodes import Trajectory
from lrcam.limits import MAX_AGENTS
from lrcam.metrics import Summary, summarise
from lrcam.policies import Policy
from lrcam.scenarios.base import EpisodeSpec, ScenarioConfig

METRICS = (
    "success_rate",
    "team_success_rate",
    "collision_rate",
    "obstacle_collision_rate",
    "timeout_rate",
    "restrictiveness",
    "extra_time_to_goal_s",
    "min_separation_m",
)
__all__ = ["MAX_AGENTS", "METRICS", "EvalResult", "evaluate", "format_markdown", "format_table",
           "repeat_keys", "run_policy"]


class EvaluatedBatch(NamedTuple):
    """One batch an evaluation ran, with what it takes to run any of its episodes again: the
    same spec rows and rollout key (and, where the batch has them, the same per-episode noise
    keys) give the same episodes.

    Attributes:
        repeat: the repeat it belongs to.
        spec, state: the episodes and their final state.
        key: the rollout key of the batch.
        noise_keys: one observation-noise key per episode [B], or None (one key for the batch:
            an episode can then only be rerun within its whole batch).
        labels: per episode, where it comes from (a suite: ``{"file": path, "trial": t}``), or
            None (episode b of the repeat).
    """

    repeat: int
    spec: EpisodeSpec
    state: EnvState
    key: jax.Array
    noise_keys: jax.Array | None = None
    labels: list[dict[str, Any]] | None = None


BatchHook = Callable[[EvaluatedBatch], None]


def run_policy(
    policy: Policy,
    sim: SimConfig,
    spec: EpisodeSpec,
    key: jax.Array,
    record: bool = False,
    progress: Callable[[int, int], None] | None = None,
    noise_keys: jax.Array | None = None,
) -> tuple[EnvState, Trajectory | None]:
    """Run every episode of ``spec`` to its time limit under ``policy``; ``noise_keys`` [B]: one
    observation-noise key per episode (see :func:`lrcam.episodes.run_episodes`)."""
    if policy.jittable:
        return episodes.run_episodes(sim, spec, key, policy=policy.act, record=record,
                                params=policy.params, policy_init=policy.init,
                                noise_keys=noise_keys)
    return _run_host(policy, sim, spec, key, record, progress, noise_keys)


def _run_host(
    policy: Policy,
    sim: SimConfig,
    spec: EpisodeSpec,
    key: jax.Array,
    record: bool,
    progress: Callable[[int, int], None] | None,
    noise_keys: jax.Array | None = None,
) -> tuple[EnvState, Trajectory | None]:
    """A Python loop over steps for policies that call out of JAX (HiGHS, ORCA): each step is
    waited for (Ctrl-C acts between steps), and the loop stops once no robot travels, with the
    recording padded as :func:`lrcam.episodes.run_episodes` pads it."""
    if policy.reset is not None:
        policy.reset(sim, spec)
    key, reset_key = jax.random.split(key)
    state = env.reset(sim, spec, reset_key if noise_keys is None else noise_keys)
    total = env.max_steps(sim, spec)
    if record:
        episodes.check_recording(spec, total)
    memory = policy.init(policy.params, sim, spec)
    poses, overs, statuses = [np.asarray(state.pose)], [], [np.asarray(state.status)]
    for t in range(total):
        key, sub = jax.random.split(key)
        default = env.default_commands_jit(sim, spec, state)
        inp = protocol.observed_input(sim, spec, state, default)
        command, overriding, memory = protocol.policy_step(policy.act, policy.params, inp,
                                                           memory, sub)
        travelling = np.asarray(state.status) == env.TRAVELLING
        state, info = env.step_jit(sim, spec, state, command, overriding)
        if record:
            poses.append(np.asarray(state.pose))
            overs.append(np.asarray(overriding) & travelling)
            statuses.append(np.asarray(state.status))
        if progress is not None:
            progress(t + 1, total)
        if bool(np.all(np.asarray(info.done))):
            break
    if not record:
        return state, None
    if not overs:  # a batch in which nobody travels
        overs.append(np.zeros(spec.present.shape, bool))
        poses.append(poses[-1])
        statuses.append(statuses[-1])
    pose, over, status = episodes.pad_trajectory((np.stack(poses), np.stack(overs),
                                             np.stack(statuses)), total)
    return state, Trajectory(jnp.asarray(pose), jnp.asarray(over), jnp.asarray(status))


@dataclass
class EvalResult:
    policy: str
    scenario: str
    agents: int
    trials: int
    repeats: int
    seed: int
    per_repeat: list[Summary]
    wall_time_s: float
    options: dict[str, Any] = field(default_factory=dict)
    # Mixed teams (--filtered K): the same metrics for the robots that ran the safety layer
    # ("filtered") and for the others ("unfiltered").
    groups: dict[str, list[Summary]] = field(default_factory=dict)

    def group_stat(self, group: str, metric: str) -> dict[str, float | None]:
        return _stat([getattr(s, metric) for s in self.groups[group]])

    def stat(self, metric: str) -> dict[str, float | None]:
        return _stat([getattr(s, metric) for s in self.per_repeat])

    def layer_stat(self, metric: str) -> dict[str, float | None]:
        """``metric`` over the robots that ran the safety layer: a mixed team's filtered
        group, else every robot (as the scoreboard counts a cell)."""
        return self.group_stat("filtered", metric) if self.groups else self.stat(metric)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "policy": self.policy,
            "scenario": self.scenario,
            "agents": self.agents,
            "trials": self.trials,
            "repeats": self.repeats,
            "seed": self.seed,
        }
        out.update(metric_block(self.per_repeat))
        out["wall_time_s"] = self.wall_time_s
        out["options"] = self.options
        if self.groups:
            out["groups"] = {g: {m: self.group_stat(g, m) for m in METRICS}
                             for g in self.groups}
        return out


def metric_block(per_repeat: list[Summary]) -> dict[str, Any]:
    """Each metric's mean and std over the repeats, and the repeats' summaries (JSON-ready:
    None where a value is not finite)."""
    out: dict[str, Any] = {m: _stat([getattr(s, m) for s in per_repeat]) for m in METRICS}
    out["per_repeat"] = [_finite(s.as_dict()) for s in per_repeat]
    return out


def _stat(values: list[float]) -> dict[str, float | None]:
    vals = np.array(values, float)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return {"mean": None, "std": None}
    std = float(vals.std(ddof=1)) if vals.size > 1 else 0.0
    return {"mean": float(vals.mean()), "std": std}


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def repeat_keys(seed: int, repeat: int) -> tuple[jax.Array, jax.Array]:
    """(scenario key, rollout key) of one repeat: the same for every policy."""
    k = jax.random.fold_in(jax.random.key(seed), repeat)
    return jax.random.fold_in(k, 0), jax.random.fold_in(k, 1)


def evaluate(
    policy: Policy,
    scenario_name: str,
    scenario_cfg: ScenarioConfig,
    sim: SimConfig,
    trials: int = 100,
    repeats: int = 5,
    seed: int = 0,
    progress: bool = True,
    on_batch: BatchHook | None = None,
) -> EvalResult:
    """``repeats`` batches of ``trials`` episodes each; metrics pooled per repeat.

    A mixed team (the scenario's ``num_filtered`` set) also reports the robots that ran the
    safety layer ("filtered", ``spec.filtered``) and the others ("unfiltered") separately.
    ``on_batch`` sees every batch once it has run (e.g. :class:`lrcam.failures.FailureRecorder`).
    """
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    scenarios.validate(scenario_cfg, sim)  # at most MAX_AGENTS robots, among the rest
    n = getattr(scenario_cfg, "num_agents", 0)
    summaries = []
    mixed = scenario_cfg.num_filtered is not None
    groups: dict[str, list[Summary]] = {"filtered": [], "unfiltered": []} if mixed else {}
    t0 = time.perf_counter()
    desc = f"{policy.name} {scenario_name} N={n}"
    with tqdm(total=repeats, desc=desc, disable=not progress, leave=False, unit="repeat") as bar:
        for r in range(repeats):
            k_spec, k_run = repeat_keys(seed, r)
            spec = scenarios.sample(k_spec, scenario_cfg, sim, trials)
            state, _ = run_policy(policy, sim, spec, k_run)
            summaries.append(summarise(spec, state))
            if on_batch is not None:
                on_batch(EvaluatedBatch(r, spec, state, k_run))
            if mixed:
                filtered = np.asarray(spec.filtered)
                groups["filtered"].append(summarise(spec, state, filtered))
                groups["unfiltered"].append(summarise(spec, state, ~filtered))
            bar.update(1)
    wall = time.perf_counter() - t0
    options = {k: v for k, v in vars(scenario_cfg).items() if k != "num_agents"}
    return EvalResult(
        policy=policy.name,
        scenario=scenario_name,
        agents=n if n else summaries[0].robots // max(1, trials),
        trials=trials,
        repeats=repeats,
        seed=seed,
        per_repeat=summaries,
        wall_time_s=wall,
        options=options,
        groups=groups,
    )


def cell(per_repeat: list[Summary], metric: str) -> str:
    """``mean ± std``; "-" when no repeat has a value (extra time with no success), and
    "(k/R)" after it when only k of the R repeats have one, so that a lone repeat's spread of 0
    is not read as a spread over all of them."""
    s = _stat([getattr(x, metric) for x in per_repeat])
    if s["mean"] is None:
        return "-"
    text = f"{s['mean']:.3f} ± {s['std']:.3f}"
    finite = sum(math.isfinite(getattr(x, metric)) for x in per_repeat)
    if finite < len(per_repeat):
        text += f" ({finite}/{len(per_repeat)})"
    return text


def _cell(r: EvalResult, metric: str) -> str:
    return cell(r.per_repeat, metric)


def format_table(results: list[EvalResult]) -> str:
    """A plain-text table, one row per result, mean ± std."""
    head = ["policy", "scenario", "N", "success", "team succ.", "collision", "obstacle",
            "timeout", "restrict.",
            "extra t [s]", "min sep [m]", "time [s]"]
    rows = [head]
    for r in results:
        rows.append([r.policy, r.scenario, str(r.agents), *[_cell(r, m) for m in METRICS],
                     f"{r.wall_time_s:.1f}"])
    for r in results:
        for g in r.groups:
            def gcell(m: str, r: EvalResult = r, g: str = g) -> str:
                s = r.group_stat(g, m)
                return "-" if s["mean"] is None else f"{s['mean']:.3f} ± {s['std']:.3f}"

            rows.append([f"  {g} robots", "", "", *[gcell(m) for m in METRICS], ""])
    return text_table(rows)


def text_table(rows: list[list[str]]) -> str:
    """Columns padded to their widest cell, a rule under the first row (the head)."""
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def format_markdown(results: list[EvalResult]) -> str:
    lines = ["| policy | scenario | N | success | team success | collision | of them obstacle | "
             "timeout | restrictiveness | extra time [s] | min sep [m] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        cells = [_cell(r, m) for m in METRICS]
        lines.append(f"| {r.policy} | {r.scenario} | {r.agents} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
