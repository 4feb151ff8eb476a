"""Every policy's options, one frozen dataclass each, checked once in ``__post_init__``; the one
module that defines them (:mod:`lrcam.options` says how a field becomes a flag and a parameter).

:data:`OPTIONS` names the class of each built-in policy; :func:`lrcam.policies.make_policy`
builds it from keyword options and refuses a name that is not a field. No JAX import here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from lrcam.checks import boolean, non_negative_float, positive_float, positive_int
from lrcam.options import (
    OptionSpec,
    option,
    option_fields,
    read_choice,
    read_non_negative,
    read_on_off,
    read_positive,
    read_positive_int,
    read_positive_or_inf,
    read_text,
)
from lrcam.shield.config import RULE_SPEEDS, ShieldConfig, has_stops

# Deployed, the network may override only while min_j V_ij < DEFAULT_GATE. Chosen on the
# validation seeds (10007), never on the evaluation seeds: docs/results/lrcam-history.md.
DEFAULT_GATE = 0.3
DEFAULT_CIRCLE_TURNS = 2.0  # behind the shield: 2 full turns (4 pi rad) without a break
# The standoff tie-break (lrcam.shield.standoff): stuck after this long overridden [s].
DEFAULT_STANDOFF_S = 12.0


@dataclass(frozen=True)
class NoOptions:
    """A policy without options (``none``)."""


@dataclass(frozen=True)
class HJOptions:
    """``hj-pairwise`` and ``hj-mip``."""

    eps: float | None = option(None, "hj-pairwise, hj-mip: override while the smallest safety "
                               "value is at or below this, at least the table's one-step margin "
                               "(default: that margin, 0.087 for burger at 10 Hz)", read_positive)

    def __post_init__(self) -> None:
        if self.eps is not None:
            positive_float(self.eps, "eps")


@dataclass(frozen=True)
class HJRuleOptions:
    """``hj-rule``. tau: the value at or below which the robot turns. Value units [m]; swept
    over 0.1..0.5 on the tuning seed 777 (100 trials x 2 repeats): 0.3 had the highest mean
    success over difficult N = 6 and 8 (0.985, 0.777); docs/baselines.md. Below the table's
    one-step margin eps (0.087 for burger at 10 Hz) a pair could enter the tube before the rule
    turns, so the policy refuses it (:func:`lrcam.shield.frame.check_threshold`)."""

    tau: float = option(0.3, "hj-rule: turn while the smallest safety value is at or below "
                        "this (at least the table's one-step margin, 0.087 for burger)",
                        read_positive)

    def __post_init__(self) -> None:
        positive_float(self.tau, "tau")


_STATIC_AS = ("obstacle", "agent")


@dataclass(frozen=True)
class OrcaConfig:
    """Options of the ``orca`` policy (not on the command line: its tuning, as measured in
    docs/baselines.md).

    Attributes:
        neighbor_dist: ORCA considers other agents within this centre distance [m].
        max_neighbors: ... and at most this many of them, the nearest first.
        time_horizon: ORCA keeps agents collision-free for this long [s].
        time_horizon_obst: same against obstacles: static robots and the scene's walls,
            polygons and pillars [s].
        radius_margin: ORCA radius = d/2 + this [m] (a pair keeps d + 2 * margin apart), for the
            unicycle's lag behind ORCA's velocity and the observation noise.
        turn_fraction: w = turn_fraction * heading error / dt, clipped to w_max (1: turn as far
            as one step allows towards ORCA's velocity).
        tol_v: a command within this of the default's v [m/s] ...
        tol_w: ... and this of its w [rad/s] is the default (not overriding).
        static_as: robots that are not travelling enter ORCA as ``"obstacle"`` (polygons, full
            responsibility) or ``"agent"`` (zero-velocity agents, half responsibility).
        obstacle_sides: sides of the regular polygon circumscribing a static robot's ORCA disc,
            and the fewest of the one circumscribing a pillar (more where a large pillar needs
            them to stand out at most 1 cm).
        full_speed: drive at v_max always and take only ORCA's direction (the HJ methods' and
            the paper's constant-speed robots); off by default: ORCA may slow down and stop.
    """

    neighbor_dist: float = 1.0
    max_neighbors: int = 10
    time_horizon: float = 0.25
    time_horizon_obst: float = 1.0
    radius_margin: float = 0.05
    turn_fraction: float = 1.0
    tol_v: float = 1e-3
    tol_w: float = 1e-3
    static_as: str = "agent"
    obstacle_sides: int = 8
    full_speed: bool = False

    def __post_init__(self) -> None:
        for name in ("neighbor_dist", "time_horizon", "time_horizon_obst", "turn_fraction",
                     "tol_v", "tol_w"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"orca: {name} must be a positive number, got {value!r}")
        m = self.radius_margin
        if not (isinstance(m, int | float) and math.isfinite(m) and m >= 0):
            raise ValueError(f"orca: radius_margin must be a number >= 0, got {m!r}")
        if not isinstance(self.max_neighbors, int) or self.max_neighbors < 1:
            raise ValueError(f"orca: max_neighbors must be an integer >= 1, "
                             f"got {self.max_neighbors!r}")
        if not isinstance(self.obstacle_sides, int) or self.obstacle_sides < 3:
            raise ValueError(f"orca: obstacle_sides must be an integer >= 3, "
                             f"got {self.obstacle_sides!r}")
        boolean(self.full_speed, "orca: full_speed")
        if self.static_as not in _STATIC_AS:
            raise ValueError(f"orca: static_as must be one of {_STATIC_AS}, "
                             f"got {self.static_as!r}")


@dataclass(frozen=True)
class OrcaFullSpeedConfig(OrcaConfig):
    """``orca-full-speed``: moving robots always drive at v_max (as the HJ methods assume) and
    only steer by ORCA; it needs a longer horizon (3 s) to stay safe."""

    time_horizon: float = 3.0
    full_speed: bool = True


def checkpoint_info(meta: Mapping[str, Any]) -> Mapping[str, Any]:
    """A checkpoint's ``info`` table (empty where it has none); anything else is refused, since
    what it says decides whether the shield runs."""
    info = meta.get("info")
    if info is None:
        return {}
    if not isinstance(info, dict):
        raise ValueError(f"checkpoint: its info is {type(info).__name__} {info!r:.60}, not a "
                         "table")
    return info


def trained_behind_shield(meta: Mapping[str, Any]) -> bool:
    """Whether a checkpoint's network was trained behind the HJ shield (its ``info`` says
    ``shield = true``): such a network is deployed behind it too, since it learned to leave the
    last moment to it."""
    info = checkpoint_info(meta)
    flag = info.get("shield", False)
    if not isinstance(flag, bool):
        raise ValueError(f"checkpoint: its info says shield = {flag!r}, not true or false")
    return flag


def _optional(check: Any, value: Any, name: str) -> None:
    if value is not None:
        check(value, name)


@dataclass(frozen=True)
class LrcamOptions:
    """``lrcam`` and ``lrcam-shield``: the deployed learned layer. ``None`` is "derived": from
    the checkpoint's metadata (:meth:`resolve`), or from the other options. Reasons and
    measurements: docs/lrcam.md, "Options"; docs/results/lrcam-history.md."""

    checkpoint: str | None = option(
        None, "lrcam: policy checkpoint (default: the one shipped in the package)", read_text)
    shield: bool | None = option(
        None, "lrcam: the HJ shield behind the network, on or off (default: as the checkpoint "
        "was trained; lrcam-shield: on)", read_on_off, ("on", "off"))
    top_k: int | None = option(
        None, "lrcam: observe only the K most critical neighbours (default: the checkpoint's)",
        read_positive_int)
    horizon: float | None = option(
        None, "lrcam: observe only neighbours whose safety value is at most this (0 = every "
        "neighbour, else at least the one-step margin 0.087; default: the checkpoint's)",
        read_non_negative)
    gate: float = option(
        DEFAULT_GATE, "lrcam: override only while the smallest safety value is below this "
        "(at least the one-step margin 0.087; inf = the bare network)",
        read_positive_or_inf)
    gate_parked: bool = option(
        False, "lrcam: parked robots (at their goal, staying) open the gate too, as in "
        "training (default: only robots that may still move open it)", read_on_off)
    gate_sight: bool = option(
        False, "lrcam: a neighbour behind a wall or an obstacle (the segment between the two "
        "robots crosses it) does not open the gate; the shield still guards the pair "
        "(default: off, every neighbour opens it, walls or not: robots that will meet in a "
        "door see each other through the wall)", read_on_off, ("on", "off"))
    shield_rule: str = option(
        "stop", "lrcam behind its shield: stop (the full-speed turns, or stopped turning in "
        "place) or turn (the full-speed turns only, the rule of training)",
        read_choice(*RULE_SPEEDS), tuple(RULE_SPEEDS))
    static_obstacles: bool | None = option(
        None, "lrcam behind its shield: robots that will not move again (parked, frozen, "
        "wrecks) are the shield's obstacles, not air3d players, and frozen ones do not open "
        "the gate (default: on behind the stop rule)", read_on_off, ("on", "off"))
    circle_turns: float | None = option(
        None, "lrcam behind its shield: a robot its network has turned this many full turns "
        "without a break is driven by its default, behind the shield, for 2 s (default: 2 "
        "behind the shield; inf = never)", read_positive_or_inf)
    standoff_s: float | None = option(
        None, "lrcam behind its shield: the standoff tie-break: of two robots that have held "
        "each other up this long [s], the one with the higher number holds still until the "
        "other has passed (default: 12 with static obstacles; inf = never)",
        read_positive_or_inf)
    predict: bool = option(
        True, "lrcam: with delays or rate limits, decide on the present predicted from the "
        "delayed poses and the commands in flight (off: on the poses as they arrive)",
        read_on_off)
    unseen_margin: bool = option(
        True, "lrcam behind its shield, with delays: take a pair with a robot the layer does "
        "not command (outside --filtered) lower by the most its predicted present can be off, "
        "so the shield's guarantee holds against it (off: more live, unguarded)", read_on_off)

    def __post_init__(self) -> None:
        if self.checkpoint is not None and not isinstance(self.checkpoint, str):
            object.__setattr__(self, "checkpoint", str(self.checkpoint))  # a Path
        _optional(boolean, self.shield, "shield")
        _optional(positive_int, self.top_k, "top_k")
        _optional(non_negative_float, self.horizon, "horizon")
        if isinstance(self.gate, bool) or not (isinstance(self.gate, int | float)
                                               and self.gate > 0):  # also catches NaN
            raise ValueError(f"gate must be a positive safety value (or inf), got {self.gate!r}")
        boolean(self.gate_parked, "gate_parked")
        boolean(self.gate_sight, "gate_sight")
        boolean(self.predict, "predict")
        boolean(self.unseen_margin, "unseen_margin")
        _optional(boolean, self.static_obstacles, "static_obstacles")
        turns = self.circle_turns
        if turns is not None and (isinstance(turns, bool) or not (
                isinstance(turns, int | float) and turns > 0)):
            raise ValueError(f"circle_turns must be a positive number of turns (or inf), "
                             f"got {turns!r}")
        standoff = self.standoff_s
        if standoff is not None and (isinstance(standoff, bool) or not (
                isinstance(standoff, int | float) and standoff > 0)):
            raise ValueError(f"standoff_s must be a positive time [s] (or inf), got "
                             f"{standoff!r}")
        ShieldConfig(self.shield_rule, self.static_obstacles)  # the rule and its pairing
        if self.static_obstacles is False and standoff is not None and math.isfinite(standoff):
            raise ValueError("standoff_s makes a yielding robot a stationary obstacle of the "
                             "shield: it needs static_obstacles on")
        if self.shield is False and turns is not None and math.isfinite(turns):
            raise ValueError("circle_turns hands a circling robot to its default behind the "
                             "shield: it needs the shield (shield = true)")
        if self.shield is False and self.static_obstacles:
            raise ValueError("static_obstacles is the shield's: it needs the shield "
                             "(shield = true)")

    def resolve(self, meta: Mapping[str, Any]) -> LrcamOptions:
        """Every derived option filled in for a checkpoint's metadata (``shield``: as trained,
        :func:`trained_behind_shield`; ``static_obstacles``: on behind a rule that can stop;
        ``circle_turns``: :data:`DEFAULT_CIRCLE_TURNS` behind the shield, else never;
        ``standoff_s``: :data:`DEFAULT_STANDOFF_S` with static obstacles, else never), checked
        again together. ``top_k`` and ``horizon`` stay None where the checkpoint's own hold.
        Deployment and training's validation both derive them here."""
        shield = trained_behind_shield(meta) if self.shield is None else self.shield
        static = (shield and has_stops(self.shield_rule)) if self.static_obstacles is None \
            else self.static_obstacles
        turns = (DEFAULT_CIRCLE_TURNS if shield else math.inf) if self.circle_turns is None \
            else self.circle_turns
        standoff = (DEFAULT_STANDOFF_S if static else math.inf) if self.standoff_s is None \
            else self.standoff_s
        return dataclasses.replace(self, shield=shield, static_obstacles=static,
                                   circle_turns=turns, standoff_s=standoff)

    def gate_frozen(self) -> bool:
        """Whether frozen robots open the gate (:mod:`lrcam.shield.gate`): unless the shield
        takes stationary robots as its obstacles. Of resolved options."""
        if self.static_obstacles is None:
            raise ValueError("gate_frozen needs resolved options (LrcamOptions.resolve)")
        return not self.static_obstacles

    def shield_config(self) -> ShieldConfig | None:
        """The shield of resolved options (:meth:`resolve`), or None without one."""
        if self.shield is None:
            raise ValueError("shield_config needs resolved options (LrcamOptions.resolve)")
        return ShieldConfig(self.shield_rule, self.static_obstacles) if self.shield else None


# The options class of each built-in policy (lrcam.policies.REGISTRY has their factories;
# lrcam.policies.register_policy adds to both).
OPTIONS: dict[str, type] = {
    "none": NoOptions,
    "hj-pairwise": HJOptions,
    "hj-mip": HJOptions,
    "hj-rule": HJRuleOptions,
    "orca": OrcaConfig,
    "orca-full-speed": OrcaFullSpeedConfig,
    "lrcam": LrcamOptions,
    "lrcam-shield": LrcamOptions,
}


class PolicyOption(NamedTuple):
    """One option with a flag and a ROS parameter, as the command line and the ROS nodes show it:
    its name, default, spec (help, reader, choices) and the policies that take it."""

    name: str
    default: Any
    spec: OptionSpec
    policies: tuple[str, ...]

    @property
    def help(self) -> str:
        shown = "" if self.default in (None, False) else f" (default: {self.default})"
        return self.spec.help + shown


def policy_options() -> list[PolicyOption]:
    """Every option of :data:`OPTIONS` declared with :func:`lrcam.options.option`, one per
    name, in their order (read at call time: a registered policy's options count too)."""
    found: dict[str, PolicyOption] = {}
    for policy, cls in OPTIONS.items():
        for f, spec in option_fields(cls):
            known = found.get(f.name)
            users = (known.policies if known else ()) + (policy,)
            found[f.name] = PolicyOption(f.name, f.default, spec, users)
    return list(found.values())
