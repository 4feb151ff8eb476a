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
- obstacle collision rate: the share of counted robots whose collision was with a static
  obstacle of the scene (they are in the collision rate too).
- minimum separation: closest centre distance of any two robots in the arena [m]; minimum
  clearance: closest approach of a travelling robot's centre to an obstacle [m].
- team success rate: share of the episodes in which every counted robot succeeded (what a
  multi-robot user watches: one collision spoils the whole episode).

Pooled figures sum counts over all episodes of a batch (so an episode with more robots weighs
more), as the paper's rates over 100 trials do; :class:`Tally` holds those counts, so batches of
different team sizes pool the same way (fixed test suites).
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
    # Share of the episodes (with a counted robot) in which every counted robot succeeded.
    team_success_rate: float = float("nan")
    obstacle_collision_rate: float = 0.0
    min_clearance_m: float = float("inf")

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


@dataclass(frozen=True)
class Tally:
    """The counts behind a Summary; tallies of disjoint sets of robots add up (``+``), so batches
    of different shapes pool into one Summary (robot-weighted rates, step-weighted
    restrictiveness, the extra time averaged over every robot that succeeded)."""

    episodes: int
    robots: int
    succeeded: int  # reached their goal, or (wanderers) survived
    reached: int  # reached their goal (the robots the extra time is over)
    collided: int
    timed_out: int
    travel_steps: int
    override_steps: int
    extra_time_sum_s: float  # over the robots that reached their goal
    min_separation_m: float
    teams: int = 0  # episodes with at least one counted robot
    teams_succeeded: int = 0  # of those, the episodes in which every counted robot succeeded
    obstacle_collided: int = 0  # of the collided, those that hit a static obstacle
    min_clearance_m: float = float("inf")

    def __add__(self, other: Tally) -> Tally:
        return Tally(
            episodes=self.episodes + other.episodes,
            robots=self.robots + other.robots,
            succeeded=self.succeeded + other.succeeded,
            reached=self.reached + other.reached,
            collided=self.collided + other.collided,
            timed_out=self.timed_out + other.timed_out,
            travel_steps=self.travel_steps + other.travel_steps,
            override_steps=self.override_steps + other.override_steps,
            extra_time_sum_s=self.extra_time_sum_s + other.extra_time_sum_s,
            min_separation_m=min(self.min_separation_m, other.min_separation_m),
            teams=self.teams + other.teams,
            teams_succeeded=self.teams_succeeded + other.teams_succeeded,
            obstacle_collided=self.obstacle_collided + other.obstacle_collided,
            min_clearance_m=min(self.min_clearance_m, other.min_clearance_m),
        )

    def summary(self) -> Summary:
        def rate(count: int) -> float:
            return count / self.robots if self.robots else float("nan")

        return Summary(
            episodes=self.episodes,
            robots=self.robots,
            success_rate=rate(self.succeeded),
            collision_rate=rate(self.collided),
            timeout_rate=rate(self.timed_out),
            restrictiveness=(
                self.override_steps / self.travel_steps if self.travel_steps else 0.0
            ),
            extra_time_to_goal_s=(
                self.extra_time_sum_s / self.reached if self.reached else float("nan")
            ),
            min_separation_m=self.min_separation_m,
            team_success_rate=(
                self.teams_succeeded / self.teams if self.teams else float("nan")
            ),
            obstacle_collision_rate=rate(self.obstacle_collided),
            min_clearance_m=self.min_clearance_m,
        )


def tally(spec: EpisodeSpec, state: EnvState, mask: np.ndarray | None = None,
          episodes: np.ndarray | None = None) -> Tally:
    """The counts of a finished batch. ``mask`` [B, N] restricts them to some robots (e.g. only
    those that use LR-CAM); ``episodes`` [B] bool to some episodes (the minimum separation is
    then over those episodes only)."""
    status = np.asarray(state.status)
    b = status.shape[0]
    rows = np.ones(b, bool) if episodes is None else np.asarray(episodes, bool)
    c = counted(state, mask) & rows[:, None]
    stats = state.stats
    ok = (status == REACHED) & c
    extra = np.asarray(stats.finish_time, np.float64) - np.asarray(spec.nominal_time, np.float64)
    sep = np.asarray(stats.min_separation)[rows]
    gap = np.asarray(stats.min_clearance)[rows]
    hit = (status == COLLIDED) & c & np.asarray(stats.hit_obstacle)
    return Tally(
        episodes=int(rows.sum()),
        robots=int(c.sum()),
        succeeded=int((succeeded(status) & c).sum()),
        reached=int(ok.sum()),
        collided=int(((status == COLLIDED) & c).sum()),
        timed_out=int(((status == TIMEOUT) & c).sum()),
        travel_steps=int(np.asarray(stats.travel_steps)[c].sum()),
        override_steps=int(np.asarray(stats.override_steps)[c].sum()),
        extra_time_sum_s=float(extra[ok].sum()),
        min_separation_m=float(np.min(sep)) if sep.size else float("inf"),
        teams=int(c.any(axis=1).sum()),
        teams_succeeded=int((c.any(axis=1) & ~(c & ~succeeded(status)).any(axis=1)).sum()),
        obstacle_collided=int(hit.sum()),
        min_clearance_m=float(np.min(gap)) if gap.size else float("inf"),
    )


def summarise(spec: EpisodeSpec, state: EnvState, mask: np.ndarray | None = None) -> Summary:
    """Pool the metrics of a finished batch. ``mask`` [B, N] restricts them to some robots (e.g.
    only those that use LR-CAM)."""
    return tally(spec, state, mask).summary()
