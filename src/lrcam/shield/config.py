"""The shield's settings: one frozen :class:`ShieldConfig`, validated once. No JAX import.

A rule is the set of commands the shield chooses from: each of its speeds (fractions of v_max)
with every turn level of the HJ filter (:data:`lrcam.reachability.TURN_LEVELS`), in tie-break
order (:func:`lrcam.shield.guard.rule_commands`). ``turn``, the rule of training: the HJ filter's
five turns at full speed, as hj-pairwise avoids. ``stop``, the deployed default: the same turns,
or stopped while turning in place, which a differential-drive robot can (docs/hj.md, "The
shield's stop").
"""

from __future__ import annotations

from dataclasses import dataclass

from lrcam.checks import boolean

RULE_SPEEDS: dict[str, tuple[float, ...]] = {
    "stop": (1.0, 0.0),
    "turn": (1.0,),
}


def has_stops(rule: str) -> bool:
    """Whether the rule may stop a robot (a command of zero speed)."""
    return 0.0 in RULE_SPEEDS[rule]


@dataclass(frozen=True)
class ShieldConfig:
    """Attributes:
        rule: the commands the shield chooses from, a name of :data:`RULE_SPEEDS`.
        static_obstacles: neighbours that will not move again (parked, frozen, wrecks) are the
            shield's obstacles, not air3d players (:mod:`lrcam.shield.static`); it needs a rule
            that can stop, since it stops where no move keeps clear. ``None``: on exactly when
            the rule can stop (the deployed default).
    """

    rule: str = "stop"
    static_obstacles: bool | None = None

    def __post_init__(self) -> None:
        if self.rule not in RULE_SPEEDS:
            raise ValueError(f"shield_rule must be one of {', '.join(RULE_SPEEDS)}, "
                             f"got {self.rule!r}")
        if self.static_obstacles is None:
            object.__setattr__(self, "static_obstacles", has_stops(self.rule))
        boolean(self.static_obstacles, "static_obstacles")
        if self.static_obstacles and not has_stops(self.rule):
            raise ValueError(f"static_obstacles needs the shield rule stop (it stops where no "
                             f"move keeps clear), not {self.rule!r}")
