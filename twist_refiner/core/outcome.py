# SPDX-License-Identifier: GPL-3.0-or-later
"""What became of each flagged interval, in words for the results list, the report and exports.

Blender-free, so the panel, the batch report and the exports share one vocabulary.
"""

from __future__ import annotations

from dataclasses import dataclass

STATUS_LABELS = {
    "to_correct": "To correct",
    "corrected": "Corrected",
    "blended": "Corrected in part",
    "too_long": "Flagged only: too long",
    "range_edge": "Flagged only: at the range's edge",
    "low_confidence": "Flagged only: low confidence",
    "roll_flip": "Flagged only: roll flip",
    "ignored": "Ignored",
    "slight": "Flagged only: slight and long",
    "wandering": "Flagged only: level not held",
}
"""Every status an interval can have, with the label the results list shows. New statuses go last:
Blender stores a row's status by its place here (`properties.STATUS_ITEMS`), so a saved file keeps
what its rows were."""

STATUS_PHRASES = {
    "to_correct": "not corrected",
    "corrected": "corrected",
    "blended": "corrected in part",
    "too_long": "too long to correct",
    "range_edge": "cut by the frame range's edge",
    "low_confidence": "below Minimum Confidence",
    "roll_flip": "left for review (roll flip)",
    "ignored": "ignored",
    "slight": "left for review (slight and long)",
    "wandering": "left for review (level not held)",
}
"""The same statuses as counted in a run's summary ("2 too long to correct")."""

FLAGGED_ONLY = ("too_long", "range_edge", "low_confidence", "roll_flip", "slight", "wandering")
"""Statuses of intervals Refine Twist does not correct unless the review accepts them (ACCEPTABLE)."""

ACCEPTABLE = ("low_confidence", "slight", "wandering")
"""Flagged-only statuses of intervals with an onset and a return, which bound their offset: accepted in
the review, Refine Twist corrects them as it does the others. An unreturned jump (too long, at the
range's edge) or a roll flip has no return to bound it."""


def refine_corrects(status: str, state: str) -> bool:
    """Whether Refine Twist corrects a stored row of `status` under the review `state` (PENDING,
    ACCEPTED or IGNORED): every row not ignored and not flagged only, and a flagged-only row of an
    ACCEPTABLE status that the review accepted."""
    if state == "IGNORED":
        return False
    return status not in FLAGGED_ONLY or (state == "ACCEPTED" and status in ACCEPTABLE)


def not_acceptable(where: str, status: str) -> str:
    """Why a row of `status` at `where` ("RightArm 434-490") is not accepted: Refine Twist could not
    correct it (it is not ACCEPTABLE); the panel and a review file say it alike."""
    held = ", ".join(STATUS_LABELS[s].removeprefix("Flagged only: ") for s in ACCEPTABLE)
    return (
        f"{where} ({STATUS_LABELS.get(status, status)}) cannot be accepted: only a row held for review ({held}) "
        "can; fix this one by hand"
    )


@dataclass(frozen=True)
class Outcome:
    """An interval's status (a key of STATUS_LABELS) and why, for the user."""

    status: str
    reason: str


def accepted(what: Outcome) -> Outcome:
    """`what` said of an interval that the review accepted, and so is corrected although the engine would
    have held it for review."""
    return Outcome(what.status, f"accepted in the review: {what.reason}")


@dataclass(frozen=True)
class Limits:
    """What bounds a correction: the samples read, the longest interval, the frame rate."""

    samples: int
    max_len: int
    """The longest interval in samples (keys)."""
    seconds: float
    fps: float
    """The scene's frame rate."""
    range_limited: bool
    """The run read a frame range, not the whole action: an offset may start or end outside it."""
    min_confidence: float = 0.0
    """The engine's confidence floor: intervals below it are flagged, not corrected."""


def unreturned(first: int, limits: Limits) -> Outcome:
    """A jump at sample `first` that nothing pairs with: its other end lies beyond an edge of what
    was read (every sample on that side is within Longest Interval, so the engine looked at all of
    them), or further away than Longest Interval.

    A jump near the start of a whole action is often a return: capture began while the roll was
    already off (CMU 05_03's upper arm flips back at frames 54-64)."""
    to_end = first + limits.max_len >= limits.samples - 1
    to_start = first <= limits.max_len
    if to_end and to_start:
        where = "frame range; widen the Frame Range to include it" if limits.range_limited else "action"
        return Outcome("range_edge", f"the offset's other end may lie before the start or after the end of the {where}")
    if to_end:
        where = "frame range; widen the Frame Range to include its end" if limits.range_limited else "action"
        return Outcome("range_edge", f"the offset does not return before the end of the {where}")
    if to_start and limits.range_limited:
        return Outcome(
            "range_edge", "the offset may start before the frame range; widen the Frame Range to include its start"
        )
    if to_start:
        return Outcome(
            "range_edge",
            "nothing before this jump pairs with it: it may be the return of an offset that began before the "
            "action's first frame",
        )
    return Outcome(
        "too_long",
        f"nothing within Longest Interval ({limits.seconds:.3g} s = {round(limits.seconds * limits.fps)} frames at "
        f"{limits.fps:.4g} fps) on either side pairs with this jump: the offset it starts or ends lasts longer; "
        "only the jump is shown",
    )


def classify(
    first: int,
    held: str,
    *,
    ignored: bool,
    detect_only: bool,
    limits: Limits,
    confidence: float = 1.0,
    peak: float = 0.0,
    frames: int = 1,
) -> Outcome:
    """The outcome of an engine interval starting at sample `first` once the run is over; `held`
    is the engine's reason for leaving it uncorrected (`engine.HELD`, or "" when it corrects it);
    `peak` (degrees) and `frames` are its offset and length, for the reasons that quote them."""
    if ignored or held == "kept":
        return Outcome("ignored", "ignored in the review: left as it is")
    if held == "unreturned":
        return unreturned(first, limits)
    if held == "low_confidence":
        return Outcome(
            "low_confidence",
            f"confidence {confidence:.2f} is below Minimum Confidence {limits.min_confidence:.2f}: left as it is",
        )
    if held == "roll_flip":
        return Outcome(
            "roll_flip",
            "the upper arm's (thigh's) roll flips within a few frames while the elbow (knee) is nearly straight "
            "and the hand (foot) turns back: a capture solver's roll flip, but no jumps pair to bound its offset, "
            "so it is left as it is; review it and fix it by hand if it is wrong",
        )
    if held == "across_flip":
        return Outcome(
            "roll_flip",
            "the upper arm's (thigh's) roll flips inside it and its offset would hold one level across the flip, "
            "leaving the flip as it is: its ends are likely two different events, so it is left as it is; "
            "review it and fix it by hand if it is wrong",
        )
    if held == "slight":
        return Outcome(
            "slight",
            f"its offset of {abs(peak):.1f}° lasts {frames} frames ({frames / limits.fps:.2f} s at {limits.fps:.4g} "
            "fps): over that long a few degrees of natural counter-twist come and go, and one closes an onset this "
            "small by chance as well as an error's return would, so it is left as it is; review it and correct it "
            "by hand if it is wrong",
        )
    if held == "wandering":
        return Outcome(
            "wandering",
            f"it lasts {frames} frames ({frames / limits.fps:.2f} s at {limits.fps:.4g} fps) and the twist inside it "
            f"moves further than its offset of {abs(peak):.1f}°: no level holds between its ends, which are likely "
            "two different motions rather than one error's onset and return, so it is left as it is; review it "
            "and correct it by hand if it is wrong",
        )
    if detect_only:
        return Outcome("to_correct", "Refine Twist will correct it")
    return Outcome("corrected", "the offset was removed; the child keeps its global orientation")
