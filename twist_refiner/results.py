# SPDX-License-Identifier: GPL-3.0-or-later
"""Refine results kept with the action (`Action.twist_refiner_results`) and their markers.

Stored on the action so the panel and the review can list them after the run and after
the file is saved and reopened, without recomputing anything in `draw()`.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy

MARKER_PREFIX = "Twist "
REVIEWED = {"ACCEPTED", "IGNORED"}


@dataclass(frozen=True)
class FrameInterval:
    """A flagged interval of one chain in scene frame numbers (inclusive)."""

    bone: str
    child: str
    frame_start: int
    frame_end: int
    peak: float
    confidence: float
    corrected: bool


def _overlaps(a_start: int, a_end: int, b_start: int, b_end: int) -> bool:
    return a_start <= b_end and b_start <= a_end


def store(
    action: bpy.types.Action,
    intervals: list[FrameInterval],
    *,
    summary: str,
    estimator: str,
    threshold: float,
    detect_only: bool,
    scene: bpy.types.Scene | None = None,
) -> None:
    """Replace the stored results, keeping the review state of intervals seen before.

    A new interval inherits the state of a previous one on the same chain whose frames
    overlap it, so re-detecting does not throw away the animator's review. With `scene`,
    the markers of the previous results are removed from it (they would be stale).
    """
    res = action.twist_refiner_results
    if scene is not None:
        remove_markers(scene, marker_keys(action))
    reviewed: dict[tuple[str, str], list[tuple[int, int, str]]] = {}
    for iv in res.intervals:
        if iv.state != "PENDING":
            reviewed.setdefault((iv.bone, iv.child), []).append((iv.frame_start, iv.frame_end, iv.state))
    res.intervals.clear()
    for fi in sorted(intervals, key=lambda i: (i.frame_start, i.bone)):
        item = res.intervals.add()
        item.bone = fi.bone
        item.child = fi.child
        item.frame_start = fi.frame_start
        item.frame_end = fi.frame_end
        item.peak = fi.peak
        item.confidence = fi.confidence
        item.applied = fi.corrected and not detect_only
        item.state = next(
            (
                state
                for start, end, state in reviewed.get((fi.bone, fi.child), ())
                if _overlaps(start, end, fi.frame_start, fi.frame_end)
            ),
            "PENDING",
        )
    res.active_index = 0 if len(res.intervals) else -1
    res.summary = summary
    res.estimator = estimator
    res.threshold = threshold
    res.detect_only = detect_only


def reviewed_ranges(action: bpy.types.Action) -> dict[tuple[str, str], list[tuple[int, int]]] | None:
    """(parent, child) -> accepted frame ranges, or None when nothing was reviewed.

    None means "correct everything"; once any interval is accepted or ignored, only the
    accepted ones are corrected (chains without accepted intervals get an empty list).
    """
    items = action.twist_refiner_results.intervals
    if not any(iv.state in REVIEWED for iv in items):
        return None
    ranges: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for iv in items:
        if iv.state == "ACCEPTED":
            ranges.setdefault((iv.bone, iv.child), []).append((iv.frame_start, iv.frame_end))
    return ranges


def marker_name(bone: str) -> str:
    """The name of the timeline marker the add-on puts at an interval of `bone`."""
    return MARKER_PREFIX + bone


def marker_keys(action: bpy.types.Action) -> set[tuple[str, int]]:
    """(name, frame) of the markers that belong to the action's stored results."""
    return {(marker_name(iv.bone), iv.frame_start) for iv in action.twist_refiner_results.intervals}


def remove_markers(scene: bpy.types.Scene, keys: set[tuple[str, int]]) -> None:
    """Remove the add-on's markers listed in `keys`; the user's own markers stay."""
    for marker in [m for m in scene.timeline_markers if (m.name, m.frame) in keys]:
        scene.timeline_markers.remove(marker)


def add_markers(scene: bpy.types.Scene, action: bpy.types.Action) -> int:
    """A marker at the start of each stored interval (once per name and frame); returns the count."""
    existing = {(m.name, m.frame) for m in scene.timeline_markers}
    added = 0
    for name, frame in sorted(marker_keys(action), key=lambda k: (k[1], k[0])):
        if (name, frame) not in existing:
            scene.timeline_markers.new(name, frame=frame)
            added += 1
    return added


def clear(action: bpy.types.Action, scene: bpy.types.Scene | None = None) -> None:
    """Forget the stored results, and remove their markers from `scene` if given."""
    if scene is not None:
        remove_markers(scene, marker_keys(action))
    res = action.twist_refiner_results
    res.intervals.clear()
    res.active_index = -1
    res.summary = ""
    res.estimator = ""
    res.threshold = 0.0
    res.detect_only = False
