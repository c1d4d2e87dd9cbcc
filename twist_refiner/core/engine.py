# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect and remove axial twist errors on parent-child joint chains.

Inputs are per-sample local rotations as (T, 4) unit quaternions (w, x, y, z), each
relative to the bone's rest orientation in the bone's own frame, plus each chain's rest
geometry. `refine_chains` handles a skeleton's chains together, `refine_chain` one.
Nothing here knows about Blender or file formats.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import pairwise
from typing import NamedTuple

import numpy as np

from . import quaternion as Q
from . import roll_flip
from .chains import Chain

ESTIMATORS = ("kinematic", "paper")
"""`kinematic`: the default, exact child twist from the whole child rotation, with
level-shift validation. `paper`: the published azimuth estimator and Eq. 13 accumulation."""

DEFAULT_THRESHOLD = 120.0
"""Degrees per second of counter-rotation; 1° between frames at 120 fps, 4° at 30 fps."""

DEFAULT_MAX_INTERVAL = 2.0
"""Seconds: a twist offset that does not return within this is not corrected."""

DEFAULT_MIN_CONFIDENCE = 0.3
"""Intervals whose confidence is below this are flagged for review but not corrected."""


@dataclass(frozen=True)
class ChainGeometry:
    """Rest geometry of a chain: parent, carried middle bones (hinges), child, grandchild.

    axis: unit twist axis in the parent's rest frame (direction to the head of the next
        bone down: the child, or the first middle bone).
    child_rest: quaternion of the child's rest orientation in the parent's rest frame.
    grandchild_dir: unit child-to-grandchild vector in the child's frame (used by the
        `paper` estimator only).
    middle_rest: rest orientation (quaternion, in the parent's rest frame) of each middle
        bone of a chain across a hinge, root-first; empty for a parent-child chain.
    above_rest: rest orientation (quaternion, in the parent's rest frame) of each bone above the
        parent in its split limb segment (`Chain.above`), root-first.
    """

    axis: np.ndarray
    child_rest: np.ndarray = field(default_factory=lambda: Q.identity())
    grandchild_dir: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    middle_rest: tuple[np.ndarray, ...] = ()
    above_rest: tuple[np.ndarray, ...] = ()

    @property
    def axis_in_child(self) -> np.ndarray:
        """The twist axis expressed in the child's own frame."""
        return Q.rotate(Q.conjugate(self.child_rest), self.axis)


def carried(geometry: ChainGeometry, middle: Sequence[np.ndarray]) -> np.ndarray | None:
    """The middle bones' rotation Y (T, 4) as the child's frame sees it; None without middle bones.

    With R_k the k-th middle bone's rest in the parent's frame and R_C the child's, the
    child's orientation in the parent's frame is R_C ⊗ Y ⊗ q_C, where
    Y = R_C* ⊗ (R_1 ⊗ q_1 ⊗ R_1*) ⊗ ... ⊗ (R_k ⊗ q_k ⊗ R_k*) ⊗ R_C. So Y ⊗ q_C is the child's
    composite local rotation across the hinge, as if it hung from the parent directly: it is
    what both estimators read, and at the middle bones' rest pose it is q_C itself.
    """
    if not middle:
        return None
    if len(middle) != len(geometry.middle_rest):
        raise ValueError(f"the chain has {len(geometry.middle_rest)} middle bone(s) in its geometry, got {len(middle)}")
    return _conjugated(_posed_in_parent(geometry.middle_rest, middle), Q.conjugate(geometry.child_rest))


def lifted(geometry: ChainGeometry, above: Sequence[np.ndarray]) -> np.ndarray | None:
    """The above bones' rotation X (T, 4) in the parent's frame; None without above bones.

    With T_k the k-th above bone's rest in the parent's frame, X = (T_1 ⊗ q_1 ⊗ T_1*) ⊗ ... and
    X ⊗ q_P is the parent's rotation as if the whole segment hung from its own parent: Daz's
    lShldrBend ⊗ lShldrTwist reads as CMU's LeftArm does. A correction q_P ⊗ rot(a, δ) turns
    X ⊗ q_P alike, so only the parent is changed.
    """
    if not above:
        return None
    if len(above) != len(geometry.above_rest):
        raise ValueError(f"the chain has {len(geometry.above_rest)} bone(s) above its parent, got {len(above)}")
    return _posed_in_parent(geometry.above_rest, above)


def _posed_in_parent(rests: Sequence[np.ndarray], rotations: Sequence[np.ndarray]) -> np.ndarray:
    """(R_1 ⊗ q_1 ⊗ R_1*) ⊗ ... ⊗ (R_k ⊗ q_k ⊗ R_k*): a run of bones' rotations in the parent's frame."""
    total = None
    for rest, q in zip(rests, rotations, strict=True):
        term = _conjugated(q, rest)
        total = term if total is None else Q.multiply(total, term)
    return total


def _conjugated(q: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """rest ⊗ q ⊗ rest*; q itself when rest is the identity (BVH joints share the world's axes at rest)."""
    rest = np.asarray(rest, dtype=float)
    if rest[0] == 1.0 and not rest[1:].any():
        return np.asarray(q, dtype=float)
    return Q.sandwich(rest, q)


@dataclass(frozen=True)
class RefineSettings:
    """What the user chooses: threshold (°/s), estimator, longest interval (s), confidence floor (0-1)."""

    threshold: float = DEFAULT_THRESHOLD
    estimator: str = "kinematic"
    max_interval: float = DEFAULT_MAX_INTERVAL
    min_confidence: float = DEFAULT_MIN_CONFIDENCE


HELD = ("unreturned", "low_confidence", "kept", "roll_flip", "across_flip", "slight", "wandering")
"""Why an interval is flagged but not corrected: its offset found no return within the longest
interval or the clip; its confidence is below the floor; it lies outside the `keep` ranges; it is
a roll flip across a nearly straight hinge that no paired jumps cover (`roll_flip`); its offset
would hold one level across such a flip and leave it standing (`_held_across_flips`); its offset
is slight for how long it lasts (SLIGHT); the twist inside it moves further than its offset over
more than WANDER_SECONDS (`_wandering`)."""


@dataclass(frozen=True)
class Interval:
    """One flagged run of samples with a twist offset.

    first, last: sample indices (inclusive). peak: the signed offset of largest
    magnitude, degrees. confidence: 0-1, how clean the counter-rotation evidence is.
    """

    first: int
    last: int
    peak: float
    confidence: float
    corrected: bool = True
    held: str = ""
    """Why a flagged interval is not corrected: one of HELD, or "" when it is corrected."""
    accepted: bool = False
    """The user accepted it in the review (`refine_chains`' `accept`): no rule holds it for review."""


@dataclass
class ChainResult:
    """Corrected rotations, the per-sample offset removed (degrees) and the intervals.

    skipped: why the chain was left alone (its middle bones are not hinges in this
    clip), or "" when it was refined. Middle bones are never changed.
    """

    parent: np.ndarray
    child: np.ndarray
    offset: np.ndarray
    intervals: list[Interval]
    skipped: str = ""


def add_twist(
    parent: np.ndarray,
    child: np.ndarray,
    geometry: ChainGeometry,
    offset: np.ndarray,
    middle: Sequence[np.ndarray] = (),
    *,
    carry: np.ndarray | None = None,
):
    """Twist the parent by `offset` (radians, per sample) about the chain axis, compensating the child.

    q'_P = q_P ⊗ rot(a, δ) and q'_C = rot(Rrel⁻¹·a, −δ) ⊗ q_C (Eq. 14-15), so the child's
    global orientation is unchanged. Across a hinge the middle bones' local rotations
    stay as they are and the child takes the counter-twist through them,
    q'_C = Y* ⊗ rot(Rrel⁻¹·a, −δ) ⊗ Y ⊗ q_C (Y from `carried`; pass `middle`, or `carry`
    when it is known already). Samples whose offset is exactly 0 are returned bit for
    bit; with no offset at all, the inputs themselves are returned, not copies. The same
    function injects synthetic errors and removes detected ones.
    """
    offset = np.asarray(offset, dtype=float)
    rows = np.flatnonzero(offset != 0.0)
    if not rows.size:
        return np.asarray(parent, dtype=float), np.asarray(child, dtype=float)
    if carry is None:
        carry = carried(geometry, middle)
    new_parent = np.array(parent, dtype=float, copy=True)
    new_child = np.array(child, dtype=float, copy=True)
    turn = Q.from_axis_angle(geometry.axis, offset[rows])
    counter = Q.from_axis_angle(geometry.axis_in_child, -offset[rows])
    if carry is not None:
        counter = Q.multiply(Q.multiply(Q.conjugate(carry[rows]), counter), carry[rows])
    new_parent[rows] = Q.multiply(new_parent[rows], turn)
    new_child[rows] = Q.multiply(counter, new_child[rows])
    return new_parent, new_child


def validate_geometry(geometry: ChainGeometry) -> None:
    """Raise ValueError for a chain whose twist axis is undefined."""
    axis = np.asarray(geometry.axis, dtype=float)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
        raise ValueError("the chain has no twist axis: the child bone starts where the parent starts")


def _validate_rotations(name: str, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"{name} rotations must have shape (frames, 4), got {q.shape}")
    # Rotations read from keys arrive unit already: keep them rather than copy them (a NaN or
    # an infinity is never unit, so only the others are looked at for them).
    if np.all(np.abs(np.einsum("ij,ij->i", q, q) - 1.0) < 1e-12):
        return q
    if not np.all(np.isfinite(q)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
        raise ValueError(f"{name} rotations contain NaN or infinite values (first at sample {bad})")
    return Q.normalize(q)


def _components(q: np.ndarray) -> np.ndarray:
    """(4, ...) components of (..., 4) quaternions, each contiguous along the frames;
    copied only when the components are interleaved."""
    components = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return components if components.strides[-1] == components.itemsize else np.ascontiguousarray(components)


def kinematic_changes(parent: np.ndarray, child: np.ndarray, geometry: ChainGeometry):
    """Per-step counter-twist, common twist and non-twist motion (radians), shape (T-1,).

    The parent's step r_P = q_P(t-1)* ⊗ q_P(t) and the child's step in the parent's frame
    r_C = M(t) ⊗ M(t-1)*, M = Rrel ⊗ q_C ⊗ Rrel*, both have twist components about the
    axis that shift by exactly +Δe and −Δe under an error e; neither needs a grandchild
    vector, so nothing degrades when the limb is straight. Returns
    counter: the error jump estimate, half the twist difference (Δe plus natural motion);
    common: the twist sum, unchanged by errors; other: the non-twist motion of the
    parent and of the child's global orientation, also unchanged by errors.

    Several chains of equal length can go at once: parent and child (C, T, 4) with a
    geometry whose axis is (C, 1, 3) and child_rest (C, 4); the results are then (C, T-1).
    The products are written out component by component on contiguous arrays, which is
    several times faster than general quaternion products on interleaved (..., 4) data.
    """
    pw, px, py, pz = _components(parent)
    cw, cx, cy, cz = _components(child)
    rest = Q.to_matrix(geometry.child_rest)[..., None]  # entries broadcast against (..., T-1)
    ax, ay, az = np.moveaxis(np.asarray(geometry.axis, dtype=float), -1, 0)
    # The axis in the child's frame: Rrel^T a.
    bx = rest[..., 0, 0, :] * ax + rest[..., 1, 0, :] * ay + rest[..., 2, 0, :] * az
    by = rest[..., 0, 1, :] * ax + rest[..., 1, 1, :] * ay + rest[..., 2, 1, :] * az
    bz = rest[..., 0, 2, :] * ax + rest[..., 1, 2, :] * ay + rest[..., 2, 2, :] * az

    # Parent step r_P = q_P(t-1)* ⊗ q_P(t).
    w0, x0, y0, z0 = pw[..., :-1], px[..., :-1], py[..., :-1], pz[..., :-1]
    w1, x1, y1, z1 = pw[..., 1:], px[..., 1:], py[..., 1:], pz[..., 1:]
    sw = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    sx = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
    sy = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
    sz = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
    twist_p, swing_p = Q.twist_swing_from_parts(sw, sx * ax + sy * ay + sz * az)

    # Child step in its own frame, q_C(t) ⊗ q_C(t-1)*; in the parent's frame it is this
    # conjugated by Rrel, whose twist about a is this one's about Rrel^T a.
    w0, x0, y0, z0 = cw[..., :-1], cx[..., :-1], cy[..., :-1], cz[..., :-1]
    w1, x1, y1, z1 = cw[..., 1:], cx[..., 1:], cy[..., 1:], cz[..., 1:]
    uw = w1 * w0 + x1 * x0 + y1 * y0 + z1 * z0
    # ux and uy with their first pair swapped (a + b is b + a exactly): no negated term.
    ux = x1 * w0 - w1 * x0 - y1 * z0 + z1 * y0
    uy = x1 * z0 - w1 * y0 + y1 * w0 - z1 * x0
    uz = -w1 * z0 - x1 * y0 + y1 * x0 + z1 * w0
    twist_c = Q.twist_from_parts(uw, ux * bx + uy * by + uz * bz)

    common = Q.wrap(twist_p + twist_c)
    counter = Q.wrap(twist_p - 0.5 * common)
    # The child's global step G(t-1)* ⊗ G(t), G = q_P ⊗ M, has the scalar part of
    # r_P ⊗ r_C (the scalar part of a product is invariant under cyclic shifts), so its
    # angle comes without forming G: r_P.w r_C.w - r_P.v · (Rrel u).
    rx = rest[..., 0, 0, :] * sx + rest[..., 1, 0, :] * sy + rest[..., 2, 0, :] * sz
    ry = rest[..., 0, 1, :] * sx + rest[..., 1, 1, :] * sy + rest[..., 2, 1, :] * sz
    rz = rest[..., 0, 2, :] * sx + rest[..., 1, 2, :] * sy + rest[..., 2, 2, :] * sz
    scalar = sw * uw - (rx * ux + ry * uy + rz * uz)
    other = 2.0 * np.arccos(np.minimum(np.abs(scalar), 1.0)) + swing_p
    return counter, common, other


AZIMUTH_FLOOR = 1e-3
"""Least |v⊥| / |v| (the sine of the grandchild vector's angle to the axis, 0.06°) at which Eq. 11's
azimuth is known. Float32 rest matrices move v⊥ by ~1e-7, so above this ψ carries at most ~1e-4 rad
(0.006°) of rounding, far below τ; below it rounding decides ψ. In the 98 CMU clips 5,736 of 1.2
million chain frames fall below: 5,727 with the child's rotation exactly zero (the T-pose frame, a
knee or elbow the file holds straight), 9 within 0.06° of straight along the axis."""


def paper_changes(parent: np.ndarray, child: np.ndarray, geometry: ChainGeometry):
    """Parent twist change (Eq. 2-9) and child azimuth change (Eq. 10-12), radians, (T-1,).

    A step with either frame's azimuth below AZIMUTH_FLOOR has an unknown child change, NaN:
    where the limb lies along the axis, rounding of the rest matrices would decide it, and Eq. 13
    needs both changes to flag (its comparisons are false for NaN)."""
    a = Q.normalize_vector(geometry.axis)
    theta_p = Q.twist_angle(parent, a)
    in_parent = Q.multiply(geometry.child_rest, child)
    v = Q.rotate(in_parent, geometry.grandchild_dir)
    e1 = Q.perpendicular(a)
    e2 = Q.cross(a, e1)
    v_perp = v - Q.along(v, a)[:, None] * a
    psi = np.arctan2(Q.along(v_perp, e2), Q.along(v_perp, e1))
    known = np.linalg.norm(v_perp, axis=-1) >= AZIMUTH_FLOOR * np.linalg.norm(v, axis=-1)
    d_child = np.where(known[1:] & known[:-1], Q.wrap(np.diff(psi)), np.nan)
    return Q.wrap(np.diff(theta_p)), d_child


def _paper_offset(d_parent: np.ndarray, d_child: np.ndarray, tau: float):
    """Eq. 13: per-step error and its running sum, with the evidence ratio per step (an unknown,
    NaN, child change neither flags nor gives a ratio)."""
    smaller = np.minimum(np.abs(d_parent), np.abs(d_child))
    flagged = (d_parent * d_child < 0.0) & (smaller > tau)
    err = np.where(flagged, np.sign(d_parent) * smaller, 0.0)
    larger = np.maximum(np.abs(d_parent), np.abs(d_child))
    ratio = np.divide(smaller, larger, out=np.zeros_like(smaller), where=larger > 0)
    offset = np.concatenate(([0.0], np.cumsum(err)))
    return offset, flagged, ratio


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index pairs of the True runs of a boolean array."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


BLOCK_SAMPLES = 16_384
"""Chains go through the kinematic pass in blocks of about this many samples: enough to
spread numpy's per-call cost over the chains of a short clip, few enough that a long
clip's temporaries stay in the processor's cache instead of fresh memory pages."""

NOISE_FACTOR = 6.0
"""A jump must exceed this many robust standard deviations of the chain's own counter-twist noise."""

PURITY = 0.65
"""Share of a step's unusual motion that must be counter-twist for the step to count as a jump.

A natural twist of the parent alone (or the child alone) scores exactly 0.5.
"""

PARTNER_PURITY = 0.55
"""A step this pure (but below PURITY) may still close an interval a clear jump opened:
natural motion coinciding with the error's onset or return lowers its purity."""

LOCAL_FACTOR = 3.0
"""A jump must exceed this many robust standard deviations of the steps around it (`_stands_out`)."""

RAMP = 0.085
"""Seconds an error's onset or return may ramp over and still count as one step of the offset
(10 frames at 120 fps; 3 at 30 fps)."""

RAMP_RATIO = 3.0
"""Neighbouring steps of one ramp differ in size by at most this factor."""

BURST = 2.0
"""Local noise above this many times the chain's own is a burst of jitter (`_stands_out`)."""

LOCAL_WINDOW = 0.1
"""Seconds on each side of a jump over which its local noise is measured (at least 8 steps, so
that at low frame rates a short error's own onset and return do not make up its neighbourhood)."""

PAIRING_PASSES = (np.radians(60.0), np.radians(20.0), np.radians(10.0), 0.0)
"""Smallest jump (radians) each pairing pass takes, largest first (`_paired_groups`). A pass leaves
out the jumps below its smallest, so a natural jump inside an error does not spoil the error's
return; rungs a factor of 2-3 apart let an error of 10-20° pair without the natural jumps of a
few degrees around it, which would otherwise exceed its closing allowance (CLOSE_SHARE)."""

CLOSE_SHARE = 0.25
"""A jump that brings the offset back to within this share of its level closes the interval."""

LONE_SHARE = 0.5
"""Share of the onset by which two pure jumps left alone side by side may miss each other
(`_lone_pairs`), within LONE_TOLERANCES."""

LONE_TOLERANCES = 3.0
"""Tolerances of the chain a lone pair may miss by at most: the natural counter-twist one step of the
chain may hold beside an error's onset or return."""

LONE_PURITY = 0.85
"""Both jumps of a lone pair must be at least this pure (`_lone_pairs`)."""


def _allowance(level: float, tolerance: float, lone: bool = False) -> float:
    """Radians: how far from zero a closing jump may leave an offset of `level`: CLOSE_SHARE of it, or
    the chain's tolerance, and for a `lone` pair (`_lone_pairs`) up to LONE_SHARE of it within
    LONE_TOLERANCES tolerances. The one closing rule of the pairing, the cuts, the weak partners, the
    lone pairs and the confidence."""
    allowed = max(tolerance, CLOSE_SHARE * abs(level))
    return max(allowed, min(LONE_SHARE * abs(level), LONE_TOLERANCES * tolerance)) if lone else allowed


def _median(x: np.ndarray) -> np.ndarray:
    """np.median along the last axis (the same values), without its per-call cost: the engine
    takes a few medians of every block of chains."""
    half = x.shape[-1] // 2
    if x.shape[-1] % 2:
        return np.partition(x, half, axis=-1)[..., half]
    middle = np.partition(x, (half - 1, half), axis=-1)
    return (middle[..., half - 1] + middle[..., half]) / 2.0


def _local_baseline(x: np.ndarray) -> np.ndarray:
    """Median of the two steps before and the two after each step, along the last axis."""
    first, last = x[..., :1], x[..., -1:]
    p = np.concatenate((first, first, x, last, last), axis=-1)
    # The middle two of four values: the larger of the pairs' minima and the smaller of
    # their maxima. The pair after a step is the pair before the step three on, so each
    # pair's minimum and maximum is taken once.
    low, high = np.minimum(p[..., :-1], p[..., 1:]), np.maximum(p[..., :-1], p[..., 1:])
    return 0.5 * (np.maximum(low[..., :-3], low[..., 3:]) + np.minimum(high[..., :-3], high[..., 3:]))


def _noise(x: np.ndarray) -> np.ndarray:
    """A robust standard deviation of the absolute readings `x` along the last axis (1.4826 x their median)."""
    return 1.4826 * _median(x)


def _tolerance(noise: np.ndarray, tau: float) -> np.ndarray:
    """Radians per step: the threshold `tau`, raised to NOISE_FACTOR of a chain's `noise` where that is more."""
    return np.maximum(tau, NOISE_FACTOR * noise)


SURE_JUMP = 6.0
"""A step whose counter-twist stands out from its neighbours' median by more than this many of the chain's
first tolerances is a jump beyond doubt (`_counter_baseline`)."""


def _counter_baseline(counter: np.ndarray, tau: float) -> np.ndarray:
    """The median of each step's neighbours (`_local_baseline`), with a jump beyond doubt among them counted
    as its own neighbours' median.

    A median of four moves by a rank when one of them is an error's onset, so the natural steps
    beside a large error would read differently with it than without it, and a natural ramp next
    to an injected error (or a real one) would pair differently. The jump itself is still read
    against its neighbours as they are.
    """
    baseline = _local_baseline(counter)
    reading = np.abs(Q.wrap(counter - baseline))
    sure = reading > (SURE_JUMP * _tolerance(_noise(reading), tau))[..., None]
    if not sure.any():
        return baseline
    return _local_baseline(np.where(sure, baseline, counter))


class Jumps(NamedTuple):
    """Steps of one chain that counter-twist: step k lies between samples k and k + 1."""

    steps: np.ndarray
    sizes: np.ndarray
    """Radians: the counter-twist of each step against its neighbours."""
    purity: np.ndarray
    """0-1: the share of what is unusual about the step that is counter-twist."""
    sharp: np.ndarray
    """Whether the step's counter-twist stands out from its immediate neighbours by more than the
    threshold (before it is measured against the quiet steps around a ramp; see `_ramps`)."""
    slack: np.ndarray
    """Radians: how far a limb's own twist on the step may have moved its size: half the step's
    common twist beyond the chain's tolerance, as a twist of one bone alone moves the counter-twist
    by half the common twist."""
    pace: np.ndarray
    """Radians: the step's counter-twist as it is (for an event, the mean over its steps)."""
    before: np.ndarray
    """Radians: the median counter-twist of the RAMP steps before the step (NaN at the clip's start)."""
    after: np.ndarray
    """Radians: the median counter-twist of the RAMP steps after the step (for an event, after its
    last step; NaN at the clip's end)."""

    def take(self, rows) -> Jumps:
        return Jumps(*(x[rows] for x in self))


class ChainJumps(NamedTuple):
    """What `_find_jumps` finds on one chain."""

    clear: Jumps
    """Steps pure enough to be jumps."""
    weak: Jumps
    """Steps only partly counter-twist: never a jump on their own, but the return partner
    of a jump that has none (see `_weak_partner`)."""
    tolerance: float
    """Radians per step: the threshold raised by the chain's own noise."""


class Signals(NamedTuple):
    """Per-step kinematic signals of a chain (radians, (T-1,)), from `kinematic_changes`."""

    counter: np.ndarray
    common: np.ndarray
    other: np.ndarray


def _find_jumps(signals: Signals, limits: Limits) -> list[ChainJumps]:
    """Steps where a chain counter-twists, with the jump size and its purity.

    A step is a jump when its counter-twist stands out from the neighbouring steps (above
    the threshold and the chain's own noise) and most of what is unusual about the step
    is counter-twist: a whole-pose jump (the T-pose frame, a glitch) changes the common
    twist and the non-twist motion too, which errors never do.

    Signals are (C, S) for C chains (or (S,) for one); the result has one entry per chain.
    """
    counter, common, other = (np.atleast_2d(x) for x in signals)
    tau, window = limits.tau, limits.window
    # Each signal against the median of its neighbours. Jumps a few steps apart spoil
    # each other's median, so each suspect step (any signal out of line) is measured
    # again below against the nearest steps of the chain that are not suspect.
    other_rise = other - _local_baseline(other)
    local = [Q.wrap(counter - _counter_baseline(counter, tau)), Q.wrap(common - _local_baseline(common)), other_rise]
    # Against the median of its neighbours, noise stays noise while a ramp's inside
    # does not stand out: this first reading is what local noise is measured on.
    first_reading = np.abs(local[0])
    sharp = first_reading > tau
    suspect = sharp | (np.abs(local[1]) > tau) | (other_rise > tau)
    first_noise = _noise(first_reading)
    _grow_ramps(counter, suspect, _tolerance(first_noise, tau), limits.ramp)
    _remeasure_suspects((counter, common, other), local, suspect)
    jump, common_step, other_step = local
    # The chain's own noise, measured once the jumps no longer spoil their neighbours.
    size, common_size = np.abs(jump), np.abs(common_step)
    tolerance = _tolerance(_noise(size), tau)
    unusual = 0.5 * common_size + np.maximum(0.0, other_step)
    purity = size / (size + unusual + 1e-12)
    large = size > tolerance[:, None]
    large[large] = _stands_out(jump, first_reading, np.nonzero(large), window, first_noise)
    # Common twist within the tolerance is noise, not a limb twisting.
    slack = 0.5 * np.maximum(0.0, common_size - tolerance[:, None])
    found = large & (purity > PURITY)
    weak = large & (purity > PARTNER_PURITY) & ~found
    # Only ramps (a jump beside another) are measured against the motion beside them (`_ramps`).
    jumped = found | weak
    beside = np.zeros_like(jumped)
    beside[:, 1:] |= jumped[:, :-1]
    beside[:, :-1] |= jumped[:, 1:]
    ramped = jumped & beside
    before, after = np.full(counter.shape, np.nan), np.full(counter.shape, np.nan)
    before[ramped], after[ramped] = _paces_beside(counter, np.nonzero(ramped), limits.ramp)
    rows = (jump, purity, sharp, slack, counter, before, after)
    clear, partial = _per_chain(found, rows), _per_chain(weak, rows)
    return [ChainJumps(c, w, t) for c, w, t in zip(clear, partial, tolerance.tolist(), strict=True)]


def _per_chain(mask: np.ndarray, rows) -> list[Jumps]:
    """Each chain's Jumps at the steps of (C, S) `mask`, from the (C, S) `rows`: taken for every chain
    at once (row by row, by flat index), then sliced per chain, as a chain holds few jumps."""
    at = np.flatnonzero(mask)
    chain_of, steps = np.divmod(at, mask.shape[1])
    values = [steps, *(x.ravel()[at] for x in rows)]
    bounds = np.searchsorted(chain_of, np.arange(mask.shape[0] + 1)).tolist()
    return [Jumps(*(x[a:b] for x in values)) for a, b in pairwise(bounds)]


def _paces_beside(counter: np.ndarray, at: tuple[np.ndarray, np.ndarray], ramp: int) -> tuple[np.ndarray, np.ndarray]:
    """The median counter-twist of the `ramp` steps before and after each step at (chain rows, step
    columns), as they are; NaN where the clip ends within them.

    The median of the motion beside a step, not its mean: one other jump among them (a short
    error's return beside its onset) does not move it.
    """
    rows, cols = at
    if not rows.size:
        return np.zeros(0), np.zeros(0)
    last = counter.shape[1] - 1
    sides = []
    for offsets in (np.arange(-ramp, 0), np.arange(1, ramp + 1)):
        around = cols[:, None] + offsets
        inside = (around >= 0) & (around <= last)
        values = _median(_gather(counter, rows[:, None], np.minimum(np.maximum(around, 0), last)))
        sides.append(np.where(inside.all(axis=1), values, np.nan))
    return sides[0], sides[1]


def _gather(x: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """x[rows, cols] for a (C, S) array and broadcasting index arrays: one flat take, about twice as fast."""
    return x.ravel()[rows * x.shape[1] + cols]


def _stands_out(
    jump: np.ndarray, reading: np.ndarray, at: tuple[np.ndarray, np.ndarray], window: int, noise
) -> np.ndarray:
    """Whether each step at (chain rows, step columns) stands out from the noise of the steps around it.

    A chain's noise is not steady: a solver that loses a roll where the limb is straight
    jitters there for a while, and jitter paired with jitter looks like a small interval.
    So where the noise of `reading` (absolute counter-twist against the neighbours'
    median) over `window` steps on each side of a jump is a burst, more than BURST
    times the chain's own `noise`, the jump must exceed LOCAL_FACTOR of those robust
    standard deviations too. Steady noise (fast motion at a low frame rate) is the
    chain's tolerance's business, not this check's.
    """
    rows, cols = at
    if not rows.size:
        return np.zeros(0, dtype=bool)
    offsets = np.concatenate((np.arange(-window, 0), np.arange(1, window + 1)))
    # Near a clip's end the window slides inward rather than repeating the end step (often
    # the jump from a T-pose frame) in place of every missing neighbour.
    last, span = jump.shape[1] - 1, 2 * window + 1
    around = cols[:, None] + offsets
    around = np.where(around < 0, around + span, np.where(around > last, around - span, around))
    around = np.minimum(np.maximum(around, 0), last)  # np.clip, without its per-call cost
    local = _noise(_gather(reading, rows[:, None], around))
    burst = local > BURST * noise[rows]
    return ~burst | (np.abs(_gather(jump, rows, cols)) > LOCAL_FACTOR * local)


def _quiet_neighbours(suspect: np.ndarray, rows: np.ndarray):
    """The nearest quiet (not suspect) steps before and after each flat index in `rows`, in the same chain.

    Returns (rows, before, after) as flat indices, keeping the rows that have a quiet step
    in their chain; where one side has none, the other stands in for it.
    """
    steps = suspect.shape[1]
    quiet = np.flatnonzero(~suspect)
    if not (quiet.size and rows.size):
        return rows[:0], rows[:0], rows[:0]
    pos = np.searchsorted(quiet, rows)
    # 0 <= pos <= quiet.size: each side needs one bound (np.clip costs ten times as much).
    before = quiet[np.maximum(pos - 1, 0)]
    after = quiet[np.minimum(pos, quiet.size - 1)]
    chain_of = rows // steps
    before_ok = before // steps == chain_of
    after_ok = after // steps == chain_of
    before = np.where(before_ok, before, after)
    after = np.where(after_ok, after, before)
    usable = before_ok | after_ok
    return rows[usable], before[usable], after[usable]


def _grow_ramps(counter: np.ndarray, suspect: np.ndarray, threshold: np.ndarray, rounds: int) -> None:
    """Extend the suspect runs (in place) over the steps of counter-twist ramps.

    An error's onset or return that ramps over several steps shows against the median
    of its neighbours only at the ramp's two ends: inside, each step looks like the next.
    So a step next to a suspect run joins it while its counter-twist, measured against
    the nearest steps outside the grown run, exceeds the chain's `threshold`; then every
    step of the ramp is measured against the quiet steps around the whole ramp.

    After the first round only a run that grew can grow again: every other run, its steps
    and the quiet steps around it are as they were, so its steps next to it stay below the
    threshold (`_in_grown_runs`).
    """
    flat, limit = counter.ravel(), np.repeat(threshold, suspect.shape[1])  # limit: each step's threshold
    grown = None
    for _ in range(rounds):
        trial = suspect.copy()
        trial[:, 1:] |= suspect[:, :-1]
        trial[:, :-1] |= suspect[:, 1:]
        # The trial run holds the suspect one: what differs are the steps next to it.
        near = np.flatnonzero(trial ^ suspect)
        if grown is not None:
            near = _in_grown_runs(trial, near, grown)
        rows, before, after = _quiet_neighbours(trial, near)
        if not rows.size:
            return
        rise = np.abs(Q.wrap(flat[rows] - 0.5 * (flat[before] + flat[after])))
        grown = rows[rise > limit[rows]]
        if not grown.size:
            return
        suspect.ravel()[grown] = True


def _in_grown_runs(trial: np.ndarray, rows: np.ndarray, grown: np.ndarray) -> np.ndarray:
    """The flat `rows` that lie in a run of `trial` holding one of the flat steps `grown`.

    Steps of one run have the same count of quiet steps up to them. Runs are read across the
    chains' ends, so a run ending one chain and one starting the next count as one: that
    keeps a few rows more, never fewer.
    """
    run = np.cumsum(~trial.ravel())
    held = np.zeros(run[-1] + 1, dtype=bool)
    held[run[grown]] = True
    return rows[held[run[rows]]]


ANGLES = (True, True, False)
"""Which kinematic signals (counter, common, other) are angles, read modulo a turn. The non-twist
motion is a sum of two rotation angles (0 to 2π): a whole-limb flip rises by more than π, and
wrapped, that rise would read as a fall, the flip as pure counter-twist."""


def _remeasure_suspects(signals, local, suspect: np.ndarray) -> None:
    """Measure each suspect step of `local` (in place) against the nearest quiet steps of its chain."""
    rows, before, after = _quiet_neighbours(suspect, np.flatnonzero(suspect))
    if not rows.size:
        return
    for x, d, angle in zip(signals, local, ANGLES, strict=True):
        flat_x, flat_d = x.ravel(), d.reshape(-1)
        rise = flat_x[rows] - 0.5 * (flat_x[before] + flat_x[after])
        flat_d[rows] = Q.wrap(rise) if angle else rise


def _wrap_scalar(angle: float) -> float:
    """Q.wrap for one Python float, without numpy's per-call cost."""
    return angle - math.tau * math.ceil((angle - math.pi) / math.tau)


class Run(NamedTuple):
    """Jumps first..last (indices into a jump list) that together form one interval."""

    first: int
    last: int
    closing: float
    """Radians: where the run's offset ends, ideally 0."""


def _pair_jumps(steps, sizes, tolerance: float, max_len: int) -> list[Run]:
    """Group jumps into intervals whose offset returns to zero: the best-closing grouping.

    A run of consecutive jumps forms an interval when its running sum (the offset) comes
    back to zero, within the `_allowance` of the level before the last jump, within
    `max_len` samples. Runs are chosen by dynamic programming to maximise the
    twist explained: a run counts with the sizes of its onset and its return, weighted
    from 1 (exact return) down to 0.5 (at the limit) by how well it closes, and again from
    1 down to 0.5 (at `max_len`) by how long it lasts: the longer the span, the more
    chances a natural jump has to cancel the onset by chance, so of two pairings that
    close alike (an unreturned jump, an error's onset, its return) the shorter one is
    likelier. Jumps between
    them count for nothing: they are natural motion or a nested error (a later pass of
    `_paired_groups` pairs those), and rewarding them would let a long run that sweeps up
    natural jumps beat the tight pair of an error's own onset and return. A jump whose
    partner was missed (say, hidden in a whole-pose glitch) stays unexplained instead of
    borrowing the next interval's onset, and a small natural jump beside an error's onset
    is not drawn into the error's interval, where it would spoil the return.
    """
    n = len(steps)
    best = [0.0] * (n + 1)
    choice: list[tuple[int, float] | None] = [None] * (n + 1)
    # Plain floats and running sums: this loop is the one place that walks jump by jump.
    step_list, size_list = steps.tolist(), sizes.tolist()
    prefix = [0.0]
    for size in size_list:
        prefix.append(prefix[-1] + size)
    for i in range(1, n + 1):
        best[i], choice[i] = best[i - 1], None
        last = i - 1
        level = size_list[last]
        # Walk back over candidate starts a: the run is jumps a..last.
        for a in range(last - 1, -1, -1):
            if step_list[last] - step_list[a] > max_len:
                break
            before = _wrap_scalar(prefix[last] - prefix[a])
            closing = _wrap_scalar(before + level)
            allowed = _allowance(before, tolerance)
            if abs(closing) >= allowed or abs(before) < tolerance:
                continue
            ends = abs(size_list[a]) + abs(level)
            lasts = (step_list[last] - step_list[a]) / max_len
            score = best[a] + ends * (1.0 - 0.5 * abs(closing) / allowed) * (1.0 - 0.5 * lasts)
            if score > best[i]:
                best[i], choice[i] = score, (a, closing)
    runs = []
    i = n
    while i > 0:
        if choice[i] is None:
            i -= 1
            continue
        a, closing = choice[i]
        runs.append(Run(a, i - 1, closing))
        i = a
    return runs[::-1]


def _split_at_returns(run: Run, sizes: np.ndarray, tolerance: float):
    """The run of jumps cut wherever its offset comes back near zero.

    Two intervals a few frames apart may be paired as one run; cut, each is reviewed on
    its own and the frames between them keep exactly their values. Yields Runs of at
    least two jumps each.
    """
    start, level = run.first, 0.0
    for k in range(run.first, run.last + 1):
        previous, level = level, _wrap_scalar(level + sizes[k])
        returned = abs(level) < _allowance(previous, tolerance)
        if k == run.last or (k > start and k <= run.last - 2 and returned):
            yield Run(start, k, level)
            start, level = k + 1, 0.0


def _under(spans, ends: tuple[int, int], own: int | None = None) -> bool:
    """Whether either of two steps lies within one of the (first, last) step `spans` but span `own`."""
    return any(g != own and (lo <= ends[0] <= hi or lo <= ends[1] <= hi) for g, (lo, hi) in enumerate(spans))


def _weak_partner(k: int, jumps: ChainJumps, spans, taken, max_len: int) -> int | None:
    """The weak step that best returns unpaired jump k, or None.

    It must be within `max_len` samples, with no other jump between them and outside
    every interval already found, and its size must cancel jump k's as a closing jump's
    would (within the `_allowance` of its size).
    """
    # A chain holds a few jumps: plain lists and floats, no per-call numpy cost.
    steps, weak_sizes = jumps.clear.steps.tolist(), jumps.weak.sizes.tolist()
    step, size = steps[k], float(jumps.clear.sizes[k])
    best, best_gap = None, _allowance(size, jumps.tolerance)
    for r, (other, used) in enumerate(zip(jumps.weak.steps.tolist(), taken.tolist(), strict=True)):
        if used or abs(other - step) > max_len:
            continue
        lo, hi = sorted((step, other))
        if any(lo < s < hi for s in steps) or _under(spans, (lo, hi)):
            continue
        gap = abs(_wrap_scalar(size + weak_sizes[r]))
        if gap < best_gap:
            best, best_gap = r, gap
    return best


class _Group(NamedTuple):
    """Indices into the clear jumps followed by the weak ones, forming one interval."""

    rows: np.ndarray
    closing: float
    lone: bool = False
    """Two pure events nothing else explains, allowed a wider closing (`_lone_pairs`)."""


def _paired_groups(jumps: ChainJumps, max_len: int, floor: float) -> tuple[list[_Group], np.ndarray]:
    """The intervals' jump groups, and which clear jumps found no partner.

    Pairing goes from the largest jumps down (PAIRING_PASSES): a run of jumps must take
    every jump between its ends, so a small natural jump inside a large error would
    otherwise spoil that error's return. Jumps left alone by one pass join the next;
    intervals found in a later pass may lie inside earlier ones, and their offsets add.
    Then a weak step may split a pair so that a clear jump left alone is explained too
    (`_split_pairs`), and a weak step may partner a jump still alone (`_weak_partner`).
    """
    clear, weak = jumps.clear, jumps.weak
    groups: list[_Group] = []
    paired, magnitude = np.zeros(clear.steps.size, dtype=bool), np.abs(clear.sizes)
    for smallest in PAIRING_PASSES:
        rows = np.flatnonzero(~paired & (magnitude >= smallest))
        if rows.size < 2:
            continue
        sizes = clear.sizes[rows]
        for run in _pair_jumps(clear.steps[rows], sizes, jumps.tolerance, max_len):
            for sub in _split_at_returns(run, sizes, jumps.tolerance):
                members = rows[sub.first : sub.last + 1]
                groups.append(_Group(members, sub.closing))
                paired[members] = True
    if not weak.steps.size:  # nothing to split a pair or partner a lone jump with
        return groups, ~paired
    # Weak steps are appended after the clear ones, so a group lists indices into the
    # joined arrays.
    taken = np.zeros(weak.steps.size, dtype=bool)
    _split_pairs(groups, paired, taken, jumps, max_len, floor)
    steps = np.concatenate((clear.steps, weak.steps))
    spans = [(steps[g.rows[0]], steps[g.rows[-1]]) for g in groups]
    for k in np.flatnonzero(~paired).tolist():
        r = _weak_partner(k, jumps, spans, taken, max_len)
        if r is not None:
            taken[r] = paired[k] = True
            rows = [k, clear.steps.size + r] if clear.steps[k] < weak.steps[r] else [clear.steps.size + r, k]
            groups.append(_Group(np.array(rows), _wrap_scalar(clear.sizes[k] + weak.sizes[r])))
            spans.append(tuple(sorted((clear.steps[k], weak.steps[r]))))
    return groups, ~paired


def _closes(onset: float, back: float, tolerance: float, lone: bool = False) -> bool:
    """Whether `back` returns `onset` as a closing jump must (within the `_allowance` of the onset)."""
    return abs(_wrap_scalar(onset + back)) < _allowance(onset, tolerance, lone)


def _split_pairs(groups: list[_Group], paired: np.ndarray, taken: np.ndarray, jumps: ChainJumps, max_len: int, floor):
    """Split pairs in two (in place, marking what they take) where a weak step lets a lone clear jump be explained.

    Pairing reads clear jumps only. Where one error's return comes shortly before the next
    error's onset and motion on that onset's step leaves it only weakly counter-twist, the
    first error's return pairs with the second's return and the first onset is left alone. So
    when a lone clear jump just before a pair is returned by the pair's onset (or one just after
    returns the pair's return), and a weak step inside the pair makes the other end close, the
    pair becomes those two intervals. Only a pair whose confidence clears the `floor` is split:
    a weak step does not turn an interval flagged for review into corrections.
    """
    clear = jumps.clear
    onsets, returns = {}, {}
    for g, group in enumerate(groups):
        rows = group.rows.tolist()
        if len(rows) == 2 and rows[1] == rows[0] + 1 < clear.steps.size:  # two clear jumps, none between
            onsets[rows[0]], returns[rows[1]] = g, g
    split = set()
    for k in np.flatnonzero(~paired).tolist():
        for g, before in ((onsets.get(k + 1), True), (returns.get(k - 1), False)):
            if g is None or g in split:
                continue
            halves = _halves(k, groups[g], before, jumps, taken, max_len, floor)
            if halves is not None:
                split.add(g)
                groups += halves.groups
                taken[halves.weak] = paired[k] = True
                break
    groups[:] = [group for g, group in enumerate(groups) if g not in split]


class _Halves(NamedTuple):
    """A pair split in two by `_halves`: the two groups, and the weak step (its index among the weak ones)."""

    groups: list[_Group]
    weak: int


def _halves(k: int, group: _Group, before: bool, jumps: ChainJumps, taken: np.ndarray, max_len: int, floor):
    """What lone clear jump k (just `before` the pair, or just after it) and a weak step inside the
    pair make of it, or None (see `_split_pairs`)."""
    clear, weak, tolerance = jumps.clear, jumps.weak, jumps.tolerance
    first, last = group.rows.tolist()
    near, far = (first, last) if before else (last, first)
    size = clear.sizes.tolist()
    if abs(int(clear.steps[k]) - int(clear.steps[near])) > max_len:
        return None
    if not (_closes(size[k], size[near], tolerance) if before else _closes(size[near], size[k], tolerance)):
        return None
    peak = size[first] - 0.5 * group.closing
    slack = float(clear.slack[first] + clear.slack[last])
    if _confidence(clear.purity[first], clear.purity[last], group.closing, slack, peak, tolerance) < floor:
        return None
    inside = np.flatnonzero(~taken & (weak.steps > clear.steps[first]) & (weak.steps < clear.steps[last])).tolist()
    weak_size = weak.sizes.tolist()
    # Before the pair the weak step is an onset its return closes; after it, a return of its onset.
    ends = [(weak_size[w], size[far]) if before else (size[far], weak_size[w]) for w in inside]
    fits = [(abs(_wrap_scalar(a + b)), w) for (a, b), w in zip(ends, inside, strict=True) if _closes(a, b, tolerance)]
    if not fits:
        return None
    w = min(fits)[1]
    every = size + weak_size
    row = clear.steps.size + w
    pairs = ([k, near], [row, far]) if before else ([far, row], [near, k])
    return _Halves([_Group(np.array(rows), _wrap_scalar(every[rows[0]] + every[rows[1]])) for rows in pairs], w)


class Ramps(NamedTuple):
    """Jumps on consecutive steps with one sign, each run taken as one jump (an onset or return that ramps)."""

    events: Jumps
    """One jump per run: its first step, the run's total size and its size-weighted purity."""
    members: list[np.ndarray]
    """Per run, the indices of its jumps in the jump list it was made from."""


def _ramps(jumps: Jumps, tolerance: float) -> Ramps:
    """`jumps` with each run of consecutive same-sign steps collapsed into one event.

    A ramp changes pace smoothly; two neighbouring steps whose sizes differ by more than
    RAMP_RATIO are two events (one interval's return next to the next one's onset, or an
    error's onset beside a natural jump), and so are two that together turn more than
    half a turn, which no single offset does. An event none of whose steps is sharp is
    dropped: an onset or return breaks the motion somewhere, while a smooth counter-twist
    (intended motion) turns into jumps only when a nearby jump's ramp growth measures it
    against quiet steps far outside it. So is a ramp of several steps whose pace does not
    stand out by `tolerance` from the counter-twist on both sides of it as it is: an onset
    or return changes the pace against the motion before and after it, while a steady
    counter-twist longer than a ramp goes on at its pace on one side at least (a one-step
    event stands out from its neighbours already when it is sharp).
    """
    if not jumps.steps.size:
        return Ramps(jumps, [])
    size = np.abs(jumps.sizes)
    uneven = np.maximum(size[1:], size[:-1]) > RAMP_RATIO * np.minimum(size[1:], size[:-1])
    too_far = size[1:] + size[:-1] > np.pi  # no one offset turns more than half a turn
    apart = np.diff(jumps.steps) != 1
    cut = apart | (np.signbit(jumps.sizes[1:]) != np.signbit(jumps.sizes[:-1])) | uneven | too_far
    starts = np.flatnonzero(np.concatenate(([True], cut)))
    sizes = Q.wrap(np.add.reduceat(jumps.sizes, starts))
    purity = np.add.reduceat(jumps.purity * size, starts) / np.maximum(np.add.reduceat(size, starts), 1e-12)
    ends = np.append(starts[1:], jumps.steps.size)
    index = np.arange(jumps.steps.size)
    members = [index[a:b] for a, b in zip(starts.tolist(), ends.tolist(), strict=True)]  # np.split's, cheaper
    sharp = np.logical_or.reduceat(jumps.sharp, starts)
    pace = np.add.reduceat(jumps.pace, starts) / (ends - starts)
    slack = np.add.reduceat(jumps.slack, starts)
    events = Jumps(jumps.steps[starts], sizes, purity, sharp, slack, pace, jumps.before[starts], jumps.after[ends - 1])
    keep, ramp = sharp, ends - starts > 1
    if ramp.any():
        sign = np.sign(sizes)
        # NaN (the clip ends beside the event) compares False, quietly.
        steady = (sign * (pace - events.before) <= tolerance) | (sign * (pace - events.after) <= tolerance)
        keep = sharp & ~(steady & ramp)
    if keep.all():
        return Ramps(events, members)
    kept = np.flatnonzero(keep)
    return Ramps(events.take(kept), [members[k] for k in kept.tolist()])


class Pairing(NamedTuple):
    """The clear events (ramps) of a chain, the groups `_paired_groups` made of them, and which were left alone."""

    clear: Ramps
    groups: list[_Group]
    unpaired: np.ndarray


def _apart(pairing: Pairing, jumps: ChainJumps, weak: Ramps, max_len: int, floor: float) -> Pairing:
    """The pairing again with each two-step ramp left alone taken as two jumps, when that explains it.

    Two neighbouring steps of one sign read as one ramp, but so does one error's return right
    before the next error's onset (at 30 fps one clean frame between them is one step). Such a
    ramp finds no partner. Taken apart, it is kept apart only when its first step then ends an
    interval and its second begins another one, and less of the clear jumps' twist is left
    unexplained than before.
    """
    clear = pairing.clear
    lone = {k for k in np.flatnonzero(pairing.unpaired).tolist() if clear.members[k].size == 2}
    if not lone:
        return pairing
    # Rows of the events followed by the jumps: each lone ramp's two jumps take its place.
    count = len(clear.members)
    rows, members, apart = [], [], []
    for k, m in enumerate(clear.members):
        if k in lone:
            apart.append(len(rows))
            rows += [count + int(m[0]), count + int(m[1])]
            members += [m[:1], m[1:]]
        else:
            rows.append(k)
            members.append(m)
    events = Jumps(*(np.concatenate(x) for x in zip(clear.events, jumps.clear, strict=True))).take(rows)
    groups, unpaired = _paired_groups(ChainJumps(events, weak.events, jumps.tolerance), max_len, floor)
    ends = {g.rows[-1]: g for g in groups}
    starts = {g.rows[0]: g for g in groups}
    for a in apart:
        if a not in ends or a + 1 not in starts or ends[a] is starts[a + 1]:
            return pairing
    if np.abs(events.sizes[unpaired]).sum() >= np.abs(clear.events.sizes[pairing.unpaired]).sum():
        return pairing
    return Pairing(Ramps(events, members), groups, unpaired)


def _lone_pairs(pairing: Pairing, weak: Ramps, tolerance: float, max_len: int) -> Pairing:
    """The pairing with each two neighbouring pure events of opposite sign that nothing else explains
    given a lone pair's wider closing `_allowance`: paired if the pairing left them alone, and if
    already paired, their confidence weighed against it.

    Both must be pure (LONE_PURITY), with no clear event between them and no other interval over
    either: one error's onset and its return, one of them read with the natural counter-twist of its
    own step beside it (at 30 fps a step holds four times the motion of one at 120 fps). The pairing,
    which weighs every jump against every other, keeps to CLOSE_SHARE.
    """
    events, lone = pairing.clear.events, pairing.unpaired.copy()
    steps, sizes, purity = events.steps.tolist(), events.sizes.tolist(), events.purity.tolist()
    every = steps + weak.events.steps.tolist()
    spans = [(every[g.rows[0]], every[g.rows[-1]]) for g in pairing.groups]

    def alone(a: int, own: int | None = None) -> bool:
        """Whether events a and a + 1 are pure and lie under no interval but group `own`."""
        return min(purity[a], purity[a + 1]) >= LONE_PURITY and not _under(spans, (steps[a], steps[a + 1]), own)

    groups = []
    for g, group in enumerate(pairing.groups):
        a, b = group.rows.tolist() if group.rows.size == 2 else (-1, -1)
        groups.append(group._replace(lone=True) if b == a + 1 < len(steps) and alone(a, g) else group)
    for a in np.flatnonzero(lone[:-1] & lone[1:]).tolist():
        b = a + 1
        if not lone[a] or steps[b] - steps[a] > max_len or sizes[a] * sizes[b] >= 0 or not alone(a):
            continue
        if _closes(sizes[a], sizes[b], tolerance, lone=True):
            groups.append(_Group(np.array([a, b]), _wrap_scalar(sizes[a] + sizes[b]), lone=True))
            lone[a] = lone[b] = False
    return Pairing(pairing.clear, groups, lone)


SLIGHT = 5.0
"""Degrees: an interval whose offset stays under this for longer than SLIGHT_SECONDS is flagged, not
corrected. Over half a second a few degrees of natural counter-twist come and go, and one of them
closes an onset of that size by chance as well as an error's return would; a wrong correction would
turn that whole span, a missed one leaves a few degrees."""

SLIGHT_SECONDS = 0.5

WANDER_SECONDS = 1.0
"""Seconds: a correction longer than this is flagged instead where the counter-twist inside it, once
corrected, moves over a wider range than its offset (`_wandering`)."""

HOLD_SHARE = 0.5
"""A correction whose own offset takes less than this share of a roll flip it spans holds across it
(`_held_across_flips`)."""


class Correction(NamedTuple):
    """One interval to be corrected and the offset it removes: levels[k] from sample starts[k] up to starts[k + 1]."""

    interval: Interval
    levels: list[float]
    starts: list[int]


def _accepted(first: int, last: int, ranges) -> bool:
    """Whether one of the accepted (first, last) sample `ranges` covers at least half of samples
    first..last: the interval the review saw, as found again (a touching neighbour is another one)."""
    return any(2 * (min(last, b) - max(first, a) + 1) >= last - first + 1 for a, b in ranges)


def _offset_of(corrections: list[Correction], samples: int) -> np.ndarray:
    """The offsets of the corrections, added (an interval found in a later pairing pass may lie inside another)."""
    offset = np.zeros(samples)
    for correction in corrections:
        for value, first, end in zip(correction.levels, correction.starts[:-1], correction.starts[1:], strict=True):
            offset[first:end] += value
    return offset


def _left_of(flip: roll_flip.Span, offset: np.ndarray) -> float:
    """Degrees of the flip's turn left once `offset` is removed from the parent."""
    return flip.parent_change - math.degrees(offset[flip.last] - offset[flip.first])


def _level_at(correction: Correction, sample: int) -> float:
    """Radians: the correction's offset at `sample`."""
    k = bisect.bisect_right(correction.starts, sample) - 1
    return correction.levels[k] if 0 <= k < len(correction.levels) else 0.0


def _holds_across(correction: Correction, flip: roll_flip.Span, ramp: int) -> bool:
    """Whether the correction holds its level across the flip: the flip lies more than `ramp` steps inside
    its interval (further than its onset or return may ramp) and its own offset takes less than
    HOLD_SHARE of the flip's turn, give or take a small step inside it."""
    starts = correction.starts
    if not (starts[0] + ramp <= flip.first and flip.last + ramp < starts[-1]):
        return False
    own = math.degrees(_level_at(correction, flip.last) - _level_at(correction, flip.first))
    return abs(own) < HOLD_SHARE * abs(flip.parent_change)


def _wandering(corrections: list[Correction], offset: np.ndarray, signals: Signals, longest: int):
    """(offset, corrections made, intervals held), from the `corrections` and the `offset` they lay: a
    correction that lasts more than `longest` steps is flagged instead ("wandering") where the chain's
    counter-twist inside it, every correction removed, moves over a wider range than its own offset.

    An error holds one level between its onset and its return. Over a second or more, natural
    counter-twist comes and goes (a forearm turning with the elbow bent), and the ends of two
    different motions pair as well as one error's: an offset smaller than what the twist does inside
    it is no level held, and correcting it would turn the whole span. A limb twisting alone moves the
    counter-twist reading by half its common twist, which is no counter-twist: each step's reading
    counts only beyond that.
    """
    long = [k for k, c in enumerate(corrections) if c.starts[-1] - c.starts[0] > longest and not c.interval.accepted]
    if not long:
        return offset, corrections, []
    counter = signals.counter
    own = np.sign(counter) * np.maximum(0.0, np.abs(counter) - 0.5 * np.abs(signals.common))
    level = np.concatenate(([0.0], np.cumsum(own))) - offset
    held = set()
    for k in long:
        inside = level[corrections[k].starts[0] : corrections[k].starts[-1]]
        if math.radians(abs(corrections[k].interval.peak)) < float(inside.max() - inside.min()):
            held.add(k)
    if not held:
        return offset, corrections, []
    made = [c for k, c in enumerate(corrections) if k not in held]
    flagged = [replace(corrections[k].interval, corrected=False, held="wandering") for k in sorted(held)]
    return _offset_of(made, offset.size), made, flagged


def _held_across_flips(corrections: list[Correction], flips: list[roll_flip.Span], samples: int, ramp: int):
    """(offset, corrections made, intervals held): a correction whose offset holds one level across a roll
    flip that the offsets leave standing is flagged instead ("across_flip").

    A flip inside an error's interval would be an error of its own, paired or flagged on its own; an
    interval holding its level across one has paired the ends of two different events (a long pairing
    across a bent elbow, where the roll is plain to see), and correcting it would move the whole span
    and leave the flip as it was.
    """
    offset = _offset_of(corrections, samples)
    if not flips or not corrections:
        return offset, corrections, []
    left = [f for f in flips if not roll_flip.cancels(_left_of(f, offset), f.parent_change)]
    open_to = [(k, c) for k, c in enumerate(corrections) if not c.interval.accepted]
    across = {k for f in left for k, c in open_to if _holds_across(c, f, ramp)}
    if not across:
        return offset, corrections, []
    made = [c for k, c in enumerate(corrections) if k not in across]
    held = [replace(corrections[k].interval, corrected=False, held="across_flip") for k in sorted(across)]
    return _offset_of(made, samples), made, held


def _kinematic_offset(
    jumps: ChainJumps, signals: Signals, limits: Limits, flips: list[roll_flip.Span] = (), accept=()
) -> tuple[np.ndarray, list[Interval]]:
    """Level-shift offsets (radians, (T,)) and intervals from validated, paired counter-twist jumps.

    Jumps on consecutive steps with one sign are one event (an onset or return that
    ramps), paired as one. Inside an interval the offset is the running sum of its
    jumps, step by step through a ramp, with the closing mismatch spread over its
    levels; outside, it is exactly zero, so residuals never accumulate into drift. An
    event with no partner among the clear ones may still find one among the weak steps;
    left unpaired (an offset that does not return within `max_len` samples, or before
    the clip ends), it is flagged with its whole size but not corrected, as is an
    interval whose confidence is below the floor, whose offset is slight for how long it lasts
    (SLIGHT), smaller than the counter-twist's moves inside it (from the chain's `signals`, see
    `_wandering`), or would hold across one of the chain's roll `flips` (`_held_across_flips`);
    unless it overlaps one of the (first, last) sample ranges the user `accept`ed, which corrects any
    paired interval.
    """
    samples = signals.counter.size + 1
    if jumps.clear.steps.size == 0:
        return np.zeros(samples), []
    max_len, floor = limits.max_len, limits.min_confidence
    clear, weak = _ramps(jumps.clear, jumps.tolerance), _ramps(jumps.weak, jumps.tolerance)
    groups, unpaired = _paired_groups(ChainJumps(clear.events, weak.events, jumps.tolerance), max_len, floor)
    pairing = _apart(Pairing(clear, groups, unpaired), jumps, weak, max_len, floor)
    clear, groups, unpaired = _lone_pairs(pairing, weak, jumps.tolerance, max_len)
    # Events index the clear ramps then the weak ones; members index the joined jump lists.
    every = Jumps(*(np.concatenate(pair) for pair in zip(jumps.clear, jumps.weak, strict=True)))
    members = clear.members + [m + jumps.clear.steps.size for m in weak.members]
    # Per event, as plain floats: a group reads only its two ends.
    event_purity = clear.events.purity.tolist() + weak.events.purity.tolist()
    event_slack = clear.events.slack.tolist() + weak.events.slack.tolist()

    intervals, corrections = [], []
    for group in groups:
        rows = np.concatenate([members[r] for r in group.rows.tolist()])
        # A group holds a few jumps: plain floats, no per-call numpy cost.
        run_sizes = every.sizes[rows].tolist()
        starts = (every.steps[rows] + 1).tolist()  # a jump lies between samples step and step + 1
        n = len(rows) - 1
        raw, level = [], 0.0
        for k in range(n):
            level += run_sizes[k]
            raw.append(_wrap_scalar(level))
        levels = [value - group.closing * (k + 1) / (n + 1) for k, value in enumerate(raw)]
        onset, back = int(group.rows[0]), int(group.rows[-1])
        peak = max(levels, key=abs)
        slack = event_slack[onset] + event_slack[back]
        purity = (event_purity[onset], event_purity[back])
        confidence = _confidence(*purity, group.closing, slack, peak, jumps.tolerance, group.lone)
        if len(group.rows) == 2 and _swings(*(every.steps[members[r]] for r in group.rows.tolist())):
            confidence = 0.0
        interval = _interval(starts[0], starts[-1] - 1, peak, confidence)
        if _accepted(interval.first, interval.last, accept):
            corrections.append(Correction(replace(interval, accepted=True), levels, starts))
            continue
        if confidence < floor:
            # Flagged only: the offset as the onset left it, with nothing spread over it.
            intervals.append(_interval(starts[0], starts[-1] - 1, max(raw, key=abs), confidence, "low_confidence"))
            continue
        if abs(peak) < math.radians(SLIGHT) and starts[-1] - starts[0] > limits.slight:
            intervals.append(replace(interval, corrected=False, held="slight"))
            continue
        corrections.append(Correction(interval, levels, starts))
    offset, made, held = _held_across_flips(corrections, flips, samples, limits.ramp)
    offset, made, wandering = _wandering(made, offset, signals, limits.wander)
    intervals += [c.interval for c in made] + held + wandering
    for k in np.flatnonzero(unpaired).tolist():
        steps = jumps.clear.steps[clear.members[k]]
        size, purity = float(clear.events.sizes[k]), float(clear.events.purity[k])
        intervals.append(_interval(steps[0] + 1, steps[-1] + 1, size, 0.5 * purity, "unreturned"))
    intervals.sort(key=lambda iv: (iv.first, iv.last))
    return offset, intervals


def _swings(onset: np.ndarray, back: np.ndarray) -> bool:
    """Whether an onset and its return (their steps) are one swing out and back, not a level shift.

    An error shifts the twist to a level and holds it until the return. A ramp that turns
    straight into a ramp back holds no level: the twist eases out and back as intended
    motion does (a single-step onset next to a single-step return is a one-frame error).
    """
    return (onset.size > 1 or back.size > 1) and int(back[0]) == int(onset[-1]) + 1


def _confidence(
    onset: float, back: float, closing: float, slack: float, peak: float, tolerance: float, lone: bool = False
) -> float:
    """0-1: how sure an interval is an error, from the evidence on both sides of it.

    Both its onset and its return must be counter-twist (their purity: the weaker one
    counts), and the return must bring the offset back: the closing mismatch against what
    `_pair_jumps` allows for this size, squared so that a small mismatch costs little. The
    part of the mismatch that the ends' `slack` explains does not count: a limb twisting
    alone on the onset's or the return's step moves that reading by half its common twist
    (at 30 fps a step holds four times the motion of one at 120 fps).
    """
    allowed = _allowance(peak, tolerance, lone)
    mismatch = max(0.0, abs(closing) - slack)
    return min(onset, back) * max(0.0, 1.0 - (mismatch / allowed) ** 2)


def _interval(first: int, last: int, peak: float, confidence: float, held: str = "") -> Interval:
    """An Interval from engine units: peak in radians, confidence clipped to 0-1, `held` why it is not corrected."""
    confidence = min(max(float(confidence), 0.0), 1.0)
    return Interval(int(first), int(last), math.degrees(peak), confidence, not held, held)


@dataclass(frozen=True)
class Limits:
    """The settings in samples: the threshold per step (radians) and the longest interval."""

    tau: float
    max_len: int
    estimator: str
    min_confidence: float
    window: int
    """Steps on each side of a jump for its local noise (LOCAL_WINDOW)."""
    ramp: int
    """The most steps an onset or return may ramp over (RAMP)."""
    flip: int
    """The most steps a roll flip may span (`roll_flip.FLIP_SECONDS`)."""
    slight: int
    """The most steps an offset under SLIGHT degrees may last and be corrected (SLIGHT_SECONDS)."""
    wander: int
    """The most steps a correction may last whatever the twist inside it does (WANDER_SECONDS)."""


def _checked_settings(settings: RefineSettings, fps: float) -> Limits:
    """The settings checked and converted to samples at `fps`."""
    check_settings(settings)
    if not 0 < fps < np.inf:
        raise ValueError(f"the frame rate must be a positive finite number, not {fps!r}")
    max_len = max(1, int(round(settings.max_interval * fps)))  # noqa: RUF046 (numpy 1.x rounds to a float)
    window = max(8, int(round(LOCAL_WINDOW * fps)))  # noqa: RUF046
    ramp = max(2, math.ceil(RAMP * fps))
    return Limits(
        np.radians(settings.threshold) / fps,
        max_len,
        settings.estimator,
        settings.min_confidence,
        window,
        ramp,
        roll_flip.longest_steps(fps),
        int(round(SLIGHT_SECONDS * fps)),  # noqa: RUF046
        int(round(WANDER_SECONDS * fps)),  # noqa: RUF046
    )


SETTING_LIMITS = {"threshold": (0.0, 1e6), "max_interval": (0.0, 1e6)}
"""Open-below, closed-above ranges of the float settings (°/s, s): one check for every entry point."""


def check_settings(settings: RefineSettings) -> None:
    """Raise ValueError naming the setting that is not a known estimator or a finite number in range."""
    if settings.estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {settings.estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    for name, (low, high) in SETTING_LIMITS.items():
        value = getattr(settings, name)
        if not (isinstance(value, (int, float, np.floating)) and low < value <= high):
            raise ValueError(f"{name} must be a number above {low:g} and at most {high:g}, not {value!r}")
    floor = settings.min_confidence
    if not (isinstance(floor, (int, float, np.floating)) and 0.0 <= floor <= 1.0):
        raise ValueError(f"min_confidence must be a number from 0 to 1, not {floor!r}")


def _normalized(geometries: list[ChainGeometry]) -> list[ChainGeometry]:
    """The geometries with unit vectors and rests: each kind stacked over the chains and normalized
    in one call (the same values as one chain at a time, without a dozen small calls per chain)."""
    for geometry in geometries:
        validate_geometry(geometry)
    axes = Q.normalize_vector(np.array([g.axis for g in geometries], float).reshape(-1, 3))
    rests = Q.normalize(np.array([g.child_rest for g in geometries], float).reshape(-1, 4))
    grandchild = Q.normalize_vector(np.array([g.grandchild_dir for g in geometries], float).reshape(-1, 3))
    held = [r for g in geometries for r in (*g.middle_rest, *g.above_rest)]
    bones = iter(Q.normalize(np.array(held, float).reshape(-1, 4)))
    return [
        ChainGeometry(
            axes[k],
            rests[k],
            grandchild[k],
            tuple(next(bones) for _ in g.middle_rest),
            tuple(next(bones) for _ in g.above_rest),
        )
        for k, g in enumerate(geometries)
    ]


@dataclass
class ChainTrack:
    """One chain's validated input: parent and child rotations, and the carried middle.

    composite is the child's composite local rotation across the middle bones
    (carry ⊗ child, see `carried`), or the child itself when there are none; reading is the
    parent's as the estimators read it, with the bones above it (lift ⊗ parent, see `lifted`).
    """

    parent: np.ndarray
    child: np.ndarray
    geometry: ChainGeometry
    carry: np.ndarray | None = None
    lift: np.ndarray | None = None
    composite: np.ndarray = field(init=False)
    reading: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.composite = self.child if self.carry is None else Q.multiply(self.carry, self.child)
        self.reading = self.parent if self.lift is None else Q.multiply(self.lift, self.parent)


def _paper_intervals(track: ChainTrack, tau: float) -> tuple[np.ndarray, list[Interval]]:
    """Eq. 13 offsets and their runs as intervals, confidence from the evidence ratio."""
    d_parent, d_child = paper_changes(track.reading, track.composite, track.geometry)
    offset, flagged, ratio = _paper_offset(d_parent, d_child, tau)
    intervals = []
    for first, last in _runs(np.abs(offset) > 0.0):
        seg = offset[first : last + 1]
        steps = flagged[max(0, first - 1) : last + 1]
        conf = float(np.mean(ratio[max(0, first - 1) : last + 1][steps])) if steps.any() else 0.0
        intervals.append(_interval(first, last, float(seg[np.argmax(np.abs(seg))]), conf))
    return offset, intervals


def _kept(offset: np.ndarray, intervals: list[Interval], keep) -> tuple[np.ndarray, list[Interval]]:
    """Offsets outside the `keep` (first, last) sample ranges zeroed, their intervals marked uncorrected."""
    mask = np.zeros(offset.size, dtype=bool)
    for first, last in keep:
        mask[max(0, first) : last + 1] = True
    intervals = [
        iv if not iv.corrected or mask[iv.first : iv.last + 1].any() else replace(iv, corrected=False, held="kept")
        for iv in intervals
    ]
    return np.where(mask, offset, 0.0), intervals


def _refine(
    track: ChainTrack,
    limits: Limits,
    keep=None,
    signals: Signals | None = None,
    jumps: ChainJumps | None = None,
    accept=(),
) -> ChainResult:
    """refine_chain on validated input; `signals` and `jumps` are this chain's precomputed kinematic signals
    and `_find_jumps`, if any."""
    samples = track.parent.shape[0]
    if samples < 3:
        return ChainResult(track.parent, track.child, np.zeros(samples), [])
    if limits.estimator == "paper":
        offset, intervals = _paper_intervals(track, limits.tau)
    else:
        if signals is None or jumps is None:
            signals = Signals(*kinematic_changes(track.reading, track.composite, track.geometry))
            jumps = _find_jumps(signals, limits)[0]
        flips = [] if track.carry is None else _roll_flips(track, limits.flip)
        offset, intervals = _kinematic_offset(jumps, signals, limits, flips, accept)
        intervals = _with_roll_flips(intervals, flips)
    if not intervals:  # nothing flagged, so the offset is zero: the rotations come back as they are
        return ChainResult(track.parent, track.child, offset, [])
    if keep is not None:
        offset, intervals = _kept(offset, intervals, keep)
    new_parent, new_child = add_twist(track.parent, track.child, track.geometry, -offset, carry=track.carry)
    return ChainResult(new_parent, new_child, np.degrees(offset), intervals)


def child_series(track: ChainTrack, samples=slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """At `samples`: the child's twist about the chain axis, across the middle bones for a chain
    across a hinge, and the middle bones' bend (zero for a direct chain), radians."""
    composite = track.composite[samples]
    twist = Q.twist_angle(composite, track.geometry.axis_in_child)
    bend = np.zeros(composite.shape[:-1]) if track.carry is None else Q.rotation_angle(track.carry[samples])
    return twist, bend


def _roll_flips(track: ChainTrack, longest: int) -> list[roll_flip.Span]:
    """The roll flips (`roll_flip`) of a chain across a hinge."""

    def readings(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        child, bend = child_series(track, samples)
        return np.degrees(child), np.degrees(bend)

    return roll_flip.find(np.degrees(Q.twist_angle(track.reading, track.geometry.axis)), readings, longest)


def _with_roll_flips(intervals: list[Interval], flips: list[roll_flip.Span]) -> list[Interval]:
    """`intervals` and, flagged for review, each roll flip none of them overlaps, with the parent's turn
    as its offset and, as its confidence, the share of the turn the child cancels."""
    listed = [
        _interval(
            f.first + 1,
            f.last,
            math.radians(f.parent_change),
            1.0 - abs(f.parent_change + f.child_change) / abs(f.parent_change),
            "roll_flip",
        )
        for f in flips
        if not any(iv.first <= f.last and iv.last >= f.first for iv in intervals)
    ]
    return sorted(intervals + listed, key=lambda iv: (iv.first, iv.last)) if listed else intervals


def refine_chain(
    parent: np.ndarray,
    child: np.ndarray,
    geometry: ChainGeometry,
    *,
    fps: float,
    settings: RefineSettings = RefineSettings(),
    keep: list[tuple[int, int]] | None = None,
    middle: Sequence[np.ndarray] = (),
    above: Sequence[np.ndarray] = (),
    accept: Sequence[tuple[int, int]] = (),
) -> ChainResult:
    """Detect twist errors on one chain and remove them from the parent.

    parent, child: (T, 4) local rotations; middle: those of the bones between them, for a
    chain across a hinge; above: those of the bones above the parent in its split segment. fps
    converts the threshold (°/s) and the longest interval (s) to samples. keep: if given, only
    offsets inside these (first, last) sample ranges are removed; other intervals are reported
    uncorrected. accept: (first, last) sample ranges the user accepted in the review: a paired
    interval overlapping one is corrected even where a rule would hold it for review (see
    `refine_chains`).
    """
    names = tuple(f"middle{k}" for k in range(len(middle)))
    uppers = tuple(f"above{k}" for k in range(len(above)))
    chain = Chain("parent", "child", middle=names, above=uppers)
    _, results = refine_chains(
        {
            "parent": parent,
            "child": child,
            **dict(zip(names, middle, strict=True)),
            **dict(zip(uppers, above, strict=True)),
        },
        [chain],
        {chain: geometry},
        fps=fps,
        settings=settings,
        keep=None if keep is None else {chain: keep},
        accept={chain: accept},
    )
    return results[chain]


HINGE_TWIST = np.radians(1.0)
"""A middle bone is a hinge in a clip when its twist about the chain axis is below this: at the
median for a chain set by hand, on every sample for the automatic choice (`chain_forms`)."""


def hinge_problem(
    chain: Chain, geometry: ChainGeometry, rotations: Mapping[str, np.ndarray], *, anywhere: bool = False
) -> str:
    """Why `chain`'s middle bones are not hinges in these rotations, or "" when they are (or it has none).

    A middle bone that twists about the chain axis can take the counter-twist itself, and
    the chain's twist would be read across a joint that is not carried along. By default the
    median is used so that errors, which last a small part of a clip, do not change the answer
    for a chain the user set. `anywhere` asks whether the bone twists on any sample: an error
    turned back in the middle bone itself is then the direct chain's, which the chain across
    the hinge would otherwise read as its own and hand to the bone below.
    """
    for name, rest in zip(chain.middle, geometry.middle_rest, strict=True):
        axis = Q.rotate(Q.conjugate(rest), geometry.axis)
        twists = np.abs(Q.twist_angle(rotations[name], axis))
        peak = float(twists.max(initial=0.0))
        if peak < HINGE_TWIST:  # so is the median: no need to find it
            continue
        twist, how = (peak, "up to") if anywhere else (float(_median(twists)), "median")
        if twist >= HINGE_TWIST:
            return f'"{name}" twists about the chain axis ({how} {np.degrees(twist):.1f}°), so it is not a hinge here'
    return ""


def _validated(rotations, chains, geometries) -> tuple[dict[str, np.ndarray], dict[Chain, ChainGeometry]]:
    """The rotations with every chain bone checked and unit, and the normalized geometries."""
    current = dict(rotations)
    bones = {b for chain in chains for b in chain.reads}
    for bone in bones:
        current[bone] = _validate_rotations(bone, current[bone])
    if len({current[b].shape for b in bones}) > 1:
        raise ValueError("every bone must have the same number of samples")
    geoms = dict(zip(chains, _normalized([geometries[chain] for chain in chains]), strict=True))
    for chain in chains:
        if len(chain.middle) != len(geoms[chain].middle_rest):
            raise ValueError(
                f"chain {chain.parent} > {chain.child} has {len(chain.middle)} middle bone(s) but its geometry "
                f"{len(geoms[chain].middle_rest)}"
            )
        if len(chain.above) != len(geoms[chain].above_rest):
            raise ValueError(
                f"chain {chain.parent} > {chain.child} has {len(chain.above)} bone(s) above its parent but its "
                f"geometry {len(geoms[chain].above_rest)}"
            )
    return current, geoms


def chain_track(current: Mapping[str, np.ndarray], chain: Chain, geometry: ChainGeometry) -> ChainTrack:
    """The chain's rotations as both estimators read them, from (T, 4) rotations by bone name."""
    return ChainTrack(
        current[chain.parent],
        current[chain.child],
        geometry,
        carried(geometry, [current[m] for m in chain.middle]),
        lifted(geometry, [current[a] for a in chain.above]),
    )


def _block_jumps(tracks: list[ChainTrack], limits: Limits) -> tuple[list[Signals], list[ChainJumps]]:
    """Kinematic signals and jumps of every chain, in vectorized passes over blocks of chains."""
    signals: list[Signals] = []
    found: list[ChainJumps] = []
    samples = tracks[0].parent.shape[0]
    per_block = max(1, BLOCK_SAMPLES // samples)
    for start in range(0, len(tracks), per_block):
        block = tracks[start : start + per_block]
        stacked = ChainGeometry(
            np.stack([t.geometry.axis for t in block])[:, None, :], np.stack([t.geometry.child_rest for t in block])
        )
        # Stored (C, 4, T) and viewed as (C, T, 4): each component is contiguous along
        # the frames, as kinematic_changes wants it, with no second copy.
        parents = np.moveaxis(np.array([t.reading.T for t in block]), 1, -1)
        children = np.moveaxis(np.array([t.composite.T for t in block]), 1, -1)
        block_signals = Signals(*kinematic_changes(parents, children, stacked))
        signals += [Signals(*s) for s in zip(*block_signals, strict=True)]
        found += _find_jumps(block_signals, limits)
    return signals, found


def _patched_jumps(signals: Signals, track: ChainTrack, frames: np.ndarray, limits: Limits) -> ChainJumps:
    """This chain's jumps after earlier chains changed its bones on `frames`.

    Only the steps next to the changed frames are computed again."""
    steps = np.flatnonzero(frames[:-1] | frames[1:])
    pairs = np.stack((steps, steps + 1), axis=1)
    patch = kinematic_changes(track.reading[pairs], track.composite[pairs], track.geometry)
    for signal, values in zip(signals, patch, strict=True):
        signal[steps] = values[:, 0]
    return _find_jumps(signals, limits)[0]


def refine_chains(rotations, chains, geometries, *, fps, settings=RefineSettings(), keep=None, accept=None):
    """Refine several chains of one skeleton in order (root-first), each seeing the last's output.

    rotations: bone name -> (T, 4), for every bone of every chain (middle bones too).
    geometries: Chain -> ChainGeometry. keep: optional Chain -> list of (first, last)
    sample ranges. accept: optional Chain -> (first, last) sample ranges the user accepted in the
    review: an interval with an onset and a return that overlaps one is corrected even where the
    kinematic estimator would hold it for review (below the confidence floor, slight and long, its
    level not held, across a roll flip); an unreturned jump or a roll flip nothing pairs has no
    return to bound its offset and stays flagged. Returns (new rotations, Chain -> ChainResult). A
    chain across a hinge whose middle bones twist in this clip is left alone, its result saying why.

    The kinematic signals and jumps are found in vectorized passes over blocks of chains; where
    an earlier chain's correction changed a chain's bones, only the steps next to the
    changed frames are computed again.
    """
    limits = _checked_settings(settings, fps)
    current, geoms = _validated(rotations, chains, geometries)
    samples = current[chains[0].parent].shape[0] if chains else 0
    skipped = {chain: hinge_problem(chain, geoms[chain], current) for chain in chains}
    active = [chain for chain in chains if not skipped[chain]]

    tracks = [chain_track(current, c, geoms[c]) for c in active]
    signals = batch = None
    if limits.estimator == "kinematic" and active and samples >= 3:
        signals, batch = _block_jumps(tracks, limits)
    index = {chain: k for k, chain in enumerate(active)}

    moved: dict[str, np.ndarray] = {}  # bone -> frames an earlier chain's correction changed
    results = {}
    for chain in chains:
        if skipped[chain]:
            results[chain] = ChainResult(
                current[chain.parent], current[chain.child], np.zeros(samples), [], skipped[chain]
            )
            continue
        k = index[chain]
        hit = [moved[b] for b in chain.reads if b in moved]
        # An earlier chain's correction changed this one's bones: its input is read again.
        track = chain_track(current, chain, geoms[chain]) if hit else tracks[k]
        jumps = None
        if batch is not None:
            jumps = _patched_jumps(signals[k], track, np.logical_or.reduce(hit), limits) if hit else batch[k]
        kept = None if keep is None else keep.get(chain, [])
        accepted = () if accept is None else accept.get(chain, ())
        result = _refine(track, limits, kept, None if batch is None else signals[k], jumps, accepted)
        # Nothing flagged, nothing changed: no mask to make.
        if result.intervals and (changed := result.offset != 0.0).any():
            for bone in (chain.parent, chain.child):
                moved[bone] = moved[bone] | changed if bone in moved else changed
        current[chain.parent] = result.parent
        current[chain.child] = result.child
        results[chain] = result
    return current, results
