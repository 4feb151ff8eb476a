"""Fuzzing with Hypothesis: whatever a user gives lrcam (a scene, profile or training-config
TOML file, an HJ value table, a policy checkpoint, command-line arguments) either loads into a
valid object or is refused with the project's one-line error (a ValueError; exit code 2 from the
CLI), never another exception; and a value table that loads satisfies the physical checks.

Each input is built from a valid one with some of its fields replaced by values of every kind
(booleans, NaN and infinities, huge integers, text, lists, tables), so that the loaders'
checks are reached, not only their parsers. The examples are fixed (``derandomize``), so the
suite is reproducible; ``LRCAM_FUZZ_EXAMPLES=K`` runs K times as many, freshly drawn, for a
longer hunt.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest
from flax import serialization
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from lrcam.config import load_profile
from lrcam.learned import checkpoint as policy_ckpt
from lrcam.learned.model import ModelConfig
from lrcam.learned.observation import ObservationConfig
from lrcam.reachability.table import TableError, TableMeta, ValueTable, read_table, save_table
from lrcam.scenarios.custom import load_layout
from lrcam.training.config import TrainConfig, load_config

_SCALE = int(os.environ.get("LRCAM_FUZZ_EXAMPLES", "1"))


def fuzz(examples: int) -> Any:
    return settings(max_examples=examples * _SCALE, deadline=None, derandomize=_SCALE == 1,
                    database=None, suppress_health_check=[HealthCheck.too_slow])


def assert_one_line(err: BaseException) -> None:
    """The project's error: a ValueError whose message is one non-empty line."""
    assert isinstance(err, ValueError), repr(err)
    text = str(err)
    assert text and "\n" not in text, repr(text)


def refused(err: BaseException) -> None:
    """An example that was refused: with the project's error (counted in the statistics)."""
    event("refused")
    assert_one_line(err)


# ----------------------------------------------------------------------------------------------
# values of every kind, and TOML written from them

_TEXT = st.text(st.characters(min_codepoint=32, max_codepoint=0x2FF, exclude_characters="\x7f"),
                max_size=8)
SCALARS = st.one_of(
    st.booleans(),
    st.integers(-3, 3),
    st.sampled_from([0, -1, 2**31, 2**63 - 1, -(2**63), 10**30]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 0.3, 1.5, 1e308]),
    _TEXT,
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(_TEXT, inner, max_size=3)), max_leaves=8)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else "inf" if v > 0 else "-inf"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def toml_text(doc: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in doc.items())


def mutated(base: dict[str, Any], keys: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    """``base`` with some keys (known ones or any) set to values of every kind or removed."""
    known = st.sampled_from(keys)
    key = st.one_of(known, known, known, _TEXT)
    change = st.tuples(key, st.one_of(VALUES, st.none()))

    def apply(changes: list[tuple[str, Any]]) -> dict[str, Any]:
        doc = dict(base)
        for k, v in changes:
            if v is None:
                doc.pop(k, None)
            else:
                doc[k] = v
        return doc

    return st.lists(change, max_size=3).map(apply)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# ----------------------------------------------------------------------------------------------
# scene, profile and training-config files

def _robot(i: int) -> dict[str, Any]:
    """A valid robot entry, 1 m from robot i - 1's (start, goal and path alike)."""
    return {"start": [0.0, float(i), 0.0], "goal": [1.0, float(i)], "controller": "goal",
            "waypoints": [[0.5, i + 0.5], [1.0, float(i)]], "frozen": False}


ROBOT_KEYS = [*_robot(0), "speed"]

def _mostly(valid: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``valid`` three times in four, else a value of any kind."""
    return st.one_of(valid, valid, valid, VALUES)


SCENE_ROBOTS = st.integers(1, 3).flatmap(lambda n: st.tuples(*[
    _mostly(mutated(_robot(i), ROBOT_KEYS)) for i in range(n)]).map(list))
SCENE = st.fixed_dictionaries({"robot": _mostly(SCENE_ROBOTS)}, optional={
    "time_limit": _mostly(st.floats(1.0, 100.0)), "stop_and_stay": _mostly(st.booleans())})


@fuzz(100)
@given(doc=SCENE)
def test_a_scene_file_loads_valid_or_is_one_line(folder, doc):
    from lrcam import scenarios
    from lrcam.config import SimConfig

    path = folder / "scene.toml"
    path.write_text(toml_text(doc))
    sim = SimConfig()
    try:
        scenarios.validate(scenarios.make_config("custom", path=str(path)), sim)
        layout = load_layout(path)
    except Exception as err:  # noqa: BLE001 - the test is that every failure is one line
        refused(err)
        return
    event("loaded")
    assert np.all(np.isfinite(layout.start)) and np.all(np.isfinite(layout.goal))
    n = len(layout.start)
    gaps = np.linalg.norm(layout.start[:, None, :2] - layout.start[None, :, :2], axis=-1)
    assert np.all(gaps[~np.eye(n, dtype=bool)] >= sim.danger_radius)
    assert layout.time_limit is None or (math.isfinite(layout.time_limit)
                                         and layout.time_limit > 0)
    assert isinstance(layout.stop_and_stay, bool)


PROFILE = {"name": "bot", "v_max": 0.2, "w_max": 2.0, "radius": 0.1}

# Numbers at and past what float32 holds (3.4e38), and at lrcam.limits' bounds (issue 39).
F32_EDGE = st.one_of(
    st.sampled_from([3.4e38, 3.5e38, 1e39, -1e39, 1e7, -1e7, 1e4, 10000.5, 9999.0, 1e-45,
                     1e-300, 5.0, 5.0000001, 30.0, 30.1]),
    st.floats(min_value=1e3, max_value=1e300), st.floats(min_value=-1e300, max_value=-1e3))


def _edge_robot(i: int) -> st.SearchStrategy[dict[str, Any]]:
    """A robot entry whose numbers are drawn at float32's edge (or stay valid)."""
    x = st.one_of(F32_EDGE, st.just(float(3 * i)))
    return st.fixed_dictionaries({
        "start": st.tuples(x, st.just(0.0), st.one_of(F32_EDGE, st.just(0.0))).map(list),
        "goal": st.tuples(x, st.just(2.0)).map(list)})


@fuzz(60)
@given(robots=st.tuples(_edge_robot(0), _edge_robot(1)).map(list),
       time_limit=st.one_of(st.none(), F32_EDGE, st.sampled_from([0.05, 0.1, 1e-300])))
def test_a_scene_at_float32s_edge_runs_bounded_or_is_one_line(folder, robots, time_limit):
    """Every scene either is refused in one line or runs with every present robot's numbers
    finite and within lrcam.limits.MAX_COORDINATE_M once in float32, and a time limit of at
    least one control period."""
    import jax

    from lrcam import scenarios
    from lrcam.config import SimConfig
    from lrcam.limits import MAX_COORDINATE_M

    doc: dict[str, Any] = {"robot": robots}
    if time_limit is not None:
        doc["time_limit"] = time_limit
    path = folder / "edge.toml"
    path.write_text(toml_text(doc))
    sim = SimConfig()
    try:
        spec = scenarios.sample(jax.random.key(0), scenarios.make_config("custom",
                                                                        path=str(path)), sim, 1)
    except Exception as err:  # noqa: BLE001 - the test is that every failure is one line
        refused(err)
        return
    event("ran")
    for a in (spec.start, spec.goal):
        a = np.asarray(a)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= MAX_COORDINATE_M)
    assert float(np.min(np.asarray(spec.time_limit))) >= sim.dt


# A profile whose numbers are drawn at float32's edge and at lrcam.limits' bounds (issue 39).
EDGE_PROFILE = st.fixed_dictionaries({k: F32_EDGE if k in ("v_max", "w_max", "radius")
                                      else st.just(v) for k, v in PROFILE.items()})


@fuzz(60)
@given(doc=st.one_of(mutated(PROFILE, [*PROFILE, "profile"]), EDGE_PROFILE,
                     st.fixed_dictionaries({"profile": st.one_of(
                         mutated(PROFILE, list(PROFILE)), VALUES)})))
def test_a_profile_file_loads_valid_or_is_one_line(folder, doc):
    from lrcam.limits import MAX_SPEED_MPS, MAX_TURN_RATE_RADPS

    path = folder / "profile.toml"
    path.write_text(toml_text(doc))
    try:
        p = load_profile(str(path))
    except Exception as err:  # noqa: BLE001
        refused(err)
        return
    event("loaded")
    assert isinstance(p.name, str) and p.name
    for x in (p.v_max, p.w_max, p.radius_m):
        assert type(x) in (int, float) and math.isfinite(x) and x > 0
    assert p.v_max <= MAX_SPEED_MPS and p.w_max <= MAX_TURN_RATE_RADPS


def _plain(v: Any) -> Any:
    """A dataclass default as a TOML value (tuples as lists, tables as dicts)."""
    if dataclasses.is_dataclass(v):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    return [_plain(x) for x in v] if isinstance(v, tuple) else v


TRAIN = _plain(TrainConfig())
TRAIN_DOC = st.one_of(
    mutated(TRAIN, list(TRAIN)),
    st.fixed_dictionaries({"model": mutated(TRAIN["model"], list(TRAIN["model"])),
                           "observation": mutated(TRAIN["observation"],
                                                  list(TRAIN["observation"]))}),
)


def _numbers_of(obj: Any) -> list[Any]:
    out = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out += _numbers_of(v)
        elif isinstance(v, tuple):
            out += list(v)
        else:
            out.append(v)
    return [v for v in out if isinstance(v, int | float)]


@fuzz(100)
@given(doc=TRAIN_DOC)
def test_a_training_config_loads_valid_or_is_one_line(folder, doc):
    path = folder / "train.toml"
    path.write_text(toml_text(doc))
    try:
        cfg = load_config(path)
    except Exception as err:  # noqa: BLE001
        refused(err)
        return
    event("loaded")
    # What loads is a config of its own types: no NaN, and no boolean where a number belongs.
    assert isinstance(cfg.model, ModelConfig) and isinstance(cfg.observation, ObservationConfig)
    for v in _numbers_of(cfg):
        assert not isinstance(v, float) or not math.isnan(v)
    for name, default in dataclasses.asdict(TrainConfig()).items():
        if isinstance(default, int | float) and not isinstance(default, bool):
            assert not isinstance(getattr(cfg, name), bool), name
    assert cfg.time_budget_min >= 0 and cfg.max_frozen >= 0 and len(cfg.radius_range) == 2


# ----------------------------------------------------------------------------------------------
# HJ value tables

SHAPE = (11, 11, 8)
EXTENT = 1.0
D = 0.3


def _grid_distance(shape: tuple[int, ...], extent: float, d: float) -> np.ndarray:
    """The signed distance |p| - d at the nodes (computed here, not by lrcam)."""
    xs = np.linspace(-extent, extent, shape[0])
    ys = np.linspace(-extent, extent, shape[1])
    return np.hypot(xs[:, None], ys[None, :]) - d


@pytest.fixture(scope="module")
def table_file(folder) -> tuple[Path, dict[str, Any], np.ndarray]:
    """A small table that passes every check: V = the signed distance less a heading-dependent
    margin (a value function is at most the distance now)."""
    theta = np.linspace(-np.pi, np.pi, SHAPE[2], endpoint=False)
    values = (_grid_distance(SHAPE, EXTENT, D)[:, :, None]
              - 0.05 * (1 + np.cos(theta))[None, None, :]).astype(np.float32)
    meta = TableMeta(v_max=0.22, w_max=2.84, danger_radius=D, shape=SHAPE, extent=EXTENT,
                     accuracy="medium", tol=1e-3, chunk_s=0.5, window_s=1.0,
                     edge_margin_cells=2, horizon_s=5.0, max_drop=0.0042, eps=0.005,
                     eps_dt=0.1, solver="hj_reachability 0.7.0")
    path = save_table(ValueTable(values, meta), folder / "table.npz")
    read_table(path)  # the unchanged table loads
    return path, json.loads(meta.to_json()), values


META_KEYS = [f.name for f in dataclasses.fields(TableMeta)]
CELL = st.tuples(st.integers(0, SHAPE[0] - 1), st.integers(0, SHAPE[1] - 1),
                 st.integers(0, SHAPE[2] - 1))
VALUE_CHANGE = st.one_of(
    st.tuples(st.just("cell"), CELL, st.floats(allow_nan=True, allow_infinity=True, width=32)),
    st.tuples(st.just("dtype"), st.sampled_from(["float64", "float16", "int32", "U1"])),
    st.tuples(st.just("shape"), st.sampled_from([(11, 11, 7), (11, 11), (0,), (11, 11, 8, 1)])),
    st.just(("scale",)),
)
TABLE_CHANGE = st.fixed_dictionaries({
    "meta": mutated({}, META_KEYS),
    "values": st.lists(VALUE_CHANGE, max_size=2),
    "bytes": st.one_of(st.none(), st.tuples(st.integers(0, 4000), st.binary(max_size=8))),
})


def _write_table(path: Path, meta: Any, values: np.ndarray) -> None:
    with open(path, "wb") as fh:
        np.savez_compressed(fh, values=values, meta=np.array(meta))


@fuzz(100)
@given(change=TABLE_CHANGE, drop_meta=st.booleans())
def test_an_hj_table_loads_physical_or_is_one_line(table_file, folder, change, drop_meta):
    path, meta, values = table_file
    meta = {**meta, **change["meta"]}
    v = values.copy()
    ops = change["values"]
    for op in ops:  # edit the values, then the array (its last dtype, then its last shape)
        if op[0] == "cell":
            v[op[1]] = op[2]
        elif op[0] == "scale":
            v = v * 0.5
    for kind in ("dtype", "shape"):
        last = [op[1] for op in ops if op[0] == kind][-1:]
        if last and kind == "dtype":
            with np.errstate(all="ignore"):
                v = v.astype(last[0])
        elif last:
            v = np.resize(v, last[0])
    target = folder / "fuzzed.npz"
    _write_table(target, json.dumps(meta) if not drop_meta else np.zeros(2), v)
    if change["bytes"] is not None:
        at, junk = change["bytes"]
        raw = bytearray(target.read_bytes())
        raw[at:at + len(junk)] = junk
        target.write_bytes(bytes(raw))
    try:
        table = read_table(target)
    except TableError as err:
        refused(err)
        return
    except Exception as err:  # noqa: BLE001
        pytest.fail(f"{type(err).__name__} instead of a TableError: {err}")
    event("loaded")
    m = table.meta
    got = np.asarray(table.values)
    assert got.dtype == np.float32 and got.shape == m.shape and np.all(np.isfinite(got))
    assert m.eps > 0 and m.eps >= m.max_drop >= 0
    signed = _grid_distance(m.shape, m.extent, m.danger_radius)
    assert np.all(got[signed <= 0] <= 1e-6)  # V <= 0 on the danger disc
    assert np.all(got <= signed[:, :, None] + 1e-4)  # V at most the signed distance


@pytest.mark.parametrize(("field", "value", "reason"), [
    (8, 0x01, "is encrypted"),  # general-purpose flags: encrypted
    (8, 0x40, "strong encryption"),
    (8, 0x20, "compressed patched data"),
    (6, 64, "zip file version"),  # version needed to extract: 6.4
    (10, 99, "compression method"),
])
def test_a_table_whose_zip_headers_are_damaged_is_one_line(table_file, folder, field, value,
                                                           reason):
    """Found by the fuzzer: zipfile raises RuntimeError / NotImplementedError for some damaged
    headers. Each central-directory entry of the table file is given the bad field."""
    raw = bytearray(table_file[0].read_bytes())
    at = raw.find(b"PK\x01\x02")
    assert at > 0
    while at > 0:
        raw[at + field] = value
        at = raw.find(b"PK\x01\x02", at + 4)
    target = folder / "damaged.npz"
    target.write_bytes(bytes(raw))
    with pytest.raises(TableError, match=f"is not a readable .npz file .*{reason}") as err:
        read_table(target)
    assert_one_line(err.value)


def test_a_table_whose_npy_header_is_garbled_is_one_line(folder):
    """Found by the fuzzer: numpy's header parser raises tokenize.TokenError for an unbalanced
    bracket in a .npy header (a zip with correct checksums, so only the header is wrong)."""
    def npy(a: np.ndarray) -> bytes:
        buf = io.BytesIO()
        np.save(buf, a)
        return buf.getvalue()

    values = npy(np.zeros(SHAPE, np.float32))
    garbled = values.replace(b"'shape': (11, 11, 8), }", b"'shape': (11, 11, 8,  }")
    assert garbled != values
    target = folder / "garbled.npz"
    with zipfile.ZipFile(target, "w") as z:
        z.writestr("values.npy", garbled)
        z.writestr("meta.npy", npy(np.array("{}")))
    with pytest.raises(TableError, match="is not a readable .npz file \\(TokenError") as err:
        read_table(target)
    assert_one_line(err.value)


# ----------------------------------------------------------------------------------------------
# policy checkpoints

TINY_MODEL = ModelConfig(hidden=4, latent=2, mlp=(4,))


@pytest.fixture(scope="module")
def policy_state(folder) -> dict[str, Any]:
    agent = policy_ckpt.make_agent(TINY_MODEL, ObservationConfig(history=1, action_history=0), 2)
    # Zeros of the network's shapes: valid parameters, without compiling an initialisation.
    params = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype),
                                    jax.eval_shape(agent.nets.init, jax.random.key(0)))
    path = folder / "tiny.msgpack"
    policy_ckpt.save_policy(path, agent, params, {"v_max": 0.22, "w_max": 2.84})
    policy_ckpt.load_policy_checkpoint(path)  # the unchanged checkpoint loads
    return serialization.msgpack_restore(path.read_bytes())


def _leaves(tree: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    if isinstance(tree, dict):
        return [p for k, v in tree.items() for p in _leaves(v, (*prefix, k))]
    return [prefix]


# Sizes a checkpoint may declare: wrong types, out of range, or small (a network is built).
SIZES = st.one_of(st.sampled_from([-1, 0, 1, 3, 4, 4097, 2.5, True, "abc", None]),
                  st.lists(st.sampled_from([1, 4, -2, True]), max_size=2))
FIELD_CHANGE = st.one_of(
    st.tuples(st.just("field"), st.sampled_from(["format", "version", "model", "observation",
                                                  "slots", "profile", "info", "params"]),
              st.one_of(VALUES, st.none(), st.just("lrcam-train"), st.just("{}"))),
    st.tuples(st.just("model"), st.sampled_from(["hidden", "latent", "mlp", "extra"]), SIZES),
    st.tuples(st.just("observation"), st.sampled_from(["history", "action_history", "top_k",
                                                        "value_clip"]), SIZES),
    st.tuples(st.just("profile"), st.sampled_from(["v_max", "w_max", "name"]),
              st.one_of(VALUES, st.floats(0.05, 5.0), F32_EDGE)),
    # What the deployment and adapt read of a checkpoint's info (issue 39: an info that was
    # not a table read as "no shield").
    st.tuples(st.just("info"), st.sampled_from(["iteration", "note", "shield", "shield_actor",
                                                "shield_penalty"]), VALUES),
    st.tuples(st.just("leaf"), st.integers(0, 50),
              st.sampled_from(["nan", "int32", "float64", "shape", "drop", "scalar", "table"])),
)


def _change_leaf(params: dict[str, Any], index: int, how: str) -> None:
    paths = _leaves(params)
    path = paths[index % len(paths)]
    node = params
    for k in path[:-1]:
        node = node[k]
    x = np.array(node[path[-1]])
    with np.errstate(all="ignore"):  # a NaN cast to an integer
        node[path[-1]] = {
            "nan": lambda: np.where(np.ones_like(x, bool), np.nan, x).astype(x.dtype),
            "int32": lambda: x.astype(np.int32),
            "float64": lambda: x.astype(np.float64),
            "shape": lambda: np.zeros((*x.shape, 2), x.dtype),
            "scalar": lambda: 1.0,
            "table": lambda: {"kernel": x},
            "drop": lambda: None,
        }[how]()
    if how == "drop":
        del node[path[-1]]


@fuzz(80)
@given(changes=st.lists(FIELD_CHANGE, min_size=1, max_size=3),
       cut=st.one_of(st.none(), st.none(), st.none(), st.integers(0, 3000)))
def test_a_policy_checkpoint_loads_valid_or_is_one_line(policy_state, folder, changes, cut):
    state = serialization.msgpack_restore(serialization.msgpack_serialize(policy_state))
    for kind, name, value in changes:
        if kind == "field":
            if value is None:
                state.pop(name, None)
            else:
                state[name] = value
        elif kind == "leaf":
            if isinstance(state.get("params"), dict):
                _change_leaf(state["params"], name, value)
        elif isinstance(state.get(kind), str):
            try:
                doc = json.loads(state[kind])
            except json.JSONDecodeError:
                continue
            if isinstance(doc, dict):
                doc[name] = value
                state[kind] = json.dumps(doc)
    try:
        raw = serialization.msgpack_serialize(state)
    except Exception:  # noqa: BLE001 - a state msgpack cannot hold (e.g. an int past 64 bits)
        return
    path = folder / "fuzzed.msgpack"
    path.write_bytes(raw if cut is None else raw[:cut])
    try:
        agent, params, meta = policy_ckpt.load_policy_checkpoint(path)
    except Exception as err:  # noqa: BLE001
        assert isinstance(err, policy_ckpt.CheckpointError), repr(err)
        refused(err)
        assert path.name in str(err)
        return
    event("loaded")
    # The network the checkpoint declares, leaf for leaf: finite float32 of its shapes.
    want = jax.eval_shape(agent.nets.init, jax.random.key(0))
    assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(want)
    for leaf, spec in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(want),
                          strict=True):
        assert leaf.shape == spec.shape and leaf.dtype == np.float32
        assert bool(np.all(np.isfinite(leaf)))
    assert isinstance(meta["profile"], dict)
    # What it says of its shield is a boolean, or one line (never a silent "no shield").
    from lrcam.policy_options import trained_behind_shield
    from lrcam.training.adapt import trained_shield

    try:
        assert isinstance(trained_behind_shield(meta), bool)
        settings = trained_shield(meta)
        assert isinstance(settings["shield"], bool)
    except ValueError as err:
        refused(err)


# ----------------------------------------------------------------------------------------------
# command-line arguments


class _Reached(Exception):  # noqa: N818 - not an error: the arguments were all accepted
    """Raised where a command would begin its real work: every argument was accepted."""


def _options(command: str) -> list[argparse.Action]:
    from lrcam.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return [a for a in sub.choices[command]._actions
            if a.option_strings and a.dest != "help"]


COMMANDS = ("simulate", "evaluate", "compare", "train", "reproduce")
NUMBERS = st.one_of(st.integers(-3, 12).map(str),
                    st.sampled_from(["0", "-0", "1.5", "2.5", "nan", "inf", "-inf", "1e400",
                                     "1180591620717411303424", "0x10", "1_000", " 3", "", "true",
                                     "3,4", "2,,3", "3,x", "65", "4294967296"]))
NAMES = st.sampled_from(["none", "hj-pairwise", "hj-rule", "hj-mip", "orca", "lrcam",
                         "lrcam-shield", "difficult", "moderate", "crossing", "custom", "maze",
                         "burger", "waffle_pi", "missing.toml", "fig2", "training", "x,y",
                         "none,orca"])


def _argv(command: str, folder: Path) -> st.SearchStrategy[list[str]]:
    opts = _options(command)
    paths = st.sampled_from([str(folder / "out"), str(folder / "o.json"), str(folder / "o.png"),
                             str(folder), str(folder / "no" / "such" / "x.gif")])

    def words(opt: argparse.Action) -> st.SearchStrategy[list[str]]:
        flag = st.just(opt.option_strings[-1])
        if opt.nargs == 0:
            return flag.map(lambda f: [f])
        return st.tuples(flag, st.one_of(NUMBERS, NAMES, paths, _TEXT)).map(list)

    required = [w for o in opts if o.required for w in (o.option_strings[-1], str(folder / "run"))]
    pairs = st.lists(st.one_of(*[words(o) for o in opts]), max_size=5)
    return pairs.map(lambda ps: [command, *required] + [w for p in ps for w in p])


@pytest.fixture(scope="module")
def stop_before_work():
    """Every command stops where its real work would begin (building a policy, training, the
    reproduction), so only the parsing and the checks of the arguments run."""
    import lrcam.policies
    import lrcam.reproduce
    import lrcam.training.train

    def reached(*args: Any, **kwargs: Any) -> Any:
        raise _Reached

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(lrcam.policies, "make_policy", reached)
        mp.setattr(lrcam.training.train, "train", reached)
        mp.setattr(lrcam.reproduce, "run", reached)
        yield


@pytest.mark.parametrize("command", COMMANDS)
def test_random_arguments_are_accepted_or_one_line_with_exit_2(command, folder, stop_before_work,
                                                               capsys):
    from lrcam.cli import main

    @fuzz(60)
    @given(argv=_argv(command, folder))
    def check(argv: list[str]) -> None:
        capsys.readouterr()
        try:
            code = main(argv)
        except _Reached:
            event("accepted")
            return
        err = capsys.readouterr().err.strip()
        event("refused")
        assert code == 2, (argv, code, err)
        assert len(err.splitlines()) == 1 and err.startswith("lrcam"), (argv, err)

    check()
