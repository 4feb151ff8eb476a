"""Trajectory figures and GIFs of a scene with obstacles (walls as lines, pillars as discs, the
d/2 band, robot numbers that follow the robots, the legend beside the axes, the GIF's policy and
speed), ``lrcam simulate --gif-speed``, and failure records naming an obstacle partner."""

import json

import jax
import numpy as np
import pytest
from matplotlib.patches import Circle
from PIL import Image

from lrcam import animation, plotting
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.drawing import episode_arrays
from lrcam.evaluation import run_policy
from lrcam.policies import make_policy
from lrcam.scenarios import custom

SIM = SimConfig()

# Robot 0 drives into a wall of two pieces, robot 1 into a pillar (path robots told to go
# straight: no planned way round), robot 2 reaches its goal below them, robots 3 and 4 meet
# head on far from any obstacle.
SCENE = """
[[robot]]
start = [-1.0, 0.0, 0.0]
controller = "path"
waypoints = [[1.0, 0.0]]
[[robot]]
start = [-1.0, 1.5, 0.0]
controller = "path"
waypoints = [[1.0, 1.5]]
[[robot]]
start = [1.0, -1.2, 3.14159]
goal = [-1.0, -1.2]
[[robot]]
start = [-1.0, -2.5, 0.0]
goal = [1.0, -2.5]
[[robot]]
start = [1.0, -2.5, 3.14159]
goal = [-1.0, -2.5]
[[obstacle]]
wall = [[0.0, -0.5], [0.0, 0.5], [0.3, 0.8]]
[[obstacle]]
circle = [0.0, 1.5, 0.2]
"""
# The band round them: the pillar's top at 1.5 + 0.2 + d/2.
PILLAR_TOP = 1.5 + 0.2 + SIM.obstacle_radius


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "walls.toml"
    path.write_text(SCENE)
    spec = custom.sample(jax.random.key(0), custom.CustomConfig(path=str(path)), SIM, 1)
    state, traj = run_policy(make_policy("none", SIM), SIM, spec, jax.random.key(1), record=True)
    return path, spec, state, traj


def _by_gid(artists, prefix):
    return {a.get_gid(): a for a in artists if (a.get_gid() or "").startswith(prefix)}


def _outside(fig, ax, legend):
    """The legend's box lies beside or below the axes' box, and within the figure."""
    fig.canvas.draw()
    box, axes, page = legend.get_window_extent(), ax.get_window_extent(), fig.bbox
    beside = box.x0 >= axes.x1 or box.x1 <= axes.x0 or box.y1 <= axes.y0 or box.y0 >= axes.y1
    inside_page = (box.x0 >= page.x0 - 1 and box.x1 <= page.x1 + 1 and box.y0 >= page.y0 - 1
                   and box.y1 <= page.y1 + 1)
    return beside and inside_page


def test_the_outcome_of_the_scene(scene):
    _, _, state, _ = scene
    status = np.asarray(state.status[0])
    hit = np.asarray(state.stats.hit_obstacle[0])
    assert status.tolist() == [2, 2, 1, 2, 2]  # collided, collided, reached, collided x2
    assert hit.tolist() == [True, True, False, False, False]


def test_a_figure_draws_walls_pillars_the_band_robot_numbers_and_a_legend_beside(scene, tmp_path):
    _, spec, _, traj = scene
    pose = episode_arrays(traj, 0)[0]
    fig = plotting.trajectory_figure(SIM, spec, traj, title="walls, none")
    ax = fig.axes[0]
    walls = _by_gid(ax.lines, "wall-")
    assert sorted(walls) == ["wall-0", "wall-1"]  # one line per wall piece
    xs, ys = walls["wall-1"].get_data()  # the second piece, (0, 0.5) to (0.3, 0.8)
    np.testing.assert_allclose([xs, ys], [[0.0, 0.3], [0.5, 0.8]], atol=1e-6)
    pillars = _by_gid(ax.patches, "pillar-")
    assert list(pillars) == ["pillar-0"]
    disc = pillars["pillar-0"]
    assert isinstance(disc, Circle) and disc.get_fill() and disc.radius == pytest.approx(0.2)
    assert tuple(disc.get_facecolor()[:3]) == pytest.approx((0.6, 0.6, 0.6))
    assert "obstacle-band" in _by_gid(ax.patches, "obstacle-band")
    # The limits hold the pillar with its band.
    assert ax.get_ylim()[1] > PILLAR_TOP
    # Each moving robot's number at its start and its end.
    texts = _by_gid(ax.texts, "robot-")
    for i in range(5):
        assert texts[f"robot-{i}-start"].get_text() == str(i)
        np.testing.assert_allclose(texts[f"robot-{i}-start"].xy, pose[0, i, :2], atol=1e-6)
        np.testing.assert_allclose(texts[f"robot-{i}-end"].xy, pose[-1, i, :2], atol=1e-6)
    legend = ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    for want in ("start", "goal", "collision", "overriding", "wall / polygon edge", "pillar"):
        assert want in labels
    assert _outside(fig, ax, legend)
    assert ax.get_title() == "walls, none"
    width, height = (fig.get_size_inches() * fig.dpi).round().astype(int)

    png = tmp_path / "walls.png"
    plotting.plot_trajectories(SIM, spec, traj, png, title="walls, none")
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size == (width, height)


def test_a_gif_shows_the_policy_the_speed_and_numbers_that_follow_the_robots(scene, tmp_path):
    _, spec, _, traj = scene
    pose = episode_arrays(traj, 0)[0]
    gif = tmp_path / "walls.gif"
    plan = animation.animate_trajectories(SIM, spec, traj, gif, max_frames=30, speed=4,
                                          policy="none", title="walls")
    # 4x real time from 4 steps of 0.1 s per 100 ms frame; at most 30 frames, the last pose last.
    assert (plan.steps_per_frame, plan.frame_ms, plan.speed) == (4, 100, pytest.approx(4.0))
    assert plan.frames[0] == 0 and plan.frames[-1] == len(pose) - 1 and len(plan.frames) <= 30

    built = animation.gif_scene(SIM, spec, traj, plan, policy="none", title="walls")
    width, height = (built.fig.get_size_inches() * built.fig.dpi).round().astype(int)
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.size == (width, height)
        assert im.n_frames == len(plan.frames)
        assert im.info["duration"] == 100
        im.seek(im.n_frames - 1)
        assert im.info["duration"] == animation.HOLD_LAST_MS

    ax = built.ax
    assert sorted(_by_gid(ax.lines, "wall-")) == ["wall-0", "wall-1"]
    assert list(_by_gid(ax.patches, "pillar-")) == ["pillar-0"]
    assert ax.get_ylim()[1] > PILLAR_TOP
    assert _outside(built.fig, ax, ax.get_legend())
    caption = _by_gid(built.fig.texts, "speed-caption")["speed-caption"].get_text()
    assert caption == "10 frames/s, 4 steps of 0.1 s per frame: 4x real time"
    seen = {}
    for k in (plan.frames[1], plan.frames[5]):
        built.draw(k)
        assert built.title.get_text() == f"walls\nnone, 4x real time, t = {k * SIM.dt:.1f} s"
        built.fig.canvas.draw()
        for i in range(5):
            number = built.numbers[i]
            assert number.get_text() == str(i)
            np.testing.assert_allclose(number.xy, pose[k, i, :2], atol=1e-6)
            centre = built.discs.get_offsets()[list(built.shown).index(i)]
            np.testing.assert_allclose(centre, pose[k, i, :2], atol=1e-6)
        seen[k] = built.numbers[2].get_window_extent().x0
    a, b = seen.values()
    assert b < a - 5  # robot 2 drives left, and its number with it (pixels)


def test_frame_plans_follow_the_frame_rate_and_the_steps_per_frame():
    default = animation.plan_frames(92, 0.1)
    assert (default.steps_per_frame, default.frame_ms, default.speed) == (1, 50, 2.0)
    assert default.frames == tuple(range(92)) and default.speed_text() == "2x"
    assert default.explain(0.1) == "20 frames/s, 1 step of 0.1 s per frame: 2x real time"
    longer = animation.plan_frames(92, 0.1, max_frames=30)  # faster, to keep 30 frames
    assert (longer.steps_per_frame, longer.speed, len(longer.frames)) == (4, 8.0, 24)
    for speed, stride, ms in [(3, 3, 100), (2.5, 1, 40), (0.5, 1, 200), (1, 1, 100)]:
        plan = animation.plan_frames(92, 0.1, speed=speed)
        assert (plan.steps_per_frame, plan.frame_ms) == (stride, ms)
        assert plan.speed == pytest.approx(speed)
    with pytest.raises(ValueError, match=r"must be a number in \[0.01, 1000\]"):
        animation.plan_frames(92, 0.1, speed=0)


def test_simulate_gif_speed_and_its_errors(scene, tmp_path, capsys):
    path = scene[0]
    gif, png = tmp_path / "s.gif", tmp_path / "s.png"
    argv = ["simulate", "--scenario", "custom", "--scenario-file", str(path)]
    assert main([*argv, "--gif", str(gif), "--gif-speed", "4", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "20 frames/s, 2 steps of 0.1 s per frame: 4x real time" in out
    with Image.open(gif) as im:
        assert im.n_frames == int(out.split(f"wrote {gif} (")[1].split(" frames")[0])
    assert main([*argv, "--gif-speed", "4"]) == 2
    assert "--gif-speed applies only with --gif FILE" in capsys.readouterr().err
    assert main([*argv, "--gif", str(gif), "--gif-speed", "fast"]) == 2
    assert "--gif-speed: expected a number, got 'fast'" in capsys.readouterr().err
    assert main([*argv, "--gif", str(gif), "--gif-speed", "5000"]) == 2
    assert "GIF speed must be a number in [0.01, 1000]" in capsys.readouterr().err


ROBOT_KEYS = {"robot", "outcome", "time_s", "filtered", "min_value_last_1s",
              "value_at_last_decision", "overriding_last_1s", "turn_rate_last_1s", "partners"}
PARTNER_KEYS = {"robot", "type", "distance_m", "min_value_last_1s", "overrode_last_1s"}


def test_a_failure_record_names_the_wall_or_pillar_a_robot_drove_into(scene, tmp_path, capsys):
    path = scene[0]
    out = tmp_path / "fail"
    assert main(["evaluate", "--scenario", "custom", "--scenario-file", str(path), "--policy",
                 "none", "--trials", "1", "--repeats", "1", "--quiet", "--failures",
                 str(out)]) == 0
    capsys.readouterr()
    rec = json.loads((out / "failure_000.json").read_text())
    assert rec["reproduced"] is True
    by = {f["robot"]: f for f in rec["failures"]}
    assert sorted(by) == [0, 1, 3, 4]
    wall, pillar = by[0]["partners"], by[1]["partners"]
    assert len(wall) == len(pillar) == 1
    assert {k: wall[0][k] for k in ("robot", "type", "feature", "index")} == {
        "robot": None, "type": "obstacle", "feature": "wall segment", "index": 0}
    assert wall[0]["geometry"] == [0.0, -0.5, 0.0, 0.5]
    assert wall[0]["nearest_point"] == pytest.approx([0.0, 0.0], abs=1e-3)
    r = SIM.obstacle_radius
    step = SIM.profile.v_max * SIM.dt
    assert r - step <= wall[0]["distance_m"] < r
    assert {k: pillar[0][k] for k in ("type", "feature", "index")} == {
        "type": "obstacle", "feature": "pillar", "index": 0}
    assert pillar[0]["geometry"] == [0.0, 1.5, 0.2]
    assert pillar[0]["nearest_point"] == pytest.approx([-0.2, 1.5], abs=1e-3)
    assert r - step <= pillar[0]["distance_m"] < r
    # The robots that met head on: the record as before, no obstacle in it.
    for i, j in ((3, 4), (4, 3)):
        assert set(by[i]) == ROBOT_KEYS
        assert [(p["robot"], p["type"]) for p in by[i]["partners"]] == [(j, "travelling")]
        assert set(by[i]["partners"][0]) == PARTNER_KEYS
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partner_types"] == {"obstacle": 2, "travelling": 2}
