"""Value tables of an ordered pair of different robots (issue 36): the file format (old self-pair
files unchanged), the API and the CLI, the refusal of a faster pursuer, and independent checks of
an asymmetric table (exact values and bounds the game implies for unequal speeds, and the
ordering of values a wider control set implies).

Solves are coarse (31^3, a few seconds each); the shipped 101^3 pair tables are only read.
"""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from lrcam import reachability as R
from lrcam.cli import main
from lrcam.config import PROFILES, RobotProfile
from lrcam.reachability import store
from lrcam.reachability.plausible import implausible

BURGER, WAFFLE = PROFILES["burger"], PROFILES["waffle_pi"]
COARSE = R.SolveConfig(shape=(31, 31, 31))


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LRCAM_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def coarse_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("pair-cache")


@pytest.fixture(scope="module")
def coarse_pair(coarse_cache):
    """waffle_pi evader against a burger pursuer, d = 0.415, 31^3, solved into a module cache
    by load_table (the names as the CLI passes them)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LRCAM_CACHE_DIR", str(coarse_cache))
        return R.load_table("waffle_pi", config=COARSE, pursuer="burger", progress=False)


def _box(rng: np.random.Generator, n: int, e: float) -> np.ndarray:
    return np.stack([rng.uniform(-e, e, n), rng.uniform(-e, e, n),
                     rng.uniform(-math.pi, math.pi, n)], -1).astype(np.float32)


def straight_run_bound(x: np.ndarray, v_i: float, v_j: float, d: float) -> np.ndarray:
    """A lower bound of V from one evader strategy, running straight ahead: robot j stays within
    v_j t of where it started, so the distance at time t is at least |p_i(t) - p_j(0)| - v_j t
    (p_i(t) = (v_i t, 0)); V >= its least value over t, less d. On the rear axis of a faster
    evader (py = 0, px < 0) it equals the signed distance, V's upper bound: V is exact there."""
    t = np.linspace(0.0, 30.0, 3001)[:, None]
    gap = np.hypot(v_i * t - x[:, 0], x[:, 1]) - v_j * t
    return gap.min(axis=0) - d


def _check_pair_value(table: R.ValueTable, tol_axis: float, tol_bound: float) -> None:
    m = table.meta
    d = m.danger_radius
    # The rear axis: exactly the signed distance, for every heading of j.
    px = np.linspace(-m.extent + 0.1, -d - 0.05, 25)
    th = np.linspace(-math.pi, math.pi, 24, endpoint=False)
    axis = np.stack(np.meshgrid(px, [0.0], th, indexing="ij"), -1).reshape(-1, 3)
    v = np.asarray(R.values(table, axis.astype(np.float32)))
    np.testing.assert_allclose(v, -axis[:, 0] - d, atol=tol_axis)
    # Everywhere: the straight run's bound from below, the signed distance from above.
    x = _box(np.random.default_rng(3), 20_000, m.extent)
    v = np.asarray(R.values(table, x))
    assert np.all(v >= straight_run_bound(x, m.v_max, m.v_j, d) - tol_bound)
    assert np.all(v <= np.hypot(x[:, 0], x[:, 1]) - d + 1e-5)


# ------------------------------------------------------------------------------------------------
# the file format and the API


def test_a_self_pair_keeps_its_file_name_hash_and_metadata():
    """A single profile is the pair (p, p): its cache name, hash and metadata are those it had
    before pair tables (the formula copied from the earlier store.cache_path), so user cache
    files and the shipped burger file keep loading."""
    cfg = R.SolveConfig(shape=(51, 51, 51))
    key = {"v_max": 0.22, "w_max": 2.84, "danger_radius": 0.3, **cfg.key(),
           "format_version": R.FORMAT_VERSION, "solver": store.solver_name()}
    key.pop("max_horizon_s", None)
    old = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    assert R.cache_path(BURGER, 0.3, cfg).name == f"hj-v0.22-w2.84-d0.3-51x51x51-{old}.npz"
    assert R.cache_path(R.Pair(BURGER, BURGER), 0.3, cfg) == R.cache_path(BURGER, 0.3, cfg)
    shipped = R.read_table(R.shipped_path())
    assert "pursuer" not in shipped.meta.to_json()
    assert shipped.meta.pursuer_v_max is None and shipped.meta.v_j == 0.22
    assert store.content_hash(shipped) == store.SHIPPED[0].sha256


def test_a_pair_table_names_both_robots_and_is_validated_on_load(coarse_pair, tmp_path):
    m = coarse_pair.meta
    assert (m.v_max, m.w_max, m.v_j, m.w_j) == (0.26, 1.82, 0.22, 2.84)
    assert m.danger_radius == 0.415 and m.eps >= m.max_drop > 0
    path = R.save_table(coarse_pair, tmp_path / "pair.npz")
    assert R.read_user_table(path, WAFFLE, 0.415, BURGER).meta == m
    with pytest.raises(ValueError, match=r"pair.npz' was made with other parameters: "
                                         r"pursuer_v_max=0.22 \(expected None\)"):
        R.read_user_table(path, WAFFLE)  # a self-pair table was asked for
    with pytest.raises(ValueError, match=r"v_max=0.26 \(expected 0.22\)"):
        R.read_user_table(path, BURGER, pursuer=WAFFLE)  # the other order
    # A file naming only one of the pursuer's limits is refused.
    raw = json.loads(m.to_json())
    del raw["pursuer_w_max"]
    bad = tmp_path / "half.npz"
    np.savez(bad, values=np.asarray(coarse_pair.values), meta=np.array(json.dumps(raw)))
    with pytest.raises(ValueError, match=r"half.npz'.*missing \['pursuer_w_max'\]"):
        R.read_table(bad)
    # Equal limits are a self pair, one representation.
    same = R.TableMeta(**{**raw, "pursuer_w_max": 1.82, "pursuer_v_max": 0.26})
    assert same.pursuer_v_max is None and "pursuer" not in same.to_json()


def test_load_table_caches_a_pair_apart_from_its_reverse_and_its_evader(
        coarse_pair, coarse_cache, monkeypatch):
    monkeypatch.setenv("LRCAM_CACHE_DIR", str(coarse_cache))
    path = R.cache_path(R.Pair(WAFFLE, BURGER), 0.415, COARSE)
    assert path.name.startswith("hj-v0.26-w1.82-vs-v0.22-w2.84-d0.415-31x31x31-")
    assert path != R.cache_path(WAFFLE, 0.415, COARSE)
    assert R.cached_file(R.Pair(WAFFLE, BURGER), 0.415, COARSE) == path
    assert R.cached_file(WAFFLE, 0.415, COARSE) is None
    again = R.load_table(R.Pair(WAFFLE, BURGER), config=COARSE, progress=False)  # no solve
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(coarse_pair.values))


def test_a_faster_pursuer_is_refused_before_any_solve(capsys):
    """burger (0.22 m/s) cannot outrun waffle_pi (0.26 m/s): that order has no finite tube."""
    with pytest.raises(R.DomainError, match=r"pursuer 'waffle_pi' \(v_max=0.26\) is faster "
                                            r"than the evader 'burger'"):
        R.load_pair_table(BURGER, WAFFLE)
    assert main(["hj", "compute", "--profile", "burger", "--pursuer", "waffle_pi",
                 "--grid", "21"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "evader 'waffle_pi', pursuer 'burger'" in err
    assert main(["hj", "compute", "--pursuer", "wafle"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lrcam: error: --pursuer: unknown robot profile 'wafle'")
    assert err.count("\n") == 1


# ------------------------------------------------------------------------------------------------
# independent checks of an asymmetric pair


def test_the_coarse_pair_value_meets_the_games_exact_values_and_bounds(coarse_pair):
    _check_pair_value(coarse_pair, tol_axis=0.02, tol_bound=0.02)


def test_more_turn_rate_for_the_evader_never_lowers_the_value(coarse_pair):
    """A wider control set for the maximising robot (w_i 1.82 -> 2.84 rad/s) can only raise V,
    a narrower one for the minimising robot (w_j 2.84 -> 1.5) too; both are strict somewhere."""
    agile = RobotProfile("agile", 0.26, 2.84, 0.22)
    clumsy = RobotProfile("clumsy", 0.22, 1.5, 0.105)
    base = np.asarray(coarse_pair.values)
    for evader, pursuer in ((agile, BURGER), (WAFFLE, clumsy)):
        other = R.compute_table(evader, 0.415, COARSE, pursuer=pursuer, progress=False)
        diff = np.asarray(other.values) - base
        assert diff.min() > -0.01, (evader.name, pursuer.name, diff.min())
        assert diff.max() > 0.05


def test_the_solve_says_its_expected_time_first_and_counts_chunks_against_it(capsys):
    pair = R.Pair(WAFFLE, BURGER)
    cfg = R.SolveConfig(shape=(21, 21, 21))
    R.solve_value(pair, 0.415, cfg, progress=True)
    err = capsys.readouterr().err
    first = err.splitlines()[0]
    steps, seconds = R.solve.solve_estimate(pair, cfg)
    assert first.startswith("lrcam: solving the HJ value for evader v_max=0.26, w_max=1.82 and "
                            "pursuer v_max=0.22, w_max=2.84, d=0.415 on a 21x21x21 grid: about ")
    assert f"~{steps:,} solver steps, ~{R.solve.expected_chunks(pair, cfg)} chunks" in first
    assert f"/{R.solve.expected_chunks(pair, cfg)} [" in err  # the bar's total


# ------------------------------------------------------------------------------------------------
# the shipped tables


@pytest.mark.parametrize("entry", store.SHIPPED, ids=lambda e: e.file)
def test_every_shipped_table_loads_without_a_solve_and_is_its_pair(entry):
    pair = entry.pair
    assert entry.danger_radius == pair.danger_radius
    table = R.load_pair_table(entry.evader, entry.pursuer)
    assert store.content_hash(table) == entry.sha256
    m = table.meta
    assert (m.v_max, m.w_max, m.v_j, m.w_j) == (pair.evader.v_max, pair.evader.w_max,
                                                pair.pursuer.v_max, pair.pursuer.w_max)
    assert m.shape == (101, 101, 101) and m.eps >= m.max_drop > 0
    assert R.cache_path(pair, entry.danger_radius, R.SolveConfig()).parent.exists() is False
    assert implausible(table) is None


def test_the_shipped_mixed_pair_meets_the_games_exact_values_and_bounds():
    table = R.load_pair_table("waffle_pi", "burger")
    assert R.is_shipped(R.Pair(WAFFLE, BURGER), 0.415, R.SolveConfig())
    _check_pair_value(table, tol_axis=0.005, tol_bound=0.005)


def test_hj_compute_finds_a_shipped_pair_and_names_both_robots(capsys):
    assert main(["hj", "compute", "--profile", "waffle_pi", "--pursuer", "burger"]) == 0
    out = capsys.readouterr().out
    assert ("evader v_max=0.26 m/s, w_max=1.82 rad/s against pursuer v_max=0.22 m/s, "
            "w_max=2.84 rad/s, d=0.415 m") in out
    assert "hj_waffle_pi_vs_burger_d0.415_101.npz" in out and "filter eps 0.095" in out
