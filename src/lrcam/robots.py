"""Each robot's model and limits, as the simulator applies them: per-robot arrays for a team of
mixed models (:attr:`lrcam.config.SimConfig.team`), Python floats for a team of one.

Robot i of N is ``sim.robot(i)`` (``team[i % len(team)]``). :func:`limits` gives, for N robot
slots, every limit the physics needs: (v_max, w_max, accel_max, alpha_max, obstacle radius) as
float32 arrays [N], which broadcast against [B, N] (and, with a trailing axis, [B, N, 2]). For
one model the same fields are the profile's Python floats, so every expression that uses them
is the one it always was, bit for bit (a weakly typed constant, not an array).

A pair collides at d_ij = r_i + r_j + DANGER_MARGIN_M (:func:`lrcam.config.pair_danger_radius`),
which is o_i + o_j for each robot's obstacle radius o_i = r_i + DANGER_MARGIN_M / 2 (the share
of d_ij that is robot i's, as d/2 is for one model): :func:`danger_matrix` for every pair,
:func:`obstacle_radii` to gather per neighbour slot. Nothing here is traced: the arrays are
numpy constants of the static ``sim``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from lrcam.config import DANGER_MARGIN_M, RobotProfile, SimConfig


class Limits(NamedTuple):
    """The robots' limits (module docstring): float32 [N] for a team of mixed models, the
    profile's floats for one model."""

    v_max: Any  # forward speed of a moving robot [m/s]
    w_max: Any  # largest turn rate [rad/s]
    accel_max: Any  # largest change of speed [m/s^2] (+inf: none)
    alpha_max: Any  # largest change of turn rate [rad/s^2] (+inf: none)
    obstacle_radius: Any  # a static obstacle closer than this to its centre is hit [m]

    @property
    def rate_limited(self) -> bool:
        """Whether any robot's speed or turn rate changes at a bounded rate."""
        return bool(np.any(np.isfinite(self.accel_max)) or np.any(np.isfinite(self.alpha_max)))


def robots(sim: SimConfig, n: int) -> tuple[RobotProfile, ...]:
    """The models of robot slots 0 .. n-1 (robot i: ``sim.robot(i)``)."""
    return tuple(sim.robot(i) for i in range(n))


def limits(sim: SimConfig, n: int) -> Limits:
    """The limits of ``n`` robot slots (module docstring). One model: its floats, the obstacle
    radius ``sim.obstacle_radius`` (d/2, whatever d was given)."""
    if not sim.mixed_models:
        p = sim.profile
        return Limits(p.v_max, p.w_max, p.accel_max, p.alpha_max, sim.obstacle_radius)
    team = robots(sim, n)

    def column(values: list[float]) -> np.ndarray:
        return np.asarray(values, np.float32)

    return Limits(column([p.v_max for p in team]), column([p.w_max for p in team]),
                  column([p.accel_max for p in team]), column([p.alpha_max for p in team]),
                  column([own_obstacle_radius(p) for p in team]))


def own_obstacle_radius(profile: RobotProfile) -> float:
    """A robot's obstacle radius in a team of mixed models: half its own pair's d, r + margin/2
    (0.15 m for burger, 0.265 m for waffle_pi)."""
    return round(profile.radius_m + DANGER_MARGIN_M / 2, 9)


def obstacle_radii(sim: SimConfig, n: int) -> Any:
    """o_i [N] float32 (one model: the float d/2), so that d_ij = o_i + o_j."""
    return limits(sim, n).obstacle_radius


def danger_matrix(sim: SimConfig, n: int) -> Any:
    """d_ij [N, N] float32 (:func:`lrcam.config.pair_danger_radius` of each pair's models);
    one model: the float ``sim.danger_radius``."""
    if not sim.mixed_models:
        return sim.danger_radius
    o = np.asarray([own_obstacle_radius(p) for p in robots(sim, n)], np.float64)
    return np.round(o[:, None] + o[None, :], 9).astype(np.float32)


def largest(sim: SimConfig) -> tuple[float, float, float]:
    """(the largest v_max, the largest turning radius v_max / w_max [m], the smallest obstacle
    radius [m]) of the team's models: the bounds that code reading one number keeps (the
    neighbours' reach, the step against the obstacles)."""
    if not sim.mixed_models:
        p = sim.profile
        return p.v_max, p.turning_radius_m, sim.obstacle_radius
    team = sim.team
    return (max(p.v_max for p in team), max(p.turning_radius_m for p in team),
            min(own_obstacle_radius(p) for p in team))


def one_model(sim: SimConfig, what: str,
              runs: str = "none, hj-pairwise, orca or orca-full-speed") -> None:
    """Refuse a team of mixed models for ``what`` (a policy, a table) that assumes one model:
    one line naming the team and the policies that do run on it (``runs``)."""
    if sim.mixed_models:
        raise ValueError(f"{what} runs one robot model, not the team {sim.team_names()}: "
                         "per-pair HJ tables for mixed teams are not wired into it yet (a team "
                         f"of mixed models runs {runs})")
