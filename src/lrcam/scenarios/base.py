"""What a scenario hands the simulator: a batch of episode specifications.

A scenario is one module with a fixed set of hooks (after VMAS): a config dataclass, ``validate``
(raise ValueError naming the bad value) and ``sample(key, cfg, sim, num_envs) -> EpisodeSpec``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import rng, robots
from lrcam.checks import boolean
from lrcam.config import SimConfig
from lrcam.controllers import WANDERER, controller_id
from lrcam.limits import check_agents, check_coordinates, check_episode_steps
from lrcam.obstacles import Obstacles, check_step, empty
from lrcam.planner import plan_paths

# Where absent (padding) robots are parked: far from everything and from each other.
ABSENT_PARK_M = 1.0e4
# Largest share of a scene's area that N exclusion discs of radius d may cover. Random sequential
# placement jams near 0.55; staying well below keeps rejection sampling quick and certain.
MAX_COVER = 0.35
# Episodes redrawn (a fresh key each time) where some robot found no place, before giving up.
REDRAW_ATTEMPTS = 50


class EpisodeSpec(NamedTuple):
    """Batched episode definition, shapes ``[B, N, ...]`` (B episodes, N robot slots).

    Attributes:
        start: initial poses (x, y, theta) [B, N, 3].
        goal: goal positions [B, N, 2]; for path following, the last waypoint; for a wanderer,
            the first point of its ring.
        controller: default controller id per robot [B, N] (see lrcam.controllers).
        waypoints: path-following waypoints [B, N, W, 2], padded by repeating the last one; a
            wanderer's ring (it cycles through all W).
        frozen: robots that never move (static obstacles, not counted in rates) [B, N].
        present: slot holds a robot (False = padding, so one batch can mix team sizes) [B, N].
        stop_and_stay: a robot that reached its goal stays there as an obstacle; if False it
            leaves the arena (is no longer an obstacle) [B].
        time_limit: episode time limit [s] [B].
        nominal_time: time to travel each robot's path at v_max until within the goal
            tolerance of its end [s] [B, N] (a wanderer: its first leg).
        filtered: robots that run the safety layer [B, N] (mixed teams, ``--filtered K``); the
            others get their default command whatever the policy says
            (:func:`lrcam.protocol.team_commands`) and are still seen by everyone. All present
            robots by default; padding is False.
        obstacles: the scene's walls, polygon edges and pillars (:mod:`lrcam.obstacles`);
            none (S = C = 0) on open floor.
    """

    start: Array
    goal: Array
    controller: Array
    waypoints: Array
    frozen: Array
    present: Array
    stop_and_stay: Array
    time_limit: Array
    nominal_time: Array
    filtered: Array
    obstacles: Obstacles

    @property
    def num_envs(self) -> int:
        return int(self.start.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.start.shape[1])


@dataclass(frozen=True)
class ScenarioConfig:
    """Options every scenario shares.

    Attributes:
        num_agents: robots per episode (frozen ones included).
        num_frozen: how many of them, chosen at random per episode, never move.
        stop_and_stay: a robot that reached its goal stays as an obstacle (the paper's case).
        num_filtered: mixed teams: only this many of the moving (not frozen) robots run the
            safety layer, the others follow their default controller and do not cooperate
            (None: every robot). Which ones: see :func:`choose_filtered`.
        filtered_random: draw the filtered robots at random per episode instead of taking the
            first ``num_filtered`` moving robots by index (so that results do not depend on
            robot indices).
    """

    num_agents: int = 6
    num_frozen: int = 0
    stop_and_stay: bool = True
    num_filtered: int | None = None
    filtered_random: bool = False

    def validate_common(self) -> None:
        check_agents(self.num_agents)
        if not isinstance(self.num_frozen, int) or not 0 <= self.num_frozen <= self.num_agents:
            raise ValueError(
                f"number of frozen robots must be in [0, {self.num_agents}], "
                f"got {self.num_frozen!r}"
            )

    def validate_team(self) -> None:
        """The mixed-team options (every scenario; the custom one, whose frozen robots are in
        its file, is checked against them in :func:`choose_filtered`)."""
        boolean(self.filtered_random, "filtered_random")
        k = self.num_filtered
        if k is None:
            if self.filtered_random:
                raise ValueError("filtered_random needs num_filtered (--filtered-random needs "
                                 "--filtered K)")
            return
        moving = self.num_agents - self.num_frozen if self.num_agents else None
        if isinstance(k, bool) or not isinstance(k, int) or k < 0 or (
                moving is not None and k > moving):
            top = "N" if moving is None else str(moving)
            raise ValueError(f"number of filtered robots must be in [0, {top}] (the moving "
                             f"robots), got {k!r}")


def place_apart(cand: Array, min_sep: float, avoid: Array | None = None,
                min_avoid: float | Array = 0.0, blocked: Array | None = None,
                allowed: Array | None = None) -> tuple[Array, Array]:
    """Per robot slot k in turn, the first of its M candidates ``cand[:, k]`` that is >= min_sep
    from the points picked for the slots before it, >= min_avoid from ``avoid[b, k]`` (e.g. its
    own start) and >= min_sep from every point ``j`` with ``blocked[b, j]`` set (then ``avoid``
    holds those points too: e.g. the starts of frozen robots, which a goal must not sit on).
    ``allowed`` [B, N, M]: which candidates may be taken at all (e.g. clear of the obstacles).
    One ``lax.scan`` over slots, every episode and candidate at once.
    cand [B, N, M, 2] -> (points [B, N, 2], ok [B]: every slot found a candidate)."""
    b, n, m, _ = cand.shape

    def body(carry: tuple[Array, Array], k: Array) -> tuple[tuple[Array, Array], None]:
        placed, ok = carry
        c = cand[:, k]  # [B, M, 2]
        gap = jnp.linalg.norm(c[:, :, None, :] - placed[:, None, :, :], axis=-1)  # [B, M, N]
        earlier = jnp.arange(n) < k
        good = jnp.all((gap >= min_sep) | ~earlier, axis=-1)
        if allowed is not None:
            good &= allowed[:, k]
        if avoid is not None:
            good &= jnp.linalg.norm(c - avoid[:, k][:, None, :], axis=-1) >= min_avoid
            if blocked is not None:
                clear = jnp.linalg.norm(c[:, :, None, :] - avoid[:, None, :, :], axis=-1)
                good &= jnp.all((clear >= min_sep) | ~blocked[:, None, :], axis=-1)
        first = jnp.argmax(good, axis=1)
        pick = jnp.take_along_axis(c, first[:, None, None], axis=1)[:, 0]
        placed = placed.at[:, k].set(pick)
        return (placed, ok & jnp.any(good, axis=1)), None

    init = (jnp.zeros((b, n, 2)), jnp.ones((b,), bool))
    (placed, ok), _ = jax.lax.scan(body, init, jnp.arange(n))
    return placed, ok


def redraw_failures(draw: Callable[[Array], tuple[Array, ...]], key: Array, what: str,
                    hint: str) -> tuple[Array, ...]:
    """``draw(key) -> (*arrays [B, ...], ok [B])``, with the episodes that are not ok drawn
    again under ``fold_in(key, attempt)`` (at most :data:`REDRAW_ATTEMPTS` draws in all); a
    one-line ValueError "could not place WHAT ...; HINT" if some are still not ok."""
    *out, ok = draw(key)
    for attempt in range(1, REDRAW_ATTEMPTS):
        bad = np.flatnonzero(~np.asarray(ok))
        if bad.size == 0:
            return tuple(out)
        *again, ok2 = draw(jax.random.fold_in(key, attempt))
        out = [a.at[bad].set(a2[bad]) for a, a2 in zip(out, again, strict=True)]
        ok = ok.at[bad].set(ok2[bad])
    if not bool(np.all(np.asarray(ok))):
        raise ValueError(f"could not place {what} in {REDRAW_ATTEMPTS} draws; {hint}")
    return tuple(out)


def path_length(waypoints: Array, start_xy: Array) -> Array:
    """Length of start -> waypoint 0 -> ... -> last waypoint, [B, N]. The segments are added in
    order, so the zero-length segments of a padded path leave the sum exactly as it was."""
    pts = jnp.concatenate([start_xy[..., None, :], waypoints], axis=-2)
    seg = jnp.linalg.norm(jnp.diff(pts, axis=-2), axis=-1)
    total = seg[..., 0]
    for k in range(1, seg.shape[-1]):
        total = total + seg[..., k]
    return total


@partial(jax.jit, static_argnums=0)
def _timing(sim: SimConfig, start: Array, waypoints: Array, controller: Array, present: Array,
            frozen: Array) -> tuple[Array, Array]:
    """(nominal times [B, N], the time limit of the rule [B]): one compiled program per batch
    shape, not one per array operation. A multi-waypoint path's length may differ from the
    op-by-op sum in its last float32 bit (docs/performance.md, "Random draws")."""
    length = path_length(waypoints, start[..., :2])
    # A wanderer's ring has no end: its first leg stands for its path in the time limit.
    first_leg = jnp.linalg.norm(waypoints[:, :, 0, :] - start[..., :2], axis=-1)
    length = jnp.where(controller == WANDERER, first_leg, length)
    # Straight-line time to get within the goal tolerance (the moment a robot counts as there).
    # Each robot at its own v_max (a team of mixed models: lrcam.robots).
    nominal = jnp.maximum(length - sim.goal_tolerance, 0.0) / robots.limits(
        sim, start.shape[1]).v_max
    longest = jnp.max(jnp.where(present & ~frozen, nominal, 0.0), axis=1)
    return nominal, jnp.maximum(sim.time_limit_factor * longest, sim.min_time_limit)


def finish_spec(
    sim: SimConfig,
    start: Array,
    goal: Array,
    controller: Array,
    frozen: Array,
    stop_and_stay: bool | Array,
    waypoints: Array | None = None,
    present: Array | None = None,
    time_limit: float | np.ndarray | None = None,
    filtered: Array | None = None,
    obstacles: Obstacles | None = None,
) -> EpisodeSpec:
    """Fill in the derived fields (waypoints, nominal times, the time limit) of a spec;
    ``filtered`` defaults to every present robot, ``obstacles`` to none.

    ``time_limit``: None (the rule: ``time_limit_factor`` x the longest nominal time of a moving
    robot, at least ``min_time_limit``), one limit for every episode [s], or one per episode
    [B] (NaN: that episode follows the rule)."""
    b, n = start.shape[:2]
    if waypoints is None:
        waypoints = goal[:, :, None, :]
    if obstacles is not None and obstacles.num_features:
        fastest, _, tightest = robots.largest(sim)
        check_step(fastest * sim.dt, tightest)
        moving = (jnp.ones((b, n), bool) if present is None else jnp.asarray(present)) & ~(
            jnp.asarray(frozen))
        controller, waypoints = plan_goals(sim, obstacles, jnp.asarray(start), jnp.asarray(goal),
                                           jnp.asarray(controller), jnp.asarray(waypoints),
                                           moving)
    if present is None:
        present = jnp.ones((b, n), bool)
    nominal, rule = _timing(sim, jnp.asarray(start), jnp.asarray(waypoints),
                            jnp.asarray(controller), jnp.asarray(present), jnp.asarray(frozen))
    if time_limit is None or np.ndim(time_limit) == 1:
        limit = rule
        if time_limit is not None:
            given = np.asarray(time_limit, np.float64)
            bad = ~np.isnan(given) & ~(np.isfinite(given) & (given > 0))
            if given.shape != (b,) or bad.any():
                what = given[bad][0] if bad.any() else f"shape {given.shape}"
                raise ValueError(f"time limits must be positive numbers of seconds (NaN: the "
                                 f"rule), one per episode, got {what!r}")
            limit = jnp.where(jnp.isnan(given), limit, jnp.asarray(given, jnp.float32))
    else:
        if not (math.isfinite(time_limit) and time_limit > 0):
            raise ValueError(f"time limit must be a positive number of seconds, got {time_limit!r}")
        limit = jnp.full((b,), float(time_limit))
    return EpisodeSpec(
        start=jnp.asarray(start, jnp.float32),
        goal=jnp.asarray(goal, jnp.float32),
        controller=jnp.asarray(controller, jnp.int32),
        waypoints=jnp.asarray(waypoints, jnp.float32),
        frozen=jnp.asarray(frozen, bool),
        present=jnp.asarray(present, bool),
        stop_and_stay=jnp.broadcast_to(jnp.asarray(stop_and_stay, bool), (b,)),
        time_limit=jnp.asarray(limit, jnp.float32),
        nominal_time=jnp.asarray(nominal, jnp.float32),
        filtered=jnp.asarray(present if filtered is None else filtered & present, bool),
        obstacles=empty(b) if obstacles is None else obstacles,
    )


def plan_goals(sim: SimConfig, obs: Obstacles, start: Array, goal: Array, controller: Array,
               waypoints: Array, moving: Array) -> tuple[Array, Array]:
    """(controller, waypoints) with every moving ``goal`` robot given the shortest path to its
    goal that keeps d from the obstacles (:func:`lrcam.planner.plan_paths`, once per episode,
    as Nav2's global planner would), which it then follows by line of sight (controller
    ``planned``, :func:`lrcam.controllers.planned`); a robot whose
    shortest path is the straight line, or that has no such path, keeps heading straight for
    its goal. Paths are padded to one length."""
    goal_id, path_id = controller_id("goal"), controller_id("planned")
    wants = np.asarray(moving & (controller == goal_id))
    if not wants.any():
        return controller, waypoints
    plan = plan_paths(obs, start[..., :2], goal, sim.danger_radius)
    # A straight plan stays with the goal controller, which turns to face the goal and drives
    # the straight line (pure pursuit of a lone far waypoint swings out on an arc).
    straight = jnp.all(plan.waypoints == goal[:, :, None, :], axis=(-2, -1))
    use = jnp.asarray(wants) & plan.found & ~straight
    w = max(waypoints.shape[2], plan.waypoints.shape[2])

    def padded(a: Array) -> Array:
        return jnp.concatenate([a, jnp.repeat(a[:, :, -1:], w - a.shape[2], axis=2)], axis=2)

    waypoints = jnp.where(use[..., None, None], padded(plan.waypoints), padded(waypoints))
    return jnp.where(use, path_id, controller), waypoints


def check_spec(sim: SimConfig, spec: EpisodeSpec) -> None:
    """The bounds of :mod:`lrcam.limits` on a batch: at most MAX_AGENTS robot slots, no time
    limit shorter than one control period or needing more than MAX_EPISODE_STEPS steps, and
    every present robot's start, heading, goal and waypoints finite and within
    MAX_COORDINATE_M (one-line ValueErrors). Every
    scenario's episodes pass here (:func:`lrcam.scenarios.sample`), and so does every batch that
    is run (:func:`lrcam.env.max_steps`)."""
    check_agents(spec.num_agents, "robots per episode")
    limits = np.asarray(spec.time_limit, np.float64)
    check_episode_steps(float(np.max(limits)), sim.dt)
    if not np.min(limits) >= sim.dt:  # NaN too
        raise ValueError(f"a time limit must be at least one control period ({sim.dt:g} s), "
                         f"got {float(np.min(limits)):.4g} s")
    present = np.asarray(spec.present)
    check_coordinates(np.asarray(spec.start)[present][:, :2], "start positions [m]")
    check_coordinates(np.asarray(spec.start)[present][:, 2], "start headings [rad]")
    check_coordinates(np.asarray(spec.goal)[present], "goals [m]")
    check_coordinates(np.asarray(spec.waypoints)[present], "waypoints [m]")


def choose_filtered(key: Array, cfg: ScenarioConfig, spec: EpisodeSpec) -> EpisodeSpec:
    """Set ``spec.filtered`` from the config: every robot when ``num_filtered`` is None,
    otherwise K of each episode's moving robots (present, not frozen): the first K by index, or
    with ``filtered_random`` K drawn uniformly per episode, from ``key`` or from one key per
    episode (``key`` [B]: an episode's draw then depends on its own key alone). One batched
    argsort, no loop."""
    cfg.validate_team()
    k = cfg.num_filtered
    if k is None:
        return spec
    moving = spec.present & ~spec.frozen
    fewest = int(jnp.min(jnp.sum(moving, axis=1)))
    if k > fewest:
        raise ValueError(f"number of filtered robots must be in [0, {fewest}] (the moving "
                         f"robots), got {k}")
    b, n = moving.shape
    if cfg.filtered_random:
        score = rng.uniform(key, (b, n))
    else:
        score = jnp.broadcast_to(jnp.arange(n, dtype=jnp.float32) / n, (b, n))
    score = jnp.where(moving, score, 2.0 + score)  # robots that do not move rank last
    rank = jnp.argsort(jnp.argsort(score, axis=1), axis=1)
    return spec._replace(filtered=rank < k)


def random_frozen(rng: np.random.Generator, num_envs: int, n: int, k: int) -> np.ndarray:
    """A random subset of k robots per episode, [B, N] bool."""
    order = np.argsort(rng.random((num_envs, n)), axis=1)
    return order < k


def pad_spec(spec: EpisodeSpec, num_slots: int) -> EpisodeSpec:
    """Pad a spec to ``num_slots`` robots with absent robots parked far away and apart."""
    b, n = spec.num_envs, spec.num_agents
    if num_slots < n:
        raise ValueError(f"cannot pad {n} robots into {num_slots} slots")
    extra = num_slots - n
    if extra == 0:
        return spec
    park_x = ABSENT_PARK_M * (1.0 + jnp.arange(extra, dtype=jnp.float32))
    park = jnp.stack([park_x, jnp.zeros(extra), jnp.zeros(extra)], axis=-1)
    park = jnp.broadcast_to(park, (b, extra, 3))

    def cat(a: Array, fill: Array) -> Array:
        return jnp.concatenate([a, fill.astype(a.dtype)], axis=1)

    w = spec.waypoints.shape[2]
    return spec._replace(
        start=cat(spec.start, park),
        goal=cat(spec.goal, park[..., :2]),
        controller=cat(spec.controller, jnp.zeros((b, extra), jnp.int32)),
        waypoints=cat(spec.waypoints, jnp.broadcast_to(park[:, :, None, :2], (b, extra, w, 2))),
        frozen=cat(spec.frozen, jnp.zeros((b, extra), bool)),
        present=cat(spec.present, jnp.zeros((b, extra), bool)),
        nominal_time=cat(spec.nominal_time, jnp.zeros((b, extra))),
        filtered=cat(spec.filtered, jnp.zeros((b, extra), bool)),
    )


def pad_waypoints(spec: EpisodeSpec, num_waypoints: int) -> EpisodeSpec:
    """Pad every path to ``num_waypoints`` by repeating its last waypoint (which changes nothing
    a robot does: see :func:`lrcam.controllers.last_waypoint`); the nominal times stay those of
    the unpadded paths."""
    w = spec.waypoints.shape[2]
    if num_waypoints < w:
        raise ValueError(f"cannot pad {w} waypoints into {num_waypoints}")
    if num_waypoints == w:
        return spec
    tail = jnp.repeat(spec.waypoints[:, :, -1:], num_waypoints - w, axis=2)
    return spec._replace(waypoints=jnp.concatenate([spec.waypoints, tail], axis=2))

