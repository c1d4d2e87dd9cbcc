# SPDX-License-Identifier: GPL-3.0-or-later
"""What each flagged interval is called, and the frame-rate advice, without Blender."""

from __future__ import annotations

import numpy as np

from tests.core.helpers import GEOMETRY, inject, limb_motion
from twist_refiner.core import engine, outcome, rate_advice, refine_bvh
from twist_refiner.core.chains import Chain

LIMITS = outcome.Limits(samples=480, max_len=48, seconds=2.0, fps=24.0, range_limited=False)


def test_statuses_keep_their_places_so_saved_rows_keep_their_status() -> None:
    """Blender stores an enum by the item's place: a status added in the middle would turn every saved
    row after it into the next status when a file made before is opened."""
    first = [
        "to_correct",
        "corrected",
        "blended",
        "too_long",
        "range_edge",
        "low_confidence",
        "roll_flip",
        "ignored",
        "slight",
    ]
    assert list(outcome.STATUS_LABELS)[: len(first)] == first


def test_statuses_have_labels_and_phrases() -> None:
    assert outcome.STATUS_LABELS.keys() == outcome.STATUS_PHRASES.keys()
    assert set(outcome.FLAGGED_ONLY) < outcome.STATUS_LABELS.keys()


def test_a_correctable_interval_is_to_correct_then_corrected_unless_ignored() -> None:
    kw = {"limits": LIMITS}
    assert outcome.classify(10, "", ignored=False, detect_only=True, **kw).status == "to_correct"
    assert outcome.classify(10, "", ignored=False, detect_only=False, **kw).status == "corrected"
    assert outcome.classify(10, "", ignored=True, detect_only=False, **kw).status == "ignored"
    floored = outcome.Limits(480, 48, 2.0, 24.0, range_limited=False, min_confidence=0.5)
    low = outcome.classify(10, "low_confidence", ignored=False, detect_only=False, limits=floored, confidence=0.3)
    assert low.status == "low_confidence" and "0.30 is below Minimum Confidence 0.50" in low.reason


def test_an_unreturned_jump_says_whether_it_is_too_long_or_cut_by_the_range() -> None:
    middle = outcome.classify(200, "unreturned", ignored=False, detect_only=False, limits=LIMITS)
    assert middle.status == "too_long" and "Longest Interval (2 s = 48 frames at 24 fps)" in middle.reason
    assert outcome.unreturned(460, LIMITS).status == "range_edge"  # lasts to the action's end
    # Near a whole action's start: capture may have begun with the roll already off.
    start = outcome.unreturned(10, LIMITS)
    assert start.status == "range_edge" and "return of an offset that began before the action" in start.reason
    ranged = outcome.Limits(480, 48, 2.0, 24.0, range_limited=True)
    assert "widen the Frame Range to include its start" in outcome.unreturned(10, ranged).reason
    assert "widen the Frame Range to include its end" in outcome.unreturned(460, ranged).reason
    short = outcome.Limits(60, 48, 2.0, 24.0, range_limited=True)
    assert "before the start or after the end" in outcome.unreturned(30, short).reason


def test_an_offset_that_ramps_in_and_returns_too_late_is_called_too_long_not_ignored() -> None:
    """Onset and return over three and two frames, 3.3 s apart: the report, the results list and
    the rate advice call both ends too long to correct; nobody ignored them."""
    parent, child = limb_motion(10.0, 120.0, seed=3)
    bad_p, bad_c = inject(parent, child, [(300, 700, 30.0), (301, 700, 60.0), (302, 699, 90.0)])
    chain = Chain("p", "c")
    _, results = engine.refine_chains({"p": bad_p, "c": bad_c}, [chain], {chain: GEOMETRY}, fps=120.0)
    limits = outcome.Limits(len(parent), 240, 2.0, 120.0, range_limited=False)
    rows = refine_bvh.frame_intervals(results, False, limits, np.arange(len(parent)) + 1)[chain]
    assert [(r.frame_start, r.frame_end) for r in rows] == [(301, 303), (701, 702)]
    assert [r.status for r in rows] == ["too_long", "too_long"] and not any(r.corrected for r in rows)
    # Neither end is said to be the onset: the return row does not claim the offset never returns.
    assert all("on either side pairs with this jump: the offset it starts or ends" in r.reason for r in rows)
    assert not any("does not return" in r.reason for r in rows)
    assert rate_advice.too_long_count(results, limits) == 2


def test_a_120_fps_take_read_at_24_fps_gets_the_rate_that_corrects_it() -> None:
    parent, child = limb_motion(4.0, 120.0, seed=3)
    bad_p, bad_c = inject(parent, child, [(150, 223, 95.0)])  # 74 samples: 0.6 s at 120 fps, 3.1 s at 24
    chain = Chain("p", "c")
    rotations, geometries = {"p": bad_p, "c": bad_c}, {chain: GEOMETRY}
    settings = engine.RefineSettings()
    _, results = engine.refine_chains(rotations, [chain], geometries, fps=24.0, settings=settings)
    limits = outcome.Limits(len(parent), 48, 2.0, 24.0, range_limited=False)
    count = rate_advice.too_long_count(results, limits)
    assert count >= 1
    rates = rate_advice.correcting_rates(
        rotations, [chain], geometries, settings=settings, fps=24.0, spacing=1.0, range_limited=False
    )
    assert 120.0 in rates and min(rates) > 24.0
    text = rate_advice.advice(count, limits, rates)
    assert "Longest Interval (2 s = 48 frames at 24 fps)" in text and "Update Scene FPS off" in text
    # Nothing helps an offset that never returns: the advice then says to raise Longest Interval.
    open_p, open_c = inject(parent, child, [(150, len(parent) - 1, 95.0)])
    rates = rate_advice.correcting_rates(
        {"p": open_p, "c": open_c}, [chain], geometries, settings=settings, fps=24.0, spacing=1.0, range_limited=False
    )
    assert rates == []
    assert "raise Longest Interval" in rate_advice.advice(1, limits, rates)


def test_a_roll_flip_is_flagged_for_review_in_the_list_and_the_summary() -> None:
    flip = outcome.classify(120, "roll_flip", ignored=False, detect_only=False, limits=LIMITS, confidence=0.9)
    assert flip.status == "roll_flip" and flip.status in outcome.FLAGGED_ONLY
    assert "roll flip" in flip.reason and "left as it is" in flip.reason
    assert outcome.classify(120, "roll_flip", ignored=True, detect_only=False, limits=LIMITS).status == "ignored"
    across = outcome.classify(120, "across_flip", ignored=False, detect_only=False, limits=LIMITS, confidence=0.7)
    assert across.status == "roll_flip" and across.reason != flip.reason
    assert "roll flips inside it" in across.reason and "left as it is" in across.reason
    row = refine_bvh.FrameInterval("RightArm", "RightHand", 121, 129, 110.0, 0.9, False, flip.status, flip.reason)
    message, largest = refine_bvh.summary_message([row], [Chain("RightArm", "RightHand")], [], 0.5, False)
    assert message.startswith("Refined 0 intervals") and "1 left for review (roll flip)" in message
    assert largest == 0.0


def test_a_slight_long_level_is_flagged_for_review_with_its_size_and_length() -> None:
    slight = outcome.classify(
        120, "slight", ignored=False, detect_only=False, limits=LIMITS, confidence=0.66, peak=-4.46, frames=234
    )
    assert slight.status == "slight" and slight.status in outcome.FLAGGED_ONLY
    assert "offset of 4.5° lasts 234 frames (9.75 s at 24 fps)" in slight.reason and "left as it is" in slight.reason
    row = refine_bvh.FrameInterval("LeftArm", "LeftHand", 255, 488, -4.46, 0.66, False, slight.status, slight.reason)
    message, _ = refine_bvh.summary_message([row], [Chain("LeftArm", "LeftHand")], [], 0.5, False)
    assert "1 left for review (slight and long)" in message


def test_a_level_not_held_is_flagged_for_review_with_its_size_and_length() -> None:
    wandering = outcome.classify(
        612, "wandering", ignored=False, detect_only=False, limits=LIMITS, confidence=0.68, peak=-72.3, frames=198
    )
    assert wandering.status == "wandering" and wandering.status in outcome.FLAGGED_ONLY
    assert "lasts 198 frames (8.25 s at 24 fps)" in wandering.reason and "offset of 72.3°" in wandering.reason
    assert "left as it is" in wandering.reason
    row = refine_bvh.FrameInterval(
        "RightArm", "RightHand", 613, 810, -72.3, 0.68, False, wandering.status, wandering.reason
    )
    message, largest = refine_bvh.summary_message([row], [Chain("RightArm", "RightHand")], [], 0.5, False)
    assert "1 left for review (level not held)" in message and largest == 0.0
