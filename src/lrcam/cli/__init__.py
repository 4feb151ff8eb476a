"""The ``lrcam`` command line: :func:`main` (argv -> exit code) and :func:`console_main` (the
console script). Bad input: one line on stderr, exit code 2, no traceback; so is running out of
memory. Ctrl-C: exit code 130, within a few seconds even in the middle of a long compiled call,
and a second Ctrl-C exits at once. Warnings print as one line each. One module per command group
registers its commands; heavy modules are imported only inside the command that needs them, so
``lrcam --help`` stays fast."""

from __future__ import annotations

import os

from lrcam import XLA_FLAGS

# Before JAX is imported: CPU only (no probing for accelerators), one XLA CPU thread and XLA's
# older CPU runtime unless the user says otherwise. On this class of machine (2 busy cores) one
# thread measured as fast as the default for the simulator, and it leaves a core for the rest;
# the older runtime (instead of the thunk runtime) trains 1.4x faster and looks up HJ values
# 1.4x faster, with the simulator, evaluations and the control step as fast as before and the
# same results (docs/performance.md, "The machine"). jax is pinned: re-measure on an upgrade.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", XLA_FLAGS)

import argparse  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from typing import Any  # noqa: E402

from lrcam.checks import clip_message  # noqa: E402
from lrcam.cli import (  # noqa: E402
    bench,
    curve,
    hj,
    reproduce,
    ros,
    ros2,
    scoreboard,
    sim,
    sweep,
    train,
)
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
    ros2.register(sub)  # ros2, ros2-goals, ros2-sim
    reproduce.register(sub)
    scoreboard.register(sub)
    curve.register(sub)
    sweep.register(sub)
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
        code = int(args.func(args))
    except ValueError as err:  # bad input anywhere below: one line, exit code 2
        _error(str(err).splitlines()[0] if str(err) else type(err).__name__)
        return 2
    except KeyboardInterrupt:
        _say_interrupted()
        return 130
    except OSError as err:
        _error(str(err))
        return 2
    except (MemoryError, RuntimeError) as err:
        if not _out_of_memory(err):
            raise
        first = str(err).splitlines()[0] if str(err) else "MemoryError"
        _error(f"out of memory ({first}); try fewer trials, robots or grid points")
        return 2
    # A handler that caught the interrupt itself (rospy's SIGINT handler swallows it after
    # shutting the node down) still ends as an interrupted run.
    return 130 if _INTERRUPTED.is_set() else code


def _error(message: str) -> None:
    print(f"lrcam: error: {clip_message(message)}", file=sys.stderr)


def _out_of_memory(err: BaseException) -> bool:
    """numpy's MemoryError, or XLA's RESOURCE_EXHAUSTED (a JaxRuntimeError, a RuntimeError)."""
    return isinstance(err, MemoryError) or "RESOURCE_EXHAUSTED" in str(err)


# ----------------------------------------------------------------------------------------------
# Ctrl-C
#
# Python runs a signal handler only when the main thread next executes bytecode; while it waits
# for a long compiled XLA call (a chunk of a 64-robot rollout takes minutes on a small CPU), the
# handler waits too. So the console script also has the C-level handler write each signal to a
# pipe (signal.set_wakeup_fd), which a watcher thread reads at once: on the first SIGINT it says
# so and starts a watchdog that ends the process 3 s later unless it has ended by then (every
# file lrcam writes is written atomically, so nothing half-written is left); on a second it
# exits at once. The Python handler only raises KeyboardInterrupt, for the normal way out.

_INTERRUPTED = threading.Event()
_SAY_LOCK = threading.Lock()
_SAID = threading.Event()
WATCHDOG_S = 3.0


def _say_interrupted() -> None:
    """Print "lrcam: interrupted" once per process."""
    with _SAY_LOCK:
        if not _SAID.is_set():
            _SAID.set()
            print("lrcam: interrupted", file=sys.stderr, flush=True)


def _interrupt() -> None:
    """A SIGINT arrived: the first says so and arms the watchdog, a second exits now."""
    if _INTERRUPTED.is_set():
        os._exit(130)
    _INTERRUPTED.set()
    _say_interrupted()
    watchdog = threading.Timer(WATCHDOG_S, os._exit, args=(130,))
    watchdog.daemon = True
    watchdog.start()


def _on_sigint(signum: int, frame: Any) -> None:
    """The Python-level handler. Without the watcher (it could not be started) it also counts
    the interrupts itself. A KeyboardInterrupt raised inside a JAX garbage-collection callback
    is swallowed there (:func:`_quiet_interrupts` keeps it quiet); the watchdog ends such a run
    all the same."""
    if not _WATCHING.is_set():
        _interrupt()
    raise KeyboardInterrupt


_WATCHING = threading.Event()


def _watch(fd: int) -> None:
    """The watcher thread: every SIGINT written to the wakeup pipe is one :func:`_interrupt`."""
    while True:
        try:
            data = os.read(fd, 64)
        except OSError:
            return
        if not data:
            return
        for _ in range(data.count(signal.SIGINT)):
            _interrupt()


def _start_watcher() -> None:
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    try:
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:  # not the main thread: the Python handler counts alone
        os.close(read_fd)
        os.close(write_fd)
        return
    threading.Thread(target=_watch, args=(read_fd,), name="lrcam-sigint", daemon=True).start()
    _WATCHING.set()


def _quiet_interrupts(unraisable: Any) -> None:
    """``sys.unraisablehook``: a KeyboardInterrupt that landed in a callback Python cannot
    raise from (JAX's garbage-collection callback) is dropped silently, not printed as an
    "Exception ignored" traceback; the interrupt itself was already said and the watchdog ends
    the run. Everything else goes to the default hook."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        return
    sys.__unraisablehook__(unraisable)


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str,
                      lineno: int, file: Any = None, line: str | None = None) -> None:
    text = str(message).splitlines()[0] if str(message) else category.__name__
    print(f"lrcam: warning: {clip_message(text)}", file=sys.stderr if file is None else file)


def console_main(argv: Sequence[str] | None = None) -> None:
    """The `lrcam` console script (and ``python -m lrcam``)."""
    signal.signal(signal.SIGINT, _on_sigint)
    _start_watcher()
    sys.unraisablehook = _quiet_interrupts
    warnings.showwarning = _one_line_warning
    code = main(argv)
    if code == 130:
        # After an interrupt in the middle of a JIT compilation, JAX's finalisers can crash the
        # interpreter at shutdown (exit -11 instead of 130): leave without running them. Every
        # file lrcam writes is written atomically, so nothing is lost by skipping them.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(code)
