"""A *custom* scenario from a TOML file: starts, headings, goals, controllers and frozen flags.

    # my_scene.toml
    time_limit = 60.0          # optional [s]; default: the simulator's rule
    stop_and_stay = true       # optional

    [[robot]]
    start = [-1.5, 0.0, 0.0]   # x [m], y [m], heading [rad]
    goal = [1.5, 0.0]
    controller = "goal"        # goal | path | stationary | wanderer | a registered name
                               # (default "goal"; a wanderer cycles through its waypoints)
    profile = "waffle_pi"      # optional: the robot's model, a built-in name or a profile
                               # .toml file (relative: to this file's folder); default: the
                               # simulator's robot i (--profile)

    [[robot]]
    start = [1.5, 0.2, 3.14]
    controller = "path"
    waypoints = [[0.0, 0.5], [-1.5, 0.2]]   # goal = last waypoint

    [[robot]]
    start = [0.0, 1.5, -1.57]
    frozen = true              # never moves; goal may be omitted

    [[obstacle]]
    circle = [x, y, r]                          # a pillar [m]
    [[obstacle]]
    polygon = [[x, y], [x, y], [x, y], ...]     # a solid polygon, convex or not (>= 3 vertices)
    [[obstacle]]
    wall = [[x, y], [x, y], ...]                # a polyline of zero thickness (>= 2 points)

Every episode of a batch is the same layout (the observation noise differs). A layout that
cannot run without a collision is refused (:func:`check_layout`): starts closer than the danger
radius d, a goal within d of a frozen robot, (with stop-and-stay) two goals within d, and a
moving robot's start or goal within the obstacle radius d/2 of an obstacle or inside a polygon
(in a team of mixed models each pair's d_ij and each robot's own obstacle radius).
Numbers are numbers: ``true`` is not 1.

Robots that name a ``profile`` make a team of mixed models: the simulator must run them as the
file says (``SimConfig.team``, robot i the file's robot i), which :func:`scene_sim` builds from
a simulator (the others keep its robot i); :func:`check_file` refuses a simulator whose robots
differ from the file's.

Several files, or folders of them, make a fixed test suite (``lrcam evaluate --scenario custom
--scenario-file DIR``, :mod:`lrcam.suites`): each file keeps its own time limit, paths are padded
by repeating their last waypoint, and the results come per file and pooled.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import obstacles
from lrcam.checks import boolean, shown
from lrcam.config import FROM_PROFILE, RobotProfile, SimConfig, load_profile
from lrcam.controllers import controller_id
from lrcam.io import read_toml
from lrcam.limits import check_coordinates
from lrcam.robots import danger_matrix
from lrcam.scenarios.base import EpisodeSpec, ScenarioConfig, finish_spec

_ROBOT_KEYS = {"start", "goal", "controller", "waypoints", "frozen", "profile"}
_TOP_KEYS = {"robot", "time_limit", "stop_and_stay", "obstacle"}
_OBSTACLE_KINDS = ("circle", "polygon", "wall")


@dataclass(frozen=True)
class CustomConfig(ScenarioConfig):
    """Attributes: path: the TOML file. ``num_agents`` must match the file (0 = take the file's)."""

    path: str = ""
    num_agents: int = 0


@dataclass(frozen=True)
class Layout:
    start: np.ndarray  # [N, 3]
    goal: np.ndarray  # [N, 2]
    controller: np.ndarray  # [N]
    waypoints: np.ndarray  # [N, W, 2]
    frozen: np.ndarray  # [N]
    time_limit: float | None
    stop_and_stay: bool
    obstacles: tuple[Obstacle, ...] = ()
    profiles: tuple[RobotProfile | None, ...] = ()  # [N] each robot's model; None: not named

    def features(self) -> tuple[np.ndarray, np.ndarray]:
        """The obstacles as (segments [S, 4], circles [C, 3]) (:mod:`lrcam.obstacles`)."""
        seg = [o.segments() for o in self.obstacles if o.kind != "circle"]
        circ = [o.points for o in self.obstacles if o.kind == "circle"]
        return (np.concatenate(seg) if seg else np.zeros((0, 4)),
                np.stack(circ) if circ else np.zeros((0, 3)))


@dataclass(frozen=True)
class Obstacle:
    """One ``[[obstacle]]``: ``kind`` circle (points = [x, y, r]), polygon (points [V, 2],
    V >= 3) or wall (points [P, 2], P >= 2)."""

    kind: str
    points: np.ndarray

    def segments(self) -> np.ndarray:
        if self.kind == "polygon":
            return obstacles.polygon_segments(self.points)
        return obstacles.polyline_segments(self.points)

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Distance [P] of points [P, 2] to this obstacle (0 inside a polygon or pillar)."""
        if self.kind == "circle":
            x, y, r = self.points
            return np.maximum(np.hypot(xy[:, 0] - x, xy[:, 1] - y) - r, 0.0)
        seg = self.segments()
        a, b = seg[None, :, :2], seg[None, :, 2:]
        ab = b - a
        t = np.clip(np.sum((xy[:, None] - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12),
                    0.0, 1.0)
        dist = np.min(np.linalg.norm(xy[:, None] - a - t[..., None] * ab, axis=-1), axis=1)
        if self.kind == "polygon":
            dist = np.where(obstacles.inside_polygon(xy, self.points), 0.0, dist)
        return dist


def _vector(where: str, value: Any, length: int) -> np.ndarray:
    if (
        not isinstance(value, list)
        or len(value) != length
        or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                   for v in value)
    ):
        raise ValueError(f"{where} must be a list of {length} finite numbers, got "
                         f"{shown(value)}")
    out = np.asarray(value, np.float64)
    check_coordinates(out, where)  # before float32 holds it (a heading of 1e39 is inf there)
    return out


def load_layout(path: str | Path, name: str | None = None) -> Layout:
    """The layout of a scene file. ``name``: how messages about its fields name the file
    (default its base name; a suite passes the path, as two folders may hold the same name)."""
    p = Path(path)
    label = p.name if name is None else name
    data = read_toml(p, "scenario file")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(f"scenario file {str(p)!r}: unknown keys {sorted(unknown)}")
    robots = data.get("robot")
    if not isinstance(robots, list) or not robots:
        raise ValueError(f"scenario file {str(p)!r} has no [[robot]] entries")
    starts, goals, ctrls, paths, frozen = [], [], [], [], []
    models: list[RobotProfile | None] = []
    for i, r in enumerate(robots):
        where = f"{label}: robot {i}"
        if not isinstance(r, dict):
            raise ValueError(f"{where} must be a [[robot]] table, got {r!r}")
        bad = set(r) - _ROBOT_KEYS
        if bad:
            raise ValueError(f"{where}: unknown keys {sorted(bad)}")
        if "start" not in r:
            raise ValueError(f"{where}: missing field 'start'")
        start = _vector(f"{where}: start", r["start"], 3)
        is_frozen = r.get("frozen", False)
        boolean(is_frozen, f"{where}: frozen")
        name = r.get("controller", "goal")
        if not isinstance(name, str):
            raise ValueError(f"{where}: controller must be a name, got {name!r}")
        try:
            cid = controller_id(name)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
        if "waypoints" in r:
            wps = r["waypoints"]
            if not isinstance(wps, list) or not wps:
                raise ValueError(f"{where}: waypoints must be a non-empty list of [x, y]")
            path_pts = np.stack([_vector(f"{where}: waypoint", w, 2) for w in wps])
            goal = path_pts[-1]
            if "goal" in r and not np.allclose(_vector(f"{where}: goal", r["goal"], 2), goal):
                raise ValueError(f"{where}: goal must equal the last waypoint")
        elif "goal" in r:
            goal = _vector(f"{where}: goal", r["goal"], 2)
            path_pts = goal[None]
            if name in ("path", "wanderer"):
                raise ValueError(f"{where}: controller {name!r} needs waypoints")
        elif is_frozen or name == "stationary":
            goal = start[:2].copy()
            path_pts = goal[None]
        else:
            raise ValueError(f"{where}: missing field 'goal' (or 'waypoints')")
        models.append(_robot_profile(r, p.parent, where))
        starts.append(start)
        goals.append(goal)
        ctrls.append(cid)
        paths.append(path_pts)
        frozen.append(is_frozen)
    w = max(len(pp) for pp in paths)
    # Pad each path by repeating its last waypoint.
    padded = np.stack([np.concatenate([pp, np.repeat(pp[-1:], w - len(pp), 0)]) for pp in paths])
    tl = data.get("time_limit")
    if tl is not None and (isinstance(tl, bool) or not (
            isinstance(tl, int | float) and math.isfinite(tl) and tl > 0)):
        raise ValueError(f"{label}: time_limit must be a positive number of seconds, got {tl!r}")
    sas = data.get("stop_and_stay", True)
    boolean(sas, f"{label}: stop_and_stay")
    obs = _obstacles(data.get("obstacle", []), label)
    return Layout(
        start=np.stack(starts),
        goal=np.stack(goals),
        controller=np.asarray(ctrls),
        waypoints=padded,
        frozen=np.asarray(frozen),
        time_limit=None if tl is None else float(tl),
        stop_and_stay=sas,
        obstacles=obs,
        profiles=tuple(models) if any(m is not None for m in models) else (),
    )


def _robot_profile(robot: dict[str, Any], folder: Path, where: str) -> RobotProfile | None:
    """A [[robot]]'s ``profile`` (None where it names none): a built-in name or a profile
    .toml file, a relative path taken from the scene file's folder."""
    if "profile" not in robot:
        return None
    spec = robot["profile"]
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"{where}: profile must be a robot model's name or a .toml file, got "
                         f"{shown(spec)}")
    if spec.endswith(".toml") and not Path(spec).is_absolute():
        spec = str(folder / spec)
    try:
        return load_profile(spec)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


def load_obstacle_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The ``[[obstacle]]`` entries of a scene-style file (a scene file, or one that holds only
    obstacles) as (segments [S, 4], circles [C, 3]); a file without any is refused."""
    p = Path(path)
    try:
        data = read_toml(p, "obstacle file")
    except OSError as err:
        raise ValueError(f"obstacle file {str(p)!r} cannot be read: {err.strerror}") from None
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(f"obstacle file {str(p)!r}: unknown keys {sorted(unknown)}")
    obs = _obstacles(data.get("obstacle", []), p.name)
    if not obs:
        raise ValueError(f"obstacle file {str(p)!r} has no [[obstacle]] entries")
    lay = Layout(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, int), np.zeros((0, 1, 2)),
                 np.zeros(0, bool), None, True, obs)
    return lay.features()


def _obstacles(entries: Any, label: str) -> tuple[Obstacle, ...]:
    """The ``[[obstacle]]`` entries of a scene file, each one table with exactly one of
    circle, polygon or wall (module docstring)."""
    if not isinstance(entries, list):
        raise ValueError(f"{label}: obstacle must be a list of [[obstacle]] tables, got "
                         f"{shown(entries)}")
    out = []
    for k, e in enumerate(entries):
        where = f"{label}: obstacle {k}"
        if not isinstance(e, dict):
            raise ValueError(f"{where} must be an [[obstacle]] table, got {shown(e)}")
        kinds = [kind for kind in _OBSTACLE_KINDS if kind in e]
        if set(e) - set(_OBSTACLE_KINDS) or len(kinds) != 1:
            raise ValueError(f"{where} must hold exactly one of circle, polygon or wall, got "
                             f"keys {sorted(e)}")
        kind, value = kinds[0], e[kinds[0]]
        if kind == "circle":
            pts = _vector(f"{where}: circle", value, 3)
            if not pts[2] > 0:
                raise ValueError(f"{where}: circle radius must be positive, got {pts[2]:g}")
        else:
            least = 3 if kind == "polygon" else 2
            if not isinstance(value, list) or len(value) < least:
                raise ValueError(f"{where}: {kind} must be a list of at least {least} [x, y] "
                                 f"points, got {shown(value)}")
            pts = np.stack([_vector(f"{where}: {kind} point", v, 2) for v in value])
            seg = (obstacles.polygon_segments(pts) if kind == "polygon"
                   else obstacles.polyline_segments(pts))
            if kind == "polygon" and abs(_area(pts)) < 1e-9:
                raise ValueError(f"{where}: polygon has no area (its points lie on a line)")
            if not np.sum(np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])) > 0:
                raise ValueError(f"{where}: wall has no length (its points coincide)")
        out.append(Obstacle(kind, pts))
    return tuple(out)


def _area(pts: np.ndarray) -> float:
    """Signed area of a polygon [V, 2] (shoelace)."""
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _closest(a: np.ndarray, b: np.ndarray, pairs: np.ndarray, d: Any
              ) -> tuple[int, int, float, float] | None:
    """The (i, j, distance, d_ij) of points ``a[i]`` and ``b[j]`` among the ``pairs`` [N, N]
    allowed that comes closest to its danger radius ``d`` (a float, or d_ij [N, N]); None if no
    pair is allowed."""
    if not pairs.any():
        return None
    dist = np.linalg.norm(a[:, None] - b[None, :], axis=-1)
    d = np.broadcast_to(np.asarray(d, np.float64), dist.shape)
    i, j = np.unravel_index(np.argmin(np.where(pairs, dist - d, np.inf)), dist.shape)
    return int(i), int(j), float(dist[i, j]), float(d[i, j])


def check_layout(layout: Layout, d: Any, stop_and_stay: bool, where: str) -> None:
    """Refuse a layout that cannot be run without a collision: two starts closer than the danger
    radius ``d`` (a collision at t = 0), a moving robot's goal within ``d`` of a frozen robot
    (reaching it is a collision), and, with stop-and-stay (finished robots stay on their goals),
    two moving robots' goals within ``d`` of each other. A goal on another moving robot's start
    is allowed: that robot leaves it (a swap of places). ``d``: one float, or each pair's d_ij
    [N, N] (a team of mixed models; each robot's obstacle radius is then d_ii / 2)."""
    n = len(layout.start)
    others = ~np.eye(n, dtype=bool)
    moving, frozen = ~layout.frozen, layout.frozen
    start = layout.start[:, :2]
    hit = _closest(start, start, others, d)
    if hit and hit[2] < hit[3]:
        raise ValueError(f"{where}: robots {hit[0]} and {hit[1]} start {hit[2]:.3f} m apart, "
                         f"closer than d = {hit[3]:g} m (a collision at t = 0)")
    hit = _closest(layout.goal, start, moving[:, None] & frozen[None, :], d)
    if hit and hit[2] < hit[3]:
        raise ValueError(f"{where}: robot {hit[0]}'s goal is {hit[2]:.3f} m from frozen robot "
                         f"{hit[1]}, closer than d = {hit[3]:g} m (reaching it is a collision)")
    _check_obstacles(layout, np.diagonal(np.broadcast_to(np.asarray(d, np.float64), (n, n)))
                     / 2, where)
    hit = _closest(layout.goal, layout.goal, others & moving[:, None] & moving[None, :], d)
    if stop_and_stay and hit and hit[2] < hit[3]:
        raise ValueError(f"{where}: robots {hit[0]} and {hit[1]} have goals {hit[2]:.3f} m "
                         f"apart, closer than d = {hit[3]:g} m: with stop-and-stay they cannot "
                         "both stay on them (move a goal, or let finished robots leave: "
                         "stop_and_stay = false or --no-stop-and-stay)")


def _check_obstacles(layout: Layout, radius: np.ndarray, where: str) -> None:
    """A moving robot's start or goal closer than its obstacle radius (``radius`` [N], d/2)
    to an obstacle, or inside a polygon, is a collision the layout cannot avoid."""
    moving = np.flatnonzero(~layout.frozen)
    for name, xy in (("start", layout.start[moving, :2]), ("goal", layout.goal[moving])):
        for k, o in enumerate(layout.obstacles):
            gap = o.clearance(xy) - radius[moving]
            i = int(np.argmin(gap))
            if gap[i] < 0:
                clear = gap[i] + radius[moving[i]]
                inside = "is inside" if clear == 0 else f"is {clear:.3f} m from"
                raise ValueError(f"{where}: robot {moving[i]}'s {name} {inside} obstacle {k} "
                                 f"({o.kind}), closer than d/2 = {radius[moving[i]]:g} m "
                                 "(a collision)")


def validate(cfg: CustomConfig, sim: SimConfig) -> None:
    if not cfg.path:
        raise ValueError("the custom scenario needs a TOML file (--scenario-file FILE)")
    check_file(load_layout(cfg.path), cfg.path, cfg.num_agents, cfg.stop_and_stay, sim)


def check_file(layout: Layout, path: str, num_agents: int, stop_and_stay: bool,
               sim: SimConfig) -> None:
    """The checks of :func:`validate` on a loaded layout: ``num_agents`` robots (0: any number)
    and :func:`check_layout` (with the file's stop-and-stay and ``stop_and_stay``)."""
    n = len(layout.start)
    if num_agents not in (0, n):
        raise ValueError(f"{path} holds {n} robots, but {num_agents} were asked for")
    for i, model in enumerate(layout.profiles):
        if model is not None and model != sim.robot(i):
            raise ValueError(f"{path}: robot {i} is a {model.name}, but the simulator's robot "
                             f"{i} is a {sim.robot(i).name} (run the file's robots: "
                             "lrcam.scenarios.custom.scene_sim, as --scenario custom does)")
    check_layout(layout, danger_matrix(sim, n), layout.stop_and_stay and stop_and_stay, path)


def scene_sim(path: str | Path, sim: SimConfig) -> SimConfig:
    """``sim`` running the robots of the scene file ``path``: robot i the file's profile where
    its [[robot]] names one, else ``sim``'s robot i (``SimConfig.team``; each pair's danger
    radius then follows the footprints). ``sim`` itself where the file names no profile, or
    only those ``sim`` runs already."""
    layout = load_layout(path)
    if all(m is None or m == sim.robot(i) for i, m in enumerate(layout.profiles)):
        return sim
    team = tuple(m or sim.robot(i) for i, m in enumerate(layout.profiles))  # () or one each
    return dataclasses.replace(sim, team=team, danger_radius=FROM_PROFILE)


def sample(key: Array, cfg: CustomConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    del key  # the layout is fixed; only the observation noise is random
    validate(cfg, sim)
    lay = load_layout(cfg.path)

    def rep(a: np.ndarray) -> Array:
        return jnp.broadcast_to(jnp.asarray(a), (num_envs,) + a.shape)

    stop_and_stay = lay.stop_and_stay and cfg.stop_and_stay
    return finish_spec(
        sim,
        rep(lay.start.astype(np.float32)),
        rep(lay.goal.astype(np.float32)),
        rep(lay.controller),
        rep(lay.frozen),
        stop_and_stay,
        waypoints=rep(lay.waypoints.astype(np.float32)),
        time_limit=lay.time_limit,
        obstacles=obstacles.stack([lay.features()] * num_envs),
    )


def num_agents_in(path: str) -> int:
    return len(load_layout(path).start)


