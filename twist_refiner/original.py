# SPDX-License-Identifier: GPL-3.0-or-later
"""The take from before the first Refine Twist, kept so the animator can compare and go back.

The first run that changes an action's keys from the sidebar or a menu stores a copy of the
action ("<name> [original]", with a fake user, so it is saved in the .blend without being
used anywhere). Compare (A/B) swaps which of the two the armature plays; Restore puts the
original back in place of the refined action everywhere it is used. The batch never keeps
copies: its inputs are never modified.
"""

from __future__ import annotations

import bpy

from . import anim_io

SUFFIX = " [original]"


def original_of(action: bpy.types.Action | None) -> bpy.types.Action | None:
    """The kept original of a refined action, or None."""
    return action.twist_refiner_results.original if action is not None else None


def refined_of(action: bpy.types.Action | None) -> bpy.types.Action | None:
    """The refined action whose original `action` is, or None when `action` is no kept original."""
    return action.twist_refiner_results.refined if action is not None else None


def results_action(obj: bpy.types.Object) -> bpy.types.Action | None:
    """The action whose results the panel shows: the assigned one, or while its original is
    played for comparison, the refined one."""
    action = anim_io.assigned_action(obj)[0]
    return refined_of(action) or action


def keep(action: bpy.types.Action) -> tuple[bpy.types.Action, bool]:
    """The action's kept original, copied now if there is none yet; (original, newly made)."""
    res = action.twist_refiner_results
    if res.original is not None:
        return res.original, False
    copy = action.copy()
    copy.name = action.name + SUFFIX
    copy.use_fake_user = True
    copy_results = copy.twist_refiner_results
    copy_results.intervals.clear()
    copy_results.summary = ""
    copy_results.original = None
    copy_results.keys_fingerprint = ""
    copy_results.refined = action
    res.original = copy
    return copy, True


def forget(action: bpy.types.Action, copy: bpy.types.Action) -> None:
    """Remove a copy `keep` just made (the run that needed it failed)."""
    action.twist_refiner_results.original = None
    bpy.data.actions.remove(copy)


def compare(obj: bpy.types.Object) -> str:
    """Play the original instead of the refined action, or back; returns which one plays now."""
    action = anim_io.assigned_action(obj)[0]
    refined = refined_of(action)
    if refined is not None:
        anim_io.assign_action(obj, refined)
        return "refined"
    anim_io.assign_action(obj, original_of(action))
    return "original"


def restore(refined: bpy.types.Action) -> bpy.types.Action:
    """Put the original back wherever the refined action is used, under its name; the refined
    keys are discarded (Undo brings them back). The results stay, marked as not corrected."""
    original = original_of(refined)
    name = refined.name
    refined.user_remap(original)
    target = original.twist_refiner_results
    target.refined = None
    target.keys_fingerprint = ""
    _copy_results(refined.twist_refiner_results, target)
    original.use_fake_user = refined.use_fake_user
    bpy.data.actions.remove(refined)
    original.name = name
    return original


def _copy_results(source, target) -> None:
    """The stored results of `source` into `target`, as they were before any correction."""
    target.intervals.clear()
    for item in source.intervals:
        new = target.intervals.add()
        for prop in ("bone", "child", "frame_start", "frame_end", "peak", "confidence", "state", "strength", "ease"):
            setattr(new, prop, getattr(item, prop))
        corrected = item.status in ("CORRECTED", "BLENDED")
        new.status = "TO_CORRECT" if corrected else item.status
        new.reason = "restored to the original take" if corrected else item.reason
        new.applied = False
    target.active_index = source.active_index
    target.summary = "Restored the original take; press Refine Twist to correct it again"
    target.estimator, target.threshold, target.detect_only = source.estimator, source.threshold, True
    target.warnings, target.advice = "", source.advice
