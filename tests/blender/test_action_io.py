# SPDX-License-Identifier: GPL-3.0-or-later
"""Reading and writing rotation keys, chain rest geometry and stored results, on real Blender."""

from __future__ import annotations

import math

import bpy
import mathutils
import numpy as np
import pytest

from twist_refiner import action_data, anim_io, results, rig
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def raw_co(fc) -> np.ndarray:
    co = np.empty(len(fc.keyframe_points) * 2, dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def raw(fc, attr: str, width: int = 2, dtype=np.float32) -> np.ndarray:
    out = np.empty(len(fc.keyframe_points) * width, dtype=dtype)
    fc.keyframe_points.foreach_get(attr, out)
    return out


def armature_with_bone(name: str = "Arm", mode: str = "XYZ"):
    """A one-bone armature object with an empty action assigned (the active object)."""
    arm = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    eb = arm.edit_bones.new(name)
    eb.head = (0, 0, 0)
    eb.tail = (0, 1, 0)
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.pose.bones[name].rotation_mode = mode
    obj.animation_data_create()
    obj.animation_data.action = bpy.data.actions.new("Act")
    return obj


def key_curve(obj, data_path: str, index: int, frames, values, interpolation: str = "BEZIER", group: str = "Arm"):
    """Key a curve with Blender's own keyframe_points.insert (hand keying)."""
    channels = anim_io.channels_for(obj)
    fc = channels.find(data_path, index)
    if fc is None:
        if channels.fcurves is None:
            # First curve of an empty action: let Blender create layer, strip and slot.
            obj.keyframe_insert(data_path, index=index, frame=frames[0], group=group)
            channels = anim_io.channels_for(obj)
            fc = channels.find(data_path, index)
        else:
            fc = channels.new(data_path, index, group)
    for f, v in zip(frames, values, strict=True):
        kp = fc.keyframe_points.insert(f, v)
        kp.interpolation = interpolation
    fc.update()
    return fc


# --- conversions --------------------------------------------------------------------------


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_from_euler_matches_mathutils(order: str) -> None:
    rng = np.random.default_rng(7)
    angles = rng.uniform(-math.pi, math.pi, size=(50, 3))
    ours = action_data.to_quaternions(order, angles)
    theirs = np.array([mathutils.Euler(a, order).to_quaternion() for a in angles])
    assert np.degrees(Q.angle_between(ours, theirs)).max() < 1e-4  # mathutils is float32


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_euler_written_back_stays_near_old_values(order: str) -> None:
    """A small change to Euler angles far from the principal range comes back next to them."""
    rng = np.random.default_rng(3)
    old = rng.uniform(-math.pi, math.pi, size=(40, 3)) + 2 * math.pi * rng.integers(-2, 3, size=(40, 3))
    old[:, "XYZ".index(order[1])] = np.clip(old[:, "XYZ".index(order[1])], -0.8, 0.8)  # away from gimbal lock
    q = action_data.to_quaternions(order, old)
    tweak = Q.from_axis_angle(np.array([0.3, 0.5, 0.8]), np.full(40, np.radians(2.0)))
    new_q = Q.multiply(q, tweak)
    changed = np.ones(40, bool)
    changed[::3] = False
    new = action_data.from_quaternions(order, new_q, old, changed)
    assert np.array_equal(new[~changed], old[~changed])
    assert np.abs(new[changed] - old[changed]).max() < np.radians(15)  # no 360° jumps
    assert np.degrees(Q.angle_between(action_data.to_quaternions(order, new[changed]), new_q[changed])).max() < 1e-6


def test_axis_angle_matches_mathutils_and_stays_continuous() -> None:
    rng = np.random.default_rng(5)
    axis = Q.normalize_vector(rng.normal(size=(30, 3)))
    angle = rng.uniform(-2 * math.pi, 2 * math.pi, size=30)
    values = np.concatenate((angle[:, None], axis), axis=1)
    ours = action_data.to_quaternions("AXIS_ANGLE", values)
    theirs = np.array([mathutils.Quaternion(a, t) for a, t in zip(axis, angle, strict=True)])
    assert np.degrees(Q.angle_between(ours, theirs)).max() < 1e-4  # mathutils is float32
    new = action_data.from_quaternions("AXIS_ANGLE", ours, values, np.ones(30, bool))
    assert np.allclose(new, values, atol=1e-6)


def test_quaternions_written_back_keep_one_hemisphere() -> None:
    t = np.linspace(0, 2 * math.pi, 60)
    old = Q.from_axis_angle(np.array([0.0, 0.0, 1.0]), t)  # continuous, crosses w < 0
    new_q = Q.positive_w(Q.multiply(old, Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.full(60, 0.2))))
    changed = np.zeros(60, bool)
    changed[20:40] = True
    new = action_data.from_quaternions("QUATERNION", new_q, old, changed)
    assert np.array_equal(new[~changed], old[~changed])
    assert np.all(np.sum(new[1:] * new[:-1], axis=1) > 0)


# --- versions: the action API ----------------------------------------------------------------


def test_channels_of_an_imported_clip(import_bvh, cmu_clip) -> None:
    obj = import_bvh(cmu_clip("09_03"), frames=(2, 11))
    action, slot = anim_io.assigned_action(obj)
    assert action is obj.animation_data.action
    assert (slot is not None) == (bpy.app.version >= (4, 4, 0))
    channels = anim_io.channels_for(obj)
    assert len(channels.fcurves) == 96
    fc = channels.find('pose.bones["LeftArm"].rotation_euler', 2)
    assert fc is not None and fc.group.name == "LeftArm" and len(fc.keyframe_points) == 10
    assert channels.find('pose.bones["LeftArm"].rotation_quaternion', 0) is None
    new = channels.new('pose.bones["LeftArm"].rotation_quaternion', 0, "LeftArm")
    assert new.group.name == "LeftArm"
    assert anim_io.channels_for(obj).find('pose.bones["LeftArm"].rotation_quaternion', 0) is not None
    assert anim_io.edit_problem(obj) is None


def test_tweak_mode_is_not_editable(import_bvh, cmu_clip) -> None:
    obj = import_bvh(cmu_clip("09_03"), frames=(2, 11))
    anim = obj.animation_data
    track = anim.nla_tracks.new()
    track.strips.new("clip", 1, anim.action)
    anim.action = None
    anim.use_tweak_mode = True
    assert anim.use_tweak_mode
    assert "tweak mode" in anim_io.edit_problem(obj)
    anim.use_tweak_mode = False


# --- rest geometry ---------------------------------------------------------------------------


def test_chain_geometry_follows_the_bone_heads(import_bvh, cmu_clip) -> None:
    obj = import_bvh(cmu_clip("09_03"), frames=(2, 11))
    bones = obj.data.bones
    for chain in (
        Chain("LeftArm", "LeftForeArm", "LeftHand"),
        Chain("LHipJoint", "LeftUpLeg", "LeftLeg"),
        Chain("LeftForeArm", "LeftHand"),
    ):
        geo = rig.chain_geometry(obj.data, chain)
        p, c = bones[chain.parent], bones[chain.child]
        expected = (p.matrix_local.inverted().to_3x3() @ (c.head_local - p.head_local)).normalized()
        assert np.allclose(geo.axis, expected, atol=1e-6)
        rel = (p.matrix_local.inverted() @ c.matrix_local).to_quaternion()
        assert np.degrees(Q.angle_between(geo.child_rest, np.array(rel))) < 1e-4
    # LeftHand has several children (finger and thumb), so the paper's Z axis of its frame, the
    # grandchild named or not; a forearm with no grandchild named, its own +Y.
    for hand in (Chain("LeftForeArm", "LeftHand"), Chain("LeftForeArm", "LeftHand", "LeftFingerBase")):
        assert np.allclose(rig.chain_geometry(obj.data, hand).grandchild_dir, (0, 0, 1))
    assert np.allclose(rig.chain_geometry(obj.data, Chain("LeftArm", "LeftForeArm")).grandchild_dir, (0, 1, 0))


def test_chain_axis_is_the_direction_to_the_child_not_the_tail(clean_file) -> None:
    """A parent whose tail does not point at its child (several children, zero length)."""
    arm = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", arm)
    clean_file.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    parent = arm.edit_bones.new("P")
    parent.head, parent.tail = (0, 0, 0), (0, 0, 0.1)
    child = arm.edit_bones.new("C")
    child.head, child.tail, child.parent = (1, 0, 0), (2, 0, 0), parent
    grandchild = arm.edit_bones.new("G")
    grandchild.head, grandchild.tail, grandchild.parent = (2, 1, 0), (3, 1, 0), child
    bpy.ops.object.mode_set(mode="OBJECT")
    geo = rig.chain_geometry(arm, Chain("P", "C", "G"))
    # P's +Y is world +Z; the child is along world +X.
    expected = arm.bones["P"].matrix_local.inverted().to_3x3() @ mathutils.Vector((1, 0, 0))
    assert np.allclose(geo.axis, expected, atol=1e-6) and abs(geo.axis[1]) < 1e-6
    to_gc = (arm.bones["C"].matrix_local.inverted().to_3x3() @ mathutils.Vector((1, 1, 0))).normalized()
    assert np.allclose(geo.grandchild_dir, to_gc, atol=1e-6)


def test_chain_geometry_errors(import_bvh, cmu_clip) -> None:
    obj = import_bvh(cmu_clip("09_03"), frames=(2, 11))
    with pytest.raises(rig.RigError, match='no bone named "Nope"'):
        rig.chain_geometry(obj.data, Chain("Nope", "LeftArm"))
    with pytest.raises(rig.RigError, match='"RightArm" is not below "LeftArm"'):
        rig.chain_geometry(obj.data, Chain("LeftArm", "RightArm"))
    # LeftShoulder's head is at Spine1's head in CMU files.
    with pytest.raises(rig.RigError, match="no twist axis"):
        rig.chain_geometry(obj.data, Chain("Spine1", "LeftShoulder"))


# --- reading and writing keys -----------------------------------------------------------------


def test_sparse_bezier_curve_stays_sparse_with_its_handles(clean_file) -> None:
    obj = armature_with_bone()
    frames = (1, 11, 21, 31)
    for i in range(3):
        key_curve(obj, 'pose.bones["Arm"].rotation_euler', i, frames, np.radians([0, 30, 50, 10]) * (i + 1) / 3)
    channels = anim_io.channels_for(obj)
    curves = [channels.find('pose.bones["Arm"].rotation_euler', i) for i in range(3)]
    for fc in curves:
        fc.keyframe_points[1].handle_left_type = "FREE"
        fc.keyframe_points[1].handle_right_type = "FREE"
        fc.keyframe_points[1].handle_left.y -= 0.2
    before = [
        (raw_co(fc), raw(fc, "handle_left"), raw(fc, "handle_right"), raw(fc, "handle_left_type", 1, np.int32))
        for fc in curves
    ]

    keys = action_data.read_bone(channels, obj.pose.bones["Arm"], None)
    assert keys.filled == 0 and list(keys.frames) == list(frames)
    new_q = keys.quaternions().copy()
    new_q[2] = Q.multiply(new_q[2], Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(20.0)))
    plan = action_data.plan_write(keys, new_q)
    assert plan.changed_frames == 1 and plan.added_keys == 0
    action_data.apply_writes(channels, [plan])

    for fc, (co, hl, hr, ht) in zip(curves, before, strict=True):
        assert len(fc.keyframe_points) == 4
        co2, hl2, hr2 = raw_co(fc), raw(fc, "handle_left"), raw(fc, "handle_right")
        assert np.array_equal(np.delete(co2, 2, 0), np.delete(co, 2, 0))
        assert np.array_equal(raw(fc, "handle_left_type", 1, np.int32), ht)
        # The FREE handles of the untouched key 1 are exactly as they were.
        assert np.array_equal(hl2[2:4], hl[2:4]) and np.array_equal(hr2[2:4], hr[2:4])
    after = action_data.read_bone(anim_io.channels_for(obj), obj.pose.bones["Arm"], None).quaternions()
    assert np.degrees(Q.angle_between(after, new_q)).max() < 1e-3


def test_free_handles_move_with_their_key(clean_file) -> None:
    obj = armature_with_bone(mode="QUATERNION")
    path = 'pose.bones["Arm"].rotation_quaternion'
    frames = (1, 10, 20)
    q = Q.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians([0.0, 40.0, 80.0]))
    for i in range(4):
        key_curve(obj, path, i, frames, q[:, i])
    channels = anim_io.channels_for(obj)
    curves = [channels.find(path, i) for i in range(4)]
    for fc in curves:
        for kp in fc.keyframe_points:
            kp.handle_left_type = kp.handle_right_type = "FREE"
    before = [(raw_co(fc), raw(fc, "handle_left"), raw(fc, "handle_right")) for fc in curves]
    keys = action_data.read_bone(channels, obj.pose.bones["Arm"], None)
    new_q = keys.quaternions().copy()
    new_q[1] = Q.multiply(new_q[1], Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(30.0)))
    action_data.apply_writes(channels, [action_data.plan_write(keys, new_q)])
    for fc, (co, hl, hr) in zip(curves, before, strict=True):
        delta = raw_co(fc)[1, 1] - co[1, 1]
        assert np.allclose(raw(fc, "handle_left")[3], hl[3] + delta, atol=1e-6)
        assert np.allclose(raw(fc, "handle_right")[3], hr[3] + delta, atol=1e-6)
        assert raw(fc, "handle_left")[2] == hl[2]  # frames of handles unchanged


def test_channels_keyed_on_different_frames(clean_file) -> None:
    """X on 1, 5, 9; Y on 1, 3, 5, 7, 9; Z not keyed: work on the union, add only the keys needed."""
    obj = armature_with_bone()
    pb = obj.pose.bones["Arm"]
    pb.rotation_euler = (0.0, 0.0, 0.25)
    path = 'pose.bones["Arm"].rotation_euler'
    fx = key_curve(obj, path, 0, (1, 5, 9), (0.0, 0.4, 0.8), "LINEAR")
    fy = key_curve(obj, path, 1, (1, 3, 5, 7, 9), (0.0, 0.1, 0.2, 0.1, 0.0), "LINEAR")
    channels = anim_io.channels_for(obj)
    keys = action_data.read_bone(channels, pb, None)
    assert list(keys.frames) == [1, 3, 5, 7, 9]
    assert keys.filled == 2  # X had no key on 3 and 7
    assert np.allclose(keys.values[:, 0], [0.0, 0.2, 0.4, 0.6, 0.8], atol=1e-6)  # linear in numpy
    assert np.allclose(keys.values[:, 2], 0.25)  # the static value of the unkeyed channel

    # Change frame 3 only, about the bone's own Y: X must get a key at 3; Z gets a curve.
    new_q = keys.quaternions().copy()
    new_q[1] = Q.multiply(new_q[1], Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(15.0)))
    plan = action_data.plan_write(keys, new_q)
    assert plan.added_keys == 1 and plan.created_curves == [2]
    action_data.apply_writes(channels, [plan])
    assert list(raw_co(fx)[:, 0]) == [1, 3, 5, 9]
    assert len(fy.keyframe_points) == 5
    fz = anim_io.channels_for(obj).find(path, 2)
    assert fz is not None and fz.group.name == "Arm" and list(raw_co(fz)[:, 0]) == [1, 3, 5, 7, 9]
    after = action_data.read_bone(anim_io.channels_for(obj), pb, None)
    assert np.degrees(Q.angle_between(after.quaternions(), new_q)).max() < 1e-3


def test_added_keys_leave_the_unchanged_frames_around_them_as_they_were(clean_file) -> None:
    """X keyed on 1 and 9 only, Y on every other frame: correcting frame 3 adds an X key
    there, and X at 5 and 7 (unchanged frames of the bone) must keep their values."""
    obj = armature_with_bone()
    pb = obj.pose.bones["Arm"]
    path = 'pose.bones["Arm"].rotation_euler'
    fx = key_curve(obj, path, 0, (1, 9), (0.0, 0.8), "LINEAR")
    key_curve(obj, path, 1, (1, 3, 5, 7, 9), (0.0, 0.1, 0.2, 0.1, 0.0), "LINEAR")
    key_curve(obj, path, 2, (1, 3, 5, 7, 9), (0.0, 0.0, 0.0, 0.0, 0.0), "LINEAR")
    channels = anim_io.channels_for(obj)
    keys = action_data.read_bone(channels, pb, None)
    before = [fx.evaluate(f) for f in (5, 6, 7, 8)]
    new_q = keys.quaternions().copy()
    new_q[1] = Q.multiply(new_q[1], Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(15.0)))
    plan = action_data.plan_write(keys, new_q)
    action_data.apply_writes(channels, [plan])
    assert list(raw_co(fx)[:, 0]) == [1, 3, 5, 9]  # the new key at 3, and 5 pinned
    assert np.allclose([fx.evaluate(f) for f in (5, 6, 7, 8)], before, atol=1e-6)
    after = action_data.read_bone(anim_io.channels_for(obj), pb, None)
    assert np.degrees(Q.angle_between(after.quaternions(), new_q)).max() < 1e-3


def test_nan_keys_are_refused(clean_file) -> None:
    obj = armature_with_bone()
    fc = key_curve(obj, 'pose.bones["Arm"].rotation_euler', 0, (1, 2, 3), (0.0, 0.1, 0.2))
    fc.keyframe_points[1].co.y = float("nan")
    with pytest.raises(action_data.KeyDataError, match=r"rotation_euler\[0\] has 1 key\(s\) with NaN"):
        action_data.read_bone(anim_io.channels_for(obj), obj.pose.bones["Arm"], None)


def test_locked_channels_are_named(clean_file) -> None:
    obj = armature_with_bone(mode="QUATERNION")
    pb = obj.pose.bones["Arm"]
    assert action_data.lock_problem(pb) is None
    pb.lock_rotation[1] = True
    pb.lock_rotation_w = True
    pb.lock_rotations_4d = True
    assert action_data.lock_problem(pb).startswith('Bone "Arm" has locked rotation channels (W, Y)')


def test_failed_write_restores_every_curve(clean_file) -> None:
    """A write that fails halfway (creating a curve that appeared meanwhile) leaves all keys as they were."""
    obj = armature_with_bone()
    path = 'pose.bones["Arm"].rotation_euler'
    fx = key_curve(obj, path, 0, (1, 5, 9), (0.0, 0.4, 0.8), "LINEAR")
    fy = key_curve(obj, path, 1, (1, 3, 5, 7, 9), (0.0, 0.1, 0.2, 0.1, 0.0), "LINEAR")
    channels = anim_io.channels_for(obj)
    keys = action_data.read_bone(channels, obj.pose.bones["Arm"], None)
    new_q = Q.multiply(keys.quaternions(), Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(15.0)))
    plan = action_data.plan_write(keys, new_q)
    assert plan.created_curves == [2] and plan.added_keys == 2
    before = {fc.array_index: {a: raw(fc, a, w, d) for a, (w, d) in action_data._KEY_ATTRS.items()} for fc in (fx, fy)}
    anim_io.channels_for(obj).new(path, 2, "Arm")  # now the curve the plan creates exists already
    with pytest.raises(RuntimeError):
        action_data.apply_writes(channels, [plan])
    for fc in (fx, fy):
        for attr, (w, d) in action_data._KEY_ATTRS.items():
            assert np.array_equal(raw(fc, attr, w, d), before[fc.array_index][attr]), attr


# --- stored results ---------------------------------------------------------------------------


def test_results_keep_reviews_and_own_markers(clean_file) -> None:
    obj = armature_with_bone()
    action = obj.animation_data.action
    scene = clean_file
    scene.timeline_markers.new("Twist LeftArm", frame=99)  # the user's own marker, same name
    first = [
        results.FrameInterval("LeftArm", "LeftForeArm", 10, 20, 90.0, 0.9, True),
        results.FrameInterval("RightLeg", "RightFoot", 40, 45, -30.0, 0.7, True),
    ]
    results.store(action, first, summary="s", estimator="kinematic", threshold=120.0, detect_only=True)
    assert results.reviewed_ranges(action, "IGNORED") == {}
    res = action.twist_refiner_results
    assert [iv.applied for iv in res.intervals] == [False, False]
    res.intervals[0].state = "ACCEPTED"
    res.intervals[1].state = "IGNORED"
    assert results.reviewed_ranges(action, "IGNORED") == {("RightLeg", "RightFoot"): [(40, 45)]}
    assert results.add_markers(scene, action) == 2
    assert results.add_markers(scene, action) == 0

    again = [
        results.FrameInterval("LeftArm", "LeftForeArm", 12, 21, 88.0, 0.9, True),
        results.FrameInterval("RightLeg", "RightFoot", 60, 62, 20.0, 0.5, False),
    ]
    results.store(action, again, summary="t", estimator="kinematic", threshold=120.0, detect_only=False, scene=scene)
    assert [(iv.bone, iv.state, iv.applied) for iv in res.intervals] == [
        ("LeftArm", "ACCEPTED", True),
        ("RightLeg", "PENDING", False),
    ]
    # Storing new results removed the stale markers of the first run, not the user's.
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("Twist LeftArm", 99)]
    results.add_markers(scene, action)
    results.clear(action, scene)
    assert len(res.intervals) == 0 and res.summary == ""
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("Twist LeftArm", 99)]


def test_an_empty_curve_is_refused(clean_file) -> None:
    obj = armature_with_bone()
    key_curve(obj, 'pose.bones["Arm"].rotation_euler', 0, (1, 2, 3), (0.0, 0.1, 0.2))
    anim_io.channels_for(obj).new('pose.bones["Arm"].rotation_euler', 1, "Arm")
    with pytest.raises(action_data.KeyDataError, match=r"rotation_euler\[1\] is an F-curve without keys"):
        action_data.read_bone(anim_io.channels_for(obj), obj.pose.bones["Arm"], None)
