"""Every shipped LR-CAM policy is a safety layer at every team size it claims, from a single pair
up: difficult N = 2 .. (slots + 1), and two robots crossing at 90 degrees (issue 11: the first
shipped policies never took over with one neighbour, and a head-on pair collided).

All cells of one policy run as one padded batch (absent robots are parked far away and masked
out of every frame, so each episode plays exactly as it would alone): one compilation each."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import FIXTURES
from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import run_policy
from lrcam.io import data_path
from lrcam.learned.agent import max_team_size
from lrcam.learned.checkpoint import load_policy_checkpoint
from lrcam.metrics import summarise
from lrcam.policies import make_policy
from lrcam.policies.lrcam import shipped_checkpoint
from lrcam.scenarios import pad_spec

SIM = SimConfig()
EPISODES = 32
SEED = 0


def _cells(max_n: int) -> list[tuple[str, scenarios.ScenarioConfig]]:
    cells: list[tuple[str, scenarios.ScenarioConfig]] = [
        (f"difficult N={n}", scenarios.make_config("difficult", num_agents=n))
        for n in range(2, max_n + 1)]
    cells.append(("crossing 90 deg", scenarios.make_config("crossing", angle_deg=90.0)))
    return cells


def _run_cells(policy, max_n: int) -> dict[str, tuple[float, float]]:
    """(success, collision rate) per cell, all cells in one batch padded to ``max_n`` robots."""
    cells = _cells(max_n)
    specs = [pad_spec(scenarios.sample(jax.random.fold_in(jax.random.key(SEED), k), cfg, SIM,
                                       EPISODES), max_n)
             for k, (_, cfg) in enumerate(cells)]
    spec = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *specs)
    state, _ = run_policy(policy, SIM, spec, jax.random.key(SEED + 1))
    out = {}
    for k, (name, _) in enumerate(cells):
        rows = np.zeros((spec.num_envs, 1), bool)
        rows[k * EPISODES:(k + 1) * EPISODES] = True
        mask = np.broadcast_to(rows, (spec.num_envs, max_n))
        s = summarise(spec, state, mask)
        out[name] = (s.success_rate, s.collision_rate)
    return out


# The default (trained behind the shield) never collides here, but two robots of a circle of
# 3 could lock side by side until the time limit (docs/results/lrcam-history.md, "Training
# behind the shield":
# v1 scored 0.994 on the scoreboard's circle of 3, v3 0.999; behind the shield's stop, 1.000),
# so its success floor is 0.98.
@pytest.mark.optimized  # runs longer than it compiles (tests/conftest.py)
@pytest.mark.parametrize("checkpoint,floor", [
    (None, 0.98), (FIXTURES / "lrcam_burger_circle.msgpack", 0.99),
    (data_path("lrcam_burger_paper.msgpack"), 0.99)],
    ids=["default", "circle", "paper"])
def test_shipped_policy_avoids_at_every_team_size_from_a_pair(checkpoint, floor):
    path = shipped_checkpoint() if checkpoint is None else checkpoint
    policy = make_policy("lrcam", SIM, checkpoint=str(path))
    max_n = max_team_size(load_policy_checkpoint(path)[0])
    assert max_n >= 6
    results = _run_cells(policy, max_n)
    failing = {k: v for k, v in results.items() if v[0] < floor or v[1] > 1 - 0.99}
    assert not failing, f"success below {floor} or collisions (success, collisions): {failing}"


def test_the_crossing_is_a_real_conflict_without_a_safety_layer():
    results = _run_cells(make_policy("none", SIM), 2)
    assert results["difficult N=2"][1] == 1.0
    assert results["crossing 90 deg"][1] >= 0.9
