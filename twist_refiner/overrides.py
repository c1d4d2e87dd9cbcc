# SPDX-License-Identifier: GPL-3.0-or-later
"""What else decides the chain bones' rotations, or follows them, besides their keys.

Refining changes a chain's rotation keys and computes the child's compensation from them. If
a driver or a constraint rewrites a chain bone's rotation after the keys (a driver on the
channel, Limit Rotation, Copy Rotation, an IK chain through the bone...), the pose the user
sees is not the keys: the correction would be partly undone and the compensation would move
the child and everything below it. Such a chain is skipped and said so. What follows a chain
bone elsewhere (a driver reading it, another bone's constraint targeting it) moves with the
correction: refined, and said so before and after.
"""

from __future__ import annotations

import re

import bpy

from . import anim_io, rig
from .core.chains import Chain

ROTATION_CONSTRAINTS = frozenset(
    {
        "ACTION",
        "ARMATURE",
        "CHILD_OF",
        "COPY_ROTATION",
        "COPY_TRANSFORMS",
        "DAMPED_TRACK",
        "IK",
        "LIMIT_ROTATION",
        "LOCKED_TRACK",
        "SPLINE_IK",
        "STRETCH_TO",
        "TRACK_TO",
        "TRANSFORM",
    }
)
"""Bone constraint types that can change the bone's evaluated rotation."""

_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.?(.*)$')


def _bone_of(data_path: str) -> tuple[str, str] | None:
    """(bone name, the rest of the path) of a pose bone path, or None."""
    match = _BONE_PATH.match(data_path)
    if match is None:
        return None
    return match.group(1).replace('\\"', '"').replace("\\\\", "\\"), match.group(2)


def _active(con: bpy.types.Constraint) -> bool:
    return not con.mute and con.influence > 0.0 and getattr(con, "enabled", True)


def _drivers(obj: bpy.types.ID) -> list[bpy.types.FCurve]:
    anim = getattr(obj, "animation_data", None)
    return [fc for fc in anim.drivers if not fc.mute] if anim is not None else []


def chain_bones(obj: bpy.types.Object, chain: Chain) -> list[str]:
    """The bones whose rotation the chain's correction relies on: parent, those between, child."""
    return [chain.parent, *(rig.between(obj.data, chain.parent, chain.child) or []), chain.child]


def _ik_reach(obj: bpy.types.Object) -> dict[str, str]:
    """Bone -> the IK constraint that rewrites its rotation (on it or on a bone below it)."""
    reach: dict[str, str] = {}
    for pb in obj.pose.bones:
        for con in pb.constraints:
            if con.type in ("IK", "SPLINE_IK") and _active(con):
                bone, depth = pb, 0
                while bone is not None and (con.chain_count == 0 or depth < con.chain_count):
                    reach.setdefault(
                        bone.name, f'the {con.type.replace("_", " ")} constraint "{con.name}" of "{pb.name}"'
                    )
                    bone, depth = bone.parent, depth + 1
    return reach


def _valid(obj: bpy.types.Object, chains: list[Chain]) -> list[Chain]:
    """The chains whose bones exist (the others are reported by the chain checks)."""
    return [c for c in chains if c.parent in obj.pose.bones and c.child in obj.pose.bones]


def chain_overrides(obj: bpy.types.Object, chains: list[Chain]) -> dict[Chain, str]:
    """Chains whose bones' rotations are rewritten after their keys, with the reason: these
    cannot be refined without moving the child (see the module docstring)."""
    driven: dict[str, str] = {}
    for fc in _drivers(obj):
        found = _bone_of(fc.data_path)
        if found is not None and found[1].startswith("rotation_"):
            driven.setdefault(found[0], f"a driver on its {found[1]}[{fc.array_index}]")
    ik = _ik_reach(obj)
    out: dict[Chain, str] = {}
    for chain in _valid(obj, chains):
        for name in chain_bones(obj, chain):
            pb = obj.pose.bones[name]
            cons = [c for c in pb.constraints if c.type in ROTATION_CONSTRAINTS and _active(c) and c.type != "IK"]
            why = driven.get(name) or (
                f'its {cons[0].type.replace("_", " ").title()} constraint "{cons[0].name}"' if cons else None
            )
            why = why or ik.get(name)
            if why:
                out[chain] = f'"{name}" has its rotation rewritten by {why}; refining its keys would move the child'
                break
    return out


def followers(obj: bpy.types.Object, chains: list[Chain]) -> list[str]:
    """What follows the chain bones outside the hierarchy and moves with a correction:
    drivers that read them, and other bones' constraints that target them."""
    bones = {name for chain in _valid(obj, chains) for name in chain_bones(obj, chain)}
    notes: list[str] = []
    for owner in bpy.data.objects:
        for fc in _drivers(owner):
            for var in fc.driver.variables:
                for target in list(var.targets)[: 2 if var.type in ("ROTATION_DIFF", "LOC_DIFF") else 1]:
                    if target.id != obj:
                        continue
                    read = target.bone_target if var.type != "SINGLE_PROP" else (_bone_of(target.data_path) or ("",))[0]
                    if read in bones:
                        notes.append(f'A driver of "{owner.name}" ({fc.data_path}) reads "{read}"')
    for pb in obj.pose.bones:
        for con in pb.constraints:
            followed = getattr(con, "subtarget", "")
            if pb.name not in bones and _active(con) and getattr(con, "target", None) == obj and followed in bones:
                notes.append(f'"{pb.name}" follows "{followed}" through its constraint "{con.name}"')
    return [f"{note}: it moves with the correction" for note in dict.fromkeys(notes)]


def sharing_note(obj: bpy.types.Object) -> str | None:
    """What a correction does to the other objects animated by the same keys (same rest pose:
    a different one is refused, see `rig.shared_rest_problem`)."""
    sharers = anim_io.sharing_objects(obj)
    if not sharers:
        return None
    names = ", ".join(f'"{o.name}"' for o in sharers)
    return f"Its action is shared with {names}: refined once, for all of them"


def notes(obj: bpy.types.Object, chains: list[Chain]) -> list[str]:
    """Everything a run will say before it changes anything, for the panel to show beforehand."""
    skipped = [f"Will skip chain {c.parent} > {c.child}: {why}" for c, why in chain_overrides(obj, chains).items()]
    shared = sharing_note(obj)
    return skipped + ([shared] if shared else []) + followers(obj, chains)
