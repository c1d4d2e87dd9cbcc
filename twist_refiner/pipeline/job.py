# SPDX-License-Identifier: GPL-3.0-or-later
"""One file, start to end: load it, refine each armature with the panel's own job
(`refine.refine_object`), write the output atomically, and fill in its report record.
"""

from __future__ import annotations

import time

import bpy

from .. import action_data, anim_io, refine, rig_chains
from ..core import bvh as core_bvh
from ..errors import TwistError
from . import bvh_direct, formats, review_file, steps
from .arguments import Options
from .files import FileError, Item
from .report import ArmatureRecord, FileRecord, IntervalRecord


def process(item: Item, options: Options) -> FileRecord:
    """Process one file; returns its report record. Never raises for a bad file."""
    return steps.process(item, options, _refine_file)


def _refine_file(item: Item, options: Options, record: FileRecord) -> None:
    """Load, refine and (unless detect-only) write one file, timing each step into `record`.

    BVH in and out goes through the BVH path without Blender unless `--bvh-through-blender`."""
    if item.format == "bvh" and not options.bvh_through_blender:
        bvh_direct.refine_file(item, options, record)
        return
    t0 = time.perf_counter()
    clip = formats.load(item)
    record.seconds.import_ = time.perf_counter() - t0

    t0 = time.perf_counter()
    refined, before = _refine_armatures(clip, options, record)
    record.seconds.engine = time.perf_counter() - t0
    steps.count(record, options.detect_only)

    if not options.detect_only:
        steps.write_output(item, options, record, lambda tmp: formats.write(item, tmp, clip, refined, before))


def _refine_armatures(
    clip: core_bvh.BVH | None, options: Options, record: FileRecord
) -> tuple[list[formats.Refined], dict[str, action_data.BoneKeys]]:
    """Refine every armature of the loaded file; one that cannot be refined is skipped in a
    file of several, and fails a file of one."""
    armatures = formats.armatures()
    if not armatures:
        raise FileError("no armature with an assigned action")
    refined: list[formats.Refined] = []
    before: dict[str, action_data.BoneKeys] = {}
    for obj in armatures:
        action, _slot = anim_io.assigned_action(obj)
        entry = ArmatureRecord(obj.name, action.name, [float(v) for v in action.frame_range])
        record.armatures.append(entry)
        # The armature's own chains, detected once here and handed to the refine.
        own = None if options.chains is not None else list(rig_chains.chains_for_object(obj))
        chains = list(options.chains) if options.chains is not None else own
        if not chains:
            entry.skipped = steps.NO_CHAINS
            continue
        entry.chains = chains
        if clip is not None and not options.detect_only:
            before = formats.read_rotations(obj, formats.bvh_joint_bones(obj, clip))
        decided = review_file.for_armature(options.review, record.input, obj.name)
        try:
            summary = refine.refine_object(
                obj,
                scene=_scene_of(obj),
                settings=options.settings,
                chains=options.chains,
                frame_range="ACTION",
                detect_only=options.detect_only,
                candidates=own,
                review=review_file.decisions(decided),
            )
        except TwistError as exc:
            if len(armatures) == 1:
                raise FileError(f'"{obj.name}": {exc}') from None
            entry.skipped = str(exc)
            continue
        entry.chains = summary.chains
        entry.intervals = [
            IntervalRecord.from_interval(iv) for c in summary.chains for iv in summary.intervals.get(c, [])
        ]
        entry.bones_changed = list(summary.bones_changed)
        entry.message = summary.message
        record.intervals += entry.intervals
        record.warnings += [
            f'"{obj.name}": {w}' for w in summary.warnings + review_file.unmet(decided, entry.intervals)
        ]
        record.counts.frames = max(record.counts.frames, _frame_count(clip, action))
        refined.append(formats.Refined(obj, summary))
    if not refined:
        reasons = "; ".join(f'"{e.object}": {e.skipped}' for e in record.armatures)
        raise FileError(f"no armature could be refined ({reasons})")
    return refined, before


def _scene_of(obj: bpy.types.Object) -> bpy.types.Scene:
    """The loaded file's scene, or the armature's own if it is not in that one (its frame rate)."""
    scene = bpy.context.scene
    if obj.name not in scene.objects and obj.users_scene:
        scene = obj.users_scene[0]
    return scene


def _frame_count(clip: core_bvh.BVH | None, action) -> int:
    if clip is not None:
        return clip.frame_count
    return round(action.frame_range[1] - action.frame_range[0]) + 1
