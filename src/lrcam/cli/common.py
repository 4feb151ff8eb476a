"""What the command groups share: the parser class, argument types, the robot-profile and
scenario options, output-path checks and result printing.

Argument types raise ``argparse.ArgumentTypeError`` (a one-line usage error, exit code 2); checks
that need more than one value raise :class:`CliError`, which :func:`lrcam.cli.main` prints as one
line with exit code 2. Nothing heavy is imported at module level.
"""

from __future__ import annotations

import argparse
import json
import os
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from lrcam import checks
from lrcam.io import atomic_write_json, name_max

T = TypeVar("T")

DEFAULT_TEAM_SIZES = [3, 4, 5, 6]


class CliError(ValueError):
    """A bad value given on the command line."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump): ``lrcam simulate: error: ...``, exit 2."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {checks.clip_message(message)} (see {self.prog} "
                     "--help)\n")


# ----------------------------------------------------------------------------------------------
# argument types


def argument(parse: Callable[[str], T], text: str) -> T:
    """``parse(text)`` with its ValueError as argparse's usage error (argparse would otherwise
    replace the message with "invalid ... value")."""
    try:
        return parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def positive_int(text: str) -> int:
    return argument(lambda t: checks.positive_int(checks.read_int(t)), text)


def non_negative_int(text: str) -> int:
    return argument(lambda t: checks.int_in(checks.read_int(t), "", 0), text)


def seed_value(text: str) -> int:
    return argument(lambda t: checks.seed(checks.read_int(t)), text)


def positive_float(text: str) -> float:
    return argument(lambda t: checks.positive_float(checks.read_number(t)), text)


def non_negative_float(text: str) -> float:
    return argument(lambda t: checks.non_negative_float(checks.read_number(t)), text)


def positive_float_or_inf(text: str) -> float:
    """A positive number or inf (the LR-CAM gate, --circle-turns: inf turns it off)."""
    return argument(
        lambda t: checks.positive_or_inf(checks.read_number(t, "a number or inf")), text
    )


def name_list(text: str) -> tuple[str, ...]:
    """Comma-separated names, e.g. ``goal,path`` (checked where they are used)."""
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected names like goal,path, got {text!r}")
    return names


def agent_list(text: str) -> list[int]:
    """Comma-separated team sizes, e.g. ``3,4,5,6`` (their range is checked later)."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected agent counts like 3,4,5,6, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected agent counts like 3,4,5,6, got {text!r}")
    return values



def policy_list(text: str) -> list[str]:
    """``--policies``: comma-separated registered policy names, each once (one-line errors)."""
    from lrcam.policies import policy_names

    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise CliError(f"--policies needs at least one name, got {text!r}")
    for name in names:
        if name not in policy_names():
            raise CliError(f"unknown policy {name!r} (known: {', '.join(policy_names())})")
    if len(set(names)) < len(names):
        raise CliError(f"--policies names a policy twice: {text!r}")
    return names


# ----------------------------------------------------------------------------------------------
# shared option groups


def add_profile_args(p: argparse.ArgumentParser, timing: bool = True) -> None:
    """The robot profile's flags and, with ``timing``, the delays and the noise
    (:func:`sim_config` reads whichever were added)."""
    g = p.add_argument_group("robot profile")
    g.add_argument("--profile", default="burger", help="built-in name (burger, waffle_pi) or a "
                   "TOML file with v_max, w_max, radius (default: burger); A,B,... a team of "
                   "mixed models, robot i the (i mod k)-th (every policy runs it; training and "
                   "--failures take one model)")
    g.add_argument("--v-max", type=positive_float, help="override the forward speed [m/s]")
    g.add_argument("--w-max", type=positive_float, help="override the largest turn rate [rad/s]")
    g.add_argument("--accel-max", type=positive_float_or_inf,
                   help="the motors' largest change of speed [m/s^2] (default: the profile's; "
                   "inf, at once, for the built-in ones)")
    g.add_argument("--alpha-max", type=positive_float_or_inf,
                   help="the motors' largest change of turn rate [rad/s^2] (default: the "
                   "profile's)")
    if timing:
        add_timing_args(p)


def add_timing_args(p: argparse.ArgumentParser) -> None:
    t = p.add_argument_group("timing and sensing (lrcam.latency; default: ideal)")
    t.add_argument("--obs-delay", type=non_negative_float, default=0.0, metavar="S",
                   help="the safety layer sees poses S seconds old, a whole number of control "
                   "periods of 0.1 s (0)")
    t.add_argument("--cmd-delay", type=non_negative_float, default=0.0, metavar="S",
                   help="a command acts S seconds after it was computed, whole periods (0)")
    t.add_argument("--pos-noise", type=non_negative_float, default=None, metavar="M",
                   help="std of the noise on the positions the layer sees [m] (0.01)")
    t.add_argument("--heading-noise", type=non_negative_float, default=None, metavar="RAD",
                   help="same for the headings [rad] (0.01)")


def add_scenario_args(p: argparse.ArgumentParser, team_sizes: bool = False) -> None:
    """The scenario options; ``team_sizes``: ``--agents`` takes a list of team sizes (compare)."""
    g = p.add_argument_group("scenario")
    g.add_argument("--scenario", default="difficult",
                   help="difficult, moderate, crossing (2 robots), random (a square), warehouse "
                   "(a fleet on the lanes of a floor), custom; with walls: corridor, doorway "
                   "(two rooms), pillars, clutter (random rectangles), shelves (the warehouse "
                   "with its shelves)")
    g.add_argument("--scenario-file", nargs="+", metavar="FILE",
                   help="TOML layout for --scenario custom; evaluate also takes several files "
                   "or folders (searched recursively for *.toml): a fixed test suite")
    if team_sizes:
        g.add_argument("--agents", type=agent_list, default=DEFAULT_TEAM_SIZES,
                       help="comma-separated agent counts (3,4,5,6)")
    else:
        g.add_argument("--agents", type=positive_int, default=None,
                       help="robots per episode (the scenario's default: 6; crossing 2, "
                       "random 8, warehouse 64, corridor, doorway and clutter 8, shelves 16)")
    g.add_argument("--radius", type=positive_float, help="difficult: circle radius r [m] (1.7)")
    g.add_argument("--preset", help="random: sparse (0.056 robots/m^2, the default) or dense "
                   "(0.22 robots/m^2)")
    g.add_argument("--density", type=positive_float,
                   help="random, warehouse: robots per m^2; the side is sqrt(N / density)")
    g.add_argument("--lanes", type=positive_int,
                   help="warehouse: east-west lanes and north-south aisles (one every 3 m)")
    g.add_argument("--side", type=positive_float, help="random: the square's side [m]")
    g.add_argument("--heading", help="random: uniform (default) or goal (facing the path)")
    g.add_argument("--controllers", type=name_list,
                   help="random: default controllers drawn per robot and episode from "
                   "goal,path,wanderer (goal)")
    g.add_argument("--frozen", type=int, default=0, help="robots that never move (0)")
    g.add_argument("--filtered", dest="filtered", type=int, default=None,
                   help="mixed team: only K of the moving robots run the safety layer (robots "
                   "0..K-1 unless --filtered-random), the others follow their default "
                   "controller and do not cooperate; any policy (default: all robots)")
    g.add_argument("--filtered-random", action="store_true",
                   help="draw the K filtered robots at random per episode")
    g.add_argument("--no-stop-and-stay", action="store_true",
                   help="robots that reach their goal leave the arena instead of staying")
    g.add_argument("--seed", type=seed_value, default=0,
                   help=f"random seed, 0 .. {checks.MAX_SEED} (0)")


def sim_config(args: argparse.Namespace) -> Any:
    """The SimConfig of the robot profile and timing options (:func:`add_profile_args`):
    ``--profile A,B,...`` a team (``SimConfig.team``, robot i the (i mod k)-th), and with
    ``--scenario custom`` and one scene file the robots it names
    (:func:`lrcam.scenarios.custom.scene_sim`)."""
    from lrcam.config import SimConfig, load_team

    try:
        team = load_team(args.profile, args.v_max, args.w_max, args.accel_max, args.alpha_max)
    except ValueError as err:
        raise CliError(f"--profile: {err}" if "," in args.profile else str(err)) from None
    given = {k: getattr(args, k, None) for k in ("obs_delay", "cmd_delay", "pos_noise",
                                                 "heading_noise")}
    try:
        sim = SimConfig(team=team, **{k: v for k, v in given.items() if v is not None})
    except ValueError as err:
        raise CliError(str(err).replace("obs_delay", "--obs-delay")
                       .replace("cmd_delay", "--cmd-delay")) from None
    files = getattr(args, "scenario_file", None) or []
    if getattr(args, "scenario", None) == "custom" and len(files) == 1 and not Path(
            files[0]).is_dir():
        from lrcam.scenarios.custom import scene_sim

        sim = scene_sim(files[0], sim)
    return sim


def scenario_config(args: argparse.Namespace, num_agents: int | None = None) -> Any:
    """The scenario of the options in ``args``; ``num_agents`` overrides ``--agents``."""
    from lrcam import scenarios

    name = args.scenario
    agents = args.agents if num_agents is None else num_agents
    options: dict[str, Any] = {
        "num_frozen": args.frozen,
        "stop_and_stay": not args.no_stop_and_stay,
        "num_filtered": args.filtered,
        "filtered_random": args.filtered_random,
    }
    check_team(args)
    if name == "custom":
        check_custom(args)
        if suite_paths(args) is not None:
            raise CliError("--scenario-file takes one file here (several files or a folder: "
                           "lrcam evaluate)")
        options["path"] = args.scenario_file[0]
        options["num_agents"] = agents or 0
    else:
        if args.scenario_file:
            raise CliError(f"--scenario-file is only for --scenario custom, not {name!r}")
        options["num_agents"] = agents  # None: the scenario's own default
        for flag, scenes in _SCENE_OPTIONS.items():
            value = getattr(args, flag)
            if value is None:
                continue
            if name not in scenes:
                raise CliError(f"--{flag} applies to {_scenes(scenes)}, "
                               f"not {name!r}")
            options[flag] = value
        if args.preset is not None and (args.density is not None or args.side is not None):
            raise CliError("--preset names a density: give --preset, --density or --side, "
                           "not two of them")
    return scenarios.make_config(name, **options)


# Options of one scenario only: the flag (its dest) and the scenario. The value keeps the
# scenario config's field name.
_SCENE_OPTIONS = {"radius": ("difficult",), "preset": ("random",),
                  "density": ("random", "warehouse", "shelves"), "side": ("random", "clutter"),
                  "heading": ("random",), "controllers": ("random",),
                  "lanes": ("warehouse", "shelves")}


def _scenes(names: tuple[str, ...]) -> str:
    """'the warehouse scenario', 'the random, warehouse and shelves scenarios'."""
    if len(names) == 1:
        return f"the {names[0]} scenario"
    return f"the {', '.join(names[:-1])} and {names[-1]} scenarios"


def check_custom(args: argparse.Namespace) -> None:
    """The options of ``--scenario custom`` that need no file read."""
    if not args.scenario_file:
        raise CliError("--scenario custom needs --scenario-file FILE.toml")
    if args.frozen:
        raise CliError("--frozen does not apply to custom scenarios (set frozen in the file)")
    for flag, scenes in _SCENE_OPTIONS.items():
        if getattr(args, flag) is not None:
            raise CliError(f"--{flag} applies to {_scenes(scenes)}, not "
                           "'custom'")


def check_team(args: argparse.Namespace) -> None:
    """The mixed-team options ``--filtered K`` and ``--filtered-random``."""
    if args.filtered_random and args.filtered is None:
        raise CliError("--filtered-random needs --filtered K")
    if args.filtered is not None and args.filtered < 0:
        raise CliError(f"--filtered must be >= 0, got {args.filtered}")


def suite_paths(args: argparse.Namespace) -> list[str] | None:
    """The ``--scenario-file`` paths when they name a fixed test suite (several files, or a
    folder), else None (one file, or none)."""
    files = list(args.scenario_file or [])
    if len(files) > 1 or (len(files) == 1 and Path(files[0]).is_dir()):
        return files
    return None


def add_cluster_args(p: argparse.ArgumentParser, what: str = "cells") -> None:
    """``--workers`` and ``--address``: run the command's independent {what} on Ray."""
    g = p.add_argument_group("Ray (pip install 'lrcam[cluster]'; docs/cluster.md)")
    g.add_argument("--workers", type=positive_int, help=f"run the {what} as Ray tasks on a "
                   "local Ray of N worker processes, bound to 127.0.0.1")
    g.add_argument("--address", help=f"run the {what} on the Ray cluster at ADDR (e.g. "
                   "ray://head:10001 or head:6379)")


@contextmanager
def cluster_jobs(args: argparse.Namespace) -> Iterator[Any]:
    """The :data:`lrcam.cluster.jobs.JobMap` the options ask for: this process alone (neither
    option), or Ray tasks in a session started (and stopped) around the block."""
    from lrcam.cluster.jobs import serial

    if args.workers is None and args.address is None:
        yield serial
        return
    if args.workers is not None and args.address is not None:
        raise CliError("--workers starts a local Ray; --address joins a cluster: give one")
    from lrcam.cluster.session import ray_session
    from lrcam.cluster.tasks import ray_map

    with ray_session(args.address, args.workers) as ray:
        yield ray_map(ray)


# ----------------------------------------------------------------------------------------------
# output


def check_output(path: str | None, option: str, suffix: str | None = None, *,
                 folder: bool = False, make_folders: bool = True) -> None:
    """Check an output option before any work is done, so that a bad path is refused at once
    rather than after minutes of work: one CliError line naming the option and the path.

    ``folder``: the path is a folder to write into (it may exist; it must not be a file).
    Otherwise it is a file: not an existing folder, and ending in ``suffix`` (e.g. ".png",
    letter case ignored) when given. Either way the nearest existing folder on the way to it
    must be writable; with ``make_folders=False`` a file's own folder must exist already. Only
    the names the user gave are shown, never a temporary file's. ``None`` (option not given)
    passes. A file may be a symbolic link (the file it points to is written), but not a name
    longer than the filesystem allows nor an existing device, FIFO or socket.
    """
    if path is None:
        return
    target = Path(path)
    if folder:
        if target.exists() and not target.is_dir():
            raise CliError(f"{option} {path!r} exists and is not a folder")
    else:
        _check_file(target, path, option)
        if suffix is not None and target.suffix.lower() != suffix:
            raise CliError(f"{option} must name a {suffix} file, got {path!r}")
    parent = target.resolve() if folder else target.resolve().parent
    if not make_folders and not folder and not parent.is_dir():
        raise CliError(f"cannot write {path!r}: folder {str(parent)!r} does not exist")
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise CliError(f"cannot write {path!r}: {str(parent)!r} is not a writable folder")


def _check_file(target: Path, path: str, option: str) -> None:
    """An output file's own name: not a folder, not too long for its folder's filesystem, and
    where it exists (through a link) a regular file, as :func:`lrcam.io.real_target` needs."""
    if path.endswith(("/", os.sep)):
        raise CliError(f"{option} {path!r} is a folder; it must name a file")
    real = Path(os.path.realpath(target))
    size, limit = len(os.fsencode(real.name)), name_max(real.parent)
    if size > limit:
        raise CliError(f"{option} {checks.shown(path)}: its file name is {size} bytes, more "
                       f"than the {limit} its folder allows")
    try:
        mode = real.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):
        return  # a new file; its folder is checked next
    except OSError as err:  # e.g. a loop of symbolic links
        raise CliError(f"cannot write {path!r}: {err.strerror}") from None
    if stat.S_ISDIR(mode):
        raise CliError(f"{option} {path!r} is a folder; it must name a file")
    if not stat.S_ISREG(mode):
        raise CliError(f"{option} {path!r} is not a regular file")


def write_json(path: str | Path, obj: Any) -> None:
    atomic_write_json(path, obj)


def print_result(result: dict[str, Any], as_json: bool, keys: list[str] | None = None,
                 width: int = 24, digits: int = 3) -> None:
    """One JSON object, or one ``key: value`` line per key (all keys by default), floats with
    thousands separators and ``digits`` decimals."""
    if as_json:
        print(json.dumps(result))
        return
    for k in result if keys is None else keys:
        v = result.get(k)
        print(f"{k:>{width}}: {v:,.{digits}f}" if isinstance(v, float) else f"{k:>{width}}: {v}")
