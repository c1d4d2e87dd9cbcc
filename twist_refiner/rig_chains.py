# SPDX-License-Identifier: GPL-3.0-or-later
"""The chains of an armature: the stored chain set, or automatic detection until one is stored.

`Armature.twist_refiner_chains` starts empty and not initialized, which means "automatic":
every caller then gets `detect_chains` on the rest skeleton, without anything being written
(the panel calls this from `draw()`, where writing is not allowed). The automatic set holds
both forms of each limb with a hinge; a run keeps the one its action supports
(`refine.automatic_chains`). Resetting or editing the list stores the forms the action
supports, and from then on the stored, enabled chains are used as they are.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import checks, rig
from .core.chains import BoneRecord, Chain, ChainDetection, detect_chains, segment_above


def bone_records(armature: bpy.types.Armature) -> list[BoneRecord]:
    """(name, parent, rest head in armature space) of every bone, heads read in bulk."""
    bones = armature.bones
    heads = np.empty(len(bones) * 3, dtype=np.float64)
    bones.foreach_get("head_local", heads)
    heads = heads.reshape(-1, 3)
    return [(b.name, b.parent.name if b.parent else None, heads[i]) for i, b in enumerate(bones)]


def detect(armature: bpy.types.Armature) -> ChainDetection:
    """Automatic chains of the armature's rest skeleton (nothing is stored)."""
    return detect_chains(bone_records(armature))


def stored_chains(armature: bpy.types.Armature, *, enabled_only: bool = True) -> list[Chain]:
    """The chains kept in the armature's chain set, in list order (= processing order)."""
    return [
        item_chain(armature, item) for item in armature.twist_refiner_chains.chains if item.enabled or not enabled_only
    ]


def item_chain(armature: bpy.types.Armature, item) -> Chain:
    """The Chain of a chain list item."""
    return chain_of(armature, item.parent, item.child, item.grandchild or None, item.form)


def chain_of(armature: bpy.types.Armature, parent: str, child: str, grandchild: str | None, form: str) -> Chain:
    """The Chain of these bones in a form ('DIRECT' | 'HINGE'); across a hinge, the bones between
    parent and child are its middle. A parent that is a split segment's twist bone is read with the
    bones above it, as detection gives it (`chains.segment_above`)."""
    middle = ()
    if form == "HINGE" and parent in armature.bones and child in armature.bones:
        middle = tuple(rig.between(armature, parent, child) or ())
    above = segment_above(rig.parent_of(armature), parent) if parent in armature.bones else ()
    return Chain(parent, child, grandchild, middle, above)


def is_automatic(armature: bpy.types.Armature) -> bool:
    """No chain set is stored: the chains come from detection and each limb's form from the data."""
    return not armature.twist_refiner_chains.initialized


def chains_for_object(obj: bpy.types.Object) -> list[Chain]:
    """The enabled chains of an armature object: stored ones, or the automatic candidates (both
    forms of each limb with a hinge, in processing order) if none are stored.

    Safe in `draw()`: automatic detection is computed, never written.
    """
    if not checks.is_armature(obj):
        return []
    armature = obj.data
    if not is_automatic(armature):
        return stored_chains(armature)
    return detect(armature).with_hinges()


def fill(armature: bpy.types.Armature, chains: list[Chain]) -> None:
    """Store `chains` as the armature's chain set, all enabled, and mark it initialized."""
    chain_set = armature.twist_refiner_chains
    chain_set.chains.clear()
    for chain in chains:
        item = chain_set.chains.add()
        item.parent = chain.parent
        item.child = chain.child
        item.grandchild = chain.grandchild or ""
        item.form = "HINGE" if chain.middle else "DIRECT"
    chain_set.active_index = 0 if chains else -1
    chain_set.initialized = True


def chain_problems(armature: bpy.types.Armature) -> list[str]:
    """Problems of the stored, enabled chains (empty when the set is automatic or sound)."""
    if not armature.twist_refiner_chains.initialized:
        return []
    problems = []
    for item in armature.twist_refiner_chains.chains:
        if item.enabled:
            problem = rig.chain_problem(armature, item.parent, item.child, item.grandchild)
            if problem:
                problems.append(problem)
    return problems
