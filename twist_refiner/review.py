# SPDX-License-Identifier: GPL-3.0-or-later
"""Review of flagged intervals: jump to one, accept or ignore it, clear the results.

The results themselves (storage, markers) live in `results`; these operators only drive
them the way the animator does from the panel's list.
"""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty

from . import anim_io, checks, original, properties, results
from .core import outcome
from .core.text import plural


def _poll_results(cls, context: bpy.types.Context) -> bool:
    """Shared poll: an armature whose action has stored results."""
    return checks.poll(cls, checks.results_problem(context))


def _results(context: bpy.types.Context) -> tuple[bpy.types.Object, bpy.types.Action]:
    obj = context.active_object
    return obj, original.results_action(obj)


_SELECT_ON_POSE_BONE = "select" in bpy.types.PoseBone.bl_rna.properties
"""5.0 keeps pose-mode selection and visibility on the pose bone, 4.x on the Bone."""


def show_bone(obj: bpy.types.Object, name: str) -> bool:
    """Select `name` alone, make it the active bone and unhide it; False if there is no such bone."""
    bone = obj.data.bones.get(name)
    if bone is None:
        return False
    selectable = obj.pose.bones if _SELECT_ON_POSE_BONE else obj.data.bones
    selectable.foreach_set("select", [False] * len(selectable))
    target = obj.pose.bones[name] if _SELECT_ON_POSE_BONE else bone
    target.select = True
    target.hide = False
    bone.hide = False
    if len(bone.collections) and not any(c.is_visible_effectively for c in bone.collections):
        # Show its first collection through every hidden parent, and join the solo set if
        # other collections are solo'd.
        collection = bone.collections[0]
        while collection is not None:
            collection.is_visible = True
            collection = collection.parent
        if not bone.collections[0].is_visible_effectively:
            bone.collections[0].is_solo = True
    obj.data.bones.active = bone
    return True


PREVIEW_MARGIN = 10
"""Frames shown before and after an interval when Go to Interval frames it."""

FRAMED_EDITORS = ("GRAPH_EDITOR", "DOPESHEET_EDITOR")


def frame_interval(context: bpy.types.Context, start: int, end: int, keep_preview: bool) -> int:
    """Frame start..end (with a margin) in every Graph Editor and Dope Sheet of the window, through
    Blender's own Frame Preview Range; the preview range stays set only if `keep_preview`.
    Returns how many editors were framed."""
    scene = context.scene
    before = (scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end)
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = start - PREVIEW_MARGIN, end + PREVIEW_MARGIN
    framed = 0
    screen = context.window.screen if context.window is not None else None
    for area in screen.areas if screen is not None else ():
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
        if area.type in FRAMED_EDITORS and region is not None:
            with context.temp_override(area=area, region=region):
                if bpy.ops.anim.scene_range_frame.poll():
                    bpy.ops.anim.scene_range_frame()
                    framed += 1
    if not keep_preview:
        scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end = before
    return framed


class ANIM_OT_twist_interval_select(bpy.types.Operator):
    """Go to the interval's first frame with its bone selected and shown, and frame the interval in the \
Graph Editor and Dope Sheet"""

    bl_idname = "anim.twist_interval_select"
    bl_label = "Go to Interval"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Interval", description="Index in the stored results", default=0, min=0)

    poll = classmethod(_poll_results)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj, action = _results(context)
        res = action.twist_refiner_results
        if self.index >= len(res.intervals):
            self.report({"ERROR"}, f"No interval {self.index}: the results hold {len(res.intervals)}")
            return {"CANCELLED"}
        item = res.intervals[self.index]
        res.active_index = self.index
        context.scene.frame_set(item.frame_start)
        settings = getattr(context.scene, "twist_refiner", None)
        frame_interval(context, item.frame_start, item.frame_end, bool(settings and settings.jump_sets_preview))
        if not show_bone(obj, item.bone):
            self.report({"WARNING"}, f'"{obj.name}" has no bone "{item.bone}" any more')
            return {"FINISHED"}
        if obj.mode == "OBJECT" and context.view_layer.objects.active == obj:
            bpy.ops.object.mode_set(mode="POSE")
        return {"FINISHED"}


class ANIM_OT_twist_interval_review(bpy.types.Operator):
    """Accept (correct it), ignore (leave it) or reset the review of one interval or all. An interval held \
for review (low confidence, slight and long, level not held) is corrected once accepted; Accept All leaves \
those as they are"""

    bl_idname = "anim.twist_interval_review"
    bl_label = "Review Interval"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Interval", description="Index in the stored results; -1 for all", default=-1, min=-1)
    state: EnumProperty(
        name="State", description="The review state to give", items=properties.INTERVAL_STATE_ITEMS, default="ACCEPTED"
    )

    poll = classmethod(_poll_results)

    def execute(self, context: bpy.types.Context) -> set[str]:
        _obj, action = _results(context)
        intervals = action.twist_refiner_results.intervals
        if self.index >= len(intervals):
            self.report({"ERROR"}, f"No interval {self.index}: the results hold {len(intervals)}")
            return {"CANCELLED"}
        targets = list(intervals) if self.index < 0 else [intervals[self.index]]
        chosen = targets
        if self.state == "ACCEPTED" and self.index >= 0:
            if not outcome.refine_corrects(targets[0].status.lower(), "ACCEPTED"):
                item = targets[0]
                where = f"{item.bone} {item.frame_start}-{item.frame_end}"
                self.report({"ERROR"}, outcome.not_acceptable(where, item.status.lower()))
                return {"CANCELLED"}
        elif self.state == "ACCEPTED":
            # Accept All takes what Refine Twist corrects anyway: a row held for review is accepted on its own.
            chosen = [item for item in targets if item.status.lower() not in outcome.FLAGGED_ONLY]
        for item in chosen:
            item.state = self.state
        label = {"ACCEPTED": "Accepted", "IGNORED": "Ignored", "PENDING": "Reset"}[self.state]
        left = len(targets) - len(chosen)
        flagged = f"; {left} flagged only left as they were (accept a held one on its own)" if left else ""
        self.report({"INFO"}, f"{label} {plural(len(chosen), 'interval')}{flagged}")
        return {"FINISHED"}


class ANIM_OT_twist_results_clear(bpy.types.Operator):
    """Forget the flagged intervals of the action and remove the add-on's timeline markers"""

    bl_idname = "anim.twist_results_clear"
    bl_label = "Clear Twist Results"
    bl_options = {"REGISTER", "UNDO"}

    poll = classmethod(_poll_results)

    def execute(self, context: bpy.types.Context) -> set[str]:
        _obj, action = _results(context)
        count = len(action.twist_refiner_results.intervals)
        results.clear(action, context.scene)
        self.report({"INFO"}, f"Cleared {plural(count, 'interval')}")
        return {"FINISHED"}


def _poll_original(cls, context: bpy.types.Context) -> bool:
    """Shared poll: an armature playing a refined action with a kept original, or that original."""
    return checks.poll(cls, checks.original_problem(context))


class ANIM_OT_twist_compare_original(bpy.types.Operator):
    """Play the take from before the first Refine Twist instead of the refined one, or back (A/B)"""

    bl_idname = "anim.twist_compare_original"
    bl_label = "Compare with Original"
    bl_options = {"REGISTER", "UNDO"}

    poll = classmethod(_poll_original)

    def execute(self, context: bpy.types.Context) -> set[str]:
        now = original.compare(context.active_object)
        self.report({"INFO"}, f"Playing the {now} take")
        return {"FINISHED"}


class ANIM_OT_twist_restore_original(bpy.types.Operator):
    """Put the take from before the first Refine Twist back in place of the refined action, \
discarding the corrections (Undo brings them back)"""

    bl_idname = "anim.twist_restore_original"
    bl_label = "Restore Original Take"
    bl_options = {"REGISTER", "UNDO"}

    poll = classmethod(_poll_original)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        refined = original.results_action(obj)
        if anim_io.assigned_action(obj)[0] is not refined:
            original.compare(obj)
        restored = original.restore(refined)
        self.report({"INFO"}, f'Restored the original take of "{restored.name}"')
        return {"FINISHED"}


_classes = (
    ANIM_OT_twist_interval_select,
    ANIM_OT_twist_interval_review,
    ANIM_OT_twist_results_clear,
    ANIM_OT_twist_compare_original,
    ANIM_OT_twist_restore_original,
)
register, unregister = bpy.utils.register_classes_factory(_classes)
