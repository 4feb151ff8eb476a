"""Delay compensation in the control step (lrcam.compensation through lrcam.control): the poses
the policy decides on equal a direct simulation of the robots at now + cmd_delay when odometry
arrives late with stamps (ages not whole control periods, irregular ticks, rate limits), and the
team core (lrcam.ros.team) feeds it: a stale robot is stopped, the others filtered on their
predicted poses."""

import dataclasses
import math

import numpy as np
import pytest

from lrcam.compensation import CAPACITY, HISTORY_S, CommandHistory, Stamps
from lrcam.config import SimConfig
from lrcam.control import ControlStep
from lrcam.latency import rate_limit
from lrcam.ros import kinematics
from lrcam.ros.team import TeamFilter

SIM = SimConfig()
V, W = SIM.profile.v_max, SIM.profile.w_max
LIMITED = dataclasses.replace(SIM, profile=dataclasses.replace(SIM.profile, accel_max=2.5,
                                                               alpha_max=10.0))


class Truth:
    """Robots driven by known commands: the command sent at ``sent[k]`` acts from sent[k] +
    delay until the next acts; over that span the robot drives one (v, w), its last one moved
    towards the command by the rate limits for the span's length; before the first, ``v0``.
    Poses at any time by fine midpoint integration (not the arc formula)."""

    def __init__(self, sim, start, v0, sent, commands, delay):
        self.start, self.v0 = np.asarray(start, float), np.asarray(v0, float)
        self.acts = np.asarray(sent, float) + delay
        self.vel = []
        vel = self.v0
        for k in range(len(self.acts) - 1):
            vel = np.asarray(rate_limit(sim.profile, vel.astype(np.float32),
                                        commands[k].astype(np.float32),
                                        self.acts[k + 1] - self.acts[k]), float)
            self.vel.append(vel)

    def velocity_at(self, t):
        k = int(np.searchsorted(self.acts, t, side="right")) - 1
        return self.v0 if k < 0 else self.vel[k]

    def pose(self, t, h=1e-3):
        """Poses [N, 3] at time t (integrated from time 0)."""
        p = self.start.copy()
        edges = np.concatenate([[0.0], self.acts[(self.acts > 0) & (self.acts < t)], [t]])
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            vel = self.velocity_at(0.5 * (a + b))
            steps = max(1, int(math.ceil((b - a) / h)))
            dt = (b - a) / steps
            for _ in range(steps):
                mid = p[:, 2] + 0.5 * vel[:, 1] * dt
                p[:, 0] += vel[:, 0] * dt * np.cos(mid)
                p[:, 1] += vel[:, 0] * dt * np.sin(mid)
                p[:, 2] += vel[:, 1] * dt
        p[:, 2] = np.angle(np.exp(1j * p[:, 2]))
        return p


@pytest.mark.parametrize(("sim", "delay"), [(SIM, 0.0), (LIMITED, 0.07)])
def test_predicted_poses_equal_a_direct_simulation_at_now_plus_cmd_delay(sim, delay):
    rng = np.random.default_rng(3)
    n, ticks = 3, 24
    sent = 0.2 + np.cumsum(rng.uniform(0.08, 0.12, ticks))  # irregular ticks
    commands = np.stack([np.stack([rng.uniform(0.0, V, n), rng.uniform(-W, W, n)], -1)
                         for _ in range(ticks)])
    start = np.array([[0.0, 0.0, 0.3], [2.0, 0.5, -2.0], [-1.0, 1.0, 3.0]])
    v0 = np.array([[0.1, 0.5], [0.2, -1.0], [0.0, 0.0]])
    truth = Truth(sim, start, v0, sent, commands, delay)
    step = ControlStep(sim, policy="none", num_robots=n, cmd_delay=delay)
    checked = 0
    for k, now in enumerate(sent):
        age = rng.uniform(0.05, 0.3, n)
        measured = np.stack([truth.pose(now - a)[i] for i, a in enumerate(age)])
        twist = np.stack([truth.velocity_at(now - a)[i] for i, a in enumerate(age)])
        cmd, _, _ = step(measured, commands[k], stamps=Stamps(now, age, twist))
        assert np.allclose(cmd, commands[k])  # policy none: sent as given, and recorded
        known = now - age >= sent[0] + delay  # the history reaches the stamp
        if k == 0 or known.all():  # before any command acts, the twist is the truth
            want = truth.pose(now + delay)
            err = np.linalg.norm(step.predicted[:, :2] - want[:, :2], axis=1)
            assert err.max() < 1e-4, (k, err)
            dth = np.angle(np.exp(1j * (step.predicted[:, 2] - want[:, 2])))
            assert np.abs(dth).max() < 1e-4
            checked += 1
    assert checked >= ticks - 5


def _same(a, b, tol=1e-6):
    dth = np.angle(np.exp(1j * (np.asarray(a)[:, 2] - np.asarray(b)[:, 2])))
    return np.allclose(np.asarray(a)[:, :2], np.asarray(b)[:, :2], atol=tol) and \
        np.abs(dth).max() < tol


def test_without_stamps_poses_are_used_as_measured_and_nothing_is_recorded():
    step = ControlStep(SIM, policy="none", num_robots=2, cmd_delay=0.1)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi]])
    step(poses, [[V, 0.0], [V, 0.0]])
    assert _same(step.predicted, poses) and not step.history.segments
    step(poses, [[V, 0.0], [V, 0.0]], stamps=Stamps(10.0, [0.2, 0.2]))  # no history, no twist
    assert _same(step.predicted, poses)
    # Stamped 10.05, before the first command acts (10.1): not reached, not moved.
    step(poses, [[V, 0.0], [V, 0.0]], stamps=Stamps(10.1, [0.05, 0.05]))
    assert _same(step.predicted, poses)
    # Stamped 10.15: the commands acting from 10.1 and 10.2, up to 10.3.
    step(poses, [[V, 0.0], [V, 0.0]], stamps=Stamps(10.2, [0.05, 0.05]))
    assert step.predicted[0, 0] == pytest.approx(V * 0.15, abs=1e-6)
    assert step.predicted[1, 0] == pytest.approx(1.0 - V * 0.15, abs=1e-6)


def test_the_history_is_bounded_and_a_clock_that_goes_back_restarts_it():
    h = CommandHistory(SIM.profile, 1)
    on = np.ones(1, bool)
    for k in range(200):
        h.plan(Stamps(0.01 * k, [0.0]), on)
        h.record(0.01 * k, [[V, 0.0]])
    assert len(h.segments) <= CAPACITY + 1
    h2 = CommandHistory(SIM.profile, 1)
    for k in range(60):
        h2.plan(Stamps(0.1 * k, [0.0]), on)
        h2.record(0.1 * k, [[V, 0.0]])
    assert h2.segments[0].start >= 5.9 - HISTORY_S - 0.1 - 1e-9
    plan = h2.plan(Stamps(1.0, [0.1], [[0.1, 0.0]]), on)  # back in time
    assert len(h2.segments) == 0 and float(plan.lead_t[0]) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="cmd_delay"):
        CommandHistory(SIM.profile, 1, cmd_delay=-0.1)
    with pytest.raises(ValueError, match="must be finite"):
        h2.plan(Stamps(2.0, [math.nan]), on)


def _odom(team, i, pose, stamp, twist=(0.0, 0.0)):
    x, y, th = pose
    assert team.set_odometry(i, x, y, kinematics.quaternion_from_yaw(th), stamp,
                             twist=twist) is None


def test_stale_robot_is_stopped_and_the_others_are_filtered_on_their_predicted_poses():
    """A head-on pair whose odometry is 0.25 s old (cmd_delay 0.125 s, ticks every 0.125 s:
    times exact in binary; the test's odometry stands still and reports no twist) and a third
    robot whose odometry stopped: once the node's history reaches the stamps (tick 3: stamp
    1.125 s, when the first command acted), the pair is predicted 2 V 0.375 s closer and
    overridden, where their delayed poses alone never are (hj-pairwise: 0.72 m apart is safe,
    0.555 m is not); the third gets zero, is said once and stands where last seen."""
    runs = {}
    for extrapolate in (True, False):
        team = TeamFilter(SIM, ["a", "b", "c"], "hj-pairwise", extrapolate=extrapolate,
                          cmd_delay=0.125, warn_period=10.0)
        _odom(team, 2, (5.0, 5.0, 0.0), 0.0)
        over, warned, seen = [], [], []
        for k in range(6):
            now = 1.0 + 0.125 * k
            for i, pose in enumerate([(-0.36, 0.0, 0.0), (0.36, 0.02, math.pi)]):
                _odom(team, i, pose, now - 0.25)
                team.set_default(i, V, 0.0, now)
            team.set_default(2, V, 0.0, now)
            res = team.tick(now)
            over.append(res.overriding[:2].copy())
            seen.append(res.poses.copy())
            warned += [w for w in res.warnings if w.startswith("c:")]
            assert np.all(res.commands[2] == 0) and "stale" in res.status[2]
            assert np.allclose(res.poses[2], (5.0, 5.0, 0.0))
        runs[extrapolate] = (np.array(over), warned, np.array(seen))
    over, warned, seen = runs[True]
    assert len(warned) == 1 and "odometry is stale" in warned[0]
    assert not over[:3].any() and over[3].all()
    assert seen[3, 0, 0] == pytest.approx(-0.36 + V * 0.375, abs=1e-5)  # 0.25 s + 0.125 s
    assert seen[3, 1, 0] == pytest.approx(0.36 - V * 0.375, abs=1e-5)
    assert not runs[False][0].any()  # on the delayed poses alone: never
