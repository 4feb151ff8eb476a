"""LR-CAM's observation (paper eqs. for O and o): per robot and step, a *frame* listing the other
robots' relative states, ordered so the most critical comes last, plus the history of frames and
actions the policy sees.

A frame of robot i is ``[M, F]`` for M neighbour slots (M = N - 1, or K with ``top_k``):
features ``(px, py, cos th, sin th, V_ij)`` of x_ij (the lrcam convention, j's noisy observed pose
in i's body frame) and its safety value, clipped to ``value_clip`` so far-away robots do not
dominate. Slots are sorted by *descending* V_ij, so the smallest V (the most critical neighbour)
is the last element the LSTM reads, as the paper asks; empty slots (padding, robots not in the
arena, neighbours cut by ``top_k``) have ``mask = False`` and sort to the front, where the encoder
skips them without touching its state, so padding never changes the encoding of a frame.

A frame has at least two slots, and a robot with a *single* neighbour in view (a pair, or a team
whose others have left) lists that neighbour twice, so the LSTM never reads a lone neighbour
from its zero state, an input no training with 2+ neighbours covers (the cause, the fix and the
measurements: docs/results/lrcam-history.md, "A single neighbour").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lrcam import env
from lrcam import reachability as hj
from lrcam.checks import int_in, non_negative_float, positive_float
from lrcam.config import SimConfig
from lrcam.env import EnvState
from lrcam.scenarios.base import EpisodeSpec

NUM_FEATURES = 5
MIN_SLOTS = 2  # a frame has at least this many slots, so one neighbour can be listed twice
MAX_SLOTS_DECLARED = 64  # the largest neighbour count a config or checkpoint may declare


@dataclass(frozen=True)
class ObservationConfig:
    """Attributes:
    top_k: keep only the K most critical neighbours (0 = all; the paper's Table I uses 6).
    value_clip: safety values above this are clipped (far is far) [m of value].
    horizon: neighbours whose safety value exceeds this are not observed at all (their slots
        are empty), so a robot in a crowd sees the few neighbours that can matter, as on the
        small circles it trained on, not a wall of far ones (0 = every neighbour is observed).
    history: frames in the observation (4 in the paper; 1 = the single-step ablation).
    action_history: past actions in the observation (3 in the paper; 0 with ``history = 1``).
    """

    top_k: int = 0
    value_clip: float = 2.0
    horizon: float = 0.0
    history: int = 4
    action_history: int = 3

    def __post_init__(self) -> None:
        int_in(self.top_k, "top_k", 0, MAX_SLOTS_DECLARED)
        positive_float(self.value_clip, "value_clip")
        non_negative_float(self.horizon, "horizon")
        int_in(self.history, "history", 1, 64)
        int_in(self.action_history, "action_history", 0, 64)

    def slots(self, num_agents: int) -> int:
        m = max(num_agents - 1, 1)
        return max(min(m, self.top_k) if self.top_k else m, MIN_SLOTS)


class Frame(NamedTuple):
    features: Array  # [..., M, F]
    mask: Array  # [..., M] bool, True = a real neighbour
    min_value: Array  # [...] smallest V_ij over the neighbours (+inf if none)
    min_distance: Array  # [...] smallest centre distance to a neighbour (+inf if none)


def frame(
    cfg: ObservationConfig,
    sim: SimConfig,
    spec: EpisodeSpec,
    state: EnvState,
    table: hj.ValueTable,
    slots: int,
) -> Frame:
    """Every robot's frame for the current step, [B, N, M, F]."""
    nb = env.neighbours(sim, spec, state)
    v = jnp.where(nb.mask, hj.values(table, nb.x), jnp.inf)
    return frame_from_pairs(cfg, nb.x, v, slots)


def frame_from_pairs(cfg: ObservationConfig, x: Array, v: Array, slots: int) -> Frame:
    """Build frames from relative states x [..., N, 3] and values v [..., N] (+inf = no robot)."""
    # Every neighbour counts for the gate and the metrics, whatever the frame shows.
    dist = jnp.where(jnp.isfinite(v), jnp.linalg.norm(x[..., :2], axis=-1), jnp.inf)
    min_value = jnp.min(v, axis=-1, initial=jnp.inf)
    min_distance = jnp.min(dist, axis=-1, initial=jnp.inf)
    if cfg.horizon:  # beyond the horizon: not observed
        v = jnp.where(v > cfg.horizon, jnp.inf, v)
    short = slots - v.shape[-1]
    if short > 0:  # fewer robots than slots (a lone robot): pad with "no robot"
        v = jnp.concatenate([v, jnp.full((*v.shape[:-1], short), jnp.inf, v.dtype)], axis=-1)
        x = jnp.concatenate([x, jnp.zeros((*x.shape[:-2], short, 3), x.dtype)], axis=-2)
    # The `slots` smallest values, most critical first; then reversed so it comes last.
    neg_top, idx = jax.lax.top_k(-v, slots)
    idx, sel_v = idx[..., ::-1], -neg_top[..., ::-1]
    if slots >= MIN_SLOTS:
        # A single neighbour in view is listed twice (module docstring).
        single = jnp.isfinite(sel_v[..., -1]) & ~jnp.isfinite(sel_v[..., -2])
        idx = idx.at[..., -2].set(jnp.where(single, idx[..., -1], idx[..., -2]))
        sel_v = sel_v.at[..., -2].set(jnp.where(single, sel_v[..., -1], sel_v[..., -2]))
    mask = jnp.isfinite(sel_v)
    sel_x = jnp.take_along_axis(x, idx[..., None], axis=-2)
    feats = jnp.stack(
        [
            sel_x[..., 0],
            sel_x[..., 1],
            jnp.cos(sel_x[..., 2]),
            jnp.sin(sel_x[..., 2]),
            jnp.minimum(jnp.where(mask, sel_v, 0.0), cfg.value_clip),
        ],
        axis=-1,
    )
    # Far neighbours: clip positions too, so a robot across the arena looks like "far".
    lim = 2.0 * cfg.value_clip
    feats = feats.at[..., :2].set(jnp.clip(feats[..., :2], -lim, lim))
    feats = jnp.where(mask[..., None], feats, 0.0)
    return Frame(features=feats, mask=mask, min_value=min_value, min_distance=min_distance)
