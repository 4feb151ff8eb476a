"""The ``lrcam`` command line. Bad input: one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import os

# Before JAX is imported: CPU only (no probing for accelerators), and one XLA CPU thread unless
# the user says otherwise. On this class of machine (2 busy cores) one thread measured as fast as
# the default for the simulator (see docs/performance.md), and it leaves a core for the rest.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import argparse  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from lrcam.cli_types import gate_value, positive_float, positive_int  # noqa: E402
from lrcam.io import atomic_write_text  # noqa: E402


class CliError(ValueError):
    """A bad value given on the command line."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump): ``lrcam simulate: error: ...``, exit 2."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_profile_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("robot profile")
    g.add_argument("--profile", default="burger", help="built-in name (burger, waffle_pi) or a "
                   "TOML file with v_max, w_max, radius (default: burger)")
    g.add_argument("--v-max", type=positive_float, help="override the forward speed [m/s]")
    g.add_argument("--w-max", type=positive_float, help="override the largest turn rate [rad/s]")


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario")
    g.add_argument("--scenario", default="difficult",
                   help="difficult, moderate, crossing (2 robots) or custom")
    g.add_argument("--scenario-file", help="TOML layout for --scenario custom")
    g.add_argument("--agents", type=positive_int, default=None,
                   help="robots per episode (6; crossing: 2)")
    g.add_argument("--radius", type=positive_float, help="difficult: circle radius r [m] (1.7)")
    g.add_argument("--frozen", type=int, default=0, help="robots that never move (0)")
    g.add_argument("--no-stop-and-stay", action="store_true",
                   help="robots that reach their goal leave the arena instead of staying")
    g.add_argument("--seed", type=int, default=0, help="random seed (0)")


def sim_config(args: argparse.Namespace) -> Any:
    from lrcam.config import SimConfig, load_profile

    return SimConfig(profile=load_profile(args.profile, args.v_max, args.w_max))


def scenario_config(args: argparse.Namespace) -> Any:
    from lrcam import scenarios

    name = args.scenario
    options: dict[str, Any] = {
        "num_frozen": args.frozen,
        "stop_and_stay": not args.no_stop_and_stay,
    }
    if name == "custom":
        if not args.scenario_file:
            raise CliError("--scenario custom needs --scenario-file FILE.toml")
        options["path"] = args.scenario_file
        options["num_agents"] = args.agents or 0
        if args.frozen:
            raise CliError("--frozen does not apply to custom scenarios (set frozen in the file)")
    else:
        if args.scenario_file:
            raise CliError(f"--scenario-file is only for --scenario custom, not {name!r}")
        default_n = 2 if name == "crossing" else 6
        options["num_agents"] = default_n if args.agents is None else args.agents
        if args.radius is not None:
            if name != "difficult":
                raise CliError(f"--radius applies to the difficult scenario, not {name!r}")
            options["radius"] = args.radius
    return scenarios.make_config(name, **options)


# ----------------------------------------------------------------------------------------------
# simulate


def cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from lrcam import scenarios
    from lrcam.env import STATUS_NAMES
    from lrcam.evaluation import repeat_keys, run_policy
    from lrcam.metrics import summarise

    sim = sim_config(args)
    cfg = scenario_config(args)
    policy = _policy(args.policy, sim, args)
    for path in (args.plot, args.gif):
        if path:
            _check_writable_or_creatable(path)
    # The same keys as the first trial of `lrcam evaluate --seed S` (same episode).
    k_spec, k_run = repeat_keys(args.seed, 0)
    spec = scenarios.sample(k_spec, cfg, sim, 1)
    state, traj = run_policy(policy, sim, spec, k_run, record=True)
    assert traj is not None
    status = np.asarray(state.status[0])
    finish = np.asarray(state.stats.finish_time[0])
    nominal = np.asarray(spec.nominal_time[0])
    print(f"{args.scenario} scenario, {spec.num_agents} robots, seed {args.seed}, "
          f"policy {args.policy}, time limit {float(spec.time_limit[0]):.1f} s")
    for i, code in enumerate(status):
        line = f"  robot {i}: {STATUS_NAMES[code]}"
        if np.isfinite(finish[i]):
            line += f" at {finish[i]:.1f} s"
        if STATUS_NAMES[code] == "reached":
            line += f" (straight line {nominal[i]:.1f} s)"
        print(line)
    s = summarise(spec, state)
    print(f"success {s.success_rate:.2f}  collisions {s.collision_rate:.2f}  timeouts "
          f"{s.timeout_rate:.2f}  restrictiveness {s.restrictiveness:.2f}  "
          f"min separation {s.min_separation_m:.3f} m")
    if args.plot or args.gif:
        from lrcam import plotting

        title = f"{args.scenario}, {spec.num_agents} robots, seed {args.seed}, {args.policy}"
        if args.plot:
            plotting.plot_trajectories(sim, spec, traj, args.plot, title=title)
            print(f"wrote {args.plot}")
        if args.gif:
            plotting.animate_trajectories(sim, spec, traj, args.gif)
            print(f"wrote {args.gif}")
    return 0


# ----------------------------------------------------------------------------------------------
# evaluate / compare


def _agent_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected agent counts like 3,4,5,6, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected agent counts like 3,4,5,6, got {text!r}")
    return values


def _check_agents(n: int) -> None:
    from lrcam.evaluation import MAX_AGENTS

    if not 1 <= n <= MAX_AGENTS:
        raise CliError(f"agent count must be in [1, {MAX_AGENTS}], got {n}")


def _check_writable(path: str) -> None:
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise CliError(f"cannot write {path!r}: folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise CliError(f"cannot write {path!r}: folder {str(parent)!r} is not writable")


def _check_writable_or_creatable(path: str) -> None:
    """The file's folder exists and is writable, or can be created."""
    parent = Path(path).resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise CliError(f"cannot write {path!r}: {str(parent)!r} is not a writable folder")


def add_policy_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("policy options")
    g.add_argument("--checkpoint", help="lrcam / lrcam-shield: policy checkpoint (default: the "
                   "one shipped in the package)")
    g.add_argument("--lrcam-agents", type=int, default=None,
                   help="lrcam: only the first K robots use LR-CAM, the others their default")
    g.add_argument("--top-k", type=int, default=None,
                   help="lrcam: observe only the K most critical neighbours")
    g.add_argument("--gate", type=gate_value, default=None,
                   help="lrcam: override only while the smallest safety value is below this "
                   "(0.3; inf = the bare network)")
    g.add_argument("--tau", type=float, default=None, help="hj-rule: trigger value (0.3)")


def _policy(name: str, sim: Any, args: argparse.Namespace) -> Any:
    from lrcam.policies import make_policy

    options: dict[str, Any] = {}
    for opt in ("checkpoint", "lrcam_agents", "top_k", "gate", "tau"):
        value = getattr(args, opt, None)
        if value is not None:
            options[opt] = value
    lrcam_only = {"checkpoint", "lrcam_agents", "top_k", "gate"}
    if name not in ("lrcam", "lrcam-shield") and lrcam_only & set(options):
        bad = sorted(lrcam_only & set(options))[0].replace("_", "-")
        raise CliError(f"--{bad} applies to --policy lrcam or lrcam-shield, not {name!r}")
    if name != "hj-rule" and "tau" in options:
        raise CliError(f"--tau applies to --policy hj-rule, not {name!r}")
    if options.get("lrcam_agents", 0) < 0:
        raise CliError(f"--lrcam-agents must be >= 0, got {options['lrcam_agents']}")
    if options.get("top_k", 1) < 1:
        raise CliError(f"--top-k must be >= 1, got {options['top_k']}")
    return make_policy(name, sim, **options)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from lrcam.evaluation import evaluate, format_table

    if args.agents is not None:
        _check_agents(args.agents)
    if args.json:
        _check_writable(args.json)
    sim = sim_config(args)
    cfg = scenario_config(args)
    policy = _policy(args.policy, sim, args)
    result = evaluate(policy, args.scenario, cfg, sim, trials=args.trials, repeats=args.repeats,
                      seed=args.seed, progress=not args.quiet,
                      group_size=args.lrcam_agents or 0)
    print(format_table([result]))
    if args.json:
        write_json(args.json, result.as_dict())
        print(f"wrote {args.json}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from lrcam import plotting
    from lrcam.evaluation import evaluate, format_markdown, format_table

    names = [p.strip() for p in args.policies.split(",") if p.strip()]
    if not names:
        raise CliError(f"--policies needs at least one name, got {args.policies!r}")
    for n in args.agents:
        _check_agents(n)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {args.out!r} exists and is not a folder")
    sim = sim_config(args)
    policies = [_policy(name, sim, args) for name in names]  # fail fast on unknown names
    results = []
    for n in args.agents:
        cfg = scenario_config(_with(args, agents=n))
        for policy in policies:
            results.append(evaluate(policy, args.scenario, cfg, sim, trials=args.trials,
                                    repeats=args.repeats, seed=args.seed,
                                    progress=not args.quiet))
    print(format_table(results))
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", [r.as_dict() for r in results])
    header = (f"# {args.scenario} scenario, {args.trials} trials x {args.repeats} repeats, "
              f"seed {args.seed}\n\nmean ± std over repeats\n\n")
    atomic_write_text(out / "results.md", header + format_markdown(results))
    title = f"{args.scenario}, {args.trials} trials x {args.repeats} repeats"
    plotting.plot_metric_bars(results, "success_rate", out / "success_rate.png",
                              "success rate", title)
    plotting.plot_metric_bars(results, "restrictiveness", out / "restrictiveness.png",
                              "restrictiveness factor", title)
    print(f"wrote {out}/results.json, results.md, success_rate.png, restrictiveness.png")
    return 0


def _with(args: argparse.Namespace, **changes: Any) -> argparse.Namespace:
    ns = argparse.Namespace(**vars(args))
    for k, v in changes.items():
        setattr(ns, k, v)
    return ns


# ----------------------------------------------------------------------------------------------
# bench


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_sim

    result = bench_sim(
        num_agents=args.agents,
        num_envs=args.envs,
        num_steps=args.steps,
        repeats=args.repeats,
        with_vmas=not args.no_vmas,
    )
    _print_result(result, args.json, ["agent_steps_per_s", "vmas_agent_steps_per_s",
                                       "ratio_vs_vmas"])
    return 0


def cmd_bench_hj(args: argparse.Namespace) -> int:
    from lrcam.bench import bench_hj

    result = bench_hj(args.batch, args.repeats, with_peer=not args.no_peer)
    _print_result(result, args.json, list(result))
    return 0


def _print_result(result: dict[str, Any], as_json: bool, keys: list[str]) -> None:
    if as_json:
        print(json.dumps(result))
        return
    for k in keys:
        v = result.get(k)
        print(f"{k:>28}: {v:,.1f}" if isinstance(v, float) else f"{k:>28}: {v}")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="lrcam",
        description="Least-restrictive multi-robot collision avoidance (LR-CAM).",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("simulate", help="run one episode and print each robot's outcome")
    add_scenario_args(p)
    add_profile_args(p)
    p.add_argument("--policy", default="none", help="who steers (none, ...; see evaluate)")
    add_policy_args(p)
    p.add_argument("--plot", help="write the trajectories to this PNG")
    p.add_argument("--gif", help="write an animation to this GIF")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("evaluate", help="success, collisions, restrictiveness over trials")
    add_scenario_args(p)
    add_profile_args(p)
    p.add_argument("--policy", default="none",
                   help="none, hj-pairwise, hj-mip, hj-rule, orca, lrcam, lrcam-shield")
    add_policy_args(p)
    p.add_argument("--trials", type=positive_int, default=100, help="episodes per repeat (100)")
    p.add_argument("--repeats", type=positive_int, default=5, help="repeats (5)")
    p.add_argument("--json", help="write the result as one JSON object to this file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("compare", help="several policies and team sizes on the same seeds")
    add_scenario_args(p)
    add_profile_args(p)
    p.add_argument("--policies", default="none", help="comma-separated policy names")
    add_policy_args(p)
    p.set_defaults(agents=[3, 4, 5, 6])
    for action in p._actions:
        if action.dest == "agents":
            action.type = _agent_list
            action.help = "comma-separated agent counts (3,4,5,6)"
    p.add_argument("--trials", type=positive_int, default=100, help="episodes per repeat (100)")
    p.add_argument("--repeats", type=positive_int, default=5, help="repeats (5)")
    p.add_argument("--out", required=True, help="folder for results.json, results.md, figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_compare)

    from lrcam import cli_hj, cli_train

    cli_hj.register(sub)
    cli_train.register(sub, positive_int)
    from lrcam import cli_ros; cli_ros.register(sub, positive_int)  # noqa: E702, I001
    from lrcam import cli_reproduce; cli_reproduce.register(sub, positive_int)  # noqa: E702, I001

    bench = sub.add_parser("bench", help="measure speed").add_subparsers(dest="what",
                                                                            metavar="WHAT")
    bench.required = True
    b = bench.add_parser("sim", help="simulator agent-steps per second, against VMAS")
    b.add_argument("--agents", type=positive_int, default=6)
    b.add_argument("--envs", type=positive_int, default=1024)
    b.add_argument("--steps", type=positive_int, default=128)
    b.add_argument("--repeats", type=positive_int, default=5)
    b.add_argument("--no-vmas", action="store_true", help="skip the VMAS comparison")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(func=cmd_bench_sim)
    cli_train.add_bench(bench, positive_int)
    b = bench.add_parser("hj", help="HJ value + gradient lookups per second")
    cli_hj.add_bench_hj_args(b)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(func=cmd_bench_hj)
    return parser


def _version() -> str:
    from lrcam import __version__

    return f"lrcam {__version__}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, --version, or a one-line usage error (code 2)
        return int(exit_.code or 0)
    try:
        return int(args.func(args))
    except ValueError as err:  # bad input anywhere below: one line, exit code 2
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"lrcam: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if not _INTERRUPTED.is_set():  # the console script's handler has already said so
            print("lrcam: interrupted", file=sys.stderr)
        return 130
    except OSError as err:
        print(f"lrcam: error: {err}", file=sys.stderr)
        return 2


_INTERRUPTED = threading.Event()


def _on_sigint(signum: int, frame: Any) -> None:
    """Ctrl-C: say so, raise KeyboardInterrupt, and make sure the process really ends.

    Python delivers the KeyboardInterrupt at whatever bytecode runs next; when that is inside a
    JAX garbage-collection callback, the exception is printed as "ignored" and swallowed, and the
    run would go on. A watchdog ends the process 3 s later if the normal path has not.
    """
    if _INTERRUPTED.is_set():
        os._exit(130)  # a second Ctrl-C: leave now
    _INTERRUPTED.set()
    print("lrcam: interrupted", file=sys.stderr, flush=True)
    watchdog = threading.Timer(3.0, os._exit, args=(130,))
    watchdog.daemon = True
    watchdog.start()
    raise KeyboardInterrupt


def console_main() -> None:
    """The `lrcam` console script."""
    signal.signal(signal.SIGINT, _on_sigint)
    code = main()
    if code == 130:
        # After an interrupt in the middle of a JIT compilation, JAX's finalisers can crash the
        # interpreter at shutdown (exit -11 instead of 130): leave without running them. Every
        # file lrcam writes is written atomically, so nothing is lost by skipping them.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(code)


def write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


if __name__ == "__main__":
    console_main()
