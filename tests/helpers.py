"""Small builders shared by the tests."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.scenarios.base import EpisodeSpec, finish_spec


def make_spec(
    sim: SimConfig,
    starts,
    goals,
    controller="goal",
    frozen=None,
    stop_and_stay=True,
    time_limit=None,
    waypoints=None,
) -> EpisodeSpec:
    """A one-episode spec from plain lists (starts [N, 3], goals [N, 2])."""
    start = jnp.asarray(np.asarray(starts, np.float32)[None])
    goal = jnp.asarray(np.asarray(goals, np.float32)[None])
    n = start.shape[1]
    names = [controller] * n if isinstance(controller, str) else controller
    ctrl = jnp.asarray([[controller_id(c) for c in names]], jnp.int32)
    frz = jnp.asarray(np.zeros((1, n), bool) if frozen is None else np.asarray(frozen)[None])
    wps = None if waypoints is None else jnp.asarray(np.asarray(waypoints, np.float32)[None])
    return finish_spec(sim, start, goal, ctrl, frz, stop_and_stay, waypoints=wps,
                       time_limit=time_limit)


@contextmanager
def umask(mask: int):
    """Run the block under another umask (process-wide; the tests run in one thread)."""
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def plain_mode(folder: Path) -> int:
    """The permissions ``open(..., "w")`` gives a new file in ``folder`` now."""
    plain = folder / "plain.txt"
    with open(plain, "w") as fh:
        fh.write("x")
    mode = plain.stat().st_mode & 0o777
    plain.unlink()
    return mode


def start_lrcam(argv: list[str]) -> subprocess.Popen:
    """``python -m lrcam ARGV`` as a child process, unbuffered, stdout and stderr piped."""
    environ = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "lrcam", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=environ)


def read_until(stream, needle: bytes, seen: bytearray, found: threading.Event) -> None:
    """Read ``stream`` into ``seen`` until it ends, setting ``found`` once ``needle`` is in it."""
    while chunk := stream.read1(256):
        seen.extend(chunk)
        if needle in seen:
            found.set()


ROOT = Path(__file__).resolve().parents[1]
# Every test that starts Ray runs its Ray part through this script: a loopback-only network
# namespace (and a PID namespace, so killing it ends every Ray process); see docs/cluster.md.
LOOPBACK_NS = ROOT / "scripts" / "loopback-ns"


def loopback_env(**extra: str) -> dict[str, str]:
    """The environment for a child lrcam: this one, with PYTHONPATH made absolute (Ray's
    workers start in other folders) and ``extra``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", **extra)
    if env.get("PYTHONPATH"):
        env["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve())
                                            for p in env["PYTHONPATH"].split(os.pathsep) if p)
    return env


def in_loopback(argv: list[str]) -> list[str]:
    """``lrcam ARGV`` run inside :data:`LOOPBACK_NS`."""
    return [str(LOOPBACK_NS), sys.executable, "-m", "lrcam", *argv]
