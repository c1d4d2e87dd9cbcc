# SPDX-License-Identifier: GPL-3.0-or-later
"""An independent scan for roll flips across the elbow and knee in a clip as it is.

Where the elbow (knee) is nearly straight, a solver cannot tell the upper arm's (thigh's)
roll from the forearm's (shin's): it may flip the upper arm's roll by tens of degrees within
a few frames and turn the hand (foot) the other way, their sum unchanged. This scan finds that
signature from the file's own local rotations, without the engine's detection code, so that
the engine's recall on real errors can be measured against it (`benchmarks/experiment.py`).

The reading: in a BVH file every joint frame has the world's axes at rest, so the chain axis is
the middle joint's offset in the parent's frame, the parent's twist is its local rotation's
twist about that axis, and the child's twist across the hinge is the twist of (middle ⊗ child)
about the same axis. The hinge's bend is the middle joint's rotation angle (CMU's rest pose
holds the limbs straight).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import bvh as bvh_io
from . import quaternion as Q
from .chains import Chain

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
share of the flip: a flip starts and stops within a few frames. A steady counter-rotation that goes on
longer is a drift of the roll, not a step of it, and no level shift."""

SHORTEST = 0.9
"""Of the overlapping windows that show one flip, the shortest turning at least this share of the
largest change marks its frames."""


@dataclass(frozen=True)
class Flip:
    """One roll flip on a chain: samples first..last (the twist's change lies between them), degrees."""

    clip: str
    chain: Chain
    first: int
    last: int
    parent: tuple[float, float]
    """The parent's twist about the chain axis at `first` and at `last`."""
    child: tuple[float, float]
    """The twist of middle ⊗ child about the same axis, at `first` and at `last`."""
    bend: float
    """The hinge's largest bend over first..last."""

    @property
    def parent_change(self) -> float:
        return self.parent[1] - self.parent[0]

    @property
    def child_change(self) -> float:
        return self.child[1] - self.child[0]

    @property
    def sum_change(self) -> float:
        return self.parent_change + self.child_change


Local = Mapping[str, np.ndarray]
"""Joint name -> (T, 4) local rotations in the file's joint frames, standing in for the clip's own."""


def twist_series(clip: bvh_io.BVH, chain: Chain, local: Local | None = None):
    """(parent twist, child twist across the hinge, hinge bend), degrees per frame, the twists unwrapped.

    local: rotations to read instead of the clip's (a refined clip's), for any of the chain's joints."""
    if len(chain.middle) != 1:
        raise ValueError(f"a flip is read across one hinge bone, {chain.label} has {len(chain.middle)}")
    local = local or {}
    parent, middle, child = (local[b] if b in local else clip.local_rotations(clip.index(b)) for b in chain.bones)
    axis = Q.normalize_vector(clip.joints[clip.index(chain.middle[0])].offset)
    twist_p = Q.twist_angle(parent, axis)
    twist_c = Q.twist_angle(Q.multiply(middle, child), axis)
    return np.degrees(np.unwrap(twist_p)), np.degrees(np.unwrap(twist_c)), np.degrees(Q.rotation_angle(middle))


def cancels(left, turn):
    """Whether a change `left` (degrees) is within what may be left of a parent's `turn`: the larger of
    CANCEL_FLOOR and CANCEL_SHARE of it."""
    return np.abs(left) <= np.maximum(CANCEL_FLOOR, CANCEL_SHARE * np.abs(turn))


def _windows(parent: np.ndarray, child: np.ndarray, bend: np.ndarray, longest: int) -> list[tuple[int, int, float]]:
    """(first, last, |parent change|) of every window of at most `longest` steps that shows the signature."""
    found = []
    for steps in range(1, min(longest, parent.size - 1) + 1):
        d_parent = parent[steps:] - parent[:-steps]
        d_child = child[steps:] - child[:-steps]
        bent = np.lib.stride_tricks.sliding_window_view(bend, steps + 1).max(axis=-1)
        hit = (np.abs(d_parent) >= FLIP_TWIST) & (d_parent * d_child < 0) & (bent <= STRAIGHT)
        hit &= cancels(d_parent + d_child, d_parent)
        found += [(int(s), int(s) + steps, float(abs(d_parent[s]))) for s in np.flatnonzero(hit)]
    return sorted(found)


def _bounded(parent: np.ndarray, first: int, last: int, longest: int) -> bool:
    """Whether the parent's twist turns the way of first..last by at most BOUNDED of it over `longest`
    steps before and after (what lies inside the clip)."""
    turn = parent[last] - parent[first]
    before = parent[first] - parent[max(first - longest, 0)]
    after = parent[min(last + longest, parent.size - 1)] - parent[last]
    return max(before * np.sign(turn), after * np.sign(turn)) <= BOUNDED * abs(turn)


def _grouped(windows: list[tuple[int, int, float]]) -> list[list[tuple[int, int, float]]]:
    """Overlapping windows, grouped: one flip each."""
    groups: list[list[tuple[int, int, float]]] = []
    reach = -1
    for window in windows:
        if groups and window[0] < reach:  # they share a step
            groups[-1].append(window)
            reach = max(reach, window[1])
        else:
            groups.append([window])
            reach = window[1]
    return groups


def scan_chain(clip: bvh_io.BVH, chain: Chain, name: str = "", start: int = 1, local: Local | None = None):
    """Every roll flip (a list of Flip) on one hinge chain, from sample `start` on (1 leaves out the
    step from the T-pose frame Hahne's CMU release puts first); `local` as for `twist_series`."""
    parent, child, bend = (x[start:] for x in twist_series(clip, chain, local))
    longest = max(1, math.floor(FLIP_SECONDS * clip.fps + 1e-9))
    flips = []
    for group in _grouped(_windows(parent, child, bend, longest)):
        group = [w for w in group if _bounded(parent, w[0], w[1], longest)]
        if not group:
            continue
        largest = max(w[2] for w in group)
        first, last, _ = min((w for w in group if w[2] >= SHORTEST * largest), key=lambda w: (w[1] - w[0], w[0]))
        flips.append(
            Flip(
                name,
                chain,
                first + start,
                last + start,
                (float(parent[first]), float(parent[last])),
                (float(child[first]), float(child[last])),
                float(bend[first : last + 1].max()),
            )
        )
    return flips


def scan(clip: bvh_io.BVH, chains, name: str = "", start: int = 1, local: Local | None = None) -> list[Flip]:
    """Every roll flip on the chains across one hinge (upper arm > forearm > hand, thigh > shin > foot)."""
    return [f for chain in chains if len(chain.middle) == 1 for f in scan_chain(clip, chain, name, start, local)]
