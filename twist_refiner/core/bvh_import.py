# SPDX-License-Identifier: GPL-3.0-or-later
"""The armature Blender's BVH importer (io_anim_bvh) makes from a clip, computed without Blender.

The importer builds every bone in the file's axes: head = the sum of the OFFSETs; tail =
the End Site, else the single child's head, else the average of the children's heads, and
a tail within 0.001 of its head is moved 0.1 along the file's +Y. Bones are made with no
roll, so a bone's rest rotation is Blender's bone matrix for the direction head -> tail
(`bone_rotations`). Each pose rotation is R_rest⁻¹ · Euler(channels) · R_rest, and the
armature is then turned into Blender's axes (`bvh.BLENDER_FROM_BVH`), which leaves
`matrix_local = BLENDER_FROM_BVH · R_rest`. With the same rest frames the engine sees the
same rotations through this path as through Blender, so both give the same result.

Blender 4.2's importer measured a bone with several children against a different tail when
deciding whether it has zero length (fixed in 4.5); this module follows 4.5 and later. Only
such a bone's own rest frame differs, and the kinematic estimator does not depend on it.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import bvh as B
from . import quaternion as Q
from . import rest as rest_geometry
from .chains import BoneRecord, Chain, chain_problem
from .engine import ChainGeometry

ZERO_LENGTH = 0.001
"""A tail this close to its head is moved ZERO_TAIL along the file's +Y (Blender's +Z)."""

ZERO_TAIL = 0.1

_SAFE_THRESHOLD = 6.1e-3
_CRITICAL_THRESHOLD = 2.5e-4
"""Where Blender's bone matrix leaves its general formula near the -Y direction (armature.cc)."""


@dataclass
class RigDerived:
    """What callers compute from a rig alone, kept with it for the next clip of the same skeleton."""

    candidates: list[Chain] | None = None  # `refine_bvh.detected_chains`
    geometries: dict[Chain, ChainGeometry] = field(default_factory=dict)  # `refine_bvh._geometry`


@dataclass(frozen=True)
class ImportedRig:
    """The bones the importer makes, in Blender's axes, in the file's joint order.

    Shared by every clip with the same hierarchy (`import_rig`): its arrays are read-only, and
    `derived` keeps what callers compute from the rig alone (its chains, their geometry) so
    that the next clip of the same skeleton reuses it.
    """

    names: list[str]  # bone names as Blender gives them
    parents: np.ndarray  # (J,) index of each bone's parent, -1 for a root
    heads: np.ndarray  # (J, 3) head_local
    tails: np.ndarray  # (J, 3) tail_local
    matrices: np.ndarray  # (J, 3, 3) rotation part of matrix_local
    rest: np.ndarray  # (J, 4) rest rotations in BVH axes (bvh.rest_rotations of the matrices), made once
    derived: RigDerived = field(default_factory=RigDerived, repr=False, compare=False)

    def bone_records(self) -> list[BoneRecord]:
        """(name, parent name, head) per bone, as `chains.detect_chains` takes them."""
        return [
            (name, self.names[p] if p >= 0 else None, self.heads[i])
            for i, (name, p) in enumerate(zip(self.names, self.parents.tolist(), strict=True))
        ]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def parent_of(self, name: str) -> str | None:
        """The bone's parent's name, None at a root (`chains.ParentOf`)."""
        p = int(self.parents[self.index(name)])
        return self.names[p] if p >= 0 else None


def bone_names(clip: B.BVH) -> list[str]:
    """Joint names as bone names: the reader already joins spaced names with "_" as the importer
    does, and refuses a name used twice. (Blender's importer fails on a name over 63 bytes; the
    BVH path keeps it whole.)"""
    return [joint.name for joint in clip.joints]


def rest_tails(clip: B.BVH, heads: np.ndarray) -> np.ndarray:
    """(J, 3) bone tails in the file's axes, by the importer's rules."""
    tails = heads.copy()
    kids: list[list[int]] = [[] for _ in clip.joints]
    for i, joint in enumerate(clip.joints):
        if joint.parent >= 0:
            kids[joint.parent].append(i)
    for i, joint in enumerate(clip.joints):
        if joint.end_site is not None:
            tails[i] = heads[i] + joint.end_site
        elif kids[i]:
            tails[i] = heads[kids[i]].mean(axis=0)
        if np.linalg.norm(tails[i] - heads[i]) <= ZERO_LENGTH:
            tails[i, 1] += ZERO_TAIL
    return tails


def bone_rotations(directions: np.ndarray) -> np.ndarray:
    """(J, 3, 3) Blender bone matrices with no roll for (J, 3) unit directions: +Y onto each.

    The rotation about an axis in the XZ plane; close to -Y the denominator 1 + y is
    replaced by its series in x² + z², and at -Y itself the matrix is a half turn about Z.
    """
    x, y, z = np.moveaxis(np.asarray(directions, dtype=float), -1, 0)
    theta = 1.0 + y
    theta_alt = x * x + z * z
    general = (theta > _SAFE_THRESHOLD) | (theta_alt > _CRITICAL_THRESHOLD**2)
    theta = np.where(theta > _SAFE_THRESHOLD, theta, theta_alt * 0.5 + theta_alt * theta_alt * 0.125)
    theta = np.where(general, theta, 1.0)
    m = np.empty((*x.shape, 3, 3))
    m[..., 0, 0] = 1.0 - x * x / theta
    m[..., 0, 1] = x
    m[..., 0, 2] = -x * z / theta
    m[..., 1, 0] = -x
    m[..., 1, 1] = y
    m[..., 1, 2] = -z
    m[..., 2, 0] = -x * z / theta
    m[..., 2, 1] = z
    m[..., 2, 2] = 1.0 - z * z / theta
    m[~general] = np.diag([-1.0, -1.0, 1.0])
    return m


RIGS_KEPT = 8
"""Rigs `import_rig` keeps for reuse: a library holds few skeletons, each shared by many clips."""

_rigs: OrderedDict[tuple, ImportedRig] = OrderedDict()


def _hierarchy(clip: B.BVH) -> tuple:
    """What the importer's armature depends on: every joint's name, parent, offset, channels and End Site."""
    return tuple(
        (j.name, j.parent, j.offset.tobytes(), tuple(j.channels), None if j.end_site is None else j.end_site.tobytes())
        for j in clip.joints
    )


def import_rig(clip: B.BVH) -> ImportedRig:
    """The armature Blender's importer would make from `clip` (default axes, scale 1), made once
    for each of the last RIGS_KEPT hierarchies seen and shared by their clips."""
    key = _hierarchy(clip)
    rig = _rigs.get(key)
    if rig is None:
        rig = _rigs[key] = _made_rig(clip)
        if len(_rigs) > RIGS_KEPT:
            _rigs.popitem(last=False)
    _rigs.move_to_end(key)
    return rig


def _made_rig(clip: B.BVH) -> ImportedRig:
    heads = B.rest_heads(clip)
    tails = rest_tails(clip, heads)
    vectors = tails - heads
    rotations = bone_rotations(vectors / np.linalg.norm(vectors, axis=-1, keepdims=True))
    to_blender = B.BLENDER_FROM_BVH
    matrices = to_blender @ rotations
    arrays = (
        np.array([j.parent for j in clip.joints], dtype=int),
        heads @ to_blender.T,
        tails @ to_blender.T,
        matrices,
        B.rest_rotations(matrices),
    )
    for array in arrays:
        array.flags.writeable = False
    return ImportedRig(bone_names(clip), *arrays)


def pose_rotations(clip: B.BVH, rig: ImportedRig, indices: Sequence[int]) -> np.ndarray:
    """(joints, frames, 4) pose-bone rotations of the joints `indices`, as the importer keys them.

    The importer writes Euler keys in the file's channel order (NATIVE) or quaternion
    keys; both are this rotation. Raises BVHError unless each joint has three rotation channels.
    """
    return B.pose_from_local(rig.rest[list(indices)][:, None], clip.local_rotations_of(indices))


def chain_geometry(rig: ImportedRig, chain: Chain) -> ChainGeometry:
    """The chain's rest geometry on the armature the importer makes, in its bone frames (the frames
    `pose_rotations` are in), by `rest.chain_geometry`; ValueError with the reason when its bones
    cannot give one."""
    problem = chain_problem(rig.names, rig.parent_of, chain)
    if problem:
        raise ValueError(problem)
    p, c = rig.index(chain.parent), rig.index(chain.child)
    g = rig.heads[rig.index(chain.grandchild)] if chain.grandchild else None
    middle = tuple((rig.matrices[rig.index(m)], rig.heads[rig.index(m)]) for m in chain.middle)
    branches = int(np.count_nonzero(rig.parents == c)) > 1
    try:
        return rest_geometry.chain_geometry(
            chain,
            rig.matrices[p],
            rig.heads[p],
            rig.matrices[c],
            rig.heads[c],
            g,
            middle,
            child_branches=branches,
            above=tuple(rig.matrices[rig.index(a)] for a in chain.above),
        )
    except ValueError as exc:
        raise ValueError(str(exc).removeprefix(f"Chain {chain.parent} > {chain.child}: ")) from None


def joint_geometry(clip: B.BVH, chain: Chain) -> ChainGeometry:
    """`chain_geometry` turned into the file's joint frames, for the file's own local rotations
    (`BVH.local_rotations`): the same vectors, so the same rule, in frames that all share the
    file's axes at rest (every rest orientation the identity). ValueError as chain_geometry."""
    rig = import_rig(clip)
    geometry = chain_geometry(rig, chain)
    parent, child = rig.rest[rig.index(chain.parent)], rig.rest[rig.index(chain.child)]
    return ChainGeometry(
        axis=Q.rotate(parent, geometry.axis),
        grandchild_dir=Q.rotate(child, geometry.grandchild_dir),
        middle_rest=tuple(Q.identity() for _ in chain.middle),
        above_rest=tuple(Q.identity() for _ in chain.above),
    )
