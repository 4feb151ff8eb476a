"""lrcam on Ray (a local Ray of 2 workers, or a cluster joined by address), every Ray process
inside scripts/loopback-ns: a sweep's runs equal `lrcam train` on the same seeds, a failing run
is reported while the others finish, a killed sweep resumes (finished runs skipped, unfinished
ones continued), scoreboard cells and reproduction parts on Ray equal the single-process ones;
without Ray, one line saying what to install. The training runs share one JAX compilation
cache (so only the first one compiles)."""

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest

from helpers import in_loopback, loopback_env
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.learned.checkpoint import load_policy_checkpoint
from lrcam.scoreboard import Row, Settings, run_scoreboard

# Multi-task PPO: a sweep runs every meta mode the same way, and it compiles the fastest.
TINY = """agents = [3]
meta = "multitask"
scenarios = ["difficult"]
envs_per_task = 4
minibatches = 2
steps = 16
epochs = 2
iterations = 2
eval_every = 100
eval_trials = 4
checkpoint_every = 1
heatup_iterations = 1
"""


def _ray_runs_here() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    probe = subprocess.run(["scripts/loopback-ns", "true"], cwd=os.path.dirname(
        os.path.dirname(os.path.abspath(__file__))), capture_output=True)
    return probe.returncode == 0


needs_ray = pytest.mark.skipif(not _ray_runs_here(), reason="needs Ray (pip install "
                               "'lrcam[cluster]') and a loopback network namespace (root)")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A JAX compilation cache shared by this module's training runs."""
    return str(tmp_path_factory.mktemp("jax-cache"))


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory, config, cache):
    """`lrcam train` on the tiny config, seed 0, as a plain single-process run."""
    out = tmp_path_factory.mktemp("ref") / "seed-0"
    subprocess.run([sys.executable, "-m", "lrcam", "train", "--config", str(config), "--out",
                    str(out), "--quiet"], check=True, capture_output=True,
                   env=loopback_env(JAX_COMPILATION_CACHE_DIR=cache))
    return out


def metrics(run):
    """A run's metrics without its wall times."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def sweep(argv, cache):
    return subprocess.run(in_loopback(["sweep", *argv, "--quiet"]), capture_output=True,
                          text=True, env=loopback_env(JAX_COMPILATION_CACHE_DIR=cache),
                          timeout=600)


# About 9 and 3 minutes of a worker in the suite (three trainings, Ray's start): run with
# `pytest -m slow tests/test_cluster.py`. The default run keeps Ray's cells test below.
@pytest.mark.slow
@needs_ray
def test_a_failing_run_is_reported_and_the_others_equal_lrcam_train(tmp_path, config, cache,
                                                                     reference):
    broken = tmp_path / "runs" / "seed-1"
    broken.mkdir(parents=True)
    (broken / "checkpoint.msgpack").write_bytes(b"not a checkpoint")
    done = sweep(["--config", str(config), "--seeds", "0,1", "--out", str(tmp_path),
                  "--workers", "2"], cache)
    assert done.returncode == 1, done.stderr
    assert "started a local Ray on 127.0.0.1 with 2 workers" in done.stderr
    (line,) = [x for x in done.stderr.splitlines() if "failed" in x and "seed-1" in x]
    assert line.startswith("lrcam: run seed-1 failed: CheckpointError: checkpoint ")
    assert "Traceback" not in done.stderr
    # The other run is exactly the single-process one: same metrics, same parameters.
    ours = tmp_path / "runs" / "seed-0"
    assert metrics(ours) == metrics(reference)
    _, a, _ = load_policy_checkpoint(ours / "policy.msgpack")
    _, b, _ = load_policy_checkpoint(reference / "policy.msgpack")
    import jax
    import numpy as np

    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    summary = json.loads((tmp_path / "summary.json").read_text())
    states = {r["name"]: (r["state"], r["error"]) for r in summary["runs"]}
    assert states["seed-0"] == ("finished", None)
    assert states["seed-1"][0] == "failed" and "CheckpointError" in states["seed-1"][1]
    md = (tmp_path / "summary.md").read_text()
    assert "| seed-0 | finished | 2 |" in md and "| seed-1 | failed: CheckpointError" in md
    assert (tmp_path / "validation_curves.png").stat().st_size > 0


# About 9 and 3 minutes of a worker in the suite (three trainings, Ray's start): run with
# `pytest -m slow tests/test_cluster.py`. The default run keeps Ray's cells test below.
@pytest.mark.slow
@needs_ray
def test_a_killed_sweep_skips_finished_runs_and_continues_the_others(tmp_path, config, cache,
                                                                     reference):
    argv = ["--config", str(config), "--seeds", "0", "--set", "iterations=2", "--set",
            "iterations=40", "--out", str(tmp_path), "--workers", "2"]
    short, long = (tmp_path / "runs" / f"iterations={n}__seed-0" for n in (2, 40))
    proc = subprocess.Popen(in_loopback(["sweep", *argv, "--quiet"]),
                            env=loopback_env(JAX_COMPILATION_CACHE_DIR=cache),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 400
        while not ((short / "policy.msgpack").exists() and _lines(long / "metrics.jsonl") >= 3):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)  # the sweep and, with its namespaces, every worker
        proc.wait()
    before = (long / "metrics.jsonl").read_text().splitlines()
    assert 3 <= len(before) < 40, "the long run must be unfinished when the sweep is killed"
    finished = (short / "policy.msgpack").read_bytes(), (short / "metrics.jsonl").read_text()

    again = sweep(argv, cache)
    assert again.returncode == 0, again.stderr
    assert "1 of 2 runs finished already (skipped)" in again.stderr
    assert ((short / "policy.msgpack").read_bytes(), (short / "metrics.jsonl").read_text()
            ) == finished
    after = (long / "metrics.jsonl").read_text().splitlines()
    # Continued from its checkpoint (the lines before it kept as they were, wall times
    # included), not started again; one line per iteration.
    assert after[:len(before) - 1] == before[:-1]
    assert [json.loads(x)["iteration"] for x in after] == list(range(1, 41))
    assert metrics(short) == metrics(reference)


def _lines(path):
    return len(path.read_text().splitlines()) if path.exists() else 0


SMALL = [Row("difficult N=2", "difficult", "difficult", 2),
         Row("difficult N=3", "difficult", "difficult", 3)]


def _cells(folder):
    out = {}
    for f in sorted((folder / "cells").glob("*.json")):
        cell = json.loads(f.read_text())
        cell["result"].pop("wall_time_s")
        for timing in ("wall_s", "load_1min"):  # the cell's own timing, not its result
            cell.pop(timing, None)
        out[f.name] = cell
    return out


@needs_ray
def test_cells_on_a_joined_cluster_equal_the_single_process_ones(tmp_path):
    serial = tmp_path / "serial"
    run_scoreboard(serial, SMALL, ["none", "hj-pairwise"], Settings(3, 2, 5), SimConfig(),
                   progress=False)
    assert main(["reproduce", "--out", str(tmp_path / "rep-serial"), "--only", "training",
                 "--quiet"]) == 0
    ray = os.path.join(os.path.dirname(sys.executable), "ray")
    board = ["scoreboard", "--out", str(tmp_path / "ray"), "--rows", "difficult N=2,difficult "
             "N=3", "--policies", "none,hj-pairwise", "--trials", "3", "--repeats", "2",
             "--seed", "5", "--quiet", "--address", "127.0.0.1:6379"]
    rep = ["reproduce", "--out", str(tmp_path / "rep-ray"), "--only", "training", "--quiet",
           "--address", "127.0.0.1:6379"]
    lrcam = [sys.executable, "-m", "lrcam"]
    # Ray's socket paths under --temp-dir must stay within AF_UNIX's 107 bytes: a short folder.
    temp = tempfile.mkdtemp(prefix="lrcam-ray-", dir="/tmp")
    script = (f"{ray} start --head --port 6379 --num-cpus 2 --node-ip-address 127.0.0.1 "
              f"--include-dashboard false --disable-usage-stats --temp-dir {temp} "
              f"--object-store-memory 100000000 "
              f">/dev/null && {' '.join(map(repr, lrcam + board))} && "
              f"{' '.join(map(repr, lrcam + rep))}; code=$?; {ray} stop >/dev/null; exit $code")
    # Ray 2.61 starts a head with token authentication: every process of the cluster (its
    # nodes, and lrcam joining it) reads the same token, here from the environment.
    token = secrets.token_hex(32)
    try:
        done = subprocess.run(in_loopback([])[:1] + ["sh", "-c", script], capture_output=True,
                              text=True, env=loopback_env(RAY_AUTH_TOKEN=token), timeout=600)
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    assert done.returncode == 0, done.stderr
    assert done.stderr.count("joined the Ray cluster at 127.0.0.1:6379 (2 CPUs)") == 2
    ours = _cells(tmp_path / "ray")
    assert len(ours) == 4 and ours == _cells(serial)
    for name in ("results.json", "report.md"):
        a, b = ((tmp_path / d / name).read_text() for d in ("rep-serial", "rep-ray"))
        assert _no_times(a) == _no_times(b), name


def _no_times(text):
    import re

    text = re.sub(r"## Wall time.*?(?=\n## |\Z)", "", text, flags=re.S)  # the parts' times
    return re.sub(r"Made by[^\n]*|\d+(\.\d+)? ?(s|min)\b|wall[^\n]*", "", text)


@pytest.mark.parametrize("argv", [
    ["scoreboard", "--quick", "--workers", "2"],
    ["reproduce", "--quick", "--address", "127.0.0.1:6379"],
    ["sweep", "--seeds", "0,1"],
])
def test_without_ray_the_options_say_what_to_install(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.setitem(sys.modules, "ray", None)  # as when Ray is not installed
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.endswith("needs Ray, which is not installed: pip install 'lrcam[cluster]'")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
