"""Cells as Ray tasks: :func:`ray_map`, a :data:`lrcam.cluster.jobs.JobMap` over a running Ray
session. Each job is one task of one CPU; a task that raises (or whose worker dies) is reported
in its :class:`~lrcam.cluster.jobs.Done` and the others go on; an interrupt cancels every task
not yet finished (the session's shutdown then stops the workers).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from types import ModuleType
from typing import Any

from lrcam.cluster.jobs import Done, Job, JobMap, one_line, released


def ray_map(ray: ModuleType) -> JobMap:
    """A JobMap that runs every job as a Ray task in the session of ``ray`` (see
    :func:`lrcam.cluster.session.ray_session`); results come back in the order they finish."""

    def run(fn: Callable[..., Any], jobs: Sequence[Job]) -> Iterator[Done]:
        if not jobs:
            return
        task = ray.remote(num_cpus=1, max_retries=0)(released)
        slots = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        index = {task.remote(fn, *job.args): i for i, job in enumerate(jobs)}
        pending = list(index)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    running = min(len(pending), slots)
                    try:
                        value = ray.get(ref)
                    except ray.exceptions.RayTaskError as err:
                        cause = err.cause if isinstance(err.cause, BaseException) else err
                        yield Done(index[ref], error=one_line(cause), running=running)
                    except ray.exceptions.RayError as err:  # a worker died, ran out of memory
                        yield Done(index[ref], error=one_line(err), running=running)
                    else:
                        yield Done(index[ref], value, running=running)
        finally:
            for ref in pending:  # interrupted (or the caller stopped early)
                ray.cancel(ref, force=True)

    return run
