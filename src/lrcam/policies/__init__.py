"""Policies: who steers each robot. One file per policy, one line each in ``REGISTRY``.

Every policy has one call, so they are interchangeable in simulate, evaluate, compare and the
ROS node: ``act(params, inp, memory, key) -> (command [B, N, 2], overriding [B, N], memory)``
with ``inp`` a :class:`lrcam.protocol.PolicyInput` (sim, spec, state, default commands) and
``memory`` made by ``init(params, sim, spec)`` (``()`` for a policy that keeps nothing).

- A *jittable* policy is a pure JAX function; the rollout runs it inside one ``lax.scan`` with
  ``params`` (a pytree: an HJ table, network weights) passed as traced arguments.
- A *host* policy (one that calls HiGHS or ORCA) runs in a Python loop over time steps with the
  same call; it may keep per-batch state of its own, built by ``reset(sim, spec)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from lrcam.config import SimConfig
from lrcam.options import build
from lrcam.policy_options import OPTIONS, NoOptions
from lrcam.protocol import PolicyFn, PolicyInit, follow_default, no_memory
from lrcam.robots import one_model
from lrcam.scenarios.base import EpisodeSpec


@dataclass(frozen=True, eq=False)
class Policy:
    """A policy ready to run.

    Attributes:
        name: registry name (shown in tables).
        act: ``(params, inp, memory, key) -> (command [B,N,2], overriding [B,N], memory)``
            (:data:`lrcam.protocol.PolicyFn`); host policies may return numpy arrays.
        params: pytree handed to ``act`` (None for parameter-free policies).
        jittable: ``act`` is pure JAX and may be compiled into the rollout.
        reset: host policies only: called with ``(sim, spec)`` before each batch of episodes.
        init: ``(params, sim, spec) -> memory`` before the first step (default: no memory).
        options: the options it was made with, every default filled in (an instance of its
            class in :data:`lrcam.policy_options.OPTIONS`; None where a factory gives none).
    """

    name: str
    act: PolicyFn
    params: Any = None
    jittable: bool = True
    reset: Callable[[SimConfig, EpisodeSpec], None] | None = None
    init: PolicyInit = no_memory
    options: Any = None


# A factory: (simulator settings, the policy's options: an instance of its OPTIONS class) -> Policy.
PolicyFactory = Callable[[SimConfig, Any], Policy]


def _none(sim: SimConfig, opts: NoOptions) -> Policy:
    return Policy("none", follow_default)


def _lazy(module: str, factory_name: str = "make") -> PolicyFactory:
    """A factory that imports its policy module on first use (keeps `lrcam --help` fast)."""

    def factory(sim: SimConfig, opts: Any) -> Policy:
        import importlib

        mod = importlib.import_module(f"lrcam.policies.{module}")
        made: Policy = getattr(mod, factory_name)(sim, opts)
        return made

    return factory


REGISTRY: dict[str, PolicyFactory] = {
    "none": _none,
    "hj-pairwise": _lazy("hj_pairwise"),
    "hj-mip": _lazy("hj_mip"),
    "hj-rule": _lazy("hj_rule"),
    "orca": _lazy("orca", "make_orca"),
    "orca-full-speed": _lazy("orca", "make_orca_full_speed"),
    "lrcam": _lazy("lrcam"),
    "lrcam-shield": _lazy("lrcam", "make_shield"),
}


# The policies that run a team of mixed robot models (SimConfig.team); make_policy refuses the
# others on one (a user's policy that loads one table, registered without mixed_models).
MIXED_MODELS: set[str] = {"none", "orca", "orca-full-speed", "hj-pairwise", "hj-rule", "hj-mip",
                          "lrcam", "lrcam-shield"}


def register_policy(name: str, factory: PolicyFactory, options: type = NoOptions,
                    mixed_models: bool = False) -> None:
    """Add a policy: ``factory(sim, opts)`` with ``opts`` an instance of the frozen dataclass
    ``options`` (its fields are the policy's keyword options); ``mixed_models``: it runs a team
    of mixed robot models too (:data:`MIXED_MODELS`)."""
    REGISTRY[name] = factory
    OPTIONS[name] = options
    if mixed_models:
        MIXED_MODELS.add(name)
    else:
        MIXED_MODELS.discard(name)


def policy_names() -> list[str]:
    return list(REGISTRY)


def make_policy(name: str, sim: SimConfig, **options: Any) -> Policy:
    """Build a policy by name for the given simulator settings. ``options`` are the fields of
    its options class (:data:`lrcam.policy_options.OPTIONS`); any other name is refused with one
    line naming it, and so is a team of mixed robot models for a policy not in
    :data:`MIXED_MODELS`."""
    if name not in REGISTRY:
        raise ValueError(f"unknown policy {name!r} (known: {', '.join(REGISTRY)})")
    if name not in MIXED_MODELS:
        runs = [n for n in REGISTRY if n in MIXED_MODELS]
        one_model(sim, f"policy {name!r}", ", ".join(runs[:-1]) + " or " + runs[-1]
                  if len(runs) > 1 else "".join(runs))
    opts = build(OPTIONS[name], options, f"policy {name!r}")
    made = REGISTRY[name](sim, opts)
    return made if made.options is not None else dataclasses.replace(made, options=opts)
