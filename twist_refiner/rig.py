# SPDX-License-Identifier: GPL-3.0-or-later
"""Chain rest geometry from an armature's bones: `matrix_local` and the bone heads, given to
`core.rest.chain_geometry` (the frames pose rotations live in are explained there).
"""

from __future__ import annotations

import bpy
import numpy as np

from .core import chains as core_chains
from .core import rest
from .core.chains import Chain, ParentOf
from .core.engine import ChainGeometry
from .errors import TwistError


class RigError(TwistError):
    """The armature cannot provide the geometry a chain needs."""


def _rotation(bone: bpy.types.Bone) -> np.ndarray:
    """The rest rotation of a bone in armature space (matrix_local is rigid)."""
    # np.array(Matrix) is float32 on 5.0 and float64 on 4.x: pin float64.
    return np.array(bone.matrix_local, dtype=float)[:3, :3]


def parent_of(armature: bpy.types.Armature) -> ParentOf:
    """The armature's parent links, as `core.chains` reads a rig."""
    bones = armature.bones

    def up(name: str) -> str | None:
        parent = bones[name].parent
        return parent.name if parent is not None else None

    return up


def chain_problem(armature: bpy.types.Armature, parent: str, child: str, grandchild: str = "") -> str | None:
    """Why a chain of these bones cannot be refined on this armature, or None when it can."""
    return _problem(armature, Chain(parent, child, grandchild or None))


def _problem(armature: bpy.types.Armature, chain: Chain) -> str | None:
    return core_chains.chain_problem(armature.bones, parent_of(armature), chain, f'Armature "{armature.name}"')


def between(armature: bpy.types.Armature, parent: str, child: str) -> tuple[str, ...] | None:
    """The bones strictly between `parent` and `child` (a hinge, twist helpers), root-first;
    None when `child` is not below `parent`."""
    return core_chains.bones_between(parent_of(armature), parent, child)


def chain_geometry(armature: bpy.types.Armature, chain: Chain) -> ChainGeometry:
    """The rest geometry of `chain` on `armature`; raises RigError with a clear message.

    The child's rest orientation is taken relative to the parent across any bones in
    between. A direct chain's compensation is exact only while those bones do not rotate;
    a chain across a hinge names them as its middle bones, whose rest orientations (in the
    parent's frame) let the engine carry them along, and its twist axis runs to the first
    of them.
    """
    problem = _problem(armature, chain)
    if problem:
        raise RigError(f"Chain {chain.parent} > {chain.child}: {problem}")
    bones = armature.bones
    parent, child = bones[chain.parent], bones[chain.child]
    try:
        return rest.chain_geometry(
            chain,
            _rotation(parent),
            np.array(parent.head_local, dtype=float),
            _rotation(child),
            np.array(child.head_local, dtype=float),
            np.array(bones[chain.grandchild].head_local, dtype=float) if chain.grandchild else None,
            tuple((_rotation(bones[m]), np.array(bones[m].head_local, dtype=float)) for m in chain.middle),
            child_branches=len(child.children) > 1,
            above=tuple(_rotation(bones[a]) for a in chain.above),
        )
    except ValueError as exc:
        raise RigError(str(exc)) from None


def chain_geometries(armature: bpy.types.Armature, chains: list[Chain]) -> dict[Chain, ChainGeometry]:
    """Geometry of every chain, validating them all before any is used."""
    return {chain: chain_geometry(armature, chain) for chain in chains}


def shared_rest_problem(obj: bpy.types.Object, sharers: list[bpy.types.Object], chains: list[Chain]) -> str | None:
    """Why refining `obj`'s action would be wrong for the objects that share it, or None.

    The correction is computed from one armature's rest geometry; another armature animated by
    the same keys gets it too, which is right only where its chains have the same rest geometry.
    Chains that are not valid on `obj` itself are left to the chain checks.
    """
    mine = {}
    for chain in chains:
        try:
            mine[chain] = chain_geometry(obj.data, chain)
        except RigError:
            continue
    for other in sharers:
        try:
            same = other.type == "ARMATURE" and all(
                _same_geometry(geometry, chain_geometry(other.data, chain)) for chain, geometry in mine.items()
            )
        except RigError:
            same = False
        if not same:
            return (
                f'Its action is shared with "{other.name}", whose rest pose differs: a correction right for '
                f'"{obj.name}" would twist "{other.name}"; give each armature its own action'
            )
    return None


def _same_geometry(a: ChainGeometry, b: ChainGeometry) -> bool:
    return bool(
        np.allclose(a.axis, b.axis, atol=1e-6)
        and abs(float(np.dot(a.child_rest, b.child_rest))) > 1 - 1e-9
        and np.allclose(a.grandchild_dir, b.grandchild_dir, atol=1e-6)
    )
