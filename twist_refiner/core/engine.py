# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect and remove axial twist errors on parent-child joint chains.

Inputs are per-sample local rotations as (T, 4) unit quaternions (w, x, y, z), each
relative to the bone's rest orientation in the bone's own frame, plus each chain's rest
geometry. `refine_chains` handles a skeleton's chains together, `refine_chain` one.
Nothing here knows about Blender or file formats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import quaternion as Q
from .chains import Chain

ESTIMATORS = ("kinematic", "paper")
"""`kinematic`: the default, exact child twist from the whole child rotation, with
level-shift validation. `paper`: the published azimuth estimator and Eq. 13 accumulation."""

DEFAULT_THRESHOLD = 120.0
"""Degrees per second of counter-rotation; 1° between frames at 120 fps, 4° at 30 fps."""

DEFAULT_MAX_INTERVAL = 2.0
"""Seconds: a twist offset that does not return within this is not corrected."""


@dataclass(frozen=True)
class ChainGeometry:
    """Rest geometry of a parent-child(-grandchild) chain.

    axis: unit twist axis in the parent's rest frame (direction to the child's head).
    child_rest: quaternion of the child's rest orientation in the parent's rest frame.
    grandchild_dir: unit child-to-grandchild vector in the child's frame (used by the
        `paper` estimator only).
    """

    axis: np.ndarray
    child_rest: np.ndarray = field(default_factory=lambda: Q.identity())
    grandchild_dir: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))

    @property
    def axis_in_child(self) -> np.ndarray:
        """The twist axis expressed in the child's own frame."""
        return Q.rotate(Q.conjugate(self.child_rest), self.axis)


@dataclass(frozen=True)
class RefineSettings:
    """What the user chooses: threshold (°/s), estimator, longest interval (s)."""

    threshold: float = DEFAULT_THRESHOLD
    estimator: str = "kinematic"
    max_interval: float = DEFAULT_MAX_INTERVAL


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


@dataclass
class ChainResult:
    """Corrected rotations, the per-sample offset removed (degrees) and the intervals."""

    parent: np.ndarray
    child: np.ndarray
    offset: np.ndarray
    intervals: list[Interval]


def add_twist(parent: np.ndarray, child: np.ndarray, geometry: ChainGeometry, offset: np.ndarray):
    """Twist the parent by `offset` (radians, per sample) about the chain axis, compensating the child.

    q'_P = q_P ⊗ rot(a, δ) and q'_C = rot(Rrel⁻¹·a, −δ) ⊗ q_C (Eq. 14-15), so the child's
    global orientation is unchanged. Samples whose offset is exactly 0 are returned bit
    for bit; with no offset at all, the inputs themselves are returned, not copies. The
    same function injects synthetic errors and removes detected ones.
    """
    offset = np.asarray(offset, dtype=float)
    rows = np.flatnonzero(offset != 0.0)
    if not rows.size:
        return np.asarray(parent, dtype=float), np.asarray(child, dtype=float)
    new_parent = np.array(parent, dtype=float, copy=True)
    new_child = np.array(child, dtype=float, copy=True)
    turn = Q.from_axis_angle(geometry.axis, offset[rows])
    counter = Q.from_axis_angle(geometry.axis_in_child, -offset[rows])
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
    if not np.all(np.isfinite(q)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
        raise ValueError(f"{name} rotations contain NaN or infinite values (first at sample {bad})")
    # Rotations read from keys arrive unit already: keep them rather than copy them.
    if np.all(np.abs(np.einsum("ij,ij->i", q, q) - 1.0) < 1e-12):
        return q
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
    ux = -w1 * x0 + x1 * w0 - y1 * z0 + z1 * y0
    uy = -w1 * y0 + x1 * z0 + y1 * w0 - z1 * x0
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


def paper_changes(parent: np.ndarray, child: np.ndarray, geometry: ChainGeometry):
    """Parent twist change (Eq. 2-9) and child azimuth change (Eq. 10-12), radians, (T-1,)."""
    a = Q.normalize_vector(geometry.axis)
    theta_p = Q.twist_angle(parent, a)
    in_parent = Q.multiply(geometry.child_rest, child)
    v = Q.rotate(in_parent, geometry.grandchild_dir)
    e1 = Q.perpendicular(a)
    e2 = np.cross(a, e1)
    v_perp = v - (v @ a)[:, None] * a
    psi = np.arctan2(v_perp @ e2, v_perp @ e1)
    return Q.wrap(np.diff(theta_p)), Q.wrap(np.diff(psi))


def _paper_offset(d_parent: np.ndarray, d_child: np.ndarray, tau: float):
    """Eq. 13: per-step error and its running sum, with the evidence ratio per step."""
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
    return list(zip(starts.tolist(), ends.tolist()))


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

CLOSE_SHARE = 0.25
"""A jump that brings the offset back to within this share of its level closes the interval."""


def _local_baseline(x: np.ndarray) -> np.ndarray:
    """Median of the two steps before and the two after each step, along the last axis."""
    first, last = x[..., :1], x[..., -1:]
    p = np.concatenate((first, first, x, last, last), axis=-1)
    a, b, c, d = p[..., :-4], p[..., 1:-3], p[..., 3:-1], p[..., 4:]
    # The middle two of four values: the larger of the pairs' minima and the smaller of
    # their maxima.
    return 0.5 * (np.maximum(np.minimum(a, b), np.minimum(c, d)) + np.minimum(np.maximum(a, b), np.maximum(c, d)))


def _find_jumps(counter, common, other, tau: float):
    """Steps where a chain counter-twists, with the jump size and its purity.

    A step is a jump when its counter-twist stands out from the neighbouring steps (above
    the threshold and the chain's own noise) and most of what is unusual about the step
    is counter-twist: a whole-pose jump (the T-pose frame, a glitch) changes the common
    twist and the non-twist motion too, which errors never do.

    Signals are (C, S) for C chains (or (S,) for one). Returns, per chain,
    (steps, sizes, purities, tolerance, weak), where weak holds (steps, sizes, purities)
    of steps that are only partly counter-twist: never a jump on their own, but the
    return partner of a jump that has none (see `_weak_partner`).
    """
    counter, common, other = (np.atleast_2d(x) for x in (counter, common, other))
    chains, steps = counter.shape
    # Each signal against the median of its neighbours. Jumps a few steps apart spoil
    # each other's median, so each suspect step (any signal out of line) is measured
    # again below against the nearest steps of the chain that are not suspect.
    signals = (counter, common, other)
    other_rise = other - _local_baseline(other)
    local = [Q.wrap(counter - _local_baseline(counter)), Q.wrap(common - _local_baseline(common)), Q.wrap(other_rise)]
    suspect = (np.abs(local[0]) > tau) | (np.abs(local[1]) > tau) | (other_rise > tau)
    quiet = np.flatnonzero(~suspect)
    rows = np.flatnonzero(suspect)
    if quiet.size and rows.size:
        pos = np.searchsorted(quiet, rows)
        before = quiet[np.clip(pos - 1, 0, quiet.size - 1)]
        after = quiet[np.clip(pos, 0, quiet.size - 1)]
        chain_of = rows // steps
        before_ok = before // steps == chain_of
        after_ok = after // steps == chain_of
        before = np.where(before_ok, before, after)
        after = np.where(after_ok, after, before)
        usable = before_ok | after_ok
        rows, before, after = rows[usable], before[usable], after[usable]

    if quiet.size and rows.size:
        for x, d in zip(signals, local):
            flat_x, flat_d = x.ravel(), d.reshape(-1)
            flat_d[rows] = Q.wrap(flat_x[rows] - 0.5 * (flat_x[before] + flat_x[after]))
    jump, common_step, other_step = local
    # The chain's own noise, measured once the jumps no longer spoil their neighbours.
    noise = 1.4826 * np.median(np.abs(jump), axis=1)
    tolerance = np.maximum(tau, NOISE_FACTOR * noise)
    unusual = 0.5 * np.abs(common_step) + np.maximum(0.0, other_step)
    purity = np.abs(jump) / (np.abs(jump) + unusual + 1e-12)
    large = np.abs(jump) > tolerance[:, None]
    found = large & (purity > PURITY)
    weak = large & (purity > PARTNER_PURITY) & ~found
    out = []
    for k in range(chains):
        at, maybe = np.flatnonzero(found[k]), np.flatnonzero(weak[k])
        out.append((at, jump[k, at], purity[k, at], float(tolerance[k]), (maybe, jump[k, maybe], purity[k, maybe])))
    return out


def _wrap_scalar(angle: float) -> float:
    """Q.wrap for one Python float, without numpy's per-call cost."""
    return angle - math.tau * math.ceil((angle - math.pi) / math.tau)


def _pair_jumps(steps, sizes, tolerance: float, max_len: int):
    """Group jumps into intervals whose offset returns to zero: the best-closing grouping.

    A run of consecutive jumps forms an interval when its running sum (the offset) comes
    back to within max(tolerance, CLOSE_SHARE x the level before the last jump) of zero
    within `max_len` samples. Runs are chosen by dynamic programming to maximise the
    jumps explained, each counting from 1 (exact return) down to 0.5 (at the limit) by
    how well its run closes: a jump whose partner was
    missed (say, hidden in a whole-pose glitch) stays unexplained instead of borrowing the
    next interval's onset. Returns a list of (first_jump, last_jump, residual) index runs.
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
            allowed = max(tolerance, CLOSE_SHARE * abs(before))
            if abs(closing) >= allowed or abs(before) < tolerance:
                continue
            score = best[a] + (last - a + 1) * (1.0 - 0.5 * abs(closing) / allowed)
            if score > best[i]:
                best[i], choice[i] = score, (a, closing)
    runs = []
    i = n
    while i > 0:
        if choice[i] is None:
            i -= 1
            continue
        a, closing = choice[i]
        runs.append((a, i - 1, closing))
        i = a
    return runs[::-1]


def _split_at_returns(a: int, b: int, sizes: np.ndarray, tolerance: float):
    """The run of jumps a..b cut wherever its offset comes back near zero.

    Two intervals a few frames apart may be paired as one run; cut, each is reviewed on
    its own and the frames between them keep exactly their values. Yields
    (first_jump, last_jump, closing offset) with at least two jumps each.
    """
    start, level = a, 0.0
    for k in range(a, b + 1):
        previous, level = level, _wrap_scalar(level + sizes[k])
        returned = abs(level) < max(tolerance, CLOSE_SHARE * abs(previous))
        if k == b or (k > start and k <= b - 2 and returned):
            yield start, k, level
            start, level = k + 1, 0.0


def _weak_partner(k, steps, sizes, weak, spans, taken, tolerance: float, max_len: int) -> int | None:
    """The weak step that best returns unpaired jump k, or None.

    It must be within `max_len` samples, with no other jump between them and outside
    every interval already found, and its size must cancel jump k's as a closing jump's
    would (within max(tolerance, CLOSE_SHARE x |size|)).
    """
    weak_steps, weak_sizes, _ = weak
    step, size = steps[k], sizes[k]
    best, best_gap = None, max(tolerance, CLOSE_SHARE * abs(size))
    for r in np.flatnonzero((np.abs(weak_steps - step) <= max_len) & ~taken).tolist():
        lo, hi = sorted((step, weak_steps[r]))
        if np.any((steps > lo) & (steps < hi)) or any(a <= lo <= b or a <= hi <= b for a, b in spans):
            continue
        gap = abs(_wrap_scalar(size + weak_sizes[r]))
        if gap < best_gap:
            best, best_gap = r, gap
    return best


def _kinematic_offset(jumps, samples: int, max_len: int):
    """Level-shift offsets from validated, paired counter-twist jumps (from `_find_jumps`).

    Inside an interval the offset is the running sum of its jumps, with the closing
    mismatch spread over its levels; outside, it is exactly zero, so residuals never
    accumulate into drift. A jump with no partner among the clear jumps may still find
    one among the weak steps; left unpaired (an offset that does not return within
    `max_len` samples, or before the clip ends), it is flagged but not corrected.
    Returns offset (T,) and (first, last, peak, confidence, corrected) per interval.
    """
    offset = np.zeros(samples)
    steps, sizes, purity, tolerance, weak = jumps
    if steps.size == 0:
        return offset, []
    runs = [
        (np.arange(sub[0], sub[1] + 1), sub[2])
        for run in _pair_jumps(steps, sizes, tolerance, max_len)
        for sub in _split_at_returns(*run[:2], sizes, tolerance)
    ]
    paired = np.zeros(steps.size, dtype=bool)
    for idx, _ in runs:
        paired[idx] = True
    # Second chance: a weak step as the partner of a jump left alone. Weak steps are
    # appended after the clear ones, so a run lists indices into the joined arrays.
    spans = [(steps[idx[0]], steps[idx[-1]]) for idx, _ in runs]
    taken = np.zeros(weak[0].size, dtype=bool)
    for k in np.flatnonzero(~paired).tolist():
        r = _weak_partner(k, steps, sizes, weak, spans, taken, tolerance, max_len)
        if r is not None:
            taken[r] = paired[k] = True
            idx = np.array(sorted((k, steps.size + r), key=lambda i: steps[i] if i < steps.size else weak[0][r]))
            runs.append((idx, _wrap_scalar(sizes[k] + weak[1][r])))
            spans.append(tuple(sorted((steps[k], weak[0][r]))))
    all_steps = np.concatenate((steps, weak[0]))
    all_sizes = np.concatenate((sizes, weak[1]))
    all_purity = np.concatenate((purity, weak[2]))

    records = []
    for idx, closing in runs:
        # A run holds a few jumps: plain floats, no per-call numpy cost.
        run_sizes, run_purity = all_sizes[idx].tolist(), all_purity[idx].tolist()
        starts = (all_steps[idx] + 1).tolist()  # a jump lies between samples step and step + 1
        n = len(idx) - 1
        levels, level = [], 0.0
        for k in range(n):
            level += run_sizes[k]
            levels.append(_wrap_scalar(level) - closing * (k + 1) / (n + 1))
        for value, first, end in zip(levels, starts[:-1], starts[1:]):
            offset[first:end] = value
        allowed = max(tolerance, CLOSE_SHARE * abs(_wrap_scalar(level)))
        quality = 1.0 - abs(closing) / allowed
        peak = max(levels, key=abs)
        records.append((starts[0], starts[-1] - 1, peak, sum(run_purity) / len(run_purity) * quality, True))
    for k in np.flatnonzero(~paired):
        sample = int(steps[k] + 1)
        records.append((sample, sample, float(sizes[k]), 0.5 * float(purity[k]), False))
    records.sort()
    return offset, records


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


def _checked_settings(settings: RefineSettings, fps: float) -> tuple[float, int]:
    """The threshold per sample (radians) and the longest interval in samples."""
    check_settings(settings)
    if not 0 < fps < np.inf:
        raise ValueError(f"the frame rate must be a positive finite number, not {fps!r}")
    return np.radians(settings.threshold) / fps, max(1, round(settings.max_interval * fps))


def _normalized(geometry: ChainGeometry) -> ChainGeometry:
    validate_geometry(geometry)
    return ChainGeometry(
        Q.normalize_vector(np.asarray(geometry.axis, float)),
        Q.normalize(np.asarray(geometry.child_rest, float)),
        Q.normalize_vector(np.asarray(geometry.grandchild_dir, float)),
    )


def _refine(parent, child, geometry, tau, max_len, estimator, keep, jumps=None) -> ChainResult:
    """refine_chain on validated input; `jumps` are this chain's precomputed `_find_jumps`, if any."""
    samples = parent.shape[0]
    if samples < 3:
        return ChainResult(parent, child, np.zeros(samples), [])
    if estimator == "paper":
        d_parent, d_child = paper_changes(parent, child, geometry)
        offset, flagged, ratio = _paper_offset(d_parent, d_child, tau)
        records = []
        for first, last in _runs(np.abs(offset) > 0.0):
            seg = offset[first : last + 1]
            steps = flagged[max(0, first - 1) : last + 1]
            conf = float(np.mean(ratio[max(0, first - 1) : last + 1][steps])) if steps.any() else 0.0
            records.append((first, last, float(seg[np.argmax(np.abs(seg))]), conf, True))
    else:
        if jumps is None:
            jumps = _find_jumps(*kinematic_changes(parent, child, geometry), tau)[0]
        offset, records = _kinematic_offset(jumps, samples, max_len)

    if keep is not None:
        mask = np.zeros(samples, dtype=bool)
        for first, last in keep:
            mask[max(0, first) : last + 1] = True
        offset = np.where(mask, offset, 0.0)
        records = [(f, l, p, c, ok and bool(mask[f : l + 1].any())) for f, l, p, c, ok in records]

    intervals = [
        Interval(int(f), int(l), float(np.degrees(p)), float(np.clip(c, 0.0, 1.0)), bool(ok))
        for f, l, p, c, ok in records
    ]
    new_parent, new_child = add_twist(parent, child, geometry, -offset)
    return ChainResult(new_parent, new_child, np.degrees(offset), intervals)


def refine_chain(
    parent: np.ndarray,
    child: np.ndarray,
    geometry: ChainGeometry,
    *,
    fps: float,
    settings: RefineSettings = RefineSettings(),
    keep: list[tuple[int, int]] | None = None,
) -> ChainResult:
    """Detect twist errors on one chain and remove them from the parent.

    parent, child: (T, 4) local rotations. fps converts the threshold (°/s) and the
    longest interval (s) to samples. keep: if given, only offsets inside these
    (first, last) sample ranges are removed; other intervals are reported uncorrected.
    """
    chain = Chain("parent", "child")
    _, results = refine_chains(
        {"parent": parent, "child": child},
        [chain],
        {chain: geometry},
        fps=fps,
        settings=settings,
        keep=None if keep is None else {chain: keep},
    )
    return results[chain]


def refine_chains(rotations, chains, geometries, *, fps, settings=RefineSettings(), keep=None):
    """Refine several chains of one skeleton in order (root-first), each seeing the last's output.

    rotations: bone name -> (T, 4). geometries: Chain -> ChainGeometry. keep: optional
    Chain -> list of (first, last) sample ranges. Returns (new rotations, Chain -> ChainResult).

    The kinematic signals and jumps are found in vectorized passes over blocks of chains; where
    an earlier chain's correction changed a chain's bones, only the steps next to the
    changed frames are computed again.
    """
    tau, max_len = _checked_settings(settings, fps)
    current = dict(rotations)
    bones = {b for chain in chains for b in (chain.parent, chain.child)}
    for bone in bones:
        current[bone] = _validate_rotations(bone, current[bone])
    if len({current[b].shape for b in bones}) > 1:
        raise ValueError("every bone must have the same number of samples")
    geoms = {chain: _normalized(geometries[chain]) for chain in chains}

    signals = batch = None
    samples = current[chains[0].parent].shape[0] if chains else 0
    if settings.estimator == "kinematic" and chains and samples >= 3:
        signals, batch = [], []
        per_block = max(1, BLOCK_SAMPLES // samples)
        for start in range(0, len(chains), per_block):
            block = chains[start : start + per_block]
            stacked = ChainGeometry(
                np.stack([geoms[c].axis for c in block])[:, None, :], np.stack([geoms[c].child_rest for c in block])
            )
            # Stored (C, 4, T) and viewed as (C, T, 4): each component is contiguous along
            # the frames, as kinematic_changes wants it, with no second copy.
            parents = np.moveaxis(np.array([current[c.parent].T for c in block]), 1, -1)
            children = np.moveaxis(np.array([current[c.child].T for c in block]), 1, -1)
            block_signals = kinematic_changes(parents, children, stacked)
            signals += zip(*block_signals)
            batch += _find_jumps(*block_signals, tau)

    moved: dict[str, np.ndarray] = {}  # bone -> frames an earlier chain's correction changed
    results = {}
    for k, chain in enumerate(chains):
        jumps = None
        if batch is not None:
            hit = [moved[b] for b in (chain.parent, chain.child) if b in moved]
            if hit:
                # Bring this chain's signals up to date on the steps next to changed frames only.
                frames = np.logical_or.reduce(hit)
                steps = np.flatnonzero(frames[:-1] | frames[1:])
                pairs = np.stack((steps, steps + 1), axis=1)
                patch = kinematic_changes(current[chain.parent][pairs], current[chain.child][pairs], geoms[chain])
                for signal, values in zip(signals[k], patch):
                    signal[steps] = values[:, 0]
                jumps = _find_jumps(*signals[k], tau)[0]
            else:
                jumps = batch[k]
        result = _refine(
            current[chain.parent],
            current[chain.child],
            geoms[chain],
            tau,
            max_len,
            settings.estimator,
            None if keep is None else keep.get(chain, []),
            jumps,
        )
        changed = result.offset != 0.0
        if changed.any():
            for bone in (chain.parent, chain.child):
                moved[bone] = moved[bone] | changed if bone in moved else changed
        current[chain.parent] = result.parent
        current[chain.child] = result.child
        results[chain] = result
    return current, results
