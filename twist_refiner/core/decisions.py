# SPDX-License-Identifier: GPL-3.0-or-later
"""The review's decisions, in frames, turned into the engine's sample ranges.

An animator accepts or ignores rows in the panel; a pipeline gives the same decisions to the
batch and the console command in a review file (`pipeline.review_file`). Both reach the engine here:
an ignored range is left out of `keep`, an accepted one goes to `accept` (`engine.refine_chains`),
and the rows read back from the kept samples (`refine_bvh.frame_intervals`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .chains import Chain

FrameRanges = list[tuple[int, int]]


@dataclass(frozen=True)
class Decisions:
    """Per chain parent bone, the frame ranges (inclusive) a review accepted and ignored."""

    accept: dict[str, FrameRanges] = field(default_factory=dict)
    ignore: dict[str, FrameRanges] = field(default_factory=dict)


def _sample_ranges(timeline: np.ndarray, frame_ranges: FrameRanges) -> list[tuple[int, int]]:
    """Frame ranges -> inclusive sample index ranges on `timeline` (each sample's frame)."""
    out = []
    for start, end in frame_ranges:
        first = int(np.searchsorted(timeline, start - 0.5))
        last = int(np.searchsorted(timeline, end + 0.5)) - 1
        if last >= first:
            out.append((first, last))
    return out


def _complement(samples: int, ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The sample ranges of 0..samples-1 not covered by `ranges` (inclusive pairs)."""
    out, start = [], 0
    for first, last in sorted(ranges):
        if first > start:
            out.append((start, first - 1))
        start = max(start, last + 1)
    if start < samples:
        out.append((start, samples - 1))
    return out


class EngineRanges(NamedTuple):
    """What `engine.refine_chains` takes of a review: `keep` and `accept`, chain -> sample ranges (None: none)."""

    keep: dict[Chain, list[tuple[int, int]]] | None
    accept: dict[Chain, list[tuple[int, int]]] | None


def engine_ranges(
    chains: list[Chain],
    timeline: np.ndarray,
    ignored: Callable[[Chain], FrameRanges],
    accepted: Callable[[Chain], FrameRanges],
) -> EngineRanges:
    """A chain's ignored and accepted frame ranges (`ignored(chain)`, `accepted(chain)`) on `timeline`: the
    samples the engine may correct (all but the ignored) and those it corrects even where it would hold them."""
    ignore = _per_chain(chains, timeline, ignored)
    keep = None if ignore is None else {c: _complement(len(timeline), r) for c, r in ignore.items()}
    return EngineRanges(keep, _per_chain(chains, timeline, accepted))


def _per_chain(chains: list[Chain], timeline: np.ndarray, frames_of: Callable[[Chain], FrameRanges]):
    """Chain -> the sample ranges of its frame ranges `frames_of(chain)`, or None when no chain has one."""
    ranges = {c: _sample_ranges(timeline, frames_of(c)) for c in chains}
    return ranges if any(ranges.values()) else None


def kept_samples(keep, chains, samples: int) -> dict[Chain, np.ndarray] | None:
    """Per chain, the samples inside the ranges to keep (None: nothing is ignored)."""
    if keep is None:
        return None
    masks = {}
    for chain in chains:
        mask = np.zeros(samples, bool)
        for first, last in keep[chain]:
            mask[first : last + 1] = True
        masks[chain] = mask
    return masks
