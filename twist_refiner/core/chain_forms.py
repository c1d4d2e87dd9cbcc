# SPDX-License-Identifier: GPL-3.0-or-later
"""Which form each limb's automatic chain takes in a clip: across the hinge or direct.

The rig says where a chain across the elbow or knee is possible (`chains.detect_chains`);
only the clip says whether the bone in the middle is a hinge. Where it does not twist about
the chain axis on any frame (CMU's forearm and shin: at most 0.01° over the 98 clips), a
counter-twist of the upper arm can only show in the bone below it, so the limb's chain is the
hinge form, in the place of its direct chain (whose child never twists, so it could find
nothing). Where the middle bone twists, as full 3-DOF joints do or where an error was turned
back in that bone itself, the counter-twist is the direct chain's and the limb stays direct:
across the hinge that error would be read as the hinge chain's and handed to the hand. The
test is the engine's (`engine.hinge_problem`, on every frame), so a chain chosen here is never
one the engine skips.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import engine
from .chains import Chain


@dataclass(frozen=True)
class FormChoice:
    """The chains to refine, in processing order, and a sentence per limb saying which form it took and why."""

    chains: list[Chain]
    notes: list[str] = field(default_factory=list)


def stands_for(hinge: Chain, chain: Chain) -> bool:
    """`chain` is the direct chain of the limb `hinge` crosses: same parent, its child one of the middle bones."""
    return not chain.middle and chain.parent == hinge.parent and chain.child in hinge.middle


def choose_forms(
    candidates: Sequence[Chain],
    geometries: Mapping[Chain, engine.ChainGeometry],
    rotations: Mapping[str, np.ndarray],
) -> FormChoice:
    """Keep, of each limb's two forms among `candidates`, the one this clip's rotations support.

    candidates: direct chains and hinge chains in processing order (`ChainDetection.with_hinges`);
    a hinge chain without geometry or rotations for its bones is left out, its limb staying direct.
    """
    kept_hinges: list[Chain] = []
    notes = []
    # Where a split forearm or shin gives a parent two hinge chains (to the hand, and to the forearm's
    # twist bone), the longer is tried first: a twist bone that never twists cannot hold the counter-twist.
    hinges = sorted((c for c in candidates if c.middle), key=lambda c: -len(c.middle))
    for hinge in hinges:
        if hinge not in geometries or any(b not in rotations for b in hinge.bones):
            continue
        if any(k.parent == hinge.parent for k in kept_hinges):
            continue
        problem = engine.hinge_problem(hinge, geometries[hinge], rotations, anywhere=True)
        if problem:
            shorter = [c.label for c in hinges if c.parent == hinge.parent and len(c.middle) < len(hinge.middle)]
            direct = shorter or [c.label for c in candidates if stands_for(hinge, c)] or [hinge.parent]
            form = "across fewer bones" if shorter else "direct"
            notes.append(f"{', '.join(direct)}: {form}, {problem}")
            continue
        kept_hinges.append(hinge)
        names = ", ".join(f'"{m}"' for m in hinge.middle)
        notes.append(f"{hinge.label}: across the hinge, {names} does not twist about the chain axis")
    chains = [
        c
        for c in candidates
        if (c in kept_hinges if c.middle else not any(stands_for(hinge, c) for hinge in kept_hinges))
    ]
    return FormChoice(chains, notes)
