# SPDX-License-Identifier: GPL-3.0-or-later
"""Each limb's form from the rig and the data: across the hinge where the middle bone does not
twist (CMU's elbow and knee), direct where it does; the console command's default run on both."""

from __future__ import annotations

import json

import numpy as np

from tests.core.helpers import HINGE_EVENT, console, hinge_event_outcome, twisted_walk_file
from twist_refiner.core import bvh as B
from twist_refiner.core import quaternion as Q
from twist_refiner.core import refine_bvh, sample
from twist_refiner.core.chains import Chain


def chains_of(clip: B.BVH) -> list[Chain]:
    """The chains a default run on `clip` refines, in order."""
    return refine_bvh.refine_bvh(clip, detect_only=True).chains


def test_cmu_limbs_cross_the_hinge_and_3dof_limbs_stay_direct(cmu_clip):
    cmu = chains_of(B.read(cmu_clip("05_13")))
    labels = [c.label for c in cmu]
    assert sorted(c.label for c in cmu if c.middle) == [
        "LeftArm > LeftForeArm > LeftHand",
        "LeftUpLeg > LeftLeg > LeftFoot",
        "RightArm > RightForeArm > RightHand",
        "RightUpLeg > RightLeg > RightFoot",
    ]
    # In the place of the direct chain, whose child never twists: root-first down the limb.
    assert "RightArm > RightForeArm" not in labels and len(cmu) == 10
    assert labels.index("RightShoulder > RightArm") + 1 == labels.index("RightArm > RightForeArm > RightHand")
    assert labels.index("RightArm > RightForeArm > RightHand") + 1 == labels.index("RightForeArm > RightHand")
    # The sample walk's forearms and shins twist about their axes, as full 3-DOF joints do.
    assert [c.form for c in chains_of(sample.walk(seconds=2.0, seed=0))] == ["direct"] * 10


def test_a_forearm_that_twists_makes_that_arm_direct(cmu_clip):
    clip = B.read(cmu_clip("05_13"))
    i = clip.index("LeftForeArm")
    # A roll about the forearm's own axis (BVH Y from elbow to wrist here): a 3-DOF elbow.
    roll = np.radians(20.0) * np.sin(np.linspace(0.0, 12.0, clip.frame_count))
    twist = np.stack([np.cos(roll / 2), 0 * roll, np.sin(roll / 2), 0 * roll], axis=1)
    clip.set_local_rotations(i, Q.multiply(clip.local_rotations(i), twist))
    hinges = sorted(c.parent for c in chains_of(clip) if c.middle)
    assert hinges == ["LeftUpLeg", "RightArm", "RightUpLeg"]


def test_console_default_run_fixes_the_real_elbow_flip(cmu_clip, tmp_path):
    name, parent, _first, _last = HINGE_EVENT
    src = cmu_clip(name)
    out_dir, report = tmp_path / "out", tmp_path / "report.json"
    result = console(src, "--output", out_dir, "--report", report)
    assert result.returncode == 0, result.stdout + result.stderr
    record = json.loads(report.read_text())["files"][0]
    seen = hinge_event_outcome(src, out_dir / f"{name}.bvh", record)
    assert seen.chain == {
        "parent": parent,
        "child": "RightHand",
        "grandchild": "RightFingerBase",
        "form": "hinge",
        "middle": ["RightForeArm"],
    }
    assert seen.interval is not None and seen.interval["corrected"] and abs(seen.interval["peak"]) > 100
    assert seen.arm_moved > 100  # the upper arm's roll was turned back ...
    assert seen.hand_moved <= 0.1  # ... the hand kept where it was ...
    assert not seen.forearm_changed  # ... and the hinge carried along, never written.
    assert "across a hinge (" in record["armatures"][0]["message"]


def test_an_error_turned_back_in_the_forearm_keeps_that_arm_direct(cmu_clip):
    """The paper's error on a CMU clip (the forearm counter-rotated): the direct chain's, not the hinge's."""
    clean = B.read(cmu_clip("02_01"))
    twisted, errors, _columns = sample.with_twist_errors(clean, np.random.default_rng(0))
    assert {(e.chain.parent, e.chain.child) for e in errors} == {("LeftUpLeg", "LeftLeg"), ("LeftForeArm", "LeftHand")}
    result = refine_bvh.refine_bvh(twisted)
    assert sorted(c.parent for c in result.chains if c.middle) == ["RightArm", "RightUpLeg"]
    leg = clean.index("LeftLeg")
    assert np.degrees(Q.angle_between(result.clip.local_rotations(leg), clean.local_rotations(leg))).max() < 1.0


def test_console_default_run_keeps_3dof_limbs_direct(tmp_path):
    src = twisted_walk_file(tmp_path / "walk.bvh")
    report = tmp_path / "report.json"
    result = console(src, "--output", tmp_path / "out", "--report", report)
    assert result.returncode == 0, result.stdout + result.stderr
    chains = json.loads(report.read_text())["files"][0]["armatures"][0]["chains"]
    assert len(chains) == 10 and {c["form"] for c in chains} == {"direct"}
    assert not any("middle" in c for c in chains)
