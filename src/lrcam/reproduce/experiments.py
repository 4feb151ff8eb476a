"""The paper's experiments (Sec. V), run on the shipped policies: one function per part, taking
a :class:`~lrcam.reproduce.lab.Lab` and returning a plain record of what it measured.

The records (``lrcam.reproduce.records``) hold results, recorded episodes and parsed training
logs, never text: ``claims``, ``sections`` and ``figures`` present them.
docs/results/lrcam-history.md says why each experiment is set up as it is.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from lrcam import scenarios
from lrcam.env import TRAVELLING
from lrcam.episodes import Trajectory
from lrcam.evaluation import repeat_keys, run_policy
from lrcam.io import read_jsonl
from lrcam.metrics import summarise
from lrcam.reproduce.lab import CHECKPOINTS, TRAINING_RUNS, Lab
from lrcam.reproduce.records import (
    ADAPTED,
    BASELINES,
    OBSERVATIONS,
    THRESHOLDS,
    UNSEEN_RADII,
    VARIANTS,
    Ablation,
    Adoption,
    Baselines,
    Episode,
    Moderate,
    PartialAdoption,
    RunCost,
    Stat,
    TrainingCost,
    Trajectories,
    UnseenTeam,
    val_min_success,
)


def fig2_baselines(lab: Lab) -> Baselines:
    """Fig. 2: success of LR-CAM against the classical baseline (hj-mip) and the others."""
    counts = lab.sizes((3, 4, 5, 6))
    pols = [lab.policy(n) for n in BASELINES]
    pols += [lab.lrcam("paper"), lab.lrcam("paper", "lrcam-shield", shield=True),
             lab.lrcam("default", "lrcam (default)")]
    res = [lab.evaluate("fig2", p, "difficult", n, radius=1.7) for n in counts for p in pols]
    return Baselines(counts, [p.name for p in pols], res)


def fig3_partial(lab: Lab) -> PartialAdoption:
    """Fig. 3: a 5-robot task where K = 0..5 robots use LR-CAM and the others do not."""
    n = 5
    missing: Stat = {"mean": None, "std": None}
    rows = []
    for k in range(n + 1):
        if k == 0:
            r = lab.evaluate("fig3", lab.policy("none", "K=0 (none)"), "difficult", n,
                             radius=1.7)
            lr, other = missing, r.stat("success_rate")
        elif k == n:
            r = lab.evaluate("fig3", lab.lrcam("paper", f"K={k}"), "difficult", n, radius=1.7)
            lr, other = r.stat("success_rate"), missing
        else:
            pol = lab.lrcam("paper", f"K={k}")
            r = lab.evaluate("fig3", pol, "difficult", n, radius=1.7, num_filtered=k)
            lr = r.group_stat("filtered", "success_rate")
            other = r.group_stat("unfiltered", "success_rate")
        rows.append(Adoption(k, lr, other, r.stat("success_rate")))
    return PartialAdoption(n, rows)


def table1_unseen(lab: Lab) -> UnseenTeam:
    """Table I: the unseen 8-robot task, all neighbours against the 6 most critical, at r = 1.7
    and the long-range r = 5.5, with and without ``lrcam adapt`` (to ``out/adapted_8.msgpack``)."""
    from lrcam.training.adapt import adapt

    n = 8
    adapted = lab.out / "adapted_8.msgpack"
    t0 = time.perf_counter()
    # --quick: a small adaptation batch, validated on as many episodes as the evaluations use
    # (one compilation fewer).
    small = {"envs_per_task": 8, "minibatches": 2,
             "eval_trials": lab.plan.trials} if lab.plan.quick else {}
    adapt(CHECKPOINTS["paper"], "difficult", n, lab.plan.adapt_iterations, adapted,
          progress=lab.progress, sim=lab.sim, overrides=small)
    adapt_s = time.perf_counter() - t0
    results = {}
    for adapted_label, ckpt in zip(ADAPTED, (CHECKPOINTS["paper"], adapted), strict=True):
        for obs_label, top_k in OBSERVATIONS:
            opts: dict[str, Any] = {"checkpoint": ckpt}
            if top_k:
                opts["top_k"] = top_k
            pol = lab.policy("lrcam", f"lrcam {obs_label}, adapt {adapted_label}", **opts)
            for radius in UNSEEN_RADII:
                results[(adapted_label, obs_label, radius)] = lab.evaluate(
                    "table1", pol, "difficult", n, radius=radius)
    return UnseenTeam(n, adapt_s, results)


def ablation(lab: Lab, key: str, ours: tuple[str, str], theirs: tuple[str, str]) -> Ablation:
    """Two policies of the same protocol but one change, on N = 4, 5, 6, as deployed (gated)
    and as bare networks (``--gate inf``, what the ablation trained)."""
    counts = lab.sizes((4, 5, 6))
    record = Ablation(key, ours, theirs, counts, {})
    for lbl, ck, gate in record.rows:
        opts: dict[str, Any] = {} if gate is None else {"gate": gate}
        pol = lab.lrcam(ck, lbl if gate is None else f"{lbl}, no gate", **opts)
        for n in counts:
            record.results[(lbl, gate, n)] = lab.evaluate(key, pol, "difficult", n, radius=1.7)
    return record


def tables23_reward(lab: Lab) -> Ablation:
    """Tables II and III: the HJ reward (the paper policy) against the distance reward."""
    return ablation(lab, "reward", ("HJ reward", "paper"), ("distance reward", "distance"))


def table4_history(lab: Lab) -> Ablation:
    """Table IV: a history of observations (the paper policy) against a single step."""
    return ablation(lab, "history", ("history", "paper"), ("single step", "single_step"))


def moderate_and_variants(lab: Lab) -> Moderate:
    """The moderate scenario for N = 3..6, and the frozen-robot and stop-and-stay variants of
    the difficult one (6 robots, r = 1.7)."""
    pols = [lab.policy(n) for n in ("none", "hj-mip", "hj-rule", "orca")]
    pols += [lab.lrcam("paper"), lab.lrcam("paper", "lrcam-shield", shield=True)]
    counts = lab.sizes((3, 4, 5, 6))
    mod = {(p.name, n): lab.evaluate("moderate", p, "moderate", n) for n in counts for p in pols}
    variants = [(text, [lab.evaluate("variants", p, "difficult", 6, radius=1.7, **opts)
                        for p in pols]) for text, opts in VARIANTS]
    return Moderate([p.name for p in pols], counts, mod, variants)


def trajectories(lab: Lab) -> Trajectories:
    """Fig. 4 and 5: a crowded 6-robot task (r = 1.5) and a long-range 8-robot one (r = 5.5),
    the first episode of the evaluation seed under the paper policy."""
    pol = lab.lrcam("paper")
    episodes = []
    for fig, n, radius in (("fig4", 6, 1.5), ("fig5", 8, 5.5)):
        cfg = scenarios.make_config("difficult", num_agents=n, radius=radius)
        k_spec, k_run = repeat_keys(lab.plan.seed, 0)
        spec = scenarios.sample(k_spec, cfg, lab.sim, 1)
        state, traj = run_policy(pol, lab.sim, spec, k_run, record=True)
        assert traj is not None
        episodes.append(Episode(fig, n, radius, spec, _until_done(traj), summarise(spec, state)))
    return Trajectories(lab.sim, lab.plan.seed, episodes)


def _until_done(traj: Trajectory) -> Trajectory:
    """The recording up to one second after the last robot stopped travelling (the rollout
    runs to the time limit; the idle tail would only stretch the figures)."""
    status = np.asarray(traj.status)  # [T + 1, B, N]
    moving = np.flatnonzero((status == TRAVELLING).any(axis=(1, 2)))
    end = min(status.shape[0], (int(moving[-1]) if moving.size else 0) + 11)
    return Trajectory(pose=traj.pose[:end], overriding=traj.overriding[: end - 1],
                      status=traj.status[:end])


def training_cost(lab: Lab) -> TrainingCost:
    """Agent-steps and wall time to reach the thresholds, from the shipped policies' training
    logs (validation every 20 iterations on seed 10007)."""
    runs: dict[str, RunCost | None] = {}
    for label, fname in TRAINING_RUNS.items():
        path = lab.training_logs / fname
        runs[label] = run_cost(read_validations(path)) if path.exists() else None
    return TrainingCost(lab.training_logs, runs)


def read_validations(path: Path) -> list[dict[str, Any]]:
    """The validation records of a training log (``metrics.jsonl``, read by
    :func:`lrcam.io.read_jsonl`: a broken line is a one-line error naming the file)."""
    rows = read_jsonl(path, "training log", ("iteration", "agent_steps"))
    return [d for d in rows if "val_score" in d]


def run_cost(recs: list[dict[str, Any]]) -> RunCost:
    first = {t: next((d for d in recs if val_min_success(d) >= t), None) for t in THRESHOLDS}
    best = max(recs, key=lambda d: d["val_score"]) if recs else None
    return RunCost(recs, first, best)
