"""The ``lrcam`` command line: :func:`main` (argv -> exit code) and :func:`console_main` (the
console script). Bad input: one line on stderr, exit code 2, no traceback; Ctrl-C: exit code 130.
One module per command group registers its commands; heavy modules are imported only inside the
command that needs them, so ``lrcam --help`` stays fast."""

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
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from typing import Any  # noqa: E402

from lrcam.cli import bench, hj, reproduce, ros, scoreboard, sim, train  # noqa: E402
from lrcam.cli.common import CliError, Parser  # noqa: E402

__all__ = ["CliError", "build_parser", "console_main", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="lrcam",
        description="Least-restrictive multi-robot collision avoidance (LR-CAM).",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    sim.register(sub)  # simulate, evaluate, compare
    hj.register(sub)
    train.register(sub)  # train, adapt, plot
    ros.register(sub)  # ros, ros-goals, ros-sim
    reproduce.register(sub)
    scoreboard.register(sub)
    bench.register(sub)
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
