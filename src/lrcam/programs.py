"""The compiled programs a long-lived process keeps loaded, within the kernel's limit.

Every program XLA's CPU backend compiles (each ``jax.jit`` at a new shape, and each eager
``jnp`` operation at a new shape) stays loaded until JAX's caches drop it, and each one holds
about a dozen memory mappings of the process (its code and data sections). Linux caps the
mappings of a process (``vm.max_map_count``, 65530 by default); past that cap the next compile
fails inside LLVM ("LLVM compilation error: Cannot allocate memory") and XLA then segfaults,
whatever the program and on either of XLA's CPU runtimes (measured 2026-12-25: about 5,400
small programs kept alive in one process). A process that compiles thousands of programs
(the test suite's workers, a long scoreboard) calls :func:`release_if_crowded` between pieces
of work: past a share of the cap it clears JAX's caches, which unloads every program nothing
else holds (a program needed again is compiled again, or loaded from the persistent
compilation cache).

Where ``/proc`` is missing (not Linux) there is no count to read and nothing is released.
"""

from __future__ import annotations

from pathlib import Path

DEFAULT_MAP_LIMIT = 65530  # Linux's default vm.max_map_count
DEFAULT_SHARE = 0.5


def mapping_count() -> int:
    """The memory mappings this process holds now (lines of ``/proc/self/maps``); 0 where
    there is no ``/proc``."""
    try:
        with open("/proc/self/maps", "rb") as maps:
            return sum(1 for _ in maps)
    except OSError:
        return 0


def mapping_limit() -> int:
    """The kernel's cap on a process's memory mappings (``vm.max_map_count``), or Linux's
    default where it cannot be read."""
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return DEFAULT_MAP_LIMIT


def release_if_crowded(share: float = DEFAULT_SHARE, limit: int | None = None) -> bool:
    """Clear JAX's caches (unloading every compiled program nothing else holds) when this
    process holds more than ``share`` of ``limit`` memory mappings (the kernel's cap when
    ``limit`` is None). Returns whether it cleared them."""
    if not 0.0 < share <= 1.0:
        raise ValueError(f"share must be in (0, 1], got {share!r}")
    cap = mapping_limit() if limit is None else limit
    if mapping_count() <= share * cap:
        return False
    import jax

    jax.clear_caches()
    return True
