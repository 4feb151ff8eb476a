"""The paper's claims, checked on the experiments' records: each function returns the claims
of one part as ``(claim, holds, the numbers behind it)``; the report tabulates them.

A claim is what the paper's text asserts where it gives no values (Fig. 2 and 3) or what its
tables imply (one policy better than the other); ``lrcam.reproduce.paper`` holds the thresholds.
"""

from __future__ import annotations

import math

from lrcam.evaluation import EvalResult
from lrcam.reproduce import records
from lrcam.reproduce.paper import PAPER

Claim = tuple[str, bool, str]


def mean(r: EvalResult, metric: str = "success_rate") -> float:
    """The mean of ``metric`` over repeats (nan where it was not measured)."""
    m = r.stat(metric)["mean"]
    return math.nan if m is None else float(m)


def fig2(rec: records.Baselines) -> list[Claim]:
    margins = [mean(rec.get("lrcam", n)) - mean(rec.get("hj-mip", n)) for n in rec.counts]
    above = min(mean(rec.get("lrcam", n)) for n in rec.counts)
    return [
        ("LR-CAM beats the classical baseline (hj-mip) by at least 30 points at every N",
         min(margins) >= PAPER["fig2"]["min_margin_over_hj_mip"],
         "margins " + ", ".join(f"N={n}: {m:+.2f}"
                                for n, m in zip(rec.counts, margins, strict=True))),
        ("LR-CAM's success stays above 0.90 at every N", above > PAPER["fig2"]["min_success"],
         f"lowest {above:.3f}"),
    ]


def fig3(rec: records.PartialAdoption) -> list[Claim]:
    base = rec.rows[0].others["mean"] or 0.0
    others = [r.others["mean"] for r in rec.rows[1:rec.n] if r.others["mean"] is not None]
    users = [r.lrcam["mean"] for r in rec.rows[1:] if r.lrcam["mean"] is not None]
    return [
        ("partial adoption raises the success of the robots without LR-CAM (K = 1..4 vs K = 0)",
         bool(others) and min(others) > base,
         f"K=0: {base:.3f}; K=1..4: " + ", ".join(f"{o:.3f}" for o in others)),
        ("the robots using LR-CAM succeed more often than robots without it at K = 0",
         bool(users) and min(users) > base,
         "K=1..5: " + ", ".join(f"{u:.3f}" for u in users)),
    ]


def table1(rec: records.UnseenTeam) -> list[Claim]:
    top6 = mean(rec.results[("no", "6 most critical", 1.7)])
    allnb = mean(rec.results[("no", "all neighbours", 1.7)])
    ad = mean(rec.results[("yes", "all neighbours", 1.7)])
    return [
        ("the 6 most critical neighbours do at least as well as all of them (N = 8, r = 1.7)",
         top6 >= allnb, f"top-6 {top6:.3f}, all {allnb:.3f}"),
        ("adaptation to N = 8 does not lower success (all neighbours, r = 1.7)",
         ad >= allnb, f"adapted {ad:.3f}, not adapted {allnb:.3f}"),
    ]


def _at_least_and_once_more(a: list[float], b: list[float], higher: bool = True) -> bool:
    """a is at least as good as b everywhere and strictly better somewhere."""
    if not higher:
        a, b = [-x for x in a], [-x for x in b]
    return all(x >= y for x, y in zip(a, b, strict=True)) and any(
        x > y for x, y in zip(a, b, strict=True))


def ablation(rec: records.Ablation, restrictiveness: bool) -> list[Claim]:
    """Ours beats theirs in success (and, where the paper tabulates it, is less restrictive),
    as bare networks and as deployed."""
    (label_a, _), (label_b, _) = rec.ours, rec.theirs
    sizes = ", ".join(str(n) for n in rec.counts)
    claims = []
    for gate, how in ((math.inf, "bare networks"), (None, "deployed")):
        sa = [mean(rec.results[(label_a, gate, n)]) for n in rec.counts]
        sb = [mean(rec.results[(label_b, gate, n)]) for n in rec.counts]
        claims.append((f"{label_a} beats {label_b} in success ({how}; at least as high at "
                       f"N = {sizes}, higher at one)", _at_least_and_once_more(sa, sb),
                       _pairs(rec.counts, sa, sb)))
        if restrictiveness:
            ra = [mean(rec.results[(label_a, gate, n)], "restrictiveness") for n in rec.counts]
            rb = [mean(rec.results[(label_b, gate, n)], "restrictiveness") for n in rec.counts]
            claims.append((f"{label_a} is less restrictive than {label_b} ({how}; at most as "
                           f"high at N = {sizes}, lower at one)",
                           _at_least_and_once_more(ra, rb, higher=False),
                           _pairs(rec.counts, ra, rb)))
    return claims


def _pairs(counts: tuple[int, ...], a: list[float], b: list[float]) -> str:
    return ", ".join(f"N={n}: {x:.3f} vs {y:.3f}" for n, x, y in zip(counts, a, b, strict=True))


def training(rec: records.TrainingCost) -> list[Claim]:
    hj, dist = rec.runs.get("HJ reward (paper policy)"), rec.runs.get("distance reward")
    if not (hj and hj.records and dist and dist.records):
        return []
    a, b = hj.first[0.90], dist.first[0.90]
    if a is None:
        return []
    cost_b = "never" if b is None else f"{b['agent_steps'] / 1e6:.2f} M"
    return [(
        "the HJ reward reaches 0.90 validation success with fewer agent-steps than the "
        "distance reward",
        b is None or a["agent_steps"] < b["agent_steps"],
        f"HJ {a['agent_steps'] / 1e6:.2f} M, distance {cost_b}")]
