"""``lrcam curve``: safety against observation delay and pose noise, one line per policy
(:mod:`lrcam.curve`; docs/results/delay-curve.md)."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from lrcam.cli.common import (
    CliError,
    add_profile_args,
    add_scenario_args,
    check_output,
    non_negative_float,
    policy_list,
    positive_int,
    sim_config,
)

DEFAULT_POLICIES = "none,hj-pairwise,hj-rule,orca,lrcam"
DEFAULT_DELAYS = "0,0.1,0.2,0.3,0.4,0.5"
DEFAULT_NOISES = "0,0.025,0.05,0.075,0.1"


def register(sub: Any) -> None:
    from lrcam.cli.sim import add_policy_args

    p = sub.add_parser("curve", help="collision and success rate against observation delay "
                       "and pose noise, one line per policy (results.json, results.md, "
                       "curve.png; resumable)",
                       description="Each policy on the same episodes at every observation "
                       "delay (at the default noise) and every pose noise (heading noise [rad] "
                       "= position noise [m], at zero delay). Scene default: random dense "
                       "N = 16.")
    p.add_argument("--out", required=True, help="folder for results.json, results.md, "
                   "curve.png and points/ (each point's saved result: a rerun reuses it)")
    p.add_argument("--policies", default=DEFAULT_POLICIES,
                   help=f"comma-separated policy names ({DEFAULT_POLICIES})")
    p.add_argument("--obs-delays", default=DEFAULT_DELAYS, metavar="S,...",
                   help="observation delays [s], whole multiples of the 0.1 s control period "
                   f"({DEFAULT_DELAYS})")
    p.add_argument("--pos-noises", default=DEFAULT_NOISES, metavar="M,...",
                   help="position noise std [m], each with the same heading noise std [rad] "
                   f"({DEFAULT_NOISES})")
    p.add_argument("--trials", type=positive_int, default=40, help="episodes per repeat (40)")
    p.add_argument("--repeats", type=positive_int, default=1, help="repeats per point (1)")
    p.add_argument("--quiet", action="store_true", help="no line per point")
    add_scenario_args(p)
    p.set_defaults(scenario="random")
    add_profile_args(p, timing=False)
    g = p.add_argument_group("fixed timing")
    g.add_argument("--cmd-delay", type=non_negative_float, default=0.0, metavar="S",
                   help="command delay at every point [s], whole periods (0)")
    add_policy_args(p)
    p.set_defaults(func=cmd_curve)


def number_list(text: str, option: str, what: str) -> list[float]:
    """Comma-separated non-negative numbers, none twice; one CliError line otherwise."""
    from lrcam.checks import non_negative_float as check
    from lrcam.checks import read_number

    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise CliError(f"{option} needs at least one {what}, got {text!r}")
    try:
        values = [check(read_number(t), what) for t in items]
    except ValueError as err:
        raise CliError(f"{option}: {err}") from None
    if len(set(values)) < len(values):
        raise CliError(f"{option} names a value twice: {text!r}")
    return values


def _policy_options(names: list[str], args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Each policy's options from the policy flags given (a flag applies to the policies that
    take it; one that none of them takes is one line)."""
    from lrcam.options import flag
    from lrcam.policy_options import policy_options

    out: dict[str, dict[str, Any]] = {name: {} for name in names}
    for o in policy_options():
        value = getattr(args, o.name, None)
        if value is None:
            continue
        takers = [n for n in names if n in o.policies]
        if not takers:
            raise CliError(f"{flag(o.name)} applies to {' or '.join(o.policies)}, none of "
                           "them in --policies")
        for n in takers:
            out[n][o.name] = o.spec.read(value) if o.spec.choices is not None else value
    return out


def _scene(args: argparse.Namespace) -> Any:
    """The scenario config; random defaults to the dense preset at 16 robots."""
    from lrcam.cli.common import scenario_config

    if args.scenario == "random":
        if args.preset is None and args.density is None and args.side is None:
            args.preset = "dense"
        if args.agents is None:
            args.agents = 16
    return scenario_config(args)


def _command(args: argparse.Namespace, names: list[str], delays: list[float],
             noises: list[float]) -> str:
    """The command line that makes this curve again (the values as resolved)."""
    parts = ["lrcam", "curve", "--out", args.out, "--policies", ",".join(names),
             "--obs-delays", ",".join(f"{d:g}" for d in delays),
             "--pos-noises", ",".join(f"{n:g}" for n in noises),
             "--trials", str(args.trials), "--repeats", str(args.repeats),
             "--scenario", args.scenario]
    for flag in ("agents", "preset", "density", "side", "radius"):
        if getattr(args, flag, None) is not None:
            parts += [f"--{flag}", str(getattr(args, flag))]
    parts += ["--seed", str(args.seed)]
    if args.profile != "burger":
        parts += ["--profile", args.profile]
    if args.cmd_delay:
        parts += ["--cmd-delay", f"{args.cmd_delay:g}"]
    return " ".join(shlex.quote(p) for p in parts)


def cmd_curve(args: argparse.Namespace) -> int:
    from lrcam import curve as lib
    from lrcam.cli.sim import _check_agents, _check_scene

    check_output(args.out, "--out", folder=True)
    names = policy_list(args.policies)
    delays = number_list(args.obs_delays, "--obs-delays", "delay")
    noises = number_list(args.pos_noises, "--pos-noises", "noise")
    _check_agents(args.agents)
    cfg = _scene(args)
    base = sim_config(args)  # the robot and --cmd-delay; delay and noise are the sweep's
    try:
        pts = lib.points(base, delays, noises)
    except ValueError as err:
        raise CliError(f"--obs-delays: {err}".replace("obs_delay", "delay")) from None
    _check_scene(cfg, base)
    spec = lib.Curve(_policy_options(names, args), args.scenario, cfg, base, args.trials,
                     args.repeats, args.seed)
    from lrcam.policies import make_policy

    for name, options in spec.policies.items():  # a bad option, before any point runs
        make_policy(name, base, **options)
    out = Path(args.out)
    total = len(pts) * len(names)
    count = [0]

    def done(record: dict[str, Any], reused: bool) -> None:
        count[0] += 1
        if args.quiet:
            return
        r = record["result"]
        print(f"[{count[0]}/{total}] {record['policy']} obs {record['obs_delay']:g} s, noise "
              f"{record['pos_noise']:g}: success {r['success_rate']['mean']:.3f}, collisions "
              f"{r['collision_rate']['mean']:.3f}"
              + (" (saved)" if reused else f" ({record['wall_s']:.1f} s)"),
              file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    records = lib.run_curve(out, spec, pts, done)
    scene = " ".join(str(v) for v in (args.scenario, args.preset) if v)
    title = (f"{scene} N={getattr(cfg, 'num_agents', '?')}, {args.trials} trials x "
             f"{args.repeats} repeat{'s' if args.repeats > 1 else ''} per point, seed "
             f"{args.seed}")
    command = _command(args, names, delays, noises)
    lib.write_outputs(out, records, spec, title, command, round(time.perf_counter() - t0, 1))
    print(f"wrote {out}/results.json, results.md, curve.png ({total} points)")
    return 0
