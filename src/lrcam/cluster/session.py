"""A Ray session for a command: a local Ray on 127.0.0.1 with ``workers`` processes, or the
user's cluster at ``address``; shut down (or left) at the end. Without Ray installed, one line
saying what to install. docs/cluster.md says what each costs.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import ModuleType

INSTALL = "pip install 'lrcam[cluster]'"


def import_ray(option: str = "--workers/--address") -> ModuleType:
    """The ``ray`` module, or a one-line ValueError saying how to install it."""
    try:
        import ray
        import ray.tune  # noqa: F401  (the extra installs both; a partial install is refused)
    except ImportError:
        raise ValueError(f"{option} needs Ray, which is not installed: {INSTALL}") from None
    return ray


def _say(text: str) -> None:
    print(f"lrcam: {text}", file=sys.stderr, flush=True)


@contextmanager
def ray_session(address: str | None = None, workers: int | None = None,
                say: Callable[[str], None] = _say) -> Iterator[ModuleType]:
    """Ray, started for the block and shut down after it.

    ``address`` given: join that cluster (``ray://host:10001`` or ``host:6379``) and say so.
    Otherwise: start a local Ray with ``workers`` CPU slots (default: the cores), bound to
    127.0.0.1, without a dashboard or usage statistics, its files in a temporary folder that is
    removed at the end."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    ray = import_ray()
    if ray.is_initialized():  # a caller's own session (e.g. a notebook): use it, leave it up
        yield ray
        return
    temp = None
    if address:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        say(f"joined the Ray cluster at {address} ({cpus} CPUs)")
    else:
        workers = workers or os.cpu_count() or 1
        temp = tempfile.mkdtemp(prefix="lrcam-ray-")
        ray.init(address="local", num_cpus=workers, include_dashboard=False,
                 _node_ip_address="127.0.0.1", _temp_dir=temp,
                 logging_level=logging.WARNING, log_to_driver=False)
        say(f"started a local Ray on 127.0.0.1 with {workers} workers")
    try:
        yield ray
    finally:
        ray.shutdown()
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)
