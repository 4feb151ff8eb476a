"""``lrcam scoreboard``: every policy on the fixed matrix of scenes (docs/scoreboard.md)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from lrcam.cli.common import (
    CliError,
    add_cluster_args,
    add_profile_args,
    check_output,
    cluster_jobs,
    policy_list,
    positive_int,
    seed_value,
    sim_config,
)

# --quick: the quick matrix (a row or two per family) at this many episodes per cell.
QUICK_TRIALS, QUICK_REPEATS = 4, 1


def register(sub: Any) -> None:
    p = sub.add_parser("scoreboard", help="every policy on a fixed matrix of scenes: tables, "
                       "heat map, results.json")
    p.add_argument("--out", required=True, help="folder for results.json, scoreboard.md, "
                   "success_heatmap.png and the saved cells (a rerun resumes)")
    p.add_argument("--quick", action="store_true", help=f"a row or two per scene family, "
                   f"{QUICK_TRIALS} x {QUICK_REPEATS} episodes per cell (a few minutes)")
    p.add_argument("--policies", help="comma-separated policy names (default: none, "
                   "hj-pairwise, hj-mip, hj-rule, orca, lrcam; lrcam-shield on request, the "
                   "same policy as lrcam for a checkpoint trained behind the shield)")
    p.add_argument("--checkpoint", help="lrcam / lrcam-shield: policy checkpoint (default: the "
                   "one shipped in the package)")
    p.add_argument("--trials", type=positive_int, help="episodes per repeat (100; quick: 4)")
    p.add_argument("--repeats", type=positive_int, help="repeats per cell (5; quick: 1)")
    p.add_argument("--seed", type=seed_value, default=0, help="evaluation seed (0)")
    p.add_argument("--rows", help="only the rows whose name contains one of these "
                   "comma-separated texts (e.g. 'random,mixed')")
    p.add_argument("--report-only", action="store_true", help="run nothing: write the reports "
                   "from the cells saved in --out (a partial board says which are missing)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_profile_args(p)
    add_cluster_args(p)
    p.set_defaults(func=cmd_scoreboard)


def _policies(text: str | None) -> list[str]:
    from lrcam.scoreboard import DEFAULT_POLICIES

    return list(DEFAULT_POLICIES) if text is None else policy_list(text)


def cmd_scoreboard(args: argparse.Namespace) -> int:
    from lrcam.scoreboard import Settings, rows, run_scoreboard

    out = Path(args.out)
    check_output(args.out, "--out", folder=True)
    policies = _policies(args.policies)
    matrix = rows(quick=args.quick)
    if args.rows:
        wanted = [w.strip() for w in args.rows.split(",") if w.strip()]
        unmatched = [w for w in wanted if not any(w in r.name for r in matrix)]
        if unmatched or not wanted:
            raise CliError(f"--rows: {(unmatched or [args.rows])[0]!r} matches no row of the "
                           f"matrix (rows: {', '.join(r.name for r in matrix)})")
        matrix = [r for r in matrix if any(w in r.name for w in wanted)]
    settings = Settings(
        trials=args.trials or (QUICK_TRIALS if args.quick else 100),
        repeats=args.repeats or (QUICK_REPEATS if args.quick else 5),
        seed=args.seed,
    )
    options = {}
    if args.checkpoint:
        options = {p: {"checkpoint": args.checkpoint} for p in policies
                   if p in ("lrcam", "lrcam-shield")}
        if not options:
            raise CliError("--checkpoint applies to lrcam or lrcam-shield, neither is in "
                           "--policies")
    if args.report_only:
        from lrcam.scoreboard.board import write_reports
        from lrcam.scoreboard.run import saved_cells

        if not (out / "cells").is_dir():
            raise CliError(f"--report-only: {args.out!r} holds no saved cells (no cells/ folder)")
        sim = sim_config(args)
        cells = saved_cells(out, matrix, policies, settings, sim)
        write_reports(out, matrix, policies, cells, settings, None, sim)
        print(f"wrote {out}/results.json, scoreboard.md, success_heatmap.png from "
              f"{len(cells)} of {len(matrix) * len(policies)} saved cells")
        return 0
    sim = sim_config(args)
    if sim.mixed_models:
        raise CliError(f"--profile {args.profile}: the scoreboard runs one robot model (its rows "
                       "may replace it), not a team of mixed models; its rows named "
                       "'burger,waffle_pi' run such a team (--rows burger,waffle_pi), and "
                       "lrcam evaluate --profile A,B runs any team with every policy")
    with cluster_jobs(args) as map_jobs:
        complete = run_scoreboard(out, matrix, policies, settings, sim,
                                  progress=not args.quiet, policy_options=options,
                                  map_jobs=map_jobs)
    state = "" if complete else " (partial: cells failed, see above; a rerun retries them)"
    print(f"wrote {out}/results.json, scoreboard.md, success_heatmap.png{state}")
    return 0 if complete else 1
