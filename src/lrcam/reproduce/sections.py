"""One report section per part: an experiment's record as markdown (tables of mean ± std over
repeats, the paper's value beside ours, the command that reproduces it alone) with the claims
``lrcam.reproduce.claims`` checked. Nothing here runs a policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lrcam.evaluation import EvalResult
from lrcam.reproduce import claims, records
from lrcam.reproduce.lab import CHECKPOINTS, Plan
from lrcam.reproduce.paper import PAPER


@dataclass
class Section:
    key: str
    title: str
    body: str
    wall_s: float = 0.0
    claims: list[claims.Claim] = field(default_factory=list)  # (claim, holds, numbers)


def _ms(stat: dict[str, float | None], digits: int = 3) -> str:
    if stat["mean"] is None:
        return "n/a"
    return f"{stat['mean']:.{digits}f} ± {stat['std'] or 0.0:.{digits}f}"


def _versus(r: EvalResult, metric: str, paper: float) -> str:
    """'ours | paper | differs?' cells: differs when |ours - paper| exceeds our spread."""
    s = r.stat(metric)
    if s["mean"] is None:
        return f"n/a | {paper:.2f} | n/a"
    diff = s["mean"] - paper
    flag = "yes" if abs(diff) > (s["std"] or 0.0) else "no"
    return f"{_ms(s)} | {paper:.2f} | {flag} ({diff:+.2f})"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _cmd(*parts: str) -> str:
    return "`" + " ".join(p for p in parts if p) + "`"


def _episodes(plan: Plan) -> str:
    return f"--trials {plan.trials} --repeats {plan.repeats} --seed {plan.seed}"


def _eval_cmd(plan: Plan, policies: str, scenario: str, agents: str, extra: str = "") -> str:
    return _cmd("lrcam compare --policies", policies, "--scenario", scenario, "--agents", agents,
                _episodes(plan), extra, "--out DIR")


def _paper_ckpt() -> str:
    return CHECKPOINTS["paper"].name


def fig2(rec: records.Baselines, plan: Plan) -> Section:
    def rows(metric: str) -> list[list[str]]:
        return [[str(n)] + [_ms(rec.get(name, n).stat(metric)) for name in rec.names]
                for n in rec.counts]

    body = (
        "Difficult scenario, r = 1.7 m. `lrcam` is the paper-protocol policy (teams 3..6), "
        "`lrcam-shield` the same with the HJ filter behind it, `lrcam (default)` the "
        "package's default policy. Paper: a plot without numbers; its text says LR-CAM stays "
        "above 0.90 at every N and beats the classical baseline (hj-mip) by at least 30 %.\n\n"
        "Success rate (mean ± std over repeats):\n\n"
        + table(["N", *rec.names], rows("success_rate"))
        + "\nRestrictiveness factor (share of travelling robot-steps overridden):\n\n"
        + table(["N", *rec.names], rows("restrictiveness"))
        + "\n![success](fig2_success.png)\n\n![restrictiveness](fig2_restrictiveness.png)\n\n"
        + "Command: "
        + _eval_cmd(plan, ",".join(records.BASELINES) + ",lrcam,lrcam-shield", "difficult",
                    "3,4,5,6", f"--radius 1.7 --checkpoint {_paper_ckpt()}")
        + " (the checkpoint path is `lrcam/data/` in the package).\n"
    )
    return Section("fig2", "Fig. 2: LR-CAM against the classical baselines", body,
                   claims=claims.fig2(rec))


def fig3(rec: records.PartialAdoption, plan: Plan) -> Section:
    rows = [[str(r.k), _ms(r.lrcam), _ms(r.others), _ms(r.everyone)] for r in rec.rows]
    body = (
        f"Difficult scenario, r = 1.7 m, {rec.n} robots; robots 0..K-1 use LR-CAM (paper "
        "policy), the others only their goal-reaching controller. Paper: a plot without "
        "numbers; its text says the success of both groups rises significantly as soon as some "
        "robots use LR-CAM.\n\n"
        + table(["K", "LR-CAM robots", "the others", "all robots"], rows)
        + "\nThe robots without LR-CAM head straight for the centre, where all the antipodal "
        "paths of this scenario meet: when two or more of them run (K <= 3) they can meet each "
        "other there, and an LR-CAM robot can only steer itself out of the way, not keep two "
        "others apart.\n"
        + "\n![partial adoption](fig3_partial.png)\n\n"
        + "Command (K = 2): "
        + _cmd(f"lrcam evaluate --policy lrcam --checkpoint {_paper_ckpt()} "
               f"--filtered 2 --scenario difficult --agents {rec.n} --radius 1.7",
               _episodes(plan))
        + "\n"
    )
    return Section("fig3", "Fig. 3: partial adoption (5 robots)", body, claims=claims.fig3(rec))


def table1(rec: records.UnseenTeam, plan: Plan) -> Section:
    rows = []
    for adapted in records.ADAPTED:
        for obs, _ in records.OBSERVATIONS:
            cells = []
            for radius in records.UNSEEN_RADII:
                r = rec.results[(adapted, obs, radius)]
                cells += [_versus(r, "success_rate", PAPER["table1"][obs]),
                          _ms(r.stat("restrictiveness"))]
            rows.append([obs, adapted, *cells])
    body = (
        f"Difficult scenario, {rec.n} robots (the paper policy never saw more than 6). "
        "`adapt yes`: " + _cmd(f"lrcam adapt --checkpoint {_paper_ckpt()} "
                               f"--scenario difficult --agents {rec.n} "
                               f"--iterations {plan.adapt_iterations} --out adapted_8.msgpack")
        + f" ({rec.adapt_s:.0f} s here), written to `adapted_8.msgpack`. The paper gives one "
        "success rate per row and does not say at which radius; it is set beside both. "
        "'differs' = |ours - paper| exceeds our std over repeats. Where ours differ, the likely "
        "reasons: the deployed policy overrides only near the tube (the gate, not in the "
        "paper; docs/results/lrcam-history.md has the bare network's figures), and our "
        "training keeps "
        "episodes running across iterations, which gave far more data per second than the "
        "paper's per-task buffers.\n\n"
        + table(["observation", "adapted", "success r=1.7", "paper", "differs",
                 "restrictiveness r=1.7", "success r=5.5", "paper", "differs",
                 "restrictiveness r=5.5"], rows)
        + "\nCommand (one cell): "
        + _cmd(f"lrcam evaluate --policy lrcam --checkpoint {_paper_ckpt()} "
               f"--top-k 6 --scenario difficult --agents {rec.n} --radius 5.5", _episodes(plan))
        + "\n"
    )
    return Section("table1", "Table I: the unseen 8-robot task", body, claims=claims.table1(rec))


@dataclass(frozen=True)
class _AblationText:
    title: str
    intro: str
    paper_success: dict[str, dict[int, float]]  # paper row (ours, theirs) -> N -> success
    paper_restr: dict[str, dict[int, float]] | None  # the same for restrictiveness, if given
    why: str


_ABLATIONS = {
    "reward": _AblationText(
        "Tables II and III: HJ reward against the naive distance reward",
        "Difficult scenario, r = 1.7 m. Both policies follow the paper's protocol under the "
        "same budget (`configs/paper.toml` and `configs/paper_distance.toml`, which differ "
        "only in `reward`).",
        {"hj": PAPER["table2"]["hj"], "distance": PAPER["table2"]["distance"]},
        {"hj": PAPER["table3"]["hj"], "distance": PAPER["table3"]["distance"]},
        "Where ours differ from the paper, the likely reasons: our restrictiveness counts "
        "overridden steps over the steps a robot is travelling, and the deployed policies only "
        "override near the tube (the gate), so ours are far lower than the paper's 0.45 to "
        "0.54; and the distance-reward policy still observes the HJ value of each neighbour "
        "(the observation is the same for both policies), so what it lacks is only the reward "
        "shaping, which the +-300 terminal rewards largely make up for at 10 Hz."),
    "history": _AblationText(
        "Table IV: history of observations against a single step",
        "Difficult scenario, r = 1.7 m. Both policies follow the paper's protocol under the "
        "same budget (`configs/paper.toml` and `configs/paper_single_step.toml`: 4 frames and "
        "3 past actions against the current frame alone).",
        {"history": PAPER["table4"]["history"], "single": PAPER["table4"]["single"]},
        None,
        "Where ours differ from the paper, the likely reason: every slot of our frame carries "
        "the neighbour's HJ value, which already encodes the closing speed and heading a "
        "history would reveal, so one frame holds most of what the four give."),
}


def ablation(rec: records.Ablation, plan: Plan) -> Section:
    """Tables II-IV (which one: ``rec.key``): both policies bare and deployed, ours | paper."""
    text = _ABLATIONS[rec.key]
    (label_a, ck_a), (label_b, ck_b) = rec.ours, rec.theirs
    paper_keys = dict(zip((label_a, label_b), text.paper_success, strict=True))
    header = ["policy"] + [c for n in rec.counts for c in (f"N={n} ours", "paper", "differs")]

    def rows(metric: str, paper: dict[str, dict[int, float]]) -> list[list[str]]:
        out = []
        for lbl, _, gate in rec.rows:
            shown = lbl + (" (bare network, --gate inf)" if gate is not None else " (deployed)")
            out.append([shown] + [c for n in rec.counts for c in _versus(
                rec.results[(lbl, gate, n)], metric, paper[paper_keys[lbl]][n]).split(" | ")])
        return out

    body = (text.intro + "\n\nSuccess rate:\n\n"
            + table(header, rows("success_rate", text.paper_success)))
    if text.paper_restr is not None:
        body += ("\nRestrictiveness factor:\n\n"
                 + table(header, rows("restrictiveness", text.paper_restr)))
    body += ("\n'differs' = |ours - paper| exceeds our std over repeats. " + text.why + "\n\n"
             + "Command: " + _eval_cmd(plan, "lrcam", "difficult", "4,5,6",
                                       f"--radius 1.7 --checkpoint {CHECKPOINTS[ck_b].name}")
             + f" (add `--gate inf` for the bare network; the same with "
             f"{CHECKPOINTS[ck_a].name}).\n")
    return Section(rec.key, text.title, body,
                   claims=claims.ablation(rec, restrictiveness=text.paper_restr is not None))


def moderate(rec: records.Moderate, plan: Plan) -> Section:
    def rows(metric: str) -> list[list[str]]:
        return [[str(n)] + [_ms(rec.moderate[(lbl, n)].stat(metric)) for lbl in rec.labels]
                for n in rec.counts]

    vrows = [[text] + [_ms(r.stat("success_rate")) for r in res] for text, res in rec.variants]
    body = (
        "The paper trains on the moderate scenario (starts and goals between two circles) and "
        "on frozen robots and stop-and-stay, but reports no numbers for them.\n\n"
        "Moderate scenario, success rate:\n\n" + table(["N", *rec.labels], rows("success_rate"))
        + "\nModerate scenario, restrictiveness factor:\n\n"
        + table(["N", *rec.labels], rows("restrictiveness"))
        + "\nDifficult scenario, r = 1.7 m, 6 robots, success rate (frozen robots count as "
        "obstacles, not as robots to score):\n\n" + table(["variant", *rec.labels], vrows)
        + "\nCommands: " + _eval_cmd(plan, "none,hj-mip,hj-rule,orca,lrcam,lrcam-shield",
                                     "moderate", "3,4,5,6", f"--checkpoint {_paper_ckpt()}")
        + "; the variants add `--frozen 1`, `--frozen 2` or `--no-stop-and-stay` to "
        "`--scenario difficult --agents 6 --radius 1.7`.\n"
    )
    return Section("moderate", "Moderate scenario, frozen robots, stop-and-stay", body)


def trajectories(rec: records.Trajectories, plan: Plan) -> Section:
    parts = []
    for e in rec.episodes:
        s, fig = e.summary, e.fig
        parts.append(
            f"**{fig[:3].capitalize()}. {fig[3:]}**: {e.n} robots, r = {e.radius} m: success "
            f"{s.success_rate:.2f}, restrictiveness {s.restrictiveness:.2f}, collisions "
            f"{s.collision_rate:.2f}.\n\n![{fig}]({fig}_trajectories.png) "
            f"(animated: [{fig}_trajectories.gif]({fig}_trajectories.gif))\n\nCommand: "
            + _cmd(f"lrcam simulate --policy lrcam --checkpoint {_paper_ckpt()} "
                   f"--scenario difficult --agents {e.n} --radius {e.radius} "
                   f"--seed {plan.seed} --plot {fig}.png --gif {fig}.gif") + "\n")
    body = ("The first episode of the evaluation seed (not chosen by hand), paper policy. Colour "
            "per robot, opacity growing with time, yellow dots where LR-CAM overrode the default "
            "controller; circles: start, stars: goals.\n\n" + "\n".join(parts))
    return Section("trajectories", "Fig. 4 and 5: trajectories", body)


def training(rec: records.TrainingCost, plan: Plan) -> Section:
    rows = []
    for label, run in rec.runs.items():
        if run is None:
            rows.append([label, "log not found", "", "", "", ""])
            continue
        cells = [label]
        for threshold in records.THRESHOLDS:
            hit = run.first[threshold]
            cells.append("not reached" if hit is None else
                         f"it {hit['iteration']}: {hit['agent_steps'] / 1e6:.2f} M, "
                         f"{hit['wall_s'] / 60:.1f} min")
        best = run.best
        cells.append("" if best is None else f"it {best['iteration']} "
                     f"(min val success {records.val_min_success(best):.3f})")
        cells.append(str(run.records[-1]["iteration"]) if run.records else "")
        rows.append(cells)
    body = (
        "From the training logs of the shipped policies (`metrics.jsonl`, in "
        f"`{_shown(rec.logs)}`): the first validation (greedy policy, difficult "
        "r = 1.7, 32 episodes per team size 3..6, seed 10007, every 20 iterations) whose worst "
        "team size reaches the threshold. Agent-steps count robots travelling; wall time is "
        "what each run took on this shared 2-core machine (other jobs ran beside them, so "
        "agent-steps are the fairer yardstick). Paper: 25 % less training time with the HJ "
        "reward than with the distance reward.\n\n"
        + table(["run", "min val success >= 0.90", ">= 0.99", "best", "iterations run"], rows)
    )
    return Section("training", "Training cost", body, claims=claims.training(rec))


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)
