"""Training for another robot (issue 36): the ``profile`` setting, ``lrcam train --profile`` and
``lrcam adapt --profile``, the robot a checkpoint records, resuming on it only, and the refusal of
a checkpoint on another robot that names the commands to run.

The robot of the training runs here is a small profile file of its own (0.2 m/s, 2 rad/s); its
HJ table is solved on a 21^3 grid (seconds) into a private cache instead of the 101^3 one that
training loads (minutes): what is tested is which robot a run trains on and records, not the
table's resolution. Those runs are each a process of their own (tests/coarse_lrcam.py)."""

import dataclasses
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from lrcam import reachability as R
from lrcam.cli import build_parser, main
from lrcam.config import PROFILES
from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.model import ModelConfig
from lrcam.policies.lrcam import shipped_checkpoint
from lrcam.training import checkpoint as train_ckpt
from lrcam.training.config import TrainConfig, load_config
from lrcam.training.train import config_toml, init_params_from

ROOT = Path(__file__).resolve().parents[1]
# The small network and batch shapes of tests/test_training.py (shared compilations).
TINY = TrainConfig(
    agents=(3,), scenarios=("difficult",), envs_per_task=8, minibatches=2, steps=32,
    iterations=2, eval_every=0, eval_trials=4, checkpoint_every=1, heatup_iterations=1,
    model=ModelConfig(hidden=16, latent=8, mlp=(32, 32)),
)
ROBOT = 'name = "slowbot"\nv_max = 0.2\nw_max = 2.0\nradius = 0.105\n'


# The long runs of this file, one after the other in one fresh process (tests/coarse_lrcam.py):
# train two iterations, resume to a third, evaluate the policy on its robot, adapt the shipped
# policy to the robot. Each step's exit code and output go to steps.json.
STEPS = """
import contextlib, io, json, sys
from lrcam.cli import main
from lrcam.policies.lrcam import shipped_checkpoint
from lrcam.training.adapt import adapt
folder, robot, config = sys.argv[1:4]
steps = {}
def step(name, argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        steps[name] = [main(argv), out.getvalue(), err.getvalue()]
step("train", ["train", "--profile", robot, "--config", config, "--out", folder + "/run",
               "--quiet"])
step("resume", ["train", "--resume", "--out", folder + "/run", "--iterations", "3", "--quiet"])
step("evaluate", ["evaluate", "--policy", "lrcam", "--checkpoint", folder + "/run/policy.msgpack",
                  "--profile", robot, "--agents", "3", "--trials", "2", "--repeats", "1",
                  "--quiet"])
adapt(shipped_checkpoint(), "difficult", 2, 1, folder + "/adapted.msgpack", progress=False,
      profile=robot, overrides={"envs_per_task": 8, "minibatches": 2, "eval_every": 0})
with open(folder + "/steps.json", "w") as fh:
    json.dump(steps, fh)
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The folder of :data:`STEPS`' runs and its steps.json, on slowbot.toml."""
    folder = tmp_path_factory.mktemp("profile-run")
    (folder / "slowbot.toml").write_text(ROBOT)
    (folder / "tiny.toml").write_text(config_toml(TINY))  # profile = "burger": --profile wins
    done = subprocess.run([sys.executable, str(ROOT / "tests" / "coarse_lrcam.py"), "-c", STEPS,
                           str(folder), str(folder / "slowbot.toml"), str(folder / "tiny.toml")],
                          capture_output=True, text=True, cwd=ROOT,
                          env=dict(os.environ, LRCAM_CACHE_DIR=str(folder / "cache")))
    assert done.returncode == 0, done.stderr
    steps = json.loads((folder / "steps.json").read_text())
    for name, (code, _, err) in steps.items():
        assert code == 0, f"{name}: {err}"
    return folder, steps


@pytest.fixture(scope="module")
def run(runs):
    """The training run's folder and its robot's profile file."""
    folder, _ = runs
    return folder / "run", folder / "slowbot.toml"


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_the_profile_setting_loads_and_refuses_a_bad_value(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "slowbot.toml").write_text(ROBOT)
    cfg = tmp_path / "c.toml"
    cfg.write_text('profile = "waffle_pi"\n')
    waffle = load_config(cfg)
    assert waffle.profile == "waffle_pi" and waffle.robot == PROFILES["waffle_pi"]
    assert waffle.sim_config().danger_radius == pytest.approx(0.53)  # the robot's own d
    assert TrainConfig().profile == "burger" and TrainConfig().sim_config().danger_radius == 0.3
    # A profile file by a relative path is kept absolute (a resumed run finds it anywhere), and
    # the logged config.toml reads back to the same config.
    cfg.write_text('profile = "slowbot.toml"\n')
    own = load_config(cfg)
    assert own.profile == str(tmp_path / "slowbot.toml") and own.robot.v_max == 0.2
    (tmp_path / "logged.toml").write_text(config_toml(own))
    assert load_config(tmp_path / "logged.toml") == own
    for value, named in (('"bogus"', "'bogus'"), ("3", "got 3"), ('""', "got ''"),
                         ('"missing.toml"', "'missing.toml'")):
        cfg.write_text(f"profile = {value}\n")
        with pytest.raises(ValueError) as err:
            load_config(cfg)
        message = str(err.value)
        assert message.startswith("c.toml: ") and named in message, message
        assert "\n" not in message


def test_train_and_adapt_refuse_a_bogus_profile_in_one_line(tmp_path, capsys):
    for cmd in (["train", "--profile", "bogus", "--out", str(tmp_path / "r")],
                ["adapt", "--profile", "bogus", "--out", str(tmp_path / "p.msgpack")]):
        assert main(cmd) == 2
        err = one_line_error(capsys)
        assert "--profile: unknown robot profile 'bogus'" in err
    assert not list(tmp_path.iterdir())  # refused before any work


def test_a_run_records_its_robot_and_resumes_on_it_only(runs, run, tmp_path, capsys):
    folder, robot = run
    cfg = train_ckpt.read_config(folder / "checkpoint.msgpack")
    assert cfg.profile == str(robot)
    assert 'profile = "' + str(robot) + '"' in (folder / "config.toml").read_text()
    for name in ("checkpoint.msgpack", "policy.msgpack"):
        recorded = policy_ckpt.load_policy_checkpoint(folder / name)[2]["profile"]
        assert recorded["name"] == "slowbot"
        assert (recorded["v_max"], recorded["w_max"]) == (0.2, 2.0)
        assert recorded["danger_radius"] == pytest.approx(0.105 * 2 + 0.09)
    # Another robot on resume: refused, by --profile and by an edited profile file.
    assert main(["train", "--resume", "--out", str(folder), "--profile", "burger"]) == 2
    err = one_line_error(capsys)
    assert "trains for profile" in err and "not 'burger'" in err
    edited = tmp_path / "robot.toml"
    edited.write_text(ROBOT.replace("w_max = 2.0", "w_max = 1.5"))
    saved = robot.read_text()
    robot.write_text(edited.read_text())

    def no_solve(*args, **kw):
        raise AssertionError("the edited robot's table was loaded before the refusal")

    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(R, "load_table", no_solve)  # refused before minutes of solving
            assert main(["train", "--resume", "--out", str(folder), "--iterations", "4",
                         "--quiet"]) == 2
    finally:
        robot.write_text(saved)
    err = one_line_error(capsys)
    assert "was trained for slowbot (v_max=0.2, w_max=2.0" in err and "w_max=1.5" in err
    # Its own robot: it went on from the checkpoint (STEPS).
    assert json.loads(runs[1]["resume"][1].splitlines()[0])["iteration"] == 3


def test_evaluation_takes_the_checkpoint_on_its_robot_and_refuses_it_on_another(runs, run,
                                                                                  capsys):
    folder, _ = run
    policy = str(folder / "policy.msgpack")
    assert runs[1]["evaluate"][0] == 0  # on its own robot (STEPS)
    assert main(["evaluate", "--policy", "lrcam", "--checkpoint", policy, "--agents", "3",
                 "--trials", "2", "--repeats", "1", "--quiet", "--profile", "burger"]) == 2
    err = one_line_error(capsys)
    assert policy in err and "was trained for" in err and "take policy hj-pairwise" in err


def test_the_evaluate_refusal_names_the_commands_to_run(run, capsys):
    folder, _ = run
    policy = str(folder / "policy.msgpack")
    assert main(["evaluate", "--policy", "lrcam", "--checkpoint", policy, "--agents", "3",
                 "--trials", "2", "--repeats", "1", "--quiet"]) == 2
    err = one_line_error(capsys)
    assert (f"`lrcam train --profile burger --config configs/waffle_pi_adapt.toml --init "
            f"{policy} --out runs/burger`") in err


def test_the_refusal_names_commands_that_run_as_given(monkeypatch):
    """The shipped policy on waffle_pi: the message names both robots and commands whose flags
    parse, whose config is the shipped one for waffle_pi and whose --init fits it."""
    shipped = shipped_checkpoint()
    recorded = policy_ckpt.load_policy_checkpoint(shipped)[2]["profile"]
    policy_ckpt.check_trained_for(shipped, recorded, PROFILES["burger"])  # its own: accepted
    with pytest.raises(ValueError) as err:
        policy_ckpt.check_trained_for(shipped, recorded, PROFILES["waffle_pi"])
    message = str(err.value)
    assert "\n" not in message
    assert (f"checkpoint {str(shipped)!r} was trained for burger (v_max=0.22, w_max=2.84), not "
            "profile waffle_pi (v_max=0.26, w_max=1.82)") in message
    commands = message.split("`")[1::2]
    assert commands == [
        f"lrcam train --profile waffle_pi --config configs/waffle_pi_adapt.toml --init "
        f"{shipped} --out runs/waffle_pi",
        "--checkpoint runs/waffle_pi/best.msgpack"]
    monkeypatch.chdir(ROOT)  # the commands are given from the source checkout
    parser = build_parser()
    train = parser.parse_args(shlex.split(commands[0])[1:])
    assert (train.profile, train.init, train.out) == ("waffle_pi", str(shipped), "runs/waffle_pi")
    parser.parse_args(["evaluate", "--profile", "waffle_pi", *shlex.split(commands[1])])
    cfg = load_config(train.config)
    assert cfg.profile == "waffle_pi" and cfg.eval_every > 0  # so best.msgpack is written
    init_params_from(train.init, cfg)  # the shipped policy's settings fit the config
    # A robot of one's own is named by the profile file to write for it.
    custom = dataclasses.replace(PROFILES["burger"], name="fast", v_max=0.3)
    with pytest.raises(ValueError, match=r"--profile PROFILE.toml \(a profile file with "
                       r"v_max = 0.3, w_max = 2.84, radius = 0.105\).* --out runs/fast`"):
        policy_ckpt.check_trained_for(shipped, recorded, custom)


def test_adapt_trains_the_shipped_policy_on_another_robot(runs, capsys):
    """`lrcam adapt --profile`: from the shipped burger weights, on the other robot's dynamics
    and table; the adapted policy records that robot, and a checkpoint of a robot that is not
    built in needs --profile."""
    out = runs[0] / "adapted.msgpack"  # STEPS
    _, start, _ = policy_ckpt.load_policy_checkpoint(shipped_checkpoint())
    agent, adapted, meta = policy_ckpt.load_policy_checkpoint(out)
    assert (meta["profile"]["name"], meta["profile"]["v_max"]) == ("slowbot", 0.2)
    # One update away from the burger weights, nowhere near a fresh initialisation.
    fresh = agent.nets.init(jax.random.key(0))

    def distance(a, b):
        return sum(float(np.abs(np.asarray(x) - np.asarray(y)).sum()) for x, y in zip(
            jax.tree_util.tree_leaves(a["actor"]), jax.tree_util.tree_leaves(b["actor"]),
            strict=True))

    assert 0 < distance(adapted, start) < 0.05 * distance(fresh, start)
    assert main(["adapt", "--checkpoint", str(out), "--agents", "2", "--iterations", "1",
                 "--out", str(runs[0] / "again.msgpack"), "--quiet"]) == 2
    assert "not a built-in profile: give the robot to adapt it to with --profile" in \
        one_line_error(capsys)
