"""``lrcam sweep``: one training run per seed and ``--set`` combination on Ray Tune, resumable,
with a summary of all runs (docs/cluster.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from lrcam import checks
from lrcam.cli.common import CliError, add_cluster_args, check_output


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="training runs over seeds and settings on Ray (resumable), "
                       "with a summary")
    p.add_argument("--config", help="TOML training config every run starts from (default: the "
                   "documented defaults)")
    p.add_argument("--seeds", required=True, help="comma-separated training seeds, e.g. 0,1,2")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config setting (TOML value, e.g. lr_actor=1e-4, "
                   "'agents=[3,4]', model.hidden=64); give a key several times to sweep it")
    p.add_argument("--init", help="every new run starts from this policy's weights (e.g. the "
                   "shipped one) instead of a fresh initialisation; on a cluster the path must "
                   "exist on every machine")
    p.add_argument("--out", required=True, help="sweep folder: runs/NAME (as lrcam train writes "
                   "them), summary.md, summary.json, validation_curves.png (a rerun resumes)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_args(p, "runs")
    p.set_defaults(func=cmd_sweep)


def seed_list(text: str) -> list[int]:
    try:
        seeds = [checks.seed(checks.read_int(t.strip())) for t in text.split(",") if t.strip()]
    except ValueError as err:
        raise CliError(f"--seeds {text!r}: {err}") from None
    if not seeds or len(set(seeds)) < len(seeds):
        raise CliError(f"--seeds needs distinct seeds like 0,1,2, got {text!r}")
    return seeds


def cmd_sweep(args: argparse.Namespace) -> int:
    from lrcam.cluster.session import import_ray, ray_session
    from lrcam.cluster.summary import write_summary
    from lrcam.cluster.sweep import check_init, plan_runs, run_folder, run_state

    check_output(args.out, "--out", folder=True)
    if args.workers is not None and args.address is not None:
        raise CliError("--workers starts a local Ray; --address joins a cluster: give one")
    specs = plan_runs(args.config, seed_list(args.seeds), args.sets, args.init)
    import_ray("lrcam sweep")
    out = Path(args.out)
    states = {s.name: run_state(run_folder(out, s), s.config) for s in specs}
    todo = [s for s in specs if states[s.name] != "finished"]
    if len(todo) < len(specs):
        print(f"lrcam: {len(specs) - len(todo)} of {len(specs)} runs finished already "
              "(skipped)", file=sys.stderr)
    errors: dict[str, str] = {}
    if todo:
        from lrcam.cluster.tune import run_sweep

        with ray_session(args.address, args.workers):
            check_init([s for s in todo if states[s.name] == "new"])
            errors = run_sweep(specs, todo, out, progress=not args.quiet)
    write_summary(out, specs, errors, _command(args))
    print(f"wrote {out}/summary.md, summary.json, validation_curves.png and runs/ "
          f"({len(specs) - len(errors)} of {len(specs)} runs finished)")
    return 1 if errors else 0


def _command(args: argparse.Namespace) -> str:
    words = ["lrcam sweep"] + ([f"--config {args.config}"] if args.config else [])
    words += [f"--seeds {args.seeds}"] + [f"--set {s}" for s in args.sets]
    words += [f"--init {args.init}"] if args.init else []
    return " ".join(words + [f"--out {args.out}"])
