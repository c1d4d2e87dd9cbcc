# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic level-shift twist errors (the paper's §4.1) and natural-motion augmentation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as Q
from .chains import Chain
from .engine import ChainGeometry, add_twist


@dataclass(frozen=True)
class InjectedError:
    """One injected interval: samples first..last (inclusive) of `chain`'s parent, offset in degrees."""

    chain: Chain
    first: int
    last: int
    offset: float


def chained(a: Chain, b: Chain) -> bool:
    """True when two chains form a continuous chain (one's parent is the other's child)."""
    return a.parent == b.child or b.parent == a.child


def pick_targets(chains: list[Chain], count: int, rng: np.random.Generator) -> list[Chain]:
    """`count` distinct chains, no two of them chained, drawn uniformly."""
    for _ in range(1000):
        picked = [chains[i] for i in rng.choice(len(chains), size=count, replace=False)]
        if not any(chained(a, b) for i, a in enumerate(picked) for b in picked[i + 1 :]):
            return picked
    raise ValueError(f"cannot pick {count} non-chained targets from {len(chains)} chains")


def draw_intervals(
    samples: int, rng: np.random.Generator, count: tuple[int, int], length: tuple[int, int], margin: int
):
    """Non-overlapping (first, last) sample intervals, each inside [margin, samples - margin).

    Consecutive intervals keep at least one clean sample between them, so each has its
    own onset and recovery.
    """
    wanted = int(rng.integers(count[0], count[1] + 1))
    taken = np.zeros(samples, dtype=bool)
    out: list[tuple[int, int]] = []
    for _ in range(wanted * 50):
        if len(out) == wanted:
            break
        n = int(rng.integers(length[0], length[1] + 1))
        hi = samples - margin - n
        if hi <= margin:
            break
        first = int(rng.integers(margin, hi + 1))
        if taken[max(first - 1, 0) : first + n + 1].any():
            continue
        taken[first : first + n] = True
        out.append((first, first + n - 1))
    return sorted(out)


def inject_level_shifts(
    rotations: dict[str, np.ndarray],
    chains: list[Chain],
    geometries: dict[Chain, ChainGeometry],
    rng: np.random.Generator,
    *,
    targets: int = 2,
    intervals: tuple[int, int] = (2, 5),
    length: tuple[int, int] = (1, 20),
    magnitude: tuple[float, float] = (5.0, 180.0),
    margin: int = 2,
) -> tuple[dict[str, np.ndarray], list[InjectedError]]:
    """Add constant twist offsets to the parents of `targets` chains, compensating the children.

    On a chain across a hinge the middle bones keep their local rotations and the child
    is counter-rotated through them (the hinge-crossing protocol). Each target gets
    `intervals` intervals of `length` samples with an offset of random sign and magnitude
    in `magnitude` degrees. `margin` samples at each end stay clean (CMU clips start with
    a T-pose frame). Returns the corrupted rotations and the errors.
    """
    out = dict(rotations)
    errors: list[InjectedError] = []
    samples = next(iter(rotations.values())).shape[0]
    for chain in pick_targets(chains, targets, rng):
        offsets = np.zeros(samples)
        for first, last in draw_intervals(samples, rng, intervals, length, margin):
            value = float(rng.uniform(*magnitude) * rng.choice((-1.0, 1.0)))
            offsets[first : last + 1] = np.radians(value)
            errors.append(InjectedError(chain, first, last, value))
        middle = [out[m] for m in chain.middle]
        out[chain.parent], out[chain.child] = add_twist(
            out[chain.parent], out[chain.child], geometries[chain], offsets, middle
        )
    return out, errors


def error_masks(errors: list[InjectedError], samples: int) -> dict[str, np.ndarray]:
    """Bone name -> samples where that bone carries an injected error (parent or compensated child)."""
    masks: dict[str, np.ndarray] = {}
    for err in errors:
        for bone in (err.chain.parent, err.chain.child):
            mask = masks.setdefault(bone, np.zeros(samples, dtype=bool))
            mask[err.first : err.last + 1] = True
    return masks


def smooth_noise(
    samples: int, fps: float, rng: np.random.Generator, amplitude: float, max_hz: float = 1.5
) -> np.ndarray:
    """A smooth random signal (radians): a few sinusoids below `max_hz`, peak about `amplitude`."""
    t = np.arange(samples) / fps
    signal = np.zeros(samples)
    for _ in range(4):
        f = rng.uniform(0.1, max_hz)
        signal += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return np.radians(amplitude) * signal / 2.5


def add_natural_motion(
    rotations: dict[str, np.ndarray],
    chains: list[Chain],
    child_axes: dict[Chain, np.ndarray],
    fps: float,
    rng: np.random.Generator,
    *,
    twist_amplitude: float = 25.0,
    jitter: float = 0.3,
) -> dict[str, np.ndarray]:
    """Make a hinge-jointed clip look like full 3-DOF solver output.

    Each chain's child gets a smooth natural twist about its own bone axis (`child_axes`,
    in the child's frame, peak about `twist_amplitude` degrees), and every chain bone gets
    white rotation jitter of `jitter` degrees (standard deviation per axis).
    """
    out = dict(rotations)
    samples = next(iter(rotations.values())).shape[0]
    for chain in chains:
        twist = Q.from_axis_angle(child_axes[chain], smooth_noise(samples, fps, rng, twist_amplitude))
        out[chain.child] = Q.multiply(out[chain.child], twist)
    for bone in sorted({b for c in chains for b in (c.parent, c.child)}):
        noise = rng.normal(0.0, np.radians(jitter), size=(samples, 3))
        angle = np.linalg.norm(noise, axis=1)
        out[bone] = Q.multiply(out[bone], Q.from_axis_angle(noise, angle))
    return out
