"""What a trajectory figure (:func:`lrcam.plotting.plot_trajectories`) and its GIF
(:mod:`lrcam.animation`) share: one colour per robot, the scene's obstacles, the axes' limits,
the robot numbers and a legend beside the axes.

Obstacles (:mod:`lrcam.obstacles`): walls and polygon edges are solid dark lines (one line per
segment, ``gid`` ``wall-J``), pillars filled grey discs (``pillar-J``), and one light band
(``obstacle-band``) covers everything within the obstacle radius d/2 of them: where a robot's
centre may not go (the simulator stops it there). The axes' limits hold the robots' paths, their
goals and every obstacle with its band.

Each robot's number (its index, as a failure record names it) stands next to it in its colour:
at its start and at its end in a figure (``gid`` ``robot-I-start`` / ``robot-I-end``), and
following it in every frame of a GIF (``robot-I``); in a team of more than 64 robots only the
robots that collided or timed out get theirs (:func:`numbered`). The legend sits outside the
axes, on the right, so it never covers the scene.
"""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.patheffects as patheffects  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.artist import Artist  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402
from matplotlib.legend import Legend  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Patch, PathPatch  # noqa: E402
from matplotlib.path import Path as MplPath  # noqa: E402
from matplotlib.text import Annotation  # noqa: E402

from lrcam import obstacles  # noqa: E402
from lrcam.env import ABSENT, COLLIDED, TIMEOUT  # noqa: E402
from lrcam.episodes import Trajectory  # noqa: E402
from lrcam.scenarios.base import EpisodeSpec  # noqa: E402

OVERRIDE_COLOUR = "gold"
WALL_COLOUR = "0.12"
PILLAR_FACE, PILLAR_EDGE = "0.6", "0.25"
BAND_COLOUR = (0.8, 0.25, 0.2, 0.16)  # light red: where a robot's centre may not go
FROZEN_COLOUR = "0.4"
MARGIN_M = 0.4  # room around the scene [m]
LABEL_OFFSET_PT = (5.0, 5.0)  # a robot number's place, up and right of the robot [points]
NUMBER_ALL_UP_TO = 64  # larger teams: only the failed robots get their number


def colours(n: int) -> list[tuple[float, float, float, float]]:
    """One colour per robot (or per bar series)."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [to_rgba(cmap(i % cmap.N)) for i in range(n)]


def episode_arrays(traj: Trajectory, episode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pose [T, N, 3], overriding [T-1, N], status [T, N]) of one episode, without the idle
    tail once every robot has stopped."""
    pose = np.asarray(traj.pose[:, episode])  # [T+1, N, 3]
    over = np.asarray(traj.overriding[:, episode])  # [T, N]
    status = np.asarray(traj.status[:, episode])  # [T+1, N]
    moving = np.any(np.abs(np.diff(pose[..., :2], axis=0)).sum(-1) > 0, axis=1)
    last = int(np.flatnonzero(moving)[-1]) + 2 if moving.any() else 1
    return pose[:last], over[: last - 1], status[:last]


def features(spec: EpisodeSpec, episode: int) -> tuple[np.ndarray, np.ndarray]:
    """The episode's obstacles without padding: (segments [S, 4], circles [C, 3])."""
    obs = getattr(spec, "obstacles", None)
    if obs is None:
        return np.zeros((0, 4)), np.zeros((0, 3))
    seg, circ = obstacles.real(obs, episode)
    return np.asarray(seg, np.float64), np.asarray(circ, np.float64)


def scene_limits(spec: EpisodeSpec, episode: int, pose: np.ndarray,
                 radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower left, upper right) [m] of a box that holds the present robots' poses, their goals
    and the obstacles with their band of ``radius``, with a margin."""
    present = np.asarray(spec.present[episode])
    goals = np.asarray(spec.goal[episode])[present]
    seg, circ = features(spec, episode)
    ends = seg.reshape(-1, 2)
    reach = circ[:, 2:] + radius
    boxes = [pose[:, present, :2].reshape(-1, 2), goals, ends - radius, ends + radius,
             circ[:, :2] - reach, circ[:, :2] + reach]
    pts = np.concatenate([b.reshape(-1, 2) for b in boxes])
    if not len(pts):
        pts = np.zeros((1, 2))
    return pts.min(0) - MARGIN_M, pts.max(0) + MARGIN_M


def figure_size(lo: np.ndarray, hi: np.ndarray, height: float, extra: float,
                dpi: float) -> tuple[float, float]:
    """A figure of ``height`` inches with axes as wide as the scene's aspect asks (within
    limits) and ``extra`` inches on the right for the legend, whole pixels at ``dpi``."""
    span = np.maximum(hi - lo, 1e-6)
    axes_w = float(np.clip(0.82 * height * span[0] / span[1], 0.6 * height, 1.8 * height))
    return round((axes_w + 0.9 + extra) * dpi) / dpi, round(height * dpi) / dpi


def setup_axes(ax: plt.Axes, lo: np.ndarray, hi: np.ndarray) -> None:
    """Equal axes in metres over the box ``lo``..``hi`` (:func:`scene_limits`)."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.25)
    ax.set_axisbelow(True)


def band_path(seg: np.ndarray, circ: np.ndarray, radius: float, points: int = 24) -> MplPath:
    """One compound path of every point within ``radius`` of a feature: a capsule round each
    segment and a disc round each pillar, all counter-clockwise, so the non-zero fill paints
    their overlaps once (no darker joints)."""
    half = np.linspace(-np.pi / 2, np.pi / 2, points)
    parts = []
    for x0, y0, x1, y1 in seg:
        theta = float(np.arctan2(y1 - y0, x1 - x0))
        ends = [np.c_[x1 + radius * np.cos(theta + half), y1 + radius * np.sin(theta + half)],
                np.c_[x0 + radius * np.cos(theta + np.pi + half),
                      y0 + radius * np.sin(theta + np.pi + half)]]
        parts.append(MplPath(np.concatenate(ends), closed=True))
    ring = np.linspace(0.0, 2 * np.pi, 2 * points, endpoint=False)
    for x, y, r in circ:
        parts.append(MplPath(np.c_[x + (r + radius) * np.cos(ring),
                                   y + (r + radius) * np.sin(ring)], closed=True))
    return MplPath.make_compound_path(*parts)


def draw_obstacles(ax: plt.Axes, spec: EpisodeSpec, episode: int, radius: float) -> list[Artist]:
    """The episode's walls (a line each), pillars (a disc each) and their band; the artists."""
    seg, circ = features(spec, episode)
    out: list[Artist] = []
    if len(seg) or len(circ):
        band = PathPatch(band_path(seg, circ, radius), facecolor=BAND_COLOUR, edgecolor="none",
                         zorder=1.0, gid="obstacle-band")
        ax.add_patch(band)
        out.append(band)
    for j, (x0, y0, x1, y1) in enumerate(seg):
        out.extend(ax.plot([x0, x1], [y0, y1], color=WALL_COLOUR, lw=2.2,
                           solid_capstyle="round", zorder=3.0, gid=f"wall-{j}"))
    for j, (x, y, r) in enumerate(circ):
        disc = Circle((float(x), float(y)), float(r), facecolor=PILLAR_FACE,
                      edgecolor=PILLAR_EDGE, lw=1.0, zorder=3.0, gid=f"pillar-{j}")
        ax.add_patch(disc)
        out.append(disc)
    return out


def robot_number(ax: plt.Axes, i: int, xy: Any, colour: Any, gid: str,
                 fontsize: float) -> Annotation:
    """Robot ``i``'s number next to the point ``xy`` (up and right of it, in its colour with a
    white outline); move it with ``.xy = (x, y)``."""
    return ax.annotate(
        str(i), (float(xy[0]), float(xy[1])), xytext=LABEL_OFFSET_PT,
        textcoords="offset points", ha="left", va="bottom", fontsize=fontsize,
        fontweight="bold", color=colour, zorder=7, gid=gid,
        path_effects=[patheffects.withStroke(linewidth=2.0, foreground="w")])


def numbered(status: np.ndarray) -> np.ndarray:
    """Which robots [N] get their number, from their statuses [T, N]: every present robot of a
    team of up to :data:`NUMBER_ALL_UP_TO`; in a larger one only those that collided or timed
    out (the robots a failure record names: all numbers would cover the floor)."""
    present = status[0] != ABSENT
    if int(present.sum()) <= NUMBER_ALL_UP_TO:
        return present
    return present & np.isin(status[-1], (COLLIDED, TIMEOUT))


def discs(ax: plt.Axes, xy: np.ndarray, radius: Any, **kwargs: Any) -> EllipseCollection:
    """Discs of ``radius`` [m] (one, or one per point [M]) at the points ``xy`` [M, 2], one
    collection (move them with
    ``set_offsets``); ``kwargs``: the collection's colours, widths, zorder."""
    coll = EllipseCollection(np.full(len(xy), 2 * radius), np.full(len(xy), 2 * radius),
                             np.zeros(len(xy)), units="xy", offsets=np.asarray(xy).reshape(-1, 2),
                             offset_transform=ax.transData, **kwargs)
    ax.add_collection(coll, autolim=False)
    return coll


def number_size(n: int) -> float:
    """Font size of the robot numbers for a team of ``n``."""
    return 7.5 if n <= 12 else 6.0 if n <= 64 else 4.5


def obstacle_handles(spec: EpisodeSpec, episode: int) -> list[Artist]:
    """Legend entries for the obstacles the episode holds (none on open floor)."""
    seg, circ = features(spec, episode)
    out: list[Artist] = []
    if len(seg):
        out.append(Line2D([], [], color=WALL_COLOUR, lw=2.2, label="wall / polygon edge"))
    if len(circ):
        out.append(Line2D([], [], marker="o", ls="", ms=9, mfc=PILLAR_FACE, mec=PILLAR_EDGE,
                          label="pillar"))
    if len(seg) or len(circ):
        out.append(Patch(facecolor=BAND_COLOUR, edgecolor="none",
                         label="within d/2 of an obstacle\n(no robot centre)"))
    return out


def legend_outside(ax: plt.Axes, handles: list[Artist], fontsize: float = 8) -> Legend:
    """The legend beside the axes (right of them, top-aligned): never over the scene."""
    return ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                     borderaxespad=0.0, fontsize=fontsize, frameon=False, handlelength=1.6)
