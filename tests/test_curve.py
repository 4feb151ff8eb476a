"""lrcam curve: a small run writes results.json, results.md and curve.png, every point equals
its own evaluation, a rerun reuses the saved points (other settings run again), bad lists are
one line with exit code 2."""

import json

import pytest

from lrcam import scenarios
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.policies import make_policy

ARGV = ["--policies", "none,hj-pairwise", "--obs-delays", "0.2", "--pos-noises", "0.05",
        "--scenario", "difficult", "--agents", "3", "--trials", "2", "--quiet"]


@pytest.fixture(scope="module")
def curve(tmp_path_factory):
    out = tmp_path_factory.mktemp("curve")
    assert main(["curve", "--out", str(out), *ARGV]) == 0
    return out


def test_a_curve_writes_its_files_and_each_point_is_its_own_evaluation(curve):
    data = json.loads((curve / "results.json").read_text())
    assert data["policies"] == ["none", "hj-pairwise"] and len(data["points"]) == 4
    assert "--obs-delays 0.2 --pos-noises 0.05" in data["command"]
    cfg = scenarios.make_config("difficult", num_agents=3)
    for p in data["points"]:
        sim = SimConfig(obs_delay=p["obs_delay"], pos_noise=p["pos_noise"],
                        heading_noise=p["heading_noise"])
        assert (p["sweep"], p["x"]) in {("obs_delay", 0.2), ("pos_noise", 0.05)}
        if p["sweep"] == "pos_noise":  # heading noise [rad] = position noise, no delay
            assert (p["obs_delay"], p["heading_noise"]) == (0.0, 0.05)
        else:  # the default noise
            assert (p["pos_noise"], p["heading_noise"]) == (0.01, 0.01)
        alone = evaluate(make_policy(p["policy"], sim), "difficult", cfg, sim, trials=2,
                         repeats=1, seed=0, progress=False).as_dict()
        for metric in ("success_rate", "collision_rate"):
            assert p["result"][metric] == alone[metric], (p["policy"], p["sweep"])
    text = (curve / "results.md").read_text()
    assert "## collision rate (per robot) against observation delay [s]" in text
    assert "| 0.2 |" in text and "| 0.05 |" in text
    assert (curve / "curve.png").read_bytes()[:4] == b"\x89PNG"
    assert len(list((curve / "points").glob("*.json"))) == 4


def test_a_rerun_reuses_the_saved_points_and_other_settings_run_again(curve, capsys):
    stamps = {f.name: f.stat().st_mtime_ns for f in (curve / "points").glob("*.json")}
    argv = [a for a in ARGV if a != "--quiet"]
    assert main(["curve", "--out", str(curve), *argv]) == 0
    assert capsys.readouterr().err.count("(saved)") == 4
    assert stamps == {f.name: f.stat().st_mtime_ns for f in (curve / "points").glob("*.json")}
    # Another seed is another set of episodes: its point runs again.
    assert main(["curve", "--out", str(curve), *ARGV[:2], "--obs-delays", "0.2",
                 "--pos-noises", "0.05", "--scenario", "difficult", "--agents", "3",
                 "--trials", "1", "--seed", "4"]) == 0
    assert "(saved)" not in capsys.readouterr().err
    data = json.loads((curve / "results.json").read_text())
    assert data["trials"] == 1 and data["seed"] == 4


@pytest.mark.parametrize("argv, message", [
    (["--obs-delays", "0,0.15"], "--obs-delays: delay must be a whole number of control "
     "periods"),
    (["--obs-delays", "0,-0.1"], "--obs-delays: delay must be >= 0"),
    (["--pos-noises", "0,-0.05"], "--pos-noises: noise must be >= 0"),
    (["--pos-noises", "0,x"], "--pos-noises: expected a number"),
    (["--obs-delays", "0.1,0.1"], "names a value twice"),
    (["--policies", "none,bogus"], "unknown policy 'bogus'"),
    (["--policies", ""], "--policies needs at least one name"),
    (["--predict", "off", "--policies", "none,orca"], "none of them in --policies"),
])
def test_bad_curve_input_is_one_line_with_exit_code_2(tmp_path, capsys, argv, message):
    assert main(["curve", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
