"""Test settings: JAX on the CPU with one XLA thread and the older CPU runtime (as the CLI
uses), set before JAX loads; XLA's optimizations off except for the tests marked ``optimized``;
one persistent JAX compilation cache for the whole run; and a worker's compiled programs unloaded
before they reach the kernel's cap on memory mappings.

XLA's optimizations are off (``JAX_DISABLE_MOST_OPTIMIZATIONS``, inherited by every ``lrcam``
subprocess too): the suite is compile-bound and most programs it compiles run a few steps.
Tests marked ``optimized`` (the HJ solves and the long rollouts, which run longer than they
compile) turn them back on, fixtures included. The CLI and the library keep XLA's
optimizations; a caller's own setting of the variable is kept (docs/performance.md, "The test
suite").

The cache is a fresh temporary folder made by the process that starts the run (pytest's
controller under xdist, whose workers and every ``lrcam`` subprocess inherit the variable) and
removed when that process ends: a program compiled once (the same shapes in several files, a
CLI run in a subprocess) is loaded, not compiled again, and no run sees an earlier run's cache.
A ``JAX_COMPILATION_CACHE_DIR`` set by the caller is used as it is and kept.

A worker compiles thousands of programs, each holding about a dozen memory mappings while it
stays loaded; once they hold half the kernel's cap (``vm.max_map_count``), the teardown of the
test that got there unloads them (:mod:`lrcam.programs`). Past the cap XLA's next compile
segfaults, which is what crashed a worker late in about one full run in two from 2026-12-24 on
(blamed first on the optimizations and the cache; measured 2026-12-25)."""

import os
import shutil
import tempfile

import pytest

from lrcam import XLA_FLAGS  # imports nothing, so JAX is not loaded yet
from lrcam.programs import release_if_crowded  # nor does this

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", XLA_FLAGS)
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
_CACHE: str | None = None
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _CACHE = tempfile.mkdtemp(prefix="lrcam-tests-jax-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    # Most of the suite's programs compile in well under JAX's default threshold of 1 s.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
_RUN_SETTING = pytest.StashKey[bool]()


def pytest_unconfigure(config):
    """The process that made the run's compilation cache removes it."""
    if _CACHE is not None:
        shutil.rmtree(_CACHE, ignore_errors=True)


# The files that keep a worker longest, longest first (seconds of one worker in a full run with
# nothing else on the machine, `pytest --durations=80`, XLA's optimizations on: reproduce's quick
# run 210, then 140 down to 50; with them off, 120, then 58 down to 30). They are handed out
# first (addopts' --no-loadscope-reorder keeps this order; xdist's own order is by test count),
# so that none of them starts near the end and holds the run up.
FIRST = ("test_reproduce.py", "test_training_scenes.py", "test_training.py",
         "test_lrcam_policy.py", "test_lrcam_teams.py", "test_training_shield.py",
         "test_training_groups.py", "test_lrcam_general.py", "test_env.py", "test_cluster.py",
         "test_suites.py", "test_scenes.py", "test_lrcam_gated.py")


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_setup(item):
    """A test marked ``optimized`` (and the fixtures it sets up) compiles with XLA's
    optimizations on, until its teardown puts back the run's setting; every other test runs
    with the run's setting."""
    import jax

    if item.get_closest_marker("optimized") is not None:
        item.stash[_RUN_SETTING] = jax.config.read("jax_disable_most_optimizations")
        jax.config.update("jax_disable_most_optimizations", False)
    return (yield)


@pytest.hookimpl(wrapper=True, trylast=True)
def pytest_runtest_teardown(item, nextitem):
    """Puts back the run's optimization setting; and, once a worker's compiled programs hold
    half the kernel's cap on memory mappings, unloads them (lrcam.programs: past the cap
    XLA's next compile segfaults, which is what crashed a worker in about one full run in
    two before 2026-12-25)."""
    try:
        return (yield)
    finally:
        if _RUN_SETTING in item.stash:
            import jax

            jax.config.update("jax_disable_most_optimizations", item.stash[_RUN_SETTING])
        release_if_crowded()


def pytest_collection_modifyitems(config, items):
    """The files of :data:`FIRST` first, in that order; the rest as collected (a stable
    sort, the same on every worker)."""
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))
