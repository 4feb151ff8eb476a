"""Every policy option has one typed home (lrcam.policy_options): the library, the command line
and the ROS nodes take exactly its fields, refuse any other name in one line, and list every
LR-CAM option in their help and in the shipped ROS 2 params file."""

import ast
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import lrcam
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.options import build, flag, option_fields
from lrcam.policies import REGISTRY, make_policy
from lrcam.policy_options import OPTIONS, LrcamOptions

SRC = Path(lrcam.__file__).resolve().parent
SIM = SimConfig()
LRCAM = [f.name for f, _ in option_fields(LrcamOptions)]
RECIPE = SRC / "ros2" / "params" / "turtlebot3_four.yaml"


def test_lrcam_has_its_thirteen_options():
    assert LRCAM == ["checkpoint", "shield", "top_k", "horizon", "gate", "gate_parked",
                     "gate_sight", "shield_rule", "static_obstacles", "circle_turns",
                     "standoff_s", "predict", "unseen_margin"]


def _option_definitions() -> dict[str, list[str]]:
    """Where each option field is declared: {name: [module, ...]} over every class body in src
    whose field is an ``option(...)`` call."""
    found: dict[str, list[str]] = {}
    for p in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if not isinstance(node, ast.ClassDef):
                continue
            for item in node.body:
                if (isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
                        and isinstance(item.value, ast.Call)
                        and getattr(item.value.func, "id", None) == "option"):
                    found.setdefault(item.target.id, []).append(str(p.relative_to(SRC)))
    return found


def test_one_module_defines_each_option_and_nothing_else_writes_its_flag_or_parameter():
    found = _option_definitions()
    assert set(LRCAM) <= set(found)
    assert all(places == ["policy_options.py"] for places in found.values()), found
    # The command line and the ROS settings generate them: no hand-kept flag or parameter.
    for p in [SRC / "cli" / "sim.py", *SRC.glob("ros/*.py"), *SRC.glob("ros2/*.py")]:
        text = p.read_text()
        for name in found:
            assert f'"{flag(name)}"' not in text, f"{p.name} writes {flag(name)} by hand"
            assert f'Option("{name}"' not in text, f"{p.name} writes the setting {name}"


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_a_misspelled_option_to_any_policy_is_one_error_naming_it(name):
    with pytest.raises(ValueError, match=rf"^unknown option 'gatee' for policy '{name}' "
                                         r"\(known: [^)]*\)$"):
        make_policy(name, SIM, gatee=0.3)


def test_the_options_error_names_every_unknown_one_and_the_known_ones():
    with pytest.raises(ValueError, match=r"^unknown options 'a', 'b' for policy 'hj-rule' "
                                         r"\(known: tau\)$"):
        make_policy("hj-rule", SIM, b=1, a=2)
    with pytest.raises(ValueError, match=r"\(known: none\)$"):
        build(OPTIONS["none"], {"x": 1}, "policy 'none'")


@pytest.mark.parametrize("args", [["--gatee", "0.2"], ["--shield-rules", "stop"]])
def test_a_misspelled_flag_is_one_line_exit_2(args, capsys):
    assert main(["evaluate", "--policy", "lrcam", *args, "--trials", "1", "--repeats", "1"]) == 2
    out = capsys.readouterr().err.strip()
    assert args[0] in out and len(out.splitlines()) == 1


def test_options_are_checked_once_when_built():
    for bad, message in [({"gate": 0.0}, "gate must be a positive safety value"),
                         ({"gate": math.nan}, "gate must be a positive safety value"),
                         ({"top_k": 0}, "top_k must be >= 1, got 0"),
                         ({"horizon": -1.0}, "horizon must be >= 0, got -1.0"),
                         ({"shield": 1}, "shield must be true or false, got 1"),
                         ({"shield": False, "static_obstacles": True}, "needs the shield"),
                         ({"shield_rule": "turn", "static_obstacles": True},
                          "static_obstacles needs the shield rule stop")]:
        with pytest.raises(ValueError, match=message):
            LrcamOptions(**bad)


def test_defaults_derive_from_the_checkpoint_in_one_place():
    trained = {"info": {"shield": True}}
    plain = {"info": {"shield": False}}
    assert LrcamOptions().resolve(trained) == LrcamOptions(
        shield=True, static_obstacles=True, circle_turns=2.0, standoff_s=12.0)
    assert LrcamOptions().resolve(plain) == LrcamOptions(
        shield=False, static_obstacles=False, circle_turns=math.inf, standoff_s=math.inf)
    # behind the turn rule the static shield is off unless asked for (and then refused)
    assert LrcamOptions(shield_rule="turn").resolve(trained).static_obstacles is False
    assert LrcamOptions(shield=True).resolve(plain).shield is True  # given wins
    with pytest.raises(ValueError, match="circle_turns hands a circling robot"):
        LrcamOptions(circle_turns=2.0).resolve(plain)
    with pytest.raises(ValueError, match="not true or false"):
        LrcamOptions().resolve({"info": {"shield": "yes"}})
    with pytest.raises(ValueError, match="needs resolved options"):
        LrcamOptions().shield_config()


def test_the_help_lists_every_lrcam_option():
    for command in (["evaluate"], ["ros2"], ["ros"]):
        out = subprocess.run([sys.executable, "-m", "lrcam", *command, "--help"],
                             capture_output=True, text=True, check=True).stdout
        missing = [flag(n) for n in LRCAM if flag(n) not in out]
        assert not missing, f"lrcam {command[0]} --help lacks {missing}"


def test_the_ros2_params_file_lists_every_lrcam_option_and_it_loads():
    from lrcam.ros2 import params

    section = yaml.safe_load(RECIPE.read_text())["lrcam"]["ros__parameters"]
    assert [n for n in LRCAM if n not in section] == []
    _, cfg = params.resolve(params.TEAM, {}, ["--params-file", str(RECIPE)], "lrcam")
    given = {n: cfg[n] for n in LRCAM if cfg[n] is not None}
    assert given == {"gate": 0.3, "gate_parked": False, "gate_sight": False,
                     "shield_rule": "stop",
                     "predict": True, "unseen_margin": True}
    # The file's values are the defaults: the options they build are the defaults' own.
    assert LrcamOptions(**given) == LrcamOptions()
    assert dataclasses.asdict(LrcamOptions(**given)) == dataclasses.asdict(LrcamOptions())


@pytest.mark.parametrize("name, options, message", [
    ("hj-rule", {"tau": 1e-9}, "tau must be at least eps = 0.087"),
    ("hj-pairwise", {"eps": 1e-9}, "eps must be at least eps = 0.087"),
    ("hj-mip", {"eps": 0.05}, "eps must be at least eps = 0.087"),
    ("lrcam", {"gate": 1e-9}, "gate must be at least eps = 0.087"),
    ("lrcam", {"horizon": 1e-9}, r"horizon must be 0 \(every neighbour\) or at least eps = 0.087"),
])
def test_a_threshold_below_the_one_step_margin_is_refused(name, options, message):
    """Issue 39: `--tau 1e-9`, `--gate 1e-9`, `--horizon 1e-9` (without the shield) collided
    like `none`, silently. Below eps (the most V falls in one step) the layer acts too late or
    sees nobody in time; eps itself, and the defaults, are accepted."""
    with pytest.raises(ValueError, match=rf"^{message}, the most a pair's safety value can "
                                         r"fall in one control step \(below it .*\); got "):
        make_policy(name, SIM, **options)
    key = next(iter(options))
    make_policy(name, SIM, **{key: 0.087})  # the bound itself
    if key == "horizon":
        make_policy(name, SIM, horizon=0.0)  # every neighbour


def test_a_threshold_below_the_margin_is_one_line_on_the_cli_and_the_ros_node(capsys):
    from lrcam.ros.team import build_team
    from lrcam.ros2 import params

    assert main(["evaluate", "--policy", "lrcam", "--gate", "1e-9", "--checkpoint",
                 str(SRC / "data" / "lrcam_burger_paper.msgpack"), "--trials", "1",
                 "--repeats", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "gate must be at least eps = 0.087" in err and len(err.splitlines()) == 1
    _, cfg = params.resolve(params.TEAM, {"robots": "a,b", "policy": "hj-rule", "tau": "1e-9"},
                            [], "lrcam")
    with pytest.raises(ValueError, match="tau must be at least eps"):
        build_team(cfg)


def test_training_refuses_a_validation_gate_below_the_margin_before_any_work(tmp_path):
    from lrcam.training.config import TrainConfig
    from lrcam.training.train import train

    with pytest.raises(ValueError, match="^validation_gate must be at least eps = 0.087"):
        train(TrainConfig(validation_gate=0.01), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
