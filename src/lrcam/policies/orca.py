"""The ``orca`` baseline: Optimal Reciprocal Collision Avoidance (van den Berg et al. 2011) through
pyrvo (RVO2), with its holonomic velocity turned into a unicycle command.

Each step, for every episode in which some travelling robot has another robot within reach:

1. ORCA gets every robot in the arena at its *observed* position (:func:`lrcam.env.observe`).
   Travelling robots are ORCA agents. Robots that are not travelling (frozen, collided, reached
   and staying) are, by default, agents with zero velocity and zero preferred velocity
   (``static_as="agent"``), whose own ORCA answer is ignored; ``static_as="obstacle"`` makes
   them polygon obstacles instead. In theory the polygon is right (the travelling robot takes
   full responsibility, not half), but measured on moderate N = 6 with 2 frozen robots (100
   trials, 3 seeds) the agents did as well or better in success, restrictiveness and closest
   approach: RVO2 treats obstacle constraints as hard, and where they conflict with the other
   robots' constraints it gives way on the robots. Without frozen robots both are the same.
2. An agent's current velocity is its robot's last applied speed along its heading. Its
   preferred velocity is what its default command implies: the default speed along the heading
   it will have after this step's default turn, ``v_d (cos, sin)(theta + w_d dt)``. Unlike
   "v_max towards the goal", this is right for any default controller (goal reaching, pure
   pursuit, a parked or human-driven robot), and the rule below turns it back into exactly the
   default command, so a robot with nobody near is never flagged as overriding.
3. ORCA's new velocity ``u`` becomes ``(v, w)``. With heading error ``e = wrap(angle(u) - theta)``,
   ``w = clip(turn_fraction * e / dt, +-w_max)`` (turn as far towards ``u`` as one step allows),
   and ``v = clip(|u| cos(e - w dt)^+, 0, v_max)``: the part of ``u`` along the heading the robot
   will have after the turn (0 when ``u`` points behind it). When ``u`` is (almost) zero the
   robot stops and turns as its default would. With ``full_speed`` the robot drives at v_max
   and takes only ORCA's direction.
4. The robot overrides when that command differs from its default command by more than
   ``tol_v`` in v or ``tol_w`` in w. Otherwise it gets its default command exactly.

Defaults (``OrcaConfig``) were chosen by sweeps on seeds 777/778 (not the evaluation seed 0),
difficult N = 3 to 10 and moderate N = 6. The margin matters most: with an ORCA radius of exactly
d/2, ORCA holds pairs at exactly d and nearly every robot of difficult N = 6 collides (noise and
the unicycle's lag). A margin of 0.05 m fixed that. Of the horizons 0.25 to 3 s, the shortest
was about as safe as the longer ones and the least restrictive for N >= 5 (at N = 3 and 4 a
0.5 s horizon was slightly less restrictive). The robots can stop within one step, so ORCA
needs little foresight to stay clear. :func:`make_orca_full_speed` (``full_speed``, 3 s horizon)
is the constant-speed variant to compare with the HJ methods on their own terms.

Robots with no other robot in the arena within reach of ORCA (``neighbor_dist``, and for
``static_as="obstacle"`` the obstacle range ``time_horizon_obst * v_max + radius +
circumradius``) follow their default without a call into ORCA, which is also what ORCA would
return for them. pyrvo can set positions and velocities, so each episode keeps one
``RVOSimulator`` and rebuilds it only when its set of agents / static robots changes. Measured
here: about 25 us per episode-step for six robots, against about 45 us when rebuilding every
step. A static robot's obstacle polygon sits at its observed position of the step on which the
simulator was (re)built.

Caveats (ORCA is a holonomic method and lrcam's robots are Dubins cars):

- A unicycle cannot take ORCA's velocity at once. It lags by up to a turn of ``w_max dt`` per
  step, so ORCA's collision-free guarantee does not carry over. ``radius_margin`` (an inflated
  ORCA radius, as in non-holonomic ORCA) absorbs that lag and the position noise.
- ORCA may slow a robot down or stop it, but the HJ methods and the paper's game assume that
  every moving robot drives at v_max. So the default ``orca`` has a freedom (speed) that the HJ
  baselines lack, and it pays in time to goal. ``full_speed`` removes that freedom.
- Reciprocal avoidance is symmetric, so a perfectly symmetric circle swap deadlocks. Without
  noise, four robots on a circle stop at the centre until the time limit (a test checks this).
  The scenarios' start perturbations and the observation noise break such ties.
- One ``RVOSimulator`` serves all robots of an episode, so a robot's own position in its ORCA
  problem is the noisy observed one (1 cm noise by default), although lrcam robots know their
  own pose exactly. Velocities are taken as known, since ORCA assumes they can be observed.
- ORCA runs on the host, one episode at a time, so it is slower than the jitted policies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pyrvo

from lrcam import env
from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, PolicyInput
from lrcam.policies import Policy
from lrcam.scenarios.base import EpisodeSpec

_STATIC_AS = ("obstacle", "agent")
# ORCA velocities shorter than this count as "stop" (no direction to turn to) [m/s].
_MIN_SPEED = 1e-6



@partial(jax.jit, static_argnums=0)
def _view(sim: SimConfig, spec: EpisodeSpec, state: env.EnvState) -> tuple[jax.Array, jax.Array]:
    """What ORCA reads from the device, in one call: the observed poses [B, N, 3] and the robots
    in the arena [B, N]. Whom a robot counts as a neighbour then follows env.neighbour_mask on
    the host, where the distances stay in float64 beside ORCA's own geometry."""
    return env.observe(sim, state), env.in_arena(state.status, spec)


@dataclass(frozen=True)
class OrcaConfig:
    """Options of the ``orca`` policy.

    Attributes:
        neighbor_dist: ORCA considers other agents within this centre distance [m].
        max_neighbors: ... and at most this many of them, the nearest first.
        time_horizon: ORCA keeps agents collision-free for this long [s].
        time_horizon_obst: same against static robots (obstacles) [s].
        radius_margin: ORCA radius = d/2 + this [m] (a pair keeps d + 2 * margin apart), for the
            unicycle's lag behind ORCA's velocity and the observation noise.
        turn_fraction: w = turn_fraction * heading error / dt, clipped to w_max (1: turn as far
            as one step allows towards ORCA's velocity).
        tol_v: a command within this of the default's v [m/s] ...
        tol_w: ... and this of its w [rad/s] is the default (not overriding).
        static_as: robots that are not travelling enter ORCA as ``"obstacle"`` (polygons, full
            responsibility) or ``"agent"`` (zero-velocity agents, half responsibility).
        obstacle_sides: sides of the regular polygon circumscribing a static robot's ORCA disc.
        full_speed: drive at v_max always and take only ORCA's direction (the HJ methods' and
            the paper's constant-speed robots); off by default: ORCA may slow down and stop.
    """

    neighbor_dist: float = 1.0
    max_neighbors: int = 10
    time_horizon: float = 0.25
    time_horizon_obst: float = 1.0
    radius_margin: float = 0.05
    turn_fraction: float = 1.0
    tol_v: float = 1e-3
    tol_w: float = 1e-3
    static_as: str = "agent"
    obstacle_sides: int = 8
    full_speed: bool = False

    def __post_init__(self) -> None:
        for name in ("neighbor_dist", "time_horizon", "time_horizon_obst", "turn_fraction",
                     "tol_v", "tol_w"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"orca: {name} must be a positive number, got {value!r}")
        m = self.radius_margin
        if not (isinstance(m, int | float) and math.isfinite(m) and m >= 0):
            raise ValueError(f"orca: radius_margin must be a number >= 0, got {m!r}")
        if not isinstance(self.max_neighbors, int) or self.max_neighbors < 1:
            raise ValueError(f"orca: max_neighbors must be an integer >= 1, "
                             f"got {self.max_neighbors!r}")
        if not isinstance(self.obstacle_sides, int) or self.obstacle_sides < 3:
            raise ValueError(f"orca: obstacle_sides must be an integer >= 3, "
                             f"got {self.obstacle_sides!r}")
        if not isinstance(self.full_speed, bool):
            raise ValueError(f"orca: full_speed must be true or false, got {self.full_speed!r}")
        if self.static_as not in _STATIC_AS:
            raise ValueError(f"orca: static_as must be one of {_STATIC_AS}, "
                             f"got {self.static_as!r}")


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

    def _setup(self, sim: SimConfig) -> None:
        cfg, p = self.cfg, sim.profile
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
            reach = max(reach, cfg.time_horizon_obst * p.v_max + self.radius + circum)
        self.reach = reach + 1e-3

    # -- Policy interface ------------------------------------------------------------------

    def reset(self, sim: SimConfig, spec: EpisodeSpec) -> None:
        if sim != self._sim:
            self._setup(sim)
        self._spec = spec
        self._episodes = {}
        self._speed = None

    def act(self, params: Any, inp: PolicyInput, memory: Any, key: jax.Array
            ) -> tuple[jax.Array, jax.Array, Any]:
        sim, spec, state, default = inp
        if spec is not self._spec or sim != self._sim:
            self.reset(sim, spec)
        status, pose = np.asarray(state.status), np.asarray(state.pose)
        observed, arena = (np.asarray(a) for a in _view(sim, spec, state))
        dflt = np.asarray(default, np.float32)
        command, overriding = self.commands(sim, status, pose, observed, arena, dflt)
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
    ) -> tuple[np.ndarray, np.ndarray]:
        """(command [B, N, 2], overriding [B, N]) from true poses (own heading), observed poses
        (what ORCA sees), the robots in the arena and default commands."""
        p, dt = sim.profile, sim.dt
        b, n = status.shape
        travelling = status == TRAVELLING
        if self._speed is None or self._speed.shape != (b, n):
            # Before the first step a robot is taken to be moving as its default says.
            self._speed = np.clip(default[..., 0], 0.0, p.v_max)
        speed = np.where(travelling, self._speed, 0.0)

        xy = observed[..., :2].astype(np.float64)
        diff = xy[:, :, None, :] - xy[:, None, :, :]
        dist2 = np.einsum("bijk,bijk->bij", diff, diff)
        near = (dist2 < self.reach**2) & env.neighbour_mask(arena)
        need = travelling & near.any(axis=-1)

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
            ep = self._build(signature, as_agent, travelling, arena, xy)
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
        signature: bytes,
        as_agent: np.ndarray,
        travelling: np.ndarray,
        arena: np.ndarray,
        xy: np.ndarray,
    ) -> _Episode:
        cfg, sim = self.cfg, self._sim
        rvo = pyrvo.RVOSimulator(sim.dt, cfg.neighbor_dist, cfg.max_neighbors, cfg.time_horizon,
                                 cfg.time_horizon_obst, self.radius, sim.profile.v_max)
        agents = np.flatnonzero(as_agent).tolist()
        for i in agents:
            rvo.add_agent(xy[i].tolist())
        static = np.flatnonzero(arena & ~as_agent)
        for i in static.tolist():
            rvo.add_obstacle((self._polygon + xy[i]).tolist())
        if static.size:
            rvo.process_obstacles()
        return _Episode(rvo, signature, agents)

    def _unicycle(
        self, sim: SimConfig, u: np.ndarray, theta: np.ndarray, v_d: np.ndarray, w_d: np.ndarray
    ) -> np.ndarray:
        """ORCA velocities [..., 2] -> (v, w) [..., 2] within the profile's limits."""
        p, dt = sim.profile, sim.dt
        mag = np.hypot(u[..., 0], u[..., 1])
        moving = mag > _MIN_SPEED
        # No direction to go: stop, and turn as the default would.
        err = np.where(moving, np.arctan2(u[..., 1], u[..., 0]) - theta, w_d * dt)
        err = (err + np.pi) % (2 * np.pi) - np.pi
        w = np.clip(self.cfg.turn_fraction * err / dt, -p.w_max, p.w_max)
        if self.cfg.full_speed:
            return np.stack([np.full_like(w, p.v_max), w], axis=-1)
        v = np.clip(mag * np.maximum(np.cos(err - w * dt), 0.0), 0.0, p.v_max)
        return np.stack([np.where(moving, v, 0.0), w], axis=-1)


def make_orca(sim: SimConfig, **options: Any) -> Policy:
    """The ``orca`` policy; ``options`` are :class:`OrcaConfig` fields."""
    known = {f.name for f in fields(OrcaConfig)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"orca: unknown option(s) {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(known))})")
    runner = OrcaPolicy(sim, OrcaConfig(**options))
    return Policy("orca", runner.act, params=None, jittable=False, reset=runner.reset)


def make_orca_full_speed(sim: SimConfig, **options: Any) -> Policy:
    """The ``orca-full-speed`` variant: moving robots always drive at v_max (as the HJ methods
    assume) and only steer by ORCA. It needs a longer horizon (default 3 s) to stay safe."""
    options = {"full_speed": True, "time_horizon": 3.0, **options}
    policy = make_orca(sim, **options)
    return Policy("orca-full-speed", policy.act, params=None, jittable=False,
                  reset=policy.reset)
