"""``lrcam bench sim|train|policy|hj``: the options of each benchmark and the printing of its
result; the bodies are in :mod:`lrcam.bench`. ``--json`` prints one JSON object."""

from __future__ import annotations

import argparse
from typing import Any

from lrcam.cli.common import positive_int, print_result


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

    b = bench.add_parser("policy", help="latency of one LR-CAM control step")
    b.add_argument("--agents", type=positive_int, default=8)
    b.add_argument("--checkpoint", help="policy checkpoint (default: the shipped one)")
    b.add_argument("--repeats", type=positive_int, default=200)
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


def cmd_bench_policy(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_policy

    print_result(bench_policy(args.agents, args.checkpoint, args.repeats), args.json)
    return 0


def cmd_bench_hj(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_hj

    result = bench_hj(args.batch, args.repeats, with_peer=not args.no_peer)
    print_result(result, args.json, width=28, digits=1)
    return 0
