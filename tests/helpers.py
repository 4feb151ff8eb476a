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


CLONE_NEWNET = 0x40000000


def _setns(fd: int) -> None:
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        raise OSError(ctypes.get_errno(), "setns(CLONE_NEWNET) failed")


@contextmanager
def loopback_netns(seconds: int = 600):
    """This thread (and every process and thread it starts) inside a fresh network namespace in
    which only loopback is up, so nothing can leave the machine. The namespace is held by
    ``unshare -n sh -c 'ip link set lo up && exec sleep ...'`` (needs root; stopped by PID);
    the thread returns to its own namespace afterwards. Raises OSError when it cannot."""
    import time

    holder = subprocess.Popen(["unshare", "-n", "sh", "-c",
                               f"ip link set lo up && exec sleep {int(seconds)}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    own = os.open("/proc/self/ns/net", os.O_RDONLY)
    try:
        end = time.monotonic() + 10
        while Path(f"/proc/{holder.pid}/comm").read_text().strip() != "sleep":
            if holder.poll() is not None or time.monotonic() > end:
                err = holder.stderr.read().decode(errors="replace").strip() if holder.stderr \
                    else ""
                raise OSError(f"unshare -n failed ({err or holder.returncode})")
            time.sleep(0.01)
        fd = os.open(f"/proc/{holder.pid}/ns/net", os.O_RDONLY)
        try:
            _setns(fd)
        finally:
            os.close(fd)
        try:
            yield
        finally:
            _setns(own)
    finally:
        os.close(own)
        holder.kill()
        holder.wait(5)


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
