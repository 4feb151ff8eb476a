"""``lrcam reproduce``: the paper's experiments (Sec. V), regenerated from the shipped policies,
with the paper's numbers beside ours.

Each experiment is one *part*: a function that runs its evaluations through :class:`Lab` and
returns a :class:`Section` of the report (markdown, figures, wall time). Every evaluation uses
the same seed, so every policy meets exactly the same episodes (``lrcam.evaluation``), and every
number in the report is written next to the command that reproduces it alone.

The policies (all in ``lrcam/data``):

- ``lrcam_burger_paper.msgpack``: the paper's protocol (meta-trained on teams of 3..6): the
  "LR-CAM" of every paper experiment, as in the paper.
- ``lrcam_burger.msgpack``: the package's default (fine-tuned on 3..8), shown beside it in Fig. 2.
- ``lrcam_burger_distance.msgpack``, ``lrcam_burger_single_step.msgpack``: the ablations of
  Tables II to IV, trained under the paper policy's budget with one change each.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, Trajectory
from lrcam.evaluation import EvalResult, evaluate, repeat_keys, run_policy
from lrcam.io import atomic_write_text
from lrcam.policies import Policy, make_policy

DATA = Path(__file__).resolve().parent / "data"
CHECKPOINTS = {
    "paper": DATA / "lrcam_burger_paper.msgpack",
    "default": DATA / "lrcam_burger.msgpack",
    "distance": DATA / "lrcam_burger_distance.msgpack",
    "single_step": DATA / "lrcam_burger_single_step.msgpack",
}
# The training logs the training-cost part reads (in a source checkout; pass another folder
# with --training-logs): metrics.jsonl of each shipped policy's run.
TRAINING_LOGS = Path(__file__).resolve().parents[2] / "docs" / "results" / "training"
TRAINING_RUNS = {
    "HJ reward (paper policy)": "paper_metrics.jsonl",
    "distance reward": "distance_metrics.jsonl",
    "single-step observation": "single_step_metrics.jsonl",
}

# The paper's numbers (its Fig. 2 and 3 are given as plots without values; the text says LR-CAM
# stays above 0.90 at every N and beats the classical baseline by at least 30 %).
PAPER: dict[str, dict[str, Any]] = {
    "table1": {"all neighbours": 0.85, "6 most critical": 0.91},
    "table2": {"hj": {4: 0.99, 5: 0.93, 6: 0.91}, "distance": {4: 0.89, 5: 0.86, 6: 0.75}},
    "table3": {"hj": {4: 0.46, 5: 0.45, 6: 0.48}, "distance": {4: 0.54, 5: 0.54, 6: 0.48}},
    "table4": {"history": {4: 0.99, 5: 0.93, 6: 0.91}, "single": {4: 0.82, 5: 0.58, 6: 0.56}},
}

BASELINES = ("none", "hj-pairwise", "hj-mip", "hj-rule", "orca")


@dataclass(frozen=True)
class Plan:
    """What to run. Attributes:
    trials, repeats: episodes per repeat and repeats per evaluation (the paper: 100 x 5).
    seed: evaluation seed (the episodes every policy meets; 0 as in docs/).
    adapt_iterations: ``lrcam adapt`` iterations for Table I's adapted policy.
    parts: which experiments (see :data:`PARTS`; empty = all).
    quick: a smoke run (``--quick``): only the largest team size of each experiment (each
        team size costs a compilation per policy), a small adaptation batch, short GIFs.
    """

    trials: int = 100
    repeats: int = 5
    seed: int = 0
    adapt_iterations: int = 20
    parts: tuple[str, ...] = ()
    quick: bool = False

    def __post_init__(self) -> None:
        for name in ("trials", "repeats", "adapt_iterations"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        unknown = [p for p in self.parts if p not in PARTS]
        if unknown:
            raise ValueError(f"unknown part {unknown[0]!r} (known: {', '.join(PARTS)})")


# --quick: every part with fewer episodes and team sizes (the whole pipeline in a few minutes).
QUICK: dict[str, Any] = {"trials": 8, "repeats": 2, "adapt_iterations": 1, "quick": True}


@dataclass
class Section:
    key: str
    title: str
    body: str
    wall_s: float = 0.0
    claims: list[tuple[str, bool, str]] = field(default_factory=list)  # (claim, holds, numbers)


class Lab:
    """Runs the evaluations of a reproduction and keeps every result."""

    def __init__(self, out: Path, plan: Plan, sim: SimConfig, progress: bool,
                 training_logs: Path) -> None:
        self.out, self.plan, self.sim, self.progress = out, plan, sim, progress
        self.training_logs = training_logs
        self.results: list[dict[str, Any]] = []
        self._bases: dict[tuple, Policy] = {}  # (registry name, options) -> policy, built once
        self._labelled: dict[tuple, Policy] = {}
        self._base_of: dict[int, tuple] = {}  # id(labelled policy) -> its base key
        self._runs: dict[tuple, EvalResult] = {}

    def policy(self, name: str, label: str | None = None, **options: Any) -> Policy:
        """The policy ``name`` with ``options``, shown as ``label``. One policy under several
        labels (the paper policy is "lrcam", "HJ reward" and "history") is loaded once."""
        base = (name, tuple(sorted(options.items())))
        if base not in self._bases:
            opts = {k: str(v) if isinstance(v, Path) else v for k, v in options.items()}
            self._bases[base] = make_policy(name, self.sim, **opts)
        key = (base, label)
        if key not in self._labelled:
            made = self._bases[base]
            self._labelled[key] = dataclasses.replace(made, name=label or made.name)
            self._base_of[id(self._labelled[key])] = base
        return self._labelled[key]

    def sizes(self, counts: tuple[int, ...]) -> tuple[int, ...]:
        return counts[-1:] if self.plan.quick else counts

    def lrcam(self, which: str = "paper", label: str = "lrcam", shield: bool = False,
              **options: Any) -> Policy:
        return self.policy("lrcam-shield" if shield else "lrcam", label,
                           checkpoint=CHECKPOINTS[which], **options)

    def evaluate(self, part: str, policy: Policy, scenario: str, n: int, group_size: int = 0,
                 **scenario_options: Any) -> EvalResult:
        """Evaluate on the plan's seed; an evaluation another part already ran (the same policy
        on the same episodes) is reused under this part's label, not run again."""
        run = (self._base_of[id(policy)], scenario, n, group_size,
               tuple(sorted(scenario_options.items())))
        if run not in self._runs:
            cfg = scenarios.make_config(scenario, num_agents=n, **scenario_options)
            self._runs[run] = evaluate(policy, scenario, cfg, self.sim, trials=self.plan.trials,
                                       repeats=self.plan.repeats, seed=self.plan.seed,
                                       progress=self.progress, group_size=group_size)
        r = dataclasses.replace(self._runs[run], policy=policy.name)
        self.results.append({"part": part, **r.as_dict()})
        return r


# ----------------------------------------------------------------------------------------------
# formatting

def _ms(stat: dict[str, float | None], digits: int = 3) -> str:
    if stat["mean"] is None:
        return "n/a"
    return f"{stat['mean']:.{digits}f} ± {stat['std'] or 0.0:.{digits}f}"


def _mean(r: EvalResult, metric: str = "success_rate") -> float:
    m = r.stat(metric)["mean"]
    return math.nan if m is None else float(m)


def _versus(r: EvalResult, metric: str, paper: float) -> str:
    """'ours | paper | differs?' cells: differs when |ours - paper| exceeds our spread."""
    s = r.stat(metric)
    if s["mean"] is None:
        return f"n/a | {paper:.2f} | n/a"
    diff = s["mean"] - paper
    flag = "yes" if abs(diff) > (s["std"] or 0.0) else "no"
    return f"{_ms(s)} | {paper:.2f} | {flag} ({diff:+.2f})"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _cmd(*parts: str) -> str:
    return "`" + " ".join(p for p in parts if p) + "`"


def _eval_cmd(plan: Plan, policies: str, scenario: str, agents: str, extra: str = "") -> str:
    return _cmd("lrcam compare --policies", policies, "--scenario", scenario, "--agents", agents,
                f"--trials {plan.trials} --repeats {plan.repeats} --seed {plan.seed}", extra,
                "--out DIR")


# ----------------------------------------------------------------------------------------------
# the parts

def fig2_baselines(lab: Lab) -> Section:
    """Fig. 2: success of LR-CAM against the classical baseline (hj-mip) and the others."""
    from lrcam import plotting

    counts = lab.sizes((3, 4, 5, 6))
    pols = [lab.policy(n) for n in BASELINES]
    pols += [lab.lrcam("paper"), lab.lrcam("paper", "lrcam-shield", shield=True),
             lab.lrcam("default", "lrcam (default)")]
    res = [lab.evaluate("fig2", p, "difficult", n, radius=1.7) for n in counts for p in pols]
    title = (f"difficult r = 1.7, {lab.plan.trials} trials x {lab.plan.repeats} repeats, "
             f"seed {lab.plan.seed}")
    plotting.plot_metric_bars(res, "success_rate", lab.out / "fig2_success.png",
                              "success rate", title)
    plotting.plot_metric_bars(res, "restrictiveness", lab.out / "fig2_restrictiveness.png",
                              "restrictiveness factor", title)
    names = [p.name for p in pols]
    get = {(r.policy, r.agents): r for r in res}
    rows = [[str(n)] + [_ms(get[(name, n)].stat("success_rate")) for name in names]
            for n in counts]
    rrows = [[str(n)] + [_ms(get[(name, n)].stat("restrictiveness")) for name in names]
             for n in counts]
    margins = [_mean(get[("lrcam", n)]) - _mean(get[("hj-mip", n)]) for n in counts]
    above = min(_mean(get[("lrcam", n)]) for n in counts)
    body = (
        "Difficult scenario, r = 1.7 m. `lrcam` is the paper-protocol policy (teams 3..6), "
        "`lrcam-shield` the same with the HJ filter behind it, `lrcam (default)` the "
        "package's default policy. Paper: a plot without numbers; its text says LR-CAM stays "
        "above 0.90 at every N and beats the classical baseline (hj-mip) by at least 30 %.\n\n"
        "Success rate (mean ± std over repeats):\n\n"
        + _table(["N", *names], rows)
        + "\nRestrictiveness factor (share of travelling robot-steps overridden):\n\n"
        + _table(["N", *names], rrows)
        + "\n![success](fig2_success.png)\n\n![restrictiveness](fig2_restrictiveness.png)\n\n"
        + "Command: "
        + _eval_cmd(lab.plan, ",".join(BASELINES) + ",lrcam,lrcam-shield", "difficult",
                    "3,4,5,6", f"--radius 1.7 --checkpoint {CHECKPOINTS['paper'].name}")
        + " (the checkpoint path is `lrcam/data/` in the package).\n"
    )
    claims = [
        ("LR-CAM beats the classical baseline (hj-mip) by at least 30 points at every N",
         min(margins) >= 0.30,
         "margins " + ", ".join(f"N={n}: {m:+.2f}" for n, m in zip(counts, margins, strict=True))),
        ("LR-CAM's success stays above 0.90 at every N", above > 0.90, f"lowest {above:.3f}"),
    ]
    return Section("fig2", "Fig. 2: LR-CAM against the classical baselines", body, claims=claims)


def fig3_partial(lab: Lab) -> Section:
    """Fig. 3: a 5-robot task where K = 0..5 robots use LR-CAM and the others do not."""
    from lrcam import plotting

    n = 5
    missing: dict[str, float | None] = {"mean": None, "std": None}
    lr: dict[str, float | None]
    other: dict[str, float | None]
    lr_cells: list[tuple[float | None, float | None]] = []
    other_cells: list[tuple[float | None, float | None]] = []
    rows = []
    for k in range(n + 1):
        if k == 0:
            r = lab.evaluate("fig3", lab.policy("none", "K=0 (none)"), "difficult", n,
                             radius=1.7)
            lr, other, everyone = missing, r.stat("success_rate"), r.stat("success_rate")
        elif k == n:
            r = lab.evaluate("fig3", lab.lrcam("paper", f"K={k}"), "difficult", n, radius=1.7)
            lr, other, everyone = r.stat("success_rate"), missing, r.stat("success_rate")
        else:
            pol = lab.lrcam("paper", f"K={k}", lrcam_agents=k)
            r = lab.evaluate("fig3", pol, "difficult", n, group_size=k, radius=1.7)
            lr, other = r.group_stat("lrcam", "success_rate"), \
                r.group_stat("default", "success_rate")
            everyone = r.stat("success_rate")
        lr_cells.append((lr["mean"], lr["std"]))
        other_cells.append((other["mean"], other["std"]))
        rows.append([str(k), _ms(lr), _ms(other), _ms(everyone)])
    plotting.plot_grouped_bars([f"K = {k}" for k in range(n + 1)],
                               {"robots using LR-CAM": lr_cells, "the others": other_cells},
                               lab.out / "fig3_partial.png", "success rate",
                               f"difficult r = 1.7, {n} robots, K of them use LR-CAM")
    base = other_cells[0][0] or 0.0
    others = [c[0] for c in other_cells[1:n] if c[0] is not None]
    users = [c[0] for c in lr_cells[1:] if c[0] is not None]
    body = (
        f"Difficult scenario, r = 1.7 m, {n} robots; robots 0..K-1 use LR-CAM (paper policy), "
        "the others only their goal-reaching controller. Paper: a plot without numbers; its "
        "text says the success of both groups rises significantly as soon as some robots use "
        "LR-CAM.\n\n"
        + _table(["K", "LR-CAM robots", "the others", "all robots"], rows)
        + "\nThe robots without LR-CAM head straight for the centre, where all the antipodal "
        "paths of this scenario meet: when two or more of them run (K <= 3) they can meet each "
        "other there, and an LR-CAM robot can only steer itself out of the way, not keep two "
        "others apart.\n"
        + "\n![partial adoption](fig3_partial.png)\n\n"
        + "Command (K = 2): "
        + _cmd(f"lrcam evaluate --policy lrcam --checkpoint {CHECKPOINTS['paper'].name} "
               f"--lrcam-agents 2 --scenario difficult --agents {n} --radius 1.7",
               f"--trials {lab.plan.trials} --repeats {lab.plan.repeats} --seed {lab.plan.seed}")
        + "\n"
    )
    claims = [
        ("partial adoption raises the success of the robots without LR-CAM (K = 1..4 vs K = 0)",
         bool(others) and min(others) > base,
         f"K=0: {base:.3f}; K=1..4: " + ", ".join(f"{o:.3f}" for o in others)),
        ("the robots using LR-CAM succeed more often than robots without it at K = 0",
         bool(users) and min(users) > base,
         "K=1..5: " + ", ".join(f"{u:.3f}" for u in users)),
    ]
    return Section("fig3", "Fig. 3: partial adoption (5 robots)", body, claims=claims)


def table1_unseen(lab: Lab) -> Section:
    """Table I: the unseen 8-robot task, all neighbours against the 6 most critical, at r = 1.7
    and the long-range r = 5.5, with and without ``lrcam adapt``."""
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
    rows = []
    results = {}
    for adapted_label, ckpt in (("no", CHECKPOINTS["paper"]), ("yes", adapted)):
        for obs_label, top_k in (("all neighbours", None), ("6 most critical", 6)):
            opts: dict[str, Any] = {"checkpoint": ckpt}
            if top_k:
                opts["top_k"] = top_k
            pol = lab.policy("lrcam", f"lrcam {obs_label}, adapt {adapted_label}", **opts)
            cells = []
            for radius in (1.7, 5.5):
                r = lab.evaluate("table1", pol, "difficult", n, radius=radius)
                results[(adapted_label, obs_label, radius)] = r
                cells.append(_versus(r, "success_rate", PAPER["table1"][obs_label]))
                cells.append(_ms(r.stat("restrictiveness")))
            rows.append([obs_label, adapted_label, *cells])
    body = (
        f"Difficult scenario, {n} robots (the paper policy never saw more than 6). "
        "`adapt yes`: " + _cmd(f"lrcam adapt --checkpoint {CHECKPOINTS['paper'].name} "
                               f"--scenario difficult --agents {n} "
                               f"--iterations {lab.plan.adapt_iterations} --out adapted_8.msgpack")
        + f" ({adapt_s:.0f} s here), written to `adapted_8.msgpack`. The paper gives one "
        "success rate per row and does not say at which radius; it is set beside both. "
        "'differs' = |ours - paper| exceeds our std over repeats. Where ours differ, the likely "
        "reasons: the deployed policy overrides only near the tube (the gate, not in the "
        "paper; docs/lrcam.md has the bare network's figures), and our training keeps "
        "episodes running across iterations, which gave far more data per second than the "
        "paper's per-task buffers.\n\n"
        + _table(["observation", "adapted", "success r=1.7", "paper", "differs",
                  "restrictiveness r=1.7", "success r=5.5", "paper", "differs",
                  "restrictiveness r=5.5"], rows)
        + "\nCommand (one cell): "
        + _cmd(f"lrcam evaluate --policy lrcam --checkpoint {CHECKPOINTS['paper'].name} "
               f"--top-k 6 --scenario difficult --agents {n} --radius 5.5",
               f"--trials {lab.plan.trials} --repeats {lab.plan.repeats} --seed {lab.plan.seed}")
        + "\n"
    )
    top6 = _mean(results[("no", "6 most critical", 1.7)])
    allnb = _mean(results[("no", "all neighbours", 1.7)])
    ad = _mean(results[("yes", "all neighbours", 1.7)])
    claims = [
        ("the 6 most critical neighbours do at least as well as all of them (N = 8, r = 1.7)",
         top6 >= allnb, f"top-6 {top6:.3f}, all {allnb:.3f}"),
        ("adaptation to N = 8 does not lower success (all neighbours, r = 1.7)",
         ad >= allnb, f"adapted {ad:.3f}, not adapted {allnb:.3f}"),
    ]
    return Section("table1", "Table I: the unseen 8-robot task", body, claims=claims)


def _at_least_and_once_more(a: list[float], b: list[float], higher: bool = True) -> bool:
    """a is at least as good as b everywhere and strictly better somewhere."""
    if not higher:
        a, b = [-x for x in a], [-x for x in b]
    return all(x >= y for x, y in zip(a, b, strict=True)) and any(
        x > y for x, y in zip(a, b, strict=True))


def _ablation(lab: Lab, key: str, title: str, intro: str, ours: tuple[str, str],
              theirs: tuple[str, str], paper_success: dict[str, dict[int, float]],
              paper_restr: dict[str, dict[int, float]] | None, why: str) -> Section:
    """Two policies of the same protocol but one change, on N = 4, 5, 6, as deployed (gated)
    and as bare networks (``--gate inf``, what the ablation trained)."""
    counts = lab.sizes((4, 5, 6))
    sizes = ", ".join(str(n) for n in counts)
    (label_a, ck_a), (label_b, ck_b) = ours, theirs
    rows_of = [(label_a, ck_a, math.inf), (label_b, ck_b, math.inf),
               (label_a, ck_a, None), (label_b, ck_b, None)]
    paper_keys = dict(zip((label_a, label_b), paper_success, strict=True))
    res: dict[tuple[str, float | None, int], EvalResult] = {}
    for lbl, ck, gate in rows_of:
        opts: dict[str, Any] = {} if gate is None else {"gate": gate}
        shown = lbl if gate is None else f"{lbl}, no gate"
        pol = lab.lrcam(ck, shown, **opts)
        for n in counts:
            res[(lbl, gate, n)] = lab.evaluate(key, pol, "difficult", n, radius=1.7)
    header = ["policy"] + [c for n in counts for c in (f"N={n} ours", "paper", "differs")]

    def rows(metric: str, paper: dict[str, dict[int, float]]) -> list[list[str]]:
        out = []
        for lbl, _, gate in rows_of:
            shown = lbl + (" (bare network, --gate inf)" if gate is not None else " (deployed)")
            out.append([shown] + [c for n in counts for c in _versus(
                res[(lbl, gate, n)], metric, paper[paper_keys[lbl]][n]).split(" | ")])
        return out

    body = (intro + "\n\nSuccess rate:\n\n" + _table(header, rows("success_rate", paper_success)))
    claims = []
    for gate, how in ((math.inf, "bare networks"), (None, "deployed")):
        sa = [_mean(res[(label_a, gate, n)]) for n in counts]
        sb = [_mean(res[(label_b, gate, n)]) for n in counts]
        claims.append((f"{label_a} beats {label_b} in success ({how}; at least as high at "
                       f"N = {sizes}, higher at one)", _at_least_and_once_more(sa, sb),
                       ", ".join(f"N={n}: {a:.3f} vs {b:.3f}"
                                 for n, a, b in zip(counts, sa, sb, strict=True))))
        if paper_restr is not None:
            ra = [_mean(res[(label_a, gate, n)], "restrictiveness") for n in counts]
            rb = [_mean(res[(label_b, gate, n)], "restrictiveness") for n in counts]
            claims.append((f"{label_a} is less restrictive than {label_b} ({how}; at most as "
                           f"high at N = {sizes}, lower at one)",
                           _at_least_and_once_more(ra, rb, higher=False),
                           ", ".join(f"N={n}: {a:.3f} vs {b:.3f}"
                                     for n, a, b in zip(counts, ra, rb, strict=True))))
    if paper_restr is not None:
        body += ("\nRestrictiveness factor:\n\n"
                 + _table(header, rows("restrictiveness", paper_restr)))
    body += ("\n'differs' = |ours - paper| exceeds our std over repeats. " + why + "\n\n"
             + "Command: " + _eval_cmd(lab.plan, "lrcam", "difficult", "4,5,6",
                                       f"--radius 1.7 --checkpoint {CHECKPOINTS[ck_b].name}")
             + f" (add `--gate inf` for the bare network; the same with "
             f"{CHECKPOINTS[ck_a].name}).\n")
    return Section(key, title, body, claims=claims)


def tables23_reward(lab: Lab) -> Section:
    return _ablation(
        lab, "reward", "Tables II and III: HJ reward against the naive distance reward",
        "Difficult scenario, r = 1.7 m. Both policies follow the paper's protocol under the "
        "same budget (`configs/paper.toml` and `configs/paper_distance.toml`, which differ "
        "only in `reward`).",
        ("HJ reward", "paper"), ("distance reward", "distance"),
        {"hj": PAPER["table2"]["hj"], "distance": PAPER["table2"]["distance"]},
        {"hj": PAPER["table3"]["hj"], "distance": PAPER["table3"]["distance"]},
        "Where ours differ from the paper, the likely reasons: our restrictiveness counts "
        "overridden steps over the steps a robot is travelling, and the deployed policies only "
        "override near the tube (the gate), so ours are far lower than the paper's 0.45 to "
        "0.54; and the distance-reward policy still observes the HJ value of each neighbour "
        "(the observation is the same for both policies), so what it lacks is only the reward "
        "shaping, which the +-300 terminal rewards largely make up for at 10 Hz.",
    )


def table4_history(lab: Lab) -> Section:
    return _ablation(
        lab, "history", "Table IV: history of observations against a single step",
        "Difficult scenario, r = 1.7 m. Both policies follow the paper's protocol under the "
        "same budget (`configs/paper.toml` and `configs/paper_single_step.toml`: 4 frames and "
        "3 past actions against the current frame alone).",
        ("history", "paper"), ("single step", "single_step"),
        {"history": PAPER["table4"]["history"], "single": PAPER["table4"]["single"]},
        None,
        "Where ours differ from the paper, the likely reason: every slot of our frame carries "
        "the neighbour's HJ value, which already encodes the closing speed and heading a "
        "history would reveal, so one frame holds most of what the four give.",
    )


def moderate_and_variants(lab: Lab) -> Section:
    """The moderate scenario for N = 3..6, and the frozen-robot and stop-and-stay variants."""
    names = ("none", "hj-mip", "hj-rule", "orca")
    pols = [lab.policy(n) for n in names]
    pols += [lab.lrcam("paper"), lab.lrcam("paper", "lrcam-shield", shield=True)]
    labels = [p.name for p in pols]
    counts = lab.sizes((3, 4, 5, 6))
    mod = {(p.name, n): lab.evaluate("moderate", p, "moderate", n) for n in counts for p in pols}
    rows = [[str(n)] + [_ms(mod[(lbl, n)].stat("success_rate")) for lbl in labels]
            for n in counts]
    rrows = [[str(n)] + [_ms(mod[(lbl, n)].stat("restrictiveness")) for lbl in labels]
             for n in counts]
    variants = (
        ("1 frozen robot", {"num_frozen": 1}),
        ("2 frozen robots", {"num_frozen": 2}),
        ("no stop-and-stay (finished robots leave)", {"stop_and_stay": False}),
    )
    vrows = []
    for text, opts in variants:
        cells = []
        for p in pols:
            r = lab.evaluate("variants", p, "difficult", 6, radius=1.7, **opts)
            cells.append(_ms(r.stat("success_rate")))
        vrows.append([text, *cells])
    body = (
        "The paper trains on the moderate scenario (starts and goals between two circles) and "
        "on frozen robots and stop-and-stay, but reports no numbers for them.\n\n"
        "Moderate scenario, success rate:\n\n" + _table(["N", *labels], rows)
        + "\nModerate scenario, restrictiveness factor:\n\n" + _table(["N", *labels], rrows)
        + "\nDifficult scenario, r = 1.7 m, 6 robots, success rate (frozen robots count as "
        "obstacles, not as robots to score):\n\n" + _table(["variant", *labels], vrows)
        + "\nCommands: " + _eval_cmd(lab.plan, "none,hj-mip,hj-rule,orca,lrcam,lrcam-shield",
                                     "moderate", "3,4,5,6",
                                     f"--checkpoint {CHECKPOINTS['paper'].name}")
        + "; the variants add `--frozen 1`, `--frozen 2` or `--no-stop-and-stay` to "
        "`--scenario difficult --agents 6 --radius 1.7`.\n"
    )
    return Section("moderate", "Moderate scenario, frozen robots, stop-and-stay", body)


def trajectories(lab: Lab) -> Section:
    """Fig. 4 and 5: a crowded 6-robot task (r = 1.5) and a long-range 8-robot one (r = 5.5)."""
    from lrcam import plotting
    from lrcam.metrics import summarise

    pol = lab.lrcam("paper")
    parts = []
    for fig, n, radius in (("fig4", 6, 1.5), ("fig5", 8, 5.5)):
        cfg = scenarios.make_config("difficult", num_agents=n, radius=radius)
        k_spec, k_run = repeat_keys(lab.plan.seed, 0)
        spec = scenarios.sample(k_spec, cfg, lab.sim, 1)
        state, traj = run_policy(pol, lab.sim, spec, k_run, record=True)
        assert traj is not None
        s = summarise(spec, state)
        traj = _until_done(traj)
        title = f"difficult r = {radius}, {n} robots, seed {lab.plan.seed}, lrcam"
        plotting.plot_trajectories(lab.sim, spec, traj, lab.out / f"{fig}_trajectories.png",
                                   title=title)
        plotting.animate_trajectories(lab.sim, spec, traj, lab.out / f"{fig}_trajectories.gif",
                                      max_frames=40 if lab.plan.quick else 200)
        parts.append(
            f"**{fig[:3].capitalize()}. {fig[3:]}**: {n} robots, r = {radius} m: success "
            f"{s.success_rate:.2f}, restrictiveness {s.restrictiveness:.2f}, collisions "
            f"{s.collision_rate:.2f}.\n\n![{fig}]({fig}_trajectories.png) "
            f"(animated: [{fig}_trajectories.gif]({fig}_trajectories.gif))\n\nCommand: "
            + _cmd(f"lrcam simulate --policy lrcam --checkpoint {CHECKPOINTS['paper'].name} "
                   f"--scenario difficult --agents {n} --radius {radius} --seed {lab.plan.seed} "
                   f"--plot {fig}.png --gif {fig}.gif") + "\n")
    body = ("The first episode of the evaluation seed (not chosen by hand), paper policy. Colour "
            "per robot, opacity growing with time, yellow dots where LR-CAM overrode the default "
            "controller; circles: start, stars: goals.\n\n" + "\n".join(parts))
    return Section("trajectories", "Fig. 4 and 5: trajectories", body)


def _until_done(traj: Trajectory) -> Trajectory:
    """The recording up to one second after the last robot stopped travelling (the rollout
    runs to the time limit; the idle tail would only stretch the figures)."""
    status = np.asarray(traj.status)  # [T + 1, B, N]
    moving = np.flatnonzero((status == TRAVELLING).any(axis=(1, 2)))
    end = min(status.shape[0], (int(moving[-1]) if moving.size else 0) + 11)
    return Trajectory(pose=traj.pose[:end], overriding=traj.overriding[: end - 1],
                      status=traj.status[:end])


def training_cost(lab: Lab) -> Section:
    """Wall time and agent-steps to reach the targets, from the shipped policies' training logs
    (validation every 20 iterations on seed 10007)."""
    rows = []
    found = {}
    for label, fname in TRAINING_RUNS.items():
        path = lab.training_logs / fname
        if not path.exists():
            rows.append([label, "log not found", "", "", "", ""])
            continue
        recs = []
        for line in path.read_text().splitlines():
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "val_score" in d:
                recs.append(d)
        found[label] = recs
        cells = [label]
        for threshold in (0.90, 0.99):
            hit = next((d for d in recs if _val_min_success(d) >= threshold), None)
            cells.append("not reached" if hit is None else
                         f"it {hit['iteration']}: {hit['agent_steps'] / 1e6:.2f} M, "
                         f"{hit['wall_s'] / 60:.1f} min")
        best = max(recs, key=lambda d: d["val_score"]) if recs else None
        cells.append("" if best is None else f"it {best['iteration']} "
                     f"(min val success {_val_min_success(best):.3f})")
        cells.append(str(recs[-1]["iteration"]) if recs else "")
        rows.append(cells)
    body = (
        "From the training logs of the shipped policies (`metrics.jsonl`, in "
        f"`{_shown(lab.training_logs)}`): the first validation (greedy policy, difficult "
        "r = 1.7, 32 episodes per team size 3..6, seed 10007, every 20 iterations) whose worst "
        "team size reaches the threshold. Agent-steps count robots travelling; wall time is "
        "what each run took on this shared 2-core machine (other jobs ran beside them, so "
        "agent-steps are the fairer yardstick). Paper: 25 % less training time with the HJ "
        "reward than with the distance reward.\n\n"
        + _table(["run", "min val success >= 0.90", ">= 0.99", "best", "iterations run"], rows)
    )
    claims = []
    hj, dist = found.get("HJ reward (paper policy)"), found.get("distance reward")
    if hj and dist:
        a = next((d for d in hj if _val_min_success(d) >= 0.9), None)
        b = next((d for d in dist if _val_min_success(d) >= 0.9), None)
        if a is not None:
            cost_b = "never" if b is None else f"{b['agent_steps'] / 1e6:.2f} M"
            claims.append((
                "the HJ reward reaches 0.90 validation success with fewer agent-steps than the "
                "distance reward",
                b is None or a["agent_steps"] < b["agent_steps"],
                f"HJ {a['agent_steps'] / 1e6:.2f} M, distance {cost_b}"))
    return Section("training", "Training cost", body, claims=claims)


def _val_min_success(d: dict[str, Any]) -> float:
    vals = [v for k, v in d.items() if k.startswith("val_success_")]
    return min(vals) if vals else 0.0


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


PARTS: dict[str, Callable[[Lab], Section]] = {
    "fig2": fig2_baselines,
    "fig3": fig3_partial,
    "table1": table1_unseen,
    "reward": tables23_reward,
    "history": table4_history,
    "moderate": moderate_and_variants,
    "trajectories": trajectories,
    "training": training_cost,
}


# ----------------------------------------------------------------------------------------------
# the report

def software() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("lrcam", "numpy", "jax", "jaxlib", "flax", "optax", "hj-reachability",
                 "highspy", "pyrvo", "matplotlib"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=DATA, text=True,
                             capture_output=True, timeout=10)
        if rev.returncode == 0:
            dirty = subprocess.run(["git", "status", "--porcelain", "--", "."],
                                   cwd=DATA.parent, text=True, capture_output=True, timeout=10)
            out["lrcam git commit"] = rev.stdout.strip() + (" (+ local changes)"
                                                            if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _policy_line(name: str, path: Path) -> str:
    from lrcam.learned.checkpoint import load_policy_checkpoint

    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    _, _, meta = load_policy_checkpoint(path)
    it = (meta.get("info") or meta.get("progress") or {}).get("iteration", "?")
    return f"| {name} | `{path.name}` | {digest} | {it} |"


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
    sections = []
    sw = software()  # before the run: the code that made the numbers
    t_all = time.perf_counter()
    for key in plan.parts or tuple(PARTS):
        log(f"reproduce: {key} ...")
        t0 = time.perf_counter()
        section = PARTS[key](lab)
        section.wall_s = time.perf_counter() - t0
        sections.append(section)
        log(f"reproduce: {key} done in {section.wall_s:.0f} s")
        # Written after every part: an interrupted run keeps what it finished.
        _write(out, plan, lab, sections, time.perf_counter() - t_all, command, sw)
    return out / "report.md"


def _write(out: Path, plan: Plan, lab: Lab, sections: list[Section], wall: float,
           command: str, sw: dict[str, str]) -> None:
    atomic_write_text(out / "results.json", json.dumps(lab.results, indent=1) + "\n")
    lines = [
        "# LR-CAM: the paper's experiments, reproduced",
        "",
        f"Made by `{command or 'lrcam reproduce'}` on {time.strftime('%Y-%m-%d %H:%M %Z')}: "
        f"{plan.trials} trials x {plan.repeats} repeats per evaluation, seed {plan.seed} (every "
        "policy meets the same episodes), mean ± sample std over the repeats. Every evaluation "
        "is in `results.json`. The paper's values are from its Tables I to IV; its Fig. 2 and 3 "
        "are plots without numbers, so for them the paper's claims are checked instead.",
        "",
        "Metrics: success = robots that reached their goal without a collision / robots; "
        "restrictiveness factor = robot-steps on which LR-CAM (or a baseline) did not follow "
        "the default controller / robot-steps travelling (the paper counts 'interrupting "
        "actions over all actions').",
        "",
        "## Claims checked",
        "",
        "| claim | holds | numbers |",
        "|---|---|---|",
    ]
    for s in sections:
        for text, holds, numbers in s.claims:
            lines.append(f"| {text} | {'yes' if holds else '**no**'} | {numbers} |")
    lines += ["", "## Wall time", "", "| part | wall time [s] |", "|---|---|"]
    lines += [f"| {s.title} | {s.wall_s:.0f} |" for s in sections]
    lines += [f"| total | {wall:.0f} |", ""]
    for s in sections:
        lines += [f"## {s.title}", "", s.body.rstrip(), ""]
    lines += ["## Policies", "", "| role | file (lrcam/data) | sha256 | training iteration |",
              "|---|---|---|---|"]
    for name, path in CHECKPOINTS.items():
        lines.append(_policy_line(name, path))
    lines += ["", "## Software and machine", "", "| | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in sw.items()]
    lines += [f"| CPU cores | {os.cpu_count()} |",
              f"| XLA_FLAGS | `{os.environ.get('XLA_FLAGS', '')}` |", ""]
    atomic_write_text(out / "report.md", "\n".join(lines))

