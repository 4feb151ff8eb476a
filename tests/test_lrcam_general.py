"""The shipped default is a safety layer off the circle too: on a small fixed set of random,
moderate and mixed-team episodes it beats `none` and meets a floor (its 100 x 5 figures:
docs/results/scoreboard/)."""

import pytest

from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.policies import make_policy

SIM = SimConfig()
CELLS = [
    ("random", {"num_agents": 8, "preset": "sparse"}, 0.95),
    ("moderate", {"num_agents": 4}, 0.95),
]


@pytest.mark.parametrize("scenario,options,floor", CELLS, ids=["random", "moderate"])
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


def test_the_shields_stop_keeps_a_robot_clear_of_five_that_do_not_cooperate():
    """The mixed-team cell: K = 1 on the circle of 6, the five others drive through the centre
    (`none`: the filtered robot always collides). The full-speed turns alone cannot always get
    out of their way; with the stop the filtered robot never collides
    (docs/results/lrcam-history.md, "The shield's stop")."""
    cfg = scenarios.make_config("difficult", num_agents=6, num_filtered=1, filtered_random=True)
    rates = {}
    for rule in ("stop", "turn"):
        r = evaluate(make_policy("lrcam", SIM, shield_rule=rule), "difficult", cfg, SIM,
                     trials=32, repeats=1, seed=3, progress=False)
        rates[rule] = (r.layer_stat("success_rate")["mean"],
                       r.layer_stat("collision_rate")["mean"])
    assert rates["stop"][1] == 0.0 and rates["stop"][0] >= 0.95, rates
    assert rates["turn"][1] > 0, rates  # the scene is a real test of the rule
