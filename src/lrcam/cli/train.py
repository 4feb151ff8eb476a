"""``lrcam train`` (meta-training, resumable), ``lrcam adapt`` (the meta-test) and
``lrcam plot training``.

``register(subparsers)`` adds the commands; handlers return the exit code and raise
``ValueError`` (one line) for bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from lrcam.cli.common import check_output, positive_int

PROFILE_HELP = ("the robot: a built-in name (burger, waffle_pi) or a profile .toml file with "
                "v_max, w_max, radius")


def register(sub: Any) -> None:
    p = sub.add_parser("train", help="meta-train an LR-CAM policy (resumable)")
    p.add_argument("--config", help="TOML file overriding the documented defaults (with "
                   "--resume: optional, and it may change only iterations and time_budget_min)")
    p.add_argument("--out", required=True, help="run folder (checkpoints, metrics, config)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out with its own saved config")
    p.add_argument("--iterations", type=positive_int, help="override the config's iterations")
    p.add_argument("--profile", help=PROFILE_HELP + " (default: the config's profile, burger "
                   "unless it sets one; with --resume it must be the run's)")
    p.add_argument("--init", help="start from this policy's weights (fine-tuning) instead of a "
                   "fresh initialisation; its model settings must match the config's")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("adapt", help="adapt a policy to a new task (the paper's meta-test)")
    p.add_argument("--checkpoint", help="policy or train checkpoint to start from (default: "
                   "the shipped policy, lrcam_burger.msgpack)")
    p.add_argument("--profile", help=PROFILE_HELP + " to adapt to: trained on its dynamics and "
                   "HJ table from the checkpoint's weights (default: the checkpoint's robot)")
    p.add_argument("--scenario", default="difficult", help="difficult or moderate")
    p.add_argument("--agents", type=positive_int, default=8, help="team size of the task (8)")
    p.add_argument("--iterations", type=positive_int, default=10, help="adaptation iterations")
    p.add_argument("--out", required=True, help="the adapted policy checkpoint to write")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_adapt)

    plot = sub.add_parser("plot", help="figures").add_subparsers(dest="what", metavar="WHAT",
                                                                 required=True)
    p = plot.add_parser("training", help="training curves of a run")
    p.add_argument("run", help="run folder (holds metrics.jsonl)")
    p.add_argument("--out", help="PNG to write (default RUN/training.png)")
    p.set_defaults(func=cmd_plot_training)


def cmd_train(args: argparse.Namespace) -> int:
    from lrcam.training.config import load_config
    from lrcam.training.train import resume_config, train

    check_output(args.out, "--out", folder=True)
    out = Path(args.out)
    if args.resume:  # the run's own config; a --config may only extend it
        given = load_config(args.config) if args.config else None
        if args.profile is not None:
            given = with_profile(given or resume_config(out), args.profile)
        cfg = resume_config(out, given, f"--config {args.config!r}")
    else:
        cfg = load_config(args.config)
        if args.profile is not None:
            cfg = with_profile(cfg, args.profile)
    if args.iterations:
        cfg = dataclasses.replace(cfg, iterations=args.iterations)
    init = None
    if args.init:
        from lrcam.training.train import init_params_from

        if args.resume:
            raise ValueError("--init starts a new run; it cannot be combined with --resume")
        init = init_params_from(args.init, cfg)
    result = train(cfg, out, resume=args.resume, progress=not args.quiet, init_params=init)
    # Without validation (eval_every = 0) there is no best: its score stays -inf, not JSON.
    shown: tuple[str, ...] = ("val_success", "train_success", "iteration", "agent_steps",
                              "wall_s", *(("best",) if cfg.eval_every else ()))
    print(json.dumps({k: v for k, v in result.items() if k.startswith(shown)}))
    best = " best.msgpack," if cfg.eval_every else ""
    print(f"wrote {out}/policy.msgpack,{best} checkpoint.msgpack, metrics.jsonl")
    return 0


def with_profile(cfg: Any, spec: str) -> Any:
    """``cfg`` with ``profile`` set from ``--profile`` (a bad one: one line naming it)."""
    try:
        return dataclasses.replace(cfg, profile=spec)
    except ValueError as err:
        raise ValueError(f"--profile: {err}") from None


def cmd_adapt(args: argparse.Namespace) -> int:
    from lrcam.training.adapt import adapt

    if args.scenario not in ("difficult", "moderate"):
        raise ValueError(f"--scenario must be difficult or moderate, got {args.scenario!r}")
    check_output(args.out, "--out", ".msgpack")
    if args.profile is not None:
        from lrcam.training.config import TrainConfig

        with_profile(TrainConfig(), args.profile)  # refused before the checkpoint is read
    if args.checkpoint is None:
        from lrcam.policies.lrcam import shipped_checkpoint

        args.checkpoint = str(shipped_checkpoint())
    out = Path(args.out)
    result = adapt(args.checkpoint, args.scenario, args.agents, args.iterations, out,
                   progress=not args.quiet, profile=args.profile)
    print(json.dumps(result))
    print(f"wrote {out}")
    return 0


def cmd_plot_training(args: argparse.Namespace) -> int:
    from lrcam.plotting import plot_training

    run = Path(args.run)
    metrics = run / "metrics.jsonl"
    if not metrics.exists():
        raise ValueError(f"{str(run)!r} has no metrics.jsonl (is it a training run folder?)")
    out = Path(args.out) if args.out else run / "training.png"
    check_output(str(out), "--out", ".png")
    plot_training(metrics, out)
    print(f"wrote {out}")
    return 0
