"""The hook through which independent cells are run: a :data:`JobMap` takes a function and a
list of :class:`Job` and yields one :class:`Done` per job as each finishes (in any order).

:func:`serial` (the default) runs them here one after another, in order, and lets an exception
propagate as a plain loop would; :func:`lrcam.cluster.tasks.ray_map` runs them as Ray tasks and
reports a failed job in its :class:`Done` while the others go on. Nothing here imports Ray.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from lrcam.programs import release_if_crowded


@dataclass(frozen=True)
class Job:
    """One cell: ``fn(*args)``, shown as ``label``. ``args`` must pickle (Ray sends them)."""

    label: str
    args: tuple[Any, ...]


@dataclass(frozen=True)
class Done:
    """Job ``index`` of the list ended: its ``value``, or ``error`` (one line) if it failed.
    ``running``: jobs still at work after this one."""

    index: int
    value: Any = None
    error: str | None = None
    running: int = 0


JobMap = Callable[[Callable[..., Any], Sequence[Job]], Iterator[Done]]


def released(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``, then :func:`lrcam.programs.release_if_crowded`: a process that runs
    many cells (each compiling its own programs) stays within the kernel's cap on memory
    mappings. Every JobMap runs its jobs through this."""
    try:
        return fn(*args)
    finally:
        release_if_crowded()


def serial(fn: Callable[..., Any], jobs: Sequence[Job]) -> Iterator[Done]:
    """Every job in this process, in order; an exception ends the run (nothing is caught)."""
    for i, job in enumerate(jobs):
        yield Done(i, released(fn, *job.args))


def one_line(err: BaseException) -> str:
    """``Type: first line of the message`` (at most 300 characters)."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")[:300]


def tally(running: int, done: int, failed: int) -> str:
    """The progress line's counts."""
    return f"{running} running, {done} done, {failed} failed"
