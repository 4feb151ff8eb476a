"""The meta-training loop (paper's Algorithm 1): collect per-task rollouts, update, validate,
checkpoint. Resumable: an interrupted run continues from its last checkpoint and loses nothing
but the iterations after it.

Run folder layout::

    RUN/config.toml          the full config (written at the start)
    RUN/metrics.jsonl        one JSON object per iteration (training and validation figures)
    RUN/checkpoint.msgpack   the latest train checkpoint (atomic)
    RUN/best.msgpack         the policy with the best validation score so far
    RUN/policy.msgpack       the final policy
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.io import atomic_write_text
from lrcam.learned.agent import Agent
from lrcam.learned.checkpoint import CheckpointError, save_policy
from lrcam.policies.hj_common import load_hj
from lrcam.policies.lrcam import make_policy
from lrcam.rewards import RewardConfig
from lrcam.scenarios.base import EpisodeSpec
from lrcam.training import checkpoint as ckpt
from lrcam.training.config import TrainConfig
from lrcam.training.ppo import TrainState, make_optimizer, update
from lrcam.training.rollout import Batch, Carry, collect_groups, start_groups

VALIDATION_SEED = 10_007  # validation episodes; `lrcam evaluate` defaults to seed 0


@dataclass(frozen=True)
class Task:
    scenario: str
    agents: int


def tasks_of(cfg: TrainConfig) -> list[Task]:
    """One task per scenario and team size (crossing: the 2-robot team only)."""
    return [Task(s, n) for s in cfg.scenarios for n in cfg.agents
            if s != "crossing" or n == 2]


def team_groups(tasks: list[Task]) -> list[list[int]]:
    """The indices of the tasks of each team size, smallest team first. Each group is simulated
    and trained at its own size: padding every task to the largest team would spend ~40 % of the
    update's LSTM work on absent robots and empty neighbour slots."""
    sizes = sorted({t.agents for t in tasks})
    return [[k for k, t in enumerate(tasks) if t.agents == n] for n in sizes]


def sample_tasks(cfg: TrainConfig, sim: SimConfig, tasks: list[Task], rng: np.random.Generator,
                 key: jax.Array) -> tuple[EpisodeSpec, ...]:
    """One batch of fresh episodes for every task: one spec per team-size group
    (:func:`team_groups`), the group's tasks contiguous."""
    specs = []
    for k, task in enumerate(tasks):
        options: dict[str, Any] = {
            "num_agents": task.agents,
            "num_frozen": int(rng.integers(0, min(cfg.max_frozen, task.agents - 1) + 1)),
            "stop_and_stay": bool(rng.random() < cfg.stop_and_stay_prob),
        }
        if task.scenario == "difficult":
            options["radius"] = float(rng.uniform(*cfg.radius_range))
        elif task.scenario == "crossing":
            lo, hi = cfg.crossing_angle_range
            options["angle_deg"] = (lo + hi) / 2
            options["angle_jitter_deg"] = (hi - lo) / 2
        sc = scenarios.make_config(task.scenario, **options)
        specs.append(scenarios.sample(jax.random.fold_in(key, k), sc, sim, cfg.envs_per_task))
    return tuple(jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *[specs[k] for k in g])
                 for g in team_groups(tasks))


def batch_stats(batches: tuple[Batch, ...], max_agents: int) -> dict[str, float]:
    """Outcomes of the robots whose episodes ended in this chunk, and the chunk's
    restrictiveness (share of alive robot-steps that did not follow the default)."""
    def total(field: str) -> int:
        return sum(int(np.asarray(getattr(b, field)).sum()) for b in batches)

    alive = total("alive")
    reached, collided = total("reached"), total("collided")
    ended = max(reached + collided + total("timed_out"), 1)
    overrides = sum(int(((np.asarray(b.actions) != 0) & np.asarray(b.alive)).sum())
                    for b in batches)
    # Alive share of the robot slots of the largest team (as when every task was padded to
    # it), so the figure stays comparable with earlier runs.
    slots = sum(b.alive.shape[0] * b.alive.shape[1] for b in batches) * max_agents
    return {
        "train_success": reached / ended,
        "train_collision": collided / ended,
        "train_restrictiveness": overrides / max(alive, 1),
        "train_reward_per_step": sum(float(np.asarray(b.rewards).sum()) for b in batches)
        / max(alive, 1),
        "train_alive_share": alive / slots,
    }


def validation_cells(counts: tuple[int, ...]) -> list[tuple[str, str, Any]]:
    """(metric suffix, scenario, config) of each validation cell: difficult r = 1.7 for every
    team size, and the two-robot 90-degree crossing when pairs are trained."""
    cells: list[tuple[str, str, Any]] = [
        (str(n), "difficult", scenarios.make_config("difficult", num_agents=n, radius=1.7))
        for n in counts]
    if 2 in counts:
        cells.append(("crossing", "crossing", scenarios.make_config("crossing", num_agents=2)))
    return cells


def validate(agent: Agent, params: Any, sim: SimConfig, cfg: TrainConfig,
             counts: tuple[int, ...]) -> dict[str, float]:
    """Greedy policy on fixed validation episodes (:func:`validation_cells`)."""
    policy = make_policy(agent, params, sim, gate=cfg.validation_gate)
    out: dict[str, float] = {}
    succ, restr = [], []
    for name, kind, sc in validation_cells(counts):
        r = evaluate(policy, kind, sc, sim, trials=cfg.eval_trials, repeats=1,
                     seed=VALIDATION_SEED, progress=False)
        s = r.stat("success_rate")["mean"] or 0.0
        q = r.stat("restrictiveness")["mean"] or 0.0
        out[f"val_success_{name}"] = s
        out[f"val_restrictiveness_{name}"] = q
        succ.append(s)
        restr.append(q)
    # Selection score: worst-case success first, restrictiveness as a tie-breaker.
    out["val_score"] = float(min(succ) + 0.5 * np.mean(succ) - 0.1 * np.mean(restr))
    return out


def profile_dict(sim: SimConfig) -> dict[str, Any]:
    p = sim.profile
    return {"name": p.name, "v_max": p.v_max, "w_max": p.w_max,
            "danger_radius": sim.danger_radius, "dt": sim.dt}


def config_toml(cfg: TrainConfig) -> str:
    """The config as TOML (written by hand: the format is simple and tomllib only reads)."""
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, tuple | list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    top, tables = [], []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            body = "\n".join(f"{g.name} = {val(getattr(v, g.name))}"
                             for g in dataclasses.fields(v))
            tables.append(f"[{f.name}]\n{body}\n")
        else:
            top.append(f"{f.name} = {val(v)}")
    return "\n".join(top) + "\n\n" + "\n".join(tables)


def train(cfg: TrainConfig, run_dir: str | Path, sim: SimConfig | None = None,
          resume: bool = False, progress: bool = True,
          validation_counts: tuple[int, ...] | None = None,
          init_params: Any = None) -> dict[str, Any]:
    """Train (or resume) into ``run_dir``; returns the last progress record.

    ``init_params`` starts from given network parameters (adaptation) instead of a fresh
    initialisation; they must fit ``cfg``'s model."""
    sim = sim or SimConfig()
    run = Path(run_dir)
    ck_path = run / "checkpoint.msgpack"
    counts = validation_counts or tuple(sorted(set(cfg.agents)))
    tasks = tasks_of(cfg)
    num_tasks = tuple(len(g) for g in team_groups(tasks))
    table, _eps = load_hj(sim)
    reward_cfg = RewardConfig(cfg.reward, cfg.danger_weight, cfg.reward_scale)
    # The update is compiled for its config; run-length settings do not change it, so they are
    # normalised away (extending a run does not recompile).
    update_cfg = dataclasses.replace(cfg, iterations=1, time_budget_min=0.0, eval_every=1,
                                     eval_trials=1, checkpoint_every=1)

    def opt_template(c: TrainConfig, params: Any) -> Any:
        return make_optimizer(c).init(params)

    if resume and ck_path.exists():
        state = ckpt.load_train(ck_path, opt_template)
        # A run may be extended (iterations, time budget); anything else must match.
        extendable = {"iterations", "time_budget_min"}
        changed = [f.name for f in dataclasses.fields(cfg) if f.name not in extendable
                   and getattr(cfg, f.name) != getattr(state["config"], f.name)]
        if changed:
            raise ValueError(f"--resume: {ck_path} was made with another config "
                             f"(differs in {', '.join(changed)})")
        agent = state["agent"]
        ts = TrainState(state["params"], state["opt_state"], state["key"])
        prog = state["progress"]
        carry = restore_carry(state.get("carry"), cfg, sim, tasks, agent, ts.params, table)
    else:
        if run.exists() and ck_path.exists() and not resume:
            raise ValueError(f"{str(run)!r} already holds a run; use --resume or another --out")
        run.mkdir(parents=True, exist_ok=True)
        agent = ckpt.make_agent(cfg)
        key = jax.random.key(cfg.seed)
        key, k_init = jax.random.split(key)
        params = agent.nets.init(k_init) if init_params is None else init_params
        ts = TrainState(params, make_optimizer(cfg).init(params), key)
        carry = None
        prog = {"iteration": 0, "agent_steps": 0, "wall_s": 0.0, "best_score": -math.inf}
        atomic_write_text(run / "config.toml", config_toml(cfg))
        (run / "metrics.jsonl").unlink(missing_ok=True)

    if resume:
        _truncate_metrics(run / "metrics.jsonl", prog["iteration"])
    budget_s = cfg.time_budget_min * 60.0
    start_wall = prog["wall_s"]
    t0 = time.perf_counter()
    last: dict[str, Any] = dict(prog)
    bar = tqdm(total=cfg.iterations, initial=prog["iteration"], disable=not progress,
               desc="train", unit="it")
    try:
        while prog["iteration"] < cfg.iterations:
            if budget_s and start_wall + time.perf_counter() - t0 >= budget_s:
                break
            it = prog["iteration"]
            rng = np.random.default_rng([cfg.seed, it])  # per iteration: resuming replays it
            key, k_spec, k_roll, k_start = jax.random.split(ts.key, 4)
            if carry is None:
                first = sample_tasks(cfg, sim, tasks, np.random.default_rng([cfg.seed, it, 1]),
                                     k_start)
                carry = start_groups(agent, ts.params, table, sim, first, k_start)
            spec = sample_tasks(cfg, sim, tasks, rng, k_spec)
            batches, carry = collect_groups(agent, ts.params, table, sim, reward_cfg, carry, spec,
                                            k_roll, cfg.steps)
            rl_on = jnp.float32(it >= cfg.heatup_iterations)
            ts, stats = update(agent, update_cfg, num_tasks,
                               TrainState(ts.params, ts.opt_state, key), batches, rl_on)
            steps = sum(int(np.asarray(b.alive).sum()) for b in batches)
            prog["iteration"] = it + 1
            prog["agent_steps"] += steps
            prog["wall_s"] = start_wall + time.perf_counter() - t0
            record: dict[str, Any] = {"iteration": it + 1, "agent_steps": prog["agent_steps"],
                                      "wall_s": round(prog["wall_s"], 2)}
            record.update(batch_stats(batches, cfg.max_agents))
            record.update({k: float(v) for k, v in stats.items()})
            final = prog["iteration"] == cfg.iterations
            if (it + 1) % cfg.eval_every == 0 or final:
                val = validate(agent, ts.params, sim, cfg, counts)
                record.update(val)
                if val["val_score"] > prog["best_score"]:
                    prog["best_score"] = val["val_score"]
                    prog["best_iteration"] = it + 1
                    save_policy(run / "best.msgpack", agent, ts.params, profile_dict(sim),
                                     {"iteration": it + 1, **val})
            with open(run / "metrics.jsonl", "a") as fh:
                fh.write(json.dumps(record) + "\n")
            if (it + 1) % cfg.checkpoint_every == 0 or final:
                ckpt.save_train(ck_path, cfg, ts.params, ts.opt_state, ts.key, prog,
                                profile_dict(sim), carry=carry_state(carry))
            bar.update(1)
            bar.set_postfix(success=f"{record['train_success']:.2f}",
                            restr=f"{record['train_restrictiveness']:.2f}")
            last = record
    finally:
        bar.close()
    ckpt.save_train(ck_path, cfg, ts.params, ts.opt_state, ts.key, prog, profile_dict(sim),
                    carry=None if carry is None else carry_state(carry))
    save_policy(run / "policy.msgpack", agent, ts.params, profile_dict(sim),
                     {"iteration": prog["iteration"]})
    return {**last, **prog}


def carry_state(carry: tuple[Carry, ...]) -> Any:
    """The rollout carry of each team-size group as plain arrays (the PRNG key as its raw data)
    for a checkpoint."""
    return tuple(c._replace(state=c.state._replace(key=jax.random.key_data(c.state.key)))
                 for c in carry)


def restore_carry(stored: Any, cfg: TrainConfig, sim: SimConfig, tasks: list[Task],
                  agent: Agent, params: Any, table: Any) -> tuple[Carry, ...] | None:
    """Rebuild the carry saved in a checkpoint (None if it holds none)."""
    if stored is None:
        return None
    from flax import serialization

    if isinstance(stored, dict) and "state" in stored:
        raise CheckpointError(
            "checkpoint: its rollout state is in the old layout (every task padded to the "
            "largest team); this lrcam keeps one per team size and cannot resume it exactly. "
            "Start a new run (its policy and parameters can still be loaded)")
    spec = sample_tasks(cfg, sim, tasks, np.random.default_rng(0), jax.random.key(0))
    template = carry_state(start_groups(agent, params, table, sim, spec, jax.random.key(0)))
    try:
        restored = serialization.from_state_dict(template, stored)
    except (KeyError, ValueError, TypeError) as err:
        raise CheckpointError(f"checkpoint: rollout state does not fit ({err})") from None
    restored = jax.tree_util.tree_map(jnp.asarray, restored)
    return tuple(c._replace(state=c.state._replace(
        key=jax.random.wrap_key_data(jnp.asarray(c.state.key, jnp.uint32)))) for c in restored)


def _truncate_metrics(path: Path, iteration: int) -> None:
    """Drop metric records written after the checkpoint we resume from."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line).get("iteration", 0) <= iteration:
                keep.append(line)
        except json.JSONDecodeError:
            continue  # a line cut by the interruption
    atomic_write_text(path, "".join(k + "\n" for k in keep))
