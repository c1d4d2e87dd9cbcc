# SPDX-License-Identifier: GPL-3.0-or-later
"""The signature of a solver's roll flip across a nearly straight elbow or knee.

Where the hinge is nearly straight, a solver cannot tell the upper arm's (thigh's) roll from
the forearm's (shin's): it may flip the upper arm's roll by tens of degrees within a few frames
and turn the hand (foot) the other way, their sum unchanged. Such a flip need not stand out
step by step (it may turn at an even pace over ten frames, riding on a counter-rotation already
going), and its return often comes as a second flip the same way or never, so pairing jumps
misses it. This rule reads the whole turn instead, from three series per sample: the parent's
twist about the chain axis, the child's twist across the hinge about the same axis and the
hinge's bend, all in degrees, the last two read only where the parent turns far enough. The
engine flags what it finds for review (`engine.HELD`: "roll_flip"); `flip_scan` reads the same
series from a BVH file's own rotations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from . import quaternion as Q

FLIP_TWIST = 40.0
"""Degrees: the least change of the parent's twist. A flip turns the roll by 60-180°; over at most
FLIP_SECONDS this is over 470°/s of upper-arm roll, each way, with the hand turned back."""

FLIP_SECONDS = 0.085
"""Seconds: the longest span of a flip (10 steps at 120 fps, 2 at 30 fps)."""

CANCEL_SHARE = 0.25
"""The twist sum may change by at most this share of the parent's change (or CANCEL_FLOOR): the
child cancels at least three quarters of it. Natural pronation turns the hand with the upper arm
or alone, so their sum moves with it."""

CANCEL_FLOOR = 10.0
"""Degrees of twist-sum change always allowed (the limb's own motion over a few frames)."""

STRAIGHT = 30.0
"""Degrees: the largest bend of the hinge through a flip. Bent further, the forearm (shin) sits
half its length or more off the parent's axis, the parent's roll is plain to see, and a roll
with the hand held is motion, not a solver's guess."""

BOUNDED = 0.5
"""Over FLIP_SECONDS before a flip and after it, the parent's twist turns the flip's way by at most this
share of the flip, at the pace of its median step: a flip starts and stops within a few frames. A steady
counter-rotation that goes on longer is a drift of the roll, not a step of it, and no level shift."""

SHORTEST = 0.9
"""Of the overlapping windows that show one flip, the shortest turning at least this share of the
largest change marks its frames."""


class Span(NamedTuple):
    """One flip (or a window that may mark one): samples first..last, the twist's change lying between
    them, and the changes over it (degrees)."""

    first: int
    last: int
    parent_change: float
    child_change: float


Readings = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""samples (an int array of any shape) -> the child's twist across the hinge about the chain axis and
the hinge's bend there, degrees, of the same shape: read only where a flip may lie."""


def longest_steps(fps: float) -> int:
    """The most steps a flip may span at `fps` (FLIP_SECONDS)."""
    return max(1, math.floor(FLIP_SECONDS * fps + 1e-9))


def cancels(left, turn):
    """Whether a change `left` (degrees) is within what may be left of a parent's `turn`: the larger of
    CANCEL_FLOOR and CANCEL_SHARE of it."""
    return np.abs(left) <= np.maximum(CANCEL_FLOOR, CANCEL_SHARE * np.abs(turn))


def _candidate_starts(travelled: np.ndarray, longest: int) -> np.ndarray:
    """Samples where a flip may start: the parent's twist travels FLIP_TWIST within `longest` steps.

    A window's change is at most the distance travelled over it, so no flip starts elsewhere; most
    of a clip travels far less, and only these starts are examined."""
    reach = np.minimum(np.arange(travelled.size) + longest, travelled.size - 1)
    return np.flatnonzero(travelled[reach] - travelled >= FLIP_TWIST - 1e-9)


def _windows(level: np.ndarray, starts: np.ndarray, readings: Readings, longest: int) -> list[Span]:
    """Every window of 1 to `longest` steps from `starts` that shows the signature, in order."""
    ahead = starts[:, None] + np.arange(longest + 1)
    inside = ahead < level.size
    samples = np.minimum(ahead, level.size - 1)
    child, bend = readings(samples)
    d_child = np.zeros(samples.shape)
    d_child[:, 1:] = np.cumsum(Q.wrap_degrees(np.diff(child, axis=1)), axis=1)
    d_parent = level[samples] - level[starts][:, None]
    hit = inside & (np.abs(d_parent) >= FLIP_TWIST) & (d_parent * d_child < 0)
    hit &= cancels(d_parent + d_child, d_parent) & (np.maximum.accumulate(bend, axis=1) <= STRAIGHT)
    rows, steps = np.nonzero(hit)
    firsts = starts[rows]
    values = zip(firsts.tolist(), steps.tolist(), d_parent[hit].tolist(), d_child[hit].tolist(), strict=True)
    return sorted(Span(s, s + k, p, c) for s, k, p, c in values)


def _bounded(steps: np.ndarray, windows: list[Span], longest: int) -> np.ndarray:
    """Per window, whether the parent's twist turns the window's way by at most BOUNDED of it over
    `longest` steps before and after (what lies inside the clip), each side at the pace of its median
    step: a drift moves every step, while one sharp jump beside the flip (an error's onset or a
    glitch's way back) moves only its own, and neither hides nor fakes a drift. `steps`: the parent's
    twist steps, degrees."""
    firsts, lasts = np.array([w.first for w in windows]), np.array([w.last for w in windows])
    turns = np.array([w.parent_change for w in windows])
    drift = np.zeros(len(windows))
    for at in (firsts[:, None] - longest + np.arange(longest), lasts[:, None] + np.arange(longest)):
        inside = (at >= 0) & (at < steps.size)
        values = steps[np.clip(at, 0, steps.size - 1)]
        pace = np.zeros(len(windows))
        full = inside.all(axis=1)
        pace[full] = np.median(values[full], axis=1)
        for k in np.flatnonzero(~full & inside.any(axis=1)).tolist():  # at the clip's ends: what lies inside
            pace[k] = np.median(values[k][inside[k]])
        drift = np.maximum(drift, pace * inside.sum(axis=1) * np.sign(turns))
    return drift <= BOUNDED * np.abs(turns)


def _grouped(windows: list[Span]) -> list[list[Span]]:
    """Overlapping windows, grouped: one flip each."""
    groups: list[list[Span]] = []
    reach = -1
    for window in windows:
        if groups and window.first < reach:  # they share a step
            groups[-1].append(window)
            reach = max(reach, window.last)
        else:
            groups.append([window])
            reach = window.last
    return groups


def find(parent: np.ndarray, readings: Readings, longest: int) -> list[Span]:
    """Every roll flip of one chain spanning at most `longest` steps (`longest_steps`).

    parent: the parent's twist about the chain axis per sample, degrees (wrapped or unwrapped: only
    its steps are read, each taken as under half a turn); readings: the rest, where needed."""
    step = Q.wrap_degrees(np.diff(parent))
    starts = _candidate_starts(np.concatenate(([0.0], np.cumsum(np.abs(step)))), longest)
    if not starts.size:
        return []
    level = np.concatenate(([0.0], np.cumsum(step)))
    windows = _windows(level, starts, readings, longest)
    if not windows:
        return []
    bounded = {w for w, ok in zip(windows, _bounded(step, windows, longest).tolist(), strict=True) if ok}
    flips = []
    for group in _grouped(windows):
        group = [w for w in group if w in bounded]
        if group:
            largest = max(abs(w.parent_change) for w in group)
            marks = [w for w in group if abs(w.parent_change) >= SHORTEST * largest]
            flips.append(min(marks, key=lambda w: (w.last - w.first, w.first)))
    return flips
