"""Policies: who steers each robot. One file per policy, one line each in ``REGISTRY``.

Every policy has one call, so they are interchangeable in simulate, evaluate, compare and the
ROS node: ``act(params, inp, memory, key) -> (command [B, N, 2], overriding [B, N], memory)``
with ``inp`` a :class:`lrcam.env.PolicyInput` (sim, spec, state, default commands) and
``memory`` made by ``init(params, sim, spec)`` (``()`` for a policy that keeps nothing).

- A *jittable* policy is a pure JAX function; the rollout runs it inside one ``lax.scan`` with
  ``params`` (a pytree: an HJ table, network weights) passed as traced arguments.
- A *host* policy (one that calls HiGHS or ORCA) runs in a Python loop over time steps with the
  same call; it may keep per-batch state of its own, built by ``reset(sim, spec)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from lrcam.config import SimConfig
from lrcam.env import PolicyFn, PolicyInit, follow_default, no_memory
from lrcam.scenarios.base import EpisodeSpec


@dataclass(frozen=True, eq=False)
class Policy:
    """A policy ready to run.

    Attributes:
        name: registry name (shown in tables).
        act: ``(params, inp, memory, key) -> (command [B,N,2], overriding [B,N], memory)``
            (:data:`lrcam.env.PolicyFn`); host policies may return numpy arrays.
        params: pytree handed to ``act`` (None for parameter-free policies).
        jittable: ``act`` is pure JAX and may be compiled into the rollout.
        reset: host policies only: called with ``(sim, spec)`` before each batch of episodes.
        init: ``(params, sim, spec) -> memory`` before the first step (default: no memory).
    """

    name: str
    act: PolicyFn
    params: Any = None
    jittable: bool = True
    reset: Callable[[SimConfig, EpisodeSpec], None] | None = None
    init: PolicyInit = no_memory


PolicyFactory = Callable[..., Policy]


def _none(sim: SimConfig, **options: Any) -> Policy:
    return Policy("none", follow_default)


def _lazy(module: str, factory_name: str = "make") -> PolicyFactory:
    """A factory that imports its policy module on first use (keeps `lrcam --help` fast)."""

    def factory(sim: SimConfig, **options: Any) -> Policy:
        import importlib

        mod = importlib.import_module(f"lrcam.policies.{module}")
        made: Policy = getattr(mod, factory_name)(sim, **options)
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


def register_policy(name: str, factory: PolicyFactory) -> None:
    REGISTRY[name] = factory


def policy_names() -> list[str]:
    return list(REGISTRY)


def make_policy(name: str, sim: SimConfig, **options: Any) -> Policy:
    """Build a policy by name for the given simulator settings (options: policy-specific)."""
    if name not in REGISTRY:
        raise ValueError(f"unknown policy {name!r} (known: {', '.join(REGISTRY)})")
    return REGISTRY[name](sim, **options)
