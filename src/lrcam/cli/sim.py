"""``lrcam simulate`` (one episode), ``lrcam evaluate`` (metrics over trials) and ``lrcam compare``
(several policies and team sizes on the same seeds).

``register(subparsers)`` adds the three commands; each handler returns the exit code and raises
``ValueError`` (one line) for bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from lrcam.cli.common import (
    CliError,
    add_profile_args,
    add_scenario_args,
    check_custom,
    check_output,
    check_team,
    positive_int,
    scenario_config,
    sim_config,
    suite_paths,
    write_json,
)


def register(sub: Any) -> None:
    p = sub.add_parser("simulate", help="run one episode and print each robot's outcome")
    add_scenario_args(p)
    add_profile_args(p)
    p.add_argument("--policy", default="none", help="who steers (none, ...; see evaluate)")
    add_policy_args(p)
    p.add_argument("--plot", help="write the trajectories to this PNG")
    p.add_argument("--gif", help="write an animation to this GIF")
    p.add_argument("--gif-speed", type=_gif_speed, default=None, metavar="X",
                   help="playback speed of --gif, X times real time (default: 2, faster where "
                   "an episode is longer than 20 s: a GIF holds at most 200 frames)")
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
    p.add_argument("--failures", metavar="DIR",
                   help="for each episode with a collision or timeout, write its trajectory "
                   "figure and a JSON record (who failed, how, against whom) to DIR")
    p.add_argument("--failures-max", type=positive_int, default=None,
                   help="record at most this many failing episodes (20)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("compare", help="several policies and team sizes on the same seeds")
    add_scenario_args(p, team_sizes=True)
    add_profile_args(p)
    p.add_argument("--policies", default="none", help="comma-separated policy names")
    add_policy_args(p)
    p.add_argument("--trials", type=positive_int, default=100, help="episodes per repeat (100)")
    p.add_argument("--repeats", type=positive_int, default=5, help="repeats (5)")
    p.add_argument("--out", required=True, help="folder for results.json, results.md, figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_compare)


def add_policy_args(p: argparse.ArgumentParser) -> None:
    """One flag per policy option (:mod:`lrcam.policy_options`), its help from the field."""
    from lrcam.options import flag
    from lrcam.policy_options import policy_options

    g = p.add_argument_group("policy options (docs/lrcam.md has the table)")
    for o in policy_options():
        kwargs: dict[str, Any] = {"dest": o.name, "default": None, "help": o.help}
        if o.default is False and o.spec.choices is None:
            kwargs.update(action="store_const", const=True)
        elif o.spec.choices is not None:
            kwargs["choices"] = o.spec.choices
        else:
            kwargs["type"] = _reader(o.spec.read)
        g.add_argument(flag(o.name), **kwargs)


def _gif_speed(text: str) -> float:
    """--gif-speed: a playback speed (x real time) within lrcam.animation's bounds."""
    from lrcam.animation import check_speed
    from lrcam.checks import read_number
    from lrcam.cli.common import argument

    return argument(lambda t: check_speed(read_number(t)), text)


def _reader(read: Any) -> Any:
    """An argparse type from an option's reader (its ValueError as argparse's usage error)."""
    from lrcam.cli.common import argument

    return lambda text: argument(read, text)


def _policy(name: str, sim: Any, args: argparse.Namespace) -> Any:
    """The policy ``--policy NAME`` with the policy options given; an option of another policy
    is one line naming the policies that take it."""
    from lrcam.options import flag
    from lrcam.policies import make_policy
    from lrcam.policy_options import OPTIONS, policy_options

    options: dict[str, Any] = {}
    for o in policy_options():
        value = getattr(args, o.name, None)
        if value is None:
            continue
        if name in OPTIONS and name not in o.policies:
            raise CliError(f"{flag(o.name)} applies to --policy {' or '.join(o.policies)}, "
                           f"not {name!r}")
        options[o.name] = o.spec.read(value) if o.spec.choices is not None else value
    return make_policy(name, sim, **options)


def _check_scene(cfg: Any, sim: Any) -> None:
    """One episode of the scene sampled, so that every bound a batch must keep (its time limit
    and coordinates, :func:`lrcam.scenarios.base.check_spec`) is refused before a policy is
    built: building one may solve an HJ table for minutes."""
    import jax

    from lrcam import scenarios

    scenarios.sample(jax.random.key(0), cfg, sim, 1)


def _check_agents(n: int | None) -> None:
    """--agents within lrcam.limits.MAX_AGENTS (the same bound for every command)."""
    from lrcam.limits import MAX_AGENTS

    if n is not None and not 1 <= n <= MAX_AGENTS:
        raise CliError(f"agent count must be in [1, {MAX_AGENTS}], got {n}")


# ----------------------------------------------------------------------------------------------
# simulate


def cmd_simulate(args: argparse.Namespace) -> int:
    from lrcam import scenarios
    from lrcam.evaluation import repeat_keys, run_policy
    from lrcam.metrics import summarise

    check_output(args.plot, "--plot", ".png")
    check_output(args.gif, "--gif", ".gif")
    if args.gif_speed is not None and args.gif is None:
        raise CliError("--gif-speed applies only with --gif FILE")
    _check_agents(args.agents)
    sim = sim_config(args)
    cfg = scenario_config(args)
    # The same keys as the first trial of `lrcam evaluate --seed S` (same episode); the scene
    # first, so that its bounds are refused before the policy is built (an HJ solve may be).
    k_spec, k_run = repeat_keys(args.seed, 0)
    spec = scenarios.sample(k_spec, cfg, sim, 1)
    policy = _policy(args.policy, sim, args)
    state, traj = run_policy(policy, sim, spec, k_run, record=True)
    assert traj is not None
    turn = " in turn" if len(sim.team) < spec.num_agents else ""
    robots = f" ({sim.team_names()}{turn})" if sim.mixed_models else ""
    print(f"{args.scenario} scenario, {spec.num_agents} robots{robots}, seed {args.seed}, "
          f"policy {args.policy}, time limit {float(spec.time_limit[0]):.1f} s")
    _print_outcomes(spec, state, sim)
    s = summarise(spec, state)
    print(f"success {s.success_rate:.2f}  collisions {s.collision_rate:.2f}  timeouts "
          f"{s.timeout_rate:.2f}  restrictiveness {s.restrictiveness:.2f}  "
          f"min separation {s.min_separation_m:.3f} m")
    if args.plot or args.gif:
        from lrcam import plotting

        scene = f"{args.scenario}, {spec.num_agents} robots, seed {args.seed}"
        if args.plot:
            plotting.plot_trajectories(sim, spec, traj, args.plot, title=f"{scene}, {args.policy}")
            print(f"wrote {args.plot}")
        if args.gif:
            plan = plotting.animate_trajectories(sim, spec, traj, args.gif, speed=args.gif_speed,
                                                 policy=args.policy, title=scene)
            print(f"wrote {args.gif} ({len(plan.frames)} frames, {plan.explain(sim.dt)})")
    return 0


def _print_outcomes(spec: Any, state: Any, sim: Any) -> None:
    """One line per robot of the (single) episode: its status and finish time (and, in a team
    of mixed models, its model)."""
    import numpy as np

    from lrcam.env import STATUS_NAMES

    status = np.asarray(state.status[0])
    finish = np.asarray(state.stats.finish_time[0])
    nominal = np.asarray(spec.nominal_time[0])
    for i, code in enumerate(status):
        model = f" ({sim.robot(i).name})" if sim.mixed_models else ""
        line = f"  robot {i}{model}: {STATUS_NAMES[code]}"
        if np.isfinite(finish[i]):
            line += f" at {finish[i]:.1f} s"
        if STATUS_NAMES[code] == "reached":
            line += f" (straight line {nominal[i]:.1f} s)"
        print(line)


# ----------------------------------------------------------------------------------------------
# evaluate / compare


def cmd_evaluate(args: argparse.Namespace) -> int:
    """One scene (``evaluate``) or a fixed test suite of custom files (``evaluate_suite``)."""
    from lrcam.evaluation import evaluate, format_table

    _check_agents(args.agents)
    check_output(args.json, "--json", ".json", make_folders=False)
    recorder = _failure_recorder(args)  # checks the folder before any work
    sim = sim_config(args)
    paths = suite_paths(args) if args.scenario == "custom" else None
    if paths is not None:
        check_custom(args)
        check_team(args)
    else:
        cfg = scenario_config(args)
        _check_scene(cfg, sim)
    policy = _policy(args.policy, sim, args)
    hook = None if recorder is None else recorder(policy, sim)
    result: Any
    if paths is not None:
        from lrcam.suites import evaluate_suite, format_suite_table

        result = evaluate_suite(policy, paths, sim, trials=args.trials, repeats=args.repeats,
                                seed=args.seed, progress=not args.quiet,
                                num_agents=args.agents or 0,
                                stop_and_stay=not args.no_stop_and_stay,
                                num_filtered=args.filtered,
                                filtered_random=args.filtered_random, on_batch=hook)
        print(format_suite_table(result))
    else:
        result = evaluate(policy, args.scenario, cfg, sim, trials=args.trials,
                          repeats=args.repeats, seed=args.seed, progress=not args.quiet,
                          on_batch=hook)
        print(format_table([result]))
    if args.json:
        write_json(args.json, result.as_dict())
        print(f"wrote {args.json}")
    if hook is not None:
        _report_failures(hook, args.failures)
    return 0


def _failure_recorder(args: argparse.Namespace) -> Any:
    """None, or a factory ``(policy, sim) -> FailureRecorder`` for ``--failures DIR``."""
    if args.failures is None:
        if args.failures_max is not None:
            raise CliError("--failures-max applies only with --failures DIR")
        return None
    check_output(args.failures, "--failures", folder=True)
    out = Path(args.failures)
    from lrcam.failures import DEFAULT_MAX, FailureRecorder

    cap = DEFAULT_MAX if args.failures_max is None else args.failures_max
    return lambda policy, sim: FailureRecorder(policy, sim, out, cap)


def _report_failures(recorder: Any, out: str) -> None:
    summary = recorder.finish()
    if summary is None:
        print(f"no collisions or timeouts: nothing written to {out}")
        return
    print(f"wrote {summary['recorded']} failure records (of {summary['failing_episodes']} "
          f"failing episodes) and summary.json to {out}")
    if summary["reproduced"] < summary["recorded"]:
        print(f"warning: {summary['recorded'] - summary['reproduced']} recorded reruns did not "
              "reproduce the first run's outcome (see 'reproduced' in the records)",
              file=sys.stderr)


def cmd_compare(args: argparse.Namespace) -> int:
    from lrcam.evaluation import evaluate, format_table

    names = [p.strip() for p in args.policies.split(",") if p.strip()]
    if not names:
        raise CliError(f"--policies needs at least one name, got {args.policies!r}")
    for n in args.agents:
        _check_agents(n)
    check_output(args.out, "--out", folder=True)
    out = Path(args.out)
    sim = sim_config(args)
    configs = [scenario_config(args, num_agents=n) for n in args.agents]
    for cfg in configs:  # fail fast: a bad option at the last team size, before any run
        _check_scene(cfg, sim)
    policies = [_policy(name, sim, args) for name in names]  # fail fast on unknown names
    results = []
    for cfg in configs:
        for policy in policies:
            results.append(evaluate(policy, args.scenario, cfg, sim, trials=args.trials,
                                    repeats=args.repeats, seed=args.seed,
                                    progress=not args.quiet))
    print(format_table(results))
    _write_comparison(args, out, results)
    print(f"wrote {out}/results.json, results.md, success_rate.png, restrictiveness.png")
    return 0


def _write_comparison(args: argparse.Namespace, out: Path, results: list[Any]) -> None:
    """results.json, results.md and the two bar charts of ``lrcam compare``."""
    from lrcam import plotting
    from lrcam.evaluation import format_markdown
    from lrcam.io import atomic_write_text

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
