"""An animated GIF of one episode: robots as discs of radius d/2 with their trails, each robot's
number following it, the scene's obstacles and the legend beside the axes (:mod:`lrcam.drawing`).

The playback speed, a multiple of real time, follows from the frame rate and the steps a frame
advances: speed = steps per frame x dt / frame duration. A GIF stores each frame's duration in
hundredths of a second, so durations are whole multiples of 10 ms. By default (``speed=None``) a
frame lasts 1 / ``fps`` and advances one step (dt = 0.1 s at 20 frames/s: 2x real time), or as
many whole steps as keep the GIF within ``max_frames`` frames (a longer episode plays faster).
With ``speed`` given, the steps per frame and the duration are chosen to play at that speed
(exactly where 10 ms steps allow, else as close as they do), a frame lasting at least 40 ms and
the GIF keeping within ``max_frames`` frames (a long episode at a slow speed gets fewer frames
per second). The title says the policy and the speed, with the time of the frame (``t = ...
s``); a line below the axes says how the speed comes about. The last frame stays up a second
longer before the GIF starts again.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import EllipseCollection, LineCollection  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.text import Annotation, Text  # noqa: E402
from PIL import Image  # noqa: E402

from lrcam import robots  # noqa: E402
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
from lrcam.io import atomic_write  # noqa: E402
from lrcam.scenarios.base import EpisodeSpec  # noqa: E402

MIN_SPEED, MAX_SPEED = 0.01, 1000.0  # playback speeds one may ask for [x real time]
MIN_FRAME_MS = 40  # the shortest frame a chosen speed gets (many viewers slow shorter ones)
MAX_FRAME_MS = 655_350  # the longest a GIF can hold (16 bits of hundredths of a second)
HOLD_LAST_MS = 1000  # the last frame stays up at least this long


class GifPlan(NamedTuple):
    """Which poses a GIF shows and how fast: ``frames`` (pose indices, the first and the last
    included), ``steps_per_frame``, ``frame_ms`` (each frame's duration but the last's, which
    holds at least :data:`HOLD_LAST_MS`) and ``speed`` (x real time)."""

    frames: tuple[int, ...]
    steps_per_frame: int
    frame_ms: int
    speed: float

    def speed_text(self) -> str:
        """The speed as a title says it, e.g. ``2x``, ``0.5x``, ``2.86x``."""
        return f"{self.speed:.0f}x" if self.speed >= 100 else f"{self.speed:.3g}x"

    def explain(self, dt: float) -> str:
        """How the speed comes about, e.g. "20 frames/s, 1 step of 0.1 s per frame: 2x real
        time"."""
        steps = "step" if self.steps_per_frame == 1 else "steps"
        return (f"{1000 / self.frame_ms:.3g} frames/s, {self.steps_per_frame} {steps} of "
                f"{dt:g} s per frame: {self.speed_text()} real time")


def check_speed(speed: float) -> float:
    """A playback speed in [MIN_SPEED, MAX_SPEED] (a one-line ValueError otherwise)."""
    x = float(speed)
    if not (math.isfinite(x) and MIN_SPEED <= x <= MAX_SPEED):
        raise ValueError(f"the GIF speed must be a number in [{MIN_SPEED:g}, {MAX_SPEED:g}] "
                         f"(x real time), got {speed!r}")
    return x


def plan_frames(num_poses: int, dt: float, fps: float = 20, max_frames: int = 200,
                speed: float | None = None) -> GifPlan:
    """The frames and their timing for an episode of ``num_poses`` poses (module docstring)."""
    max_frames = max(int(max_frames), 2)
    need = max(1, math.ceil((num_poses - 1) / (max_frames - 1) - 1e-9))
    if speed is None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        stride, ms = need, max(20, 10 * round(100 / fps))
    else:
        speed = check_speed(speed)
        lo = max(need, math.ceil(MIN_FRAME_MS * speed / (1000 * dt) - 1e-9))
        best: tuple[float, int, int] | None = None
        for s in range(lo, lo + 50):
            m = 10 * max(1, round(s * dt * 100 / speed))
            err = abs(s * dt * 1000 / m - speed) / speed
            if best is None or err < best[0] - 1e-12:
                best = (err, s, m)
            if err < 1e-3:
                break
        assert best is not None
        _, stride, ms = best
        if ms > MAX_FRAME_MS:
            raise ValueError(f"a GIF at {speed:g}x real time of {num_poses - 1} steps in at most "
                             f"{max_frames} frames needs {ms / 1000:g} s per frame, more than a "
                             f"GIF holds ({MAX_FRAME_MS / 1000:g} s): ask for a faster speed")
    frames = list(range(0, max(num_poses, 1), stride))
    if frames[-1] != num_poses - 1 and num_poses > 1:
        frames.append(num_poses - 1)
    return GifPlan(tuple(frames), stride, ms, stride * dt * 1000 / ms)


class GifScene(NamedTuple):
    """A GIF's figure and what changes from frame to frame: ``draw(k)`` shows pose k."""

    fig: Figure
    ax: Axes
    draw: Callable[[int], None]
    shown: np.ndarray  # the robots drawn (present ones), in the order of ``discs``
    discs: EllipseCollection  # one disc of d/2 per robot of ``shown``, centred on it
    numbers: dict[int, Annotation]  # robot -> its number, following it
    title: Text


def gif_scene(sim: SimConfig, spec: EpisodeSpec, traj: Trajectory, plan: GifPlan,
              episode: int = 0, policy: str | None = None, title: str | None = None) -> GifScene:
    """The figure of a GIF of one episode, laid out once, and its frame-drawing function."""
    pose, over, status = episode_arrays(traj, episode)
    cols = np.asarray(colours(pose.shape[1]))
    lo, hi = scene_limits(spec, episode, pose, sim.obstacle_radius)
    fig = Figure(figsize=figure_size(lo, hi, 5.0, 1.9, 80), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    setup_axes(ax, lo, hi)
    draw_obstacles(ax, spec, episode, sim.obstacle_radius)
    frozen = status[0] == FROZEN
    shown = np.flatnonzero(status[0] != ABSENT)
    moving = shown[~frozen[shown]]
    edge = cols[shown].copy()
    edge[frozen[shown]] = to_rgba(FROZEN_COLOUR)
    face = edge * [1, 1, 1, 0]
    face[:, 3] = np.where(frozen[shown], 0.6, 0.7)
    if len(moving):
        g = np.asarray(spec.goal[episode])[moving]
        ax.scatter(g[:, 0], g[:, 1], marker="*", s=80, c=cols[moving], zorder=5)
        ax.scatter(pose[0, moving, 0], pose[0, moving, 1], marker="o", s=40, facecolors="none",
                   edgecolors=cols[moving], lw=1.2, zorder=5)
    trails = LineCollection([], colors=cols[moving], linewidths=1.2, zorder=4)
    ax.add_collection(trails, autolim=False)
    crosses = ax.plot([], [], marker="x", ls="", ms=9, mew=2.5, c="red", zorder=8)[0]
    own = np.broadcast_to(robots.obstacle_radii(sim, pose.shape[1]), (pose.shape[1],))
    disc = discs(ax, pose[0, shown, :2], own[shown], facecolors=face,
                 edgecolors=edge, linewidths=0.5, zorder=6)
    size = number_size(len(shown))
    numbers = {int(i): robot_number(ax, int(i), pose[0, i, :2], edge[np.searchsorted(shown, i)],
                                    f"robot-{i}", size)
               for i in np.flatnonzero(numbered(status))}
    head = f"{title}\n" if title else ""
    what = f"{policy}, " if policy else ""
    decimals = max(1, math.ceil(-math.log10(sim.dt) - 1e-9))

    def label(k: int) -> str:
        return f"{head}{what}{plan.speed_text()} real time, t = {k * sim.dt:.{decimals}f} s"

    text = ax.set_title(label(plan.frames[-1]), fontsize=10)
    fig.text(0.01, 0.01, plan.explain(sim.dt), fontsize=7, color="0.3", ha="left",
             va="bottom", gid="speed-caption")
    legend_outside(ax, _handles(spec, episode, bool(np.any(frozen))), fontsize=7)
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 1.0))
    overriding = np.concatenate([np.zeros((1, pose.shape[1]), bool), over.astype(bool)])

    def draw(k: int) -> None:
        disc.set_offsets(pose[k, shown, :2])
        ov = overriding[k, shown]
        disc.set_edgecolor(np.where(ov[:, None], to_rgba(OVERRIDE_COLOUR), edge).tolist())
        disc.set_linewidth(np.where(ov, 3.0, 0.5).tolist())
        trails.set_segments([pose[: k + 1, i, :2] for i in moving])
        hit = moving[status[k, moving] == COLLIDED]
        crosses.set_data(pose[k, hit, 0], pose[k, hit, 1])
        for i, number in numbers.items():
            number.xy = (float(pose[k, i, 0]), float(pose[k, i, 1]))
        text.set_text(label(k))

    return GifScene(fig, ax, draw, shown, disc, numbers, text)


def _handles(spec: EpisodeSpec, episode: int, frozen: bool) -> list:
    handles = [
        Line2D([], [], marker="o", ls="", mfc="none", mec="k", label="start"),
        Line2D([], [], marker="*", ls="", c="k", ms=10, label="goal"),
        Line2D([], [], marker="o", ls="", c="tab:blue", alpha=0.7, ms=11,
               label="robot (disc of d/2)\nand its number"),
        Line2D([], [], marker="o", ls="", mfc="tab:blue", mec=OVERRIDE_COLOUR, mew=2.5, ms=11,
               label="overriding"),
        Line2D([], [], marker="x", ls="", c="red", ms=8, mew=2.5, label="collision"),
    ]
    if frozen:
        handles.append(Line2D([], [], marker="o", ls="", c=FROZEN_COLOUR, alpha=0.6, ms=11,
                              label="frozen robot"))
    return handles + obstacle_handles(spec, episode)


def render(fig: Figure) -> Image.Image:
    """The figure as it stands, as a palette image (one GIF frame)."""
    canvas = fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3]
    return Image.fromarray(np.ascontiguousarray(rgb)).convert("P",
                                                              palette=Image.Palette.ADAPTIVE)


def animate_trajectories(
    sim: SimConfig,
    spec: EpisodeSpec,
    traj: Trajectory,
    path: str | Path,
    episode: int = 0,
    fps: float = 20,
    max_frames: int = 200,
    speed: float | None = None,
    policy: str | None = None,
    title: str | None = None,
) -> GifPlan:
    """Write an animated GIF of one episode to ``path``; ``speed`` (x real time, None: from
    ``fps``), ``policy`` (its name in the title) and ``title`` (a first title line, e.g. the
    scene) as in the module docstring. Returns the frames and timing it used."""
    pose = episode_arrays(traj, episode)[0]
    plan = plan_frames(pose.shape[0], sim.dt, fps, max_frames, speed)
    scene = gif_scene(sim, spec, traj, plan, episode, policy, title)
    images = []
    for k in plan.frames:
        scene.draw(k)
        images.append(render(scene.fig))
    durations = [plan.frame_ms] * (len(images) - 1) + [max(plan.frame_ms, HOLD_LAST_MS)]
    atomic_write(path, lambda p: images[0].save(p, format="GIF", save_all=True,
                                                append_images=images[1:], duration=durations,
                                                loop=0))
    return plan
