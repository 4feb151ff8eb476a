"""Where value tables come from: the shipped table, the per-user cache, or a fresh solve.

``load_table`` returns a table shipped in ``lrcam/data`` for the problems of :data:`SHIPPED`
(burger, d = 0.3 m; waffle_pi, d = 0.53 m; the mixed pair waffle_pi evader / burger pursuer,
d = 0.415 m; each 101^3 over [-1.5, 1.5]^2 m x periodic theta with the default solver settings,
checked against its recorded content hash). A problem is an ordered pair of robots
(:class:`~lrcam.reachability.pair.Pair`: the evader, robot i, and the pursuer, robot j; one
profile is the pair (p, p)). Any other problem is solved on first use and cached in

    $LRCAM_CACHE_DIR, else $XDG_CACHE_HOME/lrcam, else ~/.cache/lrcam

under a file name that carries a hash of every parameter that changes the result (v_max, w_max,
the pursuer's when they differ, d, grid shape, domain, solver accuracy, convergence tolerance
and window, edge margin, the file format and the hj-reachability version). A cache file that is
unreadable, corrupt or made with other parameters is recomputed with a warning, never used; a
broken file the *user* names (:func:`read_user_table`) is a ``ValueError`` naming the file. A
cache file is used only beside the content hash its solve recorded (``FILE.sha256``), and a
table that is not the package's own must also pass :mod:`lrcam.reachability.plausible`'s checks
(V against the signed distance, a known point of the tube, the one-step drop on a sample), or it
is not used. A cache folder that cannot be written never loses a finished solve: the table is
returned all the same, with a warning that it was not cached (:func:`cache_table`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass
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
)
from lrcam.io import atomic_write_text, data_path, waiting_lock
from lrcam.reachability.filter import eps_from_drop, max_one_step_drop
from lrcam.reachability.pair import Pair
from lrcam.reachability.plausible import check_plausible
from lrcam.reachability.solve import (
    Game,
    SolveConfig,
    SolveResult,
    check_solvable,
    solve_value,
)
from lrcam.reachability.table import (
    FORMAT_VERSION,
    TableError,
    TableMeta,
    ValueTable,
    matches,
    read_table,
    save_table,
)


@dataclass(frozen=True)
class Shipped:
    """A table in ``lrcam/data``: its file, its pair (built-in profile names, evader first), d
    and its :func:`content_hash` (checked when it is read)."""

    file: str
    evader: str
    pursuer: str
    danger_radius: float
    sha256: str

    @property
    def pair(self) -> Pair:
        return Pair(PROFILES[self.evader], PROFILES[self.pursuer])


# burger vs waffle_pi (the pursuer faster) has no finite tube (lrcam.reachability.pair), so it
# does not ship; its reverse does. How they were made: docs/hj.md, "Pair tables".
SHIPPED: tuple[Shipped, ...] = (
    Shipped("hj_burger_d0.3_101.npz", "burger", "burger", DANGER_RADIUS_M,
            "6f4b5a34f8ff92e6d97d850df3615a17c0865938a5e8bc779ac31adc30d77709"),
    Shipped("hj_waffle_pi_d0.53_101.npz", "waffle_pi", "waffle_pi", 0.53,
            "a374ecb73359c90f12c9af246658c9127813a68ff44ea2562d4b325369ed1cfd"),
    Shipped("hj_waffle_pi_vs_burger_d0.415_101.npz", "waffle_pi", "burger", 0.415,
            "fea460695baf1dd4a788a8cf6fdb119d4e17870acae38383f646d9faab915ed0"),
)
SHIPPED_FILE = SHIPPED[0].file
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


def expected_meta(game: Game, danger_radius: float, config: SolveConfig) -> dict[str, Any]:
    """The TableMeta fields a table for this problem must have (``game``: a profile, the pair
    (p, p), or a Pair; the pursuer's fields are None for a self pair)."""
    return {
        **Pair.of(game).meta_fields(),
        "danger_radius": float(danger_radius),
        "shape": tuple(config.shape),
        "extent": float(config.extent),
        "accuracy": config.accuracy,
        "tol": float(config.tol),
        "chunk_s": float(config.chunk_s),
        "window_s": float(config.window_s),
        "edge_margin_cells": config.edge_margin_cells,
    }


def cache_path(game: Game, danger_radius: float, config: SolveConfig) -> Path:
    """Cache file for a problem: readable prefix plus a hash of every result-changing parameter
    (a self pair's name and hash are those it had before pair tables)."""
    pair = Pair.of(game)
    key = {k: v for k, v in expected_meta(pair, danger_radius, config).items() if v is not None}
    key["shape"] = list(config.shape)
    key["format_version"] = FORMAT_VERSION
    key["solver"] = solver_name()
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    nx, ny, nt = config.shape
    e, p = pair.evader, pair.pursuer
    vs = "" if pair.is_self else f"-vs-v{p.v_max:g}-w{p.w_max:g}"
    name = f"hj-v{e.v_max:g}-w{e.w_max:g}{vs}-d{danger_radius:g}-{nx}x{ny}x{nt}-{digest}.npz"
    return cache_dir() / name


def shipped_entry(game: Game, danger_radius: float, config: SolveConfig) -> Shipped | None:
    """The shipped table of this problem, or None (speeds and d compared to 1e-9)."""
    if config.key() != SHIPPED_CONFIG.key():
        return None
    want = Pair.of(game)
    for entry in SHIPPED:
        have = entry.pair
        if (all(math.isclose(have_v, want_v) for have_v, want_v in zip(
                _speeds(have), _speeds(want), strict=True))
                and math.isclose(danger_radius, entry.danger_radius)):
            return entry
    return None


def _speeds(pair: Pair) -> tuple[float, float, float, float]:
    return (pair.evader.v_max, pair.evader.w_max, pair.pursuer.v_max, pair.pursuer.w_max)


def shipped_path(entry: Shipped | None = None) -> Path:
    """The file of a shipped table (default: burger's, the default problem)."""
    return data_path((entry or SHIPPED[0]).file)


def table_from_result(
    result: SolveResult,
    game: Game,
    danger_radius: float,
    config: SolveConfig,
    dt: float = DT_S,
) -> ValueTable:
    """Wrap a converged solve into a table and measure its filter margin eps at period dt."""
    pair = Pair.of(game)
    fields = expected_meta(pair, danger_radius, config)
    meta = TableMeta(
        **fields,
        horizon_s=round(float(result.horizon_s), 9),
        max_drop=0.0,
        eps=0.0,
        eps_dt=float(dt),
        solver=solver_name(),
    )
    table = ValueTable(jnp.asarray(result.values), meta)
    drop = max_one_step_drop(table, pair.evader, dt)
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
    profile: Game,
    danger_radius: float | None = None,
    config: SolveConfig | None = None,
    *,
    pursuer: RobotProfile | None = None,
    progress: bool = True,
) -> ValueTable:
    """Solve (blocking, minutes for 101^3) and return the table; does not touch the cache.

    ``profile`` is robot i's (the evader; or a Pair), ``pursuer`` robot j's (default: the
    same), ``danger_radius`` d (default: the pair's ``pair_danger_radius``)."""
    pair = Pair.of(profile, pursuer)
    d = pair.danger_radius if danger_radius is None else danger_radius
    config = config or SolveConfig()
    result = solve_value(pair, d, config, progress=progress)
    return table_from_result(result, pair, d, config)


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


def is_shipped(game: Game, danger_radius: float, config: SolveConfig) -> bool:
    """Whether this problem's table ships in the package (:data:`SHIPPED`)."""
    return shipped_entry(game, danger_radius, config) is not None


_LOADED: dict[tuple[str, int, int], tuple[ValueTable, str]] = {}


def _read_memo(path: Path, expect: dict[str, Any], shipped: Shipped | None = None) -> ValueTable:
    """read_table, remembered per (file, mtime, size) with its content hash, so repeated loads
    cost nothing; a shipped file must have the content hash :data:`SHIPPED` records, a cache
    file must sit beside its recorded content hash (checked on every load) and be a plausible
    safety value (:mod:`.plausible`)."""
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _LOADED:
        table = read_table(path, expect)
        if shipped is None:
            check_plausible(table, repr(str(path)))
        _LOADED[key] = (table, content_hash(table))
    table, digest = _LOADED[key]
    if matches(table.meta, expect):
        raise TableError(f"value table {str(path)!r} was made with other parameters")
    if shipped is None:
        _check_hash(digest, path)
    elif digest != shipped.sha256:
        raise TableError(f"value table {str(path)!r} does not match the content hash lrcam "
                         "ships it with")
    return table


def load_table(
    profile: RobotProfile | Pair | str | None = None,
    danger_radius: float | None = None,
    grid: int | tuple[int, int, int] = 101,
    *,
    extent: float = 1.5,
    config: SolveConfig | None = None,
    progress: bool = True,
    pursuer: RobotProfile | str | None = None,
) -> ValueTable:
    """The converged value table of an ordered pair of robots and a danger radius.

    Args:
        profile: robot i's (the evader's): a RobotProfile, a built-in profile name or a TOML
            file (default: burger); or a :class:`Pair`.
        danger_radius: d [m] (default: the pair's ``pair_danger_radius``).
        grid: points per axis (or a shape (nx, ny, ntheta)).
        extent: half-width of the (px, py) domain [m].
        config: full solver settings; overrides ``grid`` and ``extent``.
        progress: say the expected time and show the solver's progress bar when a solve is
            needed.
        pursuer: robot j's profile (or name, or TOML file); default: robot i's own.

    Returns the shipped table for a :data:`SHIPPED` problem, else the cached one, else solves
    (minutes for 101^3, about 30 s for 51^3), caches atomically and returns it. A pair whose
    pursuer is faster than its evader has no finite tube: DomainError, before any solve.
    """
    if profile is None or isinstance(profile, str):
        profile = load_profile(profile)
    if isinstance(pursuer, str):
        pursuer = load_profile(pursuer)
    pair = Pair.of(profile, pursuer)
    d = pair.danger_radius if danger_radius is None else danger_radius
    d = positive_float(float(d), "danger radius")
    config = _config(grid, extent, config)
    expect = expected_meta(pair, d, config)
    entry = shipped_entry(pair, d, config)
    if entry is not None:
        try:
            return _read_memo(shipped_path(entry), expect, shipped=entry)
        except (TableError, OSError) as err:
            # A broken install: fall back to the cache rather than fail, but say so.
            warnings.warn(f"shipped {err}; using the cache instead", CacheWarning, stacklevel=2)
    path = cache_path(pair, d, config)
    # One solve per problem at a time: a second process asking meanwhile waits for the first
    # and reads its table (both solved the whole problem before).
    check_solvable(config, pair, d)
    with waiting_lock(path.with_name(path.name + ".lock")):
        if path.exists():
            try:
                return _read_memo(path, expect)
            except (TableError, OSError) as err:
                warnings.warn(f"cached {err}; recomputing it", CacheWarning, stacklevel=2)
        table = compute_table(pair, d, config, progress=progress)
        cache_table(table, path)
    return table


def load_pair_table(
    evader: RobotProfile | str, pursuer: RobotProfile | str, grid: int = 101
) -> ValueTable:
    """The table robot i (``evader``) reads against robot j (``pursuer``), at their d_ij:
    :func:`load_table` with the defaults (shipped for the built-in profiles, except where the
    pursuer is faster: a DomainError, that pair has no finite tube)."""
    return load_table(evader, None, grid, pursuer=pursuer)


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


def cached_file(game: Game, danger_radius: float, config: SolveConfig) -> Path | None:
    """The cache file of this problem if it holds a valid table for it, else None."""
    path = cache_path(game, danger_radius, config)
    try:
        _read_memo(path, expected_meta(game, danger_radius, config))
    except (TableError, OSError):
        return None
    return path


def read_user_table(
    path: str | os.PathLike[str],
    profile: RobotProfile | None = None,
    danger_radius: float | None = None,
    pursuer: RobotProfile | None = None,
) -> ValueTable:
    """A table file the user named: any problem is a ValueError naming the file.

    With ``profile`` / ``danger_radius`` given, the file must have been made for them: for the
    pair (profile, pursuer), ``pursuer`` defaulting to ``profile`` (a self-pair table). With
    only ``pursuer`` given, only the pursuer is checked.
    """
    expect: dict[str, Any] = {}
    if profile is not None:
        expect.update(Pair.of(profile, pursuer).meta_fields())
    elif pursuer is not None:
        expect.update(v_j=float(pursuer.v_max), w_j=float(pursuer.w_max))
    if danger_radius is not None:
        expect["danger_radius"] = float(danger_radius)
    return check_plausible(read_table(path, expect), repr(str(path)))
