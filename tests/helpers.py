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
# Checkpoints only the tests use (the package ships the policies a user gets): the circle-trained
# policy (the default before issue 14) and v3, the shipped default's starting point.
FIXTURES = ROOT / "tests" / "fixtures"
# Every test that starts Ray runs its Ray part through this script: a loopback-only network
# namespace (and a PID namespace, so killing it ends every Ray process); see docs/cluster.md.
LOOPBACK_NS = ROOT / "scripts" / "loopback-ns"


def loopback_env(**extra: str) -> dict[str, str]:
    """The environment for a child lrcam: this one, with PYTHONPATH made absolute (Ray's
    workers start in other folders), Ray's workers at the suite's own priority and ``extra``.

    Ray starts its workers at nice 15 (``RAY_worker_niceness``): beside the other pytest
    worker, at nice 0, they got so little of the 2 cores that the joined-cluster test took
    250 to 400 s in the suite against 70 s alone."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", RAY_worker_niceness="0", **extra)
    if env.get("PYTHONPATH"):
        env["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve())
                                            for p in env["PYTHONPATH"].split(os.pathsep) if p)
    return env


def in_loopback(argv: list[str]) -> list[str]:
    """``lrcam ARGV`` run inside :data:`LOOPBACK_NS`."""
    return [str(LOOPBACK_NS), sys.executable, "-m", "lrcam", *argv]


def wait_for(cond, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    """Poll ``cond()`` every 50 ms for ``timeout`` s; fail naming ``what``, or at once if the
    node ``proc`` exited meanwhile."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: the node exited with code {proc.returncode}")
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class FaultRig:
    """The fault tests' robots f0, f1 and f2, played by the test process over ROS 1 or ROS 2.

    Per robot an odometry source in ``odom`` (a pose (x, y, yaw), None = silent, or a factory
    of ready messages) and a default command in ``default`` (None = silent), all sent by
    :meth:`send_all` each step through the subclass's ``odometry_message``, ``send_odometry``
    and ``send_default``; ``bus`` reads the node's outputs (``value``, ``last_cmd``)."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.odom: dict[str, object] = {}
        self.default: dict[str, tuple[float, float] | None] = {}

    def odometry_message(self, x, y, q):
        raise NotImplementedError

    def send_odometry(self, ns: str, msg) -> None:
        raise NotImplementedError

    def send_default(self, ns: str, cmd: tuple[float, float]) -> None:
        raise NotImplementedError

    def send_all(self) -> None:
        from lrcam.ros.kinematics import quaternion_from_yaw

        for ns, what in list(self.odom.items()):
            if what is not None:
                msg = what() if callable(what) else self.odometry_message(
                    what[0], what[1], quaternion_from_yaw(what[2]))
                self.send_odometry(ns, msg)
        for ns, cmd in list(self.default.items()):
            if cmd is not None:
                self.send_default(ns, cmd)

    def status(self, ns: str) -> str:
        return self.bus.value(ns, "status") or ""

    def normal(self, proc) -> None:
        """f0 and f1 far apart and fine, f2 with odometry but no default command."""
        import pytest

        self.odom.update(f0=(0.0, 0.0, 0.0), f1=(5.0, 0.0, 0.0), f2=(10.0, 0.0, 0.0))
        self.default.update(f0=(0.1, 0.5), f1=(0.1, 0.5))
        wait_for(lambda: self.status("f0") == "ok" and self.status("f1") == "ok", 60,
                 "f0 and f1 ok", proc)
        wait_for(lambda: self.bus.last_cmd("f0") == pytest.approx((0.1, 0.5)), 5,
                 "f0 following its default", proc)
