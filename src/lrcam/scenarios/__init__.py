"""Scenarios: one module each (``difficult``, ``moderate``, ``crossing``, ``random``,
``warehouse``, ``custom``; indoors, with walls: ``corridor`` and ``doorway`` (both
:mod:`~lrcam.scenarios.rooms`), ``pillars``, ``clutter``, ``shelves``) with the same hooks.

A new scenario is one new module with a frozen config dataclass (deriving
:class:`~lrcam.scenarios.base.ScenarioConfig`), ``validate(cfg, sim)`` and
``sample(key, cfg, sim, num_envs) -> EpisodeSpec``, plus one line in ``SCENARIOS``.
"""

from __future__ import annotations

import dataclasses
from types import ModuleType
from typing import Any

import jax
from jax import Array

from lrcam.config import SimConfig
from lrcam.scenarios import (
    clutter,
    crossing,
    custom,
    difficult,
    moderate,
    pillars,
    random,
    rooms,
    shelves,
    warehouse,
)
from lrcam.scenarios.base import (
    EpisodeSpec,
    ScenarioConfig,
    check_spec,
    choose_filtered,
    pad_spec,
)

# The key of the mixed-team draw is folded out of the scenario's key, so that asking for a mixed
# team leaves the episodes (starts, goals, frozen robots) exactly as they were.
_TEAM_STREAM = 0x7EA1

SCENARIOS: dict[str, tuple[type[ScenarioConfig], ModuleType]] = {
    "difficult": (difficult.DifficultConfig, difficult),
    "moderate": (moderate.ModerateConfig, moderate),
    "crossing": (crossing.CrossingConfig, crossing),
    "random": (random.RandomConfig, random),
    "warehouse": (warehouse.WarehouseConfig, warehouse),
    "custom": (custom.CustomConfig, custom),
    "corridor": (rooms.CorridorConfig, rooms),
    "doorway": (rooms.DoorwayConfig, rooms),
    "pillars": (pillars.PillarsConfig, pillars),
    "clutter": (clutter.ClutterConfig, clutter),
    "shelves": (shelves.ShelvesConfig, shelves),
}


def make_config(name: str, **options: Any) -> ScenarioConfig:
    """A scenario config by name; options that are None keep their defaults."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})")
    cls, _ = SCENARIOS[name]
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(options) - fields
    if unknown:
        raise ValueError(f"scenario {name!r} has no option(s) {sorted(unknown)}")
    return cls(**{k: v for k, v in options.items() if v is not None})


def module_of(cfg: ScenarioConfig) -> ModuleType:
    for cls, mod in SCENARIOS.values():
        if type(cfg) is cls:
            return mod
    raise ValueError(f"not a registered scenario config: {type(cfg).__name__}")


def validate(cfg: ScenarioConfig, sim: SimConfig) -> None:
    module_of(cfg).validate(cfg, sim)
    cfg.validate_team()


def sample(key: Array, cfg: ScenarioConfig, sim: SimConfig, num_envs: int) -> EpisodeSpec:
    """Draw ``num_envs`` episodes; the same key gives the same episodes. The mixed-team
    options (``num_filtered``, ``filtered_random``) are applied here, for every scenario. A
    scene beyond the bounds of :mod:`lrcam.limits` (more than MAX_AGENTS robots, a time limit of
    more than MAX_EPISODE_STEPS steps) is a one-line ValueError."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"number of environments must be an integer >= 1, got {num_envs!r}")
    cfg.validate_team()
    spec = module_of(cfg).sample(key, cfg, sim, num_envs)
    check_spec(sim, spec)
    return choose_filtered(jax.random.fold_in(key, _TEAM_STREAM), cfg, spec)


__all__ = [
    "SCENARIOS",
    "EpisodeSpec",
    "ScenarioConfig",
    "make_config",
    "pad_spec",
    "sample",
    "validate",
]
