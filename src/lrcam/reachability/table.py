"""ValueTable: the converged value grid, its geometry and provenance, and its ``.npz`` format.

A table is a JAX pytree whose only leaf is the value grid; the geometry and metadata are static
(hashable) auxiliary data, so a table can be passed straight into ``jax.jit``-compiled functions
and the grid geometry is folded into the compiled code as constants.

File format (version :data:`FORMAT_VERSION`): a compressed ``.npz`` read with
``allow_pickle=False`` holding exactly two arrays:

- ``values``: float32 ``[nx, ny, ntheta]``, V at the hj-reachability grid nodes (px and py with
  both end points, theta periodic without an end point: index 0 is theta = -pi = +pi);
- ``meta``: a 0-d unicode array holding a JSON object (:class:`TableMeta`'s fields). A table
  whose pursuer (robot j) differs from its evader (robot i) also holds ``pursuer_v_max`` and
  ``pursuer_w_max``; a self-pair table leaves them out, so files written before pair tables
  existed read unchanged (and keep their content hash).

Loading validates the format version, the field types, that every field is physically possible
(:func:`physical_problem`: positive speeds, periods and tolerances, eps the one-step drop rounded
up to 1 mm), the array shape and dtype, that every value is finite, that V <= 0 on the danger
disc and V <= the signed distance everywhere, and (when asked) that the parameters match.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam.io import NPZ_READ_ERRORS, atomic_write

FORMAT_VERSION = 1


class TableError(ValueError):
    """A table file is unreadable, corrupt, or made with other parameters. Names the file."""


@dataclass(frozen=True)
class TableMeta:
    """Everything that produced a value table, plus the filter margin computed from it.

    The first group of fields changes the value function (they form the cache key); ``horizon_s``
    and ``eps``/``max_drop`` are results stored for reference and for the filter.
    """

    v_max: float  # the evader's (robot i's) speed [m/s]; also the pursuer's unless given below
    w_max: float  # the evader's turn-rate limit [rad/s]; also the pursuer's unless given below
    danger_radius: float  # d [m]
    shape: tuple[int, int, int]  # (nx, ny, ntheta)
    extent: float  # px, py in [-extent, extent] [m]
    accuracy: str  # hj-reachability accuracy level
    tol: float  # convergence tolerance on max |dV| per chunk
    chunk_s: float  # horizon per convergence check [s]
    window_s: float  # convergence window [s]
    edge_margin_cells: int  # the tube kept this far from the px/py edges
    horizon_s: float  # backward horizon at convergence [s]
    max_drop: float  # largest one-step drop of V at dt = eps_dt over the checked states
    eps: float  # the filter margin at dt = eps_dt (see lrcam.reachability.filter)
    eps_dt: float  # control period eps was computed for [s]
    solver: str  # e.g. "hj_reachability 0.7.0"
    format_version: int = FORMAT_VERSION
    # The pursuer's (robot j's) limits where they differ from the evader's; None for a self pair
    # (a value equal to the evader's is stored as None: one representation per problem).
    pursuer_v_max: float | None = None
    pursuer_w_max: float | None = None

    def __post_init__(self) -> None:
        if self.pursuer_v_max is not None and self.pursuer_w_max is None:
            object.__setattr__(self, "pursuer_w_max", self.w_max)
        if self.pursuer_w_max is not None and self.pursuer_v_max is None:
            object.__setattr__(self, "pursuer_v_max", self.v_max)
        if self.pursuer_v_max == self.v_max and self.pursuer_w_max == self.w_max:
            object.__setattr__(self, "pursuer_v_max", None)
            object.__setattr__(self, "pursuer_w_max", None)

    # --- the pair ---------------------------------------------------------------------------
    @property
    def v_j(self) -> float:
        """The pursuer's (robot j's) speed [m/s]."""
        return self.v_max if self.pursuer_v_max is None else self.pursuer_v_max

    @property
    def w_j(self) -> float:
        """The pursuer's (robot j's) turn-rate limit [rad/s]."""
        return self.w_max if self.pursuer_w_max is None else self.pursuer_w_max

    # --- geometry ---------------------------------------------------------------------------
    @property
    def lo(self) -> tuple[float, float, float]:
        return (-self.extent, -self.extent, -math.pi)

    @property
    def spacing(self) -> tuple[float, float, float]:
        nx, ny, nt = self.shape
        return (2 * self.extent / (nx - 1), 2 * self.extent / (ny - 1), 2 * math.pi / nt)

    def coordinate_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, ny, nt = self.shape
        return (
            np.linspace(-self.extent, self.extent, nx),
            np.linspace(-self.extent, self.extent, ny),
            np.linspace(-math.pi, math.pi, nt, endpoint=False),
        )

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        d["shape"] = list(self.shape)
        for name in _PAIR_FIELDS:
            if d[name] is None:
                del d[name]  # a self pair: the file as before pair tables
        return json.dumps(d, sort_keys=True)


_PAIR_FIELDS = ("pursuer_v_max", "pursuer_w_max")  # present in a file only together
_FLOAT_FIELDS = (
    "v_max", "w_max", "danger_radius", "extent", "tol", "chunk_s", "window_s", "horizon_s",
    "max_drop", "eps", "eps_dt",
)  # fmt: skip


def _meta_from_json(text: str, where: str) -> TableMeta:
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as err:
        raise TableError(f"{where}: metadata is not valid JSON ({err})") from None
    if not isinstance(raw, dict):
        raise TableError(f"{where}: metadata is not a JSON object")
    version = raw.get("format_version")
    if version != FORMAT_VERSION:
        raise TableError(f"{where}: format version {version!r}, expected {FORMAT_VERSION}")
    fields = {f.name for f in dataclasses.fields(TableMeta)}
    if not any(name in raw for name in _PAIR_FIELDS):
        fields -= set(_PAIR_FIELDS)  # a self-pair table
    if set(raw) != fields:
        missing, extra = sorted(fields - set(raw)), sorted(set(raw) - fields)
        raise TableError(f"{where}: metadata fields differ (missing {missing}, unknown {extra})")
    for name in _FLOAT_FIELDS + tuple(n for n in _PAIR_FIELDS if n in raw):
        value = raw[name]
        if not (isinstance(value, int | float) and not isinstance(value, bool)):
            raise TableError(f"{where}: metadata {name} is not a number: {value!r}")
        if not math.isfinite(value):
            raise TableError(f"{where}: metadata {name} is not finite: {value!r}")
        raw[name] = float(value)
    shape = raw["shape"]
    if not (
        isinstance(shape, list) and len(shape) == 3 and all(type(n) is int and n > 1 for n in shape)
    ):
        raise TableError(f"{where}: metadata shape is not three integers > 1: {shape!r}")
    raw["shape"] = tuple(shape)
    for name in ("accuracy", "solver"):
        if not isinstance(raw[name], str):
            raise TableError(f"{where}: metadata {name} is not a string")
    if type(raw["edge_margin_cells"]) is not int:
        raise TableError(f"{where}: metadata edge_margin_cells is not an integer")
    meta = TableMeta(**raw)
    problem = physical_problem(meta)
    if problem:
        raise TableError(f"{where}: metadata {problem}")
    return meta


# One millimetre: eps is the largest one-step drop rounded up to it (filter.eps_from_drop).
_EPS_ROUNDING = 1e-3


def physical_problem(meta: TableMeta) -> str | None:
    """What makes ``meta`` impossible for a converged safety-value table (None if nothing).

    A table whose margin is not positive, or smaller than the one-step drop it was measured
    from, would let the filter act too late or never (a negative eps switches it off)."""
    for name in ("v_max", "w_max", "v_j", "w_j", "danger_radius", "extent", "tol", "chunk_s",
                 "window_s", "horizon_s", "eps_dt", "eps"):
        if not getattr(meta, name) > 0:
            return f"{name} must be positive, got {getattr(meta, name)!r}"
    if meta.extent <= meta.danger_radius:
        return (f"extent {meta.extent!r} must exceed the danger radius "
                f"{meta.danger_radius!r}")
    if meta.window_s < meta.chunk_s:
        return f"window_s {meta.window_s!r} is shorter than chunk_s {meta.chunk_s!r}"
    if meta.edge_margin_cells < 0:
        return f"edge_margin_cells must be >= 0, got {meta.edge_margin_cells!r}"
    if not 0 <= meta.max_drop <= meta.eps <= meta.max_drop + _EPS_ROUNDING + 1e-9:
        return (f"eps {meta.eps!r} is not the one-step drop max_drop {meta.max_drop!r} "
                f"rounded up to 1 mm")
    return None


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class ValueTable:
    """The value grid ``values`` [nx, ny, ntheta] (float32) and its static metadata ``meta``."""

    values: Array
    meta: TableMeta

    def tree_flatten(self) -> tuple[tuple[Array], TableMeta]:
        return (self.values,), self.meta

    @classmethod
    def tree_unflatten(cls, meta: TableMeta, children: tuple[Array, ...]) -> ValueTable:
        return cls(children[0], meta)

    @property
    def eps(self) -> float:
        """Filter margin for a control period of ``meta.eps_dt`` (10 Hz by default)."""
        return self.meta.eps


def matches(meta: TableMeta, expect: dict[str, Any]) -> list[str]:
    """Names (with both values) of the parameters in ``expect`` that ``meta`` does not match."""
    bad = []
    for name, want in expect.items():
        have = getattr(meta, name)
        if have is None or want is None:  # a pursuer field: None is a self-pair table
            ok = have is want
        elif isinstance(want, float) or isinstance(have, float):
            ok = math.isclose(float(have), float(want), rel_tol=1e-9, abs_tol=1e-12)
        else:
            ok = tuple(have) == tuple(want) if name == "shape" else have == want
        if not ok:
            bad.append(f"{name}={have!r} (expected {want!r})")
    return bad


def save_table(table: ValueTable, path: str | os.PathLike[str]) -> Path:
    """Write ``table`` to ``path`` atomically (:func:`lrcam.io.atomic_write`)."""
    path = Path(path)
    values = np.asarray(table.values, dtype=np.float32)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, values=values, meta=np.array(table.meta.to_json()))

    atomic_write(path, write)
    return path


def read_table(path: str | os.PathLike[str], expect: dict[str, Any] | None = None) -> ValueTable:
    """Read and validate a table file; raise :class:`TableError` (a ValueError) naming the file.

    ``expect`` maps :class:`TableMeta` field names to the values the caller needs (v_max, w_max,
    danger_radius, shape, ...); any mismatch is an error, never silently accepted.
    """
    path = Path(path)
    where = f"value table {str(path)!r}"
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            if names != {"values", "meta"}:
                raise TableError(
                    f"{where}: expected arrays 'values' and 'meta', found {sorted(names)}"
                )
            meta_arr = z["meta"]
            values = z["values"]
    except FileNotFoundError:
        raise TableError(f"{where} does not exist") from None
    except TableError:
        raise
    except NPZ_READ_ERRORS as err:
        raise TableError(
            f"{where} is not a readable .npz file ({type(err).__name__}: {err})"
        ) from None
    if meta_arr.shape != () or meta_arr.dtype.kind != "U":
        raise TableError(f"{where}: 'meta' is not a JSON string")
    meta = _meta_from_json(str(meta_arr), where)
    if values.dtype != np.float32 or values.shape != meta.shape:
        raise TableError(
            f"{where}: values are {values.dtype} {values.shape}, expected float32 {meta.shape}"
        )
    if not np.all(np.isfinite(values)):
        raise TableError(f"{where}: values contain NaN or infinity")
    cx, cy, _ = meta.coordinate_vectors()
    inside = np.hypot(cx[:, None], cy[None, :]) <= meta.danger_radius
    if np.any(values[inside] > 1e-6):
        raise TableError(f"{where}: V > 0 on the danger disc, not a safety value table")
    # V is a minimum over time of the signed distance, so never above the distance now.
    signed = np.hypot(cx[:, None], cy[None, :]) - meta.danger_radius
    if np.any(values > signed[:, :, None] + 1e-4):
        raise TableError(f"{where}: V exceeds the signed distance, not a safety value table")
    if expect:
        bad = matches(meta, expect)
        if bad:
            raise TableError(f"{where} was made with other parameters: {', '.join(bad)}")
    return ValueTable(jnp.asarray(values), meta)
