"""The paper's metrics, per episode and pooled over trials.

Counted robots are those present and not frozen. Definitions:

- success rate: fraction of counted robots that reached their goal without colliding (the
  paper's definition), or, for a wanderer (a robot with no goal to reach, ``lrcam.env``),
  that did not collide before the time limit (status "survived");
  collision rate and timeout rate likewise (a wanderer never times out).
- restrictiveness factor: steps on which a robot did not follow its default controller, over the
  steps it was still travelling (the paper: "fraction of interrupting actions over all actions").
  A wanderer travels until the time limit, so all its steps count, as for any robot.
- extra time to goal: time to reach the goal minus the straight-line time at v_max, averaged over
  the robots that reached one [s] (wanderers have none and do not enter it).
- minimum separation: closest centre distance of any two robots in the arena [m].

Pooled figures sum counts over all episodes of a batch (so an episode with more robots weighs
more), as the paper's rates over 100 trials do.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from lrcam.env import ABSENT, COLLIDED, FROZEN, REACHED, SURVIVED, TIMEOUT, EnvState
from lrcam.scenarios.base import EpisodeSpec


@dataclass(frozen=True)
class Summary:
    episodes: int
    robots: int  # counted robots over all episodes
    success_rate: float
    collision_rate: float
    timeout_rate: float
    restrictiveness: float
    extra_time_to_goal_s: float  # NaN if no robot succeeded
    min_separation_m: float  # smallest over all episodes

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def counted(state: EnvState, mask: np.ndarray | None = None) -> np.ndarray:
    status = np.asarray(state.status)
    out = (status != FROZEN) & (status != ABSENT)
    return out if mask is None else out & np.asarray(mask, bool)


def succeeded(status: np.ndarray) -> np.ndarray:
    """Robots that succeeded: reached their goal, or (wanderers) survived to the time limit."""
    return (status == REACHED) | (status == SURVIVED)


def per_episode_success(state: EnvState) -> np.ndarray:
    """Success rate of each episode [B] (NaN for an episode with no counted robot)."""
    c = counted(state)
    ok = succeeded(np.asarray(state.status)) & c
    n = c.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, ok.sum(1) / np.maximum(n, 1), np.nan)


def summarise(spec: EpisodeSpec, state: EnvState, mask: np.ndarray | None = None) -> Summary:
    """Pool the metrics of a finished batch. ``mask`` [B, N] restricts them to some robots (e.g.
    only those that use LR-CAM)."""
    status = np.asarray(state.status)
    c = counted(state, mask)
    total = int(c.sum())
    stats = state.stats

    def rate(hit: np.ndarray) -> float:
        return float((hit & c).sum() / total) if total else float("nan")

    travel = np.asarray(stats.travel_steps)[c].sum()
    override = np.asarray(stats.override_steps)[c].sum()
    ok = (status == REACHED) & c
    extra = np.asarray(stats.finish_time) - np.asarray(spec.nominal_time)
    return Summary(
        episodes=int(status.shape[0]),
        robots=total,
        success_rate=rate(succeeded(status)),
        collision_rate=rate(status == COLLIDED),
        timeout_rate=rate(status == TIMEOUT),
        restrictiveness=float(override / travel) if travel else 0.0,
        extra_time_to_goal_s=float(extra[ok].mean()) if ok.any() else float("nan"),
        min_separation_m=float(np.min(np.asarray(stats.min_separation))),
    )
