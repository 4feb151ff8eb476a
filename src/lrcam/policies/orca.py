"""The ``orca`` baseline: Optimal Reciprocal Collision Avoidance (van den Berg et al. 2011) through
pyrvo (RVO2), with its holonomic velocity turned into a unicycle command.

Contract: a host policy (``jittable=False``) with the one policy call. Each step ORCA sees every
robot in the arena at its observed position (:func:`lrcam.env.observe`); travelling robots are
agents whose preferred velocity is what their default command implies, the others stand still
(zero-velocity agents, or polygons with ``static_as="obstacle"``). The scene's static obstacles
(:mod:`lrcam.obstacles`) are RVO2 obstacles of every episode's simulator: each wall piece and
polygon edge a line segment (a 2-vertex obstacle), each pillar the regular polygon
circumscribing it. ORCA's velocity becomes ``(v, w)`` within the profile's limits; a robot
overrides only when that differs from its default by more than ``tol_v`` / ``tol_w``, and a
robot with nobody and no obstacle within ORCA's reach gets its default without a call into
ORCA; an open-floor batch never enters the obstacle code. Its options and their defaults:
:class:`lrcam.policy_options.OrcaConfig`.

The unicycle conversion, the reasons for each default (sweeps on seeds 777/778), the speed-up of
keeping one ``RVOSimulator`` per episode and the caveats of a holonomic method on Dubins cars are
in docs/baselines.md ("`orca`: how it is built and why").

A team of mixed models (``SimConfig.team``): each agent has its own radius (its obstacle radius
plus the margin, so a pair's discs sum to d_ij plus twice the margin) and maximum speed, and
each robot's command is within its own limits (:func:`lrcam.robots.limits`).

Obstacles and radii: RVO2 keeps an agent's disc, of ORCA's radius d/2 + ``radius_margin``, off an
obstacle, so it keeps the centre that far from the obstacle's surface: the obstacle radius d/2
(``SimConfig.obstacle_radius``, where the simulator counts a hit) plus the margin robots keep
from each other. Walls are therefore given as they are (zero thickness), and a pillar of radius
r as a polygon whose inscribed circle is r (its corners stand out at most
:data:`_PILLAR_OVERHANG_M`). Were the obstacle radius ever larger than d/2, every feature would
be inflated by the difference (pillars grow, segments become rectangles around them).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pyrvo

from lrcam import env, obstacles, robots
from lrcam.angles import wrap_angle
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING
from lrcam.neighbourhood import every_pair, slots
from lrcam.policies import Policy
from lrcam.policy_options import OrcaConfig, OrcaFullSpeedConfig
from lrcam.protocol import PolicyInput
from lrcam.scenarios.base import EpisodeSpec

# ORCA velocities shorter than this count as "stop" (no direction to turn to) [m/s].
_MIN_SPEED = 1e-6
# A pillar's polygon has enough sides (at least ``obstacle_sides``) for its corners to stand out
# at most this far beyond the pillar [m].
_PILLAR_OVERHANG_M = 0.01
# Features smaller than this (a zero-length wall piece) become a pillar of this radius [m].
_MIN_FEATURE_M = 1e-3


@partial(jax.jit, static_argnums=0)
def _view(sim: SimConfig, spec: EpisodeSpec, state: env.EnvState) -> tuple[jax.Array, jax.Array]:
    """What ORCA reads from the device, in one call: the observed poses [B, N, 3] and the robots
    in the arena [B, N]. Whom a robot counts as a neighbour then follows env.neighbour_mask on
    the host, where the distances stay in float64 beside ORCA's own geometry."""
    return env.observe(sim, state), env.in_arena(state.status, spec)


def _near_any(sim: SimConfig, xy: np.ndarray, arena: np.ndarray, reach: float) -> np.ndarray:
    """Which robots [B, N] have another robot of the arena closer than ``reach``: from every
    pair's float64 distance within the neighbour capacity, else from the grid of
    :mod:`lrcam.neighbourhood` (O(N K); its slots count distances up to ``reach`` inclusive,
    so the strict test is taken on the slots it returns)."""
    b, n = arena.shape
    if every_pair(n, sim.neighbour_capacity):
        diff = xy[:, :, None, :] - xy[:, None, :, :]
        dist2 = np.einsum("bijk,bijk->bij", diff, diff)
        return ((dist2 < reach**2) & env.neighbour_mask(arena)).any(axis=-1)
    return np.asarray(_grid_near(jnp.asarray(xy, jnp.float32), jnp.asarray(arena), reach,
                                 sim.neighbour_capacity))


@partial(jax.jit, static_argnums=(2, 3))
def _grid_near(xy: jax.Array, arena: jax.Array, reach: float, capacity: int) -> jax.Array:
    sl = slots(xy, xy, arena, reach, capacity, env.CELL_CAPACITY)
    diff = sl.gather(xy) - xy[:, :, None, :]
    return jnp.any(sl.valid & (jnp.sum(diff * diff, axis=-1) < reach**2), axis=-1)


def _clearance(xy: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Distance [B, N] of points ``xy`` [B, N, 2] to the nearest feature surface, from the
    padded features (segments [B, S, 4], circles [B, C, 3]; float64, on the host)."""
    p = xy[:, :, None, :]
    gap = np.full(xy.shape[:-1], np.inf)
    if segments.shape[1]:
        a = segments[:, None, :, :2]
        ab = segments[:, None, :, 2:] - a
        t = np.clip(np.sum((p - a) * ab, axis=-1)
                    / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0.0, 1.0)
        gap = np.minimum(gap, np.min(np.linalg.norm(p - a - t[..., None] * ab, axis=-1), -1))
    if circles.shape[1]:
        to_c = np.linalg.norm(p - circles[:, None, :, :2], axis=-1) - circles[:, None, :, 2]
        gap = np.minimum(gap, np.min(to_c, axis=-1))
    return gap


def _pillar_polygon(x: float, y: float, r: float, min_sides: int) -> list[list[float]]:
    """The regular polygon (counter-clockwise, RVO2's order) whose inscribed circle is the pillar
    (x, y, r): at least ``min_sides`` sides, enough for its corners to stand out at most
    :data:`_PILLAR_OVERHANG_M`."""
    r = max(r, _MIN_FEATURE_M)
    sides = max(min_sides, math.ceil(math.pi / math.acos(r / (r + _PILLAR_OVERHANG_M))))
    circum = r / math.cos(math.pi / sides)
    angles = 2 * math.pi * np.arange(sides) / sides
    return np.stack([x + circum * np.cos(angles), y + circum * np.sin(angles)], -1).tolist()


def _segment_obstacle(seg: np.ndarray, inflate: float, min_sides: int) -> list[list[float]]:
    """RVO2's obstacle for one wall piece or polygon edge (x0, y0, x1, y1): the segment itself
    (a 2-vertex obstacle, avoided from both sides), or with ``inflate`` > 0 the rectangle
    (counter-clockwise) around every point within ``inflate`` of it."""
    a, b = seg[:2].astype(np.float64), seg[2:].astype(np.float64)
    length = float(np.hypot(*(b - a)))
    if length < _MIN_FEATURE_M:
        mid = 0.5 * (a + b)
        return _pillar_polygon(float(mid[0]), float(mid[1]), 0.5 * length + inflate, min_sides)
    if inflate <= 0:
        return [a.tolist(), b.tolist()]
    u = (b - a) / length * inflate
    n = np.array([-u[1], u[0]])
    return [(a - u - n).tolist(), (b + u - n).tolist(), (b + u + n).tolist(),
            (a - u + n).tolist()]


class _Episode:
    """One episode's RVOSimulator and which robot slot each of its agents is."""

    __slots__ = ("rvo", "signature", "agents")

    def __init__(self, rvo: Any, signature: bytes, agents: list[int]) -> None:
        self.rvo = rvo
        self.signature = signature
        self.agents = agents


class OrcaPolicy:
    """The host-side state of the ``orca`` policy: one RVOSimulator per episode of the batch."""

    def __init__(self, sim: SimConfig, cfg: OrcaConfig) -> None:
        self.cfg = cfg
        self._setup(sim)
        self._spec: EpisodeSpec | None = None
        self._episodes: dict[int, _Episode] = {}
        self._speed: np.ndarray | None = None  # last applied speed [B, N]
        # The scene's padded features on the host (segments, circles; float64), None for open
        # floor, and each episode's RVO2 obstacles once built (episode -> vertex lists).
        self._features: tuple[np.ndarray, np.ndarray] | None = None
        self._scene: dict[int, list[list[list[float]]]] = {}

    def _setup(self, sim: SimConfig) -> None:
        cfg = self.cfg
        v_max = robots.largest(sim)[0]  # a team of mixed models: its fastest, its largest disc
        self._sim = sim
        self.radius = 0.5 * sim.danger_radius + cfg.radius_margin
        sides = cfg.obstacle_sides
        circum = self.radius / math.cos(math.pi / sides)
        # Counter-clockwise vertices around the origin (RVO2's order for an obstacle).
        angles = 2 * math.pi * np.arange(sides) / sides
        self._polygon = circum * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        # Beyond this centre distance another robot cannot enter any ORCA constraint.
        reach = cfg.neighbor_dist
        if cfg.static_as == "obstacle":
            reach = max(reach, cfg.time_horizon_obst * v_max + self.radius + circum)
        self.reach = reach + 1e-3
        # The obstacle radius beyond ORCA's (0 while it is d/2): every feature grows by it.
        self.inflate = max(0.0, sim.obstacle_radius + cfg.radius_margin - self.radius)
        # Beyond this distance from every feature's surface no obstacle (whose RVO2 polygon
        # stands out up to sqrt(2) inflate + the pillar overhang) enters ORCA's constraints.
        self.reach_obst = (cfg.time_horizon_obst * v_max + self.radius
                           + math.sqrt(2) * self.inflate + _PILLAR_OVERHANG_M + 1e-3)

    # -- Policy interface ------------------------------------------------------------------

    def reset(self, sim: SimConfig, spec: EpisodeSpec) -> None:
        if sim != self._sim:
            self._setup(sim)
        self._spec = spec
        self._episodes = {}
        self._speed = None
        obs = spec.obstacles
        self._features = None if obs.num_features == 0 else (
            np.asarray(obs.segments, np.float64), np.asarray(obs.circles, np.float64))
        self._scene = {}

    def act(self, params: Any, inp: PolicyInput, memory: Any, key: jax.Array
            ) -> tuple[jax.Array, jax.Array, Any]:
        sim, spec, state, default = inp
        if spec is not self._spec or sim != self._sim:
            self.reset(sim, spec)
        status, pose = np.asarray(state.status), np.asarray(state.pose)
        observed, arena = (np.asarray(a) for a in _view(sim, spec, state))
        dflt = np.asarray(default, np.float32)
        command, overriding = self.commands(sim, status, pose, observed, arena, dflt,
                                            np.asarray(spec.filtered))
        return jnp.asarray(command), jnp.asarray(overriding), memory

    # -- the work, on numpy arrays ---------------------------------------------------------

    def commands(
        self,
        sim: SimConfig,
        status: np.ndarray,
        pose: np.ndarray,
        observed: np.ndarray,
        arena: np.ndarray,
        default: np.ndarray,
        filtered: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(command [B, N, 2], overriding [B, N]) from true poses (own heading), observed poses
        (what ORCA sees), the robots in the arena and default commands; only ``filtered``
        robots (mixed teams; default all) are given ORCA's velocity. The others still enter
        ORCA as agents, which expects them to take half of each avoidance (docs/baselines.md)."""
        dt = sim.dt
        b, n = status.shape
        p = robots.limits(sim, n)  # each robot's own (a team of mixed models)
        travelling = status == TRAVELLING
        if self._speed is None or self._speed.shape != (b, n):
            # Before the first step a robot is taken to be moving as its default says.
            self._speed = np.clip(default[..., 0], 0.0, p.v_max)
        speed = np.where(travelling, self._speed, 0.0)

        xy = observed[..., :2].astype(np.float64)
        near = _near_any(sim, xy, arena, self.reach)
        if self._features is not None:
            near |= _clearance(xy, *self._features) < self.reach_obst
        need = travelling & near
        if filtered is not None:
            need &= filtered

        command = default.copy()
        overriding = np.zeros((b, n), bool)
        busy = np.flatnonzero(need.any(axis=1))
        if busy.size:
            theta = pose[..., 2].astype(np.float64)
            v_d = default[..., 0].astype(np.float64)
            w_d = default[..., 1].astype(np.float64)
            pref_heading = theta + w_d * dt
            pref_speed = np.where(travelling, v_d, 0.0)  # static robots: zero
            pref = pref_speed[..., None] * np.stack([np.cos(pref_heading),
                                                     np.sin(pref_heading)], -1)
            vel = speed[..., None] * np.stack([np.cos(theta), np.sin(theta)], -1)
            u = np.zeros((b, n, 2))
            for e in busy.tolist():
                self._solve(e, travelling[e], arena[e], xy[e], vel[e], pref[e], need[e], u[e])
            cmd = self._unicycle(sim, u, theta, v_d, w_d)
            differs = (np.abs(cmd[..., 0] - v_d) > self.cfg.tol_v) | (
                np.abs(cmd[..., 1] - w_d) > self.cfg.tol_w
            )
            overriding = need & differs
            command = np.where(overriding[..., None], cmd.astype(np.float32), default)
        applied = np.clip(command[..., 0], 0.0, p.v_max)
        self._speed = np.where(travelling, applied, self._speed)
        return command, overriding

    def _solve(
        self,
        e: int,
        travelling: np.ndarray,
        arena: np.ndarray,
        xy: np.ndarray,
        vel: np.ndarray,
        pref: np.ndarray,
        need: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """ORCA velocities of episode ``e``'s robots that need one, written into ``out`` [N, 2]."""
        as_agent = travelling if self.cfg.static_as == "obstacle" else arena
        signature = as_agent.tobytes() + arena.tobytes()
        ep = self._episodes.get(e)
        if ep is None or ep.signature != signature:
            ep = self._build(e, signature, as_agent, arena, xy)
            self._episodes[e] = ep
        rvo = ep.rvo
        xy_l, vel_l, pref_l = xy.tolist(), vel.tolist(), pref.tolist()
        for k, i in enumerate(ep.agents):
            rvo.set_agent_position(k, xy_l[i])
            rvo.set_agent_velocity(k, vel_l[i])
            rvo.set_agent_pref_velocity(k, pref_l[i])
        rvo.do_step()
        for k, i in enumerate(ep.agents):
            if need[i]:
                out[i] = rvo.get_agent_velocity(k).to_tuple()

    def _build(
        self,
        e: int,
        signature: bytes,
        as_agent: np.ndarray,
        arena: np.ndarray,
        xy: np.ndarray,
    ) -> _Episode:
        cfg, sim = self.cfg, self._sim
        rvo = pyrvo.RVOSimulator(sim.dt, cfg.neighbor_dist, cfg.max_neighbors, cfg.time_horizon,
                                 cfg.time_horizon_obst, self.radius, sim.profile.v_max)
        agents = np.flatnonzero(as_agent).tolist()
        for i in agents:
            k = rvo.add_agent(xy[i].tolist())
            if sim.mixed_models:  # each agent's own disc and speed
                rvo.set_agent_radius(k, self._radius(i))
                rvo.set_agent_max_speed(k, sim.robot(i).v_max)
        static = np.flatnonzero(arena & ~as_agent)
        for i in static.tolist():
            rvo.add_obstacle((self._static_polygon(i) + xy[i]).tolist())
        scene = self._scene_obstacles(e)
        for vertices in scene:
            rvo.add_obstacle(vertices)
        if static.size or scene:
            rvo.process_obstacles()
        return _Episode(rvo, signature, agents)

    def _radius(self, i: int) -> float:
        """ORCA's radius of robot i: its obstacle radius (d/2 for one model, its own
        :func:`lrcam.robots.own_obstacle_radius` in a team of mixed models) + the margin."""
        if not self._sim.mixed_models:
            return self.radius
        return robots.own_obstacle_radius(self._sim.robot(i)) + self.cfg.radius_margin

    def _static_polygon(self, i: int) -> np.ndarray:
        """The polygon [sides, 2] around the origin that stands for static robot i."""
        if not self._sim.mixed_models:
            return self._polygon
        return self._polygon * (self._radius(i) / self.radius)

    def _scene_obstacles(self, e: int) -> list[list[list[float]]]:
        """Episode ``e``'s RVO2 obstacles (vertex lists), made once per episode: its segments,
        then its pillars; none on open floor."""
        if self._features is None or self._spec is None:
            return []
        if e not in self._scene:
            segments, circles = obstacles.real(self._spec.obstacles, e)
            sides = self.cfg.obstacle_sides
            self._scene[e] = (
                [_segment_obstacle(sg, self.inflate, sides) for sg in segments]
                + [_pillar_polygon(float(x), float(y), float(r) + self.inflate, sides)
                   for x, y, r in circles])
        return self._scene[e]

    def _unicycle(
        self, sim: SimConfig, u: np.ndarray, theta: np.ndarray, v_d: np.ndarray, w_d: np.ndarray
    ) -> np.ndarray:
        """ORCA velocities [B, N, 2] -> (v, w) [B, N, 2] within each robot's limits."""
        p, dt = robots.limits(sim, u.shape[-2]), sim.dt
        mag = np.hypot(u[..., 0], u[..., 1])
        moving = mag > _MIN_SPEED
        # No direction to go: stop, and turn as the default would.
        err = np.where(moving, np.arctan2(u[..., 1], u[..., 0]) - theta, w_d * dt)
        err = wrap_angle(err)
        w = np.clip(self.cfg.turn_fraction * err / dt, -p.w_max, p.w_max)
        if self.cfg.full_speed:
            return np.stack([np.full_like(w, p.v_max), w], axis=-1)
        v = np.clip(mag * np.maximum(np.cos(err - w * dt), 0.0), 0.0, p.v_max)
        return np.stack([np.where(moving, v, 0.0), w], axis=-1)


def make_orca(sim: SimConfig, opts: OrcaConfig) -> Policy:
    """The ``orca`` policy."""
    runner = OrcaPolicy(sim, opts)
    return Policy("orca", runner.act, params=None, jittable=False, reset=runner.reset)


def make_orca_full_speed(sim: SimConfig, opts: OrcaFullSpeedConfig) -> Policy:
    """The ``orca-full-speed`` variant (:class:`OrcaFullSpeedConfig`)."""
    runner = OrcaPolicy(sim, opts)
    return Policy("orca-full-speed", runner.act, params=None, jittable=False,
                  reset=runner.reset)
