"""What each experiment of ``lrcam.reproduce.experiments`` returns: plain records of results
(``EvalResult``), recorded episodes and parsed training logs, with the setups they iterate
over. The presenting modules (claims, sections, figures, report) read these and never import
the experiments, so nothing that writes the report can run a policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrcam.config import SimConfig
from lrcam.episodes import Trajectory
from lrcam.evaluation import EvalResult
from lrcam.metrics import Summary
from lrcam.scenarios.base import EpisodeSpec

Stat = dict[str, float | None]  # {"mean": ..., "std": ...}, None where nothing was measured

BASELINES = ("none", "hj-pairwise", "hj-mip", "hj-rule", "orca")
ADAPTED = ("no", "yes")  # Table I: before and after ``lrcam adapt``
OBSERVATIONS: tuple[tuple[str, int | None], ...] = (("all neighbours", None),
                                                     ("6 most critical", 6))
UNSEEN_RADII = (1.7, 5.5)
VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("1 frozen robot", {"num_frozen": 1}),
    ("2 frozen robots", {"num_frozen": 2}),
    ("no stop-and-stay (finished robots leave)", {"stop_and_stay": False}),
)
THRESHOLDS = (0.90, 0.99)  # training cost: the validation success to reach


@dataclass(frozen=True)
class Baselines:
    """Fig. 2: every policy (``names``, in column order) at every team size ``counts``."""

    counts: tuple[int, ...]
    names: list[str]
    results: list[EvalResult]

    def get(self, name: str, n: int) -> EvalResult:
        return next(r for r in self.results if r.policy == name and r.agents == n)


@dataclass(frozen=True)
class Adoption:
    """Fig. 3, one row: K robots use LR-CAM; the success of each group and of all robots."""

    k: int
    lrcam: Stat
    others: Stat
    everyone: Stat


@dataclass(frozen=True)
class PartialAdoption:
    n: int
    rows: list[Adoption]  # K = 0..n


@dataclass(frozen=True)
class UnseenTeam:
    """Table I: ``results[(adapted, observation, radius)]`` for the n-robot task."""

    n: int
    adapt_s: float
    results: dict[tuple[str, str, float], EvalResult]


@dataclass(frozen=True)
class Ablation:
    """Tables II-IV: two policies of one protocol but one change (``ours``, ``theirs``: label and
    checkpoint key); ``results[(label, gate, N)]``, gate inf = the bare network, None = deployed."""

    key: str
    ours: tuple[str, str]
    theirs: tuple[str, str]
    counts: tuple[int, ...]
    results: dict[tuple[str, float | None, int], EvalResult]

    @property
    def rows(self) -> list[tuple[str, str, float | None]]:
        """(label, checkpoint key, gate): both bare networks, then both deployed policies."""
        (a, ck_a), (b, ck_b) = self.ours, self.theirs
        return [(a, ck_a, math.inf), (b, ck_b, math.inf), (a, ck_a, None), (b, ck_b, None)]


@dataclass(frozen=True)
class Moderate:
    """The moderate scenario at every team size, and the difficult one's variants (one result
    per policy of ``labels``, in order)."""

    labels: list[str]
    counts: tuple[int, ...]
    moderate: dict[tuple[str, int], EvalResult]
    variants: list[tuple[str, list[EvalResult]]]


@dataclass(frozen=True)
class Episode:
    """One recorded episode (the first of the evaluation seed) of figure ``fig``."""

    fig: str
    n: int
    radius: float
    spec: EpisodeSpec
    traj: Trajectory
    summary: Summary


@dataclass(frozen=True)
class Trajectories:
    sim: SimConfig
    seed: int
    episodes: list[Episode]


@dataclass(frozen=True)
class RunCost:
    """One training run's validations (``records``), the first to reach each of
    :data:`THRESHOLDS` (None: never) and the best one."""

    records: list[dict[str, Any]]
    first: dict[float, dict[str, Any] | None]
    best: dict[str, Any] | None


@dataclass(frozen=True)
class TrainingCost:
    logs: Path
    runs: dict[str, RunCost | None]  # label -> None where the log was not found


def val_min_success(d: dict[str, Any]) -> float:
    """The worst team size's validation success of one record (0 where none is logged)."""
    vals = [v for k, v in d.items() if k.startswith("val_success_")]
    return min(vals) if vals else 0.0
