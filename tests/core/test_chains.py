# SPDX-License-Identifier: GPL-3.0-or-later
"""Chain detection from bone names and, where names fail, from the hierarchy.

The rigs are built from one humanoid layout (armature space, Z up, the character's left at
+X) and a name family; tests/blender/test_chains_blender.py builds the same rigs as real
armatures.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.core.helpers import CMU, FAMILIES, expected_chains, fmt, humanoid_bones, records
from twist_refiner.core.chains import Chain, ChainDetection, chain_problem, detect_chains, parse_name, segment_above


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_names_of_each_family(family: str) -> None:
    spec = FAMILIES[family]
    found = detect_chains(records(humanoid_bones(spec)))
    assert found.method == "names"
    assert found.chains == expected_chains(spec)
    assert "chains from the bone names" in found.message


@pytest.mark.parametrize("family", ["unreal", "character_creator", "biped", "dot_l", "rigify_def", "makehuman"])
def test_twist_helpers_are_never_chain_bones(family: str) -> None:
    """Leaf twist helpers, and the in-line halves of a split segment whose names do not say they roll."""
    spec = FAMILIES[family]
    inline = [t for t in spec.inline.values() if "twist" not in t.lower()]
    helper_names = {fmt(t, s) for t in [*spec.helpers, *inline] for s in "LR"}
    found = detect_chains(records(humanoid_bones(spec)))
    used = {n for c in found for n in (c.parent, c.child, c.grandchild)}
    assert helper_names and not helper_names & used


def test_chains_are_root_first_per_limb() -> None:
    found = detect_chains(records(humanoid_bones(CMU)))
    parents = [c.parent for c in found]
    assert parents[:5] == ["LeftShoulder", "LeftArm", "LeftForeArm", "LeftUpLeg", "LeftLeg"]
    for c in found:  # every chain's child comes later as a parent (or ends the limb)
        if c.child in parents:
            assert parents.index(c.child) > parents.index(c.parent)


def test_bone_order_does_not_matter() -> None:
    bones = records(humanoid_bones(FAMILIES["unreal"]))
    assert detect_chains(bones[::-1]).chains == detect_chains(bones).chains


def test_def_preferred_over_org_and_controls_ignored() -> None:
    found = detect_chains(records(humanoid_bones(FAMILIES["rigify_def"])))
    assert all(n.startswith("DEF-") for c in found for n in (c.parent, c.child, c.grandchild))
    assert Chain("DEF-shoulder.L", "DEF-upper_arm.L", "DEF-forearm.L") in found.chains


def test_hierarchy_fallback_on_unknown_names() -> None:
    named = humanoid_bones(CMU)
    rename = {b[0]: f"joint{i:02d}" for i, b in enumerate(named)}
    anonymous = [(rename[n], rename.get(p) if p else None, h) for n, p, h, _t in named]
    found = detect_chains(anonymous)
    assert found.method == "hierarchy"
    assert "hierarchy" in found.message
    expected = [Chain(rename[c.parent], rename[c.child], rename[c.grandchild]) for c in expected_chains(CMU)]
    assert found.chains == expected


def test_hierarchy_fallback_ignores_leaf_twist_helpers() -> None:
    named = humanoid_bones(FAMILIES["unreal"])
    rename = {b[0]: f"b{i}" for i, b in enumerate(named)}
    found = detect_chains([(rename[n], rename.get(p) if p else None, h) for n, p, h, _t in named])
    expected = [
        Chain(rename[c.parent], rename[c.child], rename[c.grandchild]) for c in expected_chains(FAMILIES["unreal"])
    ]
    assert found.method == "hierarchy"
    assert found.chains == expected


@pytest.mark.parametrize(
    "axes",
    [
        lambda h: (h[0], h[2], -h[1]),  # Y up: an FBX armature whose object carries the axis change
        lambda h: (h[0], -h[2], h[1]),  # Y down
        lambda h: (-h[1], h[0], h[2]),  # Z up, facing +X: the limbs mirror across Y
    ],
    ids=["y_up", "y_down", "facing_x"],
)
def test_hierarchy_fallback_reads_the_rig_in_its_own_axes(axes) -> None:
    named = humanoid_bones(CMU)
    rename = {b[0]: f"j{i}" for i, b in enumerate(named)}
    turned = [(rename[n], rename.get(p) if p else None, axes(np.asarray(h, dtype=float))) for n, p, h, _t in named]
    expected = [Chain(rename[c.parent], rename[c.child], rename[c.grandchild]) for c in expected_chains(CMU)]
    found = detect_chains(turned)
    assert found.method == "hierarchy"
    assert found.chains == expected


def test_fallback_does_not_depend_on_scale_or_offset() -> None:
    named = humanoid_bones(CMU)
    rename = {b[0]: f"j{i}" for i, b in enumerate(named)}
    scaled = [
        (rename[n], rename.get(p) if p else None, np.asarray(h) * 37.0 + (0.0, 2.0, 5.0)) for n, p, h, _t in named
    ]
    assert len(detect_chains(scaled)) == 10


@pytest.mark.parametrize(
    "bones",
    [
        [("Bone", None, (0, 0, 0))],
        [(f"Tentacle{i}", f"Tentacle{i - 1}" if i else None, (0.0, 0.0, 0.3 * i)) for i in range(12)],
        [("Root", None, (0, 0, 0))]
        + [(f"Tail{i}", "Root" if i == 0 else f"Tail{i - 1}", (0, 0.2 * (i + 1), 0.5)) for i in range(6)],
    ],
    ids=["single_bone", "tentacle", "tail"],
)
def test_unrecognized_rig_gives_no_chains_and_a_message(bones) -> None:
    found = detect_chains(bones)
    assert isinstance(found, ChainDetection)
    assert found.chains == [] and found.method == "none"
    assert "No limb chains found" in found.message and "by hand" in found.message


def test_empty_armature() -> None:
    found = detect_chains([])
    assert not found and found.message == "The armature has no bones."


def test_only_one_side_named() -> None:
    bones = [b for b in records(humanoid_bones(CMU)) if not b[0].startswith("Right")]
    found = detect_chains(bones)
    assert [c.parent for c in found] == ["LeftShoulder", "LeftArm", "LeftForeArm", "LeftUpLeg", "LeftLeg"]


def test_missing_hand_ends_the_arm_chains() -> None:
    bones = [
        b for b in records(humanoid_bones(CMU)) if "Hand" not in b[0] and "Finger" not in b[0] and "Thumb" not in b[0]
    ]
    found = detect_chains(bones)
    assert Chain("LeftArm", "LeftForeArm", None) in found.chains
    assert not any(c.parent == "LeftForeArm" for c in found)


def test_zero_length_parent_child_is_skipped() -> None:
    bones = [(n, p, (0.03, 0.0, 1.45) if n == "LeftArm" else h) for n, p, h in records(humanoid_bones(CMU))]
    found = detect_chains(bones)
    assert not any(c.parent == "LeftShoulder" for c in found)


@pytest.mark.parametrize(
    ("name", "side", "role"),
    [
        ("mixamorig:LeftForeArm", "L", "forearm"),
        ("mixamorig3:RightUpLeg", "R", "thigh"),
        ("DEF-upper_arm.L.001", "L", "upper_arm"),
        ("ORG-shin.R", "R", "shin"),
        ("MCH-forearm_ik.L", None, None),
        ("upper_arm_fk.L", "L", None),
        ("clavicle_r", "R", "shoulder"),
        ("lowerarm_twist_01_l", "L", None),
        ("CC_Base_R_Forearm", "R", "forearm"),
        ("CC_Base_L_UpperarmTwist01", "L", None),
        ("lShldrBend", "L", "upper_arm"),
        ("rForearmTwist", "R", None),
        ("rThighBend", "R", "thigh"),
        ("Bip01 L UpperArm", "L", "upper_arm"),
        ("Bip001 R Toe0", "R", "toe"),
        ("Bip01 L UpArmTwist", "L", None),
        ("LeftArmRoll", "L", None),
        ("LThumb", "L", "finger"),
        ("LHipJoint", "L", None),
        ("LowerBack", None, None),
        ("thigh.R", "R", "thigh"),
        ("Left_Hand", "L", "hand"),
        ("HandRight", "R", "hand"),
    ],
)
def test_parse_name(name: str, side: str | None, role: str | None) -> None:
    parsed = parse_name(name)
    assert (parsed.side, parsed.role) == (side, role)


def test_detection_is_fast_on_a_big_rig() -> None:
    import time

    bones = records(humanoid_bones(FAMILIES["rigify_def"]))
    extra = [(f"MCH-extra{i}", bones[i % len(bones)][0], (0.0, 0.0, 1.0)) for i in range(800)]
    start = time.perf_counter()
    found = detect_chains(bones + extra)
    assert found.chains == expected_chains(FAMILIES["rigify_def"])
    assert time.perf_counter() - start < 0.25


def test_hinge_chains_cross_the_elbow_and_knee() -> None:
    found = detect_chains(records(humanoid_bones(CMU)))
    assert [c.label for c in found.hinges] == [
        "LeftArm > LeftForeArm > LeftHand",
        "LeftUpLeg > LeftLeg > LeftFoot",
        "RightArm > RightForeArm > RightHand",
        "RightUpLeg > RightLeg > RightFoot",
    ]
    assert all(c.form == "hinge" for c in found.hinges) and all(c.form == "direct" for c in found.chains)
    order = [c.label for c in found.with_hinges()]
    # Each hinge chain comes after the parent-child chain of its parent, before the chain below it.
    assert order.index("LeftArm > LeftForeArm > LeftHand") == order.index("LeftArm > LeftForeArm") + 1
    assert order.index("LeftForeArm > LeftHand") > order.index("LeftArm > LeftForeArm > LeftHand")
    assert found.warnings == []


def test_split_segments_start_their_chains_at_the_twist_bone() -> None:
    """Daz Genesis 8: the upper arm's roll is in lShldrTwist, the elbow (lForearmBend) a hinge, and
    the counter-twist goes to lForearmTwist or, where that never twists, to the hand."""
    found = detect_chains(records(humanoid_bones(FAMILIES["daz_genesis8"])))
    assert [c.label for c in found.with_hinges() if c.parent.startswith("l")] == [
        "lCollar > lShldrBend",
        "lShldrTwist > lForearmBend",
        "lShldrTwist > lForearmBend > lForearmTwist > lHand",
        "lShldrTwist > lForearmBend > lForearmTwist",
        "lForearmTwist > lHand",
        "lThighTwist > lShin",
        "lThighTwist > lShin > lFoot",
        "lShin > lFoot",
    ]
    assert len(found.hinges) == 6 and found.warnings == []
    assert Chain("lShldrTwist", "lForearmTwist", "lHand", ("lForearmBend",), ("lShldrBend",)) in found.hinges
    assert {c.above for c in found.with_hinges() if "Twist" in c.parent} == {
        ("lShldrBend",),
        ("lForearmBend",),
        ("lThighBend",),
        ("rShldrBend",),
        ("rForearmBend",),
        ("rThighBend",),
    }


def test_a_twist_bone_named_by_hand_gets_the_bones_above_it_as_detection_gives_them() -> None:
    bones = records(humanoid_bones(FAMILIES["daz_genesis8"]))
    parents = {name: parent for name, parent, _head in bones}
    found = detect_chains(bones)
    for chain in found.with_hinges():
        assert segment_above(parents.get, chain.parent) == chain.above
        assert chain_problem(parents, parents.get, chain) is None
    wrong = Chain("lShldrTwist", "lForearmBend", above=("lCollar",))
    assert "above" in chain_problem(parents, parents.get, wrong)
    assert segment_above(parents.get, "upperarm_twist_01_l") == ()


@pytest.mark.parametrize("family", ["rigify_def", "makehuman"])
def test_split_halves_whose_names_do_not_say_which_rolls_are_left_out_and_said_so(family: str) -> None:
    found = detect_chains(records(humanoid_bones(FAMILIES[family])))
    assert found.method == "names" and found.hinges == []
    assert len(found.warnings) == 1 and found.warnings[0] in found.message
    assert "do not say which one holds its roll" in found.warnings[0]
    forearm = "DEF-forearm.L.001 > DEF-hand.L" if family == "rigify_def" else "lowerarm02.L > wrist.L"
    assert forearm in found.warnings[0]


def test_hinge_chains_from_the_hierarchy() -> None:
    cmu = records(humanoid_bones(CMU))
    anonymous = {name: f"bone{i}" for i, (name, _, _) in enumerate(cmu)}
    found = detect_chains([(anonymous[n], anonymous.get(p) if p else None, h) for n, p, h in cmu])
    assert found.method == "hierarchy"
    assert len(found.hinges) == 4 and all(len(c.middle) == 1 for c in found.hinges)


def test_a_limb_found_on_one_side_only_is_warned_about() -> None:
    bones = [b for b in records(humanoid_bones(CMU)) if not b[0].startswith(("RightForeArm", "RightHand"))]
    found = detect_chains(bones)
    assert any("LeftForeArm > LeftHand" in w and "right" in w for w in found.warnings)
    assert found.warnings[0] in found.message
