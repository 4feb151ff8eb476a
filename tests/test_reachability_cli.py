"""``lrcam hj compute|query|plot`` and ``bench hj``, through argparse exactly as the CLI wires them.

The handlers are driven through a parser built with :func:`lrcam.cli.hj.register` (what
``lrcam.cli`` does); where ``lrcam.cli.main`` already has the ``hj`` command, the same calls also
go through it, so the error path (``lrcam: error: ...``, exit code 2) is checked end to end.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from lrcam import reachability as R
from lrcam.bench import bench_hj
from lrcam.cli import bench as cli_bench
from lrcam.cli import hj as cli_hj
from lrcam.config import PROFILES


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lrcam")
    sub = p.add_subparsers(dest="command", required=True)
    cli_hj.register(sub)
    bench = sub.add_parser("bench").add_subparsers(dest="what", required=True)
    b = bench.add_parser("hj")
    cli_bench.add_hj_args(b)
    b.set_defaults(func=lambda a: 0)
    return p


def run(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    return int(args.func(args))


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LRCAM_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
    """A 21^3 burger table made with ``hj compute --out`` (one solve for the module)."""
    folder = tmp_path_factory.mktemp("cli")
    out = folder / "small.npz"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LRCAM_CACHE_DIR", str(folder / "cache"))
        assert run(["hj", "compute", "--grid", "21", "--out", str(out), "--no-progress"]) == 0
        assert list((folder / "cache").glob("hj-v0.22-w2.84-d0.3-21x21x21-*.npz"))
    return out


def test_compute_writes_a_valid_table_and_reports_it(small_file, capsys):
    table = R.read_table(small_file, {"shape": (21, 21, 21), "v_max": 0.22, "w_max": 2.84})
    assert table.meta.eps >= table.meta.max_drop > 0
    # The default problem is shipped: compute finds it without solving.
    assert run(["hj", "compute"]) == 0
    out = capsys.readouterr().out
    assert "grid 101x101x101" in out and "filter eps 0.087" in out and "hj_burger" in out


def test_query_writes_value_and_gradient(tmp_path, capsys):
    rng = np.random.default_rng(0)
    states = np.stack([rng.uniform(-2, 2, 500), rng.uniform(-2, 2, 500),
                       rng.uniform(-4, 4, 500)], -1)
    states[0] = [0.4, 0.0, math.pi]
    states[1] = [1.2, 0.0, math.pi]
    np.save(tmp_path / "in.npy", states)
    assert run(["hj", "query", "--states", str(tmp_path / "in.npy"),
                "--out", str(tmp_path / "out.npz")]) == 0
    assert "500 states" in capsys.readouterr().out
    with np.load(tmp_path / "out.npz", allow_pickle=False) as z:
        assert set(z.files) == {"value", "grad"}
        value, grad = z["value"], z["grad"]
    assert value.shape == (500,) and grad.shape == (500, 3)
    assert value[0] < 0 < value[1]
    want_v, want_g = R.lookup(R.load_table(PROFILES["burger"]), states)
    np.testing.assert_array_equal(value, want_v)
    np.testing.assert_array_equal(grad, want_g)


def test_query_with_a_user_table(small_file, tmp_path):
    np.save(tmp_path / "in.npy", np.array([[0.4, 0.0, math.pi]]))
    assert run(["hj", "query", "--table", str(small_file), "--radius", "0.3", "--states",
                str(tmp_path / "in.npy"), "--out", str(tmp_path / "o.npz")]) == 0
    with np.load(tmp_path / "o.npz") as z:
        assert z["value"][0] < 0


@pytest.mark.parametrize(
    ("states", "match"),
    [
        (np.array([[0.5, np.nan, 0.0]]), "NaN or infinity"),
        (np.zeros((4, 2)), r"shape \(4, 2\), expected \(M, 3\)"),
        (np.zeros(3), r"shape \(3,\)"),
        (np.array([["a", "b", "c"]]), "real numeric"),
    ],
)
def test_query_bad_states_are_value_errors_naming_the_file(tmp_path, states, match):
    path = tmp_path / "bad.npy"
    np.save(path, states)
    with pytest.raises(ValueError, match=match) as err:
        run(["hj", "query", "--states", str(path), "--out", str(tmp_path / "o.npz")])
    assert str(path) in str(err.value)
    assert not (tmp_path / "o.npz").exists()


def test_query_states_far_outside_the_grid_get_a_finite_answer_or_one_line(tmp_path, capsys):
    """Outside the grid box a state is outside the tube: its value is the signed distance,
    finite, with no RuntimeWarning (a theta of 1e39 used to overflow in the float32 cast, and
    1e20 m gave V = inf); a position beyond 1e6 m is refused naming the file."""
    import warnings

    states = np.array([[3.0, 0.0, 1e39], [1e5, -1e5, 0.0], [0.4, 0.0, math.pi + 2e8 * math.pi]])
    np.save(tmp_path / "far.npy", states)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert run(["hj", "query", "--states", str(tmp_path / "far.npy"),
                    "--out", str(tmp_path / "o.npz")]) == 0
    out = capsys.readouterr().out
    assert "2 states lie outside the table's grid (|px| or |py| > 1.5 m)" in out
    with np.load(tmp_path / "o.npz") as z:
        value, grad = z["value"], z["grad"]
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(grad))
    np.testing.assert_allclose(value[:2], [2.7, math.hypot(1e5, 1e5) - 0.3], rtol=1e-6)
    # theta = pi + 2e8 pi wraps (in double precision) to -pi = pi, the head-on state.
    near, _ = R.lookup(R.load_table(PROFILES["burger"]), np.array([[0.4, 0.0, math.pi]]))
    np.testing.assert_allclose(value[2], near[0], atol=1e-5)
    np.save(tmp_path / "huge.npy", np.array([[0.0, 0.0, 0.0], [1e20, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"must have \|px\|, \|py\| <= 1e\+06 m .*"
                       r"got \(1e\+20, 0\) at index \(1,\)") as err:
        run(["hj", "query", "--states", str(tmp_path / "huge.npy"), "--out",
             str(tmp_path / "h.npz")])
    assert "huge.npy" in str(err.value) and not (tmp_path / "h.npz").exists()


def test_query_missing_or_wrong_kind_of_states_file(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        run(["hj", "query", "--states", str(tmp_path / "none.npy"), "--out", "o.npz"])
    np.savez(tmp_path / "s.npz", a=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="is an .npz archive"):
        run(["hj", "query", "--states", str(tmp_path / "s.npz"), "--out", "o.npz"])
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match="not a readable .npy"):
        run(["hj", "query", "--states", str(tmp_path / "junk.npy"), "--out", "o.npz"])


def test_query_broken_or_mismatched_user_table(small_file, tmp_path):
    np.save(tmp_path / "in.npy", np.zeros((1, 3)))
    broken = tmp_path / "broken.npz"
    broken.write_bytes(small_file.read_bytes()[:300])
    base = ["hj", "query", "--states", str(tmp_path / "in.npy"), "--out", str(tmp_path / "o.npz")]
    with pytest.raises(ValueError, match="broken.npz"):
        run([*base, "--table", str(broken)])
    with pytest.raises(ValueError, match=r"other parameters: w_max=2.84 \(expected 1.5\)"):
        run([*base, "--table", str(small_file), "--w-max", "1.5"])


def test_compute_with_an_unwritable_cache_goes_on_with_one_warning_line(tmp_path):
    """``lrcam hj compute`` whose cache folder cannot be made (under a regular file): the solve
    is reported, not lost; stderr is one warning line; exit code 0."""
    import os
    import subprocess
    import sys

    blocker = tmp_path / "file"
    blocker.write_text("")
    env = dict(os.environ, LRCAM_CACHE_DIR=str(blocker / "cache"))
    proc = subprocess.run([sys.executable, "-m", "lrcam", "hj", "compute", "--grid", "21",
                           "--no-progress"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [
        f"lrcam: warning: could not cache the value table in '{blocker}/cache/"
        f"{R.cache_path(PROFILES['burger'], 0.3, R.SolveConfig(shape=(21,) * 3)).name}' "
        "(Not a directory); it is kept in memory for this run only"]
    assert "grid 21x21x21" in proc.stdout and "filter eps" in proc.stdout
    assert "not cached (the cache folder cannot be written)" in proc.stdout


def test_plot_writes_a_png(small_file, tmp_path, capsys):
    out = tmp_path / "brs.png"
    assert run(["hj", "plot", "--table", str(small_file), "--thetas", "0,90,180",
                "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    with pytest.raises(ValueError, match="--thetas"):
        run(["hj", "plot", "--table", str(small_file), "--thetas", "a,b", "--out", str(out)])


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["hj", "compute", "--grid", "5"], "too coarse"),
        (["hj", "compute", "--radius", "2.0"], "does not fit the domain extent"),
        (["hj", "compute", "--profile", "nosuch"], "unknown robot profile 'nosuch'"),
        (["hj", "compute", "--profile", "missing.toml"], "does not exist"),
    ],
)
def test_bad_problem_flags_are_value_errors(argv, match):
    with pytest.raises(ValueError, match=match):
        run(argv)


def test_flag_types_are_checked_by_argparse(capsys):
    for argv in (["hj", "compute", "--grid", "x"], ["hj", "compute", "--radius", "-1"],
                 ["hj", "query", "--out", "o.npz"], ["hj"]):
        with pytest.raises(SystemExit) as err:
            parser().parse_args(argv)
        assert err.value.code == 2


def test_bench_hj_reports_lookups_per_second():
    args = parser().parse_args(["bench", "hj", "--batch", "20000", "--repeats", "3"])
    result = bench_hj(args.batch, args.repeats, with_peer=not args.no_peer)
    assert result["batch"] == 20000
    for key in ("lookups_per_s", "value_only_per_s", "avoid_turn_per_s", "hj_interpolate_per_s"):
        assert result[key] > 0
    # Not a speed test (that is `lrcam bench hj`); only that ours is measured beside the peer.
    assert result["speedup_vs_hj_interpolate"] == pytest.approx(
        result["lookups_per_s"] / result["hj_interpolate_per_s"])


def test_through_the_main_cli_when_wired(tmp_path, capsys):
    cli = pytest.importorskip("lrcam.cli")
    try:
        cli.build_parser().parse_args(["hj", "compute"])
    except SystemExit:
        pytest.skip("lrcam.cli does not register the hj command yet")
    np.save(tmp_path / "in.npy", np.array([[0.5, np.nan, 0.0]]))
    code = cli.main(["hj", "query", "--states", str(tmp_path / "in.npy"), "--out", "o.npz"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("lrcam: error: ") and "NaN" in err and len(err.strip().splitlines()) == 1
