"""Figures: trajectories as in the paper's Fig. 4/5 (one colour per robot, opacity growing with
time, start and goal marked, yellow dots where a robot did not follow its default controller,
each robot's number at both ends of its path, the scene's obstacles, the legend beside the axes),
an animated GIF of the same episode (:mod:`lrcam.animation`), and the bar charts, heat map and
curves of evaluations, training and benchmarks."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import FormatStrFormatter, LogLocator  # noqa: E402

from lrcam import robots  # noqa: E402
from lrcam.animation import animate_trajectories  # noqa: E402
from lrcam.config import SimConfig  # noqa: E402
from lrcam.drawing import (  # noqa: E402
    FROZEN_COLOUR,
    OVERRIDE_COLOUR,
    colours,
    discs,
    draw_obstacles,
    episode_arrays,
    figure_size,
    legend_outside,
    number_size,
    numbered,
    obstacle_handles,
    robot_number,
    scene_limits,
    setup_axes,
)
from lrcam.env import ABSENT, COLLIDED, FROZEN  # noqa: E402
from lrcam.episodes import Trajectory  # noqa: E402
from lrcam.io import atomic_write, read_jsonl  # noqa: E402
from lrcam.scenarios.base import EpisodeSpec  # noqa: E402

__all__ = ["OVERRIDE_COLOUR", "animate_trajectories", "plot_cost_curve", "plot_grouped_bars",
           "plot_heat_map", "plot_metric_bars", "plot_sweep", "plot_training",
           "plot_trajectories", "trajectory_figure"]


def trajectory_figure(
    sim: SimConfig,
    spec: EpisodeSpec,
    traj: Trajectory,
    episode: int = 0,
    title: str | None = None,
) -> Figure:
    """One episode of a recorded rollout as a figure (the caller saves and closes it): each
    robot's path in its colour, start and goal marked, its number at both ends of its path,
    the obstacles with their d/2 band (:mod:`lrcam.drawing`), the legend beside the axes."""
    pose, over, status = episode_arrays(traj, episode)
    n = pose.shape[1]
    cols = np.asarray(colours(n))
    lo, hi = scene_limits(spec, episode, pose, sim.obstacle_radius)
    fig, ax = plt.subplots(figsize=figure_size(lo, hi, 6.4, 2.4, 120), dpi=120)
    setup_axes(ax, lo, hi)
    draw_obstacles(ax, spec, episode, sim.obstacle_radius)
    present = status[0] != ABSENT
    frozen = np.flatnonzero(present & (status[0] == FROZEN))
    moving = np.flatnonzero(present & (status[0] != FROZEN))
    r = np.broadcast_to(robots.obstacle_radii(sim, n), (n,))  # each robot's d_ii / 2
    discs(ax, pose[0, frozen, :2], r[frozen], facecolors=FROZEN_COLOUR, alpha=0.6, zorder=4)
    _paths(ax, pose[:, moving, :2], cols[moving])
    _markers(ax, spec, episode, pose, over, status, cols, moving)
    discs(ax, pose[-1, moving, :2], r[moving], facecolors="none", edgecolors=cols[moving],
          linewidths=0.8, zorder=4)
    size = number_size(len(frozen) + len(moving))
    for i in np.flatnonzero(numbered(status)):
        c = FROZEN_COLOUR if status[0, i] == FROZEN else cols[i]
        robot_number(ax, int(i), pose[0, i, :2], c, f"robot-{i}-start", size)
        if np.any(pose[-1, i, :2] != pose[0, i, :2]):
            robot_number(ax, int(i), pose[-1, i, :2], c, f"robot-{i}-end", size)
    ax.set_title(title or f"{n} robots, {(pose.shape[0] - 1) * sim.dt:.1f} s")
    legend_outside(ax, _figure_handles(spec, episode, bool(len(frozen))))
    fig.tight_layout()
    return fig


def plot_trajectories(
    sim: SimConfig,
    spec: EpisodeSpec,
    traj: Trajectory,
    path: str | Path,
    episode: int = 0,
    title: str | None = None,
) -> None:
    """Draw one episode of a recorded rollout to a PNG (:func:`trajectory_figure`)."""
    fig = trajectory_figure(sim, spec, traj, episode, title)
    try:
        atomic_write(path, lambda p: fig.savefig(p, format="png"))
    finally:
        plt.close(fig)


def _paths(ax: plt.Axes, xy: np.ndarray, cols: np.ndarray) -> None:
    """The moving robots' paths ``xy`` [T, M, 2], opacity growing with time: a wide, faint band
    (the robot's footprint, its "tube") and a thin line (its centre)."""
    t, m = xy.shape[:2]
    if t < 2 or not m:
        return
    segs = np.stack([xy[:-1], xy[1:]], axis=2).transpose(1, 0, 2, 3).reshape(-1, 2, 2)
    rgba = np.repeat(cols, t - 1, axis=0)
    rgba[:, 3] = np.tile(np.linspace(0.15, 1.0, t - 1), m)
    ax.add_collection(LineCollection(list(segs), colors=rgba * [1, 1, 1, 0.35], linewidths=9))
    ax.add_collection(LineCollection(list(segs), colors=rgba, linewidths=1.6))


def _markers(ax: plt.Axes, spec: EpisodeSpec, episode: int, pose: np.ndarray, over: np.ndarray,
             status: np.ndarray, cols: np.ndarray, moving: np.ndarray) -> None:
    """Overrides (gold dots), starts (rings), goals (stars) and collisions (red crosses) of the
    moving robots."""
    steps, who = np.nonzero(over[:, moving])
    if steps.size:
        xy = pose[steps + 1, moving[who], :2]
        ax.scatter(xy[:, 0], xy[:, 1], s=6, c=OVERRIDE_COLOUR, zorder=4, lw=0)
    if not len(moving):
        return
    ax.scatter(pose[0, moving, 0], pose[0, moving, 1], marker="o", s=60, facecolors="none",
               edgecolors=cols[moving], lw=1.5, zorder=5)
    g = np.asarray(spec.goal[episode])[moving]
    ax.scatter(g[:, 0], g[:, 1], marker="*", s=110, c=cols[moving], zorder=5)
    hit = moving[status[-1, moving] == COLLIDED]
    if hit.size:
        ax.scatter(pose[-1, hit, 0], pose[-1, hit, 1], marker="x", s=70, c="red", zorder=6, lw=2)


def _figure_handles(spec: EpisodeSpec, episode: int, frozen: bool) -> list:
    handles = [
        plt.Line2D([], [], marker="o", ls="", mfc="none", mec="k", label="start"),
        plt.Line2D([], [], marker="*", ls="", c="k", ms=10, label="goal"),
        plt.Line2D([], [], marker="o", ls="", mfc="none", mec="k", ms=11,
                   label="end (disc of d/2)"),
        plt.Line2D([], [], marker="$0$", ls="", c="k", ms=7, label="robot number"),
        plt.Line2D([], [], marker="o", ls="", c=OVERRIDE_COLOUR, ms=4, label="overriding"),
        plt.Line2D([], [], marker="x", ls="", c="red", ms=7, mew=2, label="collision"),
    ]
    if frozen:
        handles.append(plt.Line2D([], [], marker="o", ls="", c=FROZEN_COLOUR, alpha=0.6, ms=10,
                                  label="frozen robot"))
    return handles + obstacle_handles(spec, episode)


def plot_metric_bars(
    results: list,  # list[lrcam.evaluation.EvalResult]
    metric: str,
    path: str | Path,
    ylabel: str,
    title: str = "",
) -> None:
    """Grouped bars, one group per agent count and one bar per policy, with error bars (std
    over repeats): the layout of the paper's Fig. 2."""
    policies = list(dict.fromkeys(r.policy for r in results))
    counts = sorted({r.agents for r in results})
    series: dict[str, list[tuple[float | None, float | None]]] = {}
    for name in policies:
        cells = []
        for n in counts:
            match = [r for r in results if r.policy == name and r.agents == n]
            s = match[0].stat(metric) if match else {"mean": None, "std": None}
            cells.append((s["mean"], s["std"]))
        series[name] = cells
    fraction = metric.endswith("_rate") or metric == "restrictiveness"
    plot_grouped_bars([f"N = {n}" for n in counts], series, path, ylabel, title,
                      fraction=fraction, legend_title="policy")


def plot_heat_map(values: np.ndarray, rows: list[str], columns: list[str], path: str | Path,
                  title: str, label: str) -> None:
    """A rows x columns grid of fractions in [0, 1] (NaN = no value, grey), each cell written
    in it: the scoreboard's success per scene and policy."""
    fig, ax = plt.subplots(figsize=(1.1 * len(columns) + 3.0, 0.32 * len(rows) + 1.6))
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="0.85")
    image = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, vmin=0.0, vmax=1.0,
                      aspect="auto")
    ax.set_xticks(range(len(columns)), columns, rotation=30, ha="right")
    ax.set_yticks(range(len(rows)), rows)
    for (i, j), v in np.ndenumerate(values):
        ax.text(j, i, "n/a" if not np.isfinite(v) else f"{v:.2f}", ha="center",
                va="center", fontsize=7)
    fig.colorbar(image, ax=ax, label=label, fraction=0.04)
    ax.set_title(title)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def plot_grouped_bars(
    groups: list[str],
    series: dict[str, list[tuple[float | None, float | None]]],
    path: str | Path,
    ylabel: str,
    title: str = "",
    fraction: bool = True,
    legend_title: str = "",
) -> None:
    """One group of bars per entry of ``groups``, one bar per series, each ``(mean, std)`` per
    group (None = not measured), with error bars.

    Every bar carries its mean as a small label, so a bar of height 0 (a policy that never
    succeeds, or never overrides) is told apart from a missing one ("n/a": no finite value).
    """
    names = list(series)
    n_bars = max(len(groups) * len(names), 1)
    # About a third of an inch per bar plus room for the axis and the legend on the right,
    # within a width that still fits a page or a screen.
    width_in = min(13.0, max(6.4, 0.34 * n_bars + 0.5 * len(groups) + 2.8))
    fig, ax = plt.subplots(figsize=(width_in, 4.6), dpi=120)
    width = 0.8 / max(len(names), 1)
    cols = colours(len(names))
    tops = []
    for k, name in enumerate(names):
        cells = series[name]
        mean_arr = np.array([np.nan if m is None else m for m, _ in cells], float)
        std_arr = np.array([0.0 if s is None else s for _, s in cells], float)
        x = np.arange(len(groups)) + (k - (len(names) - 1) / 2) * width
        ax.bar(x, np.nan_to_num(mean_arr), width * 0.92, yerr=std_arr, capsize=2.5,
               label=name, color=cols[k], error_kw={"lw": 0.9})
        top = np.where(np.isfinite(mean_arr), np.nan_to_num(mean_arr) + std_arr, 0.0)
        tops.extend(top.tolist())
        for xi, m, t in zip(x, mean_arr, top, strict=True):
            text = "n/a" if not np.isfinite(m) else f"{m:.2f}"
            ax.annotate(text, (float(xi), float(max(t, 0.0))), xytext=(0, 3),
                        textcoords="offset points", ha="center", va="bottom", rotation=90,
                        fontsize=6.5, color="0.15")
    ax.set_xticks(np.arange(len(groups)), groups)
    ax.set_xlim(-0.5, len(groups) - 0.5)
    ax.set_ylabel(ylabel)
    if fraction:
        ax.set_ylim(0, 1.17)  # room above 1.0 for the labels
        ax.set_yticks(np.linspace(0, 1, 6))
    else:
        ax.set_ylim(0, 1.2 * max([t for t in tops if np.isfinite(t)] + [1e-9]))
    ax.grid(axis="y", alpha=0.3)
    ax.set_axisbelow(True)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
              title=legend_title or None, title_fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def plot_training(metrics_jsonl: str | Path, path: str | Path) -> None:
    """Training curves of a run: success and restrictiveness (training rollouts and validation)
    against agent-steps, and the losses."""
    rows = read_jsonl(metrics_jsonl, "metrics file", ("agent_steps",))
    if not rows:
        raise ValueError(f"{str(metrics_jsonl)!r} holds no metrics yet")
    steps = np.array([r["agent_steps"] for r in rows], float) / 1e6
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), dpi=110)
    ax = axes[0]
    ax.plot(steps, [r.get("train_success", np.nan) for r in rows], label="training rollouts",
            color="0.6")
    _validation_curves(ax, steps, rows, "val_success_")
    ax.set_ylabel("success rate")
    ax = axes[1]
    ax.plot(steps, [r.get("train_restrictiveness", np.nan) for r in rows], color="0.6",
            label="training rollouts")
    _validation_curves(ax, steps, rows, "val_restrictiveness_")
    ax.set_ylabel("restrictiveness")
    ax = axes[2]
    for k in ("actor_loss", "critic_loss", "recon_loss"):
        ax.plot(steps, [r.get(k, np.nan) for r in rows], label=k)
    ax.set_yscale("symlog", linthresh=1e-2)
    ax.legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("agent-steps [millions]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def plot_sweep(runs: dict[str, list[dict]], path: str | Path) -> None:
    """The validation success of every run of a sweep (one line per run) against agent-steps,
    one panel per validation cell (team size, or a named scene)."""
    keys = sorted({k for rows in runs.values() for r in rows for k in r
                   if k.startswith("val_success_")},
                  key=lambda k: (0, int(k[12:]), "") if k[12:].isdigit() else (1, 0, k))
    fig, axes = plt.subplots(1, max(len(keys), 1), figsize=(4 * max(len(keys), 1), 3.6),
                             dpi=110, squeeze=False)
    for ax, k in zip(axes[0], keys, strict=False):
        for name, rows in runs.items():
            pts = [(r["agent_steps"] / 1e6, r[k]) for r in rows if k in r]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="o", ms=2, lw=1, label=name)
        tail = k[12:]
        ax.set_title(f"validation N = {tail}" if tail.isdigit() else f"validation {tail}")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("agent-steps [millions]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    if runs and keys:
        axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def _validation_curves(ax: plt.Axes, steps: np.ndarray, rows: list, prefix: str) -> None:
    """One line per validation cell ``prefix + N`` (team size) or ``prefix + name`` (a named
    scene, e.g. the two-robot crossing) of a training run."""
    def order(k: str) -> tuple[int, str]:
        tail = k[len(prefix):]
        return (int(tail), "") if tail.isdigit() else (10**6, tail)

    keys = sorted({k for r in rows for k in r if k.startswith(prefix)}, key=order)
    for k in keys:
        pts = [(s, r[k]) for s, r in zip(steps, rows, strict=True) if k in r]
        tail = k[len(prefix):]
        label = f"validation N = {tail}" if tail.isdigit() else f"validation {tail}"
        ax.plot(*zip(*pts, strict=True), marker="o", ms=3, label=label)
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)


def plot_cost_curve(result: dict, path: str | Path) -> None:
    """Cost of one control step against the team size, one line per policy, log-log (a
    :func:`lrcam.bench_policies.bench_policy` result): the median with the p99 as a dashed line."""
    fig, ax = plt.subplots(figsize=(5.2, 3.8), dpi=120)
    for k, name in enumerate(result["policies"]):
        cells = sorted((c for c in result["cells"] if c["policy"] == name),
                       key=lambda c: c["agents"])
        n = [c["agents"] for c in cells]
        colour = f"C{k}"
        ax.plot(n, [c["median_ms"] for c in cells], marker="o", color=colour, label=name)
        ax.plot(n, [c["p99_ms"] for c in cells], ls="--", lw=0.8, color=colour)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    counts = sorted({c["agents"] for c in result["cells"]})
    ax.set_xticks(counts, [str(n) for n in counts])
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(FormatStrFormatter(""))
    ax.set_xlabel("robots")
    ax.set_ylabel("one control step [ms] (median; dashed: p99)")
    ax.set_title(f"random poses, {result['density']:g} robots/m$^2$", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
