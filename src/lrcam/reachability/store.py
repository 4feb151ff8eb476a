"""Where value tables come from: the shipped table, the per-user cache, or a fresh solve.

``load_table`` returns the table shipped in ``lrcam/data`` for the default problem (burger,
d = 0.3 m, 101^3 over [-1.5, 1.5]^2 m x periodic theta, the default solver settings). Any other
problem is solved on first use and cached in

    $LRCAM_CACHE_DIR, else $XDG_CACHE_HOME/lrcam, else ~/.cache/lrcam

under a file name that carries a hash of every parameter that changes the result (v_max, w_max,
d, grid shape, domain, solver accuracy, convergence tolerance and window, edge margin, the file
format and the hj-reachability version). A cache file that is unreadable, corrupt or made with
other parameters is recomputed with a warning, never used; a broken file the *user* names
(:func:`read_user_table`) is a ``ValueError`` naming the file. A cache file is used only
beside the content hash its solve recorded (``FILE.sha256``), and a table that is not the
package's own must also pass :mod:`lrcam.reachability.plausible`'s checks (V against the signed
distance, a known point of the tube, the one-step drop on a sample), or it is not used. A
cache folder that cannot be written never loses a finished solve: the table is returned all
the same, with a warning that it was not cached (:func:`cache_table`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

import hj_reachability as hj
import jax.numpy as jnp
import numpy as np

from lrcam.checks import positive_float
from lrcam.config import (
    DANGER_RADIUS_M,
    DT_S,
    PROFILES,
    RobotProfile,
    load_profile,
    pair_danger_radius,
)
from lrcam.io import atomic_write_text, data_path, waiting_lock
from lrcam.reachability.filter import eps_from_drop, max_one_step_drop
from lrcam.reachability.plausible import check_plausible
from lrcam.reachability.solve import SolveConfig, SolveResult, check_solvable, solve_value
from lrcam.reachability.table import (
    FORMAT_VERSION,
    TableError,
    TableMeta,
    ValueTable,
    matches,
    read_table,
    save_table,
)

SHIPPED_FILE = "hj_burger_d0.3_101.npz"
SHIPPED_PROFILE = PROFILES["burger"]
SHIPPED_RADIUS = DANGER_RADIUS_M
SHIPPED_CONFIG = SolveConfig()


class CacheWarning(UserWarning):
    """A cached table was unusable and is being recomputed, or a new one could not be cached."""


def solver_name() -> str:
    return f"hj_reachability {hj.__version__}"


def cache_dir() -> Path:
    """The per-user cache folder ($LRCAM_CACHE_DIR, $XDG_CACHE_HOME/lrcam or ~/.cache/lrcam)."""
    if os.environ.get("LRCAM_CACHE_DIR"):
        return Path(os.environ["LRCAM_CACHE_DIR"]).expanduser()
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "lrcam"
    return Path.home() / ".cache" / "lrcam"


def expected_meta(
    profile: RobotProfile, danger_radius: float, config: SolveConfig
) -> dict[str, Any]:
    """The TableMeta fields a table for this problem must have."""
    return {
        "v_max": float(profile.v_max),
        "w_max": float(profile.w_max),
        "danger_radius": float(danger_radius),
        "shape": tuple(config.shape),
        "extent": float(config.extent),
        "accuracy": config.accuracy,
        "tol": float(config.tol),
        "chunk_s": float(config.chunk_s),
        "window_s": float(config.window_s),
        "edge_margin_cells": config.edge_margin_cells,
    }


def cache_path(profile: RobotProfile, danger_radius: float, config: SolveConfig) -> Path:
    """Cache file for a problem: readable prefix plus a hash of every result-changing parameter."""
    key = expected_meta(profile, danger_radius, config)
    key["shape"] = list(config.shape)
    key["format_version"] = FORMAT_VERSION
    key["solver"] = solver_name()
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    nx, ny, nt = config.shape
    name = (
        f"hj-v{profile.v_max:g}-w{profile.w_max:g}-d{danger_radius:g}-{nx}x{ny}x{nt}-{digest}.npz"
    )
    return cache_dir() / name


def shipped_path() -> Path:
    return data_path(SHIPPED_FILE)


def table_from_result(
    result: SolveResult,
    profile: RobotProfile,
    danger_radius: float,
    config: SolveConfig,
    dt: float = DT_S,
) -> ValueTable:
    """Wrap a converged solve into a table and measure its filter margin eps at period dt."""
    fields = expected_meta(profile, danger_radius, config)
    meta = TableMeta(
        **fields,
        horizon_s=round(float(result.horizon_s), 9),
        max_drop=0.0,
        eps=0.0,
        eps_dt=float(dt),
        solver=solver_name(),
    )
    table = ValueTable(jnp.asarray(result.values), meta)
    drop = max_one_step_drop(table, profile, dt)
    meta = TableMeta(
        **fields,
        horizon_s=round(float(result.horizon_s), 9),
        max_drop=float(drop),
        eps=eps_from_drop(drop),
        eps_dt=float(dt),
        solver=solver_name(),
    )
    return ValueTable(table.values, meta)


def compute_table(
    profile: RobotProfile,
    danger_radius: float = DANGER_RADIUS_M,
    config: SolveConfig | None = None,
    *,
    progress: bool = True,
) -> ValueTable:
    """Solve (blocking, minutes for 101^3) and return the table; does not touch the cache."""
    config = config or SolveConfig()
    result = solve_value(profile, danger_radius, config, progress=progress)
    return table_from_result(result, profile, danger_radius, config)


def _config(
    grid: int | tuple[int, int, int], extent: float, config: SolveConfig | None
) -> SolveConfig:
    if config is not None:
        return config
    if isinstance(grid, int):
        if isinstance(grid, bool):
            raise ValueError(f"grid must be an integer, got {grid!r}")
        shape = (grid, grid, grid)
    else:
        shape = tuple(grid)  # type: ignore[assignment]
    return SolveConfig(shape=shape, extent=extent)


def is_shipped(profile: RobotProfile, danger_radius: float, config: SolveConfig) -> bool:
    """Whether this problem is the one whose table ships in the package."""
    return (
        math.isclose(profile.v_max, SHIPPED_PROFILE.v_max)
        and math.isclose(profile.w_max, SHIPPED_PROFILE.w_max)
        and math.isclose(danger_radius, SHIPPED_RADIUS)
        and config.key() == SHIPPED_CONFIG.key()
    )


_LOADED: dict[tuple[str, int, int], tuple[ValueTable, str]] = {}


def _read_memo(path: Path, expect: dict[str, Any], shipped: bool = False) -> ValueTable:
    """read_table, remembered per (file, mtime, size) with its content hash, so repeated loads
    cost nothing; a cache file must also sit beside its recorded content hash (checked on
    every load) and be a plausible safety value (:mod:`.plausible`)."""
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _LOADED:
        table = read_table(path, expect)
        if not shipped:
            check_plausible(table, repr(str(path)))
        _LOADED[key] = (table, content_hash(table))
    table, digest = _LOADED[key]
    if matches(table.meta, expect):
        raise TableError(f"value table {str(path)!r} was made with other parameters")
    if not shipped:
        _check_hash(digest, path)
    return table


def load_table(
    profile: RobotProfile | str | None = None,
    danger_radius: float | None = None,
    grid: int | tuple[int, int, int] = 101,
    *,
    extent: float = 1.5,
    config: SolveConfig | None = None,
    progress: bool = True,
) -> ValueTable:
    """The converged value table for a robot profile and danger radius.

    Args:
        profile: a RobotProfile, a built-in profile name or a TOML file (default: burger).
        danger_radius: d [m] (default: the profile's own pair, ``pair_danger_radius``).
        grid: points per axis (or a shape (nx, ny, ntheta)).
        extent: half-width of the (px, py) domain [m].
        config: full solver settings; overrides ``grid`` and ``extent``.
        progress: show the solver's progress bar when a solve is needed.

    Returns the shipped table for the default problem, else the cached one, else solves (minutes
    for 101^3, about 30 s for 51^3), caches atomically and returns it.
    """
    if profile is None or isinstance(profile, str):
        profile = load_profile(profile)
    if danger_radius is None:
        danger_radius = pair_danger_radius(profile, profile)
    d = positive_float(float(danger_radius), "danger radius")
    config = _config(grid, extent, config)
    expect = expected_meta(profile, d, config)
    if is_shipped(profile, d, config):
        path = shipped_path()
        try:
            return _read_memo(path, expect, shipped=True)
        except (TableError, OSError) as err:
            # A broken install: fall back to the cache rather than fail, but say so.
            warnings.warn(f"shipped {err}; using the cache instead", CacheWarning, stacklevel=2)
    path = cache_path(profile, d, config)
    # One solve per problem at a time: a second process asking meanwhile waits for the first
    # and reads its table (both solved the whole problem before).
    check_solvable(config, profile, d)
    with waiting_lock(path.with_name(path.name + ".lock")):
        if path.exists():
            try:
                return _read_memo(path, expect)
            except (TableError, OSError) as err:
                warnings.warn(f"cached {err}; recomputing it", CacheWarning, stacklevel=2)
        table = compute_table(profile, d, config, progress=progress)
        cache_table(table, path)
    return table


def content_hash(table: ValueTable) -> str:
    """sha256 of a table's values and metadata: what its cache file's ``.sha256`` beside it
    records when lrcam solved it."""
    h = hashlib.sha256(np.asarray(table.values, np.float32).tobytes())
    h.update(table.meta.to_json().encode())
    return h.hexdigest()


def _hash_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _check_hash(digest: str, path: Path) -> None:
    """A cache file is used only with the content hash its solve recorded beside it: one put
    there by anything else (another tool, an older lrcam, a hand) is recomputed."""
    try:
        recorded = _hash_path(path).read_text().strip()
    except OSError:
        recorded = None
    if recorded != digest:
        why = ("has no recorded content hash" if recorded is None
               else "does not match its recorded content hash")
        raise TableError(f"value table {str(path)!r} {why} (it was not solved into this cache)")


def cache_table(table: ValueTable, path: Path) -> bool:
    """Write a freshly solved table to its cache file, and its :func:`content_hash` beside it;
    if that fails (a folder that cannot be created or written, a full disk), warn once
    (CacheWarning, one line naming the file and the reason) and return False: the caller keeps
    the table in memory and goes on."""
    try:
        save_table(table, path)
        atomic_write_text(_hash_path(path), content_hash(table) + "\n")
    except OSError as err:
        reason = err.strerror or type(err).__name__
        warnings.warn(f"could not cache the value table in {str(path)!r} ({reason}); it is kept "
                      "in memory for this run only", CacheWarning, stacklevel=2)
        return False
    return True


def cached_file(profile: RobotProfile, danger_radius: float, config: SolveConfig) -> Path | None:
    """The cache file of this problem if it holds a valid table for it, else None."""
    path = cache_path(profile, danger_radius, config)
    try:
        _read_memo(path, expected_meta(profile, danger_radius, config))
    except (TableError, OSError):
        return None
    return path


def read_user_table(
    path: str | os.PathLike[str],
    profile: RobotProfile | None = None,
    danger_radius: float | None = None,
) -> ValueTable:
    """A table file the user named: any problem is a ValueError naming the file.

    With ``profile`` / ``danger_radius`` given, the file must have been made for them.
    """
    expect: dict[str, Any] = {}
    if profile is not None:
        expect.update(v_max=float(profile.v_max), w_max=float(profile.w_max))
    if danger_radius is not None:
        expect["danger_radius"] = float(danger_radius)
    return check_plausible(read_table(path, expect), repr(str(path)))
