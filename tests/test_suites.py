"""Fixed test suites (``lrcam evaluate --scenario-file DIR``): per-file numbers independent of
the rest of the suite, robot-weighted pooling, one compilation per team size, padded paths that
change nothing; and the failure records of ``--failures DIR``."""

import json
import math
import signal
from contextlib import contextmanager

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lrcam import env
from lrcam import reachability as hj
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.controllers import controller_id
from lrcam.failures import FailureRecorder
from lrcam.policies import Policy, hj_pairwise
from lrcam.policy_options import LrcamOptions
from lrcam.protocol import follow_default
from lrcam.scenarios.base import finish_spec, pad_waypoints
from lrcam.shield.frame import load_hj
from lrcam.suites import evaluate_suite, find_files

SIM = SimConfig()
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# Two robots nearly head-on; robot 1 a path follower with a single waypoint (no padding of its
# own: padded only in the suite's batch, next to PATHS).
PAIR = """
[[robot]]
start = [-1.2, 0.0, 0.0]
goal = [1.2, 0.05]
[[robot]]
start = [1.2, 0.1, 3.14159265]
controller = "path"
waypoints = [[-1.2, 0.0]]
"""
# Two robots whose paths cross; robot 0 on a three-waypoint path.
PATHS = """
time_limit = 30.0
[[robot]]
start = [-1.2, -0.6, 0.0]
controller = "path"
waypoints = [[0.0, 0.2], [0.6, 0.3], [1.2, 0.6]]
[[robot]]
start = [0.0, 1.2, -1.5707963]
goal = [0.1, -1.2]
"""
# Three robots meeting in the middle.
TRIO = """
[[robot]]
start = [-1.2, 0.0, 0.0]
goal = [1.2, 0.0]
[[robot]]
start = [1.2, 0.05, 3.14159265]
goal = [-1.2, 0.0]
[[robot]]
start = [0.0, 1.2, -1.5707963]
goal = [0.0, -1.2]
"""


def _suite(tmp_path):
    (tmp_path / "suite" / "more").mkdir(parents=True)
    (tmp_path / "suite" / "pair.toml").write_text(PAIR)
    (tmp_path / "suite" / "paths.toml").write_text(PATHS)
    (tmp_path / "suite" / "more" / "trio.toml").write_text(TRIO)
    (tmp_path / "suite" / "notes.txt").write_text("not a layout")  # skipped: not *.toml
    return tmp_path / "suite"


def _counting_hj_pairwise(traces: list[tuple[int, ...]]) -> Policy:
    """hj-pairwise whose act records the batch shape each time JAX traces it."""

    def act(params, inp, memory, key):
        traces.append(tuple(inp.spec.waypoints.shape[:3]))
        return hj_pairwise.act(params, inp, memory, key)

    table, eps = load_hj(SIM)
    return Policy("hj-pairwise", act, hj_pairwise.HJParams(table, eps))


def test_suite_files_score_as_alone_pool_by_robots_and_compile_once_per_team_size(tmp_path):
    folder = _suite(tmp_path)
    files = [str(p) for p in find_files([folder])]
    assert [p.rsplit("/", 1)[1] for p in files] == ["trio.toml", "pair.toml", "paths.toml"]
    traces: list[tuple[int, ...]] = []
    policy = _counting_hj_pairwise(traces)
    suite = evaluate_suite(policy, [folder], SIM, trials=3, repeats=2, seed=4, progress=False)
    # One trace per team size: the two pairs (paths padded to 3 waypoints) share a batch.
    assert traces == [(6, 2, 3), (3, 3, 1)]  # (episodes, robots, waypoints) of each trace
    assert suite.batches == [{"agents": 2, "files": 2, "waypoints": 3, "episodes": 6},
                             {"agents": 3, "files": 1, "waypoints": 1, "episodes": 3}]
    for f in files:
        alone = evaluate_suite(policy, [f], SIM, trials=3, repeats=2, seed=4, progress=False)
        assert alone.files[f] == suite.files[f], f  # every number, every repeat
    # The files differ and the policy acts, so the equalities above compare real numbers.
    assert len({s.restrictiveness for s in suite.files[files[1]] + suite.files[files[2]]}) == 4
    assert all(s.restrictiveness > 0 for f in files for s in suite.files[f])

    for r in range(2):
        per = [suite.files[f][r] for f in files]
        pooled = suite.pooled[r]
        robots = sum(s.robots for s in per)
        assert pooled.robots == robots == 3 * (3 + 2 + 2)
        for m in ("success_rate", "collision_rate", "timeout_rate"):
            want = sum(s.robots * getattr(s, m) for s in per) / robots
            assert math.isclose(getattr(pooled, m), want, abs_tol=1e-12), m
        reached = [round(s.robots * s.success_rate) for s in per]
        want_extra = sum(n * s.extra_time_to_goal_s for n, s in zip(reached, per, strict=True)
                         if n) / sum(reached)
        assert math.isclose(pooled.extra_time_to_goal_s, want_extra, rel_tol=1e-9)
        assert pooled.min_separation_m == min(s.min_separation_m for s in per)


def test_padding_a_path_with_its_last_waypoint_changes_no_command():
    """Random paths of 1 and 2 waypoints against the same paths padded to 4, at random poses
    near the path's points (inside and outside the look-ahead circle) and every waypoint index:
    the same default commands and the same next waypoint index."""
    rng = np.random.default_rng(0)
    b, n = 4096, 2
    start = rng.uniform(-2, 2, (b, n, 3)).astype(np.float32)
    for w in (1, 2):
        wps = rng.uniform(-2, 2, (b, n, w, 2)).astype(np.float32)
        spec = finish_spec(SIM, jnp.asarray(start), jnp.asarray(wps[:, :, -1]),
                           jnp.full((b, n), controller_id("path")), jnp.zeros((b, n), bool),
                           True, waypoints=jnp.asarray(wps))
        padded = pad_waypoints(spec, 4)
        assert padded.waypoints.shape[2] == 4
        assert np.array_equal(padded.nominal_time, spec.nominal_time)
        index = jnp.asarray(rng.integers(0, w, (b, n)), jnp.int32)
        near = wps[np.arange(b)[:, None], np.arange(n), np.asarray(index)]
        xy = near + rng.normal(0, 0.3, (b, n, 2)).astype(np.float32)
        heading = rng.uniform(-np.pi, np.pi, (b, n, 1)).astype(np.float32)
        state = env.reset(SIM, spec, jax.random.key(0))._replace(
            pose=jnp.asarray(np.concatenate([xy, heading], -1)), waypoint=index)
        np.testing.assert_array_equal(np.asarray(env.default_commands(SIM, spec, state)),
                                      np.asarray(env.default_commands(SIM, padded, state)))
        nxt = [np.asarray(env.controllers.advance_waypoints(state.pose, s.waypoints, index,
                                                            SIM.lookahead))
               for s in (spec, padded)]
        np.testing.assert_array_equal(nxt[0], nxt[1])
        if w == 2:  # robots at their last waypoint are near it often enough to have moved on
            at_end = (np.asarray(index) == 1) & (np.linalg.norm(xy - near, axis=-1)
                                                  < SIM.lookahead)
            assert at_end.sum() > 100 and np.all(nxt[1][at_end] == 1)


# Robots 0 and 1 head-on; 2 drives into the frozen 3; 4 parks on 5's line before 5 arrives;
# 6 never moves (a timeout). The groups are 3 m apart and do not meet.
CRASH = """
time_limit = 20.0
[[robot]]
start = [-1.5, 0.0, 0.0]
goal = [1.5, 0.0]
[[robot]]
start = [1.5, 0.0, 3.14159265]
goal = [-1.5, 0.0]
[[robot]]
start = [-1.5, 3.0, 0.0]
goal = [1.5, 3.0]
[[robot]]
start = [0.0, 3.0, 0.0]
frozen = true
[[robot]]
start = [0.0, 6.8, -1.5707963]
goal = [0.0, 6.0]
[[robot]]
start = [-2.5, 6.0, 0.0]
goal = [2.5, 6.0]
[[robot]]
start = [0.0, 9.0, 0.0]
goal = [1.0, 9.0]
controller = "stationary"
"""
SAFE = """
[[robot]]
start = [0.0, 0.0, 0.0]
goal = [1.0, 0.0]
[[robot]]
start = [0.0, 2.0, 0.0]
goal = [1.0, 2.0]
"""


def _partners(rec):
    return {f["robot"]: sorted((p["robot"], p["type"]) for p in f.get("partners", []))
            for f in rec["failures"]}


def test_failures_name_the_robots_partners_and_outcomes_of_a_crash(tmp_path, capsys):
    crash, safe = tmp_path / "crash.toml", tmp_path / "safe.toml"
    crash.write_text(CRASH)
    safe.write_text(SAFE)
    out = tmp_path / "fail"
    argv = ["evaluate", "--scenario", "custom", "--policy", "none", "--trials", "1",
            "--repeats", "1", "--quiet", "--failures", str(out)]
    assert main([*argv, "--scenario-file", str(crash)]) == 0
    assert "wrote 1 failure records (of 1 failing episodes)" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [
        "failure_000.json", "failure_000.png", "summary.json"]
    for k in range(1):
        rec = json.loads((out / f"failure_{k:03d}.json").read_text())
        assert (rec["episode"], rec["repeat"], rec["reproduced"]) == (k, 0, True)
        assert _partners(rec) == {0: [(1, "travelling")], 1: [(0, "travelling")],
                                  2: [(3, "frozen")], 5: [(4, "parked")], 6: []}
        how = {f["robot"]: (f["outcome"], f["time_s"]) for f in rec["failures"]}
        # Head-on at 2 x 0.22 m/s from 3 m: contact (< 0.3 m) on step 62; the frozen robot
        # 1.5 m ahead on step 55; the time limit for the robot that never moves.
        assert how[0] == how[1] == ("collided", 6.2)
        assert how[2] == ("collided", 5.5) and how[6] == ("timeout", 20.0)
        assert rec["failures"][-1]["distance_to_goal_m"] == pytest.approx(1.0)
        assert (out / rec["figure"]).read_bytes()[:8] == PNG_MAGIC
    summary = json.loads((out / "summary.json").read_text())
    assert summary["robots"] == {"collided": 4, "timeout": 1}
    assert summary["partner_types"] == {"travelling": 2, "frozen": 1, "parked": 1}


    # A run without failures writes nothing.
    quiet = tmp_path / "none"
    assert main([*argv[:-1], str(quiet), "--scenario-file", str(safe)]) == 0
    assert "no collisions or timeouts: nothing written" in capsys.readouterr().out
    assert not quiet.exists() or not list(quiet.iterdir())


def test_gate_and_mixed_team_fields_against_the_value_along_the_path(tmp_path):
    """A policy with LR-CAM's gate in its options (the default controllers act), in a suite of a
    mixed team: robot 2's approach of the frozen robot is a straight line, so when its value
    fell below the gate follows from V along that line; only robot 0 runs the safety layer
    (--filtered 1), so robot 0's partner is 'not filtered' and robot 1's is 'travelling'."""
    crash = tmp_path / "crash.toml"
    crash.write_text(CRASH)
    gate = 0.3
    policy = Policy("none-gated", follow_default,
                    options=LrcamOptions(gate=gate, gate_parked=True).resolve({}))
    recorder = FailureRecorder(policy, SIM, tmp_path / "fail", max_records=1)
    evaluate_suite(policy, [crash], SIM, trials=2, repeats=1, progress=False, num_filtered=1,
                   on_batch=recorder)
    assert (recorder.failing, len(recorder.records)) == (2, 1)  # the cap
    rec = recorder.records[0]
    # A suite has one noise key per episode: only the failing episode ran again, the same.
    assert (rec["file"], rec["trial"], rec["reproduced"]) == (str(crash), 0, True)
    by = {f["robot"]: f for f in rec["failures"]}
    assert _partners(rec)[0] == [(1, "not filtered")] and _partners(rec)[1] == [(0, "travelling")]
    assert by[0]["filtered"] is True and by[1]["filtered"] is False

    # Robot 2 drives straight at v_max towards the frozen robot 1.5 m ahead (same heading).
    k = round(by[2]["time_s"] / SIM.dt)
    steps = np.arange(k)
    gap = 1.5 - SIM.profile.v_max * SIM.dt * steps
    x = jnp.stack([jnp.asarray(gap, jnp.float32), jnp.zeros(k), jnp.zeros(k)], -1)
    v = np.asarray(hj.values(hj.load_table(SIM.profile, SIM.danger_radius), x))
    below = v < gate
    first = k - int(np.argmin(below[::-1])) if not below.all() else 0
    assert below[-1] and 0 < first < k
    assert by[2]["below_gate_for_s"] == pytest.approx((k - first) * SIM.dt)
    assert by[2]["gate_open_last_1s"] == [bool(b) for b in below[k - 10:]]
    assert by[2]["first_override_s_before"] is None  # the default controller never turns away
    assert by[2]["min_value_last_1s"] == pytest.approx(float(v[k - 10:].min()), abs=2e-3)
    assert by[2]["overriding_last_1s"] == [False] * 10
    assert by[2]["turn_rate_last_1s"] == pytest.approx([0.0] * 10, abs=1e-3)


@pytest.mark.parametrize("gate_parked", [True, False])
def test_the_gate_fields_skip_parked_robots_as_the_policy_does(tmp_path, gate_parked):
    """Robot 5 drives into robot 4, parked at its goal, with every other robot 3 m away or
    more: its gate opens before the crash only where parked robots open it."""
    crash = tmp_path / "crash.toml"
    crash.write_text(CRASH)
    opts = LrcamOptions(gate=0.3, gate_parked=gate_parked).resolve({})
    recorder = FailureRecorder(Policy("none-gated", follow_default, options=opts), SIM,
                               tmp_path / "fail", max_records=1)
    evaluate_suite(recorder.policy, [crash], SIM, trials=1, repeats=1, progress=False,
                   on_batch=recorder)
    by = {f["robot"]: f for f in recorder.records[0]["failures"]}
    assert _partners(recorder.records[0])[5] == [(4, "parked")]
    if gate_parked:
        assert all(by[5]["gate_open_last_1s"]) and by[5]["below_gate_for_s"] > 1.0
    else:
        assert not any(by[5]["gate_open_last_1s"]) and by[5]["below_gate_for_s"] == 0.0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["{empty}"], "scenario folder '{empty}' holds no *.toml files"),
        (["{suite}", "{notes}"], "scenario file '{notes}' is not a TOML file (*.toml)"),
        (["{suite}", "--agents", "2"], "trio.toml holds 3 robots, but 2 were asked for"),
        (["{suite}", "{pair}"], "scenario file '{pair}' is given twice"),
        (["{suite}", "--failures-max", "3"], "--failures-max applies only with --failures DIR"),
    ],
)
def test_bad_suite_input_is_one_line_with_exit_code_2(tmp_path, capsys, extra, message):
    folder = _suite(tmp_path)
    (tmp_path / "empty").mkdir()
    names = {"empty": tmp_path / "empty", "suite": folder, "notes": folder / "notes.txt",
             "pair": folder / "pair.toml"}
    argv = ["evaluate", "--scenario", "custom", "--quiet", "--scenario-file",
            *[a.format(**names) for a in extra]]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message.format(**names) in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_simulate_takes_one_scenario_file(tmp_path, capsys):
    folder = _suite(tmp_path)
    assert main(["simulate", "--scenario", "custom", "--scenario-file", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "--scenario-file takes one file here" in err and len(err.strip().splitlines()) == 1


def _evaluate_cheaply(*paths, json_out=None):
    argv = ["evaluate", "--scenario", "custom", "--policy", "none", "--trials", "1",
            "--repeats", "1", "--quiet"]
    if json_out is not None:
        argv += ["--json", str(json_out)]
    return main([*argv, "--scenario-file", *map(str, paths)])


@contextmanager
def _deadline(seconds):
    """A hang (a symlink loop followed forever) becomes a failure, not a stuck run."""

    def fail(*_):
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_links_in_a_suite_are_followed_once_and_every_skip_is_said(tmp_path, capsys):
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "safe.toml").write_text(SAFE)  # pairs only: one batch, one compilation
    (shared / "paths.toml").write_text(PATHS)
    suite = tmp_path / "suite"
    (suite / "deep").mkdir(parents=True)
    (suite / "pair.toml").write_text(PAIR)
    (suite / "linked").symlink_to(shared, target_is_directory=True)  # a linked sub-folder
    (suite / "deep" / "up").symlink_to("..", target_is_directory=True)  # a loop back to suite
    (suite / "gone.toml").symlink_to("nowhere.toml")  # dangling
    (suite / "twin.toml").symlink_to("pair.toml")  # a second way to pair.toml
    (suite / "zz").symlink_to(shared, target_is_directory=True)  # shared met again
    out = tmp_path / "r.json"
    with _deadline(120):
        assert _evaluate_cheaply(suite, json_out=out) == 0
    res = json.loads(out.read_text())
    s = str(suite)
    assert sorted(res["files"]) == [f"{s}/linked/paths.toml", f"{s}/linked/safe.toml",
                                    f"{s}/pair.toml"]
    assert res["pooled"]["per_repeat"][0]["robots"] == 3 * 2
    skipped = {f"{s}/deep/up": f"a symlink loop: it leads back to {s!r}, a folder above it",
               f"{s}/gone.toml": "a dangling link: its target 'nowhere.toml' does not exist",
               f"{s}/twin.toml": f"the same file as {s + '/pair.toml'!r}, already in the suite",
               f"{s}/zz": f"the same folder as {s + '/linked'!r}, already in the suite"}
    assert res["suite_skipped"] == 4
    assert {k["path"]: k["reason"] for k in res["skipped"]} == skipped
    cap = capsys.readouterr()
    assert cap.err.splitlines() == [f"lrcam: warning: skipped {p!r}: {why}"
                                    for p, why in sorted(skipped.items())]
    assert "pooled (3 files)" in cap.out and "4 paths skipped" in cap.out


def test_a_link_loop_of_files_and_a_folder_of_nothing_but_skips(tmp_path, capsys):
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "a.toml").symlink_to("b.toml")
    (suite / "b.toml").symlink_to("a.toml")
    with _deadline(60):
        assert _evaluate_cheaply(suite) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"lrcam: error: scenario folder {str(suite)!r} holds no *.toml files "
                   f"(skipped 2: {str(suite / 'a.toml')!r}: a symlink loop, ...)")


BROKEN = {
    "start": ("[[robot]]\nstart = [0.0, 0.0]\ngoal = [1.0, 0.0]\n",
              "robot 0: start must be a list of 3 finite numbers, got [0.0, 0.0]"),
    "time_limit": ("time_limit = -1\n" + SAFE,
                   "time_limit must be a positive number of seconds, got -1"),
    "stop_and_stay": ("stop_and_stay = 1\n" + SAFE, "stop_and_stay"),
    "frozen": ("[[robot]]\nstart = [0.0, 0.0, 0.0]\nfrozen = 1\n", "robot 0: frozen"),
}


@pytest.mark.parametrize("broken", sorted(BROKEN))
def test_a_bad_file_stops_the_suite_before_any_episode_naming_it_by_its_path(
        tmp_path, capsys, monkeypatch, broken):
    """x/ and y/ both hold a scene.toml; y's is broken: one line naming y/scene.toml, and not
    one episode of x's (which comes first) ran."""
    import lrcam.suites

    ran = []

    def run_policy(*args, **kwargs):
        ran.append(args)
        raise AssertionError("an episode ran before the bad file was refused")

    monkeypatch.setattr(lrcam.suites, "run_policy", run_policy)
    body, problem = BROKEN[broken]
    for sub, text in (("x", SAFE), ("y", body)):
        (tmp_path / "suite" / sub).mkdir(parents=True)
        (tmp_path / "suite" / sub / "scene.toml").write_text(text)
    assert _evaluate_cheaply(tmp_path / "suite") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lrcam: error: {tmp_path / 'suite' / 'y' / 'scene.toml'}: ")
    assert problem in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert ran == []


def test_every_bad_file_of_a_suite_is_counted_in_the_one_line(tmp_path, capsys):
    s = tmp_path / "suite"
    for sub in ("x", "y", "z"):
        (s / sub).mkdir(parents=True)
        (s / sub / "scene.toml").write_text(BROKEN["start"][0] if sub != "y" else SAFE)
    (s / "w.toml").write_text("not = toml = at all")
    assert _evaluate_cheaply(s) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lrcam: error: scenario file {str(s / 'w.toml')!r} is not valid TOML")
    assert err.endswith(f" (and 2 more bad files: {s / 'x' / 'scene.toml'}, "
                        f"{s / 'z' / 'scene.toml'})")
    assert len(err.splitlines()) == 1
