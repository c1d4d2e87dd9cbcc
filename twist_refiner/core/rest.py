# SPDX-License-Identifier: GPL-3.0-or-later
"""Chain rest geometry from bone rest matrices and heads, in the frames pose rotations live in.

Pose rotations are relative to each bone's rest orientation, so the twist axis and the
child's rest orientation come from the bones' rest rotations and heads. The axis is the
direction to the child's head, not the bone's +Y: bones with several children or zero
length (CMU Hips, Spine1, LeftHand) get a tail that does not point at the child. The
Blender layer (`rig.py`) and the BVH path (`bvh_import.py`) both call `chain_geometry`, and
the experiment takes its geometry from the BVH path, so the paper's estimator reads the same
vectors everywhere (`grandchild_direction`).
"""

from __future__ import annotations

import numpy as np

from . import quaternion as Q
from .chains import Chain
from .engine import ChainGeometry

MIN_LENGTH = 1e-6
"""Bone heads closer than this (armature units) count as coinciding."""

BONE_AXIS = np.array([0.0, 1.0, 0.0])
"""A bone's own axis in its frame: head to tail."""

BRANCHING_AXIS = np.array([0.0, 0.0, 1.0])
"""The frame axis that stands in for the grandchild of a child with several children (a hand)."""


def grandchild_direction(
    child_rotation: np.ndarray, child_head: np.ndarray, grandchild_head: np.ndarray | None, branches: bool
) -> np.ndarray:
    """b_GC of the paper's estimator (Eq. 10), in the child's rest frame: the one rule.

    A child with several children (the hand) has no one grandchild: its frame's Z axis, as the
    paper takes for the hand. Otherwise the direction to the named grandchild's head; without
    one, or where it starts at the child's head, the child's own bone axis.
    """
    if branches:
        return BRANCHING_AXIS.copy()
    if grandchild_head is not None:
        to_gc = child_rotation.T @ (np.asarray(grandchild_head, dtype=float) - child_head)
        if np.linalg.norm(to_gc) >= MIN_LENGTH:
            return Q.normalize_vector(to_gc)
    return BONE_AXIS.copy()


def chain_geometry(
    chain: Chain,
    parent_rotation: np.ndarray,
    parent_head: np.ndarray,
    child_rotation: np.ndarray,
    child_head: np.ndarray,
    grandchild_head: np.ndarray | None = None,
    middle: tuple[tuple[np.ndarray, np.ndarray], ...] = (),
    *,
    child_branches: bool = False,
    above: tuple[np.ndarray, ...] = (),
) -> ChainGeometry:
    """The geometry of `chain` from (3, 3) rest rotations and heads in one common space.

    middle: (rest rotation, head) of each middle bone of a chain across a hinge, root-first;
    the twist axis then runs to the first middle bone's head. child_branches: the child has
    more than one child bone (see `grandchild_direction`). above: the rest rotation of each bone
    above the parent in its split segment (`Chain.above`), root-first.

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
    return ChainGeometry(
        axis=Q.normalize_vector(to_child),
        child_rest=Q.from_matrix(p_rot.T @ c_rot),
        grandchild_dir=grandchild_direction(c_rot, c_head, grandchild_head, child_branches),
        middle_rest=tuple(Q.from_matrix(p_rot.T @ np.asarray(rot, dtype=float)) for rot, _head in middle),
        above_rest=tuple(Q.from_matrix(p_rot.T @ np.asarray(rot, dtype=float)) for rot in above),
    )
