"""docs/examples/control_step.py, the manual's example of the control-step API, runs and does
what docs/lrcam.md says: four robots swapping places across a circle keep their distance under
lrcam, which takes each of them over for a while and hands it back, and they reach their goals;
unfiltered, the same robots collide (so this test can fail)."""

import runpy
from pathlib import Path

import numpy as np
import pytest

from lrcam.config import SimConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "control_step.py"
DANGER = 0.3  # m: SimConfig's danger radius, a collision closer than this


@pytest.fixture(scope="module")
def example():
    return runpy.run_path(str(EXAMPLE))  # not as __main__: it defines run() and prints nothing


def test_lrcam_keeps_the_robots_apart_and_gets_them_home(example):
    result = example["run"]("lrcam")
    assert result["danger"] == DANGER
    assert result["closest"] > DANGER
    steps = round(example["SECONDS"] / SimConfig().dt)
    assert np.all(result["overridden"] > 0)  # every robot was taken over at some step ...
    assert np.all(result["overridden"] < steps / 2)  # ... and handed back: least restrictive
    assert np.all(result["to_goal"] < 0.2)  # arrived (its controller stops within 0.1 m)


def test_without_the_filter_the_same_robots_collide(example):
    result = example["run"]("none")
    assert result["closest"] < DANGER
    assert not result["overridden"].any()
