"""`lrcam reproduce --quick`: every part of the paper's experiments runs end to end, and the
report says what the evaluations said."""

import importlib
import importlib.resources
import json
import re
from pathlib import Path

import pytest

from lrcam.cli import main
from lrcam.config import SimConfig
from lrcam.io import data_path
from lrcam.learned.checkpoint import load_policy_checkpoint
from lrcam.reproduce import PARTS, Plan, claims, experiments, lab, report, runner, sections


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--out", str(out), "--quick", "--quiet"]) == 0
    return out


def test_quick_report_has_every_part_figure_and_claim(quick):
    report = (quick / "report.md").read_text()
    for title in ("Fig. 2", "Fig. 3", "Table I:", "Tables II and III", "Table IV",
                  "Moderate scenario", "Fig. 4 and 5", "Training cost", "Claims checked",
                  "Software and machine", "Wall time"):
        assert f"## {title}" in report, title
    assert "lrcam reproduce --out" in report and "--quick" in report
    assert "8 trials x 2 repeats" in report and "seed 0" in report
    assert "Partial report" not in report
    for name in ("fig2_success.png", "fig2_restrictiveness.png", "fig3_partial.png",
                 "fig4_trajectories.png", "fig5_trajectories.png"):
        assert (quick / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"({name})" in report
    for name in ("fig4_trajectories.gif", "fig5_trajectories.gif"):
        assert (quick / name).read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    # Each claim row says yes or no, with its numbers.
    claims = re.findall(r"^\| (.+?) \| (yes|\*\*no\*\*) \| (.+) \|$", report, re.M)
    assert len(claims) >= 8
    # The paper's table values sit beside ours (--quick: N = 8 for Table I, N = 6 for II-IV).
    for paper_value in ("0.85", "0.91", "0.75", "0.56", "0.48"):
        assert f"| {paper_value} |" in report, paper_value


def test_quick_results_match_the_report(quick):
    results = json.loads((quick / "results.json").read_text())
    assert {r["part"] for r in results} == {"fig2", "fig3", "table1", "reward", "history",
                                            "moderate", "variants"}
    assert all(r["trials"] == 8 and r["repeats"] == 2 and r["seed"] == 0 for r in results)
    assert all(len(r["per_repeat"]) == 2 for r in results)
    report = (quick / "report.md").read_text()
    # Fig. 2 (--quick: the largest team only): the lrcam cell is the mean ± std of its run.
    fig2 = {(r["policy"], r["agents"]): r for r in results if r["part"] == "fig2"}
    assert {n for _, n in fig2} == {6}
    s = fig2[("lrcam", 6)]["success_rate"]
    row = next(line for line in report.splitlines() if line.startswith("| 6 | "))
    assert f"{s['mean']:.3f} ± {s['std']:.3f}" in row
    # Fig. 3: partial adoption reports both groups; all-LR-CAM and none do not need to.
    fig3 = [r for r in results if r["part"] == "fig3"]
    assert [r["policy"] for r in fig3] == ["K=0 (none)", "K=1", "K=2", "K=3", "K=4", "K=5"]
    assert all(set(r["groups"]) == {"filtered", "unfiltered"} for r in fig3[1:5])
    # Table I: both radii, all neighbours and the 6 most critical, before and after adapting.
    t1 = [r for r in results if r["part"] == "table1"]
    assert len(t1) == 8 and {r["options"]["radius"] for r in t1} == {1.7, 5.5}
    assert all(r["agents"] == 8 for r in t1)
    agent, _, _ = load_policy_checkpoint(quick / "adapted_8.msgpack")
    assert agent.nets.slots == 7


def test_bad_reproduce_input_is_a_one_line_error(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--only", "fig2,nope"]) == 2
    assert "unknown part 'nope'" in capsys.readouterr().err
    a_file = tmp_path / "f"
    a_file.write_text("x")
    assert main(["reproduce", "--out", str(a_file)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path), "--trials", "0"]) == 2
    assert "--trials: must be >= 1, got 0" in capsys.readouterr().err


def test_plan_validates_its_settings():
    with pytest.raises(ValueError, match="repeats must be an integer >= 1"):
        Plan(repeats=0)
    assert set(PARTS) == {"fig2", "fig3", "table1", "reward", "history", "moderate",
                          "trajectories", "training"}


def test_every_part_has_its_steps_in_order():
    assert tuple(runner.STEPS) == PARTS


def test_training_cost_reads_the_logs_shipped_in_the_package(tmp_path):
    shipped = importlib.resources.files("lrcam") / "data" / "training"
    assert lab.TRAINING_LOGS == data_path("training") == Path(str(shipped))
    docs = Path(__file__).resolve().parents[1] / "docs" / "results" / "training"
    for fname in lab.TRAINING_RUNS.values():
        assert (shipped / fname).is_file(), fname
        if docs.is_dir():  # a source checkout: the package's copy is the one docs/ links to
            assert (shipped / fname).read_bytes() == (docs / fname).read_bytes(), fname
    the_lab = lab.Lab(tmp_path, Plan(), SimConfig(), False, lab.TRAINING_LOGS)
    rec = experiments.training_cost(the_lab)
    assert set(rec.runs) == set(lab.TRAINING_RUNS)
    for run in rec.runs.values():
        assert run is not None and run.records and run.best is not None
        assert all("val_score" in d for d in run.records)
    section = sections.training(rec, the_lab.plan)
    assert "log not found" not in section.body
    assert "| HJ reward (paper policy) | it " in section.body
    (claim,) = claims.training(rec)
    assert re.fullmatch(r"HJ \d+\.\d\d M, distance (\d+\.\d\d M|never)", claim[2])


def test_a_report_of_an_unfinished_run_says_it_is_partial(tmp_path):
    plan = Plan(parts=("fig2", "training"))
    done = [sections.Section("fig2", "Fig. 2: x", "body")]
    report.write(tmp_path, plan, [], done, 1.0, "", {})
    text = (tmp_path / "report.md").read_text()
    assert ("**Partial report**: 1 of 2 parts finished (not yet: training); the run is still "
            "going, or was stopped before it could say so." in text)
    report.write(tmp_path, plan, [], done, 1.0, "", {}, "was interrupted during training")
    assert ("1 of 2 parts finished (not yet: training); the run was interrupted during training."
            in (tmp_path / "report.md").read_text())
    done.append(sections.Section("training", "Training cost", "body"))
    report.write(tmp_path, plan, [], done, 2.0, "", {})
    assert "Partial report" not in (tmp_path / "report.md").read_text()


def test_a_stopped_run_never_leaves_a_report_that_looks_complete(tmp_path):
    """A real run into a folder that holds an earlier run's complete report, stopped at each
    point a run can stop: killed before its first part ends (the report written at its start is
    all there is), interrupted (Ctrl-C) or failing during a part."""
    runner.run(tmp_path, Plan(parts=("training",)), progress=False, log=lambda _: None)
    assert "Partial report" not in (tmp_path / "report.md").read_text()
    seen = {}

    def stop(error):
        def log(line):
            if line == "reproduce: training ...":  # nothing finished yet: as after kill -9
                seen["start"] = (tmp_path / "report.md").read_text()
                seen["results"] = (tmp_path / "results.json").read_text()
            if line == "reproduce: fig2 ...":
                raise error
        return log

    plan = Plan(parts=("training", "fig2"), quick=True)
    with pytest.raises(KeyboardInterrupt):
        runner.run(tmp_path, plan, progress=False, log=stop(KeyboardInterrupt()))
    assert ("**Partial report**: 0 of 2 parts finished (not yet: training, fig2); the run is "
            "still going, or was stopped before it could say so." in seen["start"])
    assert json.loads(seen["results"]) == []
    text = (tmp_path / "report.md").read_text()
    assert ("**Partial report**: 1 of 2 parts finished (not yet: fig2); the run was interrupted "
            "during fig2." in text)
    assert "## Training cost" in text and "## Fig. 2" not in text
    with pytest.raises(RuntimeError):
        runner.run(tmp_path, plan, progress=False, log=stop(RuntimeError("out of disk\nspace")))
    assert ("1 of 2 parts finished (not yet: fig2); the run failed during fig2 (RuntimeError: out "
            "of disk space)." in (tmp_path / "report.md").read_text())


def test_the_presenting_modules_never_import_the_experiments():
    import ast

    for name in ("claims", "sections", "figures", "report"):
        tree = ast.parse(Path(importlib.import_module(f"lrcam.reproduce.{name}").__file__)
                         .read_text())
        imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom | ast.Import)
                    for a in n.names}
        imported |= {n.module for n in ast.walk(tree)
                     if isinstance(n, ast.ImportFrom) and n.module}
        assert not {"experiments", "lrcam.reproduce.experiments", "runner"} & imported, name
