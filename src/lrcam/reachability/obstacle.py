"""The safety value of one robot against a static obstacle: a Dubins car and a wall.

An obstacle feature (a wall piece, or the nearest point of a convex one; :mod:`lrcam.obstacles`) is
seen as s, the distance from the robot's centre to its nearest point [m], and phi, the robot's
heading minus the direction to that point, in [-pi, pi) (0: heading at it). For a straight wall
(a half-plane) that direction is the fixed normal, so exactly s' = -v cos(phi), phi' = w, with
|w| <= w_max maximising, v = v_max, no disturbance. Hit: s < radius (``SimConfig.obstacle_radius``,
d/2). V(s, phi) = max over controls of min over t >= 0 of s(t) - radius, the backward reachable
tube's value (negative: every control hits the wall); V(s + a, phi) = V(s, phi) + a, and
s - radius - v/w_max <= V <= s - radius. For a convex feature the half-plane value at its nearest
point is a lower bound of the true one (the tangent half-plane holds the feature;
tests/test_obstacle_value.py checks it against the disc game).

:func:`solve_obstacle_value` solves it with hj-reachability on an (s, phi) grid (s with both
ends, extrapolated linearly: exact, as dV/ds = 1; phi periodic from -pi, no end point) in
horizon chunks until converged, as :mod:`lrcam.reachability.solve` does: 1.5 to 3 s here on
the default 41 x 128 grid, nearly all of it compiling. A table file is an ``.npz`` (no pickle):
``values`` (float32 [ns, nphi]) and ``meta`` (0-d JSON of :class:`ObstacleMeta`), validated.
:func:`load_or_solve_obstacle` returns the shipped table (burger, 0.15 m, the default grid), else
the per-user cache's (used only beside its recorded content hash), else solves and caches one.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam import limits
from lrcam.checks import finite_float, number_in, positive_float, positive_int
from lrcam.config import PROFILES, RobotProfile, load_profile, pair_danger_radius
from lrcam.io import NPZ_READ_ERRORS, atomic_write, atomic_write_text, data_path, waiting_lock
from lrcam.reachability.solve import (
    ACCURACIES,
    MIN_CELLS,
    ConvergenceError,
    DomainError,
    SolveResult,
    solve_memory_bytes,
)
from lrcam.reachability.store import CacheWarning, cache_dir, solver_name
from lrcam.reachability.table import TableError, matches

OBSTACLE_FORMAT_VERSION = 1
SHIPPED_OBSTACLE_FILE = "hj_obstacle_burger_r0.15_41x128.npz"
SHIPPED_OBSTACLE_PROFILE = PROFILES["burger"]
SHIPPED_OBSTACLE_RADIUS = 0.15
# How far a stored V may lie below s - radius - v/w_max (the most a full turn loses) [m]: the
# scheme's smoothing of the head-on kink, measured 0.1 mm at 128 and 6 mm at 11 phi points.
LOWER_SLACK_M = 0.01

# A robot: a RobotProfile, a built-in profile name or TOML file, None (burger), (v_max, w_max).
Profile = RobotProfile | str | tuple[float, float] | None


@dataclass(frozen=True)
class ObstacleSolveConfig:
    """Grid, domain and solver settings of one obstacle-value solve. ``shape``: points along
    (s, phi); V is linear in s, so few s points do, and phi resolves the head-on kink (128 puts
    a node at phi = 0). ``s_min``, ``s_max`` [m]: s_min below the radius, the tube (up to
    radius + v/w_max; burger at 0.15 m: 0.23 m) ``edge_margin_cells`` cells below s_max. The
    rest as in :class:`lrcam.reachability.solve.SolveConfig` (edge cells counted along s)."""

    shape: tuple[int, int] = (41, 128)
    s_min: float = 0.0
    s_max: float = 1.0
    accuracy: str = "very_high"
    chunk_s: float = 0.05
    tol: float = 1e-3
    window_s: float = 0.25
    max_horizon_s: float = 20.0
    edge_margin_cells: int = 3

    def __post_init__(self) -> None:
        shape = tuple(self.shape) if isinstance(self.shape, tuple | list) else ()
        if len(shape) != 2 or not all(isinstance(n, int | np.integer) and not isinstance(n, bool)
                                      and n >= MIN_CELLS for n in shape):
            raise ValueError(f"obstacle grid shape must be two integers >= {MIN_CELLS}, got "
                             f"{self.shape!r}")
        object.__setattr__(self, "shape", (int(shape[0]), int(shape[1])))
        if self.accuracy not in ACCURACIES:
            raise ValueError(f"accuracy must be one of {ACCURACIES}, got {self.accuracy!r}")
        for name in ("chunk_s", "tol", "window_s", "max_horizon_s"):
            object.__setattr__(self, name, positive_float(getattr(self, name), name))
        for name in ("s_min", "s_max"):
            object.__setattr__(self, name, finite_float(getattr(self, name), name))
        if not self.s_min < self.s_max:
            raise ValueError(f"s_min {self.s_min!r} must be below s_max {self.s_max!r}")
        if self.window_s < self.chunk_s:
            raise ValueError(f"window_s {self.window_s!r} is below chunk_s {self.chunk_s!r}")
        positive_int(self.edge_margin_cells, "edge_margin_cells")

    @property
    def ds(self) -> float:
        return (self.s_max - self.s_min) / (self.shape[0] - 1)

    def key(self) -> dict[str, Any]:
        """The settings that change the converged value (max_horizon_s only decides failure)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "max_horizon_s"}


@dataclass(frozen=True)
class ObstacleMeta:
    """What produced an obstacle table: the problem, the grid and solver settings, the horizon
    at convergence [s] and the solver (e.g. "hj_reachability 0.7.0")."""

    v_max: float  # the robot's speed [m/s]
    w_max: float  # its turn-rate limit [rad/s]
    radius: float  # the obstacle radius: hit when s < radius [m]
    config: ObstacleSolveConfig
    horizon_s: float
    solver: str
    format_version: int = OBSTACLE_FORMAT_VERSION

    @property
    def shape(self) -> tuple[int, int]:
        return self.config.shape

    def coordinate_vectors(self) -> tuple[np.ndarray, np.ndarray]:
        """The nodes along s (both ends) and phi (from -pi, no end point)."""
        (ns, nphi), c = self.shape, self.config
        return (np.linspace(c.s_min, c.s_max, ns),
                np.linspace(-math.pi, math.pi, nphi, endpoint=False))

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class ObstacleTable:
    """``values`` [ns, nphi] (float32, the only pytree leaf) and static ``meta``: jit-able."""

    values: Array
    meta: ObstacleMeta

    def tree_flatten(self) -> tuple[tuple[Array], ObstacleMeta]:
        return (self.values,), self.meta

    @classmethod
    def tree_unflatten(cls, meta: ObstacleMeta, children: tuple[Array, ...]) -> ObstacleTable:
        return cls(children[0], meta)


class WallDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """s' = -v cos(phi), phi' = w, |w| <= w_max maximising, a zero disturbance. hj.step compiles
    once per dynamics object: reuse one (:func:`solve_obstacle_value` keeps one per robot)."""

    def __init__(self, v_max: float, w_max: float) -> None:
        self.v_max, self.w_max = float(v_max), float(w_max)
        turn = hj.sets.Box(jnp.array([-self.w_max]), jnp.array([self.w_max]))
        super().__init__("max", "min", turn, hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state: Array, time: Array) -> Array:
        return jnp.array([-self.v_max * jnp.cos(state[1]), 0.0])

    def control_jacobian(self, state: Array, time: Array) -> Array:
        return jnp.array([[0.0], [1.0]])

    def disturbance_jacobian(self, state: Array, time: Array) -> Array:
        return jnp.zeros((2, 1))


_wall_dynamics = functools.lru_cache(maxsize=16)(WallDynamics)


def obstacle_grid(config: ObstacleSolveConfig) -> hj.Grid:
    """The (s, phi) grid: s with both ends, extrapolated linearly beyond them; phi periodic."""
    box = hj.sets.Box(np.array([config.s_min, -math.pi]), np.array([config.s_max, math.pi]))
    bcs = (hj.boundary_conditions.extrapolate, hj.boundary_conditions.periodic)
    return hj.Grid.from_lattice_parameters_and_boundary_conditions(box, config.shape, bcs)


def _edge_check(values: np.ndarray, config: ObstacleSolveConfig, what: str) -> None:
    m = config.edge_margin_cells
    if float(values[-m:].min()) <= 0.0:
        raise DomainError(f"the reachable tube {what}reaches within {m} cells ({m * config.ds:.3f}"
                          f" m) of s_max = {config.s_max} m; use a larger s_max")


def converge_tube(dynamics: hj.Dynamics, grid: hj.Grid, initial: Array,
                  config: ObstacleSolveConfig, *, what: str = "",
                  progress: bool = True) -> SolveResult:
    """Solve the backward reachable tube of a 2-D game (``dynamics`` on ``grid``, from
    ``initial``, the target's signed distance) in chunks of ``config.chunk_s`` until max |dV|
    has stayed below ``config.tol`` over ``config.window_s``; a tqdm bar on stderr if
    ``progress``. Axis 0 is a distance: the tube must stay ``edge_margin_cells`` from its upper
    end. ``what`` names the problem in errors. Raises DomainError or ConvergenceError (not
    converged by ``max_horizon_s``: non-finite values never converge)."""
    from tqdm import tqdm  # hj-reachability's bar needs it; we drive our own per chunk

    what = f"{what} " if what else ""
    settings = hj.SolverSettings.with_accuracy(
        config.accuracy, hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
    values = jnp.asarray(initial, jnp.float32)
    _edge_check(np.asarray(values), config, what)
    deltas: list[float] = []
    window = max(1, round(config.window_s / config.chunk_s))
    max_chunks = math.ceil(config.max_horizon_s / config.chunk_s)
    start = time.perf_counter()
    with tqdm(total=max_chunks, disable=not progress, unit="chunk", ascii=True,
              desc=f"HJ obstacle tube {config.shape[0]}x{config.shape[1]}") as bar:
        while not (len(deltas) >= window and max(deltas[-window:]) < config.tol):
            if len(deltas) >= max_chunks:
                raise ConvergenceError(
                    f"the obstacle value {what}did not converge within {config.max_horizon_s} "
                    f"s of horizon (last max |dV| = {deltas[-1]:.2e}, tolerance {config.tol})")
            k = len(deltas)  # backward in time, from -k chunks to -(k + 1) (no drift)
            new = hj.step(settings, dynamics, grid, -k * config.chunk_s, values,
                          -(k + 1) * config.chunk_s, progress_bar=False)
            deltas.append(float(jnp.max(jnp.abs(new - values))))
            values = new
            _edge_check(np.asarray(values), config, what)
            bar.update(1)
            bar.set_postfix(horizon_s=f"{len(deltas) * config.chunk_s:.2f}",
                            max_dV=f"{deltas[-1]:.1e}")
    return SolveResult(np.asarray(values, dtype=np.float32), round(len(deltas) * config.chunk_s, 9),
                       deltas, time.perf_counter() - start)


def _problem(profile: Profile, radius: float | None) -> tuple[float, float, float]:
    """(v_max, w_max, radius) of a :data:`Profile`; the radius defaults to a profile's d/2."""
    if isinstance(profile, tuple):
        if len(profile) != 2:
            raise ValueError(f"expected a robot profile or (v_max, w_max), got {profile!r}")
        v = number_in(profile[0], "v_max", limits.MIN_SPEED_MPS, limits.MAX_SPEED_MPS)
        w = number_in(profile[1], "w_max", limits.MIN_TURN_RATE_RADPS, limits.MAX_TURN_RATE_RADPS)
        if radius is None:
            raise ValueError("an obstacle radius is needed with (v_max, w_max)")
    else:
        p = profile if isinstance(profile, RobotProfile) else load_profile(profile)
        v, w = float(p.v_max), float(p.w_max)
        radius = pair_danger_radius(p, p) / 2 if radius is None else radius
    return v, w, positive_float(radius, "obstacle radius")


def solve_obstacle_value(profile: Profile = None, radius: float | None = None,
                         config: ObstacleSolveConfig | None = None, *,
                         progress: bool = True) -> ObstacleTable:
    """Solve the half-plane value of a robot (:data:`Profile`: a RobotProfile, a profile name
    or file, None for burger, or (v_max, w_max)) and an obstacle radius [m] (default: the
    profile's d/2) until it converges; no cache is touched. Raises ValueError (a radius not
    above s_min, a grid too large for memory), DomainError (the tube would come within the
    edge margin of s_max: checked before the solve) or ConvergenceError."""
    config = config or ObstacleSolveConfig()
    v, w, radius = _problem(profile, radius)
    what = f"for v_max={v:g}, w_max={w:g}, radius={radius:g}"
    ns, nphi = config.shape
    limits.check_memory(solve_memory_bytes((ns, nphi, 1)),
                        f"solving the obstacle value on a {ns}x{nphi} grid")
    if not config.s_min < radius:
        raise ValueError(f"obstacle radius {radius:g} must exceed s_min {config.s_min:g}")
    reach = radius + v / w + config.edge_margin_cells * config.ds
    if reach > config.s_max:
        raise DomainError(f"the reachable tube {what} reaches s = {reach:.3g} m with its edge "
                          f"margin, beyond s_max = {config.s_max} m; use a larger s_max")
    grid = obstacle_grid(config)
    result = converge_tube(_wall_dynamics(v, w), grid, grid.states[..., 0] - radius, config,
                           what=what, progress=progress)
    meta = ObstacleMeta(v, w, radius, config, result.horizon_s, solver_name())
    return ObstacleTable(jnp.asarray(result.values), meta)


@jax.jit
def obstacle_value(table: ObstacleTable, s: Array, phi: Array) -> Array:
    """V at distances ``s`` [m] and relative headings ``phi`` [rad] (any real, wrapped; in the
    table's float32) of broadcastable shapes -> their broadcast shape: bilinear in (s, phi),
    phi periodic. Beyond the grid's s range V(s) = V(s_edge) + (s - s_edge) (exact: V is shift
    invariant), so any distance works. V <= s - radius everywhere (it holds at the nodes, so
    for their convex combinations). NaN in, NaN out (the gather indices are clipped)."""
    c = table.meta.config
    ns, nphi = c.shape
    s, phi = jnp.broadcast_arrays(jnp.asarray(s, table.values.dtype),
                                  jnp.asarray(phi, table.values.dtype))
    sc = jnp.clip(s, c.s_min, c.s_max)
    fs = (sc - c.s_min) * ((ns - 1) / (c.s_max - c.s_min))
    fp = jnp.mod((phi + math.pi) * (nphi / (2 * math.pi)), nphi)
    i = jnp.clip(jnp.floor(fs), 0, ns - 2)
    j = jnp.clip(jnp.floor(fp), 0, nphi - 1)
    ws, wp = fs - i, fp - j
    i, j = i.astype(jnp.int32), j.astype(jnp.int32)
    j1 = jnp.where(j == nphi - 1, 0, j + 1)  # phi wraps: the node after the last is node 0

    def g(a: Array, b: Array) -> Array:
        return table.values.at[a, b].get(mode="clip")

    lo, hi = g(i, j) + wp * (g(i, j1) - g(i, j)), g(i + 1, j) + wp * (g(i + 1, j1) - g(i + 1, j))
    return lo + ws * (hi - lo) + (s - sc)


def save_obstacle_table(table: ObstacleTable, path: str | os.PathLike[str]) -> Path:
    """Write ``table`` to ``path`` atomically: a compressed ``.npz`` of ``values`` and ``meta``."""
    path, values = Path(path), np.asarray(table.values, dtype=np.float32)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, values=values, meta=np.array(table.meta.to_json()))

    atomic_write(path, write)
    return path


def _meta_from_json(text: str, where: str) -> ObstacleMeta:
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as err:
        raise TableError(f"{where}: metadata is not valid JSON ({err})") from None
    if not isinstance(raw, dict):
        raise TableError(f"{where}: metadata is not a JSON object")
    if raw.get("format_version") != OBSTACLE_FORMAT_VERSION:
        raise TableError(f"{where}: format version {raw.get('format_version')!r}, expected "
                         f"{OBSTACLE_FORMAT_VERSION}")
    for kind, got in ((ObstacleMeta, raw), (ObstacleSolveConfig, raw.get("config"))):
        fields = {f.name for f in dataclasses.fields(kind)}
        if not isinstance(got, dict) or set(got) != fields:
            have = set(got) if isinstance(got, dict) else set()
            raise TableError(f"{where}: metadata fields differ (missing {sorted(fields - have)},"
                             f" unknown {sorted(have - fields)})")
    for name in ("v_max", "w_max", "radius", "horizon_s"):
        x = raw[name]
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise TableError(f"{where}: metadata {name} is not a finite number: {x!r}")
    if not isinstance(raw["solver"], str):
        raise TableError(f"{where}: metadata solver is not text: {raw['solver']!r}")
    try:
        config = ObstacleSolveConfig(**raw["config"])
    except (TypeError, ValueError) as err:
        raise TableError(f"{where}: metadata config: {err}") from None
    meta = ObstacleMeta(float(raw["v_max"]), float(raw["w_max"]), float(raw["radius"]), config,
                        float(raw["horizon_s"]), raw["solver"])
    problem = obstacle_problem(meta)
    if problem:
        raise TableError(f"{where}: metadata {problem}")
    return meta


def obstacle_problem(meta: ObstacleMeta) -> str | None:
    """What makes ``meta`` impossible for a converged obstacle table, or None: speeds outside
    lrcam's limits, a radius or horizon <= 0, an s range not holding the tube's two edges."""
    for name, lo, hi in (("v_max", limits.MIN_SPEED_MPS, limits.MAX_SPEED_MPS),
                         ("w_max", limits.MIN_TURN_RATE_RADPS, limits.MAX_TURN_RATE_RADPS)):
        if not lo <= getattr(meta, name) <= hi:
            return f"{name} must be in [{lo:g}, {hi:g}], got {getattr(meta, name)!r}"
    for name in ("radius", "horizon_s"):
        if not getattr(meta, name) > 0:
            return f"{name} must be positive, got {getattr(meta, name)!r}"
    c = meta.config
    if not c.s_min < meta.radius:
        return f"s_min {c.s_min!r} must be below the radius {meta.radius!r}"
    reach = meta.radius + meta.v_max / meta.w_max
    if not reach < c.s_max:
        return (f"s_max {c.s_max!r} does not hold the tube (it reaches radius + v_max/w_max"
                f" = {reach:.4g} m)")
    return None


def _mismatches(meta: ObstacleMeta, expect: dict[str, Any]) -> list[str]:
    """What of ``expect`` (ObstacleMeta fields; ``config`` compared by its key) ``meta``
    does not match."""
    bad = matches(cast(Any, meta), {k: v for k, v in expect.items() if k != "config"})
    want = expect.get("config")
    if want is not None and meta.config.key() != want.key():
        bad.append(f"config={meta.config.key()} (expected {want.key()})")
    return bad


def _check_values(values: np.ndarray, meta: ObstacleMeta, where: str) -> None:
    """float32 of the meta's shape, finite, s - radius - v/w_max - slack <= V <= s - radius,
    and a robot heading straight at the wall losing at least half a turning radius (the bare
    distance is no safety value)."""
    if values.dtype != np.float32 or values.shape != meta.shape:
        raise TableError(f"{where}: values are {values.dtype} {values.shape}, expected float32 "
                         f"{meta.shape}")
    if not np.all(np.isfinite(values)):
        raise TableError(f"{where}: values contain NaN or infinity")
    s, phi = meta.coordinate_vectors()
    rho = meta.v_max / meta.w_max
    lost = (s[:, None] - meta.radius) - values
    if lost.min() < -1e-4:
        raise TableError(f"{where}: V exceeds the signed distance s - radius by "
                         f"{-lost.min():.3g} m, not a safety value table")
    if lost.max() > rho + LOWER_SLACK_M:
        raise TableError(f"{where}: V lies {lost.max():.3g} m below s - radius, more than the "
                         f"turning radius {rho:.3g} m that a full turn loses")
    head_on = lost[:, np.argmin(np.abs(phi))].min()
    if head_on < rho / 2:
        raise TableError(f"{where}: a robot heading straight at the wall loses only "
                         f"{head_on:.3g} m, not the turning radius {rho:.3g} m")


def read_obstacle_table(path: str | os.PathLike[str],
                        expect: dict[str, Any] | None = None) -> ObstacleTable:
    """Read and validate an obstacle table file (its arrays, format version, metadata types and
    physics :func:`obstacle_problem`, values :func:`_check_values`, and the ``expect``-ed
    ObstacleMeta fields): anything wrong is a one-line TableError (a ValueError) naming it."""
    path = Path(path)
    where = f"obstacle table {str(path)!r}"
    try:
        with np.load(path, allow_pickle=False) as z:
            if set(z.files) != {"values", "meta"}:
                raise TableError(f"{where}: expected arrays 'values' and 'meta', found "
                                 f"{sorted(z.files)}")
            meta_arr, values = z["meta"], z["values"]
    except FileNotFoundError:
        raise TableError(f"{where} does not exist") from None
    except TableError:
        raise
    except NPZ_READ_ERRORS as err:
        raise TableError(f"{where} is not a readable .npz file ({type(err).__name__}: "
                         f"{err})") from None
    if meta_arr.shape != () or meta_arr.dtype.kind != "U":
        raise TableError(f"{where}: 'meta' is not a JSON string")
    meta = _meta_from_json(str(meta_arr), where)
    _check_values(values, meta, where)
    bad = _mismatches(meta, expect or {})
    if bad:
        raise TableError(f"{where} was made with other parameters: {', '.join(bad)}")
    return ObstacleTable(jnp.asarray(values), meta)


def obstacle_cache_path(v_max: float, w_max: float, radius: float,
                        config: ObstacleSolveConfig) -> Path:
    """The cache file of a problem: a readable prefix and a hash of every parameter that
    changes the result, the file format and the solver's version."""
    key = {"v_max": v_max, "w_max": w_max, "radius": radius, **config.key(),
           "format_version": OBSTACLE_FORMAT_VERSION, "solver": solver_name()}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    ns, nphi = config.shape
    return cache_dir() / f"hj-obstacle-v{v_max:g}-w{w_max:g}-r{radius:g}-{ns}x{nphi}-{digest}.npz"


def _content_hash(table: ObstacleTable) -> str:
    h = hashlib.sha256(np.asarray(table.values, np.float32).tobytes())
    h.update(table.meta.to_json().encode())
    return h.hexdigest()


def _read_cached(path: Path, expect: dict[str, Any]) -> ObstacleTable:
    """A cache file's table, used only beside the content hash its solve recorded."""
    table = read_obstacle_table(path, expect)
    try:
        recorded: str | None = path.with_name(path.name + ".sha256").read_text().strip()
    except OSError:
        recorded = None
    if recorded != _content_hash(table):
        raise TableError(f"obstacle table {str(path)!r} has no matching recorded content hash "
                         "(it was not solved into this cache)")
    return table


def load_or_solve_obstacle(profile: Profile = None, radius: float | None = None,
                           config: ObstacleSolveConfig | None = None, *,
                           progress: bool = True) -> ObstacleTable:
    """The converged half-plane table of a robot (:data:`Profile`) and an obstacle radius [m]
    (default: the profile's d/2; needed with (v_max, w_max)): the shipped one for burger at
    0.15 m on the default grid, else the cached one, else solved (seconds; one solve per problem
    at a time) and cached. An unusable cache file (or shipped one) is a CacheWarning."""
    config = config or ObstacleSolveConfig()
    v, w, radius = _problem(profile, radius)
    expect = {"v_max": v, "w_max": w, "radius": radius, "config": config}
    p = SHIPPED_OBSTACLE_PROFILE
    if (math.isclose(v, p.v_max) and math.isclose(w, p.w_max)
            and math.isclose(radius, SHIPPED_OBSTACLE_RADIUS)
            and config.key() == ObstacleSolveConfig().key()):
        try:
            return read_obstacle_table(data_path(SHIPPED_OBSTACLE_FILE), expect)
        except TableError as err:
            warnings.warn(f"shipped {err}; using the cache instead", CacheWarning, stacklevel=2)
    path = obstacle_cache_path(v, w, radius, config)
    with waiting_lock(path.with_name(path.name + ".lock")):
        if path.exists():
            try:
                return _read_cached(path, expect)
            except TableError as err:
                warnings.warn(f"cached {err}; recomputing it", CacheWarning, stacklevel=2)
        table = solve_obstacle_value((v, w), radius, config, progress=progress)
        try:  # a folder that cannot be written loses no solve: the table is returned all the same
            save_obstacle_table(table, path)
            atomic_write_text(path.with_name(path.name + ".sha256"), _content_hash(table) + "\n")
        except OSError as err:
            warnings.warn(f"could not cache the obstacle table in {str(path)!r} "
                          f"({err.strerror or type(err).__name__}); it is kept in memory for "
                          "this run only", CacheWarning, stacklevel=2)
    return table
