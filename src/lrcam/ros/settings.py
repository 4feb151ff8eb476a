"""Settings of the ROS nodes: one table per node, each setting a command-line flag and a private
ROS parameter of the same name (``--odom-timeout`` / ``~odom_timeout``).

A flag given on the command line wins, then the private parameter (``_odom_timeout:=1.0`` on the
command line, ``<param>`` or ``<rosparam>`` in a launch file), then the default. Values from the
parameter server may be typed (lists, dicts, numbers); flags are strings. Every bad value raises
ValueError naming where it came from. No ROS import here: the getter is passed in.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from lrcam import checks
from lrcam.config import MAX_DELAY_S
from lrcam.options import (
    read_choice,
    read_non_negative,
    read_on_off,
    read_positive,
    read_text,
)

# A ROS 1 graph name without a leading slash: segments of [A-Za-z][A-Za-z0-9_]* joined by '/'.
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")
MISSING = object()


def robot_list(value: Any) -> tuple[str, ...]:
    """``"tb3_0,tb3_1"`` or a list -> namespaces (a leading '/' is dropped)."""
    items = value.split(",") if isinstance(value, str) else list(value)
    names = tuple(read_text(v).strip("/") for v in items if read_text(v))
    if not names:
        raise ValueError("needs at least one robot namespace")
    for n in names:
        if not _NAME.match(n):
            raise ValueError(f"{n!r} is not a legal ROS namespace (letters, digits, '_', '/')")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"robot namespace {dupes[0]!r} is given twice")
    return names


def topic_name(value: Any) -> str:
    name = read_text(value)
    if not _NAME.match(name):
        raise ValueError(f"{name!r} is not a legal ROS name relative to the robot namespace "
                         "(no leading '/')")
    return name


def map_topic(value: Any) -> str:
    """The map's topic: a legal ROS name, absolute or not; "" or "none": no map."""
    name = read_text(value)
    if name.lower() in ("", "none"):
        return ""
    if not _NAME.match(name.lstrip("/")):
        raise ValueError(f"{name!r} is not a legal ROS topic name")
    return name


def obstacle_file(value: Any) -> str | None:
    """A scene-style TOML file of [[obstacle]] entries; "" or "none": no file."""
    name = read_text(value)
    return None if name.lower() in ("", "none") else name


def map_threshold(value: Any) -> int:
    return checks.int_in(checks.read_int(value), "map_threshold", 1, 100)


def number(value: Any) -> float:
    return checks.finite_float(checks.read_number(value))




# A pose older than this is too old to stop for: a burger covers 0.44 m in 2 s, past the filter's
# reach, so a larger odom_timeout (1e9) would switch the stale-odometry stop off in effect.
MAX_ODOM_TIMEOUT_S = 2.0


def odom_timeout(value: Any) -> float:
    """A positive number of seconds, at most MAX_ODOM_TIMEOUT_S."""
    return checks.number_in(checks.read_number(value), "", 0.0, MAX_ODOM_TIMEOUT_S,
                            lo_open=True)


def cmd_delay(value: Any) -> float:
    """Seconds from 0 to the simulator's longest delay, lrcam.config.MAX_DELAY_S."""
    return checks.number_in(checks.read_number(value), "", 0.0, MAX_DELAY_S)


def optional_positive(value: Any) -> float | None:
    if value is None or read_text(value).lower() in ("", "none"):
        return None
    return read_positive(value)


def _floats(text: Any, n: int, what: str) -> tuple[float, ...]:
    items = text.split(",") if isinstance(text, str) else list(text)
    if len(items) != n:
        raise ValueError(f"{what} needs {n} numbers, got {text!r}")
    return tuple(number(v) for v in items)


def _per_robot(value: Any) -> dict[str, Any]:
    """``"ns=...;ns=..."`` or a dict -> {namespace: raw value}."""
    if isinstance(value, dict):
        return {read_text(k).strip("/"): v for k, v in value.items()}
    out: dict[str, Any] = {}
    for part in read_text(value).split(";"):
        if not part.strip():
            continue
        if "=" not in part:
            raise ValueError(f"expected NAMESPACE=VALUES, got {part.strip()!r}")
        ns, values = part.split("=", 1)
        out[ns.strip().strip("/")] = values.strip()
    return out


def poses(value: Any) -> dict[str, tuple[float, float, float]]:
    """Per robot (x, y, yaw): ``"tb3_0=0,0,0;tb3_1=1,0,3.14"`` or ``{tb3_0: [0, 0, 0]}``."""
    return {ns: _floats(v, 3, f"pose of {ns!r} (x,y,yaw)")  # type: ignore[misc]
            for ns, v in _per_robot(value).items()}


def waypoints(value: Any) -> dict[str, tuple[tuple[float, float], ...]]:
    """Per robot goals, visited in order: ``"tb3_0=1,0:0,1;tb3_1=-1,0"`` or
    ``{tb3_0: [[1, 0], [0, 1]], tb3_1: [-1, 0]}``."""
    out: dict[str, tuple[tuple[float, float], ...]] = {}
    for ns, v in _per_robot(value).items():
        if isinstance(v, str):
            points = [p for p in v.split(":") if p.strip()]
        elif v and not isinstance(v[0], list | tuple):
            points = [v]
        else:
            points = list(v)
        if not points:
            raise ValueError(f"goals of {ns!r} are empty")
        out[ns] = tuple(_floats(p, 2, f"goal of {ns!r} (x,y)") for p in points)  # type: ignore[misc]
    return out


@dataclass(frozen=True)
class Option:
    """One setting: its name (ROS parameter; the flag is ``--`` + name with dashes), default,
    parser (a CLI string or a parameter value -> the value) and help text."""

    name: str
    default: Any
    parse: Callable[[Any], Any]
    help: str

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")


def _policy_settings() -> list[Option]:
    """One setting per policy option (:func:`lrcam.policy_options.policy_options`: its reader
    and help); unset (None, "", "none" or "auto"), the policy's own default holds."""
    from lrcam.policy_options import policy_options

    return [Option(o.name, None, _unless_unset(o.spec.read), o.help) for o in policy_options()]


def _unless_unset(read: Callable[[Any], Any]) -> Callable[[Any], Any]:
    def parse(value: Any) -> Any:
        if value is None or read_text(value).lower() in ("", "none", "auto"):
            return None
        return read(value)

    return parse


# The policies' options, as settings of the team node (the policy refuses one it does not take).
POLICY: list[Option] = _policy_settings()

_PROFILE = [
    Option("profile", "burger", read_text, "robot profile: burger, waffle_pi or a TOML file; "
           "several, comma-separated, give robot i the (i mod k)-th (a team of mixed models)"),
    Option("v_max", None, optional_positive, "override the profile's forward speed [m/s]"),
    Option("w_max", None, optional_positive, "override the profile's largest turn rate [rad/s]"),
]

TEAM: list[Option] = [
    Option("robots", None, robot_list, "comma-separated robot namespaces (required)"),
    Option("policy", "lrcam", read_text,
           "lrcam, lrcam-shield, hj-pairwise, hj-mip, hj-rule, orca or none"),
    Option("rate", 10.0, read_positive, "control rate [Hz]"),
    *_PROFILE,
    Option("odom_timeout", 0.5, odom_timeout,
           f"odometry older than this [s] stops the robot (zero command); at most "
           f"{MAX_ODOM_TIMEOUT_S:g} s"),
    Option("default_timeout", 0.5, read_non_negative,
           "a default command older than this [s] stops the robot (0: never expires)"),
    Option("stamp_source", "receipt", read_choice("receipt", "header"),
           "odometry age from its arrival time (receipt) or its header stamp (header; needs "
           "synchronised clocks)"),
    Option("extrapolate", True, read_on_off,
           "predict each robot where it is when its new command acts: driven from its "
           "odometry's stamp along the commands sent since, to the tick + cmd_delay"),
    Option("cmd_delay", 0.0, cmd_delay,
           f"seconds from sending a command to its acting on the robot (the command path, "
           f"the motor driver), for extrapolate; at most {MAX_DELAY_S:g} s"),
    Option("warn_period", 2.0, read_positive,
           "at most one warning per robot and fault per period [s]"),
    Option("origins", {}, poses,
           "pose of each robot's odometry frame in the shared frame: NS=X,Y,YAW;... (default: "
           "the odometry is in the shared frame)"),
    Option("odom_topic", "odom", topic_name, "odometry input (nav_msgs/Odometry)"),
    Option("default_topic", "cmd_vel_default", topic_name,
           "the robot's own controller (geometry_msgs/Twist)"),
    Option("cmd_topic", "cmd_vel", topic_name, "filtered command out (geometry_msgs/Twist)"),
    Option("overriding_topic", "lrcam/overriding", topic_name,
           "policy overrides the default (std_msgs/Bool)"),
    Option("safety_topic", "lrcam/safety_value", topic_name,
           "smallest pairwise safety value (std_msgs/Float32)"),
    Option("status_topic", "lrcam/status", topic_name, "'ok' or the fault (std_msgs/String)"),
    Option("obstacles", None, obstacle_file,
           "static obstacles in the shared frame: a TOML file of [[obstacle]] entries (circle, "
           "polygon, wall), as in scene files"),
    Option("map_topic", "/map", map_topic,
           "nav_msgs/OccupancyGrid whose occupied cells are obstacles, in the shared frame "
           "('' or none: no map)"),
    Option("map_threshold", 65, map_threshold,
           "occupancy (1..100) at or above which a map cell is an obstacle"),
    *POLICY,
]

GOALS: list[Option] = [
    Option("robots", None, robot_list, "comma-separated robot namespaces (default: those of "
           "--goals)"),
    Option("goals", None, waypoints,
           "goals per robot in the shared frame, visited in order: NS=X,Y[:X,Y...];... (required)"),
    Option("cycle", False, read_on_off, "start again at the first goal after the last"),
    Option("rate", 10.0, read_positive, "control rate [Hz]"),
    *_PROFILE,
    Option("gain", 4.0, read_positive, "steering gain k of w = k sin(bearing error)"),
    Option("tolerance", 0.1, read_positive, "a goal closer than this is reached [m]"),
    Option("odom_timeout", 0.5, odom_timeout,
           f"older odometry: publish zero [s]; at most {MAX_ODOM_TIMEOUT_S:g} s"),
    Option("origins", {}, poses, "as for the team node: NS=X,Y,YAW;..."),
    Option("odom_topic", "odom", topic_name, "odometry input (nav_msgs/Odometry)"),
    Option("cmd_topic", "cmd_vel_default", topic_name, "command out (geometry_msgs/Twist)"),
]

SIM: list[Option] = [
    Option("robots", None, robot_list, "comma-separated robot namespaces (required)"),
    Option("poses", {}, poses, "start poses NS=X,Y,YAW;... (default: x = 0, y = 1 m apart)"),
    Option("rate", 10.0, read_positive, "integration and odometry rate [Hz]"),
    *_PROFILE,
    Option("cmd_timeout", 0.0, read_non_negative,
           "stop a robot whose last command is older than this [s] (0: hold the last command)"),
    Option("cmd_topic", "cmd_vel", topic_name, "command input (geometry_msgs/Twist)"),
    Option("odom_topic", "odom", topic_name, "odometry out (nav_msgs/Odometry)"),
]


def add_arguments(parser: argparse.ArgumentParser, options: Sequence[Option],
                  skip: Sequence[str] = ()) -> None:
    """One flag per option; its argparse default is None so that an unset flag is detectable."""
    for opt in options:
        if opt.name in skip:
            continue
        default = "" if opt.default in (None, {}) else f" (default: {opt.default})"
        parser.add_argument(opt.flag, dest=opt.name, default=None, metavar="VALUE",
                            help=opt.help + default)


def resolve(options: Sequence[Option], flags: dict[str, Any],
            get_param: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Each option's value: the flag if given, else ``get_param(name)`` unless it returns
    :data:`MISSING`, else the default."""
    out: dict[str, Any] = {}
    for opt in options:
        raw, source = flags.get(opt.name), opt.flag
        if raw is None and get_param is not None:
            raw, source = get_param(opt.name), f"ROS parameter ~{opt.name}"
            if raw is MISSING:
                raw = None
        if raw is None:
            out[opt.name] = opt.default
            continue
        try:
            out[opt.name] = opt.parse(raw)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None
    return out


def check_per_robot(values: dict[str, Any], robots: Sequence[str], what: str) -> None:
    unknown = sorted(set(values) - set(robots))
    if unknown:
        raise ValueError(f"{what} names {unknown[0]!r}, which is not one of the robots "
                         f"({', '.join(robots)})")


def finish_team(cfg: dict[str, Any]) -> dict[str, Any]:
    """The team node's resolved settings, checked across settings."""
    if cfg["robots"] is None:
        raise ValueError("no robots: give --robots tb3_0,tb3_1,... (or the robots parameter)")
    check_per_robot(cfg["origins"], cfg["robots"], "origins")
    return cfg


def finish_goals(cfg: dict[str, Any]) -> dict[str, Any]:
    """The goal node's resolved settings: robots default to those with goals; every robot has a
    goal."""
    if not cfg["goals"]:
        raise ValueError("no goals: give --goals tb3_0=X,Y;tb3_1=X,Y (or the goals parameter)")
    if cfg["robots"] is None:
        cfg["robots"] = tuple(cfg["goals"])
    missing = [ns for ns in cfg["robots"] if ns not in cfg["goals"]]
    if missing:
        raise ValueError(f"robot {missing[0]!r} has no goal")
    check_per_robot(cfg["goals"], cfg["robots"], "goals")
    check_per_robot(cfg["origins"], cfg["robots"], "origins")
    return cfg


def finish_sim(cfg: dict[str, Any]) -> dict[str, Any]:
    """The simulator's resolved settings: robots default to those with poses."""
    if cfg["robots"] is None:
        cfg["robots"] = tuple(cfg["poses"]) or None
    if not cfg["robots"]:
        raise ValueError("no robots: give --robots tb3_0,tb3_1,... (or --poses)")
    check_per_robot(cfg["poses"], cfg["robots"], "poses")
    check_per_robot(cfg.get("origins", {}), cfg["robots"], "origins")
    return cfg
