"""The shipped default is a safety layer off the circle too: on a small fixed set of random,
moderate and mixed-team episodes it beats `none` and meets a floor (its 100 x 5 figures:
docs/results/scoreboard/, random sparse N = 8 0.999, moderate N = 4 1.000, mixed K = 3
0.969)."""

import pytest

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.policies import make_policy

SIM = SimConfig()
CELLS = [
    ("random", {"num_agents": 8, "preset": "sparse"}, 0.95),
    ("moderate", {"num_agents": 4}, 0.95),
    ("difficult", {"num_agents": 6, "num_filtered": 3, "filtered_random": True}, 0.9),
]


@pytest.mark.parametrize("scenario,options,floor", CELLS, ids=["random", "moderate", "mixed"])
def test_the_default_beats_none_and_meets_a_floor_off_the_circle(scenario, options, floor):
    cfg = scenarios.make_config(scenario, **options)
    rates = {}
    for name in ("none", "lrcam"):
        r = evaluate(make_policy(name, SIM), scenario, cfg, SIM, trials=16, repeats=1, seed=3,
                     progress=False)
        rates[name] = (r.layer_stat("success_rate")["mean"],
                       r.layer_stat("collision_rate")["mean"])
    (s_none, _), (s, collided) = rates["none"], rates["lrcam"]
    assert s >= floor and collided <= 1 - floor, rates
    assert s - s_none >= 0.2, rates  # none collides in every one of these scenes
