# SPDX-License-Identifier: GPL-3.0-or-later
"""Chain rest geometry from bone rest matrices and heads, in the frames pose rotations live in.

Pose rotations are relative to each bone's rest orientation, so the twist axis and the
child's rest orientation come from the bones' rest rotations and heads. The axis is the
direction to the child's head, not the bone's +Y: bones with several children or zero
length (CMU Hips, Spine1, LeftHand) get a tail that does not point at the child. The
Blender layer (`rig.py`) and the BVH path (`bvh_import.py`) both call `chain_geometry`.
"""

from __future__ import annotations

import numpy as np

from . import quaternion as Q
from .chains import Chain
from .engine import ChainGeometry

MIN_LENGTH = 1e-6
"""Bone heads closer than this (armature units) count as coinciding."""


def chain_geometry(
    chain: Chain,
    parent_rotation: np.ndarray,
    parent_head: np.ndarray,
    child_rotation: np.ndarray,
    child_head: np.ndarray,
    grandchild_head: np.ndarray | None = None,
    middle: tuple[tuple[np.ndarray, np.ndarray], ...] = (),
) -> ChainGeometry:
    """The geometry of `chain` from (3, 3) rest rotations and heads in one common space.

    middle: (rest rotation, head) of each middle bone of a chain across a hinge, root-first;
    the twist axis then runs to the first middle bone's head.

    Raises ValueError when the child's head is at the parent's (no twist axis). Inverse
    rotations are transposes: np.linalg.inv goes through LAPACK, about a millisecond per
    call with the numpy that Blender 4.5 and 5.0 pin.
    """
    p_rot = np.asarray(parent_rotation, dtype=float)
    c_rot = np.asarray(child_rotation, dtype=float)
    c_head = np.asarray(child_head, dtype=float)
    below, below_head = (chain.middle[0], middle[0][1]) if middle else (chain.child, c_head)
    to_child = p_rot.T @ (np.asarray(below_head, dtype=float) - np.asarray(parent_head, dtype=float))
    if np.linalg.norm(to_child) < MIN_LENGTH:
        raise ValueError(
            f'Chain {chain.parent} > {chain.child}: the head of "{below}" is at the head of '
            f'"{chain.parent}", so there is no twist axis; pick a child that starts away from the parent'
        )
    grandchild_dir = np.array([0.0, 1.0, 0.0])
    if grandchild_head is not None:
        to_gc = c_rot.T @ (np.asarray(grandchild_head, dtype=float) - c_head)
        if np.linalg.norm(to_gc) >= MIN_LENGTH:
            grandchild_dir = Q.normalize_vector(to_gc)
    return ChainGeometry(
        axis=Q.normalize_vector(to_child),
        child_rest=Q.from_matrix(p_rot.T @ c_rot),
        grandchild_dir=grandchild_dir,
        middle_rest=tuple(Q.from_matrix(p_rot.T @ np.asarray(rot, dtype=float)) for rot, _head in middle),
    )
