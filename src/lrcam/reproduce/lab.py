"""What a reproduction runs (:class:`Plan`) and where its evaluations run (:class:`Lab`).

Every evaluation uses the plan's seed, so every policy meets exactly the same episodes
(``lrcam.evaluation``); the lab builds each policy once and runs each (policy, episodes) pair
once, whichever parts ask for it. The policies and training logs are the package's own
(``lrcam/data``); docs/lrcam.md says how each policy was trained.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import EvalResult, evaluate
from lrcam.io import data_path
from lrcam.policies import Policy, make_policy

# The shipped policies:
# - paper: the paper's protocol (meta-trained on teams of 3..6), the "LR-CAM" of every part;
# - default: the package's default (fine-tuned on 3..8), shown beside it in Fig. 2;
# - distance, single_step: the ablations of Tables II to IV, trained under the paper policy's
#   budget with one change each.
CHECKPOINTS = {
    "paper": data_path("lrcam_burger_paper.msgpack"),
    "default": data_path("lrcam_burger.msgpack"),
    "distance": data_path("lrcam_burger_distance.msgpack"),
    "single_step": data_path("lrcam_burger_single_step.msgpack"),
}
# The training-cost part reads the metrics.jsonl of each shipped policy's training run, shipped
# in lrcam/data/training (copies of docs/results/training; --training-logs gives another folder).
TRAINING_LOGS = data_path("training")
TRAINING_RUNS = {
    "HJ reward (paper policy)": "paper_metrics.jsonl",
    "distance reward": "distance_metrics.jsonl",
    "single-step observation": "single_step_metrics.jsonl",
}

# The parts of a reproduction, in the report's order (lrcam.reproduce.runner runs each).
PARTS = ("fig2", "fig3", "table1", "reward", "history", "moderate", "trajectories", "training")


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

    @property
    def planned(self) -> tuple[str, ...]:
        """The parts this plan runs, in order (all of :data:`PARTS` when none is named)."""
        return self.parts or PARTS


# --quick: every part with fewer episodes and team sizes (the whole pipeline in a few minutes).
QUICK: dict[str, Any] = {"trials": 8, "repeats": 2, "adapt_iterations": 1, "quick": True}


class Lab:
    """Runs the evaluations of a reproduction and keeps every result (``results``: one dict per
    evaluation, as ``lrcam evaluate --json`` writes it, with the part that asked for it)."""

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
        """The team sizes to run of ``counts`` (``--quick``: the largest only)."""
        return counts[-1:] if self.plan.quick else counts

    def lrcam(self, which: str = "paper", label: str = "lrcam", shield: bool = False,
              **options: Any) -> Policy:
        """The shipped policy ``which`` (a key of :data:`CHECKPOINTS`), shown as ``label``."""
        return self.policy("lrcam-shield" if shield else "lrcam", label,
                           checkpoint=CHECKPOINTS[which], **options)

    def evaluate(self, part: str, policy: Policy, scenario: str, n: int,
                 **scenario_options: Any) -> EvalResult:
        """Evaluate on the plan's seed; an evaluation another part already ran (the same policy
        on the same episodes) is reused under this part's label, not run again."""
        run = (self._base_of[id(policy)], scenario, n,
               tuple(sorted(scenario_options.items())))
        if run not in self._runs:
            cfg = scenarios.make_config(scenario, num_agents=n, **scenario_options)
            self._runs[run] = evaluate(policy, scenario, cfg, self.sim, trials=self.plan.trials,
                                       repeats=self.plan.repeats, seed=self.plan.seed,
                                       progress=self.progress)
        r = dataclasses.replace(self._runs[run], policy=policy.name)
        self.results.append({"part": part, **r.as_dict()})
        return r
