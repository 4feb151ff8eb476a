"""``lrcam bench sim|train|policy|hj``: the options of each benchmark and the printing of its
result; the bodies are in :mod:`lrcam.bench`. ``--json`` prints one JSON object."""

from __future__ import annotations

import argparse
import json
from typing import Any

from lrcam.cli.common import non_negative_int, positive_float, positive_int, print_result


def register(sub: Any) -> None:
    bench = sub.add_parser("bench", help="measure speed").add_subparsers(
        dest="what", metavar="WHAT", required=True)
    b = bench.add_parser("sim", help="simulator agent-steps per second, against VMAS")
    b.add_argument("--agents", type=positive_int, default=6)
    b.add_argument("--envs", type=positive_int, default=1024)
    b.add_argument("--steps", type=positive_int, default=128)
    b.add_argument("--repeats", type=positive_int, default=5)
    b.add_argument("--no-vmas", action="store_true", help="skip the VMAS comparison")
    _add_json(b)
    b.set_defaults(func=cmd_bench_sim)

    b = bench.add_parser("train", help="end-to-end training agent-steps per second")
    b.add_argument("--iterations", type=positive_int, default=3, help="timed iterations (3)")
    b.add_argument("--config", help="TOML config (default: the training defaults)")
    _add_json(b)
    b.set_defaults(func=cmd_bench_train)

    b = bench.add_parser("policy", help="latency of one control step, policies side by side")
    b.add_argument("--policy", type=_policy_list, default=["lrcam"],
                   help="comma-separated policies, e.g. lrcam,orca,hj-pairwise (lrcam)")
    b.add_argument("--agents", type=_count_list, default=[8],
                   help="comma-separated robot counts, e.g. 8,64,256 (8)")
    b.add_argument("--repeats", type=positive_int, default=30,
                   help="timed calls per policy and robot count (30)")
    b.add_argument("--density", type=positive_float, default=None,
                   help="robots per m^2 of the random poses (0.22, the random dense preset)")
    b.add_argument("--checkpoint", help="lrcam: policy checkpoint (default: the shipped one)")
    b.add_argument("--obstacles", type=non_negative_int, default=0,
                   help="random rectangles among the robots, 4 wall segments each (0)")
    b.add_argument("--plot", metavar="PNG", help="also draw the cost against the robot count, "
                   "one line per policy (a PNG file)")
    _add_json(b)
    b.set_defaults(func=cmd_bench_policy)

    b = bench.add_parser("hj", help="HJ value + gradient lookups per second")
    add_hj_args(b)
    _add_json(b)
    b.set_defaults(func=cmd_bench_hj)


def _add_json(b: argparse.ArgumentParser) -> None:
    b.add_argument("--json", action="store_true", help="print one JSON object")


def add_hj_args(parser: argparse.ArgumentParser) -> None:
    """Options of ``lrcam bench hj`` other than ``--json``."""
    parser.add_argument(
        "--batch",
        type=positive_int,
        default=100_000,
        help="states per lookup call (default 100000)",
    )
    parser.add_argument(
        "--repeats",
        type=positive_int,
        default=20,
        help="timed calls, median reported (default 20)",
    )
    parser.add_argument(
        "--no-peer",
        action="store_true",
        help="skip hj-reachability's own interpolate + jax.grad for comparison",
    )


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_sim

    result = bench_sim(
        num_agents=args.agents,
        num_envs=args.envs,
        num_steps=args.steps,
        repeats=args.repeats,
        with_vmas=not args.no_vmas,
    )
    print_result(result, args.json, ["agent_steps_per_s", "vmas_agent_steps_per_s",
                                     "ratio_vs_vmas"], width=28, digits=1)
    return 0


def cmd_bench_train(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_train

    print_result(bench_train(args.config, args.iterations), args.json)
    return 0


def _policy_list(text: str) -> list[str]:
    """``--policy``: comma-separated names, at least one (checked against the registry by
    :func:`lrcam.bench_policies.check_policy_names`)."""
    names = [v.strip() for v in text.split(",") if v.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected policies like lrcam,orca,hj-pairwise, "
                                         f"got {text!r}")
    return names


def _count_list(text: str) -> list[int]:
    """``--agents``: comma-separated robot counts, each an integer >= 1, at least one."""
    items = [v.strip() for v in text.split(",")]
    if not any(items):
        raise argparse.ArgumentTypeError(f"expected robot counts like 8,64,256, got {text!r}")
    return [positive_int(v) for v in items]


def cmd_bench_policy(args: argparse.Namespace) -> int:
    """``lrcam bench policy``: :func:`lrcam.bench_policies.bench_policy` printed as one table,
    or one JSON object with ``--json``; ``--plot``: the cost curve too. A bad policy name: one
    line, exit code 2 (lrcam.cli.main)."""
    from lrcam.bench_policies import POLICY_DENSITY, bench_policy, policy_table

    density = POLICY_DENSITY if args.density is None else args.density
    result = bench_policy(args.policy, args.agents, args.repeats, density, args.checkpoint,
                          obstacles=args.obstacles)
    print(json.dumps(result) if args.json else policy_table(result))
    if args.plot:
        from lrcam.plotting import plot_cost_curve

        plot_cost_curve(result, args.plot)
    return 0


def cmd_bench_hj(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_hj

    result = bench_hj(args.batch, args.repeats, with_peer=not args.no_peer)
    print_result(result, args.json, width=28, digits=1)
    return 0
