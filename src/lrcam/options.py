"""Typed options: one frozen dataclass per policy is its library API, its command-line flags, its
ROS parameters and their help (CleanRL's ``Args``; nav2's parameters as data).

A field declared with :func:`option` carries its help and how to read it from text (a flag's
argument, a ROS parameter); its typed value is checked once, in the dataclass's
``__post_init__``, with the field's name in the message. :func:`build` makes an instance from a
mapping and refuses, in one line, any name that is not a field. The command line
(:mod:`lrcam.cli.sim`) and the ROS nodes (:mod:`lrcam.ros.settings`) generate their flags and
parameters from :func:`option_fields`. No JAX import here: the CLI reads it to build its help.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from lrcam import checks


@dataclass(frozen=True)
class OptionSpec:
    """How an option meets the outside: ``help`` (one sentence, its default included where the
    field's default does not say it), ``read`` (text or a typed parameter value -> the value,
    ValueError without the name), ``choices`` (the texts it takes, for the CLI)."""

    help: str
    read: Callable[[Any], Any]
    choices: tuple[str, ...] | None = None


def option(default: Any, help: str, read: Callable[[Any], Any],
           choices: tuple[str, ...] | None = None) -> Any:
    """A dataclass field that is an option (see the module docstring)."""
    return dataclasses.field(default=default,
                             metadata={"option": OptionSpec(help, read, choices)})


def option_fields(cls: type) -> list[tuple[dataclasses.Field[Any], OptionSpec]]:
    """The fields of ``cls`` declared with :func:`option`, in order, with their specs."""
    return [(f, f.metadata["option"]) for f in dataclasses.fields(cls) if "option" in f.metadata]


def flag(name: str) -> str:
    """The command-line flag of an option: ``top_k`` -> ``--top-k``."""
    return "--" + name.replace("_", "-")


def build(cls: type, values: Mapping[str, Any], what: str) -> Any:
    """``cls(**values)``, refusing names that are not its fields with one line naming them and
    ``what`` (e.g. "policy 'lrcam'")."""
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(values) - set(known))
    if unknown:
        names = ", ".join(repr(n) for n in unknown)
        raise ValueError(f"unknown option{'s' if len(unknown) > 1 else ''} {names} for {what} "
                         f"(known: {', '.join(known) or 'none'})")
    return cls(**values)


# ----------------------------------------------------------------------------------------------
# readers: text (or a typed parameter value) -> the value; ValueError without the option's name


def read_text(value: Any) -> str:
    return value.strip() if isinstance(value, str) else str(value)


def read_on_off(value: Any) -> bool:
    """on / off (also true / false, yes / no, 1 / 0, and YAML's booleans): the one reader of a
    flag's text, for the command line and the ROS parameters alike."""
    if isinstance(value, bool):
        return value
    text = read_text(value).lower()
    if text in ("on", "true", "yes", "1"):
        return True
    if text in ("off", "false", "no", "0"):
        return False
    raise ValueError(f"expected on or off (true or false), got {value!r}")


def read_positive_int(value: Any) -> int:
    return checks.positive_int(checks.read_int(value))


def read_non_negative(value: Any) -> float:
    return checks.non_negative_float(checks.read_number(value))


def read_positive(value: Any) -> float:
    return checks.positive_float(checks.read_number(value))


def read_positive_or_inf(value: Any) -> float:
    return checks.positive_or_inf(checks.read_number(value, "a number or inf"))


def read_choice(*names: str) -> Callable[[Any], str]:
    def read(value: Any) -> str:
        text = read_text(value)
        if text not in names:
            raise ValueError(f"must be one of {', '.join(names)}, got {text!r}")
        return text

    return read
