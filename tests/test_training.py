"""Training end to end on a tiny configuration: resume equivalence, atomic checkpoints, broken
or mismatched checkpoints reported as such, the CLI around it, and the team-size groups against
the layout padded to the largest team (that one in test_training_groups.py)."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from flax import serialization

from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.model import ModelConfig
from lrcam.training.config import TrainConfig
from lrcam.training.loop import sample_tasks, tasks_of
from lrcam.training.train import train

# A small network and the batch shapes of the short training run below: the update and rollout
# programs do not depend on the scene, the seed or the run's length, so the runs of this file
# share their compilations (most of a tiny run's time) through the suite's compilation cache.
SMALL = ModelConfig(hidden=16, latent=8, mlp=(32, 32))
TINY = TrainConfig(
    agents=(3,), scenarios=("difficult",), envs_per_task=8, minibatches=2, steps=32,
    iterations=4, eval_every=0, eval_trials=4, checkpoint_every=2, heatup_iterations=1,
    model=SMALL,
)  # no validation: the short training run below validates and keeps its best


def leaves(params):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(params)]


def test_an_interrupted_run_resumes_to_the_same_parameters(tmp_path, capsys):
    straight = train(TINY, tmp_path / "a", progress=False)
    first = train(dataclasses.replace(TINY, iterations=2), tmp_path / "b", progress=False)
    assert first["iteration"] == 2
    # `lrcam train --resume` without --config goes on with the run's own config (the defaults
    # would differ from TINY and be refused), extended by --iterations.
    capsys.readouterr()
    assert main(["train", "--resume", "--out", str(tmp_path / "b"), "--iterations", "4",
                 "--quiet"]) == 0
    printed = capsys.readouterr().out.splitlines()
    resumed = json.loads(printed[0])
    # TINY does not validate: no best to report (its -inf score would not be JSON), none written.
    assert not [k for k in resumed if k.startswith("best")] and "Infinity" not in printed[0]
    assert "best.msgpack" not in printed[1]
    assert resumed["iteration"] == straight["iteration"] == 4
    assert resumed["agent_steps"] == straight["agent_steps"]
    _, pa, _ = policy_ckpt.load_policy_checkpoint(tmp_path / "a" / "policy.msgpack")
    _, pb, _ = policy_ckpt.load_policy_checkpoint(tmp_path / "b" / "policy.msgpack")
    for x, y in zip(leaves(pa), leaves(pb), strict=True):
        assert np.allclose(x, y, atol=1e-6)
    # One metrics line per iteration, none duplicated by the resume.
    its = [json.loads(line)["iteration"]
           for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert its == [1, 2, 3, 4]
    # Atomic writes leave no temporary files behind.
    assert not [p for p in (tmp_path / "b").iterdir() if p.name.startswith(".")]


def test_resume_refuses_another_config_and_a_broken_checkpoint(tmp_path):
    run = tmp_path / "r"
    train(dataclasses.replace(TINY, iterations=1), run, progress=False)
    with pytest.raises(ValueError, match="differs in gamma"):
        train(dataclasses.replace(TINY, gamma=0.9), run, progress=False, resume=True)
    with pytest.raises(ValueError, match="already holds a run"):
        train(TINY, run, progress=False)
    data = (run / "checkpoint.msgpack").read_bytes()
    # A checkpoint whose rollout state has the old layout (one carry, every task padded to the
    # largest team) is refused, saying why.
    state = serialization.msgpack_restore(data)
    state["carry"] = state["carry"]["0"]
    (run / "checkpoint.msgpack").write_bytes(serialization.msgpack_serialize(state))
    with pytest.raises(policy_ckpt.CheckpointError, match="old layout"):
        train(TINY, run, progress=False, resume=True)
    (run / "checkpoint.msgpack").write_bytes(data[:100])
    with pytest.raises(policy_ckpt.CheckpointError, match="corrupt"):
        train(TINY, run, progress=False, resume=True)


def test_train_cli_bad_config_and_plot(tmp_path, capsys):
    bad = tmp_path / "c.toml"
    bad.write_text("learning_rate = 3\n")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "unknown setting(s) ['learning_rate']" in capsys.readouterr().err
    assert main(["plot", "training", str(tmp_path)]) == 2
    assert "has no metrics.jsonl" in capsys.readouterr().err
    broken = tmp_path / "broken.msgpack"
    broken.write_bytes(b"\x00\x01garbage")
    assert main(["evaluate", "--policy", "lrcam", "--checkpoint", str(broken), "--agents", "3",
                 "--trials", "2", "--repeats", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "broken.msgpack" in err and len(err.strip().splitlines()) == 1


def test_a_short_training_run_on_three_robots_raises_the_success_rate(tmp_path):
    """20 iterations of a small network on the moderate scenario with N = 3 (~0.2 M robot-steps)
    against its own initialisation, on fixed episodes. The bare network is scored
    (``gate = inf``): an untrained actor overrides at random, circles and times out; the
    -5 charge for needless overrides teaches it to leave robots on their way first."""
    import math

    from lrcam import scenarios
    from lrcam.config import SimConfig
    from lrcam.evaluation import evaluate
    from lrcam.policies.lrcam import from_network
    from lrcam.policy_options import LrcamOptions

    sim = SimConfig()
    cfg = dataclasses.replace(TINY, scenarios=("moderate",), iterations=20,
                              heatup_iterations=0, eval_every=20, checkpoint_every=20, seed=1)
    result = train(cfg, tmp_path / "run", sim=sim, progress=False)
    agent, trained, _ = policy_ckpt.load_policy_checkpoint(tmp_path / "run" / "policy.msgpack")
    # Validated at iteration 20 (the last): the record and best.msgpack carry the same score.
    _, _, best = policy_ckpt.load_policy_checkpoint(tmp_path / "run" / "best.msgpack")
    assert best["info"]["iteration"] == result["best_iteration"] == 20
    assert best["info"]["val_score"] == result["val_score"] == result["best_score"]
    _, k_init = jax.random.split(jax.random.key(cfg.seed))  # the run's own initialisation
    untrained = agent.nets.init(k_init)
    episodes = scenarios.make_config("moderate", num_agents=3)

    def success(params):
        policy = from_network(agent, params, sim, LrcamOptions(gate=math.inf).resolve({}))
        r = evaluate(policy, "moderate", episodes, sim, trials=64, repeats=1, seed=123,
                     progress=False)
        return r.stat("success_rate")["mean"]

    before, after = success(untrained), success(trained)
    assert after >= before + 0.2, (before, after)

def test_pairs_train_on_crossings_at_every_angle_of_the_range():
    cfg = dataclasses.replace(TINY, agents=(2, 3), scenarios=("difficult", "crossing"),
                              envs_per_task=64, crossing_angle_range=(40.0, 170.0))
    tasks = tasks_of(cfg)
    assert [(t.scenario, t.agents) for t in tasks] == [("difficult", 2), ("difficult", 3),
                                                       ("crossing", 2)]
    pairs, _ = sample_tasks(cfg, SimConfig(), tasks, np.random.default_rng(0), jax.random.key(0))
    crossing = np.asarray(pairs.goal - pairs.start[..., :2])[64:]  # the group's second task
    heading = np.arctan2(crossing[..., 1], crossing[..., 0])
    angle = np.degrees(np.abs(np.remainder(heading[:, 1] - heading[:, 0] + np.pi, 2 * np.pi)
                              - np.pi))
    assert angle.min() >= 40 - 1e-3 and angle.max() <= 170 + 1e-3
    assert angle.min() < 60 and angle.max() > 150
    with pytest.raises(ValueError, match="crossing_angle_range"):
        TrainConfig(crossing_angle_range=(0.0, 90.0))
    with pytest.raises(ValueError, match="agents must include 2"):
        TrainConfig(agents=(3, 4), scenarios=("crossing",))
