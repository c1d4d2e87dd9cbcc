# SPDX-License-Identifier: GPL-3.0-or-later
"""Drivers, constraints and shared actions around the chain bones, through the real operator.

What the user sees is the evaluated pose, not the keys. Where something rewrites a chain
bone's rotation after its keys, refining the keys would move the child and everything below
it: the chain is skipped and the panel says so beforehand, the run's warnings afterwards.
What follows a chain bone elsewhere moves with the correction and is said to. An action
shared with an armature of another rest pose is refused (poll message); with an identical
one it is refined once, and said so.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
import pytest

from twist_refiner import action_data, anim_io, checks, overrides, rig_chains
from twist_refiner.core import bvh as B
from twist_refiner.core import quaternion as Q
from twist_refiner.core import sample

ARM = ("LeftForeArm", "LeftHand")  # a chain with injected errors (seed 0)
LEG = ("LeftUpLeg", "LeftLeg")  # another one


@pytest.fixture
def rig(import_bvh, tmp_path: Path):
    """A walk with twist errors on the left forearm and thigh chains, as Blender imports it."""
    clean = sample.walk(seconds=2.0, seed=0)
    twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(0))
    assert {(e.chain.parent, e.chain.child) for e in errors} >= {ARM, LEG}
    B.write(tmp_path / "walk.bvh", twisted, columns)
    return import_bvh(tmp_path / "walk.bvh")


def run(obj, **props):
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        return bpy.ops.anim.refine_twist(**props)


def keys(obj, name: str) -> np.ndarray:
    return action_data.read_bone(anim_io.channels_for(obj), obj.pose.bones[name], None).quaternions()


def world(obj, names: list[str]) -> dict[str, np.ndarray]:
    """The evaluated armature-space rotation of each bone on every frame of the action."""
    scene = bpy.context.scene
    first, last = (int(v) for v in anim_io.assigned_action(obj)[0].frame_range)
    out: dict[str, list] = {n: [] for n in names}
    for frame in range(first, last + 1):
        scene.frame_set(frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        for n in names:
            out[n].append(Q.from_matrix(np.array(evaluated.pose.bones[n].matrix, dtype=float)[:3, :3]))
    return {n: np.array(v) for n, v in out.items()}


def largest_change(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> float:
    return max(float(np.degrees(Q.angle_between(before[n], after[n])).max()) for n in before)


def warnings(obj) -> str:
    return anim_io.assigned_action(obj)[0].twist_refiner_results.warnings


def constant_driver(obj):
    driver = obj.pose.bones["LeftHand"].driver_add("rotation_euler", 1).driver
    driver.type = "SCRIPTED"
    driver.expression = "0.1"  # a simple expression: evaluated without Python


def limit_rotation(obj):
    con = obj.pose.bones["LeftForeArm"].constraints.new("LIMIT_ROTATION")
    con.use_limit_x = con.use_limit_y = con.use_limit_z = True


def copy_rotation(obj):
    con = obj.pose.bones["LeftHand"].constraints.new("COPY_ROTATION")
    con.target, con.subtarget = obj, "RightHand"


def ik(obj):
    goal = bpy.data.objects.new("Goal", None)
    bpy.context.scene.collection.objects.link(goal)
    con = obj.pose.bones["LeftHand"].constraints.new("IK")
    con.target, con.chain_count = goal, 2


@pytest.mark.parametrize(
    "setup, bone, word",
    [
        (constant_driver, "LeftHand", "driver"),
        (limit_rotation, "LeftForeArm", "Limit Rotation"),
        (copy_rotation, "LeftHand", "Copy Rotation"),
        (ik, "LeftForeArm", "IK"),
    ],
)
def test_a_chain_whose_rotation_is_rewritten_is_skipped_said_before_and_moves_nothing(rig, setup, bone, word):
    setup(rig)
    chains = rig_chains.chains_for_object(rig)
    before_notes = overrides.notes(rig, list(chains))  # what the panel shows before the run
    assert any(f"{ARM[0]} > {ARM[1]}" in n and f'"{bone}"' in n and word in n for n in before_notes), before_notes
    arm_keys = {n: keys(rig, n) for n in ARM}
    leg_before = keys(rig, LEG[0])
    hand_before = world(rig, ["LeftHand", "LeftForeArm"])

    assert run(rig) == {"FINISHED"}

    said = warnings(rig)
    assert f"Skipped chain {ARM[0]} > {ARM[1]}" in said and word in said, said
    assert all(np.array_equal(keys(rig, n), arm_keys[n]) for n in ARM)  # its keys untouched
    assert largest_change(hand_before, world(rig, ["LeftHand", "LeftForeArm"])) < 1e-3  # nothing moved there
    assert not np.allclose(keys(rig, LEG[0]), leg_before)  # the other chains are still refined


def test_what_follows_a_chain_bone_is_said_to_move_with_the_correction(rig):
    con = rig.pose.bones["Head"].constraints.new("COPY_ROTATION")
    con.target, con.subtarget = rig, "LeftUpLeg"
    rig["watch"] = 0.0
    driver = rig.driver_add('["watch"]').driver
    driver.type = "AVERAGE"
    var = driver.variables.new()
    var.type = "TRANSFORMS"
    var.targets[0].id, var.targets[0].bone_target = rig, "LeftForeArm"
    var.targets[0].transform_type = "ROT_Y"
    notes = overrides.notes(rig, list(rig_chains.chains_for_object(rig)))
    assert any('"Head" follows "LeftUpLeg"' in n and "moves with the correction" in n for n in notes), notes
    assert any('reads "LeftForeArm"' in n for n in notes), notes

    assert run(rig) == {"FINISHED"}
    said = warnings(rig)
    assert '"Head" follows "LeftUpLeg"' in said and 'reads "LeftForeArm"' in said, said


def second_armature(obj, roll_degrees: float):
    """A copy of `obj`'s armature (its bones rolled), animated by `obj`'s own action."""
    other = obj.copy()
    other.data = obj.data.copy()
    other.name = "Twin"
    bpy.context.scene.collection.objects.link(other)
    if roll_degrees:
        bpy.context.view_layer.objects.active = other
        bpy.ops.object.mode_set(mode="EDIT")
        for bone in other.data.edit_bones:
            bone.roll += math.radians(roll_degrees)
        bpy.ops.object.mode_set(mode="OBJECT")
    other.animation_data.action = anim_io.assigned_action(obj)[0]
    if getattr(other.animation_data, "action_slot", False) is None:
        other.animation_data.action_slot = anim_io.assigned_action(obj)[1]
    assert anim_io.sharing_objects(obj) == [other]
    return other


def test_an_action_shared_with_another_rest_pose_is_refused_by_the_poll(rig):
    second_armature(rig, 90.0)
    before = {n: keys(rig, n) for n in ARM + LEG}
    with bpy.context.temp_override(object=rig, active_object=rig, selected_objects=[rig]):
        problem = checks.run_problem(bpy.context)
    assert problem is not None and '"Twin"' in problem and "rest pose differs" in problem
    with pytest.raises(RuntimeError, match="rest pose differs"):
        run(rig)
    assert all(np.array_equal(keys(rig, n), before[n]) for n in before)


def test_an_action_shared_with_the_same_rest_pose_is_refined_once_and_said_so(rig):
    twin = second_armature(rig, 0.0)
    notes = overrides.notes(rig, list(rig_chains.chains_for_object(rig)))
    assert any('shared with "Twin"' in n for n in notes), notes
    before = keys(rig, LEG[0])
    assert run(rig) == {"FINISHED"}
    assert 'shared with "Twin"' in warnings(rig)
    assert not np.allclose(keys(twin, LEG[0]), before)  # the twin plays the same refined keys


def test_a_chain_listed_twice_is_refined_once_and_its_intervals_are_reported(rig):
    from twist_refiner.core import engine
    from twist_refiner.core.chains import Chain
    from twist_refiner.refine import refine_object

    chain = Chain(*LEG)
    summary = refine_object(
        rig, scene=bpy.context.scene, settings=engine.RefineSettings(), chains=[chain, Chain(*ARM), chain]
    )
    assert summary.intervals[chain] and any("listed twice" in w for w in summary.warnings)
