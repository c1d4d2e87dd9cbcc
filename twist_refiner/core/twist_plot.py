# SPDX-License-Identifier: GPL-3.0-or-later
"""The picture of an interval: parent and child twist about the chain axis, before and after.

Pure numpy: the series to plot and their placement in a box of pixels, so what the Graph
Editor overlay draws is computed (and tested) without a GPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as Q
from .engine import ChainGeometry


@dataclass(frozen=True)
class Series:
    """Twist angles (degrees, unwrapped) of a chain's parent and child on `frames`."""

    frames: np.ndarray
    parent: np.ndarray
    child: np.ndarray


@dataclass(frozen=True)
class Plot:
    """What the overlay draws: one chain around one interval, before and after."""

    title: str
    first: int
    last: int
    before: Series
    after: Series
    after_label: str
    """"after" once corrected, "preview" while the interval is only flagged."""


@dataclass(frozen=True)
class Box:
    """A rectangle of pixels: left, bottom, width, height."""

    x: float
    y: float
    width: float
    height: float


def twists(frames: np.ndarray, parent: np.ndarray, child: np.ndarray, geometry: ChainGeometry) -> Series:
    """The parent's twist about the chain axis and the child's about the same axis (in its own
    frame), in degrees, unwrapped so a turn past 180° stays a continuous line."""
    axis = Q.normalize_vector(np.asarray(geometry.axis, dtype=float))
    parent_twist = Q.twist_angle(parent, axis)
    child_twist = Q.twist_angle(child, Q.normalize_vector(geometry.axis_in_child))
    return Series(
        np.asarray(frames, dtype=float), np.degrees(np.unwrap(parent_twist)), np.degrees(np.unwrap(child_twist))
    )


def window(frames: np.ndarray, first: int, last: int) -> np.ndarray:
    """Indices of the frames shown around interval first..last: as many frames again on each side
    (at least 10), so the level shift and its return are both in the picture."""
    pad = max(10, last - first + 1)
    return np.flatnonzero((frames >= first - pad) & (frames <= last + pad))


def clip(series: Series, rows: np.ndarray) -> Series:
    return Series(series.frames[rows], series.parent[rows], series.child[rows])


def value_range(plot: Plot) -> tuple[float, float]:
    """The degrees spanned by every line, with a 10% margin (at least ±5°)."""
    values = np.concatenate([plot.before.parent, plot.before.child, plot.after.parent, plot.after.child])
    low, high = float(values.min()), float(values.max())
    middle, half = 0.5 * (low + high), max(5.0, 0.55 * (high - low))
    return middle - half, middle + half


def to_pixels(xs: np.ndarray, ys: np.ndarray, box: Box, x_range: tuple[float, float], y_range: tuple[float, float]):
    """(N, 2) pixel coordinates of the points (xs, ys) in `box`, for the given data ranges."""
    x0, x1 = x_range
    y0, y1 = y_range
    px = box.x + (np.asarray(xs, dtype=float) - x0) / max(x1 - x0, 1e-9) * box.width
    py = box.y + (np.asarray(ys, dtype=float) - y0) / max(y1 - y0, 1e-9) * box.height
    return np.stack((px, py), axis=1)
