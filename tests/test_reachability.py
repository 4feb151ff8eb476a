"""The HJ safety value on the shipped burger table: its properties, the lookup, the optimal
controls, the one-step drop behind eps, and the least-restrictive filter's guarantee.

Everything here runs on the shipped 101^3 table (no solve); test_reachability_solve.py covers
solving, caching and the 51^3 / 101^3 comparison.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import reachability as R
from lrcam.config import DT_S, PROFILES
from lrcam.dynamics import relative_state, unicycle_step

BURGER = PROFILES["burger"]
D = 0.3
W = BURGER.w_max
V = BURGER.v_max


@pytest.fixture(scope="module")
def table() -> R.ValueTable:
    return R.load_table(BURGER)


def box_states(rng: np.random.Generator, n: int, e: float = 1.5) -> np.ndarray:
    return np.stack(
        [rng.uniform(-e, e, n), rng.uniform(-e, e, n), rng.uniform(-math.pi, math.pi, n)], -1
    ).astype(np.float32)


# ------------------------------------------------------------------------------------------------
# the shipped table


def test_shipped_table_is_the_default_problem_converged(table):
    m = table.meta
    assert R.shipped_path().exists()
    assert R.shipped_path().stat().st_size < 5_000_000  # "a few MB"
    assert (m.v_max, m.w_max, m.danger_radius) == (0.22, 2.84, 0.3)
    assert m.shape == (101, 101, 101) and m.extent == 1.5 and m.accuracy == "very_high"
    assert m.tol == 1e-3 and m.window_s == 0.25 and m.chunk_s == 0.05
    assert 0.5 < m.horizon_s < R.SolveConfig().max_horizon_s
    assert table.values.dtype == jnp.float32 and table.values.shape == m.shape
    # eps is the measured largest one-step drop rounded up to a millimetre.
    assert m.eps_dt == DT_S and m.max_drop <= m.eps < m.max_drop + 1e-3
    assert m.eps == R.eps_from_drop(m.max_drop)


def test_value_nonpositive_on_the_whole_danger_disc(table):
    rng = np.random.default_rng(0)
    r = D * np.sqrt(rng.uniform(0, 1, 50_000))  # uniform over the disc, its edge included
    a = rng.uniform(-math.pi, math.pi, 50_000)
    x = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-math.pi, math.pi, 50_000)], -1)
    edge = np.stack([D * np.cos(a), D * np.sin(a), a], -1)
    assert float(jnp.max(R.values(table, x.astype(np.float32)))) <= 0.0
    assert float(jnp.max(R.values(table, edge.astype(np.float32)))) <= 1e-6
    # ... and at every grid node inside the disc.
    cx, cy, _ = table.meta.coordinate_vectors()
    inside = np.hypot(cx[:, None], cy[None, :]) < D - 1e-6  # the edge node is 6e-8 in float32
    assert float(np.max(np.asarray(table.values)[inside])) <= 0.0


def test_value_is_bounded_by_and_far_away_equal_to_the_signed_distance(table):
    rng = np.random.default_rng(1)
    x = box_states(rng, 100_000, e=2.5)
    sd = np.hypot(x[:, 0], x[:, 1]) - D
    v = np.asarray(R.values(table, x))
    assert np.all(v <= sd + 1e-6)
    # Outside the grid box the value is the signed distance, exactly.
    out = (np.abs(x[:, 0]) > 1.5) | (np.abs(x[:, 1]) > 1.5)
    assert out.sum() > 1000
    np.testing.assert_allclose(v[out], sd[out], atol=1e-6)
    # Inside the box, far from the tube where the pursuer cannot close the distance (straight
    # behind, ahead or beside, heading the same way), V is the distance too.
    s = np.linspace(0.6, 1.45, 30, dtype=np.float32)
    z = np.zeros_like(s)
    for far in (np.stack([-s, z, z], -1), np.stack([s, z, z], -1), np.stack([z, s, z], -1)):
        np.testing.assert_allclose(np.asarray(R.values(table, far)), s - D, atol=5e-3)


def test_mirror_symmetry(table):
    # The game is symmetric under (px, py, th) -> (px, -py, -th). The solver keeps it to within
    # 2 mm (its upwinding is not exactly symmetric); we allow 5 mm, the 51^3-vs-101^3 scale.
    v = np.asarray(table.values)
    n = v.shape[2]
    mirrored = v[:, ::-1, (-np.arange(n)) % n]  # py nodes symmetric; theta node k <-> -k
    assert np.max(np.abs(v - mirrored)) < 5e-3
    x = box_states(np.random.default_rng(2), 50_000)
    xm = x * np.array([1, -1, -1], np.float32)
    assert float(jnp.max(jnp.abs(R.values(table, x) - R.values(table, xm)))) < 5e-3


def test_head_on_known_states(table):
    # Agent j straight ahead, heading back at agent i (theta = pi).
    v = np.asarray(R.values(table, jnp.array([[0.4, 0.0, math.pi], [1.2, 0.0, math.pi]])))
    assert v[0] < -0.05  # 0.4 m head-on: a collision the evader cannot avoid
    assert v[1] > 0.5  # 1.2 m head-on: safe with a wide margin
    # The tube's largest extent is head-on and about 0.5 m for burger.
    s = np.linspace(0.3, 1.0, 701, dtype=np.float32)
    head_on = np.stack([s, np.zeros_like(s), np.full_like(s, math.pi)], -1)
    edge = s[np.argmax(np.asarray(R.values(table, head_on)) > 0)]
    assert 0.45 < edge < 0.56


# ------------------------------------------------------------------------------------------------
# lookup


def test_lookup_agrees_with_hj_reachability_interpolate(table):
    grid = R.make_grid(R.SolveConfig())
    hj_vg = jax.jit(jax.vmap(jax.value_and_grad(lambda s: grid.interpolate(table.values, s))))
    rng = np.random.default_rng(3)
    x = box_states(rng, 100_000)
    hv, hg = hj_vg(jnp.asarray(x))
    # The bare interpolant is hj-reachability's, to float32 precision.
    v, g = R.interpolate(table, x)
    np.testing.assert_allclose(np.asarray(v), np.asarray(hv), atol=2e-6)
    # Gradients too, away from cell faces (where the interpolant's gradient jumps and jax.grad
    # of floor() picks either side).
    pos = (x - np.array(grid.domain.lo)) / np.array(grid.spacings)
    frac = pos - np.floor(pos)
    away = np.all((frac > 1e-3) & (frac < 1 - 1e-3), axis=1)
    np.testing.assert_allclose(np.asarray(g)[away], np.asarray(hg)[away], atol=2e-4)
    # The public lookup is that interpolant capped by the signed distance.
    sd = np.hypot(x[:, 0], x[:, 1]) - D
    vv, gg = R.value_and_grad(table, x)
    np.testing.assert_allclose(np.asarray(vv), np.minimum(np.asarray(hv), sd), atol=2e-6)
    uncapped = np.asarray(hv) < sd - 1e-4
    np.testing.assert_allclose(np.asarray(gg)[uncapped & away], np.asarray(hg)[uncapped & away],
                               atol=2e-4)


def test_lookup_is_periodic_in_theta_and_batched_over_any_leading_axes(table):
    rng = np.random.default_rng(4)
    x = box_states(rng, 24).reshape(2, 3, 4, 3)
    v, g = R.value_and_grad(table, x)
    assert v.shape == (2, 3, 4) and g.shape == (2, 3, 4, 3)
    shifted = x + np.array([0, 0, 2 * math.pi], np.float32) * rng.integers(-3, 4, (2, 3, 4, 1))
    np.testing.assert_allclose(np.asarray(R.values(table, shifted)), np.asarray(v), atol=2e-5)
    # theta = +pi and -pi are the same grid node
    a = R.values(table, jnp.array([[0.5, 0.1, math.pi], [0.5, 0.1, -math.pi]]))
    assert abs(float(a[0] - a[1])) < 1e-5


def test_gradient_matches_finite_differences_of_the_value(table):
    rng = np.random.default_rng(5)
    x = box_states(rng, 2000, e=1.3)
    h = 1e-3
    _, g = R.value_and_grad(table, x)
    for k in range(3):
        dx = np.zeros(3, np.float32)
        dx[k] = h
        fd = (np.asarray(R.values(table, x + dx)) - np.asarray(R.values(table, x - dx))) / (2 * h)
        # Mostly equal; a few states straddle a cell face or the cap's switch.
        close = np.abs(fd - np.asarray(g)[:, k]) < 2e-2
        assert close.mean() > 0.95


def test_nan_states_propagate_in_jit_and_are_refused_at_the_checked_entry(table):
    x = jnp.array([[0.5, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.5, np.nan, 1.0], [0.5, 0.0, np.nan]])
    v, g = R.value_and_grad(table, x)
    assert np.isfinite(float(v[0])) and np.all(np.isnan(np.asarray(v[1:])))
    assert np.all(np.isnan(np.asarray(g[1:])).any(axis=-1))
    with pytest.raises(ValueError, match="NaN or infinity"):
        R.lookup(table, np.asarray(x))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        R.lookup(table, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="numeric"):
        R.lookup(table, np.array([["a", "b", "c"]]))
    value, grad = R.lookup(table, [[1, 0, 0]])  # integers are fine
    assert value.shape == (1,) and grad.shape == (1, 3)


def test_pairwise_values_follow_the_relative_state_convention(table):
    rng = np.random.default_rng(13)
    pose = np.concatenate([rng.uniform(-1, 1, (2, 5, 2)), rng.uniform(-3, 3, (2, 5, 1))], -1)
    pose = jnp.asarray(pose, jnp.float32)
    v, g = R.pairwise_values(table, pose)
    assert v.shape == (2, 5, 5) and g.shape == (2, 5, 5, 3)
    assert np.all(np.isinf(np.diagonal(np.asarray(v), axis1=1, axis2=2)))
    x12 = relative_state(pose[1, 2], pose[1, 4])  # agent 4 seen from agent 2, episode 1
    want_v, want_g = R.value_and_grad(table, x12)
    assert float(v[1, 2, 4]) == pytest.approx(float(want_v), abs=1e-6)
    np.testing.assert_allclose(np.asarray(g[1, 2, 4]), np.asarray(want_g), atol=1e-5)


# ------------------------------------------------------------------------------------------------
# dynamics and controls


def test_relative_step_integrates_the_papers_relative_dynamics():
    """Exact arcs of both robots, re-expressed in agent i's frame, equal the relative ODE
    px' = -v + v cos th + w_i py, py' = v sin th - w_i px, th' = w_j - w_i."""

    def f(s, wi, wj):
        return np.stack([-V + V * np.cos(s[:, 2]) + wi * s[:, 1],
                         V * np.sin(s[:, 2]) - wi * s[:, 0], wj - wi], -1)

    rng = np.random.default_rng(6)
    x = box_states(rng, 500)
    wi = rng.uniform(-W, W, 500).astype(np.float32)
    wj = rng.uniform(-W, W, 500).astype(np.float32)
    s, h = x.astype(np.float64), DT_S / 200
    for _ in range(200):  # RK4 in float64
        k1 = f(s, wi, wj)
        k2 = f(s + h / 2 * k1, wi, wj)
        k3 = f(s + h / 2 * k2, wi, wj)
        k4 = f(s + h * k3, wi, wj)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    nxt = np.asarray(R.relative_step(x, wi, wj, V, DT_S), np.float64)
    dth = (nxt[:, 2] - s[:, 2] + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(nxt[:, :2], s[:, :2], atol=2e-6)
    assert np.max(np.abs(dth)) < 2e-6


def test_optimal_controls_match_hj_reachability_air3d(table):
    rng = np.random.default_rng(7)
    x = jnp.asarray(box_states(rng, 5000, e=1.0))
    _, g = R.value_and_grad(table, x)
    dyn = R.make_dynamics(BURGER)
    u, d = jax.vmap(lambda s, p: dyn.optimal_control_and_disturbance(s, 0.0, p))(x, g)
    wi, wj = R.optimal_turn(table, x, W), R.worst_case_turn(table, x, W)
    s = g[:, 0] * x[:, 1] - g[:, 1] * x[:, 0] - g[:, 2]
    decided = np.abs(np.asarray(s)) > 1e-6  # hj picks an end even where it is indifferent
    np.testing.assert_allclose(np.asarray(wi)[decided], np.asarray(u[:, 0])[decided])
    decided = np.abs(np.asarray(g[:, 2])) > 1e-6
    np.testing.assert_allclose(np.asarray(wj)[decided], np.asarray(d[:, 0])[decided])
    assert np.all(np.isin(np.asarray(wi), np.array([-W, 0.0, W], np.float32)))


def test_eps_bounds_every_one_step_drop(table):
    # (That the measurement is reproducible is checked on a small table in
    # test_reachability_solve.py; measuring the 101^3 grid again costs seconds.)
    m = table.meta
    assert R.filter_eps(table, BURGER, DT_S) == m.eps
    # The measured drop bounds the drop from random off-grid states under random continuous
    # commands, not only from nodes and cell centres under the five levels it tries.
    rng = np.random.default_rng(8)
    x = box_states(rng, 200_000)
    wi = rng.uniform(-W, W, 200_000).astype(np.float32)
    wj = rng.uniform(-W, W, 200_000).astype(np.float32)
    v0 = R.values(table, x)
    drop = v0 - R.values(table, R.relative_step(x, wi, wj, V, DT_S))
    assert float(jnp.max(jnp.where(v0 >= 0, drop, 0.0))) <= m.eps
    # ... and with agent i at any speed (a default controller that slows, the shield's stop):
    # the game's table assumes v_max, but eps still bounds the drop.
    vi = rng.uniform(0.0, V, 200_000).astype(np.float32)
    drop = v0 - R.values(table, R.relative_step(x, wi, wj, V, DT_S, vi))
    assert float(jnp.max(jnp.where(v0 >= 0, drop, 0.0))) <= m.eps
    # The drop is well above the 2 v dt the distance alone allows: theta matters.
    assert m.max_drop > 2 * V * DT_S


def test_avoid_turn_is_the_best_one_step_worst_case(table):
    rng = np.random.default_rng(9)
    x = jnp.asarray(box_states(rng, 3000, e=0.8))
    worst = R.one_step_worst_values(table, x, BURGER)
    assert worst.shape == (3000, len(R.TURN_LEVELS))
    w = R.avoid_turn(table, x, BURGER)
    levels = np.asarray(R.TURN_LEVELS, np.float32) * W
    k = np.asarray(jnp.argmax(worst, -1))
    np.testing.assert_allclose(np.asarray(w), levels[k])
    # Brute force one state: the worst case over the opponent's three turns, for each level.
    x0 = x[0]
    brute = [min(float(R.values(table, R.relative_step(x0, a, b, V, DT_S)))
                 for b in (-W, 0.0, W)) for a in levels]
    np.testing.assert_allclose(np.asarray(worst[0]), brute, atol=1e-6)
    with pytest.raises(ValueError, match="does not match the value table"):
        R.avoid_turn(table, x, PROFILES["waffle_pi"])


def test_command_worst_values_of_a_stop_against_closed_form_arcs(table):
    """For agent i stopped (turning in place or not) the next relative state is j's arc seen
    from i's rotated frame (full-speed commands: test_avoid_turn_is_the_best_one_step_worst_case,
    whose one_step_worst_values are those commands)."""
    rng = np.random.default_rng(19)
    x = box_states(rng, 400, e=1.2).astype(np.float64)
    commands = ((0.0, 0.0), (0.0, 1.0), (0.0, -1.0))
    got = np.asarray(R.command_worst_values(table, jnp.asarray(x, jnp.float32), BURGER, DT_S,
                                            commands=commands))
    want = np.full((len(x), len(commands)), np.inf)
    for b in (-W, 0.0, W):  # j's arc, closed form (b = 0: a straight line)
        th = x[:, 2]
        if b == 0.0:
            pj = x[:, :2] + V * DT_S * np.stack([np.cos(th), np.sin(th)], -1)
        else:
            pj = x[:, :2] + (V / b) * np.stack(
                [np.sin(th + b * DT_S) - np.sin(th), np.cos(th) - np.cos(th + b * DT_S)], -1)
        for k, (_, a) in enumerate(commands):
            phi = a * W * DT_S  # i's new heading; its position is unchanged
            c, s_ = np.cos(phi), np.sin(phi)
            rel = np.stack([c * pj[:, 0] + s_ * pj[:, 1], -s_ * pj[:, 0] + c * pj[:, 1],
                            (th + b * DT_S - phi + np.pi) % (2 * np.pi) - np.pi], -1)
            v = np.asarray(R.values(table, jnp.asarray(rel, jnp.float32)))
            want[:, k] = np.minimum(want[:, k], v)
    np.testing.assert_allclose(got, want, atol=2e-5)


# ------------------------------------------------------------------------------------------------
# closed loop: the guarantee, the chattering law, the falsification

FRACTIONS = jnp.array([0.25, 0.5, 0.75, 1.0])  # collision checked along the arcs, not only at ends
OPP = jnp.array([-W, 0.0, W])


def _arc_step(pi, pj, wi, wj):
    qi = unicycle_step(pi[:, None, :], V, wi[:, None], FRACTIONS[None, :] * DT_S)
    qj = unicycle_step(pj[:, None, :], V, wj[:, None], FRACTIONS[None, :] * DT_S)
    dist = jnp.min(jnp.hypot(qi[..., 0] - qj[..., 0], qi[..., 1] - qj[..., 1]), -1)
    return qi[:, -1], qj[:, -1], dist


@partial(jax.jit, static_argnames=("steps",))
def pair_rollout(table, x0, bang_bang, knows, steps):
    """Agent i at the origin, agent j at x0 [B, 3]; ``steps`` periods of DT_S, exact arcs.

    i's default steers *towards* j (the worst default there is); i runs the HJ filter, or where
    ``bang_bang`` the continuous-time law w_max sign(...) under the same eps. j plays the worst
    case from the value gradient, or where ``knows`` it sees i's command and picks the turn that
    minimises V one step ahead. Returns (min distance, min V) per episode.
    """
    eps = table.eps

    def body(carry, _):
        pi, pj, mind, minv = carry
        x = relative_state(pi, pj)
        v = R.values(table, x)
        w_default = jnp.clip(4.0 * jnp.arctan2(x[:, 1], x[:, 0]), -W, W)
        avoid = jnp.where(bang_bang, R.optimal_turn(table, x, W), R.avoid_turn(table, x, BURGER))
        wi = jnp.where(v <= eps, avoid, w_default)  # the filter: least restrictive above eps
        nxt = R.relative_step(x[:, None, :], wi[:, None], OPP[None, :], V, DT_S)
        wj = jnp.where(knows, OPP[jnp.argmin(R.values(table, nxt), -1)],
                       R.worst_case_turn(table, x, W))
        pi, pj, dist = _arc_step(pi, pj, wi, wj)
        return (pi, pj, jnp.minimum(mind, dist), jnp.minimum(minv, v)), None

    init = (jnp.zeros_like(x0), x0, jnp.hypot(x0[:, 0], x0[:, 1]), jnp.full(x0.shape[0], jnp.inf))
    (_, _, mind, minv), _ = jax.lax.scan(body, init, None, length=steps)
    return mind, minv


@pytest.fixture(scope="module")
def safe_starts(table):
    """12,000 starts with V > eps: half just outside the filter band, half anywhere in the box."""
    rng = np.random.default_rng(11)
    x = box_states(rng, 1_000_000)
    v = np.asarray(R.values(table, x))
    near = x[(v > table.eps) & (v < table.eps + 0.03)][:6000]
    anywhere = x[v > table.eps][:6000]
    assert len(near) == 6000
    return np.concatenate([near, anywhere])


@pytest.fixture(scope="module")
def closed_loop(table, safe_starts):
    """One rollout batch of 30 s: filter vs gradient opponent (all starts), filter vs an opponent
    that sees i's command (4,000 near-boundary starts), and the bang-bang law vs the gradient
    opponent (2,000 near-boundary starts). One compile, fixed shapes."""
    n, k, b = len(safe_starts), 4000, 2000
    x0 = np.concatenate([safe_starts, safe_starts[:k], safe_starts[:b]])
    knows = np.zeros(len(x0), bool)
    knows[n:n + k] = True
    bang = np.zeros(len(x0), bool)
    bang[n + k:] = True
    mind, minv = pair_rollout(table, jnp.asarray(x0), jnp.asarray(bang), jnp.asarray(knows),
                              steps=round(30.0 / DT_S))
    mind, minv = np.asarray(mind), np.asarray(minv)
    return {"grad": (mind[:n], minv[:n]), "knows": (mind[n:n + k], minv[n:n + k]),
            "bang": (mind[n + k:], minv[n + k:])}


@pytest.mark.optimized  # runs longer than it compiles (tests/conftest.py)
def test_guarantee_no_collision_from_any_safe_start(closed_loop, safe_starts):
    assert len(safe_starts) >= 10_000
    for opponent in ("grad", "knows"):
        mind, minv = closed_loop[opponent]
        assert np.all(mind >= D), f"{opponent}: {(mind < D).sum()} collisions"
        assert np.all(minv > 0)


def test_bang_bang_law_chatters_into_collisions_where_the_filter_does_not(closed_loop):
    mind_bang, minv_bang = closed_loop["bang"]
    mind_filter, _ = closed_loop["grad"]
    assert np.all(mind_filter[:2000] >= D)  # same starts, same opponent
    assert (mind_bang < D).mean() > 0.5  # most of them collide
    assert minv_bang.min() < -0.05


def test_falsification_worst_case_pursuer_catches_every_evader_strategy(table):
    rng = np.random.default_rng(12)
    x = box_states(rng, 100_000, e=1.0)
    v = np.asarray(R.values(table, x))
    inside = x[(v < -0.05) & (np.hypot(x[:, 0], x[:, 1]) > D)][:600]  # in the tube, not yet hit
    assert len(inside) == 600
    steps = 40
    k = np.arange(steps)
    family = [np.full(steps, c * W) for c in np.linspace(-1, 1, 9)]  # constant turn rates
    for t_switch in range(1, 16):  # one bang-bang switch after t_switch steps
        for s in (1.0, -1.0):
            family.append(np.where(k < t_switch, s * W, -s * W))
    for period in (2, 3, 4, 6, 8):  # periodic bang-bang
        for s in (1.0, -1.0):
            family.append(s * W * np.where((k // period) % 2 == 0, 1.0, -1.0))
    seqs = jnp.asarray(np.array(family, np.float32))

    def run(seq, hj_evader):
        def body(carry, w_seq):
            pi, pj, mind = carry
            x = relative_state(pi, pj)
            wi = jnp.where(hj_evader, R.avoid_turn(table, x, BURGER), w_seq)
            pi, pj, dist = _arc_step(pi, pj, wi, R.worst_case_turn(table, x, W))
            return (pi, pj, jnp.minimum(mind, dist)), None

        x0 = jnp.asarray(inside)
        init = (jnp.zeros_like(x0), x0, jnp.hypot(x0[:, 0], x0[:, 1]))
        return jax.lax.scan(body, init, seq)[0][2]

    mind = jax.jit(jax.vmap(run, in_axes=(0, None)))(seqs, False)
    assert mind.shape == (len(family), 600)
    assert float(jnp.max(mind)) < D  # every strategy, every start: caught
    # Even the filter's own best evasion cannot leave the tube.
    assert float(jnp.max(jax.jit(run)(seqs[0], True))) < D


# ------------------------------------------------------------------------------------------------
# a table read from a file must be a safety value at all (issue 39: a planted cache table)


def _planted(table, values, **meta):
    import dataclasses

    return R.ValueTable(jnp.asarray(values, jnp.float32), dataclasses.replace(table.meta, **meta))


def _distance(table):
    cx, cy, _ = table.meta.coordinate_vectors()
    d = np.hypot(*np.meshgrid(cx, cy, indexing="ij")) - table.meta.danger_radius
    return np.broadcast_to(d[..., None], table.values.shape)


def test_a_planted_table_is_refused_and_a_real_one_is_not(table, tmp_path, monkeypatch):
    """V = the signed distance with a 1 mm margin passed every metadata check and turned
    hj-pairwise into `none`. Each fact refuses a table that breaks it (read_table holds V to
    the signed distance already)."""
    from lrcam.reachability.plausible import implausible

    assert implausible(table) is None
    cases = {
        "not inside the tube": _planted(table, _distance(table), max_drop=0.0, eps=0.001),
        "more than its margin eps = 0.01": _planted(table, table.values, max_drop=0.0095,
                                                   eps=0.01),
    }
    for why, fake in cases.items():
        assert why in implausible(fake)
        path = R.save_table(fake, tmp_path / "planted.npz")
        with pytest.raises(ValueError, match=rf"^value table .*planted.npz' is not a safety "
                                             rf"value: .*{why}"):
            R.read_user_table(path)
    # At the cache path of a problem it is never used (recomputed, with a warning).
    small = R.SolveConfig(shape=(21, 21, 21))
    monkeypatch.setenv("LRCAM_CACHE_DIR", str(tmp_path / "cache"))
    path = R.cache_path(BURGER, 0.3, small)
    path.parent.mkdir()
    sd = np.hypot(*np.meshgrid(*(np.linspace(-1.5, 1.5, 21),) * 2, indexing="ij")) - 0.3
    planted = R.ValueTable(jnp.asarray(np.repeat(sd[..., None], 21, -1), jnp.float32),
                           R.TableMeta(**R.store.expected_meta(BURGER, 0.3, small),
                                       horizon_s=1.4, max_drop=0.0, eps=0.001, eps_dt=DT_S,
                                       solver=R.store.solver_name()))
    R.save_table(planted, path)
    assert R.cached_file(BURGER, 0.3, small) is None


def test_a_cache_file_is_used_only_beside_the_content_hash_its_solve_recorded(tmp_path,
                                                                             monkeypatch):
    """A real table copied to another problem's cache path, or altered after its solve, has
    no (or another) recorded content hash: it is recomputed, never used (issue 39, 4)."""
    import shutil

    from lrcam.reachability import store

    monkeypatch.setenv("LRCAM_CACHE_DIR", str(tmp_path / "cache"))
    small = R.SolveConfig(shape=(21, 21, 21))
    table = R.load_table(BURGER, 0.3, config=small, progress=False)  # solved, then cached
    path = R.cache_path(BURGER, 0.3, small)
    digest = path.with_name(path.name + ".sha256")
    assert digest.read_text().strip() == store.content_hash(table)
    assert R.cached_file(BURGER, 0.3, small) == path
    # The same file without its hash, or with the hash of other content: not used.
    copy = tmp_path / "copy.npz"
    shutil.copy(path, copy)
    digest.unlink()
    assert R.cached_file(BURGER, 0.3, small) is None
    digest.write_text("0" * 64 + "\n")
    assert R.cached_file(BURGER, 0.3, small) is None
    with pytest.warns(R.CacheWarning, match="does not match its recorded content hash"):
        again = R.load_table(BURGER, 0.3, config=small, progress=False)  # solved again
    assert store.content_hash(again) == store.content_hash(table)
    assert R.cached_file(BURGER, 0.3, small) == path
    assert R.read_user_table(copy).meta == table.meta  # a file the user names needs no hash


def test_a_domain_the_tube_overruns_is_refused_before_the_solve(tmp_path, monkeypatch, capsys):
    """`--v-max 100` was refused after a 179 s solve (issue 39, 8): a tube estimated past the
    domain (d + 2.6 v/w) is refused at once, with the figure; the shipped profiles are within."""
    import time

    from lrcam.cli import main
    from lrcam.config import RobotProfile
    from lrcam.reachability.solve import tube_reach_m

    assert tube_reach_m(PROFILES["burger"], 0.3) < 0.6 and tube_reach_m(PROFILES["waffle_pi"],
                                                                      0.3) < 1.5
    monkeypatch.setenv("LRCAM_CACHE_DIR", str(tmp_path / "cache"))
    t0 = time.perf_counter()
    with pytest.raises(R.DomainError, match=r"reaches about 13.30 m, beyond the grid domain "
                                            r"\|px\|, \|py\| <= 1.5 m"):
        R.load_table(RobotProfile("fast", 5.0, 1.0, 0.1), 0.3, grid=21, progress=False)
    assert main(["evaluate", "--policy", "hj-pairwise", "--scenario", "crossing", "--v-max",
                 "5", "--w-max", "1", "--trials", "1", "--repeats", "1", "--quiet"]) == 2
    assert time.perf_counter() - t0 < 20  # no solve ran
    assert "use a larger extent" in capsys.readouterr().err
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").iterdir())


def test_a_long_solve_is_announced_with_its_estimate_before_it_starts():
    """Issues 39, 8 and 36: estimate the solve (steps x grid) before starting. The estimates
    agree with the measured 101^3 solves and their eps (docs/hj.md, "Pair tables": burger 621
    steps in 123 s, waffle_pi 594 in 133 s; the progress bar had said 35 min for waffle_pi),
    and a grid expected to take longer than SOLVE_WARN_S is announced with the figure."""
    import warnings

    from lrcam.reachability.solve import SolveWarning, check_solvable, solve_estimate

    steps, seconds = solve_estimate(BURGER, R.SolveConfig())
    assert steps == 23 * 27 and 123 / 1.5 < seconds < 123 * 1.5  # 23 chunks of 27 CFL steps
    steps, seconds = solve_estimate(PROFILES["waffle_pi"], R.SolveConfig())
    assert steps == 33 * 18 and 133 / 1.5 < seconds < 133 * 1.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_solvable(R.SolveConfig(), BURGER, 0.3)  # the shipped problem: no warning
    with pytest.warns(SolveWarning, match=r"201x201x201 grid .* expected to take about \d+ min "
                                          r"here \(~[\d,]+ solver steps\)"):
        check_solvable(R.SolveConfig(shape=(201, 201, 201)), BURGER, 0.3)
