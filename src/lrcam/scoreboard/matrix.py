"""The scoreboard's fixed matrix of scenes (:func:`rows`), one :class:`Row` each.

Every row is one scenario configuration; every policy of a scoreboard meets the same episodes on
it (``lrcam.evaluation``: the same seed gives the same episodes). The families are those of
issue 13: the paper's circle (``difficult``), the paper's random annulus (``moderate``), random
squares at two densities (``random``, presets ``sparse`` and ``dense``), frozen robots, mixed
teams (only K robots run the safety layer), other default controllers (path following, the
wanderer), fleets of 256 and 1024 robots in the random squares, with fewer episodes per
cell (:data:`FLEETS`), rooms with walls (:data:`INDOOR`: a corridor, a doorway, a pillar
field, random rectangles, warehouse shelves) and real timing (:data:`TIMINGS`: observation and
command delays, the motors' rate limits; a row's :attr:`Row.sim`). docs/scoreboard.md
describes each and how long the matrix takes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from lrcam.config import FROM_PROFILE, SimConfig, load_team

# Policies the scoreboard runs by default, in its columns' order (any registered name may be
# added with --policies).
DEFAULT_POLICIES = ("none", "hj-pairwise", "hj-mip", "hj-rule", "orca", "lrcam")


@dataclass(frozen=True)
class Row:
    """One scene of the matrix.

    Attributes:
        name: the row's label in tables, unique ("difficult N=6", "frozen 2, moderate N=6").
        family: the group of rows it belongs to (difficult, moderate, random sparse, ...).
        scenario: a registered scenario name (``lrcam.scenarios.SCENARIOS``).
        agents: robots per episode, frozen ones included.
        options: further scenario options, as (name, value) pairs (hashable, sorted).
        max_episodes: (trials, repeats) at most, for rows too costly for the scoreboard's own
            (fleets); (0, 0): the scoreboard's. Its name says so.
        sim: overrides of the scoreboard's simulator settings, as (name, value) pairs
            (hashable, sorted): ``profile`` (a built-in robot's name, or several
            comma-separated: a team of mixed models) replaces the robots and with them the
            danger radii, fields of :data:`SIM_FIELDS` replace the SimConfig's,
            those of :data:`PROFILE_FIELDS` the robot profile's (:meth:`sim_config`); () keeps
            them.
    """

    name: str
    family: str
    scenario: str
    agents: int
    options: tuple[tuple[str, Any], ...] = ()
    max_episodes: tuple[int, int] = (0, 0)
    sim: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        known = (ROBOT_FIELD, *SIM_FIELDS, *PROFILE_FIELDS)
        unknown = sorted({k for k, _ in self.sim} - set(known))
        if unknown:
            raise ValueError(f"row {self.name!r}: unknown simulator overrides {unknown} (known: "
                             f"{', '.join(known)})")

    def sim_config(self, base: SimConfig) -> SimConfig:
        """``base`` with this row's overrides: the SimConfig's own fields replaced, and the
        profile's rate limits (``dataclasses.replace`` of ``base.profile``). A bad value is
        SimConfig's one-line ValueError."""
        own: dict[str, Any] = {k: v for k, v in self.sim if k in SIM_FIELDS}
        robot = dict(self.sim).get(ROBOT_FIELD)
        motors = {k: v for k, v in self.sim if k in PROFILE_FIELDS}
        if robot is not None or motors:  # other robots (their radii too), or their motors
            team = load_team(robot) if robot is not None else (base.team or (base.profile,))
            team = tuple(dataclasses.replace(m, **motors) for m in team)
            own.update(profile=team[0], team=team)
            if robot is not None:
                own["danger_radius"] = FROM_PROFILE
        return dataclasses.replace(base, **own) if own else base

    def episodes(self, trials: int, repeats: int) -> tuple[int, int]:
        """(trials, repeats) this row's cells run for the scoreboard's."""
        cap_t, cap_r = self.max_episodes
        return min(trials, cap_t or trials), min(repeats, cap_r or repeats)

    @property
    def filtered(self) -> int:
        """Robots that run the safety layer when fewer than all do (0 = all of them)."""
        return int(dict(self.options).get("num_filtered", 0))

    def scenario_options(self) -> dict[str, Any]:
        return {"num_agents": self.agents, **dict(self.options)}

    def slug(self) -> str:
        """The row's name as a file-name part."""
        keep = [c if c.isalnum() else "-" for c in self.name.lower()]
        return "-".join(p for p in "".join(keep).split("-") if p)


# Row.sim's names: the robot, SimConfig fields and the robot profile's (its motors' rate limits).
ROBOT_FIELD = "profile"
SIM_FIELDS = ("obs_delay", "cmd_delay", "pos_noise", "heading_noise")
PROFILE_FIELDS = ("accel_max", "alpha_max")


def _row(name: str, family: str, scenario: str, agents: int, **options: Any) -> Row:
    return Row(name, family, scenario, agents, tuple(sorted(options.items())))


# Timing rows (issue 36): (label, Row.sim) on each of TIMING_SCENES. 3.2 rad/s^2 is the
# angular acceleration limit of Nav2's velocity smoother in its TurtleBot3 configuration.
TIMINGS: tuple[tuple[str, dict[str, float]], ...] = (
    ("obs delay 0.1 s", {"obs_delay": 0.1}),
    ("obs delay 0.2 s", {"obs_delay": 0.2}),
    ("cmd delay 0.1 s", {"cmd_delay": 0.1}),
    ("rate limits 2.5 m/s^2, 10 rad/s^2", {"accel_max": 2.5, "alpha_max": 10.0}),
    ("rate limits 2.5 m/s^2, 3.2 rad/s^2 (Nav2 TB3)", {"accel_max": 2.5, "alpha_max": 3.2}),
)
TIMING_SCENES: tuple[tuple[str, str, int, dict[str, Any]], ...] = (
    ("random dense N=16", "random", 16, {"preset": "dense"}),
    ("difficult N=6", "difficult", 6, {}))


def timing_rows() -> list[Row]:
    """The timing family: every :data:`TIMINGS` entry on every :data:`TIMING_SCENES` scene."""
    out = []
    for label, sim in TIMINGS:
        for scene, scenario, n, opts in TIMING_SCENES:
            out.append(Row(f"{label}, {scene}", "timing", scenario, n,
                           tuple(sorted(opts.items())), sim=tuple(sorted(sim.items()))))
    return out


# Robot rows (issue 36): a team of another TurtleBot3 model, and one of burgers and waffle_pi in
# turn, on the timing family's scenes.
ROBOTS = ("waffle_pi", "burger,waffle_pi")


def robot_rows() -> list[Row]:
    """The robots family: every :data:`ROBOTS` model on every :data:`TIMING_SCENES` scene."""
    return [Row(f"{robot}, {scene}", "robots", scenario, n, tuple(sorted(opts.items())),
                sim=((ROBOT_FIELD, robot),))
            for robot in ROBOTS for scene, scenario, n, opts in TIMING_SCENES]


# Fleet rows (issue 37): the random squares at 256 and 1024 robots, with fewer episodes per cell
# (trials, repeats): one 1024-robot episode is as many robot-episodes as 100 of 10 robots.
FLEETS = ((256, (10, 1)), (1024, (2, 1)))


# Indoor rows (issue 35): each family with walls at its default size (lrcam.scenarios).
INDOOR = (("corridor", 8), ("doorway", 8), ("pillars", 6), ("clutter", 8), ("shelves", 16))


def rows(quick: bool = False) -> list[Row]:
    """The matrix: every row of the full scoreboard, or one or two per family (``quick``)."""
    out: list[Row] = []
    for n in (2, 3, 4, 5, 6, 8, 10, 12):
        out.append(_row(f"difficult N={n}", "difficult", "difficult", n))
    for n in (2, 3, 4, 5, 6, 7, 8):
        out.append(_row(f"moderate N={n}", "moderate", "moderate", n))
    for n in (8, 16, 32, 64):
        out.append(_row(f"random sparse N={n}", "random sparse", "random", n, preset="sparse"))
    for n in (16, 32):
        out.append(_row(f"random dense N={n}", "random dense", "random", n, preset="dense"))
    frozen_scenes: tuple[tuple[str, str, int, dict[str, Any]], ...] = (
        ("difficult N=6", "difficult", 6, {}), ("moderate N=6", "moderate", 6, {}),
        ("random sparse N=16", "random", 16, {"preset": "sparse"}))
    for k in (1, 2, 3):
        for label, scenario, n, opts in frozen_scenes:
            out.append(_row(f"frozen {k}, {label}", "frozen", scenario, n, num_frozen=k, **opts))
    for k in (1, 2, 3, 4, 5):
        out.append(_row(f"mixed K={k}, difficult N=6", "mixed", "difficult", 6,
                        num_filtered=k, filtered_random=True))
    for ctrl in ("path", "wanderer"):
        out.append(_row(f"{ctrl}, random sparse N=16", "default controllers", "random", 16,
                        preset="sparse", controllers=(ctrl,)))
    for n, (trials, repeats) in FLEETS:
        for preset in ("sparse", "dense"):
            out.append(Row(f"random {preset} N={n} ({trials} x {repeats})", "fleet", "random", n,
                           (("preset", preset),), (trials, repeats)))
    for scenario, n in INDOOR:
        out.append(_row(f"{scenario} N={n}", "indoor", scenario, n))
    out += timing_rows()
    out += robot_rows()
    if quick:
        keep = {"difficult N=2", "difficult N=6", "moderate N=4", "random sparse N=8",
                "random dense N=16", "frozen 1, difficult N=6", "mixed K=3, difficult N=6",
                "path, random sparse N=16", "wanderer, random sparse N=16",
                "random sparse N=256 (10 x 1)", "pillars N=6",
                "obs delay 0.2 s, random dense N=16", "waffle_pi, difficult N=6"}
        out = [r for r in out if r.name in keep]
    return out
