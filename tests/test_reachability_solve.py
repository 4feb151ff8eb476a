"""Solving the tube (convergence, domain checks), the table file format and the per-user cache.

Solves here are small (21^3, about 2 s each) except one 51^3 solve per session (about 10 to 30 s)
that is compared with the shipped 101^3 table and doubles as the compute-on-first-use check.
"""

from __future__ import annotations

import json
import math
import os
import warnings
import zipfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from helpers import plain_mode, umask
from lrcam import reachability as R
from lrcam.config import PROFILES, RobotProfile

BURGER = PROFILES["burger"]
SMALL = 21


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A private per-user cache folder for this module (the real one is never touched)."""
    folder = tmp_path_factory.mktemp("lrcam-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LRCAM_CACHE_DIR", str(folder))
        yield folder


@pytest.fixture(scope="module")
def small(cache) -> R.ValueTable:
    """burger at 21^3, solved on first use into the module's cache."""
    return R.load_table(BURGER, grid=SMALL, progress=False)


@pytest.fixture(scope="module")
def table51(cache) -> R.ValueTable:
    return R.load_table(BURGER, grid=51, progress=False)


def no_warnings():
    ctx = warnings.catch_warnings()
    ctx.__enter__()
    warnings.simplefilter("error")
    return ctx


# ------------------------------------------------------------------------------------------------
# solving


@pytest.mark.optimized  # runs longer than it compiles (tests/conftest.py)
def test_51_and_101_solutions_agree(table51, cache):
    """Stated tolerance: max |V51 - V101| <= 0.03 over the box, mean <= 0.002, and the same
    sign wherever |V101| > 0.03. The 51^3 grid spacing is 0.06 m; the largest differences sit at
    the tube's kinks (where its boundary meets the danger disc), which WENO smooths over about a
    cell, so a few centimetres of value there is the scheme's resolution, not an error."""
    table101 = R.load_table(BURGER)
    assert table51.meta.shape == (51, 51, 51)
    assert R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(51, 51, 51))).exists()
    rng = np.random.default_rng(0)
    x = np.stack([rng.uniform(-1.5, 1.5, 200_000), rng.uniform(-1.5, 1.5, 200_000),
                  rng.uniform(-math.pi, math.pi, 200_000)], -1).astype(np.float32)
    a = np.asarray(R.values(table101, x))
    b = np.asarray(R.values(table51, x))
    diff = np.abs(a - b)
    assert diff.max() <= 0.03 and diff.mean() <= 0.002
    clear = np.abs(a) > 0.03
    assert np.array_equal(a[clear] > 0, b[clear] > 0)
    # Both converged under the same criterion, at similar horizons, with similar eps.
    assert abs(table51.meta.horizon_s - table101.meta.horizon_s) <= 0.3
    assert abs(table51.eps - table101.eps) <= 0.005


def test_solver_converges_under_the_stated_criterion():
    cfg = R.SolveConfig(shape=(SMALL,) * 3)
    seen: list[tuple[float, float]] = []
    res = R.solve_value(BURGER, 0.3, cfg, progress=False, on_chunk=lambda t, d: seen.append((t, d)))
    n = cfg.window_chunks
    assert n == 5
    assert max(res.deltas[-n:]) < cfg.tol  # converged over the last 0.25 s ...
    assert all(max(res.deltas[k - n:k]) >= cfg.tol for k in range(n, len(res.deltas)))  # ... first
    assert res.horizon_s == pytest.approx(len(res.deltas) * cfg.chunk_s)
    assert [d for _, d in seen] == res.deltas
    assert res.values.dtype == np.float32 and np.all(np.isfinite(res.values))
    # The tube only grows: V never exceeds the initial signed distance at a node.
    c = np.linspace(-1.5, 1.5, SMALL)
    sd = np.hypot(c[:, None], c[None, :])[:, :, None] - 0.3
    assert np.all(res.values <= sd + 1e-6)


def test_unconverged_solve_is_an_error():
    cfg = R.SolveConfig(shape=(SMALL,) * 3, max_horizon_s=0.2)
    with pytest.raises(R.ConvergenceError, match="did not converge within 0.2 s"):
        R.solve_value(BURGER, 0.3, cfg, progress=False)


def test_domain_the_tube_reaches_is_refused():
    # A box the tube is estimated to overrun (d + 2.6 v / w): refused before solving.
    with pytest.raises(R.DomainError, match=r"reaches about 0.50 m, beyond the grid domain"):
        R.solve_value(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, extent=0.4), progress=False)
    slow = RobotProfile("slow", v_max=0.22, w_max=0.5, radius_m=0.1)
    with pytest.raises(R.DomainError, match=r"w_max=0.5.*use a larger extent"):
        R.solve_value(slow, 0.3, R.SolveConfig(shape=(SMALL,) * 3, extent=0.8), progress=False)
    # Within the estimate but not within the edge margin: the exact check after the solve.
    with pytest.raises(R.DomainError, match="within 3 cells .* of the edge of the grid domain"):
        R.solve_value(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, extent=0.55),
                      progress=False)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"shape": (5, 21, 21)}, "too coarse"),
        ({"shape": (21, 21)}, "three integers"),
        ({"accuracy": "ultra"}, "accuracy"),
        ({"tol": 0.0}, "tol"),
        ({"extent": float("nan")}, "extent"),
        ({"window_s": 0.01}, "window_s"),
    ],
)
def test_solve_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        R.SolveConfig(**kwargs)


@pytest.mark.optimized  # runs longer than it compiles (tests/conftest.py)
def test_checkpoint_resumes_a_finished_solve(tmp_path):
    cfg = R.SolveConfig(shape=(SMALL,) * 3)
    ckpt = tmp_path / "ckpt.npz"
    first = R.solve_value(BURGER, 0.3, cfg, progress=False, checkpoint=ckpt)
    assert ckpt.exists()
    chunks: list[float] = []
    again = R.solve_value(BURGER, 0.3, cfg, progress=False, checkpoint=ckpt,
                          on_chunk=lambda t, d: chunks.append(t))
    assert chunks == []  # nothing left to solve
    np.testing.assert_array_equal(again.values, first.values)
    # A checkpoint of another problem is ignored, not resumed.
    other = R.solve_value(BURGER, 0.25, cfg, progress=False, checkpoint=ckpt)
    assert not np.array_equal(other.values, first.values)


def test_checkpoint_file_has_the_permissions_of_a_plain_write(tmp_path):
    ckpt = tmp_path / "ckpt.npz"
    with umask(0o027):
        R.solve_value(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3), progress=False,
                      checkpoint=ckpt)
        want = plain_mode(tmp_path)
    assert want == 0o640 and ckpt.stat().st_mode & 0o777 == want
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.npz"]


# ------------------------------------------------------------------------------------------------
# cache


def test_default_problem_uses_the_shipped_table_not_the_cache(cache):
    cfg = R.SolveConfig()
    assert R.is_shipped(BURGER, 0.3, cfg)
    table = R.load_table("burger")
    assert table.meta == R.read_table(R.shipped_path()).meta
    assert not R.cache_path(BURGER, 0.3, cfg).exists()
    assert not R.is_shipped(BURGER, 0.3, R.SolveConfig(shape=(51, 51, 51)))
    assert not R.is_shipped(PROFILES["waffle_pi"], 0.3, cfg)


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("LRCAM_CACHE_DIR", str(tmp_path / "a"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert R.cache_dir() == tmp_path / "a"
    monkeypatch.delenv("LRCAM_CACHE_DIR")
    assert R.cache_dir() == tmp_path / "xdg" / "lrcam"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert R.cache_dir() == tmp_path / "home" / ".cache" / "lrcam"


def test_cache_key_changes_with_every_parameter_that_changes_the_result(cache):
    base = R.SolveConfig(shape=(SMALL,) * 3)
    ref = R.cache_path(BURGER, 0.3, base)
    variants = [
        R.cache_path(RobotProfile("b", 0.23, 2.84, 0.1), 0.3, base),
        R.cache_path(RobotProfile("b", 0.22, 2.0, 0.1), 0.3, base),
        R.cache_path(BURGER, 0.25, base),
        R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL, SMALL, 31))),
        R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, extent=2.0)),
        R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, accuracy="high")),
        R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, tol=1e-4)),
        R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, window_s=0.5)),
    ]
    assert len({ref, *variants}) == len(variants) + 1
    # The name of the robot does not change the result, so it does not change the key.
    assert R.cache_path(RobotProfile("other", 0.22, 2.84, 0.2), 0.3, base) == ref
    # Nor does the give-up horizon.
    assert R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3, max_horizon_s=5.0)) == ref
    assert ref.parent == cache


def test_cached_table_is_reused(small, cache):
    path = R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3))
    assert path.exists() and path.stat().st_mode & 0o777 == plain_mode(cache)
    stamp = path.stat().st_mtime_ns
    ctx = no_warnings()
    again = R.load_table(BURGER, grid=SMALL)
    ctx.__exit__(None, None, None)
    assert path.stat().st_mtime_ns == stamp  # not rewritten, so not recomputed
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(small.values))
    assert not [p.name for p in cache.iterdir() if p.name.startswith(".")]  # no temporary file


def test_corrupt_cache_file_is_recomputed_with_a_warning(small, cache):
    path = R.cache_path(BURGER, 0.3, R.SolveConfig(shape=(SMALL,) * 3))
    path.write_bytes(path.read_bytes()[:1000])  # truncated
    with pytest.warns(R.CacheWarning, match="not a readable .npz file.*recomputing"):
        table = R.load_table(BURGER, grid=SMALL, progress=False)
    np.testing.assert_allclose(np.asarray(table.values), np.asarray(small.values), atol=1e-6)
    R.read_table(path)  # and the file is good again


def test_cache_file_with_other_parameters_is_recomputed(small, cache):
    other = RobotProfile("slower-turn", v_max=0.22, w_max=2.0, radius_m=0.1)
    cfg = R.SolveConfig(shape=(SMALL,) * 3)
    path = R.cache_path(other, 0.3, cfg)
    R.save_table(small, path)  # burger's table where w_max = 2.0's belongs
    with pytest.warns(R.CacheWarning, match=r"other parameters: w_max=2.84 \(expected 2.0\)"):
        table = R.load_table(other, 0.3, grid=SMALL, progress=False)
    assert table.meta.w_max == 2.0
    assert R.read_table(path).meta.w_max == 2.0
    # A slower turn makes a bigger tube.
    assert (np.asarray(table.values) <= 0).sum() > (np.asarray(small.values) <= 0).sum()


def test_cache_file_with_an_impossible_margin_is_recomputed_not_used(small, cache):
    """A cached table whose meta says eps = -5 (everything else valid) would switch the filter
    off: it is broken, recomputed with a warning, and the filter acts again."""
    cfg = R.SolveConfig(shape=(SMALL,) * 3)
    path = R.cache_path(BURGER, 0.3, cfg)
    meta = json.loads(small.meta.to_json())
    _rewrite(R.save_table(small, path), path, meta=json.dumps({**meta, "eps": -5.0}))
    with pytest.warns(R.CacheWarning, match=r"eps must be positive, got -5.0; recomputing"):
        table = R.load_table(BURGER, grid=SMALL, progress=False)
    assert table.meta.eps == small.meta.eps > 0
    assert R.read_table(path).meta.eps == small.meta.eps


def test_a_table_that_cannot_be_cached_is_kept_with_a_warning(small, tmp_path):
    """A cache folder that cannot be created (it would lie under a regular file: refused for
    root too, unlike a chmod) loses nothing: one warning line naming the file and the reason,
    and the caller keeps the table."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    path = blocker / "lrcam" / "t.npz"
    with pytest.warns(R.CacheWarning) as caught:
        assert R.cache_table(small, path) is False
    (warning,) = caught
    assert str(warning.message) == (f"could not cache the value table in {str(path)!r} (Not a "
                                    "directory); it is kept in memory for this run only")
    assert blocker.read_text() == "" and sorted(tmp_path.iterdir()) == [blocker]
    assert R.cache_table(small, tmp_path / "ok" / "t.npz") is True


# ------------------------------------------------------------------------------------------------
# file format


def _rewrite(src: Path, dst: Path, values=None, meta=None) -> None:
    with np.load(src, allow_pickle=False) as z:
        v = z["values"] if values is None else values
        m = str(z["meta"]) if meta is None else meta
    with open(dst, "wb") as fh:
        np.savez_compressed(fh, values=v, meta=np.array(m))


def test_table_file_round_trip_uses_no_pickle(small, tmp_path):
    path = R.save_table(small, tmp_path / "t.npz")
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == ["meta.npy", "values.npy"]
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        assert z["values"].dtype == np.float32
    assert meta["format_version"] == R.FORMAT_VERSION and meta["shape"] == [SMALL] * 3
    back = R.read_table(path, {"v_max": 0.22, "shape": (SMALL,) * 3})
    assert back.meta == small.meta
    np.testing.assert_array_equal(np.asarray(back.values), np.asarray(small.values))


_META_CHANGES = {
    "eps": lambda m: {"eps": -5.0},
    "eps_zero": lambda m: {"eps": 0.0},
    "eps_small": lambda m: {"eps": m["max_drop"] / 2},
    "drop": lambda m: {"max_drop": -0.1},
    "tol": lambda m: {"tol": 0.0},
    "eps_dt": lambda m: {"eps_dt": -0.1},
    "horizon": lambda m: {"horizon_s": 0.0},
    "speed": lambda m: {"v_max": -0.22},
    "extent": lambda m: {"extent": 0.2},
    "window": lambda m: {"window_s": 0.01},
    "margin": lambda m: {"edge_margin_cells": -1},
}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ("truncate", "not a readable .npz"),
        ("nan", "NaN or infinity"),
        ("float64", "float32"),
        ("shape", "expected float32"),
        ("version", "format version 99"),
        ("json", "not valid JSON"),
        ("field", "metadata fields differ"),
        ("positive_disc", "V > 0 on the danger disc"),
        ("pickle", "not a readable .npz"),
        ("eps", "eps must be positive, got -5.0"),
        ("eps_zero", "eps must be positive"),
        ("eps_small", "is not the one-step drop"),
        ("drop", "is not the one-step drop"),
        ("tol", "tol must be positive"),
        ("eps_dt", "eps_dt must be positive"),
        ("horizon", "horizon_s must be positive"),
        ("speed", "v_max must be positive"),
        ("extent", "must exceed the danger radius"),
        ("window", "window_s 0.01 is shorter than chunk_s"),
        ("margin", "edge_margin_cells must be >= 0"),
        ("above_distance", "V exceeds the signed distance"),
    ],
)
def test_user_given_broken_table_is_a_value_error_naming_the_file(small, tmp_path, change, match):
    good = R.save_table(small, tmp_path / "good.npz")
    bad = tmp_path / f"bad-{change}.npz"
    meta = json.loads(small.meta.to_json())
    values = np.asarray(small.values).copy()
    if change == "truncate":
        bad.write_bytes(good.read_bytes()[:500])
    elif change == "nan":
        values[3, 4, 5] = np.nan
        _rewrite(good, bad, values=values)
    elif change == "float64":
        _rewrite(good, bad, values=values.astype(np.float64))
    elif change == "shape":
        _rewrite(good, bad, values=values[:-1])
    elif change == "version":
        _rewrite(good, bad, meta=json.dumps({**meta, "format_version": 99}))
    elif change == "json":
        _rewrite(good, bad, meta="{not json")
    elif change == "field":
        _rewrite(good, bad, meta=json.dumps({**meta, "extra": 1}))
    elif change == "positive_disc":
        _rewrite(good, bad, values=np.abs(values))
    elif change in _META_CHANGES:
        _rewrite(good, bad, meta=json.dumps({**meta, **_META_CHANGES[change](meta)}))
    elif change == "above_distance":
        values[-1, -1, :] = 10.0  # a corner of the grid, far outside the tube
        _rewrite(good, bad, values=values)
    elif change == "pickle":
        with open(bad, "wb") as fh:
            np.savez(fh, values=np.array([object()], dtype=object), meta=np.array("{}"))
    with pytest.raises(ValueError, match=match) as err:
        R.read_user_table(bad)
    assert str(bad) in str(err.value)


def test_saved_table_has_the_permissions_of_a_plain_write(small, tmp_path):
    with umask(0o027):
        path = R.save_table(small, tmp_path / "t.npz")
        want = plain_mode(tmp_path)
    assert want == 0o640 and path.stat().st_mode & 0o777 == want
    with umask(0o022):
        R.save_table(small, path)  # replacing a file: the umask of now, as open(path, "w")
        assert path.stat().st_mode & 0o777 == plain_mode(tmp_path) == 0o644


def test_failed_table_write_leaves_the_old_file_and_no_temporary_file(small, tmp_path,
                                                                      monkeypatch):
    path = R.save_table(small, tmp_path / "t.npz")
    before = path.read_bytes()

    def fail(fh, **arrays):
        fh.write(b"PK half a zip")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", fail)
    with pytest.raises(OSError, match="No space left"):
        R.save_table(small, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["t.npz"]


def test_user_given_table_for_another_problem_is_a_value_error(small, tmp_path):
    path = R.save_table(small, tmp_path / "t.npz")
    with pytest.raises(ValueError, match=r"other parameters: danger_radius=0.3 \(expected 0.25\)"):
        R.read_user_table(path, BURGER, 0.25)
    with pytest.raises(ValueError, match="w_max=2.84"):
        R.read_user_table(path, RobotProfile("x", 0.22, 1.0, 0.1))
    with pytest.raises(ValueError, match="does not exist"):
        R.read_user_table(tmp_path / "missing.npz")
    assert R.read_user_table(path, BURGER, 0.3).meta == small.meta


def test_filter_eps_at_another_period_is_measured(small):
    assert R.filter_eps(small, BURGER, 0.1) == small.eps
    slower = R.filter_eps(small, BURGER, 0.2)
    assert slower > small.eps  # a longer period allows a larger drop
    assert slower == R.eps_from_drop(R.max_one_step_drop(small, BURGER, 0.2))
    # The stored measurement is reproducible.
    assert R.max_one_step_drop(small, BURGER, 0.1) == pytest.approx(small.meta.max_drop, abs=1e-7)


def test_shipped_file_reads_without_pickle_and_matches_its_metadata():
    path = R.shipped_path()
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"values", "meta"}
        meta = json.loads(str(z["meta"]))
    assert meta["solver"].startswith("hj_reachability")
    assert os.access(path, os.R_OK)
    assert float(jnp.min(R.read_table(path).values)) == pytest.approx(-0.3, abs=1e-3)
