"""Test settings: JAX on the CPU with one XLA thread and the older CPU runtime (as the CLI
uses), set before JAX loads, and no persistent JAX compilation cache (a
``JAX_COMPILATION_CACHE_DIR`` set by the caller is used as it is).

Why no cache: the suite used to share one for the whole run (workers and ``lrcam``
subprocesses), and writing an executable to it (its serialization, ``put_executable_and_time``)
segfaulted inside XLA in two of the three worker crashes seen in full runs (jax 0.10.2; the
third crashed in a compile), about one full run in two and never a file run alone. Without a
cache nothing is serialized; a program shared by several files or a CLI subprocess is compiled
again in each process.

XLA's optimizations are off (``JAX_DISABLE_MOST_OPTIMIZATIONS``, inherited by every ``lrcam``
subprocess too): the suite is compile-bound (backend compilation was 800 of its 1390 worker-seconds
with them on), and most programs it compiles run a few steps. Tests marked ``optimized`` (the HJ
solves and the long rollouts, which run longer than they compile) turn them back on, fixtures
included. Measured on this 2-core machine, whole suite: 688 s with optimizations everywhere,
544 s with none, 516 s with the marked tests on (docs/performance.md, "The test suite"). The CLI
and the library keep XLA's optimizations; a caller's own setting of the variable is kept."""

import os

import pytest

from lrcam import XLA_FLAGS  # imports nothing, so JAX is not loaded yet

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", XLA_FLAGS)
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
_RUN_SETTING = pytest.StashKey[bool]()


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
    try:
        return (yield)
    finally:
        if _RUN_SETTING in item.stash:
            import jax

            jax.config.update("jax_disable_most_optimizations", item.stash[_RUN_SETTING])


def pytest_collection_modifyitems(config, items):
    """The files of :data:`FIRST` first, in that order; the rest as collected (a stable
    sort, the same on every worker)."""
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))
