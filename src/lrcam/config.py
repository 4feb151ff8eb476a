"""Robot profiles and simulator settings, as plain frozen dataclasses.

Every constant the paper leaves open lives here with its default and the reason for it. The
dataclasses are frozen and hashable so that they can be passed to ``jax.jit`` as static arguments.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrcam.checks import int_in, non_negative_float, number_in, positive_float, positive_or_inf
from lrcam.limits import (
    MAX_SPEED_MPS,
    MAX_TURN_RATE_RADPS,
    MIN_SPEED_MPS,
    MIN_TURN_RATE_RADPS,
)

# The collision radius d of a pair: their centres closer than d_ij = r_i + r_j + DANGER_MARGIN_M
# have collided, r the footprint radii. The margin is the one that gives the paper's d = 0.3 m
# for two burgers (DANGER_RADIUS_M); two waffle_pi robots (0.22 m each) get 0.53 m, not the
# 0.3 m at which their footprints would already overlap by 0.14 m.
DANGER_MARGIN_M = 0.09
DANGER_RADIUS_M = 0.3
# Control period: 10 Hz, the rate of a ROS control loop on a TurtleBot3.
DT_S = 0.1


@dataclass(frozen=True)
class RobotProfile:
    """A robot model: the Dubins-car limits the HJ game and the simulator assume.

    ``radius_m`` is the footprint: a pair's danger radius follows it (:func:`pair_danger_radius`).
    ``accel_max`` and ``alpha_max`` are the motors' limits on how fast the speed and the turn
    rate may change (m/s^2, rad/s^2; +inf, the default: at once, as the HJ game assumes); the
    simulator applies them as a velocity smoother does, each control period changing (v, w) by
    at most (accel_max dt, alpha_max dt) towards the command (:mod:`lrcam.latency`).
    """

    name: str
    v_max: float  # forward speed of a moving robot [m/s]
    w_max: float  # largest turn rate [rad/s]
    radius_m: float  # footprint radius [m]
    accel_max: float = math.inf  # largest change of speed [m/s^2]
    alpha_max: float = math.inf  # largest change of turn rate [rad/s^2]

    def __post_init__(self) -> None:
        number_in(self.v_max, "v_max", MIN_SPEED_MPS, MAX_SPEED_MPS)
        number_in(self.w_max, "w_max", MIN_TURN_RATE_RADPS, MAX_TURN_RATE_RADPS)
        positive_float(self.radius_m, "radius")
        positive_or_inf(self.accel_max, "accel_max")
        positive_or_inf(self.alpha_max, "alpha_max")
        if not self.name:
            raise ValueError("profile name must not be empty")

    @property
    def turning_radius_m(self) -> float:
        return self.v_max / self.w_max

    def key(self) -> dict[str, float]:
        """The parameters that change the HJ value function."""
        return {"v_max": self.v_max, "w_max": self.w_max}


# TurtleBot3 datasheet values (ROBOTIS e-Manual, "Specifications").
PROFILES: dict[str, RobotProfile] = {
    "burger": RobotProfile("burger", v_max=0.22, w_max=2.84, radius_m=0.105),
    "waffle_pi": RobotProfile("waffle_pi", v_max=0.26, w_max=1.82, radius_m=0.22),
}
DEFAULT_PROFILE = "burger"


def load_profile(
    spec: str | None = None, v_max: float | None = None, w_max: float | None = None,
    accel_max: float | None = None, alpha_max: float | None = None,
) -> RobotProfile:
    """Resolve a profile from a built-in name or a TOML file, then apply flag overrides.

    A TOML profile file holds ``name``, ``v_max``, ``w_max``, ``radius`` and optionally
    ``accel_max`` and ``alpha_max`` at the top level or under a ``[profile]`` table. Changing
    v_max or w_max renames the profile ``<name>-custom`` (its HJ table differs); the rate limits
    keep the name. A comma-separated list names a team: :func:`load_team`.
    """
    spec = spec or DEFAULT_PROFILE
    if spec in PROFILES:
        profile = PROFILES[spec]
    elif spec.endswith(".toml"):
        profile = _profile_from_toml(Path(spec))
    elif "," in spec:
        raise ValueError(f"robot profile {spec!r} names several robots: a team of mixed robot "
                         "models is load_team's (SimConfig.team), not one profile")
    else:
        names = ", ".join(sorted(PROFILES))
        raise ValueError(f"unknown robot profile {spec!r} (built-in: {names}; or a .toml file)")
    changes: dict[str, Any] = {}
    if v_max is not None:
        changes["v_max"] = positive_float(v_max, "v_max")
    if w_max is not None:
        changes["w_max"] = positive_float(w_max, "w_max")
    if changes:
        changes["name"] = f"{profile.name}-custom"
    if accel_max is not None:
        changes["accel_max"] = positive_or_inf(accel_max, "accel_max")
    if alpha_max is not None:
        changes["alpha_max"] = positive_or_inf(alpha_max, "alpha_max")
    if changes:
        profile = dataclasses.replace(profile, **changes)
    return profile


def load_team(
    spec: str | None = None, v_max: float | None = None, w_max: float | None = None,
    accel_max: float | None = None, alpha_max: float | None = None,
) -> tuple[RobotProfile, ...]:
    """The robots of ``spec``: comma-separated profiles (each as :func:`load_profile` reads
    it), robot i the (i mod k)-th of the k given (``SimConfig.team``); one name is a team of
    one. The rate limits ``accel_max`` / ``alpha_max`` apply to every robot; ``v_max`` and
    ``w_max`` override one robot's limits and are refused for a team of several models (give
    each its own profile file)."""
    names = [part.strip() for part in (spec or DEFAULT_PROFILE).split(",")]
    if not all(names):
        raise ValueError(f"robot profiles {spec!r}: a name is empty (expected e.g. "
                         "burger,waffle_pi)")
    team = tuple(load_profile(n, v_max, w_max, accel_max, alpha_max) for n in names)
    if len(set(team)) > 1 and (v_max is not None or w_max is not None):
        raise ValueError(f"v_max and w_max override one robot's limits, not those of the team "
                         f"{spec!r}: give each robot a profile .toml file")
    return team


def _profile_from_toml(path: Path) -> RobotProfile:
    from lrcam.io import read_toml

    data = read_toml(path, "profile file")
    table = data.get("profile", data)
    if "profile" in data and set(data) != {"profile"}:
        raise ValueError(f"profile file {str(path)!r} has keys beside its [profile] table: "
                         f"{sorted(set(data) - {'profile'})}")
    if not isinstance(table, dict):
        raise ValueError(f"profile file {str(path)!r}: profile must be a [profile] table, got "
                         f"{table!r}")
    missing = [k for k in ("v_max", "w_max") if k not in table]
    if missing:
        raise ValueError(f"profile file {str(path)!r} is missing {', '.join(missing)}")
    unknown = set(table) - {"name", "v_max", "w_max", "radius", "accel_max", "alpha_max"}
    if unknown:
        raise ValueError(f"profile file {str(path)!r} has unknown keys {sorted(unknown)}")
    name = table.get("name", path.stem)
    if not isinstance(name, str):
        raise ValueError(f"profile file {str(path)!r}: name must be text, got {name!r}")
    try:
        return RobotProfile(name=name, v_max=table["v_max"], w_max=table["w_max"],
                            radius_m=table.get("radius", 0.105),
                            accel_max=table.get("accel_max", math.inf),
                            alpha_max=table.get("alpha_max", math.inf))
    except ValueError as err:
        raise ValueError(f"profile file {str(path)!r}: {err}") from None


def pair_danger_radius(a: RobotProfile, b: RobotProfile) -> float:
    """d_ij of two robots [m]: their footprint radii plus DANGER_MARGIN_M (rounded to 1 nm, so
    that two burgers get exactly the paper's 0.3)."""
    return round(a.radius_m + b.radius_m + DANGER_MARGIN_M, 9)


# The longest delay a simulation takes [s]: 20 periods at 10 Hz. A robot travels 0.44 m (burger)
# in that time, past any safety value's reach of one step; longer pipelines are broken ones.
MAX_DELAY_S = 2.0


def _delay_steps(value: float, dt: float, name: str) -> int:
    """A delay [s] as whole control periods of ``dt``; a one-line ValueError when it is negative,
    beyond MAX_DELAY_S or not a whole number of periods."""
    number_in(value, name, 0.0, MAX_DELAY_S)
    steps = round(value / dt)
    if abs(steps * dt - value) > 1e-6 * max(dt, 1.0):
        raise ValueError(f"{name} must be a whole number of control periods (dt = {dt:g} s), "
                         f"got {value!r}")
    return steps


class _FromProfile(float):
    """The default of a length that follows the robot profile (a float no user passes)."""


FROM_PROFILE: float = _FromProfile(0.0)
# The fewest neighbours a robot may be limited to (SimConfig.neighbour_capacity).
MIN_NEIGHBOUR_CAPACITY = 8


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings shared by every episode of a batch.

    Attributes:
        profile: the robot model of every robot (as the HJ tables of the policies assume);
            with a ``team`` of several models, the team's first (set from it).
        danger_radius: d, centre distance below which two robots have collided [m]; default
            the profile's own pair, :func:`pair_danger_radius` (0.3 m for burger). A team of
            several models takes none of its own: each pair collides at its own d_ij
            (:mod:`lrcam.robots`), and this number is the largest pair's (what code that reads
            one number keeps: the scenarios space robots by it).
        dt: control period [s].
        goal_tolerance: a robot within this distance of its goal has reached it [m]. It is larger
            than burger's turning radius (0.077 m), so a constant-speed goal-reaching robot can
            always get there.
        time_limit_factor: the time limit is this many times the straight-line travel time of the
            longest start-goal distance of the episode ...
        min_time_limit: ... but never less than this [s], so a goal right behind a robot (a tiny
            straight-line time) still leaves time to turn round.
        pos_noise: std of the white Gaussian noise on the positions the other robots observe [m].
        heading_noise: same for the heading [rad]. The true state drives physics and metrics.
        obs_delay: age of the poses the safety layer sees [s]: it decides on the poses (and
            the velocities) of ``obs_delay`` ago, as odometry arrives late over a ROS pipeline.
            The robots' own default controllers see the present (their latency is their own).
        cmd_delay: a command acts this long after it was computed [s] (the command path to the
            motors); every robot's commands, default ones too, wait in flight. Both delays are
            whole control periods (0.1, 0.2 s at 10 Hz), at most :data:`MAX_DELAY_S`; what
            the simulator keeps for them and how a layer predicts the present:
            :mod:`lrcam.latency`.
        goal_gain: proportional gain of the goal-reaching controller (w = k * bearing error).
        lookahead: pure-pursuit look-ahead distance of the path-following controller [m].
        neighbour_capacity: K, how many neighbours a robot of a fleet weighs at most: teams of
            up to 65 robots (or K + 1) use every pair; larger ones, for each robot, the robots
            within the reach, its K nearest where more are, found on a grid
            (:mod:`lrcam.neighbourhood`, :func:`lrcam.env.neighbour_reach`). 24 holds every
            robot that fits within the shield's one-step reach, however tightly packed
            (:func:`lrcam.neighbourhood.packing_bound`: 21 for burger, 20 for waffle_pi).
        team: the robot models of a team of mixed models: robot i is ``team[i % len(team)]``
            (:meth:`robot`; per-robot arrays: :mod:`lrcam.robots`). Empty (the default): every
            robot is ``profile``. A team of one model is stored as that ``profile`` with an
            empty team, so it is the same SimConfig (equal, one compilation) and the same
            physics, bit for bit. Which policies run a team of several models:
            :data:`lrcam.policies.MIXED_MODELS`.
    """

    profile: RobotProfile = PROFILES[DEFAULT_PROFILE]
    danger_radius: float = FROM_PROFILE
    dt: float = DT_S
    goal_tolerance: float = 0.1
    time_limit_factor: float = 4.0
    min_time_limit: float = 10.0
    pos_noise: float = 0.01
    heading_noise: float = 0.01
    obs_delay: float = 0.0
    cmd_delay: float = 0.0
    goal_gain: float = 4.0
    lookahead: float = 0.3
    neighbour_capacity: int = 24
    team: tuple[RobotProfile, ...] = ()

    def __post_init__(self) -> None:
        self._set_team()
        if isinstance(self.danger_radius, _FromProfile):
            object.__setattr__(self, "danger_radius",
                               pair_danger_radius(self.profile, self.profile))
        for name in ("danger_radius", "dt", "goal_tolerance", "time_limit_factor", "lookahead",
                     "goal_gain"):
            positive_float(getattr(self, name), name)
        for name in ("pos_noise", "heading_noise", "min_time_limit"):
            non_negative_float(getattr(self, name), name)
        int_in(self.neighbour_capacity, "neighbour_capacity", MIN_NEIGHBOUR_CAPACITY, 4096)
        for name in ("obs_delay", "cmd_delay"):
            _delay_steps(getattr(self, name), self.dt, name)

    def _set_team(self) -> None:
        """Check ``team`` and store it canonically: a tuple of profiles, () for one model (then
        ``profile`` is it); with several models ``profile`` is the first and the danger radius
        the largest pair's."""
        team = self.team
        if not isinstance(team, tuple | list) or not all(isinstance(p, RobotProfile)
                                                         for p in team):
            raise ValueError(f"team must be a tuple of RobotProfile, got {team!r}")
        team = tuple(team)
        if team:
            object.__setattr__(self, "profile", team[0])
        if len(set(team)) <= 1:
            object.__setattr__(self, "team", ())
            return
        object.__setattr__(self, "team", team)
        largest = max(pair_danger_radius(a, b) for a in team for b in team)
        # dataclasses.replace passes the largest pair's back: that one is the team's own.
        if not (isinstance(self.danger_radius, _FromProfile) or self.danger_radius == largest):
            raise ValueError(f"danger_radius {self.danger_radius!r} does not apply to the team "
                             f"{self.team_names()}: each pair's d_ij follows its footprints")
        object.__setattr__(self, "danger_radius", largest)

    @property
    def mixed_models(self) -> bool:
        """Whether the robots are of several models (a non-empty :attr:`team`)."""
        return bool(self.team)

    def robot(self, i: int) -> RobotProfile:
        """Robot i's model: ``team[i % len(team)]``, or ``profile``."""
        return self.team[i % len(self.team)] if self.team else self.profile

    def team_names(self) -> str:
        """The models of the team in turn, e.g. ``'burger,waffle_pi'`` (one model: its name)."""
        return ",".join(p.name for p in self.team) if self.team else self.profile.name

    @property
    def obs_steps(self) -> int:
        """The observation delay in control periods."""
        return _delay_steps(self.obs_delay, self.dt, "obs_delay")

    @property
    def cmd_steps(self) -> int:
        """The command delay in control periods."""
        return _delay_steps(self.cmd_delay, self.dt, "cmd_delay")

    @property
    def timed(self) -> bool:
        """Whether timing departs from the ideal: a delay, or a rate limit on the motors."""
        return bool(self.obs_steps or self.cmd_steps or any(
            math.isfinite(p.accel_max) or math.isfinite(p.alpha_max)
            for p in (self.team or (self.profile,))))

    @property
    def obstacle_radius(self) -> float:
        """How close a robot's centre may come to a static obstacle before it has hit it [m]:
        d/2 (0.15 m for burger), the share of d that is one robot's. A team of several models:
        its largest robot's; each robot's own is :func:`lrcam.robots.limits`."""
        return self.danger_radius / 2

    def timing_record(self) -> dict[str, Any]:
        """The robot, timing and sensing of these settings as JSON values (an infinite rate
        limit: None): what a saved result records so that it is reused only under the same
        (the scoreboard's cells, ``lrcam curve``'s points)."""
        p = self.profile

        def limit(v: float) -> float | None:
            return v if math.isfinite(v) else None

        record: dict[str, Any] = {"profile": p.name, "v_max": p.v_max, "w_max": p.w_max,
                                  "radius_m": p.radius_m, "accel_max": limit(p.accel_max),
                                  "alpha_max": limit(p.alpha_max),
                                  "obs_delay": self.obs_delay, "cmd_delay": self.cmd_delay,
                                  "pos_noise": self.pos_noise,
                                  "heading_noise": self.heading_noise}
        if self.team:  # a one-model record stays as it always was
            record["team"] = [dataclasses.asdict(m) | {"accel_max": limit(m.accel_max),
                                                       "alpha_max": limit(m.alpha_max)}
                              for m in self.team]
        return record
