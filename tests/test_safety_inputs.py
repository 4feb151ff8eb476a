"""Nothing a user loads can silently switch the learned safety layer off: a training config with
a NaN, a boolean or an out-of-range number is refused naming the setting; a checkpoint whose
arrays are not finite float32, or whose declared sizes are impossible, is refused before any
network is built; a run whose loss or parameters turn non-finite stops and saves nothing of it
(issue 17, items 2 and 6)."""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest
from flax import serialization

from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.model import ModelConfig
from lrcam.training import checkpoint as ckpt
from lrcam.training.config import TrainConfig, config_from_dict
from lrcam.training.train import TrainingDiverged, train
from test_training import TINY


@pytest.mark.parametrize(("setting", "value", "message"), [
    ("entropy", math.nan, "entropy must be a finite number"),
    ("elbo_weight", math.nan, "elbo_weight must be a finite number"),
    ("kl_beta", math.inf, "kl_beta must be a finite number"),
    ("lr_actor", True, "lr_actor must be a positive number, got True"),
    ("lr_vae", math.nan, "lr_vae must be a positive number"),
    ("gamma", math.nan, "gamma must be a number in (0, 1]"),
    ("target_tau", 0.0, "target_tau must be a number in (0, 1]"),
    ("time_budget_min", -1.0, "time_budget_min must be >= 0"),
    ("epochs", True, "epochs must be an integer >= 1, got True"),
    ("seed", 1180591620717411303424, "seed must be an integer in [0, 4294967295]"),
    ("seed", -1, "seed must be an integer in [0, 4294967295]"),
    ("max_frozen", -3, "max_frozen must be an integer >= 0, got -3"),
    ("eval_every", -1, "eval_every must be an integer >= 0, got -1"),
    ("radius_range", [1.0, 2.0, 3.0], "radius_range must be two numbers"),
    ("radius_range", [math.nan, 1.7], "radius_range must be a number in (0, 100]"),
    ("stop_and_stay_prob", 1.5, "stop_and_stay_prob must be a number in [0, 1]"),
    ("rl_through_encoder", 1, "rl_through_encoder must be true or false"),
    ("agents", [2, True], "agents must be team sizes in [2, 64]"),
    ("model", {"hidden": -4}, "hidden must be an integer in [1, 4096], got -4"),
    ("model", {"mlp": "abc"}, "mlp must be a list"),
    ("model", {"latent": 1.5}, "latent must be an integer in"),
    ("observation", {"value_clip": math.nan}, "value_clip must be a positive number"),
])
def test_a_bad_training_setting_is_refused_naming_it(setting, value, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        config_from_dict({setting: value})


def test_the_defaults_and_every_shipped_config_still_load():
    from pathlib import Path

    from lrcam.training.config import load_config

    TrainConfig()
    configs = sorted((Path(__file__).parent.parent / "configs").glob("*.toml"))
    assert configs
    for path in configs:
        load_config(path)


def _policy_file(tmp_path, change):
    agent = ckpt.make_agent(TrainConfig())
    params = agent.nets.init(jax.random.key(3))
    path = tmp_path / f"{change}.msgpack"
    policy_ckpt.save_policy(path, agent, params, {"v_max": 0.22, "w_max": 2.84})
    state = serialization.msgpack_restore(path.read_bytes())
    kernel = np.array(state["params"]["actor"]["_MLP_0"]["Dense_0"]["kernel"])
    if change == "nan":
        kernel[0, 0] = np.nan
        state["params"]["actor"]["_MLP_0"]["Dense_0"]["kernel"] = kernel
    elif change == "int":
        state["params"]["actor"]["_MLP_0"]["Dense_0"]["kernel"] = kernel.astype(np.int32)
    elif change == "table":  # found by the fuzzer: it loaded, and the network failed later
        state["params"]["actor"]["_MLP_0"]["Dense_0"]["kernel"] = {"kernel": kernel}
    elif change == "no_params":
        del state["params"]
    elif change in ("hidden", "mlp"):
        model = json.loads(state["model"])
        model.update({"hidden": -1} if change == "hidden" else {"mlp": "abc"})
        state["model"] = json.dumps(model)
    elif change == "slots":
        state["slots"] = -3
    elif change == "profile":
        state["profile"] = json.dumps([0.22, 2.84])
    path.write_bytes(serialization.msgpack_serialize(state))
    return path


@pytest.mark.parametrize(("change", "message"), [
    ("nan", "actor.*holds NaN or infinity"),
    ("int", "actor.*is int32, the model needs float32"),
    ("table", r"do not match the model \(unexpected \['actor'\].*\['kernel'\]\['kernel'\]\)"),
    ("no_params", "parameters are missing"),
    ("hidden", "settings are broken.*hidden must be an integer in"),
    ("mlp", "settings are broken.*mlp must be a list"),
    ("slots", r"settings are broken.*slots must be an integer in \[1, 64\], got -3"),
    ("profile", "profile must be a map"),
])
def test_a_broken_policy_checkpoint_is_refused_naming_the_file(tmp_path, change, message):
    path = _policy_file(tmp_path, change)
    with pytest.raises(policy_ckpt.CheckpointError, match=message) as err:
        policy_ckpt.load_policy_checkpoint(path)
    assert path.name in str(err.value) and len(str(err.value).splitlines()) == 1


def test_a_diverging_run_stops_on_its_first_step_and_saves_nothing_of_it(tmp_path):
    # test_training's tiny run (the same compiled programs: the suite's shared compilation
    # cache loads them when that file ran first), from its first iteration on.
    cfg = dataclasses.replace(TINY, iterations=3, checkpoint_every=1, heatup_iterations=0)
    agent = ckpt.make_agent(cfg)
    params = agent.nets.init(jax.random.key(0))
    poisoned = {**params, "actor": jax.tree_util.tree_map(lambda x: x * np.nan, params["actor"])}
    run = tmp_path / "run"
    with pytest.raises(TrainingDiverged, match="stopped at iteration 1: .*not finite.*nothing"):
        train(cfg, run, progress=False, init_params=poisoned)
    assert not (run / "checkpoint.msgpack").exists()
    assert not (run / "policy.msgpack").exists()
    metrics = run / "metrics.jsonl"
    assert not metrics.exists() or metrics.read_text() == ""
    # (That a healthy run of a config trains and keeps its checkpoints is
    # tests/test_training.py::test_an_interrupted_run_resumes_to_the_same_parameters.)


# ----------------------------------------------------------------------------------------------
# Malformed files are one line naming the file and the bad value, exit code 2 (item 6)


def _cli_error(capsys, argv):
    from lrcam.cli import main

    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize(("kind", "body", "message"), [
    ("scene", "robot = [1, 2]\n", "robot 0 must be a [[robot]] table, got 1"),
    ("scene", "[[robot]]\nstart = [true, 0, 0]\ngoal = [1, 0]\n",
     "robot 0: start must be a list of 3 finite numbers, got [True, 0, 0]"),
    ("scene", "time_limit = true\n[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\n",
     "time_limit must be a positive number of seconds, got True"),
    ("profile", "profile = 3\n", "profile must be a [profile] table, got 3"),
    ("profile", "v_max = true\nw_max = 2.0\n", "v_max must be a number in [0.01, 5], got True"),
    ("profile", "v_max = 0.2\nw_max = 2.0\nradius = false\n", "radius must be a positive number"),
    ("profile", "v_max = 0.2\nw_max = 2.0\nname = 5\n", "name must be text, got 5"),
    ("profile", "x = 1\n[profile]\nv_max = 0.2\nw_max = 2.0\n", "keys beside its [profile]"),
])
def test_a_malformed_scene_or_profile_file_is_one_line_naming_it(tmp_path, capsys, kind, body,
                                                                  message):
    path = tmp_path / f"bad_{kind}.toml"
    path.write_text(body)
    args = (["--scenario", "custom", "--scenario-file", str(path)] if kind == "scene"
            else ["--profile", str(path)])
    err = _cli_error(capsys, ["simulate", *args])
    assert path.name in err and message in err


@pytest.mark.parametrize(("body", "message"), [
    ("[model]\nhidden = -4\n", "cfg.toml [model]: hidden must be an integer in [1, 4096], got -4"),
    ("model = 3\n", "cfg.toml [model] must be a table of settings, got 3"),
    ("max_frozen = -3\n", "cfg.toml: max_frozen must be an integer >= 0, got -3"),
    ("max_frozen = true\n", "cfg.toml: max_frozen must be an integer >= 0, got True"),
    ("radius_range = [1.0, 2.0, 3.0]\n", "cfg.toml: radius_range must be two numbers"),
    ("time_budget_min = -1\n", "cfg.toml: time_budget_min must be >= 0, got -1"),
    ("[observation]\nvalue_clip = true\n", "cfg.toml [observation]: value_clip must be a positive"),
])
def test_a_malformed_training_config_is_one_line_naming_the_file(tmp_path, capsys, body, message):
    path = tmp_path / "cfg.toml"
    path.write_text(body)
    err = _cli_error(capsys, ["train", "--config", str(path), "--out", str(tmp_path / "run")])
    assert message in err
    assert not (tmp_path / "run").exists()  # nothing trained, nothing claimed


def _saved_run(folder, cfg):
    """A run folder holding a train checkpoint of ``cfg`` at iteration 0 (no training)."""
    from lrcam.training.ppo import make_optimizer
    from lrcam.training.train import config_toml

    agent = ckpt.make_agent(cfg)
    params = agent.nets.init(jax.random.key(0))
    folder.mkdir()
    (folder / "config.toml").write_text(config_toml(cfg))
    ckpt.save_train(folder / "checkpoint.msgpack", cfg, params, make_optimizer(cfg).init(params),
                    jax.random.key(1), {"iteration": 0, "agent_steps": 0, "wall_s": 0.0,
                                        "best_score": -math.inf}, {"v_max": 0.22, "w_max": 2.84})
    return folder


# The default network (so its initialisation is compiled once for this module); never trained.
SMALL = TrainConfig(iterations=2, gamma=0.95)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    return _saved_run(tmp_path_factory.mktemp("resume") / "run", SMALL)


@pytest.mark.parametrize(("rows", "message"), [
    ('{"iteration": 1, "agent_steps": 10}\n{"iteration": 2}\n',
     "line 2 has no agent_steps: '{\"iteration\": 2}'"),
    ('{"iteration": 1, "agent_steps": true}\n', "line 1: agent_steps must be a number, got True"),
    ('[1, 2]\n{"iteration": 1, "agent_steps": 10}\n', "line 1 is not a JSON object: '[1, 2]'"),
    ('{"iteration": 1, "agent_ste\n{"iteration": 2, "agent_steps": 10}\n', "line 1 is not JSON"),
])
def test_broken_metrics_rows_are_one_line_in_plot_training(tmp_path, capsys, rows, message):
    (tmp_path / "metrics.jsonl").write_text(rows)
    err = _cli_error(capsys, ["plot", "training", str(tmp_path)])
    assert "metrics.jsonl" in err and message in err
    assert not (tmp_path / "training.png").exists()


def test_a_metrics_log_cut_by_an_interruption_still_plots(tmp_path, capsys):
    from lrcam.cli import main

    (tmp_path / "metrics.jsonl").write_text(
        '{"iteration": 1, "agent_steps": 10, "train_success": 0.5}\n'
        '{"iteration": 2, "agent_steps": 20, "train_success": 0.7}\n{"iteration": 3, "ag')
    assert main(["plot", "training", str(tmp_path)]) == 0
    assert (tmp_path / "training.png").stat().st_size > 0


def test_a_non_object_metrics_line_on_resume_is_one_line(saved_run, capsys):
    metrics = saved_run / "metrics.jsonl"
    metrics.write_text('"iteration"\n')
    try:
        err = _cli_error(capsys, ["train", "--resume", "--out", str(saved_run), "--quiet"])
    finally:
        metrics.unlink()
    assert "metrics.jsonl" in err and "line 1 is not a JSON object: '\"iteration\"'" in err


# ----------------------------------------------------------------------------------------------
# A resume goes on with the run's own config


def test_a_resume_uses_the_runs_own_config_and_refuses_another(saved_run, tmp_path, capsys):
    from lrcam.training.train import config_toml, resume_config

    assert resume_config(saved_run) == SMALL  # from the checkpoint
    # A config that changes only how long the run goes is taken; any other change is refused.
    longer = dataclasses.replace(SMALL, iterations=9, time_budget_min=5.0)
    assert resume_config(saved_run, longer) == longer
    with pytest.raises(ValueError, match=r"differs from the run's own config \(.*checkpoint"
                       r"\.msgpack'\) in gamma, model; a resumed run keeps its config"):
        resume_config(saved_run, dataclasses.replace(SMALL, gamma=0.9, model=ModelConfig(8)))
    # A run stopped before its first checkpoint: its config.toml.
    early = tmp_path / "early"
    early.mkdir()
    (early / "config.toml").write_text(config_toml(SMALL))
    assert resume_config(early) == SMALL
    # Through the CLI: a different --config is one line naming the setting; no run, one line.
    other = tmp_path / "other.toml"
    other.write_text("gamma = 0.9\n")
    err = _cli_error(capsys, ["train", "--resume", "--out", str(saved_run), "--config",
                              str(other)])
    assert "--config" in err and "other.toml" in err and "config ('" in err
    assert err.endswith("in gamma; a resumed run keeps its config (only iterations and "
                        "time_budget_min may change)")
    err = _cli_error(capsys, ["train", "--resume", "--out", str(tmp_path / "none")])
    assert "holds no run" in err and not (tmp_path / "none").exists()


def test_a_boolean_is_never_a_number_in_the_ros_settings():
    from lrcam.ros import settings as S

    numeric = (S.read_positive, S.read_non_negative, S.number, S.optional_positive,
               S.odom_timeout)
    policy_numeric = {"eps", "tau", "top_k", "horizon", "gate", "circle_turns"}
    assert policy_numeric <= {o.name for o in S.POLICY}
    checked = 0
    for table in (S.TEAM, S.GOALS, S.SIM):
        for opt in (o for o in table if o.parse in numeric or o.name in policy_numeric):
            with pytest.raises(ValueError, match=rf"^ROS parameter ~{opt.name}: expected an? .*"
                                                 "got True$"):
                S.resolve(table, {}, lambda name, o=opt: True if name == o.name else S.MISSING)
            checked += 1
    assert checked >= 15
    for table, name, value in ((S.SIM, "poses", {"tb3_0": [True, 0, 0]}),
                               (S.GOALS, "goals", {"tb3_0": [[1.0, False]]})):
        with pytest.raises(ValueError, match=f"~{name}: expected a number, got (True|False)"):
            S.resolve(table, {}, lambda n, k=name, v=value: v if n == k else S.MISSING)
