"""Policy checkpoints as msgpack (no code runs on load), written atomically, validated on read.

Two kinds, both one msgpack map with ``format`` and ``version`` fields:

- ``lrcam-policy``: what deployment needs (network parameters, the agent's model and
  observation settings, the robot profile and radius it was trained for);
- ``lrcam-train`` (written by ``lrcam.training.checkpoint``): everything to resume a run; it is
  also accepted wherever a policy is.

A file that is not msgpack, lacks a field, has another format or version, or whose parameter
shapes do not match its own settings, raises :class:`CheckpointError` naming the file and the
problem.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from lrcam.checks import int_in, positive_float
from lrcam.config import PROFILES, RobotProfile
from lrcam.io import atomic_write_bytes
from lrcam.learned.agent import Agent
from lrcam.learned.model import ModelConfig, Networks, Params
from lrcam.learned.observation import MAX_SLOTS_DECLARED, ObservationConfig

FORMAT_TRAIN = "lrcam-train"
FORMAT_POLICY = "lrcam-policy"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that is corrupt or does not fit; the message names the file."""


def make_agent(model: ModelConfig, obs: ObservationConfig, max_agents: int) -> Agent:
    """The agent for a model and observation trained on teams of up to ``max_agents``."""
    nets = Networks(model, obs.slots(max_agents), obs.history, obs.action_history)
    return Agent(nets=nets, obs=obs)


def to_numpy(tree: Any) -> Any:
    return jax.tree_util.tree_map(lambda x: np.asarray(x), tree)

def save_policy(path: str | Path, agent: Agent, params: Params, profile: dict[str, Any],
                info: dict[str, Any] | None = None) -> None:
    net = {k: v for k, v in params.items() if k != "target_critic"}
    state = {
        "format": FORMAT_POLICY,
        "version": VERSION,
        "model": json.dumps(dataclasses.asdict(agent.nets.cfg)),
        "observation": json.dumps(dataclasses.asdict(agent.obs)),
        "slots": agent.nets.slots,
        "profile": json.dumps(profile),
        "info": json.dumps(info or {}),
        "params": serialization.to_state_dict(to_numpy(net)),
    }
    atomic_write_bytes(path, serialization.msgpack_serialize(state))


def read_state(path: Path) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist") from None
    try:
        state = serialization.msgpack_restore(raw)
    except Exception as err:  # msgpack raises several types for garbage
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt ({type(err).__name__})"
        ) from None
    if not isinstance(state, dict) or state.get("format") not in (FORMAT_TRAIN, FORMAT_POLICY):
        raise CheckpointError(f"{str(path)!r} is not an lrcam checkpoint")
    if state.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format version {state.get('version')!r}, "
            f"this lrcam reads {VERSION}"
        )
    return state


def json_field(state: dict[str, Any], key: str, path: Path) -> Any:
    try:
        return json.loads(state[key])
    except (KeyError, TypeError, json.JSONDecodeError):
        raise CheckpointError(f"checkpoint {str(path)!r}: field {key!r} is missing or broken"
                              ) from None


def restore_arrays(template: Any, stored: Any, path: Path, what: str) -> Any:
    """Stored arrays into the template's structure, checking every shape, dtype and value (the
    template's leaves may be arrays or ``jax.ShapeDtypeStruct``)."""
    flat_t = jax.tree_util.tree_flatten_with_path(serialization.to_state_dict(template))[0]
    if not isinstance(stored, dict):
        raise CheckpointError(f"checkpoint {str(path)!r}: {what} are missing")
    try:
        restored = serialization.from_state_dict(template, stored)
    except (KeyError, ValueError, TypeError, AttributeError) as err:
        raise CheckpointError(
            f"checkpoint {str(path)!r}: {what} do not match the model ({err})"
        ) from None
    flat_r = jax.tree_util.tree_flatten_with_path(serialization.to_state_dict(restored))[0]
    if [kp for kp, _ in flat_r] != [kp for kp, _ in flat_t]:  # e.g. a table where an array is
        extra = sorted({jax.tree_util.keystr(kp) for kp, _ in flat_r}
                       - {jax.tree_util.keystr(kp) for kp, _ in flat_t})
        raise CheckpointError(f"checkpoint {str(path)!r}: {what} do not match the model "
                              f"(unexpected {extra[0] if extra else 'layout'})")
    for (kp, t), (_, r) in zip(flat_t, flat_r, strict=True):
        name = jax.tree_util.keystr(kp)
        if np.shape(t) != np.shape(r):
            raise CheckpointError(
                f"checkpoint {str(path)!r}: {what} {name} has shape {np.shape(r)}, "
                f"the model needs {np.shape(t)}"
            )
        want, have = np.dtype(t.dtype), np.asarray(r).dtype
        if have != want:
            raise CheckpointError(f"checkpoint {str(path)!r}: {what} {name} is {have}, "
                                  f"the model needs {want}")
        if have.kind == "f" and not np.all(np.isfinite(r)):
            raise CheckpointError(f"checkpoint {str(path)!r}: {what} {name} holds NaN or "
                                  "infinity")
    return jax.tree_util.tree_map(jnp.asarray, restored)


def _check_profile(profile: Any, path: Path) -> None:
    """The robot a checkpoint was trained for: a map with positive v_max and w_max (without them
    a network trained for one robot would run on any other unchecked)."""
    try:
        if not isinstance(profile, dict):
            raise ValueError(f"profile must be a map, got {profile!r}")
        for name in ("v_max", "w_max"):
            if name not in profile:
                raise ValueError(f"its profile lacks {name} (the robot it was trained for)")
            positive_float(profile[name], f"profile {name}")
    except ValueError as err:
        raise CheckpointError(f"checkpoint {str(path)!r}: {err}") from None


# The shipped starting point for another robot (source checkout: configs/; docs/lrcam.md,
# "Another robot model") and where the commands below put its run.
ADAPT_CONFIG = "configs/waffle_pi_adapt.toml"


def trained_for(profile: dict[str, Any], robot: RobotProfile) -> bool:
    """Whether a checkpoint's recorded profile (checked on load: v_max and w_max present and
    positive) is the robot's: the same v_max and w_max, what the network's inputs and the HJ
    table depend on."""
    return bool(np.isclose(profile["v_max"], robot.v_max)
                and np.isclose(profile["w_max"], robot.w_max))


def _profile_flag(robot: RobotProfile) -> str:
    """``--profile`` for a robot: its built-in name, or a profile file to write for it."""
    if PROFILES.get(robot.name) == robot:
        return robot.name
    return (f"PROFILE.toml (a profile file with v_max = {robot.v_max}, w_max = {robot.w_max}, "
            f"radius = {robot.radius_m})")


def check_trained_for(path: str | Path, profile: dict[str, Any], robot: RobotProfile) -> None:
    """Refuse a checkpoint whose recorded ``profile`` is not ``robot`` (:func:`trained_for`)
    with one line that names both robots and the commands that make a checkpoint for this
    one: ``lrcam train --profile ... --config`` :data:`ADAPT_CONFIG` ``--init`` the refused
    checkpoint (a short fine-tune, resumable), then ``--checkpoint`` the run's best policy; or
    a policy that needs no training."""
    if trained_for(profile, robot):
        return
    flag = _profile_flag(robot)
    folder = "runs/" + "".join(c if c.isalnum() or c in "-_." else "_" for c in robot.name)
    name = profile.get("name", "an unnamed robot")
    raise ValueError(
        f"checkpoint {str(path)!r} was trained for {name} (v_max={profile['v_max']}, "
        f"w_max={profile['w_max']}), not profile {robot.name} (v_max={robot.v_max}, "
        f"w_max={robot.w_max}): fine-tune it with `lrcam train --profile {flag} --config "
        f"{ADAPT_CONFIG} --init {shlex.quote(str(path))} --out {folder}` (resumable) and pass "
        f"`--checkpoint {folder}/best.msgpack`, or take policy hj-pairwise (or orca), "
        "which needs no training")


def _train_agent(cfg: Any, path: Path) -> Agent:
    """The agent of a train checkpoint's config (its model, observation and largest team)."""
    try:
        fields: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v)
                                  for k, v in cfg.get("model", {}).items()}
        model = ModelConfig(**fields)
        obs = ObservationConfig(**cfg.get("observation", {}))
        return make_agent(model, obs, max(int(n) for n in cfg["agents"]))
    except (TypeError, ValueError, KeyError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {str(path)!r}: settings are broken ({err})") from None


def load_policy_checkpoint(path: str | Path) -> tuple[Agent, Params, dict[str, Any]]:
    """(agent, network params, meta) from a policy or train checkpoint."""
    p = Path(path)
    state = read_state(p)
    if state["format"] == FORMAT_TRAIN:
        cfg = json_field(state, "config", p)
        agent = _train_agent(cfg, p)
        meta = {"profile": json_field(state, "profile", p),
                "progress": json_field(state, "progress", p),
                # checked where it is read (lrcam.policy_options, lrcam.training.adapt)
                "info": {k: cfg[k] for k in ("shield", "shield_penalty", "shield_actor")
                         if k in cfg} if isinstance(cfg, dict) else cfg}
    else:
        model_fields = json_field(state, "model", p)
        obs_fields = json_field(state, "observation", p)
        try:
            if not isinstance(model_fields, dict) or not isinstance(obs_fields, dict):
                raise ValueError("model and observation must be maps")
            fields: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v)
                                      for k, v in model_fields.items()}
            model = ModelConfig(**fields)
            obs = ObservationConfig(**obs_fields)
            slots = int_in(state["slots"], "slots", 1, MAX_SLOTS_DECLARED)
        except (TypeError, ValueError, KeyError, AttributeError) as err:
            raise CheckpointError(f"checkpoint {str(p)!r}: settings are broken ({err})") from None
        agent = Agent(Networks(model, slots, obs.history, obs.action_history), obs)
        meta = {"profile": json_field(state, "profile", p), "info": json_field(state, "info", p)}
    _check_profile(meta["profile"], p)
    # The parameters' shapes and dtypes without building the network (tracing only: a first
    # initialisation in a process costs seconds of compilation).
    template = jax.eval_shape(agent.nets.init, jax.random.key(0))
    net_t = {k: v for k, v in template.items() if k != "target_critic"}
    stored = state.get("params")
    if isinstance(stored, dict):
        stored = {k: v for k, v in stored.items() if k != "target_critic"}
    params = restore_arrays(net_t, stored, p, "parameters")
    params["target_critic"] = params["critic"]
    return agent, params, meta
