# SPDX-License-Identifier: GPL-3.0-or-later
"""What the Blender tests share: rotation keys read and written through foreach_get/set and
mathutils (independently of the add-on's own key code), the injected twist error, key snapshots.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import bpy
import mathutils
import numpy as np

from twist_refiner import anim_io, rig
from twist_refiner.core import engine
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain

ARM = Chain("LeftArm", "LeftForeArm", "LeftHand")
LEG = Chain("RightUpLeg", "RightLeg", "RightFoot")

INJECTED_FOR_REVIEW = {ARM: (30, 45, 60.0), LEG: (70, 80, -45.0)}
"""chain -> (first frame, last frame, degrees) of the errors in the `twisted_clip` fixture."""

REPO = Path(__file__).resolve().parents[2]
SCRIPT = "twist_refiner/batch.py"

PROPS = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}


def rotation_curves(obj: bpy.types.Object, name: str) -> list:
    """The bone's rotation F-curves in its rotation mode (None where a channel has none)."""
    pb = obj.pose.bones[name]
    prop, n = PROPS.get(pb.rotation_mode, ("rotation_euler", 3))
    channels = anim_io.channels_for(obj)
    return [channels.find(pb.path_from_id(prop), i) for i in range(n)]


def read_values(obj: bpy.types.Object, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(frames, (T, n) channel values) of a bone keyed on the same frames in every channel."""
    cos = []
    for fc in rotation_curves(obj, name):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        cos.append(co.reshape(-1, 2))
    return cos[0][:, 0].astype(float), np.stack([c[:, 1] for c in cos], axis=1).astype(float)


def to_quats(mode: str, values: np.ndarray) -> np.ndarray:
    if mode == "QUATERNION":
        return Q.normalize(values)
    if mode == "AXIS_ANGLE":
        return np.array([mathutils.Quaternion(v[1:], v[0]) for v in values])
    return np.array([mathutils.Euler(v, mode).to_quaternion() for v in values])


def bone_quats(obj: bpy.types.Object, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(frames, (T, 4) quaternions) of a bone's rotation keys."""
    frames, values = read_values(obj, name)
    return frames, to_quats(obj.pose.bones[name].rotation_mode, values)


def write_quats(obj: bpy.types.Object, name: str, q: np.ndarray, rows: np.ndarray) -> None:
    """Set the bone's keys on `rows` to rotations q[rows] (continuous with the old keys)."""
    mode = obj.pose.bones[name].rotation_mode
    _frames, values = read_values(obj, name)
    for r in np.flatnonzero(rows):
        old = values[r]
        if mode == "QUATERNION":
            values[r] = q[r] if np.dot(q[r], old) >= 0 else -q[r]
        elif mode == "AXIS_ANGLE":
            axis, angle = mathutils.Quaternion(q[r]).to_axis_angle()
            values[r] = (angle, *axis)
        else:
            values[r] = mathutils.Quaternion(q[r]).to_euler(mode, mathutils.Euler(old, mode))
    for i, fc in enumerate(rotation_curves(obj, name)):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        co[1::2] = values[:, i]
        fc.keyframe_points.foreach_set("co", co)
        fc.update()


def inject(obj: bpy.types.Object, chain: Chain, first: int, last: int, degrees: float) -> None:
    """Twist the parent over frames first..last and counter-rotate the child (the paper's error)."""
    frames, parent = bone_quats(obj, chain.parent)
    _frames, child = bone_quats(obj, chain.child)
    rows = (frames >= first) & (frames <= last)
    new_parent, new_child = engine.add_twist(
        parent, child, rig.chain_geometry(obj.data, chain), np.where(rows, np.radians(degrees), 0.0)
    )
    write_quats(obj, chain.parent, new_parent, rows)
    write_quats(obj, chain.child, new_child, rows)


def error_degrees(obj: bpy.types.Object, clean: dict[str, np.ndarray], name: str, first: int, last: int) -> float:
    """Largest rotation error (°) of a bone against its clean rotations on frames first..last."""
    frames, q = bone_quats(obj, name)
    inside = (frames >= first) & (frames <= last)
    return float(np.degrees(Q.angle_between(q[inside], clean[name][inside])).max())


KEY_ATTRIBUTES = ("co", "handle_left", "handle_right")


def snapshot(obj: bpy.types.Object, attributes: tuple[str, ...] = KEY_ATTRIBUTES) -> dict:
    """(data path, index) -> the keys' `attributes`, of every curve of the object's action."""
    out = {}
    for fc in anim_io.channels_for(obj).fcurves:
        n = len(fc.keyframe_points)
        arrays = []
        for attr in attributes:
            a = np.empty(2 * n, dtype=np.float32)
            fc.keyframe_points.foreach_get(attr, a)
            arrays.append(a)
        out[(fc.data_path, fc.array_index)] = np.concatenate(arrays)
    return out


def assert_same(before: dict, after: dict) -> None:
    assert before.keys() == after.keys()
    for key in before:
        assert np.array_equal(before[key], after[key], equal_nan=True), key


def run_batch(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The batch exactly as a user starts it from the repository root."""
    return subprocess.run(
        [sys.executable, SCRIPT, "--", *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def build_armature(name: str, bones) -> bpy.types.Object:
    """An armature object made in edit mode from (name, parent, head, tail), active and selected."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    for bone_name, _parent, head, tail in bones:
        eb = arm.edit_bones.new(bone_name)
        eb.head, eb.tail = tuple(head), tuple(tail)
    for bone_name, parent, _head, _tail in bones:
        if parent is not None:
            arm.edit_bones[bone_name].parent = arm.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    assert len(arm.bones) == len(bones)
    return obj
