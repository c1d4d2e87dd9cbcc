# SPDX-License-Identifier: GPL-3.0-or-later
"""Refine results kept with the action (`Action.twist_refiner_results`) and their markers.

Stored on the action so the panel and the review can list them after the run and after
the file is saved and reopened, without recomputing anything in `draw()`.
"""

from __future__ import annotations

from dataclasses import replace

import bpy

from . import properties
from .core.refine_bvh import FrameInterval

MARKER_PREFIX = "Twist "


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
    warnings: list[str] = (),
    advice: str = "",
) -> None:
    """Replace the stored results, keeping the review state of intervals seen before and the
    record of intervals an earlier run corrected.

    A new interval inherits the state of a previous one on the same chain whose frames
    overlap it, so re-detecting does not throw away the animator's review. A corrected
    interval of an earlier run that no new interval overlaps (a second run no longer sees an
    error that was removed) stays in the list as corrected. With `scene`, the markers of the
    previous results are removed from it (they would be stale).
    """
    res = action.twist_refiner_results
    if scene is not None:
        remove_markers(scene, marker_keys(action))
    previous = [_frozen(iv) for iv in res.intervals]
    fresh = [(fi, _inherited(fi, previous)) for fi in intervals]
    fresh += [
        (replace(old, reason="corrected by an earlier run"), state)
        for old, state in previous
        if old.status in CORRECTED
        and not any(
            fi.bone == old.bone and _overlaps(old.frame_start, old.frame_end, fi.frame_start, fi.frame_end)
            for fi in intervals
        )
    ]
    res.intervals.clear()
    for fi, state in sorted(fresh, key=lambda pair: (pair[0].frame_start, pair[0].bone)):
        item = res.intervals.add()
        item.bone = fi.bone
        item.child = fi.child
        item.frame_start = fi.frame_start
        item.frame_end = fi.frame_end
        item.peak = fi.peak
        item.confidence = fi.confidence
        item.applied = (fi.corrected and not detect_only) or fi.status == "corrected"
        item.status = (fi.status or ("to_correct" if detect_only or not fi.corrected else "corrected")).upper()
        item.reason = fi.reason
        item.form = fi.form.upper()
        item.state, item.strength, item.ease = state
    res.active_index = 0 if len(res.intervals) else -1
    res.summary = summary
    res.estimator = estimator
    res.threshold = threshold
    res.detect_only = detect_only
    res.warnings = "\n".join(warnings)
    res.advice = advice


CORRECTED = ("corrected", "blended")
"""Statuses of intervals whose correction is in the keys."""


def as_frame_interval(item) -> FrameInterval:
    """A stored interval (TwistInterval) as a FrameInterval, as the report schema takes it."""
    return FrameInterval(
        item.bone,
        item.child,
        item.frame_start,
        item.frame_end,
        item.peak,
        item.confidence,
        item.applied,
        item.status.lower(),
        item.reason,
        item.form.lower(),
    )


def _frozen(item) -> tuple[FrameInterval, tuple[str, float, int]]:
    """A stored interval as (FrameInterval, its review: state, strength, ease), safe to keep
    while the list is rebuilt."""
    return as_frame_interval(item), (item.state, item.strength, item.ease)


UNREVIEWED = ("PENDING", 1.0, properties.DEFAULT_EASE)
"""The review of a new interval: pending, full strength, the default ease."""


def _inherited(fi: FrameInterval, previous: list[tuple[FrameInterval, tuple]]) -> tuple[str, float, int]:
    """The review (state, strength, ease) of an earlier reviewed interval of the same chain
    that overlaps `fi`, so re-detecting keeps the animator's choices."""
    for old, review in previous:
        if (
            review[:2] != UNREVIEWED[:2]
            and (old.bone, old.child) == (fi.bone, fi.child)
            and _overlaps(old.frame_start, old.frame_end, fi.frame_start, fi.frame_end)
        ):
            return review
    return UNREVIEWED


def strengths(action: bpy.types.Action) -> dict[tuple[str, str], list[tuple[int, int, float, int]]]:
    """(parent, child) -> (first frame, last frame, strength, ease frames) of the intervals the
    animator gave a Strength below 1 (and did not ignore)."""
    out: dict[tuple[str, str], list[tuple[int, int, float, int]]] = {}
    for iv in action.twist_refiner_results.intervals:
        if iv.strength < 1.0 and iv.state != "IGNORED":
            out.setdefault((iv.bone, iv.child), []).append((iv.frame_start, iv.frame_end, iv.strength, iv.ease))
    return out


def reviewed_ranges(action: bpy.types.Action, state: str) -> dict[tuple[str, str], list[tuple[int, int]]]:
    """(parent, child) -> frame ranges of the intervals the animator gave the review `state`.

    Refine Twist corrects every correctable interval except the IGNORED ones: a pending interval is
    corrected as an accepted one is, so reviewing some rows never skips the others. ACCEPTED ones
    are corrected even where the engine would hold them for review (`outcome.ACCEPTABLE`).
    """
    ranges: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for iv in action.twist_refiner_results.intervals:
        if iv.state == state:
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
    res.warnings = ""
    res.advice = ""
