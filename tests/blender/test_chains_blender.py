# SPDX-License-Identifier: GPL-3.0-or-later
"""Chains on real armatures: each naming family, CMU clips, an unrecognized rig, editing."""

from __future__ import annotations

import bpy
import pytest

from tests.blender.helpers import build_armature
from tests.core.helpers import CMU, FAMILIES, expected_chains, humanoid_bones
from twist_refiner import rig_chains
from twist_refiner.core.chains import Chain

CMU_CHAINS = expected_chains(CMU)


def stored(obj) -> list[Chain]:
    return rig_chains.stored_chains(obj.data, enabled_only=False)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_each_naming_family_on_a_real_armature(clean_file, family: str) -> None:
    spec = FAMILIES[family]
    obj = build_armature(family, humanoid_bones(spec))
    assert rig_chains.detect(obj.data).chains == expected_chains(spec)
    # Automatic: the direct chains and, after each, the one across the hinge a clip may take instead.
    assert [c for c in rig_chains.chains_for_object(obj) if not c.middle] == expected_chains(spec)
    # Automatic chains are computed, not stored: draw() may call this.
    assert not obj.data.twist_refiner_chains.initialized
    assert len(obj.data.twist_refiner_chains.chains) == 0


def test_twist_helpers_on_a_real_unreal_armature(clean_file) -> None:
    obj = build_armature("ue", humanoid_bones(FAMILIES["unreal"]))
    used = {n for c in rig_chains.chains_for_object(obj) for n in (c.parent, c.child, c.grandchild)}
    assert {"upperarm_twist_01_l", "lowerarm_twist_01_r", "thigh_twist_01_l", "calf_twist_01_r"} & used == set()
    assert {"upperarm_twist_01_l", "calf_twist_01_r"} <= set(obj.data.bones.keys())


@pytest.mark.parametrize("clip", ["09_03", "02_01"])
@pytest.mark.parametrize("rotate_mode", ["NATIVE", "QUATERNION"])
def test_cmu_clips(import_bvh, cmu_clip, clip: str, rotate_mode: str) -> None:
    obj = import_bvh(cmu_clip(clip), frames=(1, 20), rotate_mode=rotate_mode)
    found = rig_chains.detect(obj.data)
    assert found.method == "names"
    assert found.chains == CMU_CHAINS


def test_cmu_hierarchy_fallback_when_names_are_unknown(import_bvh, cmu_clip) -> None:
    obj = import_bvh(cmu_clip("09_03"), frames=(1, 10))
    rename = {b.name: f"joint{i:02d}" for i, b in enumerate(obj.data.bones)}
    for old, new in rename.items():
        obj.data.bones[old].name = new
    found = rig_chains.detect(obj.data)
    assert found.method == "hierarchy", found.message
    assert found.chains == [Chain(rename[c.parent], rename[c.child], rename[c.grandchild]) for c in CMU_CHAINS]


def test_unrecognized_rig_gives_no_chains_and_the_reset_operator_says_why(clean_file, capsys) -> None:
    bones = [
        (f"Tentacle{i}", f"Tentacle{i - 1}" if i else None, (0.0, 0.0, 0.3 * i), (0.0, 0.0, 0.3 * i + 0.3))
        for i in range(8)
    ]
    obj = build_armature("tentacle", bones)
    assert rig_chains.chains_for_object(obj) == []
    found = rig_chains.detect(obj.data)
    assert found.method == "none" and "No limb chains found" in found.message
    assert bpy.ops.anim.twist_chains_reset() == {"FINISHED"}  # a WARNING report, printed
    assert "No limb chains found" in capsys.readouterr().out
    assert obj.data.twist_refiner_chains.initialized and len(obj.data.twist_refiner_chains.chains) == 0


def test_reset_stores_the_detection_and_edits_are_used(clean_file) -> None:
    obj = build_armature("cmu", humanoid_bones(CMU))
    assert bpy.ops.anim.twist_chains_reset() == {"FINISHED"}
    chain_set = obj.data.twist_refiner_chains
    assert chain_set.initialized and stored(obj) == CMU_CHAINS

    chain_set.chains[0].enabled = False
    assert rig_chains.chains_for_object(obj) == CMU_CHAINS[1:]

    chain_set.chains[1].child = "NoSuchBone"
    assert rig_chains.chain_problems(obj.data) == ['Armature "cmu" has no bone named "NoSuchBone"']
    chain_set.chains[1].child = "LeftHand"  # a grandchild is fine: it is below the parent
    assert rig_chains.chain_problems(obj.data) == []
    chain_set.chains[1].child = "RightHand"
    assert rig_chains.chain_problems(obj.data) == ['"RightHand" is not below "LeftArm" in the hierarchy']

    assert bpy.ops.anim.twist_chains_reset() == {"FINISHED"}
    assert stored(obj) == CMU_CHAINS and all(c.enabled for c in chain_set.chains)


def test_add_and_remove_chains(clean_file) -> None:
    obj = build_armature("cmu", humanoid_bones(CMU))
    obj.data.bones.active = obj.data.bones["Spine"]
    # The first edit stores the automatic chains, then adds one from the active bone.
    assert bpy.ops.anim.twist_chain_add() == {"FINISHED"}
    chain_set = obj.data.twist_refiner_chains
    assert stored(obj) == [*CMU_CHAINS, Chain("Spine", "Spine1", "Neck")]
    assert chain_set.active_index == len(CMU_CHAINS)

    chain_set.active_index = 0
    assert bpy.ops.anim.twist_chain_remove() == {"FINISHED"}
    assert stored(obj) == [*CMU_CHAINS[1:], Chain("Spine", "Spine1", "Neck")]
    while len(chain_set.chains):
        bpy.ops.anim.twist_chain_remove()
    assert rig_chains.chains_for_object(obj) == []  # stored and empty: no automatic fallback
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.anim.twist_chain_remove()


def test_chain_operators_need_an_armature(clean_file) -> None:
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.objects.active = empty
    for op in (bpy.ops.anim.twist_chains_reset, bpy.ops.anim.twist_chain_add, bpy.ops.anim.twist_chain_remove):
        assert not op.poll()
    assert rig_chains.chains_for_object(empty) == []


def test_stored_chains_survive_save_and_reload(clean_file, tmp_path) -> None:
    obj = build_armature("cmu", humanoid_bones(CMU))
    bpy.ops.anim.twist_chains_reset()
    obj.data.twist_refiner_chains.chains[2].enabled = False
    path = str(tmp_path / "chains.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["cmu"]
    assert obj.data.twist_refiner_chains.initialized
    assert stored(obj) == CMU_CHAINS
    assert rig_chains.chains_for_object(obj) == CMU_CHAINS[:2] + CMU_CHAINS[3:]
