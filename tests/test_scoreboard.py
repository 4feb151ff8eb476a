"""lrcam scoreboard: every cell equals its own evaluation, the tables and heat map agree with
results.json, a rerun resumes from the saved cells, a partial run says so, bad input is one
line."""

import json
import re

import pytest

from lrcam import scenarios
from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.evaluation import evaluate
from lrcam.policies import make_policy
from lrcam.scoreboard import Row, Settings, report, rows, run_scoreboard
from lrcam.scoreboard.run import cell_path

SMALL = [Row("difficult N=2", "difficult", "difficult", 2),
         Row("difficult N=3", "difficult", "difficult", 3)]
POLICIES = ["none", "hj-pairwise"]
SETTINGS = Settings(trials=3, repeats=2, seed=5)


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    out = tmp_path_factory.mktemp("board")
    assert run_scoreboard(out, SMALL, POLICIES, SETTINGS, SimConfig(), progress=False)
    return out


def test_every_cell_is_the_evaluation_of_its_row_and_policy(board):
    data = json.loads((board / "results.json").read_text())
    assert data["complete"] and data["settings"] == {"trials": 3, "repeats": 2, "seed": 5}
    assert [r["name"] for r in data["rows"]] == [r.name for r in SMALL]
    sim = SimConfig()
    for cell in data["cells"]:
        row = next(r for r in SMALL if r.name == cell["row"])
        cfg = scenarios.make_config(row.scenario, num_agents=row.agents)
        alone = evaluate(make_policy(cell["policy"], sim), row.scenario, cfg, sim, trials=3,
                         repeats=2, seed=5, progress=False).as_dict()
        for metric in ("success_rate", "collision_rate", "restrictiveness"):
            assert cell["result"][metric] == alone[metric], (cell["row"], cell["policy"])
    # The filter keeps a head-on pair apart; their default controllers do not.
    by = {(c["row"], c["policy"]): c["result"] for c in data["cells"]}
    assert by[("difficult N=2", "hj-pairwise")]["success_rate"]["mean"] == 1.0
    assert by[("difficult N=2", "none")]["collision_rate"]["mean"] == 1.0


def test_tables_show_the_json_figures_with_the_best_in_bold(board):
    data = json.loads((board / "results.json").read_text())
    text = (board / "scoreboard.md").read_text()
    section = text.split("## Success rate (per robot)")[1].split("##")[0]
    for row in SMALL:
        line = next(ln for ln in section.splitlines() if ln.startswith(f"| {row.name} |"))
        shown = [c.strip() for c in line.strip("|").split("|")][1:]
        cells = {c["policy"]: c for c in data["cells"] if c["row"] == row.name}
        values = {p: cells[p]["result"]["success_rate"]["mean"] for p in POLICIES}
        top = max(values.values())
        for p, text_cell in zip(POLICIES, shown, strict=True):
            assert float(re.sub(r"[*]", "", text_cell).split()[0]) == pytest.approx(
                values[p], abs=5e-4)
            assert text_cell.startswith("**") == (round(values[p], 3) == round(top, 3))
    # none never counts as the least restrictive: it does not filter.
    section = text.split("## Restrictiveness factor")[1].split("##")[0]
    assert all("**" not in ln.split("|")[2] for ln in section.splitlines()
               if ln.startswith("| difficult"))
    assert (board / "success_heatmap.png").read_bytes()[:4] == b"\x89PNG"
    # The cells' own time adds up across resumed runs: the header gives their sum.
    total = sum(c["wall_s"] for c in data["cells"]) / 60
    assert f"Evaluation time of the 4 timed cells: {total:.1f} min in all" in text


def test_a_rerun_reuses_the_saved_cells_and_other_settings_run_again(board, tmp_path):
    stamps = {p: cell_path(board, r, p).stat().st_mtime_ns for r in SMALL for p in POLICIES}
    assert run_scoreboard(board, SMALL, POLICIES, SETTINGS, SimConfig(), progress=False)
    assert stamps == {p: cell_path(board, r, p).stat().st_mtime_ns for r in SMALL
                      for p in POLICIES}
    # A partial run (one of two rows) says so and marks the missing cells.
    cells = [json.loads(cell_path(board, SMALL[0], p).read_text()) for p in POLICIES]
    text = report.markdown(SMALL, POLICIES, cells, SETTINGS, complete=False, wall_s=None)
    assert "**Partial: 2 of 4 cells**" in text and "| difficult N=3 | … | … |" in text
    other = Settings(trials=2, repeats=1, seed=5)
    out = tmp_path / "b"
    run_scoreboard(out, SMALL[:1], ["none"], other, SimConfig(), progress=False)
    assert json.loads(cell_path(out, SMALL[0], "none").read_text())["settings"]["trials"] == 2


def test_the_matrix_names_every_family_once_per_row():
    full, quick = rows(), rows(quick=True)
    names = [r.name for r in full]
    assert len(names) == len(set(names)) == len({r.slug() for r in full})
    assert {r.family for r in quick} == {r.family for r in full}
    assert {r.name for r in quick} <= set(names)
    sim = SimConfig()
    for r in full:  # every row is a valid scene
        scenarios.validate(scenarios.make_config(r.scenario, **r.scenario_options()), sim)


@pytest.mark.parametrize("argv, message", [
    (["--policies", "none,bogus"], "unknown policy 'bogus'"),
    (["--policies", "none,none"], "names a policy twice"),
    (["--rows", "nothing-like-this"], "matches no row"),
    (["--rows", "difficult,mixd"], "--rows: 'mixd' matches no row of the matrix (rows: "),
    (["--checkpoint", "x.msgpack", "--policies", "none"], "applies to lrcam"),
    (["--trials", "0"], "--trials"),
])
def test_bad_scoreboard_input_is_one_line_with_exit_code_2(tmp_path, capsys, argv, message):
    assert main(["scoreboard", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_report_only_writes_the_reports_from_the_saved_cells_and_runs_none(board, tmp_path,
                                                                          capsys):
    import shutil

    out = tmp_path / "b"
    shutil.copytree(board / "cells", out / "cells")
    argv = ["scoreboard", "--out", str(out), "--rows", "difficult N=2,difficult N=3",
            "--policies", "none,hj-pairwise,hj-rule", "--trials", "3", "--repeats", "2",
            "--seed", "5", "--quiet", "--report-only"]
    assert main(argv) == 0
    assert "from 4 of 6 saved cells" in capsys.readouterr().out
    assert "**Partial: 4 of 6 cells**" in (out / "scoreboard.md").read_text()
    data = json.loads((out / "results.json").read_text())
    ours = json.loads((board / "results.json").read_text())
    assert not data["complete"] and len(data["cells"]) == 4
    assert [c["result"] for c in data["cells"]] == [c["result"] for c in ours["cells"]]
    assert not cell_path(out, SMALL[0], "hj-rule").exists()
    assert (out / "success_heatmap.png").stat().st_size > 0
    assert main(["scoreboard", "--out", str(tmp_path / "empty"), "--report-only"]) == 2
    assert "holds no saved cells" in capsys.readouterr().err


def test_fleet_rows_run_fewer_episodes_and_say_so():
    """Fleet rows (256 and 1024 robots) cap the episodes of their cells, name the cap, and
    record what ran; other rows run the scoreboard's."""
    from lrcam.policies import make_policy
    from lrcam.scoreboard.matrix import FLEETS, Row
    from lrcam.scoreboard.run import Settings, run_cell

    fleet = [r for r in rows() if r.family == "fleet"]
    assert sorted((r.agents, dict(r.options)["preset"]) for r in fleet) == [
        (n, p) for n, _ in FLEETS for p in ("dense", "sparse")]
    for r in fleet:
        t, k = r.max_episodes
        assert r.name.endswith(f"({t} x {k})") and r.episodes(100, 5) == (t, k)
        assert r.episodes(1, 1) == (1, 1)  # never more than the scoreboard's
    assert all(r.episodes(100, 5) == (100, 5) for r in rows() if r.family != "fleet")
    row = Row("capped", "fleet", "difficult", 3, (), (1, 1))
    settings = Settings(trials=3, repeats=2)
    rec = run_cell(row, "none", make_policy("none", SimConfig()), SimConfig(), settings)
    assert rec["episodes"] == [1, 1] and rec["settings"]["trials"] == 3
    assert (rec["result"]["trials"], rec["result"]["repeats"]) == (1, 1)


def test_timing_rows_carry_their_delays_and_rate_limits_into_the_cells_simulator():
    """The timing family: 5 timings on random dense N=16 and difficult N=6, each row's
    SimConfig the scoreboard's with its own delay or rate limits; --quick keeps one."""
    from lrcam.scoreboard.matrix import TIMINGS

    timing = [r for r in rows() if r.family == "timing"]
    assert len(timing) == 2 * len(TIMINGS) == 10
    assert {r.name.split(", ")[-1] for r in timing} == {"random dense N=16", "difficult N=6"}
    assert [r.name for r in rows(quick=True) if r.family == "timing"] == [
        "obs delay 0.2 s, random dense N=16"]
    by = {r.name: r for r in timing}
    base = SimConfig(pos_noise=0.02)
    sim = by["obs delay 0.2 s, random dense N=16"].sim_config(base)
    assert (sim.obs_steps, sim.cmd_steps, sim.pos_noise) == (2, 0, 0.02)
    assert dict(by["obs delay 0.2 s, random dense N=16"].options) == {"preset": "dense"}
    assert by["cmd delay 0.1 s, difficult N=6"].sim_config(base).cmd_steps == 1
    nav2 = by["rate limits 2.5 m/s^2, 3.2 rad/s^2 (Nav2 TB3), difficult N=6"].sim_config(base)
    assert (nav2.profile.accel_max, nav2.profile.alpha_max) == (2.5, 3.2)
    assert nav2.profile.name == "burger" and nav2.timed and not nav2.obs_steps
    assert by["rate limits 2.5 m/s^2, 10 rad/s^2, difficult N=6"].sim_config(
        base).profile.alpha_max == 10.0
    assert all(r.sim_config(base) is base for r in rows() if r.family not in ("timing",
                                                                               "robots"))
    with pytest.raises(ValueError, match="unknown simulator overrides"):
        Row("x", "timing", "difficult", 2, sim=(("obs_dly", 0.1),))


def test_robot_rows_run_a_waffle_pi_team_with_its_own_danger_radius():
    robots = {r.name: r for r in rows() if r.family == "robots"}
    assert set(robots) == {"waffle_pi, random dense N=16", "waffle_pi, difficult N=6",
                           "burger,waffle_pi, random dense N=16", "burger,waffle_pi, difficult N=6"}
    sim = robots["waffle_pi, difficult N=6"].sim_config(SimConfig(obs_delay=0.1))
    assert (sim.profile.name, sim.danger_radius, sim.obs_steps) == ("waffle_pi", 0.53, 1)
    assert not sim.mixed_models
    mixed = robots["burger,waffle_pi, difficult N=6"].sim_config(SimConfig(obs_delay=0.1))
    assert mixed.team_names() == "burger,waffle_pi" and mixed.obs_steps == 1
    assert mixed.danger_radius == pytest.approx(0.53)  # the largest pair's; each its own d_ij
    slow = Row("x", "robots", "difficult", 6, sim=(("alpha_max", 3.2), ("profile", "waffle_pi")))
    assert (slow.sim_config(SimConfig()).profile.w_max, slow.sim_config(
        SimConfig()).profile.alpha_max) == (1.82, 3.2)


def test_a_saved_cell_of_another_timing_is_never_reused(tmp_path):
    """Same row name (same cell file), other timing: the cell runs again and records the
    simulator it ran on; an old cell without that record counts as the default SimConfig."""
    from lrcam.scoreboard.run import run_cell

    late = [Row("t N=2", "timing", "difficult", 2, sim=(("obs_delay", 0.2),))]
    ideal = [Row("t N=2", "timing", "difficult", 2)]
    path = cell_path(tmp_path, late[0], "none")
    settings = Settings(trials=1, repeats=1)
    run_scoreboard(tmp_path, late, ["none"], settings, SimConfig(), progress=False)
    cell = json.loads(path.read_text())
    assert cell["sim"]["obs_delay"] == 0.2 and cell["sim"]["accel_max"] is None
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["rows"][0]["sim"] == {"obs_delay": 0.2} and data["sim"]["obs_delay"] == 0.0
    stamp = path.stat().st_mtime_ns
    run_scoreboard(tmp_path, late, ["none"], settings, SimConfig(), progress=False)
    assert path.stat().st_mtime_ns == stamp  # same timing: reused
    run_scoreboard(tmp_path, ideal, ["none"], settings, SimConfig(), progress=False)
    assert json.loads(path.read_text())["sim"]["obs_delay"] == 0.0  # ran again
    stamp = path.stat().st_mtime_ns
    run_scoreboard(tmp_path, ideal, ["none"], settings, SimConfig(cmd_delay=0.1),
                   progress=False)  # the scoreboard's own timing counts too
    assert json.loads(path.read_text())["sim"]["cmd_delay"] == 0.1
    assert path.stat().st_mtime_ns != stamp
    old = run_cell(ideal[0], "none", make_policy("none", SimConfig()), SimConfig(), settings)
    del old["sim"]  # a cell saved before cells recorded their simulator
    path.write_text(json.dumps(old))
    stamp = path.stat().st_mtime_ns
    run_scoreboard(tmp_path, ideal, ["none"], settings, SimConfig(), progress=False)
    assert path.stat().st_mtime_ns == stamp
    run_scoreboard(tmp_path, late, ["none"], settings, SimConfig(), progress=False)
    assert json.loads(path.read_text())["sim"]["obs_delay"] == 0.2


def test_a_timing_cell_is_the_evaluation_on_the_rows_simulator():
    from lrcam.scoreboard.run import cell_job

    row = Row("rate N=3", "timing", "difficult", 3,
              sim=(("accel_max", 2.5), ("alpha_max", 3.2), ("cmd_delay", 0.1)))
    settings = Settings(trials=2, repeats=1, seed=3)
    rec = cell_job(row, "hj-pairwise", {}, SimConfig(), settings)
    sim = row.sim_config(SimConfig())
    cfg = scenarios.make_config("difficult", num_agents=3)
    alone = evaluate(make_policy("hj-pairwise", sim), "difficult", cfg, sim, trials=2,
                     repeats=1, seed=3, progress=False).as_dict()
    assert rec["sim"] == sim.timing_record()
    assert (rec["sim"]["accel_max"], rec["sim"]["alpha_max"], rec["sim"]["cmd_delay"]) == (
        2.5, 3.2, 0.1)
    for metric in ("success_rate", "collision_rate", "restrictiveness", "min_separation_m"):
        assert rec["result"][metric] == alone[metric], metric
