"""Adaptation to a new task (the paper's meta-test): a few iterations of the inner-loop update,
plain PPO on the new task alone, starting from the meta-trained parameters.

The new task may have more robots than any training task; the encoder's LSTM reads any number
of neighbour slots, and the decoder is rebuilt for the new slot count (its weights do not
depend on it), so the same parameters carry over. The new task may also be another robot
(``profile``): the same parameters, trained on its dynamics and its HJ table.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

from lrcam.config import PROFILES, SimConfig
from lrcam.learned.checkpoint import load_policy_checkpoint, trained_for
from lrcam.policy_options import checkpoint_info, trained_behind_shield
from lrcam.training.config import TrainConfig, config_from_dict
from lrcam.training.train import train


def trained_shield(meta: dict[str, Any]) -> dict[str, Any]:
    """The shield settings a checkpoint was trained with (:func:`lrcam.training.train.
    shield_info`), so that adapting it trains, and writes, a policy behind the same shield. A
    checkpoint from before they were recorded says only ``shield``: behind it, its steps the
    shield drove did not train the actor (``shield_actor = false``, every shipped shielded run;
    with them in, shielded runs collapsed: docs/results/lrcam-history.md, "The collapse")."""
    info = checkpoint_info(meta)
    shield = trained_behind_shield(meta)
    out: dict[str, Any] = {"shield": shield}
    if shield:
        out["shield_actor"] = info.get("shield_actor", False)
        if "shield_penalty" in info:
            out["shield_penalty"] = info["shield_penalty"]
    return out


def trained_profile(meta: dict[str, Any], path: str | Path) -> str:
    """The built-in profile a checkpoint was trained for (its recorded name, else the built-in
    with its v_max and w_max); a robot of its own is a one-line ValueError asking for its
    profile file."""
    recorded = meta["profile"]  # v_max and w_max checked present and positive on load
    name = recorded.get("name")
    if name in PROFILES and trained_for(recorded, PROFILES[name]):
        return str(name)
    for builtin, robot in PROFILES.items():
        if trained_for(recorded, robot):
            return builtin
    raise ValueError(f"checkpoint {str(path)!r} was trained for {name or 'a robot'} "
                     f"(v_max={recorded['v_max']}, w_max={recorded['w_max']}), not a built-in "
                     "profile: give the robot to adapt it to with --profile (its .toml file)")


def adapt(checkpoint: str | Path, scenario: str, agents: int, iterations: int, out: str | Path,
          progress: bool = True, sim: SimConfig | None = None,
          overrides: dict[str, Any] | None = None, profile: str | None = None) -> dict[str, Any]:
    """Adapt ``checkpoint`` to (scenario, agents) for ``iterations`` and write a policy to
    ``out``, trained and validated behind the shield the checkpoint was trained behind
    (:func:`trained_shield`). Returns the validation figures of the adapted policy.

    ``profile`` (a built-in name or a profile .toml file) is the robot to adapt to: the run
    starts from the checkpoint's weights and trains on that robot's dynamics, danger radius and
    HJ table, and the policy written records it. Default: the robot the checkpoint was trained
    for (:func:`trained_profile`). A ``sim`` given must run that robot."""
    agent, params, meta = load_policy_checkpoint(checkpoint)
    base = TrainConfig(model=agent.nets.cfg, observation=agent.obs, **trained_shield(meta))
    changes: dict[str, Any] = {
        "profile": profile if profile is not None else trained_profile(meta, checkpoint),
        "agents": (agents,),
        "scenarios": (scenario,),
        "meta": "multitask",  # one task: the plain PPO inner loop
        "iterations": iterations,
        "heatup_iterations": 0,
        "eval_every": max(iterations, 1),
        "checkpoint_every": max(iterations, 1),
        "envs_per_task": 32,
        "minibatches": 4,
        **(overrides or {}),
    }
    cfg = config_from_dict({**dataclasses.asdict(base), **changes})
    # Same weights for the new slot count (train() builds the agent from cfg); the target
    # critic starts equal to the critic.
    params = {**params, "target_critic": params["critic"]}
    out = Path(out)
    # The run folder sits beside the target, so the final rename never crosses filesystems.
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".lrcam-adapt-") as tmp:
        result = train(cfg, tmp, sim=sim, progress=progress, validation_counts=(agents,),
                       init_params=params)
        (Path(tmp) / "policy.msgpack").replace(out)
    return {k: v for k, v in result.items() if k.startswith(("val_", "iteration"))}
