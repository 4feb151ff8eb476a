"""One training iteration at a time: the run's state (:class:`Run`), how a run starts or
resumes (:func:`start_or_resume`), and one iteration of collection and update
(:func:`run_iteration`). ``train.train`` adds validation, metrics and checkpoints around it; the
training benchmark times :func:`run_iteration` alone.

Everything random in an iteration derives from the run's key and ``(seed, iteration)``, so a
resumed run replays exactly the iterations a straight one would.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lrcam import obstacles, scenarios
from lrcam import reachability as hj
from lrcam.config import SimConfig
from lrcam.learned.agent import Agent
from lrcam.learned.checkpoint import CheckpointError
from lrcam.rewards import RewardConfig
from lrcam.scenarios.base import EpisodeSpec, pad_waypoints
from lrcam.shield.frame import load_hj
from lrcam.training import checkpoint as ckpt
from lrcam.training.config import TrainConfig, differences
from lrcam.training.ppo import TrainState, make_optimizer, update
from lrcam.training.rollout import Batch, Carry, TrainingShield, collect_groups, start_groups


@dataclass(frozen=True)
class Task:
    scenario: str
    agents: int


def tasks_of(cfg: TrainConfig) -> list[Task]:
    """One task per scenario and team size (crossing: the 2-robot team only), then the random
    scene's own larger teams (``random_agents``)."""
    return [Task(s, n) for s in cfg.scenarios for n in cfg.agents
            if s != "crossing" or n == 2] + [
        Task("random", n) for n in cfg.random_agents if n not in cfg.agents]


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
        frozen = int(rng.integers(0, min(cfg.max_frozen, task.agents - 1) + 1))
        options: dict[str, Any] = {
            "num_agents": task.agents,
            "num_frozen": frozen,
            "stop_and_stay": bool(rng.random() < cfg.stop_and_stay_prob),
        }
        moving = task.agents - frozen
        unfiltered = int(rng.integers(0, min(cfg.max_unfiltered, moving - 1) + 1))
        if unfiltered:
            options["num_filtered"] = moving - unfiltered
            options["filtered_random"] = True
        if task.scenario == "difficult":
            options["radius"] = float(rng.uniform(*cfg.radius_range))
        elif task.scenario == "random":
            lo, hi = cfg.density_range
            options["density"] = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
            options["controllers"] = cfg.controllers
        elif task.scenario == "crossing":
            lo, hi = cfg.crossing_angle_range
            options["angle_deg"] = (lo + hi) / 2
            options["angle_jitter_deg"] = (hi - lo) / 2
        sc = scenarios.make_config(task.scenario, **options)
        specs.append(scenarios.sample(jax.random.fold_in(key, k), sc, sim, cfg.envs_per_task))
    groups = []
    for g in team_groups(tasks):  # paths and obstacles padded to the group's most (fixed by
        w = max(specs[k].waypoints.shape[2] for k in g)  # the config and the scenes)
        s = max(specs[k].obstacles.segments.shape[1] for k in g)
        c = max(specs[k].obstacles.circles.shape[1] for k in g)
        padded = [pad_waypoints(specs[k], w)._replace(obstacles=obstacles.pad(
            specs[k].obstacles, s, c)) for k in g]
        groups.append(jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *padded))
    return tuple(groups)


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
        "train_shield_share": total("shielded") / max(alive, 1),
    }


@dataclass
class Run:
    """A training run in memory: settings, what they derive, and the state that moves on."""

    cfg: TrainConfig
    sim: SimConfig
    agent: Agent
    table: hj.ValueTable
    tasks: list[Task]
    ts: TrainState
    carry: tuple[Carry, ...] | None  # the running episodes (None: start them on first use)
    prog: dict[str, Any]  # iteration, agent_steps, wall_s, best_score[, best_iteration]

    @property
    def num_tasks(self) -> tuple[int, ...]:
        return tuple(len(g) for g in team_groups(self.tasks))

    @property
    def reward_cfg(self) -> RewardConfig:
        c = self.cfg
        return RewardConfig(c.reward, c.danger_weight, c.reward_scale, c.override_cost)

    @property
    def shield(self) -> TrainingShield | None:
        """The shield the rollouts run behind (None: the paper's protocol)."""
        if not self.cfg.shield:
            return None
        eps = hj.filter_eps(self.table, self.sim.profile, self.sim.dt)
        return TrainingShield(float(eps), float(self.cfg.shield_penalty))

    @property
    def update_cfg(self) -> TrainConfig:
        """The config the update is compiled for: run-length settings do not change it, so they
        are normalised away (extending a run does not recompile)."""
        return dataclasses.replace(self.cfg, iterations=1, time_budget_min=0.0, eval_every=1,
                                   eval_trials=1, checkpoint_every=1)


def new_run(cfg: TrainConfig, sim: SimConfig, init_params: Any = None) -> Run:
    """A fresh run (in memory); ``init_params`` starts from given network parameters."""
    agent = ckpt.make_agent(cfg)
    key, k_init = jax.random.split(jax.random.key(cfg.seed))
    params = agent.nets.init(k_init) if init_params is None else init_params
    ts = TrainState(params, make_optimizer(cfg).init(params), key)
    prog = {"iteration": 0, "agent_steps": 0, "wall_s": 0.0, "best_score": -math.inf}
    table, _eps = load_hj(sim)
    return Run(cfg, sim, agent, table, tasks_of(cfg), ts, None, prog)


def resume_run(cfg: TrainConfig, sim: SimConfig, ck_path: Path) -> Run:
    """The run saved in a train checkpoint; ``cfg`` may extend it (iterations, time budget)
    but must match it otherwise."""
    state = ckpt.load_train(ck_path, lambda c, p: make_optimizer(c).init(p))
    check_same_robot(state["profile"], sim, ck_path)
    changed = differences(cfg, state["config"])
    if changed:
        raise ValueError(f"--resume: {ck_path} was made with another config "
                         f"(differs in {', '.join(changed)})")
    agent = state["agent"]
    ts = TrainState(state["params"], state["opt_state"], state["key"])
    table, _eps = load_hj(sim)
    tasks = tasks_of(cfg)
    carry = restore_carry(state.get("carry"), cfg, sim, tasks, agent, ts.params, table)
    return Run(cfg, sim, agent, table, tasks, ts, carry, state["progress"])


def check_same_robot(recorded: Any, sim: SimConfig, ck_path: Path) -> None:
    """A run resumes only on the robot it was trained on: the checkpoint's recorded v_max,
    w_max and danger radius (``train.profile_dict``) must be the simulator's, so a profile file
    edited between the runs is refused too; a run saved before checkpoints recorded the danger
    radius (only v_max and w_max) is compared on those. One-line ValueError naming both
    robots."""
    p = sim.profile
    try:
        pairs = [("v_max", p.v_max), ("w_max", p.w_max)]
        if "danger_radius" in recorded:
            pairs.append(("danger_radius", sim.danger_radius))
        same = all(math.isclose(float(recorded[k]), v) for k, v in pairs)
        name = recorded.get("name", "?")
    except (KeyError, TypeError, ValueError, AttributeError):
        raise CheckpointError(f"checkpoint {str(ck_path)!r}: its robot profile is missing or "
                              "broken") from None
    if not same:
        raise ValueError(
            f"--resume: {str(ck_path)!r} was trained for {name} (v_max={recorded['v_max']}, "
            f"w_max={recorded['w_max']}, d={recorded.get('danger_radius', '?')}), not {p.name} "
            f"(v_max={p.v_max}, w_max={p.w_max}, d={sim.danger_radius}); a resumed run keeps its "
            "robot (start a run for this one with another --out)")


def run_iteration(run: Run) -> tuple[tuple[Batch, ...], dict[str, Any]]:
    """Collect one chunk for every task and update once; advances ``run`` (parameters, key,
    episodes, iteration and agent-steps). Returns the batches and the update's statistics."""
    cfg, sim, agent = run.cfg, run.sim, run.agent
    it = run.prog["iteration"]
    rng = np.random.default_rng([cfg.seed, it])  # per iteration: resuming replays it
    key, k_spec, k_roll, k_start = jax.random.split(run.ts.key, 4)
    if run.carry is None:
        first = sample_tasks(cfg, sim, run.tasks, np.random.default_rng([cfg.seed, it, 1]),
                             k_start)
        run.carry = start_groups(agent, run.ts.params, run.table, sim, first, k_start)
    spec = sample_tasks(cfg, sim, run.tasks, rng, k_spec)
    batches, run.carry = collect_groups(agent, run.ts.params, run.table, sim, run.reward_cfg,
                                        run.carry, spec, k_roll, cfg.steps, run.shield)
    rl_on = jnp.float32(it >= cfg.heatup_iterations)
    run.ts, stats = update(agent, run.update_cfg, run.num_tasks,
                           TrainState(run.ts.params, run.ts.opt_state, key), batches, rl_on)
    run.prog["iteration"] = it + 1
    run.prog["agent_steps"] += sum(int(np.asarray(b.alive).sum()) for b in batches)
    return batches, {k: float(v) for k, v in stats.items()}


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
