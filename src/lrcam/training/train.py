"""The meta-training loop (paper's Algorithm 1): collect per-task rollouts, update, validate,
checkpoint. Resumable: an interrupted run continues from its last checkpoint and loses nothing
but the iterations after it.

Run folder layout::

    RUN/config.toml          the full config (written at the start)
    RUN/metrics.jsonl        one JSON object per iteration (training and validation figures)
    RUN/checkpoint.msgpack   the latest train checkpoint (atomic)
    RUN/best.msgpack         the policy with the best validation score so far
    RUN/policy.msgpack       the final policy
    RUN/.lock                while a run works in the folder (:func:`lrcam.io.folder_lock`)
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.io import atomic_write_text, folder_lock, read_jsonl
from lrcam.learned.agent import Agent
from lrcam.learned.checkpoint import save_policy
from lrcam.policies.lrcam import from_network
from lrcam.policy_options import LrcamOptions
from lrcam.shield.frame import check_threshold, load_hj
from lrcam.training import checkpoint as ckpt
from lrcam.training.config import EXTENDABLE, TrainConfig, differences, load_config
from lrcam.training.loop import (
    Run,
    batch_stats,
    carry_state,
    check_same_robot,
    new_run,
    resume_run,
    run_iteration,
)

VALIDATION_SEED = 10_007  # validation episodes; `lrcam evaluate` defaults to seed 0


def validation_cells(counts: tuple[int, ...], cfg: TrainConfig | None = None
                     ) -> list[tuple[str, str, Any]]:
    """(metric suffix, scenario, config) of each validation cell: difficult r = 1.7 for every
    team size, and the two-robot 90-degree crossing when pairs are trained. A run that trains
    on the random scene also validates on it (16 robots, the scoreboard's sparse and dense
    presets, its default controllers, one frozen robot in the sparse one), one that trains on
    ``moderate`` validates on it at its largest team, and one with mixed teams on the circle of
    6 with 3 robots filtered (drawn per episode)."""
    cells: list[tuple[str, str, Any]] = [
        (str(n), "difficult", scenarios.make_config("difficult", num_agents=n, radius=1.7))
        for n in counts]
    if 2 in counts:
        cells.append(("crossing", "crossing", scenarios.make_config("crossing", num_agents=2)))
    if cfg is not None and "random" in cfg.scenarios:
        for preset, frozen in (("sparse", 1), ("dense", 0)):
            cells.append((f"random_{preset}", "random", scenarios.make_config(
                "random", num_agents=16, preset=preset, num_frozen=frozen,
                controllers=cfg.controllers)))
    if cfg is not None and "moderate" in cfg.scenarios:
        cells.append(("moderate", "moderate",
                      scenarios.make_config("moderate", num_agents=max(counts))))
    if cfg is not None and cfg.max_unfiltered:
        cells.append(("mixed", "difficult", scenarios.make_config(
            "difficult", num_agents=6, radius=1.7, num_filtered=3, filtered_random=True)))
    return cells


SHIELD_SETTINGS = ("shield", "shield_penalty", "shield_actor")


def shield_info(cfg: TrainConfig) -> dict[str, Any]:
    """What a policy checkpoint records of how it was trained behind the shield: deployment
    reads ``shield`` (:func:`lrcam.policy_options.trained_behind_shield`), ``lrcam adapt``
    trains on as it was trained (:func:`lrcam.training.adapt.adapt`)."""
    return {k: getattr(cfg, k) for k in SHIELD_SETTINGS}


def validate(agent: Agent, params: Any, sim: SimConfig, cfg: TrainConfig,
             counts: tuple[int, ...]) -> dict[str, float]:
    """Greedy policy on fixed validation episodes (:func:`validation_cells`), behind the shield
    when the run trains behind it, deployed as ``lrcam`` deploys it (the stop rule, stationary
    robots as its obstacles, circling handed to the default)."""
    opts = LrcamOptions(shield=cfg.shield, gate=cfg.validation_gate).resolve({})
    policy = from_network(agent, params, sim, opts)
    out: dict[str, float] = {}
    succ, restr = [], []
    for name, kind, sc in validation_cells(counts, cfg):
        r = evaluate(policy, kind, sc, sim, trials=cfg.eval_trials, repeats=1,
                     seed=VALIDATION_SEED, progress=False)
        # Mixed teams: the robots that run the layer (the others do not cooperate, and their
        # collisions with each other are no policy's to prevent).
        s = r.layer_stat("success_rate")["mean"] or 0.0
        q = r.layer_stat("restrictiveness")["mean"] or 0.0
        out[f"val_success_{name}"] = s
        out[f"val_restrictiveness_{name}"] = q
        succ.append(s)
        restr.append(q)
    # Selection score: worst-case success first, restrictiveness as a tie-breaker.
    out["val_score"] = float(min(succ) + 0.5 * np.mean(succ) - 0.1 * np.mean(restr))
    return out


def profile_dict(sim: SimConfig) -> dict[str, Any]:
    """The robot a checkpoint records it was trained for: deployment compares its v_max and
    w_max with the robot it runs on (:func:`lrcam.learned.checkpoint.check_trained_for`), a
    resumed run also its danger radius (:func:`lrcam.training.loop.resume_run`)."""
    p = sim.profile
    return {"name": p.name, "v_max": p.v_max, "w_max": p.w_max, "radius": p.radius_m,
            "danger_radius": sim.danger_radius, "dt": sim.dt}


def check_sim(cfg: TrainConfig, sim: SimConfig) -> None:
    """A simulator given beside a config must run the config's robot (one-line ValueError)."""
    robot = cfg.robot
    if not (math.isclose(sim.profile.v_max, robot.v_max)
            and math.isclose(sim.profile.w_max, robot.w_max)):
        raise ValueError(f"the simulator's robot {sim.profile.name} (v_max={sim.profile.v_max}, "
                         f"w_max={sim.profile.w_max}) is not the config's profile "
                         f"{robot.name} (v_max={robot.v_max}, w_max={robot.w_max})")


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


def init_params_from(path: str | Path, cfg: TrainConfig) -> Any:
    """The network parameters of the policy at ``path``, to start a run of ``cfg`` from
    (fine-tuning). Its model and observation settings must be the config's, except the
    neighbour count ``top_k`` and the ``horizon``: the encoder reads any number of slots with
    the same weights. One-line ValueError otherwise (a broken file: CheckpointError)."""
    from lrcam.learned.checkpoint import load_policy_checkpoint

    agent, params, _ = load_policy_checkpoint(path)
    obs = dataclasses.replace(agent.obs, top_k=cfg.observation.top_k,
                              horizon=cfg.observation.horizon)
    if agent.nets.cfg != cfg.model or obs != cfg.observation:
        raise ValueError(f"--init {str(path)!r}: its model/observation settings differ from "
                         "the config's")
    return params


def train(cfg: TrainConfig, run_dir: str | Path, sim: SimConfig | None = None,
          resume: bool = False, progress: bool = True,
          validation_counts: tuple[int, ...] | None = None,
          init_params: Any = None) -> dict[str, Any]:
    """Train (or resume) into ``run_dir``; returns the last progress record.

    ``sim`` defaults to ``cfg.sim_config()`` (the config's robot); one given must run the
    config's robot (:func:`check_sim`). ``init_params`` starts from given network parameters
    (adaptation) instead of a fresh initialisation; they must fit ``cfg``'s model. The run
    holds ``run_dir``'s :func:`lrcam.io.folder_lock` throughout; while another run holds it,
    this one stops at once with :class:`lrcam.io.FolderInUse`, before any work."""
    if sim is None:
        sim = cfg.sim_config()
    check_sim(cfg, sim)
    folder = Path(run_dir)
    counts = validation_counts or tuple(sorted(set(cfg.agents)))
    saved = folder / "checkpoint.msgpack"
    if resume and saved.exists():  # another robot is refused before its table is solved
        check_same_robot(ckpt.read_profile(saved), sim, saved)
    eps = load_hj(sim)[1]  # refused before any work, as deployment would refuse it
    check_threshold("validation_gate", cfg.validation_gate, eps, "validation would "
                    "keep a network that acts only where the shield must, or too late")
    # One run at a time in a folder (two at once interleaved their metrics and checkpoints):
    # held to the end, let go on any exit, by the system if the process dies.
    with folder_lock(folder):
        return _train(cfg, folder, sim, resume, progress, counts, init_params)


def _train(cfg: TrainConfig, folder: Path, sim: SimConfig, resume: bool, progress: bool,
           counts: tuple[int, ...], init_params: Any) -> dict[str, Any]:
    run = start_or_resume(cfg, folder, sim, resume, init_params)
    prog = run.prog
    budget_s = cfg.time_budget_min * 60.0
    start_wall, start_steps = prog["wall_s"], prog["agent_steps"]
    t0 = time.perf_counter()
    last: dict[str, Any] = dict(prog)
    bar = tqdm(total=cfg.iterations, initial=prog["iteration"], disable=not progress,
               desc="train", unit="it")
    try:
        while prog["iteration"] < cfg.iterations:
            if budget_s and start_wall + time.perf_counter() - t0 >= budget_s:
                break
            batches, stats = run_iteration(run)
            it = prog["iteration"]
            _stop_if_diverged(run, stats, folder)
            prog["wall_s"] = start_wall + time.perf_counter() - t0
            record: dict[str, Any] = {"iteration": it, "agent_steps": prog["agent_steps"],
                                      "wall_s": round(prog["wall_s"], 2)}
            record.update(batch_stats(batches, cfg.max_agents))
            record.update(stats)
            final = it == cfg.iterations
            if cfg.eval_every and (it % cfg.eval_every == 0 or final):
                record.update(_validate_and_keep_best(run, folder, counts))
            with open(folder / "metrics.jsonl", "a") as fh:
                fh.write(json.dumps(record) + "\n")
            if it % cfg.checkpoint_every == 0 or final:
                _save(run, folder)
            sps = (prog["agent_steps"] - start_steps) / max(time.perf_counter() - t0, 1e-9)
            bar.update(1)
            bar.set_postfix(success=f"{record['train_success']:.2f}",
                            restr=f"{record['train_restrictiveness']:.2f}", SPS=f"{sps:,.0f}")
            last = record
    finally:
        bar.close()
    _save(run, folder)
    save_policy(folder / "policy.msgpack", run.agent, run.ts.params, profile_dict(sim),
                {"iteration": prog["iteration"], **shield_info(run.cfg)})
    return {**last, **prog}


def resume_config(folder: Path, given: TrainConfig | None = None,
                  given_name: str = "--config") -> TrainConfig:
    """The config a resumed run goes on with: the run's own, from its checkpoint (what its
    parameters were made with) or, for a run stopped before its first checkpoint, its
    config.toml. A ``given`` config may change only :data:`EXTENDABLE` settings (how long the
    run goes on); one that differs in anything else is refused, naming the settings."""
    ck, toml = folder / "checkpoint.msgpack", folder / "config.toml"
    if ck.exists():
        saved, source = ckpt.read_config(ck), ck
    elif toml.exists():
        saved, source = load_config(toml), toml
    else:
        raise ValueError(f"--resume: {str(folder)!r} holds no run (no checkpoint.msgpack or "
                         "config.toml); leave out --resume to start one")
    if given is None:
        return saved
    changed = differences(given, saved)
    if "profile" in changed:
        raise ValueError(f"--resume: the run in {str(folder)!r} trains for profile "
                         f"{saved.profile!r}, not {given.profile!r}; a resumed run keeps its "
                         "robot (start a run for this one with another --out)")
    if changed:
        raise ValueError(f"--resume: {given_name} differs from the run's own config "
                         f"({str(source)!r}) in {', '.join(changed)}; a resumed run keeps its "
                         f"config (only {' and '.join(EXTENDABLE)} may change)")
    return dataclasses.replace(saved, **{k: getattr(given, k) for k in EXTENDABLE})


def start_or_resume(cfg: TrainConfig, folder: Path, sim: SimConfig, resume: bool,
                    init_params: Any = None) -> Run:
    """The run in ``folder``: resumed from its checkpoint with ``resume`` (its metrics cut back
    to the checkpoint's iteration), else a new one (refused where a run already is)."""
    ck_path = folder / "checkpoint.msgpack"
    if resume and ck_path.exists():
        run = resume_run(cfg, sim, ck_path)
    else:
        if ck_path.exists():
            raise ValueError(f"{str(folder)!r} already holds a run; use --resume or another "
                             "--out")
        folder.mkdir(parents=True, exist_ok=True)
        run = new_run(cfg, sim, init_params)
        atomic_write_text(folder / "config.toml", config_toml(cfg))
        (folder / "metrics.jsonl").unlink(missing_ok=True)
    if resume:
        _truncate_metrics(folder / "metrics.jsonl", run.prog["iteration"])
    return run


def _validate_and_keep_best(run: Run, folder: Path, counts: tuple[int, ...]) -> dict[str, float]:
    val = validate(run.agent, run.ts.params, run.sim, run.cfg, counts)
    it = run.prog["iteration"]
    if val["val_score"] > run.prog["best_score"]:
        run.prog["best_score"] = val["val_score"]
        run.prog["best_iteration"] = it
        save_policy(folder / "best.msgpack", run.agent, run.ts.params, profile_dict(run.sim),
                    {"iteration": it, **shield_info(run.cfg), **val})
    return val


class TrainingDiverged(ValueError):
    """A loss or a parameter became NaN or infinite; the run's last checkpoint is kept."""


def _stop_if_diverged(run: Run, stats: dict[str, float], folder: Path) -> None:
    """Stop at the first non-finite loss or parameter, before anything of it is written."""
    bad = sorted(k for k, v in stats.items() if not math.isfinite(v))
    finite = jax.tree_util.tree_reduce(
        lambda acc, x: acc & jnp.all(jnp.isfinite(x)), run.ts.params, jnp.bool_(True))
    if bad or not bool(finite):
        what = f"{', '.join(bad)} not finite" if bad else "a parameter is not finite"
        ck = folder / "checkpoint.msgpack"
        kept = f"the last good checkpoint is {str(ck)!r}" if ck.exists() else "nothing was saved"
        raise TrainingDiverged(f"training stopped at iteration {run.prog['iteration']}: {what} "
                               f"(check the learning rates and loss weights); {kept}")


def _save(run: Run, folder: Path) -> None:
    ts = run.ts
    ckpt.save_train(folder / "checkpoint.msgpack", run.cfg, ts.params, ts.opt_state, ts.key,
                    run.prog, profile_dict(run.sim),
                    carry=None if run.carry is None else carry_state(run.carry))


def _truncate_metrics(path: Path, iteration: int) -> None:
    """Drop metric records written after the checkpoint we resume from (and a last line cut by
    the interruption); a broken record is a one-line error naming the file."""
    if not path.exists():
        return
    rows = read_jsonl(path, "metrics file", ("iteration",))
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in rows
                                    if r["iteration"] <= iteration))
