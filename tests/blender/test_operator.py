# SPDX-License-Identifier: GPL-3.0-or-later
"""anim.refine_twist on CMU clips imported with Blender's BVH importer, on real Blender.

Errors are injected in Blender terms (the parent twisted about its axis, the child
counter-rotated so its global orientation is kept), with the keys read and written here
through foreach_get/foreach_set and mathutils, independently of the add-on's own key code.
"""

from __future__ import annotations

import re

import bpy
import mathutils
import numpy as np
import pytest

from tests.blender.helpers import (
    ARM,
    LEG,
    assert_same,
    bone_quats,
    inject,
    read_values,
    rotation_curves,
    snapshot,
    to_quats,
    write_quats,
)
from twist_refiner import anim_io, rig, rig_chains
from twist_refiner.core import engine
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain

INJECTED = {ARM: (30, 45, 100.0), LEG: (70, 80, -60.0)}
"""chain -> (first frame, last frame, degrees) of the twist error put into the clip."""


def run(obj, *args, **props):
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj] if obj else []):
        return bpy.ops.anim.refine_twist(*args, **props)


def error_bones() -> list[str]:
    return [name for chain in INJECTED for name in (chain.parent, chain.child)]


@pytest.fixture
def clip(import_bvh, cmu_clip):
    def make(rotate_mode: str = "NATIVE", frames: tuple[int, int] = (2, 121)):
        obj = import_bvh(cmu_clip("09_03"), frames=frames, rotate_mode=rotate_mode)
        rig_chains.fill(
            obj.data, [Chain("LeftShoulder", "LeftArm", "LeftForeArm"), ARM, Chain("LeftForeArm", "LeftHand"), LEG]
        )
        return obj

    return make


@pytest.fixture
def twisted(clip):
    """Factory: (object, clean rotations of the error bones) with both errors injected."""

    def make(rotate_mode: str = "NATIVE", to_axis_angle: bool = False):
        obj = clip(rotate_mode)
        if to_axis_angle:
            for name in error_bones():
                convert_to_axis_angle(obj, name)
        clean = {name: bone_quats(obj, name)[1] for name in error_bones()}
        for chain, spec in INJECTED.items():
            inject(obj, chain, *spec)
        return obj, clean

    return make


def convert_to_axis_angle(obj, name: str) -> None:
    """Re-key a quaternion bone as AXIS_ANGLE (angle, x, y, z curves), removing its quaternion curves."""
    frames, q = bone_quats(obj, name)
    channels = anim_io.channels_for(obj)
    pb = obj.pose.bones[name]
    values = np.array([(a, *ax) for ax, a in (mathutils.Quaternion(r).to_axis_angle() for r in q)])
    for fc in rotation_curves(obj, name):
        channels.fcurves.remove(fc)
    pb.rotation_mode = "AXIS_ANGLE"
    channels = anim_io.channels_for(obj)
    for i in range(4):
        fc = channels.new(pb.path_from_id("rotation_axis_angle"), i, name)
        fc.keyframe_points.add(len(frames))
        fc.keyframe_points.foreach_set("co", np.stack((frames, values[:, i]), 1).astype(np.float32).ravel())
        fc.keyframe_points.foreach_set("interpolation", np.ones(len(frames), np.int32))
        fc.update()


def assert_recovered(obj, clean) -> None:
    for chain, (first, last, _deg) in INJECTED.items():
        for name in (chain.parent, chain.child):
            frames, q = bone_quats(obj, name)
            err = np.degrees(Q.angle_between(q, clean[name]))
            inside = (frames >= first) & (frames <= last)
            assert err[inside].max() < 1.0, name
            assert err[~inside].max() < 1e-4, name


@pytest.mark.parametrize("mode", ["NATIVE", "QUATERNION"])
def test_refine_recovers_the_pose_and_touches_nothing_else(twisted, mode: str) -> None:
    obj, clean = twisted(mode)
    before = snapshot(obj)
    assert run(obj) == {"FINISHED"}
    assert_recovered(obj, clean)
    after = snapshot(obj)
    touched = {k for k in before if any(f'"{b}"' in k[0] for b in error_bones()) and "rotation" in k[0]}
    assert_same(
        {k: v for k, v in before.items() if k not in touched}, {k: v for k, v in after.items() if k not in touched}
    )
    for name in error_bones():
        _frames, values = read_values(obj, name)
        if mode == "QUATERNION":
            assert np.all(np.sum(values[1:] * values[:-1], axis=1) > 0), name  # one hemisphere
        else:
            assert np.abs(np.diff(values, axis=0)).max() < np.radians(90), name  # no 360° jumps
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    flagged = {(iv.bone, iv.frame_start, iv.frame_end, iv.applied) for iv in res.intervals}
    assert flagged == {("LeftArm", 30, 45, True), ("RightUpLeg", 70, 80, True)}
    assert res.summary.startswith("Refined 2 intervals on 4 bones, largest 100°")
    assert not res.detect_only


def test_axis_angle_bones(twisted) -> None:
    obj, clean = twisted("QUATERNION", to_axis_angle=True)
    assert obj.pose.bones["LeftArm"].rotation_mode == "AXIS_ANGLE"
    assert run(obj) == {"FINISHED"}
    assert_recovered(obj, clean)


def test_undo_restores_the_action_exactly(twisted) -> None:
    obj, _clean = twisted()
    name = obj.name
    bpy.ops.ed.undo_push(message="Twisted")
    before = snapshot(obj)
    assert run(obj, "EXEC_DEFAULT", True) == {"FINISHED"}
    assert len(anim_io.assigned_action(obj)[0].twist_refiner_results.intervals) == 2
    bpy.ops.ed.undo()
    obj = bpy.data.objects[name]  # references are stale after undo
    assert_same(before, snapshot(obj))
    assert len(anim_io.assigned_action(obj)[0].twist_refiner_results.intervals) == 0


def test_detect_only_changes_nothing_and_defaults_come_from_the_scene(twisted) -> None:
    obj, _clean = twisted()
    before = snapshot(obj)
    res = anim_io.assigned_action(obj)[0].twist_refiner_results
    bpy.context.scene.twist_refiner.threshold = 100000.0  # the operator's default comes from here
    assert run(obj) == {"FINISHED"}
    assert_same(before, snapshot(obj))
    assert len(res.intervals) == 0 and res.summary.startswith("No twist errors found on 4 chains")
    # A value the caller passes wins over the scene's.
    assert run(obj, detect_only=True, threshold=120.0) == {"FINISHED"}
    assert_same(before, snapshot(obj))
    assert res.detect_only and len(res.intervals) == 2 and not any(iv.applied for iv in res.intervals)
    assert res.summary.startswith("Found 2 intervals on 2 bones")
    assert run(obj, threshold=120.0) == {"FINISHED"}
    assert all(iv.applied for iv in res.intervals)


def test_scene_frame_range_and_markers(twisted) -> None:
    obj, clean = twisted()
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60  # the leg error (70-80) is outside
    scene.twist_refiner.use_markers = True
    leg_before = {n: bone_quats(obj, n)[1] for n in (LEG.parent, LEG.child)}
    assert run(obj, frame_range="SCENE") == {"FINISHED"}
    for name, q in leg_before.items():
        assert np.array_equal(bone_quats(obj, name)[1], q)
    _frames, q = bone_quats(obj, "LeftArm")
    assert np.degrees(Q.angle_between(q, clean["LeftArm"])).max() < 1.0
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("Twist LeftArm", 30)]
    # The preview range, when on, is used instead.
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = 61, 121
    assert run(obj, frame_range="PREVIEW") == {"FINISHED"}
    assert_recovered(obj, clean)
    # The arm's correction stays on record (and marked) though the second range did not include it.
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("Twist LeftArm", 30), ("Twist RightUpLeg", 70)]
    arm = next(iv for iv in anim_io.assigned_action(obj)[0].twist_refiner_results.intervals if iv.bone == "LeftArm")
    assert arm.applied and arm.status == "CORRECTED" and arm.reason == "corrected by an earlier run"


def test_operator_shows_its_settings_in_the_redo_panel() -> None:
    props = bpy.ops.anim.refine_twist.get_rna_type().properties
    assert {"threshold", "estimator", "frame_range", "detect_only"} <= set(props.keys())
    cls = bpy.types.Operator.bl_rna_get_subclass_py("ANIM_OT_refine_twist")
    assert cls.bl_options == {"REGISTER", "UNDO"} and callable(cls.draw)


# --- bad input: a clear message, the data unchanged ---------------------------------------------


def test_poll_messages(clean_file, clip) -> None:
    with pytest.raises(RuntimeError, match="No active object"):
        run(None)
    empty = bpy.data.objects.new("Empty", None)
    clean_file.collection.objects.link(empty)
    with pytest.raises(RuntimeError, match="not an armature"):
        run(empty)
    obj = clip()
    obj.animation_data.action = None
    with pytest.raises(RuntimeError, match="no animation data or no action"):
        run(obj)


def _expect_error(obj, message: str, **props) -> None:
    before = snapshot(obj)
    with pytest.raises(RuntimeError, match=message):
        run(obj, **props)
    assert_same(before, snapshot(obj))


def test_no_rotation_curves_on_the_chain_bones(clip) -> None:
    obj = clip()
    channels = anim_io.channels_for(obj)
    for chain in rig_chains.chains_for_object(obj):
        for name in (chain.parent, chain.child):
            for fc in rotation_curves(obj, name):
                if fc is not None:
                    channels.fcurves.remove(fc)
    _expect_error(obj, "has no rotation curves on the chain bones")


def _skips_the_bad_chain(obj, chains: list[Chain], warning: str) -> None:
    """With the bad chain alone the run fails and changes nothing; beside a good chain it is
    skipped with `warning` and the good one is still refined."""
    from twist_refiner import refine

    bad = [c for c in chains if c != ARM]
    rig_chains.fill(obj.data, bad)
    _expect_error(obj, "None of the chains .* can be refined: " + warning)
    rig_chains.fill(obj.data, chains)
    summary = refine.refine_object(obj, scene=bpy.context.scene, settings=engine.RefineSettings())
    assert any(re.fullmatch(warning, w) for w in summary.warnings), summary.warnings
    assert summary.bones_changed == ["LeftArm", "LeftForeArm"]


def test_missing_chain_bones(twisted) -> None:
    obj, _clean = twisted()
    _skips_the_bad_chain(
        obj,
        [ARM, Chain("LeftArm", "NoSuchBone")],
        'Skipped chain LeftArm > NoSuchBone: Armature ".*" has no bone named "NoSuchBone"',
    )


def test_chain_whose_child_is_not_below_its_parent(twisted) -> None:
    obj, _clean = twisted()
    _skips_the_bad_chain(
        obj, [ARM, Chain("RightUpLeg", "LeftArm")], 'Skipped chain RightUpLeg > LeftArm: .*"LeftArm" is not below.*'
    )


def test_chains_over_a_rotating_bone_between_are_skipped(twisted) -> None:
    from twist_refiner import refine

    obj, _clean = twisted()
    # LeftForeArm lies between LeftArm and LeftHand and is animated: compensating LeftHand
    # alone would move it, so that chain is left out and said so.
    rig_chains.fill(obj.data, [Chain("LeftArm", "LeftHand")])
    before = snapshot(obj)
    _expect_error(obj, "Every chain spans a rotating bone between parent and child")
    assert_same(before, snapshot(obj))
    rig_chains.fill(obj.data, [Chain("LeftArm", "LeftHand"), ARM])
    summary = refine.refine_object(obj, scene=bpy.context.scene, settings=engine.RefineSettings())
    assert 'Skipped chain LeftArm > LeftHand: "LeftForeArm" between them rotates' in summary.warnings
    assert [iv.bone for ivs in summary.intervals.values() for iv in ivs] == ["LeftArm"]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_or_infinite_keys(twisted, bad: float) -> None:
    obj, _clean = twisted()
    kp = rotation_curves(obj, "RightUpLeg")[1].keyframe_points
    co = np.empty(2 * len(kp), dtype=np.float32)
    kp.foreach_get("co", co)
    co[15] = bad  # (setting co.y = inf through RNA would clamp it to FLT_MAX)
    kp.foreach_set("co", co)
    _skips_the_bad_chain(
        obj, [ARM, LEG], r"Skipped chain RightUpLeg > RightLeg: .*rotation_euler\[1\] has 1 key\(s\) with NaN.*"
    )


def test_locked_rotation_channels(twisted) -> None:
    obj, _clean = twisted()
    obj.pose.bones["RightLeg"].lock_rotation[2] = True
    _skips_the_bad_chain(
        obj, [ARM, LEG], r'Skipped chain RightUpLeg > RightLeg: Bone "RightLeg" has locked rotation channels \(Z\).*'
    )
    # Detecting changes nothing, so it is allowed.
    rig_chains.fill(obj.data, [LEG])
    assert run(obj, detect_only=True) == {"FINISHED"}


@pytest.mark.parametrize("frames", [(2, 2), (2, 3)])
def test_one_or_two_frame_actions(clip, frames) -> None:
    obj = clip(frames=frames)
    _expect_error(obj, "refining needs at least 3")


def test_nla_tweak_mode(clip) -> None:
    obj = clip()
    anim = obj.animation_data
    action = anim.action
    anim.nla_tracks.new().strips.new("clip", 1, action)
    anim.action = None
    anim.use_tweak_mode = True
    assert anim.action == action
    _expect_error(obj, "tweak mode")


def _linked_action(obj, tmp_path):
    library = tmp_path / "library.blend"
    bpy.data.libraries.write(str(library), {anim_io.assigned_action(obj)[0]})
    with bpy.data.libraries.load(str(library), link=True) as (src, dst):
        dst.actions = list(src.actions)
    return dst.actions[0]


def _assign(obj, action) -> None:
    obj.animation_data.action = action
    if hasattr(obj.animation_data, "action_slot") and len(action.slots):
        obj.animation_data.action_slot = action.slots[0]


def test_linked_action(clip, tmp_path) -> None:
    obj = clip()
    linked = _linked_action(obj, tmp_path)
    assert linked.library is not None
    _assign(obj, linked)
    _expect_error(obj, "is linked from library")


def test_library_override_action(clip, tmp_path) -> None:
    """Key edits in an overridden action are not kept as override operations: refused."""
    obj = clip()
    override = _linked_action(obj, tmp_path).override_create()
    assert override.override_library is not None and override.library is None
    _assign(obj, override)
    _expect_error(obj, "is a library override")


# --- hand-keyed and unevenly keyed curves -------------------------------------------------------


def keep_keys(fc, keep: np.ndarray, interpolation: int | None = None) -> None:
    """Keep only the keys at rows `keep` of a curve (rebuilt in bulk)."""
    kp = fc.keyframe_points
    co = np.empty(2 * len(kp), dtype=np.float32)
    kp.foreach_get("co", co)
    co = co.reshape(-1, 2)[keep]
    kp.clear()
    kp.add(len(co))
    kp.foreach_set("co", co.ravel())
    if interpolation is not None:
        kp.foreach_set("interpolation", np.full(len(co), interpolation, np.int32))
    fc.update()


def test_sparse_bezier_clip_stays_sparse(clip) -> None:
    """Every 4th frame keyed, BEZIER: the refine changes key values only, adding no key."""
    obj = clip()
    bones = [n for c in rig_chains.chains_for_object(obj) for n in (c.parent, c.child)]
    for name in dict.fromkeys(bones):
        for fc in rotation_curves(obj, name):
            keep_keys(fc, np.arange(0, len(fc.keyframe_points), 4), interpolation=2)  # BEZIER
    clean = {n: bone_quats(obj, n)[1] for n in (ARM.parent, ARM.child)}
    inject(obj, ARM, 30, 45, 100.0)
    counts = {k: len(v) for k, v in snapshot(obj).items()}
    assert run(obj) == {"FINISHED"}
    assert {k: len(v) for k, v in snapshot(obj).items()} == counts
    for name, q in clean.items():
        assert np.degrees(Q.angle_between(bone_quats(obj, name)[1], q)).max() < 1.0
        for fc in rotation_curves(obj, name):
            assert all(kp.interpolation == "BEZIER" for kp in fc.keyframe_points)


def test_channels_keyed_on_different_frames_work_on_their_union(clip, capfd) -> None:
    """LeftArm's X channel has no keys on frames 60-70: the union is used, and no key is added
    where nothing was corrected."""
    obj = clip()
    clean = {n: bone_quats(obj, n)[1] for n in (ARM.parent, ARM.child)}
    inject(obj, ARM, 30, 45, 100.0)
    fx = rotation_curves(obj, "LeftArm")[0]
    frames = np.arange(1, 121)
    keep_keys(fx, np.flatnonzero((frames < 60) | (frames > 70)))
    before = snapshot(obj)[(fx.data_path, 0)]
    assert run(obj) == {"FINISHED"}
    assert (
        '"LeftArm": its rotation channels are keyed on different frames; worked on their union'
        in capfd.readouterr().out
    )
    after = snapshot(obj)[(fx.data_path, 0)]
    assert len(after) == len(before)  # still 109 keys, on the same frames
    assert np.array_equal(after[: len(after) // 3][0::2], before[: len(before) // 3][0::2])
    _frames, child = bone_quats(obj, "LeftForeArm")
    assert np.degrees(Q.angle_between(child, clean["LeftForeArm"])).max() < 1.0
    arm = np.array([[fc.evaluate(f) for fc in rotation_curves(obj, "LeftArm")] for f in range(30, 46)])
    assert np.degrees(Q.angle_between(to_quats("ZYX", arm), clean["LeftArm"][29:45])).max() < 1.0


def test_a_missing_key_inside_a_corrected_interval_is_added(clip, capfd) -> None:
    """LeftArm's X channel has no keys on frames 31-44, inside the error: the correction needs them."""
    obj = clip()
    clean = bone_quats(obj, "LeftArm")[1]
    inject(obj, ARM, 30, 45, 100.0)
    fx = rotation_curves(obj, "LeftArm")[0]
    frames = np.arange(1, 121)
    keep_keys(fx, np.flatnonzero((frames < 31) | (frames > 44)))
    assert run(obj) == {"FINISHED"}
    assert '"LeftArm": added 14 key(s) on frames where a rotation channel had none' in capfd.readouterr().out
    assert len(fx.keyframe_points) == 120
    # The X values of 31-44 were interpolated from the twisted keys 30 and 45, so the pose is
    # not exactly the clean one there; the 100° twist is gone.
    err = np.degrees(Q.angle_between(bone_quats(obj, "LeftArm")[1], clean))
    assert err[29:45].max() < 10.0 and err[:29].max() < 1e-4 and err[45:].max() < 1e-4


HINGE_ARM = Chain("LeftArm", "LeftHand", middle=("LeftForeArm",))


def hand_matrices(obj, frames) -> np.ndarray:
    """The hand's orientation in armature space on `frames`, as Blender evaluates the pose."""
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append(np.array(obj.pose.bones["LeftHand"].matrix.to_quaternion()))
    return np.array(out)


@pytest.mark.parametrize("rotate_mode", ["NATIVE", "QUATERNION"])
def test_an_error_across_the_elbow_is_removed_through_the_operator(clip, rotate_mode) -> None:
    """The upper arm's roll flipped, the forearm as it was, the hand turned back: the hinge chain removes it."""
    obj = clip(rotate_mode)
    rig_chains.fill(obj.data, [ARM, HINGE_ARM])
    item = obj.data.twist_refiner_chains.chains[1]
    assert item.form == "HINGE" and rig_chains.stored_chains(obj.data)[1] == HINGE_ARM
    _frames, forearm = bone_quats(obj, "LeftForeArm")
    assert_refined_across_the_hinge(obj, HINGE_ARM, [forearm])


def assert_refined_across_the_hinge(obj, chain: Chain, middle: list[np.ndarray]) -> None:
    """A 120° roll error on frames 40-52, the hand turned back across the middle bones (their
    rotations `middle`): the operator restores the upper arm, leaves the middle bones' keys as they
    were and keeps the hand's evaluated orientation."""
    frames, arm = bone_quats(obj, "LeftArm")
    _frames, hand = bone_quats(obj, "LeftHand")
    rows = (frames >= 40) & (frames <= 52)
    bad_arm, bad_hand = engine.add_twist(
        arm, hand, rig.chain_geometry(obj.data, chain), np.where(rows, np.radians(120.0), 0.0), middle
    )
    write_quats(obj, "LeftArm", bad_arm, rows)
    write_quats(obj, "LeftHand", bad_hand, rows)
    window = frames[(frames >= 36) & (frames <= 56)]
    hand_before = hand_matrices(obj, window)
    middle_keys = {k: v for k, v in snapshot(obj).items() if any(f'"{m}"' in k[0] for m in chain.middle)}

    assert run(obj) == {"FINISHED"}
    after = {k: v for k, v in snapshot(obj).items() if any(f'"{m}"' in k[0] for m in chain.middle)}
    assert_same(middle_keys, after)  # the hinge's own keys are untouched
    assert np.degrees(Q.angle_between(bone_quats(obj, "LeftArm")[1], arm)).max() < 1.0
    assert np.degrees(Q.angle_between(hand_matrices(obj, window), hand_before)).max() < 0.01
    res = obj.animation_data.action.twist_refiner_results.intervals
    corrected = [(iv.bone, iv.child, iv.frame_start, iv.frame_end) for iv in res if iv.status == "CORRECTED"]
    assert corrected == [("LeftArm", "LeftHand", 40, 52)]


def split_forearm(obj) -> None:
    """Put a roll bone in line between the forearm and the hand (as rigs with a two-bone forearm
    have); unkeyed, it keeps every pose as it was."""
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        bpy.ops.object.mode_set(mode="EDIT")
        bones = obj.data.edit_bones
        forearm, hand = bones["LeftForeArm"], bones["LeftHand"]
        roll = bones.new("LeftForeArmRoll")
        roll.head = forearm.head.lerp(hand.head, 0.5)
        roll.tail = hand.head.copy()
        roll.roll = forearm.roll
        roll.parent = forearm
        hand.parent = roll
        bpy.ops.object.mode_set(mode="OBJECT")


def test_an_error_across_an_elbow_of_two_bones_is_removed(clip) -> None:
    """Across a forearm of two bones the chain's middle is both, root-first, as the engine composes
    them; the hand keeps its global orientation."""
    obj = clip("QUATERNION")
    split_forearm(obj)
    chain = Chain("LeftArm", "LeftHand", middle=("LeftForeArm", "LeftForeArmRoll"))
    assert rig_chains.chain_of(obj.data, "LeftArm", "LeftHand", None, "HINGE") == chain
    rig_chains.fill(obj.data, [chain])
    frames, forearm = bone_quats(obj, "LeftForeArm")
    assert_refined_across_the_hinge(obj, chain, [forearm, Q.identity((len(frames),))])


def test_a_hinge_chain_whose_middle_bone_twists_is_left_alone_and_said_so(clip) -> None:
    from twist_refiner import refine

    obj = clip("QUATERNION")
    rig_chains.fill(obj.data, [HINGE_ARM])
    frames, forearm = bone_quats(obj, "LeftForeArm")
    axis = rig.chain_geometry(obj.data, HINGE_ARM)
    (rest,) = axis.middle_rest
    along = Q.rotate(Q.conjugate(rest), axis.axis)  # the chain axis in the forearm's frame
    write_quats(obj, "LeftForeArm", Q.multiply(forearm, Q.from_axis_angle(along, np.radians(25.0))), frames >= 0)
    before = snapshot(obj)
    summary = refine.refine_object(obj, scene=bpy.context.scene, settings=engine.RefineSettings())
    assert any("LeftForeArm" in w and "not a hinge" in w for w in summary.warnings), summary.warnings
    assert_same(before, snapshot(obj))
