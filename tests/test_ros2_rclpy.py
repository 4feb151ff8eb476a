"""The ROS 2 team node against a stock ROS 2 stack: the node on its rclpy backend, the robots,
default controllers and operator written in rclpy on Fast DDS (tests/stock_ros2_side.py), in the
ROS 2 environment (``make ros2-deps``: ``.venv-ros2``, the Jazzy rclpy wheels), inside a
loopback-only network namespace. One run measures everything; each test asserts one part.

Also the node's Cyclone DDS backend against the same rclpy robot side (two DDS vendors).
Without the ROS 2 environment or root these skip, except when CI is set: then they fail.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import ROOT, loopback_netns
from lrcam.config import SimConfig
from lrcam.ros2 import LOOPBACK_CONFIG

SIM = SimConfig()
D = SIM.danger_radius
V = SIM.profile.v_max
SIDE = Path(__file__).with_name("stock_ros2_side.py")
R = 1.0
CIRCLE = [[R * math.cos(a), R * math.sin(a), a + math.pi]
          for a in (math.pi / 2 * k + e for k, e in enumerate((0.0, 0.03, -0.02, 0.01)))]


def _python() -> Path:
    return Path(os.environ.get("LRCAM_ROS2_PYTHON") or ROOT / ".venv-ros2" / "bin" / "python")


def _spec(offset: float, graph: bool) -> dict:
    def at(poses, dx):
        return [[x + dx, y, th] for x, y, th in poses]

    head = [[-R, 0.0, 0.0], [R, 0.02, math.pi]]
    groups = {"head": at(head, offset), "head_off": at(head, offset + 20),
              "circle": at(CIRCLE, offset + 40)}
    extra = {}
    if graph:  # the rclpy backend reads /map: a robot driving at a wall of the map
        groups["wall"] = [[offset + WALL_X - 1.2, 0.0, 0.0]]
        cell = 0.05  # a wall 2 cells thick from y = -1 to 1 at x = WALL_X (map origin -1, -1)
        col = round((offset + WALL_X + 1.0) / cell)
        extra["map"] = {"origin": [-1.0, -1.0], "resolution": cell,
                        "width": col + 4, "height": 41,
                        "occupied": [[r, c] for r in range(41) for c in (col, col + 1)]}
    return {"graph": graph, "v": V, "stamped": True, "trial_s": 11.0, **extra,
            "groups": groups,
            # Standing face to face, closer than the layer lets them come: overridden for ever.
            "stuck": at([[-0.3, 0.0, 0.0], [0.3, 0.0, math.pi]], offset + 60),
            "faults": {"f0": [offset + 80, 0.0, 0.0], "f1": [offset + 85, 0.0, 0.0]}}


# Where the map's wall stands (beyond the other groups, which are 20 m apart).
WALL_X = 100.0


def _run(tmp: Path, backend: str, spec: dict, domain: int) -> tuple[dict, str]:
    """Start the node (backend), run the stock side against it, return (its report, the
    node's log). The rclpy node runs in the ROS 2 environment and picks its command type
    itself (auto: Jazzy's TwistStamped); the Cyclone one runs here, without ROS, told to."""
    py = _python()
    node_py, stamped = (py, []) if backend == "rclpy" else (Path(sys.executable),
                                                            ["--cmd-stamped", "true"])
    robots = [f"{g}{i}" for g, p in spec["groups"].items() if not g.endswith("_off")
              for i in range(len(p))] + ["t0", "t1", "f0", "f1"]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               CYCLONEDDS_URI=LOOPBACK_CONFIG.as_uri(), PYTHONUNBUFFERED="1",
               JAX_PLATFORMS="cpu")
    env.pop("ROS_DISTRO", None)
    log = tmp / f"{backend}.log"
    with open(log, "wb") as f:
        node = subprocess.Popen(
            [str(node_py), "-m", "lrcam", "ros2", "--robots", ",".join(robots), "--backend",
             backend, *stamped, "--ros-args", "-p", "summary_period:=5.0",
             "-p", "warn_period:=1.0"],
            stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
    spec = dict(spec, node="lrcam", node_pid=node.pid)
    try:
        side = subprocess.run([str(py), str(SIDE), json.dumps(spec)], capture_output=True,
                              env=env, timeout=240, text=True)
        node.wait(20)
    finally:
        if node.poll() is None:
            node.kill()
            node.wait(5)
    (tmp / f"{backend}-side.log").write_text(side.stderr)
    assert side.returncode == 0, side.stderr[-3000:]
    out = json.loads(side.stdout.strip().splitlines()[-1])
    out["exit_code"] = node.returncode
    return out, log.read_text(errors="replace")


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    problem = None
    if not _python().exists():
        problem = f"no ROS 2 environment at {_python()} (make ros2-deps)"
    elif os.geteuid() != 0:
        problem = "not root (the loopback network namespace needs unshare -n)"
    if problem is not None:
        if os.environ.get("CI"):
            pytest.fail(f"the stock ROS 2 tests cannot run: {problem}")
        pytest.skip(problem)
    tmp = tmp_path_factory.mktemp("stock_ros2")
    with loopback_netns():
        yield {"rclpy": _run(tmp, "rclpy", _spec(0.0, True), 21),
               "cyclone": _run(tmp, "cyclone", _spec(0.0, False), 22)}


@pytest.mark.parametrize("backend", ["rclpy", "cyclone"])
def test_head_on_and_four_crossing_kept_apart_through_stock_rclpy_robots(stock, backend):
    out, _ = stock[backend]
    groups = out["groups"]
    assert groups["head_off"][0] < D  # the scene collides without the node
    for g in ("head", "circle"):
        gap, moved = groups[g]
        assert gap >= D, (backend, groups)
        assert moved > 1.5, (backend, groups)  # they got somewhere: not safe by standing still


@pytest.mark.parametrize("backend", ["rclpy", "cyclone"])
def test_stale_and_nan_odometry_stop_the_robot(stock, backend):
    out, _ = stock[backend]
    (s0, c0), (s1, c1) = out["faults"]["f0"], out["faults"]["f1"]
    assert "stale" in s0 and c0 == [0.0, 0.0]
    assert "not finite" in s1 and c1 == [0.0, 0.0]


@pytest.mark.parametrize("backend", ["rclpy", "cyclone"])
def test_shutdown_sends_zeros_to_the_stock_robots(stock, backend):
    out, log = stock[backend]
    assert out["driving_before_stop"] and out["node_exited"] and out["exit_code"] == 143
    assert all(c == [0.0, 0.0] for c in out["last_commands"].values()), out["last_commands"]
    assert "sent zero commands" in log


def test_the_node_is_in_the_graph_and_its_parameters_are_readable(stock):
    out, _ = stock["rclpy"]
    assert out["in_graph"] and out["param_services"]
    assert out["params"] == ["lrcam", 10.0, True, ""]


def test_bad_and_read_only_parameter_changes_are_refused_with_the_reason(stock):
    refused = stock["rclpy"][0]["refused"]
    ok, why = refused["odom_timeout_too_long"]
    assert not ok and why.startswith("odom_timeout:") and "5" in why
    ok, why = refused["policy_read_only"]
    assert not ok and "read-only" in why
    ok, why = refused["disabled_unknown"]
    assert not ok and "'nobody' is not one of the robots" in why


def test_switching_off_passes_defaults_and_toggle_turns_it_back_on(stock):
    out, log = stock["rclpy"]
    assert out["stuck_overridden"]
    assert out["set_enabled_false"] and out["off_passes_default"]
    assert out["toggle_on"] == [True, "lrcam on"] and out["on_overrides_again"]
    assert "switched off: every robot gets its default command" in log
    assert "commands TwistStamped, defaults Twist" in log  # auto, for Jazzy
    assert "parameter enabled set to False" in log


def test_one_robot_switched_off_by_its_own_toggle(stock):
    out, _ = stock["rclpy"]
    assert out["toggle_t1_off"] == [True, "lrcam for t1 off"]
    assert out["t1_off"] and out["t0_still_filtered"]
    assert out["disabled_after"] == "t1"


def test_state_markers_and_diagnostics_say_what_it_does(stock):
    out, log = stock["rclpy"]
    seen = out["modes_seen"]
    assert "overriding" in seen["head0"] and "following" in seen["head0"]
    assert "stopped" in seen["f0"] and "off" in seen["t1"]
    state = {r["robot"]: r for r in out["state_after_trial"]["robots"]}
    assert state["t0"]["neighbour"] == "t1" and state["t0"]["value"] < 0.3
    assert state["head0"]["latched"]["reason"].startswith(
        "overriding: most critical neighbour head1"), state["head0"]
    assert "stale" in state["f0"]["status"]
    last = {r["robot"]: r for r in out["state"]["robots"]}
    assert last["t1"]["mode"] == "off" and last["t1"]["latched"]["reason"].startswith(
        "switched off")
    assert set(out["marker_namespaces"]) >= {"lrcam/discs", "lrcam/names", "lrcam/conflicts"}
    assert "t0" in out["marker_discs"] and "f0" in out["marker_discs"]
    diag = out["diagnostics"]
    assert diag["lrcam: f0"]["_level"] == 1 and float(diag["lrcam: t0"]["odometry_age_s"]) < 0.5
    assert float(diag["lrcam: team filter"]["tick_median_ms"]) > 0
    assert "overrides" in log and "least separation" in log  # the periodic summary line


def test_cyclone_backend_state_topic_reaches_rclpy(stock):
    out, log = stock["cyclone"]
    assert out["state"] is not None and {r["robot"] for r in out["state"]["robots"]} >= {"t0"}
    assert "least separation" in log


def test_the_map_on_slash_map_keeps_a_robot_off_its_wall(stock):
    """A stock map_server-style /map (transient local, published before the node looks):
    the robot that drives at the map's wall is kept d/2 off it, and the log says the map."""
    out, log = stock["rclpy"]
    assert "map on /map: " in log and "wall segments" in log
    assert out["map_in_use"] and out["state"]["obstacles"] == 4  # the wall's outline
    wall_face = WALL_X  # the wall's west face (cells from x = WALL_X on)
    reach = out["max_x"]["wall0"]
    assert reach <= wall_face - 0.15 + 0.02, reach
    assert reach > wall_face - 1.2 + 0.5  # it drove towards the wall: the test is real
