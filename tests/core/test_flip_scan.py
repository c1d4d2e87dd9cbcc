# SPDX-License-Identifier: GPL-3.0-or-later
"""The independent roll-flip scan on a made-up arm: what it finds and what it leaves."""

from __future__ import annotations

import numpy as np
import pytest

from twist_refiner.core import bvh as B
from twist_refiner.core import flip_scan
from twist_refiner.core.chains import Chain

CHAIN = Chain("RightArm", "RightHand", middle=("RightForeArm",))
ROTATION = ["Zrotation", "Yrotation", "Xrotation"]


def arm_clip(arm_roll, elbow_bend, hand_roll, fps=120.0) -> B.BVH:
    """An upper arm along -X, a forearm hinged about Z and a hand: rolls about X and the bend, degrees per frame."""
    joints = [
        B.Joint("RightArm", -1, np.zeros(3), ROTATION, 0),
        B.Joint("RightForeArm", 0, np.array([-10.0, 0.0, 0.0]), ROTATION, 3),
        B.Joint("RightHand", 1, np.array([-8.0, 0.0, 0.0]), ROTATION, 6, np.array([-3.0, 0.0, 0.0])),
    ]
    zero = np.zeros_like(arm_roll)
    motion = np.stack([zero, zero, arm_roll, elbow_bend, zero, zero, zero, zero, hand_roll], axis=1)
    return B.BVH(joints, 1.0 / fps, motion)


def ramp(frames: int, first: int, steps: int, size: float) -> np.ndarray:
    """0 before frame `first`, `size` from first + steps on, linear between."""
    return size * np.clip((np.arange(frames) - first) / steps, 0.0, 1.0)


def test_scan_finds_a_roll_flip_and_its_return_and_not_natural_motion():
    n = 480
    flip = ramp(n, 100, 3, 80.0) - ramp(n, 200, 3, 80.0)
    pronation = ramp(n, 250, 3, 80.0)  # the hand turns alone: natural pronation
    together = ramp(n, 290, 3, 60.0)  # upper arm and hand turn the same way
    bent = ramp(n, 330, 3, 60.0)  # a counter-rotation with the elbow bent 70°
    drift = 5.0 * np.clip(np.arange(n) - 400, 0, None)  # a steady counter-rotation, 5° a frame, no stop
    arm = flip + together + bent + drift
    hand = -flip + pronation + together - bent - drift
    bend = np.where((np.arange(n) > 320) & (np.arange(n) < 345), 70.0, 10.0)
    flips = flip_scan.scan(arm_clip(arm, bend, hand), [CHAIN], "arm")
    assert [(f.first, f.last) for f in flips] == [(100, 103), (200, 203)]
    up, down = flips  # the chain axis is -X: a roll about +X reads negative
    assert (up.parent_change, down.parent_change, up.child_change) == pytest.approx((-80.0, 80.0, 80.0))
    assert up.sum_change == pytest.approx(0.0, abs=1e-9) and up.bend == pytest.approx(10.0)


def test_scan_reads_a_refined_clip_instead_of_the_file():
    n = 300
    flip = ramp(n, 100, 3, 80.0) - ramp(n, 200, 3, 80.0)
    clip = arm_clip(flip, np.full(n, 10.0), -flip)
    kept = B.BVH(clip.joints, clip.frame_time, clip.motion * 0.0)
    local = {b: kept.local_rotations(kept.index(b)) for b in CHAIN.bones}
    assert len(flip_scan.scan(clip, [CHAIN])) == 2
    assert flip_scan.scan(clip, [CHAIN], local=local) == []


def test_a_flip_spans_at_most_the_longest_run_of_steps():
    n = 300
    slow = ramp(n, 100, 12, 120.0)  # 120° over 12 steps at 120 fps: longer than 0.085 s, each window is its part
    clip = arm_clip(slow, np.full(n, 10.0), -slow)
    assert all(f.last - f.first <= 10 for f in flip_scan.scan(clip, [CHAIN]))
    at_30 = arm_clip(ramp(n, 100, 2, 80.0), np.full(n, 10.0), -ramp(n, 100, 2, 80.0), fps=30.0)
    assert [(f.first, f.last) for f in flip_scan.scan(at_30, [CHAIN])] == [(100, 102)]


def test_a_flip_is_told_from_a_drift_by_the_pace_beside_it_not_by_one_sharp_step():
    """A flip starts and stops within a few frames; a drift goes on. Beside the flip, what counts is the
    pace of the steps, not their sum: an error's sharp onset nine frames after a flip, the same way,
    leaves the flip a flip, and a one-frame spike riding on a steady counter-rotation is no flip, though
    the spike's own way back brings the sum beside it to nothing."""
    n = 400
    flip = ramp(n, 100, 3, 80.0)
    onset = ramp(n, 112, 1, 50.0) - ramp(n, 160, 1, 50.0)
    drift = 3.0 * np.clip(np.arange(n) - 250, 0, 60)  # 3° a frame over frames 250-310
    spike = np.where(np.arange(n) == 259, 30.0, 0.0)
    arm = flip + onset + drift + spike
    clip = arm_clip(arm, np.full(n, 10.0), -arm)
    found = [(f.first, f.last) for f in flip_scan.scan(clip, [CHAIN])]
    assert (100, 103) in found and not [f for f in found if 250 <= f[0] <= 262]
