"""``lrcam hj compute|query|plot``: the HJ safety value table of a robot profile (or of an ordered
pair, ``--pursuer``) and danger radius (shipped, cached or solved), its values at given states,
and its zero level set.

``register(subparsers)`` adds the ``hj`` command. Handlers raise ``ValueError`` (one line, naming
the bad value) for bad input.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from lrcam.cli.common import check_output, positive_float, positive_int

DEFAULT_GRID = 101
DEFAULT_EXTENT = 1.5


def _add_problem_args(p: argparse.ArgumentParser, table_file: bool) -> None:
    g = p.add_argument_group("problem (robot profile, danger radius, grid)")
    g.add_argument(
        "--profile",
        default=None,
        help="robot i's (the evader's): built-in name (burger, waffle_pi) or a TOML file "
        "(default: burger)",
    )
    g.add_argument(
        "--pursuer",
        default=None,
        help="robot j's profile, a built-in name or a TOML file (default: the same as "
        "--profile); the pair's danger radius is r_i + r_j + 0.09 m",
    )
    g.add_argument("--v-max", type=positive_float,
                   help="override robot i's forward speed [m/s]")
    g.add_argument("--w-max", type=positive_float,
                   help="override robot i's largest turn rate [rad/s]")
    g.add_argument(
        "--radius", type=positive_float, default=None,
        help="danger radius d [m] (default: the pair's, 0.3 for two burgers)",
    )
    g.add_argument(
        "--grid",
        type=positive_int,
        default=DEFAULT_GRID,
        help=f"grid points per axis (default {DEFAULT_GRID})",
    )
    g.add_argument(
        "--extent",
        type=positive_float,
        default=DEFAULT_EXTENT,
        help=f"half-width of the (px, py) domain [m] (default {DEFAULT_EXTENT})",
    )
    if table_file:
        g.add_argument(
            "--table",
            default=None,
            help="use this table file (from 'hj compute --out') instead of the "
            "shipped or cached one; any profile/radius flags given must match it",
        )


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``hj compute|query|plot`` to the main parser's subparsers."""
    hj = subparsers.add_parser("hj", help="HJ safety value function: compute, query, plot")
    sub = hj.add_subparsers(dest="hj_command", metavar="ACTION", required=True)

    p = sub.add_parser("compute", help="solve (or fetch from the cache) the value table")
    _add_problem_args(p, table_file=False)
    p.add_argument(
        "--out",
        default=None,
        help="also write the table to this .npz (default: only the user cache)",
    )
    p.add_argument(
        "--force", action="store_true", help="solve again even if the table is shipped or cached"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_hj)

    p = sub.add_parser("query", help="V and its gradient at relative states from a .npy file",
                       description="V and dV/d(px, py, theta) at each state. A state outside "
                       "the grid box is outside the tube (safe) and gets the signed distance "
                       "sqrt(px^2 + py^2) - d; positions beyond 1e6 m are refused.")
    _add_problem_args(p, table_file=True)
    p.add_argument(
        "--states",
        required=True,
        help="(M, 3) .npy of relative states (px, py, theta), agent i at the origin facing +x",
    )
    p.add_argument("--out", required=True, help="output .npz with value (M,) and grad (M, 3)")
    p.set_defaults(func=run_hj)

    p = sub.add_parser("plot", help="zero level set at theta slices and a 3-D view (PNG)")
    _add_problem_args(p, table_file=True)
    p.add_argument(
        "--thetas",
        default="0,45,90,135,180,-135,-90,-45",
        help="theta slices in degrees, comma separated (default: every 45)",
    )
    p.add_argument("--out", required=True, help="PNG file to write")
    p.set_defaults(func=run_hj)
    return hj


# ----------------------------------------------------------------------------------------------


def _pursuer(args: argparse.Namespace) -> Any:
    """``--pursuer``'s profile, or None."""
    from lrcam.config import load_profile

    if args.pursuer is None:
        return None
    try:
        return load_profile(args.pursuer)
    except ValueError as err:
        raise ValueError(f"--pursuer: {err}") from None


def _problem(args: argparse.Namespace) -> tuple[Any, float, Any]:
    """(the Pair, d, SolveConfig) the flags name."""
    from lrcam.config import load_profile
    from lrcam.reachability import Pair, SolveConfig

    pair = Pair.of(load_profile(args.profile, args.v_max, args.w_max), _pursuer(args))
    radius = pair.danger_radius if args.radius is None else args.radius
    config = SolveConfig(shape=(args.grid,) * 3, extent=args.extent)
    if radius >= args.extent:
        raise ValueError(f"danger radius {radius} m does not fit the domain extent {args.extent} m")
    return pair, radius, config


def _table(args: argparse.Namespace) -> Any:
    from lrcam import reachability

    if getattr(args, "table", None):
        profile = None
        if args.profile is not None or args.v_max is not None or args.w_max is not None:
            from lrcam.config import load_profile

            profile = load_profile(args.profile, args.v_max, args.w_max)
        return reachability.read_user_table(args.table, profile, args.radius, _pursuer(args))
    pair, radius, config = _problem(args)
    return reachability.load_table(pair, radius, config=config)


def _compute(args: argparse.Namespace) -> int:
    from lrcam import reachability

    check_output(args.out, "--out", ".npz")
    pair, radius, config = _problem(args)
    start = time.perf_counter()
    if args.force:
        table = reachability.compute_table(pair, radius, config, progress=not args.no_progress)
        path = reachability.cache_path(pair, radius, config)
        where = path if reachability.cache_table(table, path) else None
    else:
        table = reachability.load_table(pair, radius, config=config, progress=not args.no_progress)
        entry = reachability.shipped_entry(pair, radius, config)
        where = (
            reachability.shipped_path(entry)
            if entry is not None
            else reachability.cached_file(pair, radius, config)
        )
    wall = time.perf_counter() - start
    m = table.meta
    nx, ny, nt = m.shape
    speeds = f"v_max={m.v_max} m/s, w_max={m.w_max} rad/s"
    if m.pursuer_v_max is not None:
        speeds = (f"evader {speeds} against pursuer v_max={m.v_j} m/s, w_max={m.w_j} rad/s")
    print(
        f"value table for {speeds}, d={m.danger_radius} m, "
        f"grid {nx}x{ny}x{nt} over |px|,|py| <= {m.extent} m"
    )
    print(
        f"  converged at horizon {m.horizon_s:.2f} s; largest one-step drop at dt={m.eps_dt} s: "
        f"{m.max_drop:.4f}; filter eps {m.eps}"
    )
    print(f"  {where or 'not cached (the cache folder cannot be written)'}  ({wall:.1f} s)")
    if args.out:
        print(f"wrote {reachability.save_table(table, args.out)}")
    return 0


def _load_states(path: str) -> Any:
    import numpy as np

    from lrcam.io import NPZ_READ_ERRORS

    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"states file {path!r} does not exist") from None
    except NPZ_READ_ERRORS as err:
        raise ValueError(f"states file {path!r} is not a readable .npy file ({err})") from None
    if not isinstance(arr, np.ndarray):
        arr.close()
        raise ValueError(f"states file {path!r} is an .npz archive, expected one (M, 3) .npy array")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"states file {path!r} holds shape {arr.shape}, expected (M, 3)")
    from lrcam.reachability import check_states

    return check_states(arr, what=f"states in {path!r}")


def _query(args: argparse.Namespace) -> int:
    import numpy as np

    from lrcam import reachability
    from lrcam.io import atomic_write

    check_output(args.out, "--out", ".npz")
    states = _load_states(args.states)
    table = _table(args)
    value, grad = reachability.lookup(table, states)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, value=value.astype(np.float32), grad=grad.astype(np.float32))

    atomic_write(args.out, write)
    print(f"wrote {args.out} ({len(value)} states, {int((value <= 0).sum())} with V <= 0)")
    outside = int(reachability.outside_grid(table, states).sum())
    if outside:
        print(f"  {outside} states lie outside the table's grid (|px| or |py| > "
              f"{table.meta.extent:g} m): outside the tube, so safe; V there is the distance "
              f"minus d")
    return 0


def _thetas(text: str) -> list[float]:
    try:
        degs = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"--thetas must be comma-separated degrees, got {text!r}") from None
    if not degs or not all(math.isfinite(d) for d in degs):
        raise ValueError(f"--thetas must be comma-separated finite degrees, got {text!r}")
    return degs


def _plot(args: argparse.Namespace) -> int:
    check_output(args.out, "--out", ".png")
    degs = _thetas(args.thetas)
    table = _table(args)
    from lrcam.reachability.plot import plot_tube

    plot_tube(table, degs, args.out)
    print(f"wrote {args.out}")
    return 0


def run_hj(args: argparse.Namespace) -> int:
    """Handler of ``lrcam hj ...``."""
    action = {"compute": _compute, "query": _query, "plot": _plot}[args.hj_command]
    return action(args)
