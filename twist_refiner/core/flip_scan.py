# SPDX-License-Identifier: GPL-3.0-or-later
"""A scan of a BVH file's own rotations for roll flips across the elbow and knee (`roll_flip`).

It reads the file's local rotations, not the engine's chain tracks in the importer's bone
frames, so that `benchmarks/experiment.py` can check what a default run made of each flip: the
engine's pairing of jumps, and its roll-flip pass where that finds nothing.

The reading: in a BVH file every joint frame has the world's axes at rest, so the chain axis is
the middle joint's offset in the parent's frame, the parent's twist is its local rotation's
twist about that axis, and the child's twist across the hinge is the twist of (middle ⊗ child)
about the same axis. The hinge's bend is the middle joint's rotation angle (CMU's rest pose
holds the limbs straight).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import bvh as bvh_io
from . import quaternion as Q
from . import roll_flip
from .chains import Chain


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


def scan_chain(clip: bvh_io.BVH, chain: Chain, name: str = "", start: int = 1, local: Local | None = None):
    """Every roll flip (a list of Flip) on one hinge chain, from sample `start` on (1 leaves out the
    step from the T-pose frame Hahne's CMU release puts first); `local` as for `twist_series`."""
    parent, child, bend = (x[start:] for x in twist_series(clip, chain, local))
    flips = []

    def readings(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return child[samples], bend[samples]

    for first, last, *_ in roll_flip.find(parent, readings, roll_flip.longest_steps(clip.fps)):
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
