# SPDX-License-Identifier: GPL-3.0-or-later
"""What the animator meets before any key changes: menu entries, tooltips, units, redo panel.

Menus and the sidebar as drawn on screen are checked in a real window by tests/window; here
the registered classes themselves are read through Blender's RNA.
"""

from __future__ import annotations

import re

import bpy
import numpy as np
import pytest

from tests.blender.helpers import (
    ARM,
    INJECTED_FOR_REVIEW,
    LEG,
    bone_quats,
    error_degrees,
    inject,
    rotation_curves,
    run_batch,
    snapshot,
)
from twist_refiner import menus, operators

BUILTIN = {"rna_type", "name"}
"""RNA properties every struct or property group has, described by Blender itself."""


def _addon_structs() -> list:
    """Every RNA struct the add-on registered: operators, property groups, preferences, lists."""
    found = []
    for base in (bpy.types.Operator, bpy.types.PropertyGroup, bpy.types.AddonPreferences, bpy.types.UIList):
        stack = list(base.__subclasses__())
        while stack:
            cls = stack.pop()
            stack += cls.__subclasses__()
            if cls.__module__.startswith("twist_refiner.") and getattr(cls, "is_registered", False):
                found.append(cls)
    return found


def test_every_operator_and_property_has_a_description(addon) -> None:
    structs = _addon_structs()
    assert len(structs) >= 15, [c.__name__ for c in structs]
    missing, checked = [], 0
    for cls in structs:
        rna = cls.bl_rna
        if issubclass(cls, bpy.types.Operator):
            module, name = cls.bl_idname.split(".")
            rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
            if not rna.description.strip():
                missing.append(cls.__name__)
        declared = {name for base in cls.__mro__ for name in getattr(base, "__annotations__", {})}
        for prop in rna.properties:
            if prop.identifier in declared:
                checked += 1
                if not prop.description.strip():
                    missing.append(f"{cls.__name__}.{prop.identifier}")
    assert not missing, missing
    assert checked >= 40, checked


def test_detect_and_refine_have_their_own_names_tooltips_and_icons(addon) -> None:
    detect = bpy.ops.anim.detect_twist.get_rna_type()
    refine = bpy.ops.anim.refine_twist.get_rna_type()
    assert (detect.name, refine.name) == ("Detect Twist Errors", "Refine Twist")
    assert "without changing any key" in detect.description
    assert "Remove twist errors" in refine.description and detect.description != refine.description
    icons = bpy.types.UILayout.bl_rna.functions["operator"].parameters["icon"].enum_items.keys()
    assert menus.REFINE_ICON in icons and menus.REFINE_ICON not in ("CHECKMARK", menus.DETECT_ICON)
    edit = bpy.ops.anim.twist_chains_edit.get_rna_type()
    reset = bpy.ops.anim.twist_chains_reset.get_rna_type()
    assert edit.name == "Edit Chains" and "Replace" not in edit.description and edit.description != reset.description


def test_the_entries_sit_beside_blenders_curve_clean_up_menus(addon) -> None:
    for name in ("GRAPH_MT_channel", "DOPESHEET_MT_key", "VIEW3D_MT_object_animation"):
        assert menus.draw_entries in getattr(bpy.types, name)._dyn_ui_initialize(), name


def test_the_threshold_shows_its_unit_and_the_redo_panel_offers_every_sidebar_setting(addon) -> None:
    settings = bpy.types.Scene.bl_rna.properties["twist_refiner"].fixed_type.properties
    from twist_refiner import properties

    sidebar = {p.identifier for p in settings} - BUILTIN - set(properties.REVIEW_SETTINGS)
    for op in (bpy.ops.anim.detect_twist, bpy.ops.anim.refine_twist):
        props = op.get_rna_type().properties
        assert sidebar <= set(props.keys()), sidebar - set(props.keys())
        assert props["threshold"].name == "Threshold (°/s)"
        assert props["max_interval"].unit == "TIME_ABSOLUTE"
    assert set(operators.SETTINGS) == sidebar


def test_detect_changes_nothing_and_the_values_a_run_used_show_in_the_sidebar(twisted_clip) -> None:
    obj, _clean = twisted_clip
    scene = bpy.context.scene
    before = snapshot(obj, ("co",))
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        assert bpy.ops.anim.detect_twist(threshold=150.0, max_interval=1.5, use_markers=True) == {"FINISHED"}
    after = snapshot(obj, ("co",))
    assert before.keys() == after.keys() and all((before[k] == after[k]).all() for k in before)
    res = obj.animation_data.action.twist_refiner_results
    assert res.detect_only and len(res.intervals) == 2 and res.threshold == 150.0
    settings = scene.twist_refiner
    assert (settings.threshold, settings.max_interval, settings.use_markers) == (150.0, 1.5, True)
    assert any(m.name.startswith("Twist ") for m in scene.timeline_markers)
    # A value not passed comes from the sidebar.
    settings.threshold = 130.0
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        assert bpy.ops.anim.detect_twist() == {"FINISHED"}
    assert res.threshold == 130.0


def test_edit_chains_stores_the_automatic_chains(import_bvh, cmu_clip) -> None:
    obj = import_bvh(cmu_clip("09_03"), frames=(2, 121))
    chain_set = obj.data.twist_refiner_chains
    assert not chain_set.initialized
    with bpy.context.temp_override(object=obj, active_object=obj):
        assert bpy.ops.anim.twist_chains_edit() == {"FINISHED"}
    assert chain_set.initialized and len(chain_set.chains) >= 4


# --- honest results: what each row is, the frame-rate trap, the record of corrections -----------


def _run(obj, op, **props):
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        return op(**props)


def _rows(obj) -> list[tuple[str, int, int, str, str]]:
    res = obj.animation_data.action.twist_refiner_results
    return [(iv.bone, iv.frame_start, iv.frame_end, iv.status, iv.state) for iv in res.intervals]


@pytest.fixture
def long_error(import_bvh, cmu_clip):
    """CMU 02_01 (120 fps) imported with the importer's defaults (the scene stays at 24 fps), with a
    74-frame +95° twist error on the left arm: 0.6 s of capture, but 3.1 s at 24 fps."""
    obj = import_bvh(cmu_clip("02_01"), frames=(2, 301), update_scene_fps=False)
    assert bpy.context.scene.render.fps == 24
    clean = {n: bone_quats(obj, n)[1] for n in (ARM.parent, ARM.child)}
    inject(obj, ARM, 100, 173, 95.0)
    return obj, clean


def test_the_frame_rate_trap_is_explained_and_the_advice_works(long_error, capfd) -> None:
    obj, clean = long_error
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    arm = [iv for iv in res.intervals if iv.bone == "LeftArm"]
    assert arm and all(iv.status == "TOO_LONG" and not iv.applied for iv in arm), _rows(obj)
    assert "Longest Interval (2 s = 48 frames at 24 fps)" in arm[0].reason
    # The report and the panel say why and what to change.
    out = capfd.readouterr().out
    assert re.search(r"At [0-9, ]*120[0-9, or]* fps (they|it) would be", res.advice), res.advice
    assert (
        "Update Scene FPS off" in res.advice and "set Output Properties > Frame Rate to the capture rate" in res.advice
    )
    assert res.advice in out and "too long to correct" in res.summary
    assert error_degrees(obj, clean, "LeftArm", 100, 173) > 90.0  # nothing was changed there
    # Doing what it says corrects the error.
    bpy.context.scene.render.fps = 120
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    assert res.advice == ""
    assert error_degrees(obj, clean, "LeftArm", 100, 173) < 1.0
    assert any(iv.bone == "LeftArm" and iv.status == "CORRECTED" for iv in res.intervals), _rows(obj)


def test_each_row_says_what_it_is_and_pending_rows_are_not_skipped(twisted_clip) -> None:
    obj, clean = twisted_clip
    arm, leg = ARM, LEG
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    assert {status for *_rest, status, _state in _rows(obj)} == {"TO_CORRECT"}
    res = obj.animation_data.action.twist_refiner_results
    arm_index = next(i for i, iv in enumerate(res.intervals) if iv.bone == arm.parent)
    # One row accepted, the other left pending: both are corrected.
    assert _run(obj, bpy.ops.anim.twist_interval_review, index=arm_index, state="ACCEPTED") == {"FINISHED"}
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    for chain, (first, last, _deg) in INJECTED_FOR_REVIEW.items():
        assert error_degrees(obj, clean, chain.parent, first, last) < 1.0
    assert {(bone, status) for bone, _f, _l, status, _s in _rows(obj)} == {
        (arm.parent, "CORRECTED"),
        (leg.parent, "CORRECTED"),
    }
    # A second Refine finds nothing new, and keeps the record of what was corrected.
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    assert {(bone, status) for bone, _f, _l, status, _s in _rows(obj)} == {
        (arm.parent, "CORRECTED"),
        (leg.parent, "CORRECTED"),
    }
    assert all(iv.applied for iv in res.intervals)


def test_an_ignored_row_is_left_and_said_so(twisted_clip) -> None:
    obj, clean = twisted_clip
    leg = LEG
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    leg_index = next(i for i, iv in enumerate(res.intervals) if iv.bone == leg.parent)
    assert _run(obj, bpy.ops.anim.twist_interval_review, index=leg_index, state="IGNORED") == {"FINISHED"}
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    row = next(iv for iv in res.intervals if iv.bone == leg.parent)
    assert (row.status, row.applied, row.state) == ("IGNORED", False, "IGNORED")
    assert "1 ignored" in res.summary
    from twist_refiner import panels

    assert panels.status_counts(res.intervals) == "1 corrected, 1 ignored"
    assert error_degrees(obj, clean, leg.parent, *INJECTED_FOR_REVIEW[leg][:2]) > 40.0


def test_a_range_starting_inside_an_error_says_so(twisted_clip) -> None:
    obj, _clean = twisted_clip
    scene = bpy.context.scene
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = 38, 121  # the arm error is 30-45
    assert _run(obj, bpy.ops.anim.refine_twist, frame_range="PREVIEW") == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    arm = [iv for iv in res.intervals if iv.bone == ARM.parent]
    assert [iv.status for iv in arm] == ["RANGE_EDGE"], _rows(obj)
    assert "may lie before the start" in arm[0].reason and "widen the Frame Range" in arm[0].reason
    assert "cut by the frame range's edge" in res.summary


def test_a_real_roll_flip_is_listed_for_review_and_its_keys_left_as_they_were(import_bvh, cmu_clip) -> None:
    """CMU 05_15 as captured: the right upper arm's roll flips by 116° over frames 21-28 and by -45° over
    257-266, the elbow nearly straight and the hand turned back, each at a pace no paired jumps bound.
    Refine Twist lists both for review with their size and changes none of the arm's keys."""
    from twist_refiner import panels

    obj = import_bvh(cmu_clip("05_15"))
    before = snapshot(obj)
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    flips = [iv for iv in res.intervals if iv.status == "ROLL_FLIP"]
    assert [(iv.bone, iv.frame_start, iv.frame_end) for iv in flips] == [("RightArm", 21, 28), ("RightArm", 257, 266)]
    assert [round(iv.peak) for iv in flips] == [116, -45] and not any(iv.applied for iv in flips)
    assert all("roll flip" in iv.reason and "left as it is" in iv.reason for iv in flips)
    assert "2 left for review (roll flip)" in res.summary
    assert "2 left for review (roll flip)" in panels.status_counts(res.intervals)
    assert not [iv for iv in res.intervals if iv.bone == "RightArm" and iv.applied], _rows(obj)
    after = snapshot(obj)
    arm = [k for k in before if '"RightArm"' in k[0] or '"RightHand"' in k[0]]
    assert arm and all(np.array_equal(before[k], after[k]) for k in arm)


def test_a_level_held_across_a_roll_flip_is_listed_for_review_and_the_bent_arm_left_as_it_was(
    import_bvh, cmu_clip
) -> None:
    """CMU 05_06 as captured: the right upper arm's roll flips up at frames 333-346 and down at 530-538.
    Paired, they would hold 102° across the flip back at 355-365 and across 371-441, where the elbow
    bends to 135° and the roll is plain to see. Refine Twist lists the pair for review, as a roll flip
    (and the level of the earlier flip up at 219, held across the same flips, too), and the arm and
    hand there keep their keys."""
    obj = import_bvh(cmu_clip("05_06"))
    row = _refined_row_over(obj, ("RightArm", "RightHand"), 470, kept=(371, 441))
    assert (row.frame_start, row.frame_end, row.status, row.applied) == (333, 536, "ROLL_FLIP", False), _rows(obj)
    assert round(row.peak) == 102 and "flips inside it" in row.reason and "left as it is" in row.reason


def test_a_slight_level_held_for_long_is_listed_for_review_and_the_arm_left_as_it_was(import_bvh, cmu_clip) -> None:
    """CMU 05_15 as captured: the left upper arm's counter-twist steps by 4.5° at frame 255 and back at
    489, nearly two seconds apart. A few degrees of natural counter-twist come and go over that long,
    so Refine Twist lists the pair for review with its size and length, and the arm and hand between
    keep their keys."""
    from twist_refiner import panels

    obj = import_bvh(cmu_clip("05_15"))
    row = _refined_row_over(obj, ("LeftArm", "LeftHand"), 300, kept=(265, 480))
    assert (row.frame_start, row.frame_end, row.status, row.applied) == (255, 488, "SLIGHT", False), _rows(obj)
    assert "offset of 4.5° lasts 234 frames" in row.reason and "left as it is" in row.reason
    results = obj.animation_data.action.twist_refiner_results
    assert "1 left for review (slight and long)" in panels.status_counts(results.intervals)


def test_a_long_offset_the_twist_inside_outdoes_is_listed_for_review_and_the_arm_left_as_it_was(
    import_bvh, cmu_clip
) -> None:
    """CMU 05_04 as captured: the right upper arm's counter-twist steps by -20° at frame 604 and -72° at
    613, and back at 810. In between the elbow bends to 85° and straightens twice and the forearm turns
    with it, the counter-twist moving by more than those 87°: no level holds between the two ends.
    Refine Twist lists the pair for review with its size and length, and the arm and hand between keep
    their keys."""
    from twist_refiner import panels

    obj = import_bvh(cmu_clip("05_04"))
    row = _refined_row_over(obj, ("RightArm", "RightHand"), 700, kept=(640, 800))
    assert (row.frame_start, row.frame_end, row.status, row.applied) == (604, 810, "WANDERING", False), _rows(obj)
    assert "lasts 207 frames" in row.reason and "offset of 87.3°" in row.reason and "left as it is" in row.reason
    results = obj.animation_data.action.twist_refiner_results
    assert "1 left for review (level not held)" in panels.status_counts(results.intervals)


def _refined_row_over(obj, bones: tuple[str, str], frame: int, kept: tuple[int, int]):
    """Refine Twist on `obj`; the one row of the parent bone over `frame`, once the keys of both bones
    at frames kept[0]..kept[1] are checked to be exactly as they were."""
    before = {bone: bone_quats(obj, bone) for bone in bones}
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    for bone, (frames, quats) in before.items():
        after_frames, after = bone_quats(obj, bone)
        span = (frames >= kept[0]) & (frames <= kept[1])
        np.testing.assert_array_equal(after_frames, frames)
        assert span.sum() == kept[1] - kept[0] + 1 and np.array_equal(after[span], quats[span]), bone
    res = obj.animation_data.action.twist_refiner_results
    (row,) = [iv for iv in res.intervals if iv.bone == bones[0] and iv.frame_start <= frame <= iv.frame_end]
    return row


# --- non-destructive: strength, original take, A/B, restore ------------------------------------


def _child_global(obj, chain) -> np.ndarray:
    """The child's orientation in the parent's parent space (parent ⊗ rest ⊗ child), per frame."""
    from twist_refiner import rig
    from twist_refiner.core import quaternion as Q

    rest = rig.chain_geometry(obj.data, chain).child_rest
    parent = bone_quats(obj, chain.parent)[1]
    child = bone_quats(obj, chain.child)[1]
    return Q.multiply(Q.multiply(parent, rest), child)


def test_a_strength_below_one_corrects_in_part_with_eased_edges_and_keeps_the_child(twisted_clip) -> None:
    from twist_refiner.core import quaternion as Q

    obj, clean = twisted_clip
    arm = ARM
    first, last, degrees = INJECTED_FOR_REVIEW[arm]
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    row = next(iv for iv in res.intervals if iv.bone == arm.parent)
    row.strength, row.ease = 0.5, 3
    held = _child_global(obj, arm)
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    row = next(iv for iv in res.intervals if iv.bone == arm.parent)
    assert (row.status, row.applied, row.strength) == ("BLENDED", True, 0.5)
    assert "50% strength" in row.reason
    frames, parent = bone_quats(obj, arm.parent)
    error = np.degrees(Q.angle_between(parent, clean[arm.parent]))
    inside = (frames >= first) & (frames <= last)
    middle = (frames >= first + 4) & (frames <= last - 4)
    assert np.allclose(error[middle], 0.5 * degrees, atol=1.0)  # half the 60° error is kept
    assert error[frames == first][0] < 0.3 * degrees and error[frames == last][0] < 0.3 * degrees  # eased edges
    assert error[~inside].max() < 1e-3
    # The blended offset still goes through the exact correction: the child's global orientation is kept.
    assert np.degrees(Q.angle_between(_child_global(obj, arm), held)).max() < 1e-3


def test_minimum_confidence_flags_without_correcting(twisted_clip) -> None:
    obj, _clean = twisted_clip
    before = snapshot(obj, ("co",))
    assert _run(obj, bpy.ops.anim.refine_twist, min_confidence=1.0) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    assert {iv.status for iv in res.intervals} == {"LOW_CONFIDENCE"}
    assert all("below Minimum Confidence 1.00" in iv.reason and not iv.applied for iv in res.intervals)
    after = snapshot(obj, ("co",))
    assert all(np.array_equal(before[k], after[k]) for k in before)
    assert bpy.context.scene.twist_refiner.min_confidence == 1.0


def test_an_interval_held_for_review_and_accepted_is_corrected_the_others_left_as_they_were(twisted_clip) -> None:
    """Below Minimum Confidence both injected errors are only flagged. Accepting the arm's row in the
    review and refining again corrects it, the hand keeping its global orientation; the leg's row, not
    accepted, stays flagged with its keys as they were. A roll flip or a jump that never returns has no
    return to bound its offset: its Accept stays off (checked on the panel's rule)."""
    from twist_refiner import overlay, panels
    from twist_refiner.core import outcome
    from twist_refiner.core import quaternion as Q

    obj, clean = twisted_clip
    assert _run(obj, bpy.ops.anim.refine_twist, min_confidence=1.0) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    index = next(k for k, iv in enumerate(res.intervals) if iv.bone == ARM.parent)
    assert res.intervals[index].status == "LOW_CONFIDENCE"
    res.active_index = index
    assert _plot(obj).after_label == "unchanged"
    assert _run(obj, bpy.ops.anim.twist_interval_review, index=index, state="ACCEPTED") == {"FINISHED"}
    plan = "Refine Twist corrects 1 (1 accepted, 0 pending); 1 flagged only stay as they are"
    assert panels.refine_plan(res.intervals) == plan
    plot = _plot(obj)  # the twist plot previews the correction the accepted row will get
    assert plot.after_label == "preview"
    with bpy.context.temp_override(object=obj, active_object=obj):  # and the timeline shades it to correct
        shade = overlay.shade_rects(bpy.context)[index][2]
    assert shade[:3] == overlay.STATUS_COLORS["to_correct"][:3]
    assert abs(_level(plot.after.parent, plot.after.frames, plot.first, plot.last)) < 3.0
    before, held = snapshot(obj, ("co",)), _child_global(obj, ARM)
    assert _run(obj, bpy.ops.anim.refine_twist, min_confidence=1.0) == {"FINISHED"}
    arm = next(iv for iv in res.intervals if iv.bone == ARM.parent)
    leg = next(iv for iv in res.intervals if iv.bone == LEG.parent)
    assert (arm.status, arm.state, arm.applied) == ("CORRECTED", "ACCEPTED", True), _rows(obj)
    assert arm.reason.startswith("accepted in the review: the offset was removed")
    assert (leg.status, leg.applied) == ("LOW_CONFIDENCE", False), _rows(obj)
    first, last, _degrees = INJECTED_FOR_REVIEW[ARM]
    assert error_degrees(obj, clean, ARM.parent, first, last) < 1.0
    assert np.degrees(Q.angle_between(_child_global(obj, ARM), held)).max() < 1e-3
    after = snapshot(obj, ("co",))
    legs = [k for k in before if f'"{LEG.parent}"' in k[0] or f'"{LEG.child}"' in k[0]]
    assert legs and all(np.array_equal(before[k], after[k]) for k in legs)
    assert [s for s in outcome.FLAGGED_ONLY if outcome.refine_corrects(s, "ACCEPTED")] == list(outcome.ACCEPTABLE)
    assert not outcome.refine_corrects("roll_flip", "ACCEPTED") and not outcome.refine_corrects("too_long", "ACCEPTED")


def test_the_original_take_is_kept_compared_and_restored_after_save_and_reopen(twisted_clip, tmp_path) -> None:
    obj, clean = twisted_clip
    arm = ARM
    name, object_name = obj.animation_data.action.name, obj.name
    twisted_keys = snapshot(obj, ("co",))
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    refined_keys = snapshot(obj, ("co",))
    kept = obj.animation_data.action.twist_refiner_results.original
    assert kept is not None and kept.name == name + " [original]" and kept.use_fake_user
    assert len(kept.twist_refiner_results.intervals) == 0
    # A second run keeps the same original: the take from before the first one.
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    assert len([a for a in bpy.data.actions if a.name.endswith(" [original]")]) == 1

    path = str(tmp_path / "refined.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[object_name]
    assert snapshot(obj, ("co",)).keys() == refined_keys.keys()

    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        assert bpy.ops.anim.twist_compare_original() == {"FINISHED"}  # A/B: the original plays
        assert obj.animation_data.action.name == name + " [original]"
        keys_now = snapshot(obj, ("co",))
        assert all(np.array_equal(twisted_keys[k], keys_now[k]) for k in twisted_keys)
        assert error_degrees(obj, clean, arm.parent, *INJECTED_FOR_REVIEW[arm][:2]) > 50.0
        assert not bpy.ops.anim.detect_twist.poll() and not bpy.ops.anim.refine_twist.poll()
        assert bpy.ops.anim.twist_interval_select.poll()  # the results are still the refined action's
        assert bpy.ops.anim.twist_compare_original() == {"FINISHED"}  # and back
        assert obj.animation_data.action.name == name
        assert error_degrees(obj, clean, arm.parent, *INJECTED_FOR_REVIEW[arm][:2]) < 1.0

        assert bpy.ops.anim.twist_restore_original() == {"FINISHED"}
    action = obj.animation_data.action
    assert action.name == name and not action.use_fake_user
    assert [a.name for a in bpy.data.actions] == [name]
    keys_now = snapshot(obj, ("co",))
    assert all(np.array_equal(twisted_keys[k], keys_now[k]) for k in twisted_keys)
    res = action.twist_refiner_results
    assert len(res.intervals) == 2 and {iv.status for iv in res.intervals} == {"TO_CORRECT"}
    assert res.original is None and res.refined is None


def test_a_second_refine_works_from_the_original_unless_the_keys_were_edited(twisted_clip) -> None:
    obj, clean = twisted_clip
    arm, leg = ARM, LEG
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    # Ignored after it was corrected: the next Refine puts the original keys back there.
    leg_index = next(i for i, iv in enumerate(res.intervals) if iv.bone == leg.parent)
    assert _run(obj, bpy.ops.anim.twist_interval_review, index=leg_index, state="IGNORED") == {"FINISHED"}
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    assert res.summary.endswith("(from the original take)")
    assert error_degrees(obj, clean, leg.parent, *INJECTED_FOR_REVIEW[leg][:2]) > 40.0
    assert error_degrees(obj, clean, arm.parent, *INJECTED_FOR_REVIEW[arm][:2]) < 1.0
    assert {(iv.bone, iv.status) for iv in res.intervals} == {(arm.parent, "CORRECTED"), (leg.parent, "IGNORED")}
    # A hand edit on a chain bone: the keys are refined as they are now, the edit stays.
    fc = rotation_curves(obj, arm.parent)[0]
    fc.keyframe_points[5].co.y += 0.2
    fc.update()
    edited = fc.keyframe_points[5].co.y
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    assert not res.summary.endswith("(from the original take)")
    assert fc.keyframe_points[5].co.y == edited


# --- the picture: the twist plot's series and the shading ------------------------------------


def _level(series_values, frames, first, last) -> float:
    """How far the values inside first..last sit from those just outside (degrees)."""
    inside = (frames >= first + 2) & (frames <= last - 2)
    outside = ((frames >= first - 6) & (frames < first - 1)) | ((frames > last + 1) & (frames <= last + 6))
    return float(np.median(series_values[inside]) - np.median(series_values[outside]))


def _plot(obj):
    """The twist plot of the active row of `obj`'s results, as the overlay would draw it."""
    from twist_refiner import overlay

    with bpy.context.temp_override(object=obj, active_object=obj):
        return overlay.plot_for(bpy.context)


def test_the_plot_shows_the_twist_level_shift_before_and_its_removal_after(twisted_clip) -> None:
    obj, _clean = twisted_clip
    arm = ARM
    first, last, degrees = INJECTED_FOR_REVIEW[arm]
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    res.active_index = next(i for i, iv in enumerate(res.intervals) if iv.bone == arm.parent)
    plot = _plot(obj)
    assert plot is not None and plot.after_label == "preview" and (plot.first, plot.last) == (first, last)
    frames = plot.before.frames
    assert frames[0] < first - 5 and frames[-1] > last + 5  # the interval with context on both sides
    assert _level(plot.before.parent, frames, first, last) == pytest.approx(degrees, abs=3.0)
    assert _level(plot.before.child, frames, first, last) == pytest.approx(-degrees, abs=3.0)
    assert abs(_level(plot.after.parent, frames, first, last)) < 3.0  # the preview removes it
    assert _run(obj, bpy.ops.anim.refine_twist) == {"FINISHED"}
    plot = _plot(obj)
    assert plot.after_label == "after"
    assert _level(plot.before.parent, frames, first, last) == pytest.approx(degrees, abs=3.0)  # the kept original
    assert abs(_level(plot.after.parent, frames, first, last)) < 3.0


def test_the_shading_covers_each_interval_in_its_status_colour(long_error, capfd) -> None:
    from twist_refiner import overlay

    obj, _clean = long_error
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    with bpy.context.temp_override(object=obj, active_object=obj):
        rects = overlay.shade_rects(bpy.context)
    assert [(x0, x1) for x0, x1, _c in rects] == [(iv.frame_start - 0.5, iv.frame_end + 0.5) for iv in res.intervals]
    flagged = [color for (_x0, _x1, color), iv in zip(rects, res.intervals, strict=True) if iv.status == "TOO_LONG"]
    assert flagged and all(color[:3] == overlay.FLAGGED_COLOR[:3] for color in flagged)
    capfd.readouterr()
    bpy.context.scene.twist_refiner.show_shading = False  # its update callback redraws the editors
    res.active_index = len(res.intervals) - 1
    assert "Traceback" not in "".join(capfd.readouterr())
    with bpy.context.temp_override(object=obj, active_object=obj):
        assert overlay.shade_rects(bpy.context) == []
    assert len(overlay._handlers) == 3  # shading in two editors, the plot in the Graph Editor


# --- export --------------------------------------------------------------------------------------


def test_export_writes_the_batch_reports_schema_as_json_and_csv(twisted_clip, tmp_path) -> None:
    import csv
    import json

    from twist_refiner.pipeline import report

    obj, _clean = twisted_clip
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    leg_index = next(i for i, iv in enumerate(res.intervals) if iv.bone == LEG.parent)
    res.intervals[leg_index].state = "IGNORED"
    blend = tmp_path / "take.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        assert bpy.ops.anim.twist_results_export(filepath=str(tmp_path / "take.json")) == {"FINISHED"}
        assert bpy.ops.anim.twist_results_export(filepath=str(tmp_path / "take.csv"), file_format="CSV") == {"FINISHED"}
    exported = json.loads((tmp_path / "take.json").read_text())
    record = report.FileRecord.from_json(exported["files"][0])  # the schema's own reader takes it
    assert [(iv.bone, iv.status) for iv in record.intervals] == [
        (iv.bone, "ignored" if i == leg_index else "to_correct") for i, iv in enumerate(res.intervals)
    ]
    assert record.armatures[0].object == obj.name and record.counts.intervals == len(res.intervals)

    # The batch's own report of the same file has the same keys at every level.
    done = run_batch(blend, "--output", tmp_path / "out", "--detect-only", "--report", tmp_path / "batch.json")
    assert done.returncode == 0, done.stdout + done.stderr
    batch = json.loads((tmp_path / "batch.json").read_text())
    assert set(exported) == set(batch)
    ours, theirs = exported["files"][0], batch["files"][0]
    assert set(ours) == set(theirs)
    assert set(ours["armatures"][0]) == set(theirs["armatures"][0])
    assert set(ours["intervals"][0]) == set(theirs["intervals"][0])
    assert [(iv["bone"], iv["first_frame"], iv["last_frame"]) for iv in ours["intervals"]] == [
        (iv["bone"], iv["first_frame"], iv["last_frame"]) for iv in theirs["intervals"]
    ]

    with open(tmp_path / "take.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == report.CSV_FIELDS
    assert [(r["bone"], int(r["first_frame"]), r["status"]) for r in rows] == [
        (iv["bone"], iv["first_frame"], iv["status"]) for iv in ours["intervals"]
    ]


def test_go_to_interval_sets_the_preview_range_only_when_asked(twisted_clip) -> None:
    from twist_refiner import review

    obj, _clean = twisted_clip
    scene = bpy.context.scene
    assert _run(obj, bpy.ops.anim.detect_twist) == {"FINISHED"}
    res = obj.animation_data.action.twist_refiner_results
    scene.use_preview_range = False
    assert _run(obj, bpy.ops.anim.twist_interval_select, index=1) == {"FINISHED"}
    assert not scene.use_preview_range and scene.frame_current == res.intervals[1].frame_start
    scene.twist_refiner.jump_sets_preview = True
    assert _run(obj, bpy.ops.anim.twist_interval_select, index=1) == {"FINISHED"}
    iv = res.intervals[1]
    margin = review.PREVIEW_MARGIN
    assert scene.use_preview_range
    assert (scene.frame_preview_start, scene.frame_preview_end) == (iv.frame_start - margin, iv.frame_end + margin)
