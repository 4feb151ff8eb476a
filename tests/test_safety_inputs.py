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
    cfg = TrainConfig(agents=(3,), scenarios=("difficult",), envs_per_task=4, minibatches=2,
                      steps=8, epochs=1, iterations=3, eval_every=100, eval_trials=2,
                      checkpoint_every=1, heatup_iterations=0, model=ModelConfig(hidden=16,
                      latent=4, mlp=(16,)))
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
    # A healthy run of the same config trains and keeps its checkpoint.
    done = train(dataclasses.replace(cfg, iterations=1), tmp_path / "ok", progress=False)
    assert done["iteration"] == 1 and (tmp_path / "ok" / "checkpoint.msgpack").exists()
