# SPDX-License-Identifier: GPL-3.0-or-later
"""Refine Twist: correct the active armature's action in place, as one undo step."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty

from . import anim_io, preferences, properties, refine, results
from .core import engine

_SETTINGS = ("threshold", "estimator", "frame_range", "detect_only")
"""Operator properties whose default comes from the scene's Twist settings."""


class ANIM_OT_refine_twist(bpy.types.Operator):
    """Find twist errors in the active armature's action and remove them from its keys"""

    bl_idname = "anim.refine_twist"
    bl_label = "Refine Twist"
    bl_options = {"REGISTER", "UNDO"}

    # SKIP_SAVE: a value the caller did not pass comes from the scene settings, not the last run.
    threshold: properties.threshold_property(options={"SKIP_SAVE"})
    estimator: properties.estimator_property(options={"SKIP_SAVE"})
    frame_range: EnumProperty(
        name="Frame Range", items=properties.FRAME_RANGE_ITEMS, default="ACTION", options={"SKIP_SAVE"}
    )
    detect_only: BoolProperty(
        name="Detect Only",
        description="Flag twist errors and store them for review without changing any key",
        default=False,
        options={"SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        message = refine.object_problem(context.active_object)
        if message is not None:
            cls.poll_message_set(message)
            return False
        return True

    def _fill_defaults(self, context: bpy.types.Context) -> None:
        preferences.apply_defaults(context.scene, context)
        scene_settings = getattr(context.scene, "twist_refiner", None)
        if scene_settings is None:
            return
        for name in _SETTINGS:
            if not self.properties.is_property_set(name) and hasattr(scene_settings, name):
                setattr(self, name, getattr(scene_settings, name))

    def execute(self, context: bpy.types.Context) -> set[str]:
        self._fill_defaults(context)
        obj = context.active_object
        scene = context.scene
        scene_settings = getattr(scene, "twist_refiner", None)
        settings = engine.RefineSettings(
            threshold=self.threshold,
            estimator=properties.estimator_key(self.estimator),
            max_interval=scene_settings.max_interval if scene_settings is not None else engine.DEFAULT_MAX_INTERVAL,
        )
        wm = context.window_manager
        wm.progress_begin(0.0, 1.0)
        try:
            summary = refine.refine_object(
                obj,
                settings=settings,
                frame_range=self.frame_range,
                detect_only=self.detect_only,
                report=self.report,
                progress=lambda done, total: wm.progress_update(done / max(total, 1)),
            )
        except refine.RefineError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        if scene_settings is not None and scene_settings.use_markers:
            results.add_markers(scene, anim_io.assigned_action(obj)[0])
        self.report({"INFO"}, summary.message)
        return {"FINISHED"}

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        for name in _SETTINGS:
            layout.prop(self, name)


_classes = (ANIM_OT_refine_twist,)
register, unregister = bpy.utils.register_classes_factory(_classes)
