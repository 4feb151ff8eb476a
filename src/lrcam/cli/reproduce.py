"""``lrcam reproduce``: every experiment of the paper in one command, through the public
``Plan``, ``QUICK`` and ``run`` of :mod:`lrcam.reproduce`.

``register(subparsers)`` adds the command; the handler raises ``ValueError`` (one line) for bad
input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from lrcam import checks
from lrcam.cli.common import add_cluster_args, check_output, cluster_jobs, positive_int, seed_value


def register(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="run the paper's experiments and write a report")
    p.add_argument("--out", required=True, help="folder for report.md, results.json, figures")
    p.add_argument("--quick", action="store_true",
                   help="every part with fewer episodes (8 trials x 2 repeats, the largest team "
                   "only, 1 adaptation iteration): a few minutes")
    p.add_argument("--only", help="comma-separated parts (fig2, fig3, table1, reward, history, "
                   "moderate, trajectories, training; default: all)")
    p.add_argument("--trials", type=positive_int, help="episodes per repeat (100)")
    p.add_argument("--repeats", type=positive_int, help="repeats per evaluation (5)")
    p.add_argument("--seed", type=seed_value, default=0,
                   help=f"evaluation seed, 0 .. {checks.MAX_SEED} (0)")
    p.add_argument("--adapt-iterations", type=positive_int,
                   help="lrcam adapt iterations for Table I (20)")
    p.add_argument("--training-logs", help="folder with the training runs' metrics.jsonl "
                   "(default: docs/results/training of the source checkout)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_cluster_args(p, "parts")
    p.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from lrcam import reproduce

    check_output(args.out, "--out", folder=True)
    out = Path(args.out)
    if args.training_logs and not Path(args.training_logs).is_dir():
        raise ValueError(f"--training-logs {args.training_logs!r} is not a folder")
    parts = tuple(p.strip() for p in (args.only or "").split(",") if p.strip())
    settings: dict[str, Any] = dict(reproduce.QUICK) if args.quick else {}
    for name in ("trials", "repeats", "adapt_iterations"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    plan = reproduce.Plan(seed=args.seed, parts=parts, **settings)
    from lrcam.reproduce.runner import PartsFailed

    try:
        with cluster_jobs(args) as map_jobs:
            report = reproduce.run(out, plan, progress=not args.quiet,
                                   training_logs=args.training_logs, command=_command(args),
                                   map_jobs=map_jobs)
    except PartsFailed as err:
        print(f"lrcam: error: {err}; the report of the others is {out / 'report.md'}",
              file=sys.stderr)
        return 1
    print(f"wrote {report}, {out / 'results.json'} and the figures in {out}")
    return 0


def _command(args: argparse.Namespace) -> str:
    words = ["lrcam reproduce", f"--out {args.out}"]
    if args.quick:
        words.append("--quick")
    for name in ("only", "trials", "repeats", "adapt_iterations", "training_logs"):
        v = getattr(args, name)
        if v is not None:
            words.append(f"--{name.replace('_', '-')} {v}")
    if args.seed:
        words.append(f"--seed {args.seed}")
    return " ".join(words)
