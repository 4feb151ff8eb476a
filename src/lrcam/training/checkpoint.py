"""Train checkpoints (``lrcam-train``): everything to resume a run exactly (parameters,
optimiser state, PRNG key, iteration, agent-steps, wall time, the full training config, the best
validation score, the running episodes). Format, validation and policy checkpoints:
:mod:`lrcam.learned.checkpoint`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from lrcam.io import atomic_write_bytes
from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.agent import Agent
from lrcam.learned.checkpoint import (
    FORMAT_TRAIN,
    VERSION,
    CheckpointError,
    json_field,
    read_state,
    restore_arrays,
    to_numpy,
)
from lrcam.learned.model import Params
from lrcam.training.config import TrainConfig, config_from_dict


def make_agent(cfg: TrainConfig) -> Agent:
    return policy_ckpt.make_agent(cfg.model, cfg.observation, cfg.max_agents)


def save_train(path: str | Path, cfg: TrainConfig, params: Params, opt_state: Any, key: jax.Array,
               progress: dict[str, Any], profile: dict[str, Any], carry: Any = None) -> None:
    state = {
        "format": FORMAT_TRAIN,
        "version": VERSION,
        "config": json.dumps(cfg.to_dict()),
        "profile": json.dumps(profile),
        "progress": json.dumps(progress),
        "params": serialization.to_state_dict(to_numpy(params)),
        "opt_state": serialization.to_state_dict(to_numpy(opt_state)),
        "key": np.asarray(jax.random.key_data(key)),
    }
    if carry is not None:  # the running episodes, so a resumed run continues them exactly
        state["carry"] = serialization.to_state_dict(to_numpy(carry))
    atomic_write_bytes(path, serialization.msgpack_serialize(state))


def _train_state(p: Path) -> tuple[dict[str, Any], TrainConfig]:
    state = read_state(p)
    if state["format"] != FORMAT_TRAIN:
        raise CheckpointError(f"{str(p)!r} is a policy checkpoint; training needs a train one")
    try:
        cfg = config_from_dict(json_field(state, "config", p), f"checkpoint {str(p)!r}: config")
    except ValueError as err:
        raise CheckpointError(str(err)) from None
    return state, cfg


def read_config(path: str | Path) -> TrainConfig:
    """The training config a train checkpoint was made with."""
    return _train_state(Path(path))[1]


def read_progress(path: str | Path) -> dict[str, Any]:
    """The progress a train checkpoint was saved at (iteration, agent_steps, wall_s, ...)."""
    p = Path(path)
    _train_state(p)  # a policy checkpoint or a broken one is refused as load_train refuses it
    return dict(json_field(read_state(p), "progress", p))


def read_profile(path: str | Path) -> Any:
    """The robot a train checkpoint recorded (``train.profile_dict``), read without its arrays."""
    p = Path(path)
    _train_state(p)
    return json_field(read_state(p), "profile", p)


def load_train(path: str | Path, opt_template_fn: Any) -> dict[str, Any]:
    """A train checkpoint: config, params, opt_state, key, progress, profile."""
    p = Path(path)
    state, cfg = _train_state(p)
    agent = make_agent(cfg)
    # Shapes only (nothing to compute or compile): the stored arrays are the values.
    template = jax.eval_shape(agent.nets.init, jax.random.key(0))
    params = restore_arrays(template, state.get("params"), p, "parameters")
    opt_state = restore_arrays(jax.eval_shape(lambda q: opt_template_fn(cfg, q), params),
                               state.get("opt_state"), p, "optimiser state")
    try:
        key = jax.random.wrap_key_data(jnp.asarray(state["key"], jnp.uint32))
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"checkpoint {str(p)!r}: PRNG key is missing or broken") from None
    return {
        "config": cfg,
        "agent": agent,
        "params": params,
        "opt_state": opt_state,
        "key": key,
        "progress": json_field(state, "progress", p),
        "profile": json_field(state, "profile", p),
        "carry": state.get("carry"),
    }
