"""The shared number checks: one-line messages naming the setting and the value, booleans
refused, and the same rules behind the command line, the ROS settings and the configs."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from lrcam import checks
from lrcam.cli import common as cli
from lrcam.config import RobotProfile, SimConfig
from lrcam.reachability import SolveConfig
from lrcam.ros import settings as ros


@pytest.mark.parametrize(
    ("check", "value", "message"),
    [
        (checks.positive_float, 0.0, "dt must be a positive number, got 0.0"),
        (checks.positive_float, -2, "dt must be a positive number, got -2"),
        (checks.positive_float, math.inf, "dt must be a positive number, got inf"),
        (checks.positive_float, math.nan, "dt must be a positive number, got nan"),
        (checks.positive_float, True, "dt must be a positive number, got True"),
        (checks.positive_float, "0.1", "dt must be a positive number, got '0.1'"),
        (checks.finite_float, math.inf, "dt must be a finite number, got inf"),
        (checks.finite_float, False, "dt must be a finite number, got False"),
        (checks.non_negative_float, -0.5, "dt must be >= 0, got -0.5"),
        (checks.non_negative_float, math.nan, "dt must be a finite number, got nan"),
        (checks.positive_or_inf, 0, "dt must be a positive number or inf, got 0"),
        (checks.positive_or_inf, math.nan, "dt must be a positive number or inf, got nan"),
        (checks.positive_int, 0, "dt must be >= 1, got 0"),
        (checks.positive_int, 2.0, "dt must be an integer >= 1, got 2.0"),
        (checks.positive_int, True, "dt must be an integer >= 1, got True"),
        (checks.boolean, 1, "dt must be true or false, got 1"),
        (checks.boolean, "false", "dt must be true or false, got 'false'"),
    ],
)
def test_a_failed_check_is_one_line_naming_the_setting_and_the_value(check, value, message):
    with pytest.raises(ValueError) as err:
        check(value, "dt")
    assert str(err.value) == message
    # Without a name the message starts at the rule (the caller says where the value came from).
    with pytest.raises(ValueError) as err:
        check(value)
    assert str(err.value) == message.removeprefix("dt ")


def test_checks_return_the_number():
    assert checks.positive_float(2, "x") == 2.0 and type(checks.positive_float(2)) is float
    assert checks.finite_float(-1.5) == -1.5
    assert checks.non_negative_float(0) == 0.0
    assert checks.positive_or_inf(math.inf) == math.inf
    assert checks.positive_int(np.int64(3)) == 3 and type(checks.positive_int(np.int64(3))) is int


def test_reading_text():
    assert checks.read_number("-2") == -2 and type(checks.read_number("-2")) is int
    assert checks.read_number(" 2.5 ") == 2.5
    assert checks.read_number("inf") == math.inf
    assert checks.read_number(np.float32(0.5)) == 0.5
    for bad in (True, "two", None, [1.0]):
        with pytest.raises(ValueError) as err:
            checks.read_number(bad, "a number or inf")
        assert str(err.value) == f"expected a number or inf, got {bad!r}"
    assert checks.read_int("7") == 7 and checks.read_int(np.int32(7)) == 7
    for bad in ("2.5", 2.5, False, "x"):
        with pytest.raises(ValueError) as err:
            checks.read_int(bad)
        assert str(err.value) == f"expected an integer, got {bad!r}"


@pytest.mark.parametrize(
    ("cli_type", "ros_parse", "text", "message"),
    [
        (cli.positive_float, ros.read_positive, "-2", "must be a positive number, got -2"),
        (cli.positive_float, ros.read_positive, "inf", "must be a positive number, got inf"),
        (cli.positive_float, ros.read_positive, "soon", "expected a number, got 'soon'"),
    ],
)
def test_the_command_line_and_the_ros_settings_share_the_checks(cli_type, ros_parse, text,
                                                                message):
    with pytest.raises(argparse.ArgumentTypeError) as err:
        cli_type(text)
    assert str(err.value) == message
    with pytest.raises(ValueError) as err2:
        ros_parse(text)
    assert str(err2.value) == message


def test_command_line_types():
    assert cli.positive_int("3") == 3 and cli.positive_float("0.5") == 0.5
    assert cli.positive_float_or_inf("inf") == math.inf
    for typ, text, message in [
        (cli.positive_int, "0", "must be >= 1, got 0"),
        (cli.positive_int, "2.5", "expected an integer, got '2.5'"),
        (cli.positive_float_or_inf, "0", "must be a positive number or inf, got 0"),
        (cli.positive_float_or_inf, "soon", "expected a number or inf, got 'soon'"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError) as err:
            typ(text)
        assert str(err.value) == message


def test_ros_settings_refuse_booleans_and_keep_typed_values():
    assert ros.read_positive(10) == 10.0 and ros.number("-1.5") == -1.5
    assert ros.read_non_negative(0) == 0.0
    for parse in (ros.read_positive, ros.number, ros.read_non_negative):
        with pytest.raises(ValueError, match="^expected a number, got True$"):
            parse(True)
    with pytest.raises(ValueError, match="^must be >= 0, got -1$"):
        ros.read_non_negative("-1")
    with pytest.raises(ValueError, match="^must be a finite number, got nan$"):
        ros.number("nan")
    gate = next(o for o in ros.TEAM if o.name == "gate").parse  # from lrcam.policy_options
    assert gate("inf") == math.inf and gate("none") is None and gate("auto") is None


def test_configs_use_the_checks():
    with pytest.raises(ValueError, match=r"^v_max must be a number in \[0.01, 5\], got True$"):
        RobotProfile("x", v_max=True, w_max=1.0, radius_m=0.1)
    with pytest.raises(ValueError, match=r"^pos_noise must be >= 0, got -0.1$"):
        SimConfig(pos_noise=-0.1)
    with pytest.raises(ValueError, match=r"^edge_margin_cells must be >= 1, got 0$"):
        SolveConfig(edge_margin_cells=0)
    with pytest.raises(ValueError, match=r"^tol must be a positive number, got True$"):
        SolveConfig(tol=True)


def test_echoed_values_and_messages_are_clipped(capsys, tmp_path):
    """A 1 MB controller name made a "one line" error of 1,000,103 bytes (issue 39)."""
    from lrcam.checks import MAX_MESSAGE_CHARS, shown
    from lrcam.cli import main

    assert shown("x" * 10) == "'xxxxxxxxxx'"
    assert shown("x" * 1000).endswith("... (1,002 characters)") and len(shown("x" * 1000)) < 110
    with pytest.raises(ValueError, match=r"got 'xxx.*\.\.\. \(100,002 characters\)$"):
        checks.positive_float("x" * 100_000, "dt")
    huge = "x" * 100_000
    assert main(["simulate", "--scenario", "random", "--controllers", f"goal,{huge}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and len(err) < MAX_MESSAGE_CHARS + 100
    assert "unknown controller 'xxx" in err and "characters)" in err
