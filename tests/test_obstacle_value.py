"""The robot-against-a-static-obstacle value (lrcam.reachability.obstacle): the HJ solve against
the analytic half-plane value, the lookup (shift invariance beyond the grid, the periodic wrap,
any shape), the half-plane value as a lower bound of the disc game's, and the table files and
cache.

Tolerances come from the grid: the value has a kink at phi = 0 (its phi-slope jumps from
-rho to +rho, rho = v_max / w_max the turning radius) that the scheme smooths over about a cell,
so a node may be off by up to rho * dphi / 4 (burger on 41 x 128: 0.95 mm; measured 0.11 mm),
and the bilinear lookup adds at most rho * dphi^2 / 8 (|d2V/dphi2| <= rho) between nodes.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam.config import PROFILES
from lrcam.io import data_path
from lrcam.reachability import obstacle as O
from lrcam.reachability.solve import DomainError
from lrcam.reachability.store import CacheWarning
from lrcam.reachability.table import TableError

BURGER = PROFILES["burger"]
RADIUS = 0.15  # burger's obstacle radius d/2
RHO = BURGER.v_max / BURGER.w_max  # its turning radius, 0.0775 m
DPHI = 2 * math.pi / O.ObstacleSolveConfig().shape[1]
NODE_TOL = RHO * DPHI / 4
LOOKUP_TOL = NODE_TOL + RHO * DPHI**2 / 8
# A second robot, on a coarse grid: waffle_pi's speeds, another radius.
OTHER = (0.26, 1.82)
OTHER_RADIUS = 0.2
SMALL = O.ObstacleSolveConfig(shape=(21, 64))


def analytic(s, phi, v_max, w_max, radius):
    """The closest approach of a full-rate turn away from heading phi, minus the radius: an
    independent computation of the half-plane value."""
    rho = v_max / w_max
    phi = np.asarray(phi)
    lost = np.where(np.abs(phi) < math.pi / 2, rho * (1 - np.abs(np.sin(phi))), 0.0)
    return np.asarray(s) - radius - lost


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A private per-user cache folder for this module (the real one is never touched)."""
    folder = tmp_path_factory.mktemp("lrcam-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LRCAM_CACHE_DIR", str(folder))
        yield folder


@pytest.fixture(scope="module")
def table() -> O.ObstacleTable:
    """burger at 0.15 m on the default grid, solved here (not the shipped file)."""
    return O.solve_obstacle_value(BURGER, RADIUS, progress=False)


@pytest.fixture(scope="module")
def other(cache) -> O.ObstacleTable:
    """The second robot, solved on first use into the module's cache."""
    return O.load_or_solve_obstacle(OTHER, OTHER_RADIUS, SMALL, progress=False)


# ------------------------------------------------------------------------------------------------
# the solve against the analytic value


def test_solved_nodes_match_the_analytic_value(table):
    s, phi = table.meta.coordinate_vectors()
    err = np.asarray(table.values) - analytic(s[:, None], phi[None], BURGER.v_max, BURGER.w_max,
                                              RADIUS)
    assert np.abs(err).max() <= NODE_TOL
    # Converged only once a head-on robot could have turned parallel (pi / 2 / w_max), and
    # inside the stated time.
    assert math.pi / 2 / BURGER.w_max <= table.meta.horizon_s <= 1.0
    assert table.meta.shape == (41, 128) and table.values.dtype == jnp.float32


def test_another_robot_matches_the_analytic_value_too(other):
    s, phi = other.meta.coordinate_vectors()
    tol = (OTHER[0] / OTHER[1]) * (2 * math.pi / SMALL.shape[1]) / 4
    err = np.asarray(other.values) - analytic(s[:, None], phi[None], *OTHER, OTHER_RADIUS)
    assert np.abs(err).max() <= tol
    assert (other.meta.v_max, other.meta.w_max, other.meta.radius) == (*OTHER, OTHER_RADIUS)


def test_lookup_between_nodes_matches_the_analytic_value(table):
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, 1.0, 20_000).astype(np.float32)
    phi = rng.uniform(-math.pi, math.pi, 20_000).astype(np.float32)
    v = np.asarray(O.obstacle_value(table, s, phi))
    assert np.abs(v - analytic(s, phi, BURGER.v_max, BURGER.w_max, RADIUS)).max() <= LOOKUP_TOL
    assert np.all(v <= s - RADIUS + 1e-6)  # never above the signed distance


def test_domain_radius_and_convergence_errors():
    with pytest.raises(DomainError, match=r"reaches s = 0.244 m with its edge margin, beyond"):
        O.solve_obstacle_value(BURGER, RADIUS, O.ObstacleSolveConfig(s_max=0.22), progress=False)
    # The check during the solve, for a game whose tube is not known beforehand.
    config = O.ObstacleSolveConfig(s_max=0.235)
    grid = O.obstacle_grid(config)
    with pytest.raises(DomainError, match=r"tube for a test reaches within 3 cells \(0.018 m\)"):
        O.converge_tube(O.WallDynamics(BURGER.v_max, BURGER.w_max), grid,
                        grid.states[..., 0] - RADIUS, config, what="for a test", progress=False)
    with pytest.raises(O.ConvergenceError, match="did not converge within 0.2 s of horizon"):
        O.solve_obstacle_value(BURGER, RADIUS, O.ObstacleSolveConfig(max_horizon_s=0.2),
                               progress=False)
    with pytest.raises(ValueError, match="obstacle radius 0.15 must exceed s_min 0.2"):
        O.solve_obstacle_value(BURGER, RADIUS, O.ObstacleSolveConfig(s_min=0.2), progress=False)
    with pytest.raises(ValueError, match="an obstacle radius is needed with"):
        O.solve_obstacle_value(OTHER)
    with pytest.raises(ValueError, match="v_max must be a number in"):
        O.solve_obstacle_value((-1.0, 2.0), 0.15)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"shape": (5, 64)}, "two integers >= 11"),
    ({"shape": (21, 21, 21)}, "two integers"),
    ({"accuracy": "ultra"}, "accuracy"),
    ({"tol": 0.0}, "tol"),
    ({"s_max": float("nan")}, "s_max"),
    ({"s_min": 1.0}, "s_min 1.0 must be below s_max 1.0"),
    ({"window_s": 0.01}, "window_s"),
])
def test_solve_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match) as err:
        O.ObstacleSolveConfig(**kwargs)
    assert "\n" not in str(err.value)


# ------------------------------------------------------------------------------------------------
# the lookup


def test_lookup_beyond_the_grid_uses_shift_invariance(table):
    phi = np.linspace(-math.pi, math.pi, 37, dtype=np.float32)
    for s, edge in ((1.3, 1.0), (25.0, 1.0), (1e4, 1.0), (-0.4, 0.0), (-3.0, 0.0)):
        v = np.asarray(O.obstacle_value(table, jnp.full_like(phi, s), phi))
        at_edge = np.asarray(O.obstacle_value(table, jnp.full_like(phi, edge), phi))
        np.testing.assert_allclose(v, at_edge + (s - edge), atol=1e-6 * abs(s) + 1e-6)
        want = analytic(s, phi, BURGER.v_max, BURGER.w_max, RADIUS)
        assert np.abs(v - want).max() <= LOOKUP_TOL + 1e-6 * abs(s)
    # Far from danger: positive, whatever the heading.
    far = np.asarray(O.obstacle_value(table, jnp.full_like(phi, 1e6), phi))
    assert np.all(np.isfinite(far)) and np.all(far > 1e6 - 1)


def test_lookup_wraps_phi_periodically(table):
    s = np.full(5, 0.4, np.float32)
    base = np.asarray(O.obstacle_value(table, s, np.float32([-3.0, -1.0, 0.0, 0.7, 3.1])))
    for k in (-3, -1, 1, 2):
        shifted = np.float32([-3.0, -1.0, 0.0, 0.7, 3.1]) + np.float32(2 * math.pi * k)
        np.testing.assert_allclose(O.obstacle_value(table, s, shifted), base, atol=1e-5)
    # -pi and +pi are one heading (node 0), and the value is continuous across it: the cell
    # between the last node and node 0 interpolates between them.
    edge = np.asarray(O.obstacle_value(table, s[:4], np.float32([-math.pi, math.pi,
                                                               math.pi - 1e-3, -math.pi + 1e-3])))
    np.testing.assert_allclose(edge, 0.4 - RADIUS, atol=1e-5)  # heading away: V = s - radius
    last = np.asarray(table.values)[:, -1]
    first = np.asarray(table.values)[:, 0]
    s_nodes, phi_nodes = table.meta.coordinate_vectors()
    mid = np.float32(phi_nodes[-1] + DPHI / 2)
    v_mid = np.asarray(O.obstacle_value(table, s_nodes.astype(np.float32),
                                        np.full(len(s_nodes), mid)))
    np.testing.assert_allclose(v_mid, (last + first) / 2, atol=1e-6)


def test_lookup_takes_any_shape_and_is_jittable(table):
    assert O.obstacle_value(table, 0.3, 0.0).shape == ()
    v = O.obstacle_value(table, jnp.linspace(0, 1, 5)[:, None], jnp.linspace(-3, 3, 7)[None])
    assert v.shape == (5, 7)
    x = jnp.ones((2, 3, 4)) * 0.2
    assert O.obstacle_value(table, x, x).shape == (2, 3, 4)
    f = jax.jit(jax.vmap(lambda s, p: O.obstacle_value(table, s, p)))
    np.testing.assert_allclose(f(jnp.linspace(0, 1, 5), jnp.zeros(5)),
                               O.obstacle_value(table, jnp.linspace(0, 1, 5), jnp.zeros(5)))
    nan = np.asarray(O.obstacle_value(table, jnp.float32([np.nan, 0.3]), jnp.float32([0, np.nan])))
    assert np.all(np.isnan(nan))


# ------------------------------------------------------------------------------------------------
# the half-plane value as a lower bound of the disc game's


class DiscDynamics(O.WallDynamics):
    """A robot against a disc: r the distance to its centre, phi = heading - bearing to the
    centre. r' = -v cos(phi). The bearing beta of q = centre - robot turns at
    (q x q') / r^2 with q' = -v (cos theta, sin theta), which is -v sin(phi) / r, so
    phi' = w + v sin(phi) / r (passing a pillar on its right, phi > 0, the pillar falls behind
    and phi grows). With the other sign no robot ever escapes and the tube never converges."""

    def open_loop_dynamics(self, state, time):
        r, phi = state
        return jnp.array([-self.v_max * jnp.cos(phi), self.v_max * jnp.sin(phi) / r])


DISC = DiscDynamics(BURGER.v_max, BURGER.w_max)  # one object: one compiled hj.step


def turn_away_closest(r, phi, dt=5e-4):
    """Closest distance to the centre of a disc under full-rate turning away until the disc is
    abeam (|phi| >= pi/2), then straight: exact unicycle steps of dt, robot at the origin,
    centre at (r, 0), heading phi. A feasible control, so its value is <= the disc game's."""
    v, w = BURGER.v_max, BURGER.w_max
    x, y, th = np.zeros_like(r), np.zeros_like(r), phi.copy()
    turn = np.where(phi >= 0, w, -w)
    closest = r.copy()
    for _ in range(int(math.pi / w / dt) + 10):
        ph = np.mod(th - np.arctan2(-y, r - x) + math.pi, 2 * math.pi) - math.pi
        x, y = x + v * np.cos(th) * dt, y + v * np.sin(th) * dt
        th = th + np.where(np.abs(ph) < math.pi / 2, turn, 0.0) * dt
        closest = np.minimum(closest, np.hypot(r - x, y))
    return closest


@pytest.mark.parametrize("target", [0.15, 0.3])  # a point obstacle; a pillar of 0.15 m
def test_half_plane_value_is_a_lower_bound_of_the_disc_game(table, target):
    """The claim the shield relies on: against a convex feature (a disc of radius
    target = pillar + 0.15 m) the half-plane value at the nearest point, V_hp(r - pillar, phi),
    is at most the disc game's V_disc(r, phi), up to the two grids' tolerance."""
    lo = target - 0.1  # off the centre (phi' is singular there); optimal paths stay above it
    config = O.ObstacleSolveConfig(shape=(61, 128), s_min=lo, s_max=lo + 0.6)
    grid = O.obstacle_grid(config)
    res = O.converge_tube(DISC, grid, grid.states[..., 0] - target, config, progress=False)
    r, phi = np.meshgrid(*O.ObstacleMeta(BURGER.v_max, BURGER.w_max, target, config,
                                         res.horizon_s, "").coordinate_vectors(), indexing="ij")
    keep = (r >= target) & (r <= config.s_max - config.edge_margin_cells * config.ds)
    r, phi, v_disc = r[keep], phi[keep], res.values[keep]
    # The disc solve itself, against the turn-away policy (which also checks phi's sign).
    policy = turn_away_closest(r, phi) - target
    assert np.abs(v_disc - policy).max() <= NODE_TOL
    head_on = np.abs(phi) < 1e-9
    want = np.sqrt(r[head_on] ** 2 + RHO**2) - RHO - target  # the turning circle's approach
    assert np.abs(v_disc[head_on] - want).max() <= NODE_TOL
    # The bound, from the solved half-plane table.
    pillar = target - RADIUS
    v_hp = np.asarray(O.obstacle_value(table, (r - pillar).astype(np.float32),
                                       phi.astype(np.float32)))
    assert np.max(v_hp - v_disc) <= 2 * NODE_TOL
    # Tight when heading away (both are the distance), strictly lower head-on.
    away = np.abs(phi) >= math.pi / 2
    assert np.abs(v_hp[away] - v_disc[away]).max() <= 2 * NODE_TOL
    near = head_on & (r <= target + 0.1)  # the disc curves away (by >= 7 mm there)
    assert np.all(v_disc[near] - v_hp[near] >= 0.005)


# ------------------------------------------------------------------------------------------------
# files and cache


def test_save_and_read_round_trip(table, tmp_path):
    path = O.save_obstacle_table(table, tmp_path / "t.npz")
    back = O.read_obstacle_table(path, {"v_max": BURGER.v_max, "radius": RADIUS,
                                        "config": O.ObstacleSolveConfig()})
    assert back.meta == table.meta
    np.testing.assert_array_equal(np.asarray(back.values), np.asarray(table.values))
    with pytest.raises(TableError, match=r"made with other parameters: radius=0.15 \(expected"):
        O.read_obstacle_table(path, {"radius": 0.2})
    with pytest.raises(TableError, match="made with other parameters: config="):
        O.read_obstacle_table(path, {"config": SMALL})
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == ["meta", "values"] and z["meta"].dtype.kind == "U"


def _write(path, values, meta):
    with open(path, "wb") as fh:
        np.savez(fh, values=values, meta=np.array(json.dumps(meta)))


def _meta(table, **changes):
    meta = json.loads(table.meta.to_json())
    for name, value in changes.items():
        if name in meta["config"]:
            meta["config"][name] = value
        else:
            meta[name] = value
    return meta


def _bad_tables(table):
    v = np.asarray(table.values)
    s = table.meta.coordinate_vectors()[0]
    bare = np.broadcast_to((s - RADIUS)[:, None], v.shape).astype(np.float32)
    nan = v.copy()
    nan[3, 4] = np.nan
    missing = _meta(table)
    del missing["horizon_s"]
    return {
        "v_max": (v, _meta(table, v_max=-0.22), "v_max must be in"),
        "w_max": (v, _meta(table, w_max=1e3), "w_max must be in"),
        "radius": (v, _meta(table, radius=0.0), "radius must be positive"),
        "horizon": (v, _meta(table, horizon_s=0.0), "horizon_s must be positive"),
        "s_max": (v, _meta(table, s_max=0.2), "s_max 0.2 does not hold the tube"),
        "s_min": (v, _meta(table, s_min=0.16), "s_min 0.16 must be below the radius"),
        "speed text": (v, _meta(table, v_max="fast"), "v_max is not a finite number"),
        "config": (v, _meta(table, tol=-1.0), "metadata config: tol must be a positive"),
        "fields": (v, missing, r"metadata fields differ \(missing \['horizon_s'\]"),
        "version": (v, _meta(table, format_version=2), "format version 2, expected 1"),
        "shape": (v[:, :64], _meta(table), r"values are float32 \(41, 64\), expected"),
        "dtype": (v.astype(np.float64), _meta(table), "values are float64"),
        "nan": (nan, _meta(table), "NaN or infinity"),
        "above": (v + 0.01, _meta(table), "V exceeds the signed distance"),
        "far below": (v - 0.1, _meta(table), "more than the turning radius"),
        "bare distance": (bare, _meta(table), "heading straight at the wall loses only"),
    }


@pytest.mark.parametrize("case", ["v_max", "w_max", "radius", "horizon", "s_max", "s_min",
                                  "speed text", "config", "fields", "version", "shape", "dtype",
                                  "nan", "above", "far below", "bare distance"])
def test_impossible_tables_are_refused_in_one_line(table, tmp_path, case):
    values, meta, match = _bad_tables(table)[case]
    path = tmp_path / "bad.npz"
    _write(path, values, meta)
    with pytest.raises(TableError, match=match) as err:
        O.read_obstacle_table(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value, ValueError)


def test_corrupt_files_are_refused_in_one_line(table, tmp_path):
    good = O.save_obstacle_table(table, tmp_path / "good.npz").read_bytes()
    pairwise = data_path("hj_burger_d0.3_101.npz")
    cases = {
        "garbage": (b"not an npz at all", "is not a readable .npz file"),
        "truncated": (good[: len(good) // 2], "is not a readable .npz file"),
    }
    for name, (data, match) in cases.items():
        path = tmp_path / f"{name}.npz"
        path.write_bytes(data)
        with pytest.raises(TableError, match=match) as err:
            O.read_obstacle_table(path)
        assert "\n" not in str(err.value)
    with pytest.raises(TableError, match="metadata fields differ"):
        O.read_obstacle_table(pairwise)  # a pairwise table is not an obstacle table
    with pytest.raises(TableError, match="does not exist"):
        O.read_obstacle_table(tmp_path / "none.npz")
    path = tmp_path / "extra.npz"
    np.savez(path, values=np.asarray(table.values), meta=np.array(table.meta.to_json()),
             x=np.zeros(1))
    with pytest.raises(TableError, match="expected arrays 'values' and 'meta'"):
        O.read_obstacle_table(path)
    path = tmp_path / "json.npz"
    np.savez(path, values=np.asarray(table.values), meta=np.array("{not json"))
    with pytest.raises(TableError, match="metadata is not valid JSON"):
        O.read_obstacle_table(path)


def test_default_problem_uses_the_shipped_table(cache, table):
    shipped = O.load_or_solve_obstacle()  # burger, d/2 = 0.15 m, the default grid
    assert shipped.meta.radius == RADIUS and shipped.meta == table.meta
    np.testing.assert_allclose(np.asarray(shipped.values), np.asarray(table.values), atol=1e-5)
    assert O.load_or_solve_obstacle(BURGER, RADIUS).meta == shipped.meta
    assert not list(cache.glob("hj-obstacle-v0.22-*"))  # no solve, nothing cached


def test_other_problems_are_solved_once_then_cached(cache, other):
    path = O.obstacle_cache_path(*OTHER, OTHER_RADIUS, SMALL)
    assert path.parent == cache and path.exists()
    assert path.with_name(path.name + ".sha256").exists()
    stamp = path.stat().st_mtime_ns
    again = O.load_or_solve_obstacle(OTHER, OTHER_RADIUS, SMALL, progress=False)
    assert path.stat().st_mtime_ns == stamp  # read, not solved again
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(other.values))
    assert len({path, O.obstacle_cache_path(*OTHER, 0.25, SMALL),
                O.obstacle_cache_path(0.26, 1.9, OTHER_RADIUS, SMALL),
                O.obstacle_cache_path(*OTHER, OTHER_RADIUS, O.ObstacleSolveConfig())}) == 4


def test_unusable_cache_files_are_solved_again(cache, other):
    path = O.obstacle_cache_path(*OTHER, OTHER_RADIUS, SMALL)
    good = path.read_bytes()
    for damage in ("truncate", "hash"):
        if damage == "truncate":
            path.write_bytes(good[:100])
        else:  # a valid table that this cache did not solve (its recorded hash differs)
            path.with_name(path.name + ".sha256").write_text("0" * 64 + "\n")
        with pytest.warns(CacheWarning, match="recomputing it"):
            fresh = O.load_or_solve_obstacle(OTHER, OTHER_RADIUS, SMALL, progress=False)
        np.testing.assert_allclose(np.asarray(fresh.values), np.asarray(other.values), atol=1e-6)
        assert O.read_obstacle_table(path).meta == other.meta  # rewritten, valid
