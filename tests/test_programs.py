"""lrcam.programs: compiled programs hold memory mappings until JAX's caches drop them, and
release_if_crowded unloads them past a share of the cap, and only then."""

import sys

import jax
import jax.numpy as jnp
import pytest

from lrcam import programs

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def _compile(n: int, salt: float) -> list:
    """n programs of distinct shapes, each compiled, run and kept alive by its jit object."""
    kept = []
    for i in range(n):
        f = jax.jit(lambda x, i=i: jnp.cumsum(x * (i + salt)))
        f(jnp.ones(i + 1)).block_until_ready()
        kept.append(f)
    return kept


def test_programs_hold_mappings_until_released_past_the_share():
    jax.clear_caches()
    before = programs.mapping_count()
    kept = _compile(60, 0.5)
    grown = programs.mapping_count() - before
    assert grown >= 60 * 4, grown  # each loaded program maps its own code and data
    high = programs.mapping_count() + 1000
    assert not programs.release_if_crowded(share=1.0, limit=high)
    assert programs.mapping_count() - before >= grown - 10  # nothing unloaded
    assert programs.release_if_crowded(share=0.5, limit=2 * (before + grown // 2))
    assert programs.mapping_count() - before <= grown // 4  # unloaded, the jit objects alive
    assert float(kept[3](jnp.ones(4))[-1]) == pytest.approx(4 * 3.5)  # and they compile again


def test_the_limit_is_the_kernels_and_a_bad_share_is_refused():
    with open("/proc/sys/vm/max_map_count") as f:
        assert programs.mapping_limit() == int(f.read())
    for share in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=rf"share must be in \(0, 1\], got {share}"):
            programs.release_if_crowded(share=share)
