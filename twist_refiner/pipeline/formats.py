# SPDX-License-Identifier: GPL-3.0-or-later
"""Reading and writing each file format with Blender: .bvh, .fbx and .blend.

Every input is loaded into a fresh file. BVH output keeps the input's text and changes only
the corrected joints' rotation values; FBX goes through Blender's exporter; a .blend is
saved as a copy. Writers write to the temp path they are given; the job renames it.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import bpy
import numpy as np

from .. import action_data, anim_io, checks, refine
from ..core import bvh as core_bvh
from . import bvh_direct
from .files import FileError, Item
from .steps import error_message

FBX_EXPORT = {
    "use_selection": False,
    "use_custom_props": True,
    "add_leaf_bones": False,
    "bake_anim": True,
    "bake_anim_use_all_bones": True,
    "bake_anim_use_nla_strips": False,
    "bake_anim_use_all_actions": False,
    "bake_anim_force_startend_keying": True,
    "bake_anim_step": 1.0,
    "bake_anim_simplify_factor": 0.0,
}
"""Exporter options: every frame of the refined action, custom properties, no added bones."""


class Refined(NamedTuple):
    """One armature refined in the loaded file."""

    obj: bpy.types.Object
    summary: refine.RefineSummary


@contextlib.contextmanager
def quiet():
    """Send what Blender and its importers print to stdout (C and Python) to /dev/null."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


# --- Reading -----------------------------------------------------------------------------


def load(item: Item) -> core_bvh.BVH | None:
    """Load the input into a fresh file; returns the parsed BVH for .bvh inputs."""
    if os.path.getsize(item.input) == 0:
        raise FileError("the file is empty")
    return _READERS[item.format](item.input)


def _read_blend(path: str) -> None:
    try:
        with quiet():
            bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        raise FileError(f"cannot open the .blend: {error_message(exc)}") from None


def empty_file() -> None:
    """Load the empty factory file (each input starts from it, and the run ends with it)."""
    with quiet():
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)


def _read_bvh(path: str) -> core_bvh.BVH:
    empty_file()
    clip = bvh_direct.read(path)
    _run_importer("BVH", lambda: bpy.ops.import_anim.bvh(filepath=path, rotate_mode="NATIVE", update_scene_fps=True))
    return clip


def _read_fbx(path: str) -> None:
    empty_file()
    _run_importer("FBX", lambda: bpy.ops.import_scene.fbx(filepath=path, use_custom_props=True, use_anim=True))


def _run_importer(name: str, call: Callable[[], set[str]]) -> None:
    try:
        with quiet():
            result = call()
    except Exception as exc:  # the importers raise plain Exceptions on bad input
        raise FileError(f"Blender's {name} importer failed: {error_message(exc)}") from None
    if result != {"FINISHED"}:
        raise FileError(f"Blender's {name} importer did not finish")


_READERS: dict[str, Callable[[str], core_bvh.BVH | None]] = {
    "bvh": _read_bvh,
    "fbx": _read_fbx,
    "blend": _read_blend,
}


def armatures() -> list[bpy.types.Object]:
    """Armature objects with an assigned action, one per set of F-curves (action and slot): an
    action shared by several armatures is refined once (see `rig.shared_rest_problem`)."""
    out: list[bpy.types.Object] = []
    for obj in sorted(bpy.data.objects, key=lambda o: o.name):
        has_action = checks.is_armature(obj) and anim_io.assigned_action(obj)[0] is not None
        if has_action and not any(other in out for other in anim_io.sharing_objects(obj)):
            out.append(obj)
    return out


def read_rotations(obj: bpy.types.Object, names: list[str]) -> dict[str, action_data.BoneKeys]:
    """The rotation keys of the named bones that have any."""
    channels = anim_io.channels_for(obj)
    out = {}
    for name in names:
        keys = action_data.read_bone(channels, obj.pose.bones[name], None)
        if keys is not None:
            out[name] = keys
    return out


def bvh_joint_bones(obj: bpy.types.Object, clip: core_bvh.BVH) -> list[str]:
    """The bone of each BVH joint (the importer names bones after joints)."""
    bones = obj.data.bones
    missing = [j.name for j in clip.joints if bones.get(j.name) is None]
    if missing:
        raise FileError(f"the imported armature has no bone for joint(s) {', '.join(missing[:5])}")
    return [j.name for j in clip.joints]


# --- Writing -----------------------------------------------------------------------------


def write(item: Item, tmp: Path, clip: core_bvh.BVH | None, refined: list[Refined], before: dict) -> None:
    """Write the refined file to `tmp` in the input's format.

    `clip` and `before` (each joint's keys as imported) are the BVH input's; other formats
    write what is loaded."""
    if item.format == "bvh":
        _write_bvh(tmp, clip, refined, before)
    elif item.format == "fbx":
        _write_fbx(tmp, refined)
    else:
        _write_blend(tmp)


def _write_bvh(tmp: Path, clip: core_bvh.BVH, refined: list[Refined], before: dict) -> None:
    changed = [name for r in refined for name in r.summary.bones_changed]
    text = refined_bvh_text(refined[0].obj, clip, before, changed) if changed else clip.source
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)


def _write_fbx(tmp: Path, refined: list[Refined]) -> None:
    scene = bpy.context.scene
    ranges = [anim_io.assigned_action(r.obj)[0].frame_range for r in refined]
    scene.frame_start = int(np.floor(min(start for start, _end in ranges)))
    scene.frame_end = int(np.ceil(max(end for _start, end in ranges)))
    with quiet():
        result = bpy.ops.export_scene.fbx(filepath=str(tmp), **FBX_EXPORT)
    if result != {"FINISHED"}:
        raise FileError("Blender's FBX exporter did not finish")


def _write_blend(tmp: Path) -> None:
    # Blender keeps an existing file as a .blend1 backup: let it save a new file.
    tmp.unlink()
    with quiet():
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True)


def refined_bvh_text(obj, clip: core_bvh.BVH, before: dict[str, action_data.BoneKeys], changed: list[str]) -> str:
    """The input's text with the changed joints' rotation channels recomputed from the
    change refine made to their pose rotations (`core.bvh.apply_pose_changes`)."""
    after = read_rotations(obj, changed)
    columns: list[int] = []
    changes = []
    for name in changed:
        i = clip.index(name)
        old, new = before[name], after[name]
        if not np.array_equal(old.frames, new.frames) or len(new.frames) != clip.frame_count:
            raise FileError(f'"{name}" is keyed on {len(new.frames)} frames, the file has {clip.frame_count}')
        try:
            cols = clip.rotation_columns(i)
        except core_bvh.BVHError as exc:
            raise FileError(str(exc)) from None
        rest = core_bvh.rest_rotations(np.array(obj.data.bones[name].matrix_local, dtype=float)[:3, :3])
        changes.append(core_bvh.PoseChange(i, rest, old.quaternions(), new.quaternions()))
        columns += cols
    core_bvh.apply_pose_changes(clip, changes)
    return core_bvh.dumps(clip, columns)
