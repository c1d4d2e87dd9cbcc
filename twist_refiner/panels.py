# SPDX-License-Identifier: GPL-3.0-or-later
"""The "Twist" sidebar tab, in the 3D Viewport, the Graph Editor and the Dope Sheet.

One set of panel classes is written once (the mixins below) and subclassed for each editor,
because Blender binds a panel class to one space type. `draw()` only reads: results come
from what the last run stored on the action, chains from the armature (automatic detection
is computed on the fly, never stored, while the list is automatic).
"""

from __future__ import annotations

import textwrap

import bpy
import numpy as np
from bpy.props import EnumProperty

from . import anim_io, checks, menus, original, overrides, refine, rig, rig_chains
from .core import outcome
from .core.chains import Chain
from .core.text import plural

EDITORS = (("VIEW3D", "VIEW_3D"), ("GRAPH", "GRAPH_EDITOR"), ("DOPESHEET", "DOPESHEET_EDITOR"))
"""(class name prefix, space type) of the editors whose sidebar gets the tab."""

STATE_ICONS = {"PENDING": "RADIOBUT_OFF", "ACCEPTED": "CHECKMARK", "IGNORED": "CANCEL"}

MAX_WARNINGS = 3
"""Warnings of the last run shown above the results list (all are in the run's report)."""

COLUMNS = (("Frames", 0.42), ("Bone", 0.5), ("Peak", 1.0))
"""Results list columns: (header, share of what is left of the row after the columns before it)."""


def row_icon(item) -> str:
    """The icon that says what a row is: corrected, flagged only, ignored, or its review state."""
    status = item.status.lower()
    if item.state == "IGNORED" or status == "ignored":
        return "CANCEL"
    if not outcome.refine_corrects(status, item.state):  # ignored rows are answered above
        return "ERROR"
    if status == "blended":
        return "MOD_OPACITY"
    if status == "corrected":
        return "CHECKBOX_HLT"
    return STATE_ICONS.get(item.state, "NONE")


def status_counts(intervals) -> str:
    """ "1 corrected, 1 corrected in part, 1 ignored": what the rows are, in list order of statuses."""
    counts: dict[str, int] = {}
    for iv in intervals:
        status = "ignored" if iv.state == "IGNORED" and not iv.applied else iv.status.lower()
        counts[status] = counts.get(status, 0) + 1
    phrases = {**outcome.STATUS_PHRASES, "to_correct": "to correct"}
    return ", ".join(f"{counts[s]} {phrases[s]}" for s in outcome.STATUS_LABELS if s in counts)


def refine_plan(intervals) -> str:
    """What Refine Twist will do with the stored intervals, for the line above the list."""
    todo = [iv for iv in intervals if outcome.refine_corrects(iv.status.lower(), iv.state)]
    accepted = sum(iv.state == "ACCEPTED" for iv in todo)
    ignored = sum(iv.state == "IGNORED" for iv in intervals)
    flagged = len(intervals) - len(todo) - ignored
    text = f"Refine Twist corrects {len(todo)} ({accepted} accepted, {len(todo) - accepted} pending)"
    left = [f"{n} {what}" for n, what in ((ignored, "ignored"), (flagged, "flagged only")) if n]
    return text + ("; " + " and ".join(left) + " stay as they are" if left else "")


def column_headers(layout: bpy.types.UILayout) -> None:
    """Headers over the results list, split as its rows are."""
    row = layout.row(align=True)
    row.label(text="", icon="BLANK1")
    split = row.split(factor=COLUMNS[0][1], align=True)
    split.label(text=COLUMNS[0][0])
    split = split.split(factor=COLUMNS[1][1], align=True)
    split.label(text=COLUMNS[1][0])
    sub = split.row(align=True)
    sub.alignment = "RIGHT"
    sub.label(text="Peak")
    sub.label(text="", icon="BLANK1")


def active_action(context: bpy.types.Context) -> bpy.types.Action | None:
    """The action whose results are shown: the assigned one, or the refined one while its
    original is played for comparison."""
    obj = checks.active_armature(context)
    return original.results_action(obj) if obj is not None else None


def threshold_hint(scene: bpy.types.Scene) -> str:
    """What the per-second threshold means between two frames at the scene's rate."""
    fps = refine.scene_fps(scene)
    return f"= {scene.twist_refiner.threshold / fps:.2g}° per frame at {fps:.4g} fps"


def interval_hint(scene: bpy.types.Scene) -> str:
    """The Longest Interval in frames at the scene's rate: where a wrong scene rate shows."""
    fps = refine.scene_fps(scene)
    return f"= {round(scene.twist_refiner.max_interval * fps)} frames at {fps:.4g} fps"


def wrapped_label(layout: bpy.types.UILayout, context: bpy.types.Context, text: str, icon: str = "NONE") -> None:
    """A label broken into lines that fit the sidebar's width."""
    width = context.region.width if context.region is not None else 300
    scale = context.preferences.system.ui_scale or 1.0  # 0 when Blender runs without a display
    # The region includes the tab strip; the text starts after the margins, a box's border and an
    # icon: about 70 px at 1x, and the interface font is about 6 px a character.
    chars = max(20, int((width - 70 * scale) / (6.0 * scale)))
    col = layout.column(align=True)
    for i, line in enumerate(textwrap.wrap(text, chars) or [""]):
        col.label(text=line, icon=icon if i == 0 else "BLANK1" if icon != "NONE" else "NONE")


def automatic_label(chain: Chain) -> str:
    """An automatic chain as the panel lists it: a limb's hinge form is used where its action's
    middle bone does not twist, and its direct chain otherwise (`core.chain_forms`)."""
    if not chain.middle:
        return f"{chain.parent} > {chain.child}"
    hinges = ", ".join(chain.middle)
    return f"{chain.label} (across the hinge where {hinges} does not twist)"


class TWIST_UL_chains(bpy.types.UIList):
    """The stored chains: enable checkbox and parent > child > grandchild."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        problem = rig.chain_problem(data.id_data, item.parent, item.child, item.grandchild)
        text = f"{item.parent or '?'} > {item.child or '?'}" + (f" > {item.grandchild}" if item.grandchild else "")
        if item.form == "HINGE":
            text += " (across the hinge)"
        row.label(text=text, icon="ERROR" if problem else "BONE_DATA")


class TWIST_UL_intervals(bpy.types.UIList):
    """Flagged intervals: frames first (so a narrow sidebar cuts the bone name, never the frames),
    click them to go there; accept or ignore on the right. The active row's details are below the list."""

    sort_key: EnumProperty(
        name="Sort By",
        description="Order of the list: by first frame, by size of the offset, or most certain first",
        items=(
            ("FRAME", "Frame", "Sort by first frame"),
            ("PEAK", "Peak", "Largest offset first"),
            ("CONFIDENCE", "Confidence", "Most certain first"),
        ),
        default="FRAME",
    )

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text="", icon=row_icon(item))
        split = row.split(factor=COLUMNS[0][1], align=True)
        op = split.operator("anim.twist_interval_select", text=f"{item.frame_start}-{item.frame_end}", emboss=False)
        op.index = index
        split = split.split(factor=COLUMNS[1][1], align=True)
        split.label(text=item.bone)
        sub = split.row(align=True)
        sub.alignment = "RIGHT"
        sub.label(text=f"{item.peak:+.0f}°")
        # One toggle per row keeps the frames and the peak readable at the sidebar's default width;
        # Accept is in the box below the list, for the active row.
        ignored = item.state == "IGNORED"
        op = sub.operator("anim.twist_interval_review", text="", icon="CANCEL", depress=ignored)
        op.index = index
        op.state = "PENDING" if ignored else "IGNORED"

    def draw_filter(self, context, layout):
        row = layout.row(align=True)
        row.prop(self, "filter_name", text="")
        row.prop(self, "use_filter_invert", text="", icon="ARROW_LEFTRIGHT")
        row = layout.row(align=True)
        row.prop(self, "sort_key", expand=True)
        row.prop(self, "use_filter_sort_reverse", text="", icon="SORT_ASC")

    def filter_items(self, context, data, propname):
        """Name filter on the bone, and a stable sort by frame, |peak| or confidence (read in bulk)."""
        items = getattr(data, propname)
        flags = bpy.types.UI_UL_list.filter_items_by_name(self.filter_name, self.bitflag_filter_item, items, "bone")
        n = len(items)
        if n == 0:
            return flags, []
        attr = {"FRAME": "frame_start", "PEAK": "peak", "CONFIDENCE": "confidence"}[self.sort_key]
        values = np.empty(n, dtype=np.int32 if attr == "frame_start" else np.float32)
        items.foreach_get(attr, values)
        key = values if attr == "frame_start" else -np.abs(values)
        order = np.argsort(key, kind="stable")
        new_order = np.empty(n, dtype=np.int64)
        new_order[order] = np.arange(n)
        return flags, new_order.tolist()


def draw_compare(layout: bpy.types.UILayout, playing_original: bool) -> None:
    """A/B against the kept original take, and the way back to it."""
    box = layout.box()
    row = box.row(align=True)
    row.operator(
        "anim.twist_compare_original",
        text="Original (A/B)" if playing_original else "Refined (A/B)",
        icon="HIDE_OFF" if playing_original else "FORCE_VORTEX",
        depress=playing_original,
    )
    row.operator("anim.twist_restore_original", text="Restore", icon="LOOP_BACK")


def interval_details(layout: bpy.types.UILayout, context: bpy.types.Context, item, index: int) -> None:
    """The active interval in full: chain, frames, peak, confidence, what it is and why."""
    col = layout.box().column(align=True)
    status = item.status.lower()
    col.label(text=outcome.STATUS_LABELS.get(status, status), icon=row_icon(item))
    col.label(text=f"{item.bone} > {item.child}", icon="BONE_DATA")
    frames = item.frame_end - item.frame_start + 1
    if item.frame_start == item.frame_end and status in outcome.FLAGGED_ONLY:
        col.label(text=f"Jump at frame {item.frame_start}: {item.peak:+.1f}°")
    else:
        col.label(text=f"Frames {item.frame_start}-{item.frame_end} ({plural(frames, 'frame')})")
        col.label(text=f"Peak offset {item.peak:+.1f}°")
    col.label(text=f"Confidence {item.confidence:.2f}")
    if status not in outcome.FLAGGED_ONLY and item.state != "IGNORED":
        row = col.row(align=True)
        row.prop(item, "strength", slider=True)
        sub = row.row(align=True)
        sub.enabled = item.strength < 1.0
        sub.prop(item, "ease", text="Ease")
    if item.reason:
        wrapped_label(col, context, item.reason[0].upper() + item.reason[1:])
    row = col.row(align=True)
    for state, text, icon in (("ACCEPTED", "Accept", "CHECKMARK"), ("IGNORED", "Ignore", "CANCEL")):
        button = row.row(align=True)
        button.enabled = state == "IGNORED" or outcome.refine_corrects(status, state)
        op = button.operator("anim.twist_interval_review", text=text, icon=icon, depress=item.state == state)
        op.index = index
        op.state = "PENDING" if item.state == state else state


class _TwistPanel:
    bl_region_type = "UI"
    bl_category = "Twist"


class TwistMainPanel(_TwistPanel):
    """Active armature and action, Detect / Refine Twist / Clear, and what the last run did."""

    bl_label = "Twist Refiner"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = checks.active_armature(context)
        if obj is None:
            layout.label(text="Select an armature to refine its action", icon="INFO")
            return
        action = anim_io.assigned_action(obj)[0]
        col = layout.column(align=True)
        for kind, name, icon in (
            ("Armature", obj.name, "ARMATURE_DATA"),
            ("Action", action.name if action else "none", "ACTION" if action else "ERROR"),
        ):
            split = col.split(factor=0.36, align=True)
            split.label(text=kind)
            split.label(text=name, icon=icon)
        reason = checks.run_problem(context)
        row = layout.row(align=True)
        row.enabled = reason is None
        row.operator("anim.detect_twist", text="Detect", icon=menus.DETECT_ICON)
        row.operator("anim.refine_twist", text="Refine Twist", icon=menus.REFINE_ICON)
        shown = action
        action = active_action(context)
        clear = layout.row()
        clear.enabled = action is not None and len(action.twist_refiner_results.intervals) > 0
        clear.operator("anim.twist_results_clear", text="Clear", icon="X")
        if original.original_of(action) is not None:
            draw_compare(layout, playing_original=shown is not action)
        if reason is not None:
            wrapped_label(layout, context, reason, icon="ERROR")
            return
        for note in overrides.notes(obj, rig_chains.chains_for_object(obj))[:MAX_WARNINGS]:
            wrapped_label(layout, context, note, icon="ERROR")  # said before a run changes anything
        if action is not None:
            res = action.twist_refiner_results
            if res.advice:
                wrapped_label(layout.box(), context, res.advice, icon="ERROR")
            if len(res.intervals) and res.detect_only:
                wrapped_label(layout, context, refine_plan(res.intervals), icon="INFO")


class TwistSettingsPanel(_TwistPanel):
    """Threshold (with its meaning at the scene's frame rate), estimator and range."""

    bl_label = "Settings"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.twist_refiner
        col = layout.column()
        col.prop(settings, "threshold")
        col.label(text=threshold_hint(context.scene))
        col.prop(settings, "estimator")
        col.prop(settings, "frame_range")
        col.prop(settings, "max_interval")
        col.label(text=interval_hint(context.scene))
        col.prop(settings, "min_confidence")
        col.prop(settings, "use_markers")


class TwistChainsPanel(_TwistPanel):
    """The chains of the active armature: automatic until edited, then the stored list."""

    bl_label = "Chains"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return checks.active_armature(context) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        armature = checks.active_armature(context).data
        chain_set = armature.twist_refiner_chains
        if not chain_set.initialized:
            found = rig_chains.detect(armature)
            wrapped_label(layout, context, "Automatic: " + found.message, icon="AUTO" if found.chains else "ERROR")
            col = layout.column(align=True)
            for chain in found.with_hinges():
                col.label(text=automatic_label(chain), icon="BONE_DATA")
            row = layout.row(align=True)
            row.operator("anim.twist_chains_edit", text="Edit Chains", icon="GREASEPENCIL")
            row.operator("anim.twist_chain_add", text="", icon="ADD")
            return
        row = layout.row()
        row.template_list("TWIST_UL_chains", "", chain_set, "chains", chain_set, "active_index", rows=4)
        col = row.column(align=True)
        col.operator("anim.twist_chain_add", text="", icon="ADD")
        col.operator("anim.twist_chain_remove", text="", icon="REMOVE")
        col.separator()
        col.operator("anim.twist_chains_reset", text="", icon="FILE_REFRESH")
        if 0 <= chain_set.active_index < len(chain_set.chains):
            item = chain_set.chains[chain_set.active_index]
            box = layout.column(align=True)
            box.prop_search(item, "parent", armature, "bones", text="Parent")
            box.prop_search(item, "child", armature, "bones", text="Child")
            box.prop_search(item, "grandchild", armature, "bones", text="Grandchild")
            box.prop(item, "form")
        for problem in rig_chains.chain_problems(armature)[:3]:
            wrapped_label(layout, context, problem, icon="ERROR")
        if not len(chain_set.chains):
            wrapped_label(layout, context, "No chains: add one, or reset to automatic detection", icon="INFO")


class TwistResultsPanel(_TwistPanel):
    """The stored intervals of the action's last run, for review."""

    bl_label = "Results"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return checks.active_armature(context) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        action = active_action(context)
        if action is None:
            layout.label(text="No action", icon="INFO")
            return
        res = action.twist_refiner_results
        if not len(res.intervals):
            wrapped_label(layout, context, res.summary or "No results yet: press Detect", icon="INFO")
            return
        wrapped_label(layout, context, res.summary, icon="CHECKMARK" if not res.detect_only else "VIEWZOOM")
        for warning in [w for w in res.warnings.splitlines() if w != res.advice][:MAX_WARNINGS]:
            wrapped_label(layout, context, warning, icon="ERROR")
        layout.label(text=status_counts(res.intervals))
        column_headers(layout)
        layout.template_list("TWIST_UL_intervals", "", res, "intervals", res, "active_index", rows=6)
        row = layout.row(align=True)
        for name in ("show_plot", "show_shading", "jump_sets_preview"):
            row.prop(context.scene.twist_refiner, name, toggle=True)
        if 0 <= res.active_index < len(res.intervals):
            interval_details(layout, context, res.intervals[res.active_index], res.active_index)
        row = layout.row(align=True)
        for state, text, icon in (
            ("ACCEPTED", "Accept All", "CHECKMARK"),
            ("IGNORED", "Ignore All", "CANCEL"),
            ("PENDING", "Reset", "LOOP_BACK"),
        ):
            op = row.operator("anim.twist_interval_review", text=text, icon=icon)
            op.index = -1
            op.state = state
        layout.operator("anim.twist_results_export", text="Export...", icon="EXPORT")


PANELS = (
    ("", TwistMainPanel),
    ("_settings", TwistSettingsPanel),
    ("_chains", TwistChainsPanel),
    ("_results", TwistResultsPanel),
)
"""(class name suffix, mixin): the first is the parent, the others its sub-panels."""


def _editor_panels(prefix: str, space: str) -> list[type]:
    """The panel classes of one editor, e.g. GRAPH_PT_twist_refiner and its sub-panels."""
    parent_id = f"{prefix}_PT_twist_refiner"
    classes = []
    for suffix, mixin in PANELS:
        name = parent_id + suffix
        attrs = {"bl_idname": name, "bl_space_type": space, "__doc__": mixin.__doc__}
        if suffix:
            attrs["bl_parent_id"] = parent_id
            attrs["bl_options"] = {"DEFAULT_CLOSED"} if suffix == "_settings" else set()
        classes.append(type(name, (mixin, bpy.types.Panel), attrs))
    return classes


panel_classes = [cls for prefix, space in EDITORS for cls in _editor_panels(prefix, space)]
_classes = (TWIST_UL_chains, TWIST_UL_intervals, *panel_classes)
register, unregister = bpy.utils.register_classes_factory(_classes)
