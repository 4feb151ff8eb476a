"""The ``orca`` baseline with a scene's static obstacles, with the real pyrvo (no mocks): ORCA
keeps every robot's centre at least d/2 from walls, polygons and pillars where ``none`` hits
them, each episode of a batch gets its own obstacles, and open floor is untouched."""

import math
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pyrvo
import pytest

from lrcam import obstacles
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.env import COLLIDED, REACHED
from lrcam.evaluation import run_policy
from lrcam.policies import make_policy, orca, register_policy
from lrcam.policies.orca import OrcaPolicy, make_orca
from lrcam.policy_options import OrcaConfig
from lrcam.scenarios import custom, make_config, sample
from lrcam.scenarios.base import finish_spec

SIM = SimConfig()
KEY = jax.random.key(0)
NO_FEATURES = (np.zeros((0, 4)), np.zeros((0, 3)))
WAYPOINTS = 3  # every scene's paths padded to this many waypoints (so batches line up)

register_policy("orca", make_orca, OrcaConfig, mixed_models=True)


def _wall(*points):
    return obstacles.polyline_segments(np.asarray(points, np.float64))


# Two path-following robots per scene: (starts [2, 3], paths [2][W, 2], (segments, circles)).
SCENES = {
    # Robot 0 rounds the end of a wall 0.1 m off it; robot 1 drives straight into it.
    "wall": ([[0, 0, 0], [0, -0.6, 0]], [[[1.0, 0.4], [2, 0.2]], [[2, -0.6]]],
             (_wall([1.0, -1.0], [1.0, 0.3]), np.zeros((0, 3)))),
    # Robot 0 drives at a pillar 5 cm off its centre line, robot 1 skims a thin one.
    "pillar": ([[0, 0, 0], [0, 1.2, 0]], [[[2, 0]], [[1, 0.9], [2, 1.2]]],
               (np.zeros((0, 4)), np.array([[1.0, 0.05, 0.25], [1.0, 0.75, 0.1]]))),
    # Head-on in a corridor 0.9 m wide: ORCA must sidestep towards the walls.
    "corridor": ([[-2, 0, 0], [2, 0, math.pi]],
                 [[[-1, 0], [1, 0], [2, 0]], [[1, 0], [-1, 0], [-2, 0]]],
                 (np.concatenate([_wall([-1, 0.45], [1, 0.45]), _wall([-1, -0.45], [1, -0.45])]),
                  np.zeros((0, 3)))),
}


def scene_spec(names, features=True):
    """One batch of the named scenes (their obstacles, or none with ``features=False``)."""
    starts, paths, feats = [], [], []
    for name in names:
        start, path, feat = SCENES[name]
        starts.append(start)
        paths.append([p + [p[-1]] * (WAYPOINTS - len(p)) for p in path])
        feats.append(feat if features else NO_FEATURES)
    start = jnp.asarray(np.asarray(starts, np.float32))
    wps = jnp.asarray(np.asarray(paths, np.float32))
    b, n = start.shape[:2]
    return finish_spec(SIM, start, wps[:, :, -1], jnp.full((b, n), controller_id("path")),
                       jnp.zeros((b, n), bool), True, waypoints=wps,
                       obstacles=obstacles.stack(feats))


def run(name, spec, noise_keys=None, **options):
    return run_policy(make_policy(name, SIM, **options), SIM, spec, KEY, record=True,
                      noise_keys=noise_keys)


def recorded_clearance(spec, traj):
    """Each robot's closest approach [B, N] to its episode's obstacles over the recording."""
    pose = np.asarray(traj.pose)  # [T + 1, B, N, 3]
    out = np.empty(pose.shape[1:3])
    for e in range(pose.shape[1]):
        one = obstacles.stack([obstacles.real(spec.obstacles, e)])
        gap = obstacles.clearance(one, jnp.asarray(pose[:, e, :, :2]))  # T as the batch axis
        out[e] = np.asarray(gap).min(axis=0)
    return out


def test_orca_keeps_d_over_2_from_a_wall_pillars_and_corridor_walls_that_none_hits():
    names = list(SCENES)
    spec = scene_spec(names)
    keys = jax.random.split(jax.random.key(2), len(names))
    none, none_traj = run("none", spec, keys)
    hit = np.asarray(none.stats.hit_obstacle)
    assert hit[names.index("wall")].all() and hit[names.index("pillar")].all()
    assert recorded_clearance(spec, none_traj)[:2].min(axis=1).max() < SIM.obstacle_radius
    # In the corridor, without avoidance the two robots run into each other.
    assert np.all(np.asarray(none.status[names.index("corridor")]) == COLLIDED)

    state, traj = run("orca", spec, keys)
    gap = recorded_clearance(spec, traj)
    assert gap.min() >= SIM.obstacle_radius, gap
    assert not np.asarray(state.stats.hit_obstacle).any()
    assert float(np.min(np.asarray(state.stats.min_clearance))) >= SIM.obstacle_radius
    assert np.asarray(traj.overriding).any()
    status = np.asarray(state.status)
    assert status[names.index("pillar")].tolist() == [REACHED, REACHED]
    assert status[names.index("corridor")].tolist() == [REACHED, REACHED]
    assert float(state.stats.min_separation[names.index("corridor")]) >= SIM.danger_radius
    # The robot rounding the wall gets past; the one driving into it stops short of it and
    # stays there (ORCA's local minimum: its preferred velocity points into the wall).
    assert status[names.index("wall")].tolist()[0] == REACHED
    assert status[names.index("wall")].tolist()[1] != COLLIDED


def test_a_batch_of_episodes_with_different_obstacles_runs_each_as_alone():
    names = list(SCENES)
    keys = jax.random.split(jax.random.key(4), len(names))
    batch, batch_traj = run("orca", scene_spec(names), keys)
    for e, name in enumerate(names):
        alone, alone_traj = run("orca", scene_spec([name]), keys[e:e + 1])
        assert np.array_equal(np.asarray(batch.status[e]), np.asarray(alone.status[0])), name
        pose = np.asarray(alone_traj.pose)[:, 0]
        t = len(pose)
        assert np.array_equal(np.asarray(batch_traj.pose)[:t, e], pose), name
        assert np.array_equal(np.asarray(batch_traj.overriding)[:t - 1, e],
                              np.asarray(alone_traj.overriding)[:, 0]), name
        # After the episode's own end nothing of it moves any more.
        assert np.all(np.asarray(batch_traj.pose)[t - 1:, e] == pose[-1]), name


def test_obstacles_far_from_everyone_change_no_command_of_open_floor():
    # The corridor's robots without walls, and with walls and a pillar 50 m away: the same run.
    spec = scene_spec(["corridor"], features=False)
    far = spec._replace(obstacles=obstacles.stack([(
        _wall([50, 50], [52, 50]), np.array([[-50.0, 40.0, 0.5]]))]))
    open_state, open_traj = run("orca", spec)
    far_state, far_traj = run("orca", far)
    assert np.asarray(open_traj.overriding).any()
    for a, b in zip(open_traj, far_traj, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert np.array_equal(np.asarray(open_state.status), np.asarray(far_state.status))


def test_open_floor_never_enters_the_obstacle_code(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the obstacle code ran on open floor")

    cfg = make_config("difficult", num_agents=4)
    spec = sample(jax.random.key(3), cfg, SIM, 4)
    assert spec.obstacles.num_features == 0
    _, plain = run("orca", spec)
    monkeypatch.setattr(orca, "_clearance", refuse)
    monkeypatch.setattr(orca, "_segment_obstacle", refuse)
    monkeypatch.setattr(orca, "_pillar_polygon", refuse)
    for static_as in ("agent", "obstacle"):
        _, traj = run("orca", spec, static_as=static_as)
        assert np.asarray(traj.overriding).any()
    # An explicitly empty Obstacles: the same commands, bit for bit.
    _, empty = run("orca", spec._replace(obstacles=obstacles.empty(4)))
    for a, b in zip(plain, empty, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_a_scene_file_with_a_polygon_a_pillar_and_a_wall(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(textwrap.dedent("""
        [[robot]]
        start = [-2.0, 0.0, 0.0]
        controller = "path"
        waypoints = [[0.0, 0.45], [2.0, 0.0]]   # over a box, 0.15 m off its top edge
        [[robot]]                                # (path robots: no planned way round)
        start = [-2.0, 1.5, 0.0]
        controller = "path"
        waypoints = [[2.0, 1.5]]                 # through a pillar's edge
        [[robot]]
        start = [2.0, -1.5, 3.14159]
        controller = "path"
        waypoints = [[-2.0, -1.5]]               # past a wall's end, 0.1 m off it
        [[obstacle]]
        polygon = [[-0.4, -0.6], [0.4, -0.6], [0.4, 0.3], [-0.4, 0.3]]
        [[obstacle]]
        circle = [0.0, 1.4, 0.2]
        [[obstacle]]
        wall = [[0.0, -0.9], [0.0, -1.4]]
        """))
    spec = custom.sample(KEY, custom.CustomConfig(path=str(path)), SIM, 2)
    none, _ = run("none", spec)
    assert np.asarray(none.stats.hit_obstacle).all()
    state, traj = run("orca", spec)
    assert recorded_clearance(spec, traj).min() >= SIM.obstacle_radius
    assert np.all(np.asarray(state.status) == REACHED)


def test_no_obstacle_beyond_the_reach_constrains_an_rvo2_agent():
    # The policy skips ORCA for a robot farther than reach_obst from every feature: RVO2 must
    # see no obstacle there, for a wall and for the polygon of a pillar.
    policy = OrcaPolicy(SIM, OrcaConfig())
    # (features, where their surface is on the agent's line y = 1)
    for features, surface in (((_wall([0, 0], [0, 2]), np.zeros((0, 3))), 0.0),
                              ((np.zeros((0, 4)), np.array([[0.0, 1.0, 0.3]])), 0.3)):
        scene = [orca._segment_obstacle(s, policy.inflate, 8) for s in features[0]] + [
            orca._pillar_polygon(x, y, r, 8) for x, y, r in features[1]]
        for gap, seen in ((policy.reach_obst + 1e-3, False), (policy.reach_obst - 0.03, True)):
            x = surface + gap
            rvo = pyrvo.RVOSimulator(SIM.dt, 1.0, 10, 0.25, policy.cfg.time_horizon_obst,
                                     policy.radius, SIM.profile.v_max)
            rvo.add_agent([x, 1.0])
            for vertices in scene:
                rvo.add_obstacle(vertices)
            rvo.process_obstacles()
            rvo.set_agent_pref_velocity(0, [-SIM.profile.v_max, 0.0])
            rvo.do_step()
            assert (rvo.get_agent_num_obstacle_neighbors(0) > 0) == seen, (features, gap)


@pytest.mark.parametrize("r", [0.0, 0.05, 0.3, 2.0])
def test_a_pillar_polygon_circumscribes_it_tightly(r):
    poly = np.asarray(orca._pillar_polygon(1.0, -2.0, r, 8))
    assert len(poly) >= 8
    edges = obstacles.polygon_segments(poly)
    a, b = edges[:, :2], edges[:, 2:]
    # Counter-clockwise, every edge at least r from the centre, every corner at most the
    # overhang beyond the pillar.
    cross = (a[:, 0] - 1.0) * (b[:, 1] + 2.0) - (a[:, 1] + 2.0) * (b[:, 0] - 1.0)
    assert np.all(cross > 0)
    ab = b - a
    t = np.clip(np.sum((np.array([1.0, -2.0]) - a) * ab, -1) / np.sum(ab * ab, -1), 0, 1)
    inscribed = np.linalg.norm(a + t[:, None] * ab - np.array([1.0, -2.0]), axis=-1)
    assert np.all(inscribed >= max(r, orca._MIN_FEATURE_M) - 1e-9)
    corners = np.linalg.norm(poly - np.array([1.0, -2.0]), axis=-1)
    assert np.all(corners <= max(r, orca._MIN_FEATURE_M) + orca._PILLAR_OVERHANG_M + 1e-9)


def test_an_inflated_segment_is_the_rectangle_around_it():
    seg = np.array([0.0, 0.0, 3.0, 4.0])
    assert orca._segment_obstacle(seg, 0.0, 8) == [[0.0, 0.0], [3.0, 4.0]]
    rect = np.asarray(orca._segment_obstacle(seg, 0.1, 8))
    assert rect.shape == (4, 2)
    x, y = rect[:, 0], rect[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(5.2 * 0.2)
    # Every point within 0.1 of the segment lies inside the (convex, ccw) rectangle.
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 1, 500)
    ang = rng.uniform(0, 2 * np.pi, 500)
    pts = np.c_[3 * t, 4 * t] + 0.1 * np.c_[np.cos(ang), np.sin(ang)]
    edges = obstacles.polygon_segments(rect)
    cross = ((edges[:, 2] - edges[:, 0]) * (pts[:, None, 1] - edges[:, 1])
             - (edges[:, 3] - edges[:, 1]) * (pts[:, None, 0] - edges[:, 0]))
    assert np.all(cross >= -1e-9)
    # A zero-length piece becomes a small pillar.
    assert len(orca._segment_obstacle(np.array([1.0, 1.0, 1.0, 1.0]), 0.0, 8)) >= 8

