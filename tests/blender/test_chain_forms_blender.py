# SPDX-License-Identifier: GPL-3.0-or-later
"""Each limb's form decided from the rig and the action, in Blender: the batch on both BVH
paths, the Detect operator and Reset Chains give the chains across CMU's elbow and knee, and
keep a rig whose forearms and shins twist direct."""

from __future__ import annotations

import json

import bpy
import numpy as np
import pytest

from tests.blender.helpers import run_batch
from tests.core.helpers import HINGE_EVENT, hinge_event_outcome, twisted_walk_file
from twist_refiner import anim_io, rig_chains
from twist_refiner.core import bvh as B
from twist_refiner.core import sample


@pytest.mark.parametrize("path", [[], ["--bvh-through-blender"]], ids=["bvh path", "through blender"])
def test_batch_default_run_fixes_the_real_elbow_flip(cmu_clip, tmp_path, path):
    name, _parent, first, last = HINGE_EVENT
    src = cmu_clip(name)
    out_dir, report = tmp_path / "out", tmp_path / "report.json"
    result = run_batch(src, "--output", out_dir, "--report", report, *path)
    assert result.returncode == 0, result.stdout + result.stderr
    record = json.loads(report.read_text())["files"][0]
    seen = hinge_event_outcome(src, out_dir / f"{name}.bvh", record)
    assert seen.chain is not None and seen.chain["form"] == "hinge" and seen.chain["middle"] == ["RightForeArm"]
    assert seen.interval is not None and seen.interval["corrected"], record["intervals"]
    assert seen.interval["first_frame"] <= first + 1 and seen.interval["last_frame"] >= last
    assert seen.arm_moved > 100 and seen.hand_moved <= 0.1 and not seen.forearm_changed


def test_batch_keeps_twisting_forearms_direct(tmp_path):
    src = twisted_walk_file(tmp_path / "walk.bvh")
    report = tmp_path / "report.json"
    result = run_batch(src, "--output", tmp_path / "out", "--report", report, "--bvh-through-blender")
    assert result.returncode == 0, result.stdout + result.stderr
    entry = json.loads(report.read_text())["files"][0]["armatures"][0]
    assert len(entry["chains"]) == 10 and {c["form"] for c in entry["chains"]} == {"direct"}
    assert "across a hinge" not in entry["message"]


def test_detect_and_reset_take_the_hinge_form_on_cmu(import_bvh, cmu_clip, capsys):
    name, parent, first, last = HINGE_EVENT
    obj = import_bvh(cmu_clip(name), frames=(300, 600))  # file frame 434 is scene frame 135
    assert bpy.ops.anim.detect_twist() == {"FINISHED"}
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    hits = [iv for iv in res.intervals if (iv.bone, iv.child) == (parent, "RightHand")]
    assert any(iv.frame_start <= last - 299 and iv.frame_end >= first - 299 for iv in hits), [
        (iv.frame_start, iv.frame_end) for iv in hits
    ]
    assert "4 of 10 chains across a hinge (LeftArm, LeftUpLeg, RightArm, RightUpLeg)" in res.summary

    assert bpy.ops.anim.twist_chains_reset() == {"FINISHED"}
    items = obj.data.twist_refiner_chains.chains
    hinges = sorted((it.parent, it.child) for it in items if it.form == "HINGE")
    assert hinges == [
        ("LeftArm", "LeftHand"),
        ("LeftUpLeg", "LeftFoot"),
        ("RightArm", "RightHand"),
        ("RightUpLeg", "RightFoot"),
    ]
    assert len(items) == 10
    assert (
        'RightArm > RightForeArm > RightHand: across the hinge, "RightForeArm" does not twist'
        in capsys.readouterr().out
    )
    # The stored set is what the run used: the same intervals from it.
    before = sorted((iv.bone, iv.child, iv.frame_start, iv.frame_end) for iv in res.intervals)
    assert bpy.ops.anim.detect_twist() == {"FINISHED"}
    assert sorted((iv.bone, iv.child, iv.frame_start, iv.frame_end) for iv in res.intervals) == before


def test_reset_keeps_twisting_forearms_direct(import_bvh, tmp_path, capsys):
    src = tmp_path / "walk.bvh"
    B.write(src, sample.walk(seconds=2.0, seed=0))
    obj = import_bvh(src)
    assert bpy.ops.anim.twist_chains_reset() == {"FINISHED"}
    assert [it.form for it in obj.data.twist_refiner_chains.chains] == ["DIRECT"] * 10
    assert rig_chains.stored_chains(obj.data) == rig_chains.detect(obj.data).chains
    assert 'LeftArm > LeftForeArm: direct, "LeftForeArm" twists about the chain axis' in capsys.readouterr().out


def _level(values, frames, first, last) -> float:
    """How far the values inside first..last sit from those just outside (degrees)."""
    inside = (frames >= first + 2) & (frames <= last - 2)
    outside = ((frames >= first - 6) & (frames < first - 1)) | ((frames > last + 1) & (frames <= last + 6))
    return float(np.median(values[inside]) - np.median(values[outside]))


def _event_row(res, parent: str, first: int, last: int) -> int:
    """Index of the results row of `parent`'s chain across the hinge over scene frames first..last."""
    return next(
        i
        for i, iv in enumerate(res.intervals)
        if iv.bone == parent and iv.form == "HINGE" and iv.frame_start <= last and iv.frame_end >= first
    )


def test_the_plot_of_a_row_across_the_hinge_shows_the_flip_and_its_removal(import_bvh, cmu_clip):
    from twist_refiner import overlay

    name, parent, first, last = HINGE_EVENT
    obj = import_bvh(cmu_clip(name), frames=(300, 600))
    assert bpy.ops.anim.detect_twist() == {"FINISHED"}
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    res.active_index = _event_row(res, parent, first - 299, last - 299)
    row = res.intervals[res.active_index]
    assert row.form == "HINGE" and row.child == "RightHand"
    with bpy.context.temp_override(object=obj, active_object=obj):
        plot = overlay.plot_for(bpy.context)
    assert plot is not None and plot.title == "RightArm > RightForeArm > RightHand" and plot.after_label == "preview"
    frames = plot.before.frames
    arm = _level(plot.before.parent, frames, row.frame_start, row.frame_end)
    # The hand's twist across the carried forearm turns the other way: their sum hardly moves.
    hand = _level(plot.before.child, frames, row.frame_start, row.frame_end)
    assert arm > 100 and hand < -100 and abs(arm + hand) < 0.2 * arm, (arm, hand)
    assert abs(_level(plot.after.parent, frames, row.frame_start, row.frame_end)) < 0.25 * arm  # the flip removed
    assert bpy.ops.anim.refine_twist() == {"FINISHED"}
    res.active_index = _event_row(res, parent, first - 299, last - 299)
    with bpy.context.temp_override(object=obj, active_object=obj):
        plot = overlay.plot_for(bpy.context)
    # Once refined: the flip is gone from the arm and the hand took it back, their sum as it was.
    assert plot.after_label == "after"
    assert abs(_level(plot.after.parent, frames, row.frame_start, row.frame_end)) < 0.25 * arm
    assert np.abs((plot.after.parent + plot.after.child) - (plot.before.parent + plot.before.child)).max() < 1.0
