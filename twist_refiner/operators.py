# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect Twist Errors and Refine Twist: the two runs on the active armature's action.

Both take every setting the sidebar shows, so the redo panel (F9) offers the same choices;
a value not passed comes from the scene's Twist settings, and the values a run used are
written back to them, so the sidebar and the redo panel always show the same thing.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty

from . import anim_io, checks, preferences, properties, refine, results
from .core import engine
from .errors import TwistError

SETTINGS = ("threshold", "estimator", "frame_range", "max_interval", "min_confidence", "use_markers")
"""Operator properties mirrored by the scene's Twist settings (`Scene.twist_refiner`)."""


class _TwistRun:
    """Shared settings, poll and execute of Detect Twist Errors and Refine Twist."""

    bl_options = {"REGISTER", "UNDO"}

    # SKIP_SAVE: a value the caller did not pass comes from the scene settings, not the last run.
    threshold: properties.threshold_property(options={"SKIP_SAVE"})
    estimator: properties.estimator_property(options={"SKIP_SAVE"})
    frame_range: properties.frame_range_property(options={"SKIP_SAVE"})
    max_interval: properties.max_interval_property(options={"SKIP_SAVE"})
    min_confidence: properties.min_confidence_property(options={"SKIP_SAVE"})
    use_markers: properties.markers_property(options={"SKIP_SAVE"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return checks.poll(cls, checks.object_problem(context.active_object))

    def detect_only_run(self) -> bool:
        return True

    def _sync_settings(self, context: bpy.types.Context) -> None:
        """Unset values from the scene settings; then the values used back to the scene."""
        preferences.apply_defaults(context.scene, context)
        scene_settings = getattr(context.scene, "twist_refiner", None)
        if scene_settings is None:
            return
        for name in SETTINGS:
            if not self.properties.is_property_set(name):
                setattr(self, name, getattr(scene_settings, name))
            elif getattr(scene_settings, name) != getattr(self, name):
                setattr(scene_settings, name, getattr(self, name))

    def execute(self, context: bpy.types.Context) -> set[str]:
        self._sync_settings(context)
        obj = context.active_object
        settings = engine.RefineSettings(
            threshold=self.threshold,
            estimator=properties.estimator_key(self.estimator),
            max_interval=self.max_interval,
            min_confidence=self.min_confidence,
        )
        wm = context.window_manager
        wm.progress_begin(0.0, 1.0)
        try:
            summary = refine.refine_object(
                obj,
                scene=context.scene,
                settings=settings,
                frame_range=self.frame_range,
                detect_only=self.detect_only_run(),
                keep_original=True,
                report=self.report,
                progress=lambda done, total: wm.progress_update(done / max(total, 1)),
            )
        except TwistError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        if self.use_markers:
            results.add_markers(context.scene, anim_io.assigned_action(obj)[0])
        self.report({"INFO"}, summary.message)
        return {"FINISHED"}

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        for name in self.draw_settings():
            layout.prop(self, name)

    def draw_settings(self) -> tuple[str, ...]:
        return SETTINGS


class ANIM_OT_detect_twist(_TwistRun, bpy.types.Operator):
    """Find twist errors in the active armature's action and list them for review, without changing any key"""

    bl_idname = "anim.detect_twist"
    bl_label = "Detect Twist Errors"


class ANIM_OT_refine_twist(_TwistRun, bpy.types.Operator):
    """Remove twist errors from the active armature's rotation keys: the accepted intervals, or every \
flagged one when none was reviewed"""

    bl_idname = "anim.refine_twist"
    bl_label = "Refine Twist"

    detect_only: BoolProperty(
        name="Detect Only",
        description="Flag twist errors and store them for review without changing any key",
        default=False,
        options={"SKIP_SAVE"},
    )

    def detect_only_run(self) -> bool:
        return self.detect_only

    def draw_settings(self) -> tuple[str, ...]:
        return (*SETTINGS, "detect_only")


_classes = (ANIM_OT_detect_twist, ANIM_OT_refine_twist)
register, unregister = bpy.utils.register_classes_factory(_classes)
