# SPDX-License-Identifier: GPL-3.0-or-later
"""The animator's review, driven through the operators: detect, jump, accept/ignore, refine, clear."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

from tests.blender.helpers import ARM, INJECTED_FOR_REVIEW, LEG, bone_quats, error_degrees, snapshot
from twist_refiner import anim_io


def intervals_of(obj, bone: str):
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    return [(i, iv) for i, iv in enumerate(res.intervals) if iv.bone == bone]


def covers(iv, first: int, last: int) -> bool:
    return iv.frame_start <= first + 1 and iv.frame_end >= last - 1


def test_detect_flags_the_errors_and_changes_nothing(twisted_clip) -> None:
    obj, _clean = twisted_clip
    before = snapshot(obj, ("co",))
    assert bpy.ops.anim.refine_twist(detect_only=True) == {"FINISHED"}
    after = snapshot(obj, ("co",))
    assert before.keys() == after.keys() and all(np.array_equal(before[k], after[k]) for k in before)
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    assert res.detect_only and "nothing was changed" in res.summary
    for chain, (first, last, degrees) in INJECTED_FOR_REVIEW.items():
        hits = [iv for _i, iv in intervals_of(obj, chain.parent) if covers(iv, first, last)]
        flagged = [(iv.bone, iv.frame_start, iv.frame_end) for iv in res.intervals]
        assert hits, f"{chain.parent} {first}-{last} not flagged: {flagged}"
        assert abs(abs(hits[0].peak) - abs(degrees)) < 5.0
        assert not hits[0].applied and hits[0].state == "PENDING"


def test_clicking_a_row_jumps_to_the_interval_and_selects_the_bone(twisted_clip) -> None:
    obj, _clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True)
    index, iv = intervals_of(obj, LEG.parent)[0]
    assert bpy.ops.anim.twist_interval_select(index=index) == {"FINISHED"}
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    assert bpy.context.scene.frame_current == iv.frame_start
    assert res.active_index == index
    assert obj.data.bones.active.name == LEG.parent
    assert obj.mode == "POSE"
    holder = obj.pose.bones if "select" in bpy.types.PoseBone.bl_rna.properties else obj.data.bones
    assert [b.name for b in holder if b.select] == [LEG.parent]
    with pytest.raises(RuntimeError, match="No interval"):
        bpy.ops.anim.twist_interval_select(index=len(res.intervals))


@pytest.mark.parametrize("hidden_by", ["parent collection", "solo"])
def test_jumping_shows_a_bone_hidden_by_its_collections(twisted_clip, hidden_by: str) -> None:
    obj, _clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True)
    index, _iv = intervals_of(obj, LEG.parent)[0]
    collections = obj.data.collections
    outer, inner, other = collections.new("Outer"), collections.new("Legs"), collections.new("Other")
    inner.parent = outer
    for c in obj.data.collections_all:
        c.unassign(obj.data.bones[LEG.parent])
    inner.assign(obj.data.bones[LEG.parent])
    if hidden_by == "solo":
        other.is_solo = True
    else:
        outer.is_visible = False
    assert not inner.is_visible_effectively
    assert bpy.ops.anim.twist_interval_select(index=index) == {"FINISHED"}
    assert inner.is_visible_effectively and obj.data.bones.active.name == LEG.parent


def test_refine_corrects_accepted_intervals_only(twisted_clip) -> None:
    obj, clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True)
    arm_index = next(i for i, iv in intervals_of(obj, ARM.parent) if covers(iv, *INJECTED_FOR_REVIEW[ARM][:2]))
    leg_index = next(i for i, iv in intervals_of(obj, LEG.parent) if covers(iv, *INJECTED_FOR_REVIEW[LEG][:2]))
    assert bpy.ops.anim.twist_interval_review(index=arm_index, state="ACCEPTED") == {"FINISHED"}
    assert bpy.ops.anim.twist_interval_review(index=leg_index, state="IGNORED") == {"FINISHED"}

    leg_before = {n: bone_quats(obj, n)[1] for n in (LEG.parent, LEG.child)}
    assert bpy.ops.anim.refine_twist() == {"FINISHED"}

    first, last, _degrees = INJECTED_FOR_REVIEW[ARM]
    assert error_degrees(obj, clean, ARM.parent, first, last) < 1.0  # the accepted error is removed
    for name in (LEG.parent, LEG.child):  # the ignored one stays exactly as it was
        assert np.array_equal(bone_quats(obj, name)[1], leg_before[name])
    assert error_degrees(obj, clean, LEG.parent, *INJECTED_FOR_REVIEW[LEG][:2]) > 40.0

    arm_after = [iv for _i, iv in intervals_of(obj, ARM.parent) if covers(iv, first, last)]
    leg_after = [iv for _i, iv in intervals_of(obj, LEG.parent) if covers(iv, *INJECTED_FOR_REVIEW[LEG][:2])]
    assert arm_after[0].applied and arm_after[0].state == "ACCEPTED"
    assert not leg_after[0].applied and leg_after[0].state == "IGNORED"
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    assert res.summary.startswith("Refined") and not res.detect_only


def test_refine_without_review_corrects_everything(twisted_clip) -> None:
    obj, clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True)
    assert bpy.ops.anim.refine_twist() == {"FINISHED"}
    for chain, (first, last, _deg) in INJECTED_FOR_REVIEW.items():
        assert error_degrees(obj, clean, chain.parent, first, last) < 1.0


def test_accept_and_ignore_all(twisted_clip) -> None:
    obj, _clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True)
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    bpy.ops.anim.twist_interval_review(index=-1, state="IGNORED")
    assert {iv.state for iv in res.intervals} == {"IGNORED"}
    before = snapshot(obj, ("co",))
    bpy.ops.anim.refine_twist()  # everything ignored: nothing is corrected
    assert all(np.array_equal(before[k], v) for k, v in snapshot(obj, ("co",)).items())
    bpy.ops.anim.twist_interval_review(index=-1, state="PENDING")
    assert {iv.state for iv in res.intervals} == {"PENDING"}


def test_accept_all_leaves_rows_held_for_review_and_a_row_nothing_bounds_is_not_accepted(twisted_clip) -> None:
    obj, _clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True, min_confidence=1.0)
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    assert [iv.status for iv in res.intervals] == ["LOW_CONFIDENCE", "LOW_CONFIDENCE"]
    assert bpy.ops.anim.twist_interval_review(index=-1, state="ACCEPTED") == {"FINISHED"}
    assert [iv.state for iv in res.intervals] == ["PENDING", "PENDING"]  # held rows are accepted one by one
    assert bpy.ops.anim.twist_interval_review(index=1, state="ACCEPTED") == {"FINISHED"}
    assert [iv.state for iv in res.intervals] == ["PENDING", "ACCEPTED"]
    res.intervals[0].status = "TOO_LONG"  # an unreturned jump: no return bounds its offset
    with pytest.raises(RuntimeError, match=r"\(Flagged only: too long\) cannot be accepted: only a row held for"):
        bpy.ops.anim.twist_interval_review(index=0, state="ACCEPTED")
    assert res.intervals[0].state == "PENDING"
    assert bpy.ops.anim.twist_interval_review(index=0, state="IGNORED") == {"FINISHED"}
    assert res.intervals[0].state == "IGNORED"


def test_clear_removes_results_and_only_the_addons_markers(twisted_clip) -> None:
    obj, _clean = twisted_clip
    scene = bpy.context.scene
    scene.twist_refiner.use_markers = True
    scene.timeline_markers.new("Mine", frame=5)
    bpy.ops.anim.refine_twist(detect_only=True)
    action = anim_io.assigned_action(obj)[0]
    starts = {iv.frame_start for iv in action.twist_refiner_results.intervals}
    ours = [m for m in scene.timeline_markers if m.name.startswith("Twist ")]
    assert ours and {m.frame for m in ours} == starts
    assert bpy.ops.anim.twist_results_clear() == {"FINISHED"}
    assert len(action.twist_refiner_results.intervals) == 0 and action.twist_refiner_results.summary == ""
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("Mine", 5)]
    for op in (
        bpy.ops.anim.twist_results_clear,
        bpy.ops.anim.twist_interval_review,
        bpy.ops.anim.twist_interval_select,
    ):
        assert not op.poll()


def test_results_and_review_survive_save_and_reload(twisted_clip, tmp_path) -> None:
    obj, _clean = twisted_clip
    bpy.ops.anim.refine_twist(detect_only=True)
    bpy.ops.anim.twist_interval_review(index=0, state="ACCEPTED")
    bpy.ops.anim.twist_interval_review(index=1, state="IGNORED")

    def table(action):
        res = action.twist_refiner_results
        rows = [
            (
                iv.bone,
                iv.child,
                iv.frame_start,
                iv.frame_end,
                round(iv.peak, 4),
                round(iv.confidence, 4),
                iv.state,
                iv.applied,
            )
            for iv in res.intervals
        ]
        return rows, res.summary, res.detect_only, res.estimator

    saved = table(anim_io.assigned_action(obj)[0])
    name = obj.name
    path = str(tmp_path / "review.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]  # references from before the load are stale
    assert table(anim_io.assigned_action(obj)[0]) == saved
    assert len(saved[0]) >= 2 and saved[0][0][6] == "ACCEPTED" and saved[0][1][6] == "IGNORED"
