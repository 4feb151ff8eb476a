"""The report's figures, drawn from the experiments' records into the output folder (the file
names the report links: ``fig2_success.png``, ``fig3_partial.png``, ``fig4_trajectories.gif``,
...). Nothing here runs a policy; ``lrcam.plotting`` draws.
"""

from __future__ import annotations

from pathlib import Path

from lrcam.reproduce import records
from lrcam.reproduce.lab import Plan


def fig2(rec: records.Baselines, plan: Plan, out: Path) -> None:
    from lrcam import plotting

    title = f"difficult r = 1.7, {plan.trials} trials x {plan.repeats} repeats, seed {plan.seed}"
    plotting.plot_metric_bars(rec.results, "success_rate", out / "fig2_success.png",
                              "success rate", title)
    plotting.plot_metric_bars(rec.results, "restrictiveness", out / "fig2_restrictiveness.png",
                              "restrictiveness factor", title)


def fig3(rec: records.PartialAdoption, plan: Plan, out: Path) -> None:
    from lrcam import plotting

    plotting.plot_grouped_bars(
        [f"K = {r.k}" for r in rec.rows],
        {"robots using LR-CAM": [(r.lrcam["mean"], r.lrcam["std"]) for r in rec.rows],
         "the others": [(r.others["mean"], r.others["std"]) for r in rec.rows]},
        out / "fig3_partial.png", "success rate",
        f"difficult r = 1.7, {rec.n} robots, K of them use LR-CAM")


def trajectories(rec: records.Trajectories, plan: Plan, out: Path) -> None:
    from lrcam import plotting

    for e in rec.episodes:
        title = f"difficult r = {e.radius}, {e.n} robots, seed {rec.seed}, lrcam"
        plotting.plot_trajectories(rec.sim, e.spec, e.traj, out / f"{e.fig}_trajectories.png",
                                   title=title)
        plotting.animate_trajectories(rec.sim, e.spec, e.traj, out / f"{e.fig}_trajectories.gif",
                                      max_frames=20 if plan.quick else 200)
