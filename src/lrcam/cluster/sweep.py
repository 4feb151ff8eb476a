"""The runs of a training sweep (``lrcam sweep``): one per seed and ``--set`` combination, each
in ``DIR/runs/NAME`` exactly as ``lrcam train`` writes it; which of them are finished; and how
one is trained or continued (:func:`train_run`, what a Ray Tune trial calls). The summary is
:mod:`lrcam.cluster.summary`, the Tune glue :mod:`lrcam.cluster.tune`; nothing here imports
Ray. docs/cluster.md is the reference.
"""

from __future__ import annotations

import copy
import itertools
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrcam.io import read_toml
from lrcam.training.config import TrainConfig, config_from_dict


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its folder name, seed, the ``--set`` values that vary across the
    sweep (key, value), the full training config, and the policy it starts from (``--init``;
    None: a fresh initialisation)."""

    name: str
    seed: int
    varied: tuple[tuple[str, Any], ...]
    config: TrainConfig
    init: str | None = None


def parse_set(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE in TOML (3e-4, true, "hj", [3, 4]); KEY may be ``model.NAME``."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[a-z_]+(\.[a-z_]+)?", key):
        raise ValueError(f"--set {text!r}: expected KEY=VALUE (e.g. lr_actor=1e-4)")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()  # a bare word (e.g. reward=distance) is a string
    if key == "seed":
        raise ValueError("--set seed: the seeds are given by --seeds")
    return key, parsed


def _apply(data: dict[str, Any], key: str, value: Any) -> None:
    table, _, name = key.rpartition(".")
    target = data.setdefault(table, {}) if table else data
    if not isinstance(target, dict):
        raise ValueError(f"--set {key}: {table!r} is not a table of the config")
    target[name] = value


def _label(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "-".join(_label(v) for v in value)
    return re.sub(r"[^A-Za-z0-9.+-]", "-", f"{value:g}" if isinstance(value, float) else
                  str(value).lower())


def plan_runs(config: str | None, seeds: list[int], sets: list[str], init: str | None = None
              ) -> list[RunSpec]:
    """Every run of the sweep, combinations of the ``--set`` values in the order given, seeds
    innermost. A key given once applies to every run; a key given several times is swept (and
    named in the runs' folder names). Each config is checked here (one-line ValueError);
    ``init`` (the policy every new run starts from) is made absolute, since the trials run in
    other folders, and checked by :func:`check_init`."""
    if init is not None:
        init = str(Path(init).resolve())
    base = read_toml(config, "config file") if config else {}
    where = Path(config).name if config else "config"
    values: dict[str, list[Any]] = {}
    for text in sets:
        key, value = parse_set(text)
        values.setdefault(key, []).append(value)
    keys = list(values)
    runs = []
    for combo in itertools.product(*values.values()):
        varied = tuple((k, v) for k, v in zip(keys, combo, strict=True) if len(values[k]) > 1)
        for seed in seeds:
            data = copy.deepcopy(base)
            for k, v in zip(keys, combo, strict=True):
                _apply(data, k, v)
            data["seed"] = seed
            shown = ", ".join(f"{k}={v!r}" for k, v in zip(keys, combo, strict=True))
            cfg = config_from_dict(data, f"{where} with {shown}" if shown else where)
            name = "__".join([f"{k}={_label(v)}" for k, v in varied] + [f"seed-{seed}"])
            runs.append(RunSpec(name, seed, varied, cfg, init))
    if len({r.name for r in runs}) < len(runs):
        raise ValueError("--set gives one value twice; every run needs its own settings")
    return runs


def check_init(specs: list[RunSpec]) -> None:
    """Each run's ``init`` policy fits its config (one-line ValueError, CheckpointError for a
    broken file). It imports JAX: call it once Ray has started its processes (a fork after JAX
    has started its threads may deadlock)."""
    from lrcam.training.train import init_params_from

    for spec in specs:
        if spec.init is not None:
            init_params_from(spec.init, spec.config)


def run_folder(out: Path, spec: RunSpec) -> Path:
    return out / "runs" / spec.name


def run_state(folder: Path, cfg: TrainConfig) -> str:
    """"finished" (its checkpoint reached the config's iterations or time budget, and its final
    policy is written), "unfinished" (a checkpoint or config to go on from, possibly broken:
    the trial then says why) or "new"."""
    from lrcam.training.checkpoint import read_progress

    ck = folder / "checkpoint.msgpack"
    if not ck.exists():
        return "unfinished" if (folder / "config.toml").exists() else "new"
    try:
        prog = read_progress(ck)
    except ValueError:
        return "unfinished"
    budget = cfg.time_budget_min * 60.0
    done = prog.get("iteration", 0) >= cfg.iterations or bool(
        budget and prog.get("wall_s", 0.0) >= budget)
    return "finished" if done and (folder / "policy.msgpack").exists() else "unfinished"


def train_run(folder: str, cfg: TrainConfig, init: str | None = None) -> dict[str, Any]:
    """Train the run in ``folder`` (from the policy ``init`` if given), or continue it from its
    checkpoint (its own config, which the sweep's may only extend: ``iterations``,
    ``time_budget_min``); the last progress record. What each sweep trial runs, on whichever
    machine."""
    from lrcam.training.train import init_params_from, resume_config, train

    path = Path(folder)
    resume = (path / "checkpoint.msgpack").exists()
    params = None
    if resume:
        cfg = resume_config(path, cfg, "the sweep's config")
    elif init is not None:
        params = init_params_from(init, cfg)
    return train(cfg, path, resume=resume, progress=False, init_params=params)
