"""``lrcam ros`` (the team node), ``lrcam ros-goals`` (a goal-reaching default controller) and
``lrcam ros-sim`` (simulated robots). rospy is imported only when a node starts, so the rest of
the command line works without ROS; without it these fail with one line naming the fix.
``lrcam ros --bench`` times the team node's tick without ROS (``lrcam.bench.bench_ticks``)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from lrcam.cli.common import positive_int
from lrcam.ros import settings

ROS_ARGS_HELP = ("ROS remappings and private parameters (from:=to, _rate:=5, __name:=lrcam), "
                 "as roslaunch passes them")


def register(sub: Any) -> None:
    p = sub.add_parser("ros", help="the ROS 1 team node: filter every robot's cmd_vel",
                       description="One node for a team: reads /<ns>/odom and "
                       "/<ns>/cmd_vel_default, publishes /<ns>/cmd_vel and /<ns>/lrcam/*. Every "
                       "flag is also a private ROS parameter (--odom-timeout = ~odom_timeout). "
                       "See docs/ros.md.")
    settings.add_arguments(p, settings.TEAM)
    g = p.add_argument_group("benchmark (no ROS needed)")
    g.add_argument("--bench", action="store_true",
                   help="measure the compute of one control tick and exit (robots: --robots, "
                   "default 8)")
    g.add_argument("--bench-ticks", type=positive_int, default=300, help="ticks to time (300)")
    g.add_argument("--json", action="store_true", help="--bench: print one JSON object")
    p.add_argument("ros_args", nargs="*", metavar="NAME:=VALUE", help=ROS_ARGS_HELP)
    p.set_defaults(func=cmd_ros)

    p = sub.add_parser("ros-goals", help="ROS 1 goal-reaching default controllers (to try lrcam)",
                       description="Publishes /<ns>/cmd_vel_default for each robot: drive to "
                       "its goals in turn. Every flag is also a private ROS parameter.")
    settings.add_arguments(p, settings.GOALS)
    p.add_argument("ros_args", nargs="*", metavar="NAME:=VALUE", help=ROS_ARGS_HELP)
    p.set_defaults(func=cmd_goals)

    p = sub.add_parser("ros-sim", help="ROS 1 simulated robots (unicycles at 10 Hz, for tests)",
                       description="Integrates each robot's /<ns>/cmd_vel and publishes "
                       "/<ns>/odom. Every flag is also a private ROS parameter.")
    settings.add_arguments(p, settings.SIM)
    p.add_argument("ros_args", nargs="*", metavar="NAME:=VALUE", help=ROS_ARGS_HELP)
    p.set_defaults(func=cmd_sim)


def _flags(args: argparse.Namespace, options: list[settings.Option]) -> dict[str, Any]:
    return {opt.name: getattr(args, opt.name, None) for opt in options}


def _ros_args(args: argparse.Namespace) -> list[str]:
    bad = [a for a in args.ros_args if ":=" not in a]
    if bad:
        raise ValueError(f"unexpected argument {bad[0]!r} (ROS arguments look like name:=value)")
    return list(args.ros_args)


def _start(module: str) -> Any:
    from lrcam.ros import require_rospy

    require_rospy()
    import importlib

    return importlib.import_module(f"lrcam.ros.{module}")


def cmd_ros(args: argparse.Namespace) -> int:
    if args.bench:
        return _bench(args)
    ros_args = _ros_args(args)
    return int(_start("node").run(_flags(args, settings.TEAM), ros_args))


def cmd_goals(args: argparse.Namespace) -> int:
    ros_args = _ros_args(args)
    return int(_start("goals").run(_flags(args, settings.GOALS), ros_args))


def cmd_sim(args: argparse.Namespace) -> int:
    ros_args = _ros_args(args)
    return int(_start("sim").run(_flags(args, settings.SIM), ros_args))


def _bench(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_team, tick_line

    result = bench_team(settings.resolve(settings.TEAM, _flags(args, settings.TEAM)),
                        args.bench_ticks)
    print(json.dumps(result) if args.json else tick_line(result))
    return 0
