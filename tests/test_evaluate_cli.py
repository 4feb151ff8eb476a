"""``lrcam evaluate`` and ``lrcam compare``: the JSON and files they write, agreement with the
library call, one-line errors with exit code 2, and no half-written JSON after Ctrl-C."""

import json
import math
import signal
import threading
import time

import pytest

from helpers import read_until, start_lrcam
from lrcam import scenarios
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.evaluation import METRICS, evaluate
from lrcam.policies import make_policy

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
KEYS = {"policy", "scenario", "agents", "trials", "repeats", "seed", *METRICS}


def _same(a, b):
    """Equal as JSON numbers (None where no repeat had a finite value)."""
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


def test_evaluate_json_is_one_object_that_agrees_with_the_library_call(tmp_path, capsys):
    out = tmp_path / "r.json"
    argv = ["evaluate", "--policy", "hj-rule", "--scenario", "difficult", "--agents", "3",
            "--trials", "8", "--repeats", "2", "--seed", "5", "--quiet", "--json", str(out)]
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    assert "hj-rule" in stdout and f"wrote {out}" in stdout

    got = json.loads(out.read_text())  # the whole file is one JSON value ...
    assert isinstance(got, dict)  # ... an object
    assert KEYS <= set(got)
    assert (got["policy"], got["scenario"], got["agents"]) == ("hj-rule", "difficult", 3)
    assert (got["trials"], got["repeats"], got["seed"]) == (8, 2, 5)
    for m in METRICS:
        assert set(got[m]) == {"mean", "std"}, m

    sim = SimConfig()
    ref = evaluate(make_policy("hj-rule", sim), "difficult",
                   scenarios.make_config("difficult", num_agents=3), sim,
                   trials=8, repeats=2, seed=5, progress=False)
    for m in METRICS:
        want = ref.stat(m)
        assert _same(got[m]["mean"], want["mean"]), (m, got[m], want)
        assert _same(got[m]["std"], want["std"]), (m, got[m], want)
    # The pair does interact, so the comparison above is not between two all-zero results.
    assert got["restrictiveness"]["mean"] > 0
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_evaluate_json_differs_between_seeds(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    common = ["evaluate", "--policy", "hj-rule", "--agents", "3", "--trials", "8",
              "--repeats", "2", "--quiet"]
    assert main([*common, "--seed", "5", "--json", str(a)]) == 0
    assert main([*common, "--seed", "6", "--json", str(b)]) == 0
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    assert ra["seed"] == 5 and rb["seed"] == 6
    assert ra["per_repeat"] != rb["per_repeat"]


def test_compare_writes_results_markdown_and_both_figures(tmp_path, capsys):
    out = tmp_path / "cmp"  # does not exist yet: compare creates it
    argv = ["compare", "--policies", "none,hj-rule", "--scenario", "difficult",
            "--agents", "2,3", "--trials", "8", "--repeats", "2", "--seed", "5", "--quiet",
            "--out", str(out)]
    assert main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [
        "restrictiveness.png", "results.json", "results.md", "success_rate.png"]

    rows = json.loads((out / "results.json").read_text())
    assert isinstance(rows, list) and len(rows) == 4
    assert {(r["policy"], r["agents"]) for r in rows} == {
        ("none", 2), ("hj-rule", 2), ("none", 3), ("hj-rule", 3)}
    for r in rows:
        assert KEYS <= set(r)
        assert (r["scenario"], r["trials"], r["repeats"], r["seed"]) == ("difficult", 8, 2, 5)
    by = {(r["policy"], r["agents"]): r for r in rows}
    # On the difficult circle every path crosses the centre: nobody arrives without avoidance.
    for n in (2, 3):
        assert by[("none", n)]["success_rate"]["mean"] == 0.0
        assert by[("none", n)]["restrictiveness"]["mean"] == 0.0
        assert by[("hj-rule", n)]["success_rate"]["mean"] > 0.5

    md = (out / "results.md").read_text()
    assert "8 trials x 2 repeats, seed 5" in md
    table = [line for line in md.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + 4  # the header and one row per (policy, N)
    assert any(line.startswith("| hj-rule | difficult | 3 |") for line in table)

    for name in ("success_rate.png", "restrictiveness.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, name
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_compare_runs_every_policy_on_the_same_episodes(tmp_path):
    """The `none` row of a compare equals `lrcam evaluate --policy none` on the same seed."""
    out, single = tmp_path / "cmp", tmp_path / "none.json"
    assert main(["compare", "--policies", "hj-rule,none", "--agents", "3", "--trials", "8",
                 "--repeats", "2", "--seed", "9", "--quiet", "--out", str(out)]) == 0
    assert main(["evaluate", "--policy", "none", "--agents", "3", "--trials", "8",
                 "--repeats", "2", "--seed", "9", "--quiet", "--json", str(single)]) == 0
    row = next(r for r in json.loads((out / "results.json").read_text())
               if r["policy"] == "none")
    assert row["per_repeat"] == json.loads(single.read_text())["per_repeat"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--policy", "warp"], "unknown policy 'warp'"),
        (["compare", "--policies", "none,warp", "--out", "{tmp}/c"], "unknown policy 'warp'"),
        (["evaluate", "--scenario", "maze"], "unknown scenario 'maze'"),
        (["compare", "--scenario", "maze", "--out", "{tmp}/c"], "unknown scenario 'maze'"),
        (["evaluate", "--agents", "0"], "--agents: must be >= 1, got 0"),
        (["evaluate", "--agents", "1100"], "agent count must be in [1, 1024], got 1100"),
        (["compare", "--agents", "3,0", "--out", "{tmp}/c"], "agent count must be in [1, 1024]"),
        (["compare", "--agents", "1100", "--out", "{tmp}/c"],
         "agent count must be in [1, 1024], got 1100"),
        (["evaluate", "--json", "{tmp}/missing/r.json"], "does not exist"),
        (["evaluate", "--policy", "orca", "--tau", "0.2"],
         "--tau applies to --policy hj-rule, not 'orca'"),
        (["evaluate", "--policy", "hj-pairwise", "--tau", "0.2"],
         "--tau applies to --policy hj-rule, not 'hj-pairwise'"),
        (["evaluate", "--policy", "hj-rule", "--tau", "-1"],
         "--tau: must be a positive number, got -1"),
        (["evaluate", "--policy", "hj-rule", "--tau", "0"], "--tau: must be a positive number"),
        (["evaluate", "--policy", "hj-rule", "--tau", "nan"],
         "--tau: must be a positive number, got nan"),
        (["evaluate", "--policy", "lrcam", "--filtered", "-1"], "--filtered must be >= 0, got -1"),
        (["evaluate", "--policy", "orca", "--agents", "4", "--filtered", "5"],
         "number of filtered robots must be in [0, 4] (the moving robots), got 5"),
        (["evaluate", "--agents", "4", "--frozen", "2", "--filtered", "3"],
         "number of filtered robots must be in [0, 2] (the moving robots), got 3"),
        (["compare", "--agents", "6,3", "--filtered", "4", "--out", "{tmp}/c"],
         "number of filtered robots must be in [0, 3] (the moving robots), got 4"),
        (["evaluate", "--filtered-random"], "--filtered-random needs --filtered K"),
        (["evaluate", "--scenario", "random", "--agents", "32", "--density", "3"],
         "32 robots cannot be placed 2d = 0.6 m apart in a 3.27 m square"),
        (["evaluate", "--scenario", "random", "--preset", "packed"],
         "unknown preset 'packed' (known: sparse, dense)"),
        (["evaluate", "--scenario", "random", "--preset", "dense", "--side", "9"],
         "give --preset, --density or --side, not two of them"),
        (["evaluate", "--scenario", "moderate", "--density", "0.1"],
         "--density applies to the random, warehouse and shelves scenarios, not 'moderate'"),
        (["evaluate", "--scenario", "random", "--controllers", "goal,fly"],
         "unknown controller 'fly' for the random scenario"),
        (["evaluate", "--trials", "0"], "--trials: must be >= 1, got 0"),
    ],
)
def test_bad_input_is_one_line_with_exit_code_2(argv, message, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main([*argv, "--quiet"]) == 2
    captured = capsys.readouterr()
    assert message in captured.err
    assert len(captured.err.strip().splitlines()) == 1
    assert "Traceback" not in captured.err
    assert list(tmp_path.iterdir()) == []  # nothing written, no folder created



def test_ctrl_c_during_evaluate_leaves_no_json(tmp_path):
    """SIGINT while the trials run: exit code 130, "interrupted" once on stderr, and neither
    the JSON nor a temporary file. (The console script leaves through os._exit(130), and a
    watchdog ends the run if JAX swallows the KeyboardInterrupt; see lrcam.cli._on_sigint.)
    """
    out = tmp_path / "r.json"
    proc = start_lrcam(["evaluate", "--policy", "orca", "--agents", "6", "--trials", "5000",
                        "--repeats", "5", "--json", str(out)])
    seen, started = bytearray(), threading.Event()
    # The progress bar ("orca difficult N=6") appears once the first repeat has started.
    reader = threading.Thread(target=read_until, args=(proc.stderr, b"N=6", seen, started),
                              daemon=True)
    reader.start()
    try:
        assert started.wait(timeout=60), f"evaluation never started: {bytes(seen)!r}"
        time.sleep(1.0)  # well inside the rollout (5000 episodes take far longer)
        assert proc.poll() is None, "finished before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    err = bytes(seen).decode(errors="replace")
    assert code == 130, err
    assert err.count("lrcam: interrupted") == 1
    assert "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary file either
