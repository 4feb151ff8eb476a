"""LR-CAM's pieces against hand computation: ordering, padding, reward, GAE, the PPO loss and
KL penalty, MAML's inner step and outer gradient, checkpoints and resume."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam.config import SimConfig
from lrcam.env import StepInfo
from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.model import ModelConfig, Networks
from lrcam.learned.observation import Frame, ObservationConfig, frame_from_pairs
from lrcam.rewards import RewardConfig, lrcam_reward
from lrcam.training import checkpoint as ckpt
from lrcam.training.config import TrainConfig, load_config
from lrcam.training.ppo import actor_terms, gae, maml_loss

SIM = SimConfig()
OBS = ObservationConfig()


def test_frame_orders_neighbours_so_the_most_critical_comes_last():
    x = jnp.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    v = jnp.array([jnp.inf, 0.7, -0.1, 0.3])  # robot 0 is the observer itself
    fr = frame_from_pairs(OBS, x, v, slots=3)
    assert np.asarray(fr.mask).tolist() == [True, True, True]
    # Descending V: 0.7 (px 1), 0.3 (px 3), -0.1 (px 2) last.
    assert np.allclose(np.asarray(fr.features[:, 0]), [1.0, 3.0, 2.0])
    assert np.allclose(np.asarray(fr.features[:, 4]), [0.7, 0.3, -0.1])
    assert float(fr.min_value) == pytest.approx(-0.1)


def test_top_k_keeps_the_most_critical_and_empty_slots_come_first():
    x = jnp.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    v = jnp.array([jnp.inf, 0.7, -0.1, 0.3])
    two = frame_from_pairs(dataclasses.replace(OBS, top_k=2), x, v, slots=2)
    assert np.allclose(np.asarray(two.features[:, 4]), [0.3, -0.1])
    # A team padded with absent robots (V = inf): padding first, real ones last in order.
    x6 = jnp.concatenate([x, jnp.array([[9.0, 9, 0], [8.0, 8, 0]])])
    v6 = jnp.concatenate([v, jnp.array([jnp.inf, jnp.inf])])
    five = frame_from_pairs(OBS, x6, v6, slots=5)
    assert np.asarray(five.mask).tolist() == [False, False, True, True, True]
    assert np.allclose(np.asarray(five.features[2:, 4]), [0.7, 0.3, -0.1])
    assert np.all(np.asarray(five.features[:2]) == 0)


def test_horizon_hides_far_neighbours_from_the_frame_but_not_from_the_gate():
    x = jnp.array([[0.0, 0, 0], [1.0, 0, 0], [6.0, 0, 0], [3.0, 0, 0], [9.0, 2, 0]])
    v = jnp.array([jnp.inf, 0.7, 3.5, 0.3, 1.25])
    near = frame_from_pairs(dataclasses.replace(OBS, horizon=1.0), x, v, slots=4)
    # Beyond the horizon (3.5 and 1.25): empty slots first; the frame is that of the near two.
    assert np.asarray(near.mask).tolist() == [False, False, True, True]
    keep = jnp.array([0, 1, 3])
    seen = frame_from_pairs(OBS, x[keep], v[keep], slots=4)
    assert np.array_equal(np.asarray(near.features), np.asarray(seen.features))
    assert float(near.min_value) == pytest.approx(0.3)
    assert float(near.min_distance) == pytest.approx(1.0)
    # One neighbour within the horizon is listed twice, as a lone neighbour always is.
    one = frame_from_pairs(dataclasses.replace(OBS, horizon=0.5), x, v, slots=4)
    assert np.asarray(one.mask).tolist() == [False, False, True, True]
    assert np.allclose(np.asarray(one.features[2:, 0]), [3.0, 3.0])
    # Everyone beyond it: an empty frame, while the gate still sees the nearest value.
    none = frame_from_pairs(dataclasses.replace(OBS, horizon=0.1), x, v, slots=4)
    assert not np.asarray(none.mask).any() and float(none.min_value) == pytest.approx(0.3)
    # Off (0) by default: every neighbour, as before.
    assert np.asarray(frame_from_pairs(OBS, x, v, slots=4).mask).all()
    for bad in (-1.0, math.inf, "far"):
        with pytest.raises(ValueError, match="horizon must be"):
            ObservationConfig(horizon=bad)


def test_a_single_neighbour_in_view_is_listed_twice_and_only_then():
    x = jnp.array([[0.0, 0, 0], [1.0, 0.5, 0.2], [2.0, 0, 0], [3.0, 0, 0]])
    v = jnp.array([jnp.inf, 0.4, jnp.inf, jnp.inf])  # robots 2 and 3 left the arena
    assert OBS.slots(2) == 2 and OBS.slots(1) == 2 and OBS.slots(4) == 3
    fr = frame_from_pairs(OBS, x, v, slots=3)
    assert np.asarray(fr.mask).tolist() == [False, True, True]
    assert np.array_equal(np.asarray(fr.features[1]), np.asarray(fr.features[2]))
    assert np.allclose(np.asarray(fr.features[2, :2]), [1.0, 0.5])
    assert float(fr.min_value) == pytest.approx(0.4)
    # A pair: two slots, the one neighbour in both; a lone robot: an empty frame.
    pair = frame_from_pairs(OBS, x[:2], v[:2], slots=OBS.slots(2))
    assert np.asarray(pair.mask).tolist() == [True, True]
    assert np.array_equal(np.asarray(pair.features[0]), np.asarray(pair.features[1]))
    alone = frame_from_pairs(OBS, x[:1], v[:1], slots=OBS.slots(1))
    assert not np.asarray(alone.mask).any() and float(alone.min_value) == np.inf
    # Two neighbours in view: listed once each, as before.
    two = frame_from_pairs(OBS, x, v.at[3].set(0.9), slots=3)
    assert np.asarray(two.mask).tolist() == [False, True, True]
    assert np.allclose(np.asarray(two.features[1:, 4]), [0.9, 0.4])


def test_padding_does_not_change_the_encoding():
    nets = Networks(ModelConfig(), slots=5, history=4, action_history=3)
    params = nets.init(jax.random.key(0))
    rng = np.random.default_rng(0)
    feats = jnp.asarray(rng.normal(size=(3, 5)), jnp.float32)
    short = nets.encode(params, feats[None], jnp.ones((1, 3), bool))
    padded_f = jnp.concatenate([jnp.asarray(rng.normal(size=(4, 5)), jnp.float32), feats])
    padded_m = jnp.array([False] * 4 + [True] * 3)
    long = nets.encode(params, padded_f[None], padded_m[None])
    for a, b in zip(short, long, strict=True):
        assert np.allclose(np.asarray(a), np.asarray(b), atol=1e-6)


def _frame(min_value, min_distance=5.0):
    v = jnp.asarray(min_value, jnp.float32)
    return Frame(features=jnp.zeros(v.shape + (1, 5)), mask=jnp.ones(v.shape + (1,), bool),
                 min_value=v, min_distance=jnp.full(v.shape, min_distance, jnp.float32))


def _six_robots_4_collides_5_arrives():
    z = jnp.zeros(6, bool)
    return StepInfo(reached=z.at[5].set(True), collided=z.at[4].set(True), timed_out=z,
                    done=z, survived=z)


def test_reward_matches_the_papers_cases():
    cfg = RewardConfig(kind="hj", danger_weight=10.0, scale=1.0)
    before = _frame([1.5, 1.5, 0.5, 0.5, 0.5, 2.0])
    after = _frame([1.5, 1.4, 0.4, -0.2, -0.2, 2.0])
    action = jnp.array([1, 0, 2, 0, 1, 0])
    info = _six_robots_4_collides_5_arrives()
    r = np.asarray(lrcam_reward(cfg, SIM, before, after, action, info))
    # 0: far from everyone and overriding: -5. 1: far, following: 0. 2: in (0, 1): 0.
    # 3: inside the tube after the step: k * min R = -2. 4: collision: -300. 5: goal: +300.
    assert r.tolist() == pytest.approx([-5.0, 0.0, 0.0, -2.0, -300.0, 300.0])
    scaled = lrcam_reward(dataclasses.replace(cfg, scale=0.01), SIM, before, after, action, info)
    assert np.allclose(np.asarray(scaled), r * 0.01)


def test_the_override_cost_is_added_to_every_override_but_a_terminal_one():
    cfg = RewardConfig(kind="hj", danger_weight=10.0, scale=1.0, override_cost=-0.5)
    before = _frame([1.5, 1.5, 0.5, 0.5, 0.5, 0.5])
    after = _frame([1.5, 1.4, 0.4, -0.2, -0.2, 0.4])
    action = jnp.array([1, 0, 2, 1, 1, 2])
    info = _six_robots_4_collides_5_arrives()
    r = np.asarray(lrcam_reward(cfg, SIM, before, after, action, info))
    paper = np.asarray(lrcam_reward(dataclasses.replace(cfg, override_cost=0.0), SIM, before,
                                    after, action, info))
    # Far and overriding: -5 - 0.5; following: 0; near and turning: -0.5; in the tube and
    # turning: k * min R - 0.5; a collision and a goal stay exactly -300 and +300.
    assert r.tolist() == pytest.approx([-5.5, 0.0, -0.5, -2.5, -300.0, 300.0])
    assert (r - paper).tolist() == pytest.approx([-0.5, 0, -0.5, -0.5, 0, 0])


def test_distance_reward_variant_uses_centre_distances():
    cfg = RewardConfig(kind="distance", danger_weight=10.0, scale=1.0)
    before = Frame(jnp.zeros((2, 1, 5)), jnp.ones((2, 1), bool), jnp.array([-1.0, -1.0]),
                   jnp.array([1.2, 0.5]))
    after = Frame(jnp.zeros((2, 1, 5)), jnp.ones((2, 1), bool), jnp.array([-1.0, -1.0]),
                  jnp.array([1.1, 0.3]))
    z = jnp.zeros(2, bool)
    r = lrcam_reward(cfg, SIM, before, after, jnp.array([1, 1]), StepInfo(z, z, z, z, z))
    # Robot 0 is 1.2 m from everyone (>= 1 m) and overrode: -5, although V (-1) says danger.
    # Robot 1 ends exactly at d: k * (0.3 - d) = 0.
    assert np.asarray(r).tolist() == pytest.approx([-5.0, 0.0])


def test_gae_against_a_hand_computed_example():
    g, lam = 0.9, 0.8
    rewards = jnp.array([[1.0], [2.0], [3.0]])
    values = jnp.array([[0.5], [1.0], [1.5], [2.0]])
    alive = jnp.ones((3, 1), bool)
    terminal = jnp.array([[False], [False], [True]])
    adv, ret = gae(rewards, values, alive, terminal, g, lam)
    d2 = 3.0 - 1.5  # terminal: no bootstrap
    d1 = 2.0 + g * 1.5 - 1.0
    d0 = 1.0 + g * 1.0 - 0.5
    a2 = d2
    a1 = d1 + g * lam * a2
    a0 = d0 + g * lam * a1
    assert np.asarray(adv[:, 0]) == pytest.approx([a0, a1, a2], rel=1e-6)
    assert np.asarray(ret[:, 0]) == pytest.approx([a0 + 0.5, a1 + 1.0, a2 + 1.5], rel=1e-6)
    # Not terminal at the end: bootstrap with the last value; dead steps get no advantage.
    adv2, _ = gae(rewards, values, alive.at[2].set(False), jnp.zeros((3, 1), bool), g, lam)
    assert float(adv2[2, 0]) == 0.0
    assert float(adv2[1, 0]) == pytest.approx(2.0 + g * 1.5 - 1.0, rel=1e-6)


def test_actor_loss_and_kl_penalty_on_a_hand_made_batch():
    old = np.log(np.array([[0.5, 0.25, 0.25], [0.2, 0.6, 0.2]]))
    new = np.log(np.array([[0.7, 0.2, 0.1], [0.1, 0.8, 0.1]]))
    actions = np.array([0, 1])
    adv = np.array([1.0, -1.0])
    per, terms = actor_terms(jnp.asarray(new), jnp.asarray(old), jnp.asarray(actions),
                             jnp.asarray(adv), jnp.ones(2, bool), 0.2, 0.5, 0.01)
    a = (adv - adv.mean()) / np.sqrt(adv.var() + 1e-8)
    ratio = np.exp(new[[0, 1], actions] - old[[0, 1], actions])  # 1.4, 1.333
    surr = np.minimum(ratio * a, np.clip(ratio, 0.8, 1.2) * a)
    kl = (np.exp(old) * (old - new)).sum(-1)
    ent = -(np.exp(new) * new).sum(-1)
    assert np.asarray(per) == pytest.approx(-surr + 0.5 * kl - 0.01 * ent, rel=1e-5)
    assert np.asarray(terms["clipped"]).tolist() == [1.0, 1.0]


def _tiny_loss(p, batch):
    x, y = batch
    pred = jnp.tanh(x @ p["w"]["k"]) @ p["v"]["k"]
    return jnp.mean((pred - y) ** 2), {}


def _tiny():
    rng = np.random.default_rng(0)
    params = {"w": {"k": jnp.asarray(rng.normal(size=(3, 4)))},
              "v": {"k": jnp.asarray(rng.normal(size=(4,)))}}
    sup = (jnp.asarray(rng.normal(size=(8, 3))), jnp.asarray(rng.normal(size=8)))
    qry = (jnp.asarray(rng.normal(size=(8, 3))), jnp.asarray(rng.normal(size=8)))
    return params, sup, qry


def test_maml_inner_step_changes_parameters_and_the_outer_gradient_matches_finite_differences():
    jax.config.update("jax_enable_x64", True)
    try:
        params, sup, qry = _tiny()
        lr = 0.1

        def outer(p, first_order):
            return maml_loss(_tiny_loss, p, sup, qry, lr, first_order, inner_clip=0.0)[0]

        g_inner = jax.grad(lambda p: _tiny_loss(p, sup)[0])(params)
        assert float(jnp.abs(g_inner["w"]["k"]).max()) > 1e-3  # the inner step moves them
        grad2 = jax.grad(lambda p: outer(p, False))(params)
        h = 1e-6
        for name in ("w", "v"):
            flat = np.asarray(params[name]["k"]).ravel()
            for i in range(flat.size):
                up, dn = flat.copy(), flat.copy()
                up[i] += h
                dn[i] -= h
                shape = params[name]["k"].shape
                pu = {**params, name: {"k": jnp.asarray(up.reshape(shape))}}
                pd = {**params, name: {"k": jnp.asarray(dn.reshape(shape))}}
                fd = (float(outer(pu, False)) - float(outer(pd, False))) / (2 * h)
                assert np.asarray(grad2[name]["k"]).ravel()[i] == pytest.approx(fd, rel=1e-5,
                                                                                abs=1e-8)
        # First order = the query gradient at the adapted parameters, which differs.
        grad1 = jax.grad(lambda p: outer(p, True))(params)
        adapted = jax.tree_util.tree_map(lambda p, g: p - lr * g, params, g_inner)
        direct = jax.grad(lambda p: _tiny_loss(p, qry)[0])(adapted)
        assert np.allclose(np.asarray(grad1["w"]["k"]), np.asarray(direct["w"]["k"]))
        assert not np.allclose(np.asarray(grad1["w"]["k"]), np.asarray(grad2["w"]["k"]))
    finally:
        jax.config.update("jax_enable_x64", False)


def test_config_validation_and_toml(tmp_path):
    with pytest.raises(ValueError, match="meta must be one of"):
        TrainConfig(meta="reptile")
    with pytest.raises(ValueError, match="agents must be team sizes"):
        TrainConfig(agents=(1,))
    f = tmp_path / "c.toml"
    f.write_text('agents = [3, 4]\nmeta = "multitask"\n[model]\nhidden = 32\n')
    cfg = load_config(f)
    assert cfg.agents == (3, 4) and cfg.meta == "multitask" and cfg.model.hidden == 32
    f.write_text("learning_rate = 0.1\n")
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['learning_rate'\]"):
        load_config(f)
    f.write_text("[model]\nwidth = 3\n")
    with pytest.raises(ValueError, match=r"\[model\]: unknown setting"):
        load_config(f)


def test_policy_checkpoint_round_trip_and_broken_files(tmp_path):
    cfg = TrainConfig()
    agent = ckpt.make_agent(cfg)
    params = agent.nets.init(jax.random.key(3))
    path = tmp_path / "p.msgpack"
    policy_ckpt.save_policy(path, agent, params, {"v_max": 0.22, "w_max": 2.84})
    agent2, params2, meta = policy_ckpt.load_policy_checkpoint(path)
    assert agent2 == agent
    assert meta["profile"]["v_max"] == 0.22
    for k in ("encoder", "decoder", "actor", "critic"):
        for a, b in zip(jax.tree_util.tree_leaves(params[k]),
                        jax.tree_util.tree_leaves(params2[k]), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(policy_ckpt.CheckpointError, match="is corrupt"):
        policy_ckpt.load_policy_checkpoint(bad)
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(policy_ckpt.CheckpointError, match="bad.msgpack"):
        policy_ckpt.load_policy_checkpoint(bad)
    # A checkpoint whose weights do not fit its own settings is incompatible.
    other = ckpt.make_agent(dataclasses.replace(cfg, model=ModelConfig(hidden=32)))
    policy_ckpt.save_policy(bad, agent, other.nets.init(jax.random.key(0)),
                            {"v_max": 0.22, "w_max": 2.84})
    with pytest.raises(policy_ckpt.CheckpointError, match="shape"):
        policy_ckpt.load_policy_checkpoint(bad)
    # A profile that does not say which robot it was trained for (issue 39: a KeyError, or
    # with {} a burger network ran on any robot unchecked).
    for profile, missing in (({}, "v_max"), ({"v_max": 0.22}, "w_max")):
        policy_ckpt.save_policy(bad, agent, params, profile)
        with pytest.raises(policy_ckpt.CheckpointError,
                           match=rf"bad.msgpack': its profile lacks {missing} \(the robot"):
            policy_ckpt.load_policy_checkpoint(bad)
    with pytest.raises(policy_ckpt.CheckpointError, match="does not exist"):
        policy_ckpt.load_policy_checkpoint(tmp_path / "missing.msgpack")


def test_reward_scale_default_keeps_terminal_rewards_small():
    assert TrainConfig().reward_scale * 300 == pytest.approx(3.0)
    assert math.isclose(TrainConfig().gamma, 0.99)
