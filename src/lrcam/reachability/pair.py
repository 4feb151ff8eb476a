"""The ordered pair of robots whose relative game a value table solves.

Robot i, the *evader*, sits at the origin of the relative state x_ij facing +x and maximises the
value; robot j, the *pursuer*, minimises it (:mod:`lrcam.reachability.solve`). A table for one
profile is the pair (p, p). For two different profiles the order matters: robot i of a burger
and a waffle_pi reads the table (burger, waffle_pi), robot j the table (waffle_pi, burger).

A pair whose pursuer is faster than its evader has no finite tube: given time, the faster robot
closes in from any start whatever the slower one does (it can always follow, or circle a turning
evader's centre), so the infinite-horizon tube grows without bound and never converges. Such a
pair is refused before a solve (:func:`unbounded_reason`); the faster robot's own table (it the
evader) is finite and is the one that can keep such a pair apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lrcam.config import RobotProfile, pair_danger_radius


@dataclass(frozen=True)
class Pair:
    """The evader (robot i) and the pursuer (robot j) of one relative game."""

    evader: RobotProfile
    pursuer: RobotProfile

    @classmethod
    def of(cls, evader: RobotProfile | Pair, pursuer: RobotProfile | None = None) -> Pair:
        """The pair (evader, pursuer); ``pursuer`` None is the evader's own profile. A Pair is
        returned as it is (with ``pursuer`` None)."""
        if isinstance(evader, Pair):
            if pursuer is not None:
                raise ValueError("a Pair already names its pursuer")
            return evader
        return cls(evader, evader if pursuer is None else pursuer)

    @property
    def is_self(self) -> bool:
        """Both robots have the same speed and turn-rate limit (the game of one profile)."""
        return self.evader.key() == self.pursuer.key()

    @property
    def danger_radius(self) -> float:
        """The pair's d_ij: both footprints plus the margin (``config.pair_danger_radius``)."""
        return pair_danger_radius(self.evader, self.pursuer)

    @property
    def turning_radius_m(self) -> float:
        """The larger of the two robots' turning radii v_max / w_max [m]."""
        return max(self.evader.turning_radius_m, self.pursuer.turning_radius_m)

    def meta_fields(self) -> dict[str, Any]:
        """The speeds as :class:`~lrcam.reachability.table.TableMeta` fields (the pursuer's are
        None for a self pair, as in every table file written before pair tables)."""
        same = self.is_self
        return {
            "v_max": float(self.evader.v_max),
            "w_max": float(self.evader.w_max),
            "pursuer_v_max": None if same else float(self.pursuer.v_max),
            "pursuer_w_max": None if same else float(self.pursuer.w_max),
        }

    def describe(self) -> str:
        """The speeds for a message: 'v_max=V, w_max=W' for a self pair, both robots else."""
        e, p = self.evader, self.pursuer
        if self.is_self:
            return f"v_max={e.v_max}, w_max={e.w_max}"
        return (f"evader v_max={e.v_max}, w_max={e.w_max} and pursuer v_max={p.v_max}, "
                f"w_max={p.w_max}")


def unbounded_reason(pair: Pair) -> str | None:
    """Why the pair's infinite-horizon tube is unbounded (the pursuer is faster), or None."""
    e, p = pair.evader, pair.pursuer
    if p.v_max > e.v_max:
        return (f"the pursuer {p.name!r} (v_max={p.v_max}) is faster than the evader "
                f"{e.name!r} (v_max={e.v_max}): it catches the evader from any start given time, "
                f"so the tube has no finite extent; the pair is kept apart by the faster robot's "
                f"table (evader {p.name!r}, pursuer {e.name!r})")
    return None
