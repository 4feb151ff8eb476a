"""Obstacles from an occupancy grid (a ROS ``nav_msgs/OccupancyGrid``, a map_server map): the
outline of the occupied cells as wall segments (:mod:`lrcam.obstacles`). No ROS import.

Every edge between an occupied cell and a cell that is not (free, unknown, or outside the
grid) is a piece of wall; collinear neighbouring pieces are merged, so a straight wall of any
length is a few segments (its two faces and its ends), not one per cell. The outline is exact:
a robot's centre keeps d/2 from it exactly when it keeps d/2 from the occupied cells (it cannot
be inside one without crossing the outline first). Cells count as occupied at or above
``threshold`` (map_server's ``occupied_thresh`` 0.65, as a percentage); unknown cells (-1) do
not: the map says nothing of them.
"""

from __future__ import annotations

import math

import numpy as np

# Occupancy values (0..100) at or above which a cell is an obstacle: map_server's default
# occupied_thresh of 0.65.
OCCUPIED_THRESHOLD = 65
# Most cells a map may hold (a 100 m x 100 m floor at 5 cm is 4 M).
MAX_CELLS = 1 << 24


def _runs(edge: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The runs of True along the last axis of ``edge`` [L, K]: (line, first, end) indices."""
    padded = np.pad(edge.astype(np.int8), ((0, 0), (1, 1)))
    change = np.diff(padded, axis=1)
    line, first = np.nonzero(change == 1)
    _, end = np.nonzero(change == -1)
    return line, first, end


def grid_segments(occupied: np.ndarray, resolution: float,
                  origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """The outline [S, 4] (x0, y0, x1, y1 in the world frame [m]) of the occupied cells of
    ``occupied`` [H, W] (row = y index, column = x index, as OccupancyGrid.data), whose cell
    (0, 0) has its corner at ``origin`` (x, y, yaw) and cells of side ``resolution``."""
    occ = np.asarray(occupied, bool)
    if occ.ndim != 2:
        raise ValueError(f"an occupancy grid must be 2-D, got shape {occ.shape}")
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"map resolution must be a positive number of metres, got {resolution!r}")
    h, w = occ.shape
    pad = np.pad(occ, 1)
    # Horizontal edges: between rows i - 1 and i (i = 0..H), at y = i; runs along x.
    hor = pad[:-1, 1:-1] != pad[1:, 1:-1]  # [H + 1, W]
    ly, x0, x1 = _runs(hor)
    # Vertical edges: between columns j - 1 and j, at x = j; runs along y.
    ver = (pad[1:-1, :-1] != pad[1:-1, 1:]).T  # [W + 1, H]
    lx, y0, y1 = _runs(ver)
    cells = np.concatenate([np.stack([x0, ly, x1, ly], axis=1),
                            np.stack([lx, y0, lx, y1], axis=1)]).astype(np.float64)
    pts = cells.reshape(-1, 2) * resolution
    c, s = math.cos(origin[2]), math.sin(origin[2])
    world = pts @ np.array([[c, s], [-s, c]]) + np.asarray(origin[:2], np.float64)
    return world.reshape(-1, 4)


def occupancy_segments(data: np.ndarray, width: int, height: int, resolution: float,
                       origin: tuple[float, float, float],
                       threshold: int = OCCUPIED_THRESHOLD) -> np.ndarray:
    """:func:`grid_segments` of an OccupancyGrid's fields: ``data`` (width x height values,
    row-major, -1 unknown, 0..100 occupancy), its size, resolution and origin pose. A message
    whose sizes do not match its data is refused in one line."""
    if not (isinstance(width, int) and isinstance(height, int) and width >= 0 and height >= 0):
        raise ValueError(f"map size must be two non-negative integers, got {width!r} x {height!r}")
    if width * height > MAX_CELLS:
        raise ValueError(f"map of {width} x {height} cells is larger than {MAX_CELLS} cells")
    values = np.asarray(data, np.int16).ravel()
    if values.size != width * height:
        raise ValueError(f"map data holds {values.size} cells, not width x height = "
                         f"{width} x {height}")
    occ = values.reshape(height, width) >= threshold
    return grid_segments(occ, resolution, origin)
