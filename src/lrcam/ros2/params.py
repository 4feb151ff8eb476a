"""Settings of the ROS 2 nodes: the ROS 1 tables (:mod:`lrcam.ros.settings`) plus the ROS 2 ones,
given as lrcam flags or as ROS 2 parameters after ``--ros-args`` (``-p name:=value``,
``--params-file FILE`` in the ROS 2 params format, ``-r __node:=NAME``). No DDS import here.

A flag wins, then ``-p``, then the params file, then the default. See docs/ros.md.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lrcam import checks
from lrcam.options import read_on_off
from lrcam.ros import settings
from lrcam.ros.settings import Option

# DDS domain ids are 0..232 (the RTPS port mapping); ROS 2 recommends 0..101 on Linux.
MAX_DOMAIN_ID = 232


def domain_id(value: Any) -> int:
    number = checks.read_number(value)
    if number != int(number) or not 0 <= number <= MAX_DOMAIN_ID:
        raise ValueError(f"must be an integer from 0 to {MAX_DOMAIN_ID}, got {value!r}")
    return int(number)


def _default_domain() -> int:
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return 0
    try:
        return domain_id(raw)
    except ValueError as err:
        raise ValueError(f"ROS_DOMAIN_ID: {err}") from None


_DOMAIN = Option("domain_id", None, domain_id,
                 "DDS domain (default: $ROS_DOMAIN_ID, else 0)")
_STAMPED = Option("cmd_stamped", False, read_on_off,
                  "command out as geometry_msgs/msg/TwistStamped instead of Twist")


def _replace(options: Sequence[Option], **new: Option) -> list[Option]:
    return [new.get(o.name, o) for o in options]


TEAM: list[Option] = [
    *_replace(settings.TEAM, cmd_topic=Option("cmd_topic", "cmd_vel", settings.topic_name,
                                              "filtered command out (Twist or TwistStamped)")),
    _DOMAIN, _STAMPED,
    Option("default_stamped", False, read_on_off,
           "default command in as geometry_msgs/msg/TwistStamped instead of Twist"),
]
GOALS: list[Option] = [*settings.GOALS, _DOMAIN, _STAMPED]
SIM: list[Option] = [
    *settings.SIM, _DOMAIN,
    Option("cmd_stamped", False, read_on_off,
           "command in as geometry_msgs/msg/TwistStamped instead of Twist"),
    Option("origins", {}, settings.poses,
           "report each robot's odometry in a frame at this pose, NS=X,Y,YAW;... (TurtleBot3 "
           "wheel odometry starts where the robot was switched on; default: the shared frame)"),
]


def _value(text: str) -> Any:
    """A ``-p`` value, typed as ROS 2 types it (YAML)."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _sections(path: str, node: str, namespace: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the ``/**`` section, the node's own section: ``node``, ``/node`` or ``/NS/node``) of a
    ROS 2 params file."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as err:
        raise ValueError(f"params file {path}: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"params file {path}: not YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"params file {path}: expected NODE: {{ros__parameters: {{...}}}}")
    names = {"/**", "**"}, {node, "/" + node, f"{namespace.rstrip('/')}/{node}"}
    found: list[dict[str, Any]] = [{}, {}]
    for out, wanted in zip(found, names, strict=True):
        for key, section in data.items():
            if str(key) not in wanted:
                continue
            if not isinstance(section, dict) or not isinstance(
                    section.get("ros__parameters"), dict):
                raise ValueError(f"params file {path}: section {key!r} has no ros__parameters")
            out.update(section["ros__parameters"])
    return found[0], found[1]


def parse_ros_args(ros_args: Sequence[str], node: str
                   ) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """``--ros-args`` -> (node name, the node's own parameters, those of ``/**`` sections).
    Accepts ``-p/--param NAME:=VALUE``,
    ``--params-file FILE``, ``-r/--remap __node:=NAME`` and ``__ns:=/NS``; anything else is an
    error naming it."""
    args = [a for a in ros_args if a not in ("--ros-args", "--")]
    params: dict[str, Any] = {}
    files: list[str] = []
    namespace = "/"
    k = 0
    while k < len(args):
        flag = args[k]
        if flag not in ("-p", "--param", "--params-file", "-r", "--remap"):
            raise ValueError(f"unsupported ROS argument {flag!r} (lrcam takes -p NAME:=VALUE, "
                             "--params-file FILE, -r __node:=NAME)")
        if k + 1 >= len(args):
            raise ValueError(f"ROS argument {flag} needs a value")
        value = args[k + 1]
        k += 2
        if flag == "--params-file":
            files.append(value)
            continue
        if ":=" not in value:
            raise ValueError(f"ROS argument {flag} {value!r}: expected NAME:=VALUE")
        name, text = value.split(":=", 1)
        if flag in ("-p", "--param"):
            params[name] = _value(text)
        elif name == "__node":
            node = text
        elif name == "__ns":
            namespace = text
        else:
            raise ValueError(f"unsupported remapping {value!r}: lrcam takes only __node and "
                             "__ns (rename topics with the *_topic parameters)")
    shared: dict[str, Any] = {}
    own: dict[str, Any] = {}
    for path in files:
        wild, mine = _sections(path, node, namespace)
        shared.update(wild)
        own.update(mine)
    own.update(params)
    return node, own, shared


def resolve(options: Sequence[Option], flags: dict[str, Any], ros_args: Sequence[str],
            node: str) -> tuple[str, dict[str, Any]]:
    """(node name, each option's value): flag, then ROS 2 parameter, then default. A parameter
    that no option names is an error (a typo would otherwise be ignored), except in a ``/**``
    section, which several nodes share."""
    node, own, shared = parse_ros_args(ros_args, node)
    known = {o.name for o in options}
    params = {k: v for k, v in shared.items() if k in known} | own
    unknown = sorted(set(own) - known)
    if unknown:
        raise ValueError(f"unknown ROS parameter {unknown[0]!r} for {node} (known: "
                         f"{', '.join(sorted(known))})")
    cfg = settings.resolve(options, flags, lambda n: params.get(n, settings.MISSING))
    if cfg.get("domain_id", 0) is None:
        cfg["domain_id"] = _default_domain()
    return node, cfg
