"""Solve the infinite-horizon backward reachable tube (BRT) of the relative Dubins game.

The game (the paper's section III-B and its relative Dubins dynamics), in the lrcam relative-state
convention of :mod:`lrcam.dynamics` (agent i at the origin facing +x, agent j at x_ij):

    px' = -v + v cos(th) + w_i py,   py' = v sin(th) - w_i px,   th' = w_j - w_i,

with |w_i| <= w_max_i, |w_j| <= w_max_j, both robots at their own v_max (for one profile, v_i =
v_j = v); the general form is px' = -v_i + v_j cos(th) + w_i py, py' = v_j sin(th) - w_i px. The
target (danger) set is sqrt(px^2 + py^2) <= d; agent i (the evader, hj-reachability's *control*)
maximises the value and agent j (the pursuer, the *disturbance*) minimises it. This is exactly
hj-reachability's ``Air3d`` system with the pair's speeds and turn rates
(:class:`~lrcam.reachability.pair.Pair`; its own defaults are 5 m/s and 1 rad/s, so they are
always passed explicitly here). Every function taking ``game`` takes a RobotProfile (the pair
(p, p)) or a Pair.

We solve for the *tube* (the Hamiltonian is clipped at 0 so the value never increases backwards in
time), not the set, and run the solver in chunks of horizon until it has converged instead of for a
fixed horizon: ``hj.solve`` keeps every time snapshot in memory, so chunking with ``hj.step`` also
keeps memory flat. A domain whose edge the tube reaches is refused: the solver's boundary condition
would then corrupt the value inside the box.
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

from lrcam.checks import positive_float, positive_int
from lrcam.config import RobotProfile
from lrcam.io import NPZ_READ_ERRORS, atomic_write
from lrcam.limits import check_memory
from lrcam.reachability.pair import Pair, unbounded_reason

Game = RobotProfile | Pair

ACCURACIES = ("low", "medium", "high", "very_high")
# The smallest grid we accept per axis: WENO5 needs a 3-cell stencil each side, and fewer cells
# cannot resolve a danger disc at all.
MIN_CELLS = 11
# Peak memory of a solve per grid point, beyond a fixed ~170 MB: measured as the growth of the
# peak resident memory over one chunk at 41^3, 81^3 and 121^3 on the CPU (~130 to 140 bytes a
# point: the grid's states, WENO5's upwind derivatives, the Runge-Kutta stages), rounded up.
SOLVE_BYTES_PER_POINT = 160
SOLVE_BASE_BYTES = 200 * 2**20


def solve_memory_bytes(shape: tuple[int, int, int]) -> int:
    """Estimated peak memory of solving a grid of ``shape`` [bytes]."""
    return SOLVE_BASE_BYTES + SOLVE_BYTES_PER_POINT * math.prod(shape)


class DomainError(ValueError):
    """The tube reaches the edge of the grid domain (or the domain cannot hold the danger disc)."""


class ConvergenceError(RuntimeError):
    """The value did not converge within ``max_horizon_s``."""


@dataclass(frozen=True)
class SolveConfig:
    """Grid, domain and solver settings of one value-function solve.

    Attributes:
        shape: grid points along (px, py, theta). theta is periodic with no end point
            (theta = -pi = +pi is index 0), px and py include both ends.
        extent: half-width of the square (px, py) domain [m]; the box is [-extent, extent]^2.
            1.5 m holds burger's tube (largest extent about 0.5 m) with a wide margin and still
            holds a w_max = 1 rad/s tube (about 0.87 m).
        accuracy: hj-reachability's ``SolverSettings.with_accuracy`` level ("very_high" = WENO5
            in space, 3rd-order TVD Runge-Kutta in time).
        chunk_s: horizon between two convergence checks [s].
        tol: convergence tolerance: max |V(t) - V(t - chunk_s)| over the grid [value units, m].
        window_s: the change must stay below ``tol`` over this much horizon to count as converged.
        max_horizon_s: give up (ConvergenceError) after this much horizon. Burger converges by about
            1.4 s; slower-turning robots take longer (w_max = 1 rad/s: about 2.7 s).
        edge_margin_cells: the tube (V <= 0) must stay this many cells away from the px/py edges.
            3 cells = the WENO5 stencil half-width, so no grid point inside the tube ever reads a
            boundary-condition pad.
    """

    shape: tuple[int, int, int] = (101, 101, 101)
    extent: float = 1.5
    accuracy: str = "very_high"
    chunk_s: float = 0.05
    tol: float = 1e-3
    window_s: float = 0.25
    max_horizon_s: float = 20.0
    edge_margin_cells: int = 3

    def __post_init__(self) -> None:
        shape = tuple(self.shape)
        if len(shape) != 3 or not all(isinstance(n, int | np.integer) for n in shape):
            raise ValueError(f"grid shape must be three integers, got {self.shape!r}")
        if min(shape) < MIN_CELLS:
            raise ValueError(
                f"grid shape {shape} is too coarse: at least {MIN_CELLS} points per axis"
            )
        object.__setattr__(self, "shape", tuple(int(n) for n in shape))
        if self.accuracy not in ACCURACIES:
            raise ValueError(f"accuracy must be one of {ACCURACIES}, got {self.accuracy!r}")
        for name in ("extent", "chunk_s", "tol", "window_s", "max_horizon_s"):
            positive_float(getattr(self, name), name)
        if self.window_s < self.chunk_s:
            raise ValueError(
                f"window_s ({self.window_s}) must be at least chunk_s ({self.chunk_s})"
            )
        positive_int(self.edge_margin_cells, "edge_margin_cells")

    @property
    def window_chunks(self) -> int:
        return max(1, round(self.window_s / self.chunk_s))

    @property
    def max_chunks(self) -> int:
        return math.ceil(self.max_horizon_s / self.chunk_s)

    @property
    def lo(self) -> tuple[float, float, float]:
        return (-self.extent, -self.extent, -math.pi)

    @property
    def hi(self) -> tuple[float, float, float]:
        return (self.extent, self.extent, math.pi)

    def key(self) -> dict[str, Any]:
        """The settings that change the converged value (max_horizon_s only decides failure)."""
        d = asdict(self)
        d.pop("max_horizon_s")
        d["shape"] = list(self.shape)
        return d


@dataclass
class SolveResult:
    """A converged value grid and how it was obtained."""

    values: np.ndarray  # float32 [nx, ny, ntheta]
    horizon_s: float  # backward horizon at convergence [s]
    deltas: list[float] = field(default_factory=list)  # max |dV| per chunk
    wall_s: float = 0.0


def make_grid(config: SolveConfig) -> hj.Grid:
    """hj-reachability grid of ``config``: (px, py) with end points, periodic theta without."""
    box = hj.sets.Box(np.array(config.lo), np.array(config.hi))
    return hj.Grid.from_lattice_parameters_and_boundary_conditions(
        box, config.shape, periodic_dims=2
    )


def make_dynamics(game: Game) -> hj.systems.Air3d:
    """Air3d with each robot at its profile's speed and turn-rate limit (never its defaults)."""
    pair = Pair.of(game)
    return hj.systems.Air3d(
        evader_speed=pair.evader.v_max,
        pursuer_speed=pair.pursuer.v_max,
        evader_max_turn_rate=pair.evader.w_max,
        pursuer_max_turn_rate=pair.pursuer.w_max,
    )


def _check_edges(values: np.ndarray, config: SolveConfig, pair: Pair, d: float) -> None:
    m = config.edge_margin_cells
    band = np.concatenate(
        [values[:m].ravel(), values[-m:].ravel(), values[:, :m].ravel(), values[:, -m:].ravel()]
    )
    if float(band.min()) <= 0.0:
        spacing = 2 * config.extent / (config.shape[0] - 1)
        raise DomainError(
            f"the reachable tube for {pair.describe()}, d={d} reaches "
            f"within {m} cells ({m * spacing:.3f} m) of the edge of the grid domain "
            f"|px|, |py| <= {config.extent} m; use a larger extent (--extent)"
        )


def _save_checkpoint(
    path: Path, values: np.ndarray, chunks: int, deltas: list[float], key: str
) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, values=values, chunks=chunks, deltas=np.asarray(deltas), key=key)

    atomic_write(path, write)


def _load_checkpoint(path: Path, key: str) -> tuple[np.ndarray, int, list[float]] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            return np.asarray(z["values"]), int(z["chunks"]), [float(x) for x in z["deltas"]]
    except NPZ_READ_ERRORS:
        return None


def _resume(
    checkpoint: Path | None, key: str, values: np.ndarray
) -> tuple[np.ndarray, int, list[float]]:
    """(values, chunks done, their max |dV|) saved in ``checkpoint`` if it holds this run, else
    a fresh start from ``values``."""
    if checkpoint is not None and checkpoint.exists():
        resumed = _load_checkpoint(checkpoint, key)
        if resumed is not None:
            return resumed
    return values, 0, []


def _run_key(pair: Pair, d: float, config: SolveConfig) -> str:
    """Everything a checkpoint must have been made with to be resumed (a self pair's key is the
    one it had before pair tables, so its checkpoints still resume)."""
    speeds = {k: v for k, v in pair.meta_fields().items() if v is not None}
    return json.dumps({**speeds, "d": d, **config.key()}, sort_keys=True)


def _chunk_step(
    pair: Pair, grid: hj.Grid, config: SolveConfig
) -> Callable[[jax.Array, int], jax.Array]:
    """``step(values, k)``: the value ``config.chunk_s`` further back in time after chunk k."""
    dynamics = make_dynamics(pair)
    settings = hj.SolverSettings.with_accuracy(
        config.accuracy, hamiltonian_postprocessor=hj.solver.backwards_reachable_tube
    )

    def step(values: jax.Array, k: int) -> jax.Array:
        # Backward in time: from -k*chunk to -(k+1)*chunk (computed from k, no drift).
        t0, t1 = -k * config.chunk_s, -(k + 1) * config.chunk_s
        return hj.step(settings, dynamics, grid, t0, values, t1, progress_bar=False)

    return step


def _converged(deltas: list[float], config: SolveConfig) -> bool:
    """max |dV| has stayed below the tolerance over the last ``window_s`` of horizon."""
    n = config.window_chunks
    return len(deltas) >= n and max(deltas[-n:]) < config.tol


def _progress_bar(config: SolveConfig, done: int, show: bool, expected: int) -> Any:
    """A bar over the chunks the solve is expected to take (:func:`solve_estimate`; it grows
    if the solve takes longer), so its time left is the estimate's, not max_horizon_s's."""
    from tqdm import tqdm  # hj-reachability needs it for its bar; we drive our own per chunk

    return tqdm(
        total=max(expected, done + 1),
        initial=done,
        disable=not show,
        unit="chunk",
        desc=f"HJ tube {config.shape[0]}x{config.shape[1]}x{config.shape[2]}",
        ascii=True,
    )


# The converged tube's largest extent grows with the turning radius r = v_max / w_max: measured
# d + 2.6 r for burger (r = 0.077 m: 0.50 m) and for w_max = 1 (r = 0.22 m: 0.87 m),
# docs/hj.md; for a pair, r is the larger of the two robots' radii. A domain that this estimate
# already overruns is refused before the solve.
TUBE_REACH_PER_TURNING_RADIUS = 2.6


# The solve's cost, measured here (2 cores, default XLA threads; docs/hj.md, "Pair tables"): one
# Runge-Kutta step of hj-reachability costs about SECONDS_PER_CELL_STEP per grid point (101^3
# burger: 621 steps in 119 s; waffle_pi: 0.19 s a step too), and hj.step takes CFL-limited steps
# (:func:`solver_time_step`). The tube converges by about CONVERGENCE_TURN_RAD / w of horizon
# plus the convergence window, w the slower-turning robot's limit (burger 1.15 s, waffle_pi
# 1.65 s, w_max = 1: 2.7 s); a pair of two different robots takes PAIR_HORIZON_FACTOR times
# longer (waffle_pi evader, burger pursuer: 3.65 s; the only mixed pair measured, so a rough
# figure). Measuring eps after the solve adds TABLE_OVERHEAD_S at 101^3 (scaled by the grid).
SECONDS_PER_CELL_STEP = 1.9e-7
CONVERGENCE_TURN_RAD = 2.5
PAIR_HORIZON_FACTOR = 2.25
TABLE_OVERHEAD_S = 10.0
SOLVE_WARN_S = 600.0


class SolveWarning(UserWarning):
    """A solve is expected to take long (the figure and why): said once per problem."""


_ANNOUNCED: set[tuple[Pair, tuple[int, int, int]]] = set()


def solver_time_step(game: Game, config: SolveConfig) -> float:
    """hj-reachability's time step on this grid [s]: CFL / max over the nodes of
    sum_k alpha_k / dx_k, with its Lax-Friedrichs coefficients for Air3d
    alpha = (|v_j cos th - v_i| + w_i |py|, |v_j sin th| + w_i |px|, w_i + w_j), largest at the
    box's corners (the CFL number is hj-reachability's default, 0.75)."""
    pair = Pair.of(game)
    vi, wi = pair.evader.v_max, pair.evader.w_max
    vj, wj = pair.pursuer.v_max, pair.pursuer.w_max
    nx, ny, nt = config.shape
    e = config.extent
    dx, dy, dth = 2 * e / (nx - 1), 2 * e / (ny - 1), 2 * math.pi / nt
    th = np.linspace(-math.pi, math.pi, nt, endpoint=False)
    rate = ((np.abs(vj * np.cos(th) - vi) + wi * e) / dx + (np.abs(vj * np.sin(th)) + wi * e) / dy
            + (wi + wj) / dth)
    return float(hj.SolverSettings().CFL_number / rate.max())


def solve_estimate(game: Game, config: SolveConfig) -> tuple[int, float]:
    """(solver steps, seconds here) expected for a solve and its eps: ceil(chunk / time step)
    steps per chunk (:func:`solver_time_step`), over the chunks of CONVERGENCE_TURN_RAD / w plus
    the window (w the slower turner's limit), at SECONDS_PER_CELL_STEP per grid point and step.
    Measured here at 101^3 (docs/hj.md, "Pair tables"): burger 123 s (estimate 132 s),
    waffle_pi 133 s (estimate 126 s)."""
    pair = Pair.of(game)
    cells = math.prod(config.shape)
    per_chunk = math.ceil(config.chunk_s / solver_time_step(pair, config) - 1e-9)
    steps = per_chunk * expected_chunks(pair, config)
    return steps, steps * cells * SECONDS_PER_CELL_STEP + TABLE_OVERHEAD_S * cells / 101**3


def expected_chunks(game: Game, config: SolveConfig) -> int:
    """The chunks a solve is expected to converge in (see :func:`solve_estimate`)."""
    pair = Pair.of(game)
    w = min(pair.evader.w_max, pair.pursuer.w_max)
    horizon = CONVERGENCE_TURN_RAD / w + config.window_s
    if not pair.is_self:
        horizon *= PAIR_HORIZON_FACTOR
    return math.ceil(horizon / config.chunk_s - 1e-9)


def tube_reach_m(game: Game, d: float) -> float:
    """The estimated largest extent of the converged tube [m] (see the constant above)."""
    return d + TUBE_REACH_PER_TURNING_RADIUS * Pair.of(game).turning_radius_m


def check_solvable(config: SolveConfig, game: Game | None = None,
                   d: float | None = None) -> None:
    """Refuse, before anything is allocated or solved, a grid that would not fit in memory and
    (given the problem) a pair whose tube is unbounded (a faster pursuer,
    :func:`~lrcam.reachability.pair.unbounded_reason`) or a domain the tube is estimated to
    overrun (:func:`tube_reach_m`; the exact test is the edge check after the solve), as a
    DomainError; ``--v-max 100`` was refused after 179 s. A solve expected to take longer than
    SOLVE_WARN_S is announced with a SolveWarning, once per problem."""
    nx, ny, nt = config.shape
    check_memory(solve_memory_bytes(config.shape), f"solving the value on a {nx}x{ny}x{nt} grid")
    if game is None:
        return
    pair = Pair.of(game)
    why = unbounded_reason(pair)
    if why is not None:
        raise DomainError(f"no value table for this pair: {why}")
    if d is not None and tube_reach_m(pair, d) > config.extent:
        raise DomainError(
            f"the reachable tube for {pair.describe()}, d={d} "
            f"reaches about {tube_reach_m(pair, d):.2f} m, beyond the grid domain |px|, "
            f"|py| <= {config.extent} m; use a larger extent (lrcam hj compute --extent)")
    if (pair, config.shape) not in _ANNOUNCED:
        steps, seconds = solve_estimate(pair, config)
        _ANNOUNCED.add((pair, config.shape))
        if seconds > SOLVE_WARN_S:
            warnings.warn(f"solving the value on a {nx}x{ny}x{nt} grid for {pair.describe()} "
                          f"is expected to take about {seconds / 60:.0f} min here "
                          f"(~{steps:,} solver steps); it is cached once solved",
                          SolveWarning, stacklevel=3)


def announce(game: Game, d: float, config: SolveConfig) -> str:
    """The line a solve prints to stderr before it starts: the problem and its estimate."""
    pair = Pair.of(game)
    steps, seconds = solve_estimate(pair, config)
    nx, ny, nt = config.shape
    return (f"lrcam: solving the HJ value for {pair.describe()}, d={d} on a {nx}x{ny}x{nt} "
            f"grid: about {_duration(seconds)} here (~{steps:,} solver steps, "
            f"~{expected_chunks(pair, config)} chunks of {config.chunk_s:g} s horizon)")


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def solve_value(
    game: Game,
    danger_radius: float,
    config: SolveConfig | None = None,
    *,
    progress: bool = True,
    checkpoint: Path | None = None,
    on_chunk: Callable[[float, float], None] | None = None,
) -> SolveResult:
    """Solve the BRT value until it converges. Blocking; with ``progress``, prints a line with
    the expected time (:func:`announce`) and then a tqdm bar to stderr.

    Args:
        game: the robot model both robots share (a RobotProfile), or a :class:`Pair`.
        danger_radius: d [m].
        config: grid and solver settings (defaults: :class:`SolveConfig`).
        progress: say the expected time, then show a progress bar (chunks over the expected
            number, horizon solved, last max |dV|).
        checkpoint: optional file to save the state after every chunk and resume from if it holds
            a run with the same parameters.
        on_chunk: optional callback ``(horizon_s, max_abs_delta)`` after each chunk.

    Raises:
        ValueError: the solve would need more memory than there is (:func:`solve_memory_bytes`),
            before anything is allocated.
        DomainError: the pair's tube is unbounded (a faster pursuer), or the tube comes within
            ``edge_margin_cells`` of the px/py edges.
        ConvergenceError: not converged within ``max_horizon_s``.
    """
    config = config or SolveConfig()
    d = positive_float(float(danger_radius), "danger radius")
    pair = Pair.of(game)
    check_solvable(config, pair, d)
    grid = make_grid(config)
    # At horizon 0 the value is the signed distance to the danger disc.
    values = np.asarray(jnp.linalg.norm(grid.states[..., :2], axis=-1) - d, dtype=np.float32)
    _check_edges(values, config, pair, d)
    key = _run_key(pair, d, config)
    values, chunks, deltas = _resume(checkpoint, key, values)
    step = _chunk_step(pair, grid, config)
    if progress:
        print(announce(pair, d, config), file=sys.stderr, flush=True)
    start = time.perf_counter()
    jvalues = jnp.asarray(values)
    with _progress_bar(config, chunks, progress, expected_chunks(pair, config)) as bar:
        while not _converged(deltas, config):
            if chunks >= config.max_chunks:
                raise ConvergenceError(
                    f"value did not converge within {config.max_horizon_s} s of horizon "
                    f"(last max |dV| = {deltas[-1]:.2e}, tolerance {config.tol})"
                )
            new = step(jvalues, chunks)
            delta = float(jnp.max(jnp.abs(new - jvalues)))
            jvalues = new
            chunks += 1
            deltas.append(delta)
            host = np.asarray(jvalues)
            _check_edges(host, config, pair, d)
            if checkpoint is not None:
                _save_checkpoint(checkpoint, host, chunks, deltas, key)
            if chunks >= bar.total:
                bar.total = chunks + 1  # slower than expected: the bar keeps a chunk ahead
            bar.update(1)
            bar.set_postfix(horizon_s=f"{chunks * config.chunk_s:.2f}", max_dV=f"{delta:.1e}")
            if on_chunk is not None:
                on_chunk(chunks * config.chunk_s, delta)
    values = np.asarray(jvalues, dtype=np.float32)
    if not np.all(np.isfinite(values)):
        raise ConvergenceError("the solver produced non-finite values")
    return SolveResult(values=values, horizon_s=round(chunks * config.chunk_s, 9), deltas=deltas,
                       wall_s=time.perf_counter() - start)
