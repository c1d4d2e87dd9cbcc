# SPDX-License-Identifier: GPL-3.0-or-later
"""Partial corrections: a strength per interval, eased at its edges, applied exactly.

The engine removes the whole offset of every interval. An animator may want less: keep part
of a doubtful interval, or none of an interval whose confidence is too low. The share of the
offset to remove is a weight per sample; the scaled offset goes through the engine's own
correction (`engine.add_twist`), so the child keeps its global orientation exactly whatever
the weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import engine
from .chains import Chain


@dataclass(frozen=True)
class Span:
    """Samples first..last (inclusive) corrected at `strength` (0-1), eased over `ease` samples at each edge."""

    first: int
    last: int
    strength: float
    ease: int = 0


def smoothstep(x: np.ndarray) -> np.ndarray:
    """0 at 0, 1 at 1, with zero slope at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def weights(samples: int, spans: list[Span]) -> np.ndarray:
    """Per sample, the share of the offset to remove: 1 outside the spans.

    Inside a span the weight goes from 1 at its edges to `strength` over `ease` samples, so a
    partial correction adds no jump where the interval begins and ends: the part of the error
    that is kept fades in and out.
    """
    w = np.ones(samples)
    for span in spans:
        first, last = max(0, span.first), min(samples - 1, span.last)
        if last < first:
            continue
        index = np.arange(first, last + 1)
        to_edge = np.minimum(index - span.first, span.last - index) + 1.0
        ramp = smoothstep(to_edge / (span.ease + 1.0)) if span.ease > 0 else np.ones(len(index))
        w[first : last + 1] = 1.0 - (1.0 - float(span.strength)) * ramp
    return w


def apply(
    rotations: dict[str, np.ndarray],
    chains: list[Chain],
    geometries: dict[Chain, engine.ChainGeometry],
    offsets: dict[Chain, np.ndarray],
    chain_weights: dict[Chain, np.ndarray],
) -> dict[str, np.ndarray]:
    """The rotations with each chain's offset (degrees per sample) removed at its weights.

    Chains go in order, each on the last one's output, as `engine.refine_chains` does; a
    chain without weights has its whole offset removed.
    """
    current = dict(rotations)
    for chain in chains:
        offset = np.radians(np.asarray(offsets[chain], dtype=float))
        weight = chain_weights.get(chain)
        if weight is not None:
            offset = offset * weight
        middle = [current[m] for m in chain.middle]  # a hinge chain's carried bones, never changed
        current[chain.parent], current[chain.child] = engine.add_twist(
            current[chain.parent], current[chain.child], geometries[chain], -offset, middle
        )
    return current
