# SPDX-License-Identifier: GPL-3.0-or-later
"""The BVH path without Blender (numpy only): the importer's rest frames, refining, the kept text.

The comparison with Blender's own importer is in tests/blender/test_bvh_path.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.core.helpers import daz_hinge_errors
from twist_refiner.core import bvh as B
from twist_refiner.core import bvh_import, engine, experiment, refine_bvh, rest, sample, synthetic
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain, detect_chains


def twisted_walk(seed: int = 0, seconds: float = 2.0):
    clean = sample.walk(seconds=seconds, seed=seed)
    clean = B.parse(B.dumps(clean))  # a clip that was read, so the text is kept
    twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
    return clean, B.parse(B.dumps(twisted, columns)), errors


def test_bone_matrices_take_y_onto_the_bone_and_are_rotations():
    rng = np.random.default_rng(1)
    directions = Q.normalize_vector(rng.normal(size=(500, 3)))
    # Near and at -Y, where Blender's formula switches branches.
    directions = np.concatenate(
        (directions, Q.normalize_vector(np.array([[1e-3, -1.0, 0.0], [2e-4, -1.0, 2e-4], [0.0, -1.0, 0.0]])))
    )
    m = bvh_import.bone_rotations(directions)
    assert np.abs(m[..., :, 1] - directions).max() < 1e-6
    # Blender's series near -Y (1 + y below 6.1e-3) is exact to about 1e-5 relative, as its float32 is.
    assert np.abs(np.einsum("nij,nik->njk", m, m) - np.eye(3)).max() < 1e-4
    assert np.abs(np.linalg.det(m) - 1.0).max() < 1e-4
    assert np.array_equal(m[-1], np.diag([-1.0, -1.0, 1.0]))


def test_tails_follow_the_importers_rules():
    clip = sample.walk(seconds=0.1)
    heads = B.rest_heads(clip)
    tails = bvh_import.rest_tails(clip, heads)
    for i, joint in enumerate(clip.joints):
        kids = clip.children(i)
        if joint.end_site is not None:
            expected = heads[i] + joint.end_site
        elif kids:
            expected = heads[kids].mean(axis=0)
        else:
            expected = heads[i]
        if np.linalg.norm(expected - heads[i]) <= bvh_import.ZERO_LENGTH:
            expected = expected + np.array([0.0, bvh_import.ZERO_TAIL, 0.0])
        assert np.allclose(tails[i], expected), joint.name


def test_refining_removes_the_errors_and_keeps_every_other_token():
    clean, twisted, errors = twisted_walk()
    result = refine_bvh.refine_bvh(twisted)
    refined = B.parse(result.text)
    for name, mask in synthetic.error_masks(errors, clean.frame_count).items():
        i = clean.index(name)
        error = np.degrees(Q.angle_between(refined.local_rotations(i), clean.local_rotations(i)))[mask]
        assert error.max() < 0.01, name
    assert set(result.bones_changed) <= {n for e in errors for n in (e.chain.parent, e.chain.child)}
    before, after = twisted.source.split(), result.text.split()
    moved = {k for k, (a, b) in enumerate(zip(before, after, strict=True)) if a != b}
    start = len(twisted.source[: B._motion_values_start(twisted.source)].split())
    allowed = {
        start + f * twisted.motion.shape[1] + c
        for n in result.bones_changed
        for c in twisted.rotation_columns(twisted.index(n))
        for f in range(twisted.frame_count)
    }
    assert moved and moved <= allowed
    assert twisted.source == B.dumps(twisted)  # the input clip was not changed
    assert all(iv.frame_start >= refine_bvh.FIRST_FRAME for ivs in result.intervals.values() for iv in ivs)


def test_the_importers_frames_give_what_the_files_own_frames_give():
    """Rest frames only change the coordinates the engine works in, not its answer: the same
    engine on the file's joint frames (rest = identity) corrects the same way to 1e-9°."""
    _clean, twisted, _errors = twisted_walk(seed=3)
    result = refine_bvh.refine_bvh(twisted)
    chains = detect_chains(B.bone_records(twisted)).chains
    names = {n for c in chains for n in (c.parent, c.child)}
    rotations = {n: twisted.local_rotations(twisted.index(n)) for n in names}
    geometries = {c: bvh_import.joint_geometry(twisted, c) for c in chains}
    expected, results = engine.refine_chains(rotations, chains, geometries, fps=twisted.fps)
    for name in names:
        i = twisted.index(name)
        angle = np.degrees(Q.angle_between(result.clip.local_rotations(i), expected[name]))
        assert angle.max() < 1e-9, name
    assert {c: [(iv.first + 1, iv.last + 1) for iv in r.intervals] for c, r in results.items()} == {
        c: [(iv.frame_start, iv.frame_end) for iv in ivs] for c, ivs in result.intervals.items()
    }


def test_detect_only_changes_nothing_and_a_clean_clip_comes_back_as_it_was():
    _clean, twisted, _errors = twisted_walk()
    found = refine_bvh.refine_bvh(twisted, detect_only=True)
    assert found.clip is None and found.text is None and found.bones_changed == []
    assert any(found.intervals.values()) and "nothing was changed" in found.message
    clean = B.parse(B.dumps(sample.walk(seconds=1.0)))
    result = refine_bvh.refine_bvh(clean)
    assert result.text == clean.source and result.message.startswith("No twist errors found on")


@pytest.mark.parametrize(
    "chain, message",
    [
        (Chain("LeftArm", "Nope"), 'no bone named "Nope"'),
        (Chain("LeftArm", "LeftArm"), "is both parent and child"),
        (Chain("LeftForeArm", "LeftArm"), "is not below"),
    ],
)
def test_bad_chains_are_refused_with_the_reason(chain, message):
    with pytest.raises(refine_bvh.RefineError, match=message):
        refine_bvh.refine_bvh(sample.walk(seconds=0.2), chains=[chain])


def test_a_chain_over_a_rotating_bone_is_skipped_with_a_warning():
    clip = sample.walk(seconds=0.5)
    result = refine_bvh.refine_bvh(clip, chains=[Chain("LeftShoulder", "LeftForeArm"), Chain("LeftArm", "LeftForeArm")])
    assert result.chains == [Chain("LeftArm", "LeftForeArm")]
    assert any('"LeftArm" between them rotates' in w for w in result.warnings)


def test_too_short_a_clip_is_refused():
    clip = sample.walk(seconds=0.5)
    short = B.BVH(clip.joints, clip.frame_time, clip.motion[:2].copy())
    with pytest.raises(refine_bvh.RefineError, match="at least 3"):
        refine_bvh.refine_bvh(short)


def test_intervals_too_long_are_told_the_files_own_rate_not_a_scenes():
    """A BVH read without a scene has its file's rate: no rate to change is suggested, only the limit."""
    _clean, twisted, _errors = twisted_walk()
    result = refine_bvh.refine_bvh(twisted, engine.RefineSettings(max_interval=0.05))
    advice = [w for w in result.warnings if "not corrected" in w]
    assert len(advice) == 1, result.warnings
    assert "Longest Interval (0.05 s = 6 frames at 120 fps)" in advice[0]
    assert "120 fps is the file's own frame rate" in advice[0] and "--max-interval" in advice[0]
    assert "Output Properties" not in advice[0] and "would be" not in advice[0]


def test_clips_of_one_skeleton_share_its_rig_and_another_skeleton_gets_its_own():
    _, first, _ = twisted_walk(seed=0)
    _, second, _ = twisted_walk(seed=1)  # the same skeleton, other motion and errors
    rig = bvh_import.import_rig(first)
    assert bvh_import.import_rig(second) is rig
    with pytest.raises(ValueError):
        rig.heads[0, 0] = 1.0  # shared by the clips: read-only
    longer = B.parse(B.dumps(second))
    longer.joints[2].offset = longer.joints[2].offset * 1.5
    other = bvh_import.import_rig(longer)
    assert other is not rig and not np.allclose(other.heads, rig.heads)
    # A clip refined after another of its skeleton gives what it gives on its own rig.
    reused = refine_bvh.refine_bvh(second)
    bvh_import._rigs.clear()
    fresh = refine_bvh.refine_bvh(second)
    assert reused.text == fresh.text and reused.intervals == fresh.intervals
    assert bvh_import.import_rig(second) is not rig


PAPER = engine.RefineSettings(estimator="paper")


@pytest.mark.parametrize("name", ["05_13", "02_01"])
def test_the_experiment_and_the_batch_refine_the_papers_protocol_alike(cmu_clip, name):
    """The paper's protocol (its errors, its parent-child chains, its estimator) gives the same
    intervals and refined rotations in the experiment (BVH joint frames) as through the batch's
    BVH path (the importer's frames), the hand's chains included."""
    twisted, _errors, _columns = sample.with_twist_errors(B.read(cmu_clip(name)), np.random.default_rng(0))
    skel = experiment.bvh_skeleton(twisted)
    assert any(len(twisted.children(twisted.index(c.child))) > 1 for c in skel.chains)  # a hand chain
    expected, results = engine.refine_chains(skel.rotations, skel.chains, skel.geometries, fps=skel.fps, settings=PAPER)
    got = refine_bvh.refine_bvh(twisted, PAPER, chains=skel.chains)
    assert {c: [(iv.first + 1, iv.last + 1) for iv in r.intervals] for c, r in results.items()} == {
        c: [(iv.frame_start, iv.frame_end) for iv in ivs] for c, ivs in got.intervals.items()
    }
    for bone, rotations in skel.local(expected).items():
        angle = np.degrees(Q.angle_between(got.clip.local_rotations(twisted.index(bone)), rotations))
        assert angle.max() < 1e-6, bone


def test_the_papers_grandchild_vector_is_the_papers_for_every_default_chain(cmu_clip):
    """Eq. 10's b_GC in the file's joint frames: the hand (several children) gives its frame's Z
    axis, as the paper takes; every other child the direction to its one child's head. The
    experiment's geometry is the batch's own (`bvh_import.chain_geometry`) in the importer's frames."""
    clip = B.read(cmu_clip("05_13"))
    skel = experiment.bvh_skeleton(clip)
    rig = bvh_import.import_rig(clip)
    heads = B.rest_heads(clip)
    hands = 0
    for chain in skel.order:
        b_gc = bvh_import.joint_geometry(clip, chain).grandchild_dir
        child = clip.index(chain.child)
        if len(clip.children(child)) > 1:
            hands += 1
            assert b_gc == pytest.approx([0.0, 0.0, 1.0], abs=1e-12), chain.label
        else:
            to_gc = heads[clip.index(chain.grandchild)] - heads[child]
            assert b_gc == pytest.approx(to_gc / np.linalg.norm(to_gc), abs=1e-12), chain.label
        in_bone_frame = Q.rotate(Q.conjugate(rig.rest[rig.index(chain.child)]), b_gc)
        assert skel.geometries[chain].grandchild_dir == pytest.approx(in_bone_frame, abs=1e-12), chain.label
    assert hands == 4  # both forearm chains and both chains across the elbow


def test_a_child_with_several_children_reads_its_z_axis_whatever_grandchild_is_named():
    def b_gc(grandchild, branches):
        return rest.grandchild_direction(np.eye(3), np.zeros(3), grandchild, branches)

    assert b_gc(np.array([0.0, 0.0, 5.0]), True) == pytest.approx([0, 0, 1])
    assert b_gc(np.array([3.0, 0.0, 0.0]), False) == pytest.approx([1, 0, 0])
    assert b_gc(np.zeros(3), False) == pytest.approx([0, 1, 0])  # no length: the child's own axis
    assert b_gc(None, False) == pytest.approx([0, 1, 0])


def test_a_daz_like_rig_moves_as_the_clip_it_was_made_from(cmu_clip):
    cmu, daz, _twisted, _errors = daz_hinge_errors(cmu_clip("02_01"))
    for before, after in [("LeftHand", "lHand"), ("RightForeArm", "rForearmTwist"), ("LeftFoot", "lFoot")]:
        turn = Q.angle_between(experiment.global_rotation(cmu, {}, before), experiment.global_rotation(daz, {}, after))
        assert np.degrees(turn).max() < 1e-5, after  # the file's six decimals
    axis = daz.joints[daz.index("lForearmBend")].offset
    _, swing = Q.twist_swing_angles(daz.local_rotations(daz.index("lShldrTwist")), axis)
    twist, _ = Q.twist_swing_angles(daz.local_rotations(daz.index("lShldrBend")), axis)
    assert np.degrees(swing).max() < 1e-5 and np.degrees(np.abs(twist)).max() < 1e-5
    assert np.degrees(np.abs(Q.twist_angle(cmu.local_rotations(cmu.index("LeftArm")), axis))).max() > 20.0


def test_roll_errors_on_in_line_twist_bones_are_found_across_the_hinge_and_removed(cmu_clip):
    """Detection starts the upper limb's chains at its twist bone and the clip takes them across the
    elbow to the forearm's twist bone (which the error makes twist) and across the knee to the foot."""
    _cmu, daz, twisted, errors = daz_hinge_errors(cmu_clip("02_01"))
    result = refine_bvh.refine_bvh(twisted, name="daz")
    assert result.warnings == []
    for error in errors:
        rows = [
            iv
            for chain, ivs in result.intervals.items()
            if chain.parent == error.chain.parent and chain.child == error.chain.child
            for iv in ivs
            if iv.frame_start - 1 <= error.first and error.last <= iv.frame_end - 1
        ]
        assert len(rows) == 1 and rows[0].corrected and rows[0].form == "hinge", error
        assert abs(rows[0].peak - error.offset) < 1.0, error
    refined = B.parse(result.text)
    for bone in ("lShldrTwist", "rShldrTwist", "lThighTwist"):
        i = daz.index(bone)
        assert np.degrees(Q.angle_between(refined.local_rotations(i), daz.local_rotations(i))).max() < 0.5, bone
    for bone in ("lHand", "rHand", "lFoot", "lToe"):
        after, before = (experiment.global_rotation(clip, {}, bone) for clip in (refined, twisted))
        assert np.degrees(Q.angle_between(after, before)).max() < 1e-4, bone
    assert not {"lForearmBend", "rForearmBend", "lShin", "lShldrBend", "lThighBend"} & set(result.bones_changed)


DAZ_OF_CMU = {"Shoulder": "Collar", "Arm": "ShldrTwist", "ForeArm": "ForearmTwist", "UpLeg": "ThighTwist"}


def _daz_label(chain: Chain) -> str:
    """The Daz-like split's name of a CMU chain: each parent its segment's twist bone, the forearm
    carried across the elbow as its two bones, a child the first bone of its segment."""
    names = []
    for k, bone in enumerate(chain.bones):
        side, role = bone[0].lower(), bone.removeprefix("Left").removeprefix("Right")
        daz = DAZ_OF_CMU.get(role, sample.DAZ_NAMES.get(bone, role)) if k == 0 else sample.DAZ_NAMES.get(bone)
        if k and bone in sample.DAZ_SPLITS:
            bend, twist = sample.DAZ_SPLITS[bone]
            names += [bend, twist] if k < len(chain.bones) - 1 else [bend]
            continue
        names.append(side + daz if k == 0 and role in DAZ_OF_CMU else daz)
    return " > ".join(names)


@pytest.mark.parametrize("clip", ["05_13", "01_01", "09_12"])
def test_a_daz_like_split_of_a_clip_refines_as_the_clip_itself(cmu_clip, clip):
    """Each parent is read with the bones above it in its segment (lShldrBend ⊗ lShldrTwist, as CMU's
    LeftArm), so the split rig gives the clip's own chains, intervals and offsets; the real elbow flip
    of 05_13 is found and removed across the elbow with the hand's global orientation kept."""
    cmu = B.read(cmu_clip(clip))
    daz = B.parse(B.dumps(sample.split_twist_joints(cmu)))
    before, after = refine_bvh.refine_bvh(cmu), refine_bvh.refine_bvh(daz)
    assert sorted(_daz_label(c) for c in before.chains) == sorted(c.label for c in after.chains)

    def rows(result, label):
        return sorted(
            (label(c), iv.frame_start, iv.frame_end, iv.status, round(iv.peak, 1))
            for c, ivs in result.intervals.items()
            for iv in ivs
        )

    found = rows(after, lambda c: c.label)
    assert found and rows(before, _daz_label) == found
    if clip == "05_13":
        flip = [r for r in found if r[0].startswith("rShldrTwist > ") and r[1] <= 434 and r[2] >= 444]
        assert len(flip) == 1 and flip[0][3] == "corrected" and abs(flip[0][4]) > 150.0
        refined = B.parse(after.text)
        hand = [experiment.global_rotation(c, {}, "rHand") for c in (refined, daz)]
        assert np.degrees(Q.angle_between(*hand)).max() < 1e-3
