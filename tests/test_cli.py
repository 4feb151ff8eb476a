"""The command line: outputs, files, and one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from lrcam.cli import main


def test_simulate_prints_each_robots_outcome_and_writes_figures(tmp_path, capsys):
    png, gif = tmp_path / "t.png", tmp_path / "sub" / "t.gif"
    code = main(["simulate", "--scenario", "difficult", "--agents", "3", "--seed", "0",
                 "--plot", str(png), "--gif", str(gif)])
    out = capsys.readouterr().out
    assert code == 0
    for i in range(3):
        assert f"robot {i}: collided" in out
    assert "success 0.00" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_simulate_custom_scenario_reaches_goals(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\n'
                 '[[robot]]\nstart = [0, 2, 0]\ngoal = [1, 2.5]\n')
    assert main(["simulate", "--scenario", "custom", "--scenario-file", str(f)]) == 0
    out = capsys.readouterr().out
    assert "robot 0: reached at 4.1 s" in out and "robot 1: reached" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--agents", "0"], "--agents: must be >= 1, got 0"),
        (["simulate", "--radius", "-2"], "--radius: must be a positive number, got -2"),
        (["simulate", "--v-max", "0"], "--v-max: must be a positive number"),
        (["simulate", "--agents", "12", "--radius", "0.5"], "too small to place 12 robots"),
        (["simulate", "--scenario", "maze"], "unknown scenario 'maze'"),
        (["simulate", "--scenario", "custom"], "needs --scenario-file"),
        (["simulate", "--profile", "segway"], "unknown robot profile 'segway'"),
        (["evaluate", "--profile", "burger,segway"],
         "--profile: unknown robot profile 'segway'"),
        (["evaluate", "--profile", "burger,waffle_pi", "--v-max", "0.2"],
         "v_max and w_max override one robot's limits, not those of the team"),
        (["scoreboard", "--profile", "burger,waffle_pi", "--out", "unused"],
         "--profile burger,waffle_pi: the scoreboard runs one robot model (its rows may replace "
         "it), not a team of mixed models"),
        (["simulate", "--frozen", "9"], "frozen robots must be in [0, 6], got 9"),
        (["bench", "sim", "--envs", "0"], "--envs: must be >= 1"),
        (["simulate", "--scenario", "crossing", "--agents", "3"],
         "the crossing scenario has 2 robots, got 3"),
        (["simulate", "--seed", "1180591620717411303424"],
         "--seed: must be an integer in [0, 4294967295], got 1180591620717411303424"),
        (["evaluate", "--seed", "-1"], "--seed: must be an integer in [0, 4294967295], got -1"),
        (["reproduce", "--out", "x", "--seed", "2.5"], "--seed: expected an integer, got '2.5'"),
    ],
)
def test_bad_input_is_one_line_with_exit_code_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_bad_custom_file_from_the_shell_gives_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[[robot]]\nstart = [0, 0, 0]\ngoal = [1, 0]\ncontroller = "warp"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "lrcam", "simulate", "--scenario", "custom", "--scenario-file",
         str(f)], capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "lrcam: error: bad.toml: robot 0: unknown controller 'warp' (known: goal, path, "
        "stationary, wanderer, planned)"
    ]
    assert "Traceback" not in proc.stderr


def test_bench_sim_json(capsys):
    assert main(["bench", "sim", "--agents", "2", "--envs", "8", "--steps", "4", "--repeats", "2",
                 "--no-vmas", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["agent_steps_per_s"] > 0
    assert result["vmas_agent_steps_per_s"] is None and result["ratio_vs_vmas"] is None
    assert "vmas_reason" in result


@pytest.mark.parametrize("given", [None, "--xla_cpu_enable_fast_math=false"])
def test_the_cli_sets_its_xla_flags_only_where_the_user_has_none(given):
    """Unset: one XLA thread and the older CPU runtime (docs/performance.md, "XLA's CPU
    runtime"), set when the command line loads (before it loads JAX); a user's own XLA_FLAGS
    are kept."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if given is not None:
        env["XLA_FLAGS"] = given
    proc = subprocess.run(
        [sys.executable, "-c", "import os; import lrcam.cli; print(os.environ['XLA_FLAGS'])"],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    flags = proc.stdout.strip()
    if given is None:
        assert flags.split() == ["--xla_cpu_multi_thread_eigen=false",
                                 "intra_op_parallelism_threads=1",
                                 "--xla_cpu_use_thunk_runtime=false"]
    else:
        assert flags == given


def test_nothing_below_the_command_line_imports_it():
    """Imports point down: lrcam.cli may import any module; no module outside lrcam.cli (but the
    ``python -m lrcam`` entry point) imports lrcam.cli."""
    import ast
    from pathlib import Path

    import lrcam

    root = Path(lrcam.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        rel = path.relative_to(root)
        if rel.parts[0] == "cli" or rel == Path("__main__.py"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            offenders += [f"{rel}: {n}" for n in names
                          if n == "lrcam.cli" or n.startswith("lrcam.cli.")]
    assert not offenders


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--plot", "{tmp}/t.gif"], "--plot must name a .png file, got '{tmp}/t.gif'"),
        (["simulate", "--gif", "{tmp}"], "--gif '{tmp}' is a folder; it must name a file"),
        (["simulate", "--plot", "{file}/t.png"],
         "cannot write '{file}/t.png': '{file}' is not a writable folder"),
        (["evaluate", "--json", "{tmp}/r.txt", "--quiet"], "--json must name a .json file"),
        (["evaluate", "--json", "{tmp}/", "--quiet"], "--json '{tmp}/' is a folder"),
        (["compare", "--out", "{file}", "--quiet"], "--out '{file}' exists and is not a folder"),
        (["reproduce", "--out", "{file}/sub", "--quick"], "'{file}' is not a writable folder"),
        (["train", "--out", "{file}"], "--out '{file}' exists and is not a folder"),
        (["adapt", "--checkpoint", "p.msgpack", "--out", "{tmp}/p.json"],
         "--out must name a .msgpack file, got '{tmp}/p.json'"),
        (["hj", "compute", "--out", "{tmp}/t.png"], "--out must name a .npz file"),
        (["hj", "query", "--states", "s.npy", "--out", "{tmp}"], "--out '{tmp}' is a folder"),
        (["hj", "plot", "--out", "{tmp}/p.pdf"], "--out must name a .png file"),
        (["plot", "training", "{tmp}/run", "--out", "{tmp}/c.jpg"], "--out must name a .png"),
    ],
)
def test_a_bad_output_path_is_refused_before_any_work(argv, message, tmp_path, capsys):
    """Every output option of every command: a folder where a file goes, the wrong suffix, or
    a path under a regular file is one line, exit 2, before anything is computed or written
    (no output, nothing new on disk), naming only the user's path."""
    blocker = tmp_path / "file"
    blocker.write_text("a regular file")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.jsonl").write_text("")
    before = sorted(tmp_path.rglob("*"))

    def fill(text: str) -> str:
        return text.replace("{tmp}", str(tmp_path)).replace("{file}", str(blocker))

    assert main([fill(a) for a in argv]) == 2
    captured = capsys.readouterr()
    assert fill(message) in captured.err
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err
    assert captured.out == ""
    assert sorted(tmp_path.rglob("*")) == before
