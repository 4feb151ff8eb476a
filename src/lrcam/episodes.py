"""Rollouts: episodes run through the simulator (:mod:`lrcam.env`) under a policy
(:mod:`lrcam.protocol`), as one jit-compiled ``lax.scan`` (:func:`rollout`) or in chunks of
:data:`ROLLOUT_CHUNK` steps until every episode has ended (:func:`run_episodes`), with an
optional per-step record (:class:`Trajectory`).
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lrcam.config import SimConfig
from lrcam.env import TRAVELLING, EnvState, default_commands, max_steps, reset, step
from lrcam.limits import check_memory
from lrcam.protocol import (
    PolicyFn,
    PolicyInit,
    follow_default,
    no_memory,
    observed_input,
    policy_step,
)
from lrcam.scenarios.base import EpisodeSpec


class Trajectory(NamedTuple):
    """Per-step record of a rollout, time-major: pose [T+1, B, N, 3] (initial pose first),
    overriding [T, B, N] (robots travelling on the step whose command was not their default
    controller's: a finished robot never overrides), status [T+1, B, N]."""

    pose: Array
    overriding: Array
    status: Array


def _begin(sim: SimConfig, spec: EpisodeSpec, key: Array, params: Any,
           policy_init: PolicyInit, noise_keys: Array | None = None) -> tuple:
    """The scan carry of fresh episodes: (state, policy memory, key); noise from a key split
    off ``key`` or from ``noise_keys`` [B]."""
    key, reset_key = jax.random.split(key)
    state = reset(sim, spec, reset_key if noise_keys is None else noise_keys)
    return state, policy_init(params, sim, spec), key


def _scan(sim: SimConfig, spec: EpisodeSpec, carry: tuple, policy: PolicyFn, num_steps: int,
          record: bool, params: Any) -> tuple[tuple, tuple]:
    """``num_steps`` steps from ``carry``; the key travels in the carry, so splitting a run into
    several scans draws exactly the numbers one long scan would."""

    def body(c: tuple, _: None) -> tuple[tuple, tuple]:
        st, mem, k = c
        k, sub = jax.random.split(k)
        inp = observed_input(sim, spec, st, default_commands(sim, spec, st))
        command, overriding, mem = policy_step(policy, params, inp, mem, sub)
        travelling = st.status == TRAVELLING
        st, _info = step(sim, spec, st, command, overriding)
        rec = (st.pose, overriding & travelling, st.status) if record else ()
        return (st, mem, k), rec

    # unroll=2 measured ~6% faster than 1 (and than 4 or 8) for B = 1024, N = 6 on default
    # controllers; a policy with memory (LR-CAM) is big enough that unrolling gains nothing and
    # only lengthens compilation (about 25 %).
    stateful = jax.tree_util.tree_leaves(carry[1]) != []
    return jax.lax.scan(body, carry, None, length=num_steps, unroll=1 if stateful else 2)


def _trajectory(first: EnvState, recs: tuple) -> Trajectory:
    pose = jnp.concatenate([first.pose[None], recs[0]], axis=0)
    status = jnp.concatenate([first.status[None], recs[2]], axis=0)
    return Trajectory(pose=pose, overriding=recs[1], status=status)


@partial(jax.jit, static_argnames=("sim", "policy", "num_steps", "record", "policy_init"))
def rollout(
    sim: SimConfig,
    spec: EpisodeSpec,
    key: Array,
    policy: PolicyFn = follow_default,
    num_steps: int = 128,
    record: bool = False,
    params: Any = None,
    policy_init: PolicyInit = no_memory,
) -> tuple[EnvState, Trajectory | None]:
    """Reset and run ``num_steps`` steps as one ``lax.scan``. Finished episodes just idle.

    With ``record`` the per-step poses, override flags and statuses come back as a Trajectory.
    """
    carry = _begin(sim, spec, key, params, policy_init)
    (state_final, _, _), recs = _scan(sim, spec, carry, policy, num_steps, record, params)
    return state_final, (_trajectory(carry[0], recs) if record else None)


# run_episodes runs episodes of any length as repeated scans of this many steps, so one
# compilation per policy and batch shape serves every time limit (a scan of the exact length
# recompiled for almost every batch: most of an evaluation's time went to XLA).
ROLLOUT_CHUNK = 128

_begin_jit = jax.jit(_begin, static_argnames=("sim", "policy_init"))


@partial(jax.jit, static_argnames=("sim", "policy", "record"))
def _chunk(sim: SimConfig, spec: EpisodeSpec, carry: tuple, policy: PolicyFn, record: bool,
           params: Any) -> tuple[tuple, tuple]:
    return _scan(sim, spec, carry, policy, ROLLOUT_CHUNK, record, params)


def trajectory_bytes(spec: EpisodeSpec, num_steps: int) -> int:
    """Memory a recorded Trajectory of ``num_steps`` steps takes, twice over (the recorded
    chunks and their concatenation are alive together)."""
    robots = spec.num_envs * spec.num_agents
    per_step = robots * (3 * 4 + 4 + 1)  # pose float32 x 3, status int32, overriding bool
    return 2 * (num_steps + 1) * per_step


def check_recording(spec: EpisodeSpec, num_steps: int) -> None:
    """Refuse a recording that would not fit in memory (one line with the figures)."""
    check_memory(trajectory_bytes(spec, num_steps),
                 f"recording {spec.num_envs:,} episodes x {spec.num_agents} robots x "
                 f"{num_steps:,} steps")


def pad_trajectory(recs: tuple, num_steps: int) -> tuple:
    """(poses, overriding, statuses) of the steps run, as numpy arrays, extended to
    ``num_steps`` steps the way the steps after every episode's end would record them: poses
    and statuses repeat the last, nobody overrides."""
    pose, over, status = (np.asarray(r) for r in recs)
    extra = num_steps - over.shape[0]
    if extra <= 0:
        return pose[: num_steps + 1], over[:num_steps], status[: num_steps + 1]

    def repeat_last(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, np.repeat(a[-1:], extra, axis=0)])

    idle = np.zeros((extra, *over.shape[1:]), bool)
    return repeat_last(pose), np.concatenate([over, idle]), repeat_last(status)


def _any_travelling(state: EnvState) -> bool:
    """Whether a robot of the batch still travels: a host bool, so asking waits for the step
    that made ``state`` (which is what lets Ctrl-C act between chunks)."""
    return bool(jnp.any(state.status == TRAVELLING))


def run_episodes(
    sim: SimConfig,
    spec: EpisodeSpec,
    key: Array,
    policy: PolicyFn = follow_default,
    record: bool = False,
    params: Any = None,
    policy_init: PolicyInit = no_memory,
    noise_keys: Array | None = None,
) -> tuple[EnvState, Trajectory | None]:
    """Run every episode of the batch to its time limit, in chunks of ``ROLLOUT_CHUNK`` steps.

    The outcome is that of ``rollout(num_steps=max_steps(sim, spec))``: statuses, poses and every
    tally of the stats are the same, and so is the recording. Each chunk is waited for before
    the next is started (so Ctrl-C acts between chunks, not after a whole queue of them), and
    the run stops after the chunk at whose end no robot travels any more: later steps would
    change nothing (finished robots idle), except the returned state's step counter, noise key,
    waypoint indices and policy memory, which are those of the last step run. A recording is
    padded to the full length as those steps would record it (:func:`pad_trajectory`), and one
    that would not fit in memory is refused before the run (:func:`check_recording`).
    ``noise_keys`` [B]: one noise key per episode, so that each runs as it would in any batch
    (for policies that draw nothing from their own key, as every greedy policy here)."""
    num_steps = max_steps(sim, spec)
    if record:
        check_recording(spec, num_steps)
    carry = _begin_jit(sim, spec, key, params, policy_init, noise_keys)
    first = carry[0]
    recs = []
    for _ in range(-(-num_steps // ROLLOUT_CHUNK)):
        carry, rec = _chunk(sim, spec, carry, policy, record, params)
        recs.append(rec)
        if not _any_travelling(carry[0]):
            break
    if not record:
        return carry[0], None
    joined = tuple(jnp.concatenate([r[i] for r in recs]) for i in range(3))
    pose, over, status = pad_trajectory(
        (jnp.concatenate([first.pose[None], joined[0]]), joined[1],
         jnp.concatenate([first.status[None], joined[2]])), num_steps)
    return carry[0], Trajectory(jnp.asarray(pose), jnp.asarray(over), jnp.asarray(status))
