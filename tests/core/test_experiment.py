# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic errors, metrics, and the paper's experiment on the CMU clips (the accuracy goals)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from twist_refiner.core import engine, experiment, metrics, synthetic
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain

ARM = [Chain("LeftShoulder", "LeftArm"), Chain("LeftArm", "LeftForeArm"), Chain("LeftForeArm", "LeftHand")]
LEGS = [Chain("LeftUpLeg", "LeftLeg"), Chain("RightUpLeg", "RightLeg")]


def test_targets_are_never_chained():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = synthetic.pick_targets(ARM + LEGS, 2, rng)
        assert not synthetic.chained(a, b)
    with pytest.raises(ValueError):
        synthetic.pick_targets(ARM, 3, rng)


def test_intervals_follow_the_protocol():
    rng = np.random.default_rng(1)
    for _ in range(200):
        spans = synthetic.draw_intervals(300, rng, (2, 5), (1, 20), 2)
        assert 2 <= len(spans) <= 5
        for (first, last), nxt in zip(spans, [*spans[1:], (10**9, 0)], strict=True):
            assert 2 <= first <= last < 298 and 1 <= last - first + 1 <= 20 and nxt[0] > last + 1


def test_injection_is_seeded_and_compensates_the_child():
    n = 200
    rot = {
        b: Q.normalize(np.random.default_rng(i).normal(size=(n, 4)))
        for i, b in enumerate(["LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg"])
    }
    geoms = {c: engine.ChainGeometry(np.array([0.0, -1.0, 0.0])) for c in LEGS}
    a, errs_a = synthetic.inject_level_shifts(rot, LEGS, geoms, np.random.default_rng(5))
    b, errs_b = synthetic.inject_level_shifts(rot, LEGS, geoms, np.random.default_rng(5))
    assert errs_a == errs_b and all(np.array_equal(a[k], b[k]) for k in a)
    for err in errs_a:
        assert 5.0 <= abs(err.offset) <= 180.0
        span = slice(err.first, err.last + 1)
        before = Q.multiply(rot[err.chain.parent], rot[err.chain.child])[span]
        after = Q.multiply(a[err.chain.parent], a[err.chain.child])[span]
        assert metrics.error_degrees(before, after).max() < 1e-6
        np.testing.assert_allclose(
            metrics.error_degrees(a[err.chain.parent], rot[err.chain.parent])[span], abs(err.offset), atol=1e-6
        )
    masks = synthetic.error_masks(errs_a, n)
    assert sum(m.sum() for m in masks.values()) == 2 * sum(e.last - e.first + 1 for e in errs_a)


def test_metrics_definitions():
    stats = metrics.ErrorStats()
    stats.add(np.array([100.0, 100.0, 10.0, 50.0]), np.array([0.0, 20.0, 3.0, 50.0]))
    s = stats.summary()
    assert s["frames"] == 4 and s["refined"] == 2  # 20/100 is an 80% drop; 3/10 is not
    assert s["fsr"] == pytest.approx(50.0)
    assert s["mae_before"] == pytest.approx(65.0) and s["mae_after"] == pytest.approx(18.25)
    assert s["rmse_after"] == pytest.approx(np.sqrt((400 + 9 + 2500) / 4))
    assert s["rer"] == pytest.approx(100 * 18.25 / 65.0)
    change = metrics.ChangeStats()
    change.add(np.array([0.0, 0.1, 0.7]))
    assert change.summary()["over_0_5"] == 1 and change.summary()["max"] == pytest.approx(0.7)


@pytest.fixture(scope="module")
def cmu_paths(cmu_dir):
    paths = sorted(cmu_dir.glob("*.bvh"))
    if not paths:
        pytest.skip(f"the CMU clips are not at {cmu_dir}")
    return paths


@pytest.mark.cmu
def test_cmu_chains_are_the_papers_targets(cmu_paths):
    from twist_refiner.core import bvh

    skel = experiment.bvh_skeleton(bvh.read(cmu_paths[0]))
    assert {experiment.joint_type(c.parent) for c in skel.chains} == {"Shoulder", "Arm", "ForeArm", "UpLeg", "Leg"}
    assert len(skel.chains) == 10


@pytest.mark.cmu
def test_default_estimator_meets_the_accuracy_goals_on_cmu(cmu_paths):
    result = experiment.run(
        experiment.load(cmu_paths), estimators=("kinematic",), protocols=("plain", "natural"), seeds=(0,)
    )
    plain, natural = result["plain"]["kinematic"], result["natural"]["kinematic"]
    s = plain.overall.summary()
    assert s["fsr"] >= 99.5 and s["mae_after"] <= 1.0 and s["rmse_after"] <= 5.0, s
    for joint, stats in plain.joints.items():
        assert stats.summary()["fsr"] >= 99.0, (joint, stats.summary())
    assert plain.clean.summary()["max"] <= 0.5
    collateral = plain.collateral.summary()
    assert collateral["p99"] <= 0.5 and collateral["max"] <= 5.0, collateral
    assert natural.overall.summary()["fsr"] >= 97.0
    assert natural.clean.summary()["max"] <= 0.5


@pytest.mark.cmu
def test_paper_estimator_reproduces_the_published_method(cmu_paths):
    # With the T-pose frame the conversion adds taken out, the faithful Eq. 13 lands near
    # the published FSR 94.81% and MAE 8.91°. Left in, the T-pose jump is not taken for an
    # error: on that frame the arms and legs lie straight along their axes, where Eq. 11's
    # azimuth is unknown (engine.AZIMUTH_FLOOR), so no offset is carried through the clip.
    trimmed = experiment.run(experiment.load(cmu_paths, drop_first=1), estimators=("paper",), protocols=("plain",))[
        "plain"
    ]["paper"]
    s = trimmed.overall.summary()
    assert 90.0 <= s["fsr"] <= 99.0 and s["mae_after"] <= 10.0, s
    full = experiment.run(experiment.load(cmu_paths[:20]), estimators=("paper",), protocols=("plain",))["plain"][
        "paper"
    ]
    assert full.clean.summary()["max"] < 1e-6


REAL_EVENTS = [("05_13", 434, 444), ("05_13", 476, 484), ("05_03", 53, 56), ("05_06", 530, 533), ("05_08", 246, 249)]
REAL_EVENTS += [("05_11", 280, 283), ("05_16", 248, 251), ("05_17", 389, 392), ("05_20", 766, 769)]


def event_clip(cmu_paths, name: str):
    """The CMU clip of a known event, or a skip where it is not there."""
    from twist_refiner.core import bvh

    path = cmu_paths[0].parent / f"{name}.bvh"
    if not path.exists():
        pytest.skip(f"{name}.bvh is not in {path.parent}")
    return bvh.read(path)


@pytest.mark.cmu
@pytest.mark.parametrize(("name", "first", "last"), REAL_EVENTS)
def test_real_roll_flips_across_the_elbow_are_flagged_and_cleanly_corrected(cmu_paths, name, first, last):
    clip = event_clip(cmu_paths, name)
    check = experiment.check_event(experiment.bvh_skeleton(clip, name), clip, "RightArm", first, last)
    assert check.flagged
    if check.corrected:
        assert check.largest_step <= 10.0 and check.child_moved <= 0.1, check


def default_run(skel: experiment.Skeleton, parent: str):
    """A default run of the clip as it is, and `parent`'s chain across the hinge: (chain, refined, results)."""
    chain = next(c for c in skel.automatic if c.parent == parent and c.form == "hinge")
    refined, results = engine.refine_chains(skel.rotations, skel.automatic, skel.geometries, fps=skel.fps)
    return chain, refined, results


@pytest.mark.cmu
def test_a_level_paired_across_a_roll_flip_and_a_bent_elbow_is_left_for_review(cmu_paths):
    # 05_06's right upper arm: the roll flip up at frames 332-345 and the one down at 529-537 pair as
    # one level of 102°, which holds across the flip back at 354-364 and across frames 380-430, where
    # the elbow bends to 135° and the upper arm's roll is plain to see.
    clip = event_clip(cmu_paths, "05_06")
    skel = experiment.bvh_skeleton(clip, "05_06")
    chain, refined, results = default_run(skel, "RightArm")
    over = [iv for iv in results[chain].intervals if iv.first <= 400 <= iv.last]
    assert over and not any(iv.corrected for iv in over)
    (held,) = [iv for iv in over if iv.first == 332]
    assert (held.last, held.held) == (535, "across_flip")
    assert abs(held.peak - 102.0) < 1.0
    bent = slice(370, 440)
    for bone in ("RightArm", "RightHand"):
        assert metrics.error_degrees(refined[bone][bent], skel.rotations[bone][bent]).max() < 1e-6


@pytest.mark.cmu
def test_a_flip_beside_jittery_steps_is_a_flip_and_no_level_holds_across_it(cmu_paths):
    # 05_19's right upper arm rolls 69° over frames 153-160 at a straight elbow, the hand turned back;
    # the ten steps before it jitter (18° and 23° spikes, each undone), so their sum was read as a drift
    # and the flip dropped, and the 32° level 142-269 was corrected across it, leaving 11.6° steps. The
    # frames from the flip to the next interval (229-233) are now left as they are.
    from twist_refiner.core import flip_scan

    clip = event_clip(cmu_paths, "05_19")
    skel = experiment.bvh_skeleton(clip, "05_19")
    flips = [f for f in flip_scan.scan(clip, skel.hinges, "05_19") if f.chain.parent == "RightArm"]
    assert [(f.first, f.last) for f in flips if 140 <= f.first <= 170] == [(153, 160)]
    chain, refined, results = default_run(skel, "RightArm")
    (held,) = [iv for iv in results[chain].intervals if iv.first <= 155 <= iv.last]
    assert (held.first, held.held, held.corrected) == (142, "across_flip", False) and held.last >= 229
    for bone in ("RightArm", "RightHand"):
        assert metrics.error_degrees(refined[bone][147:229], skel.rotations[bone][147:229]).max() < 1e-6


@pytest.mark.cmu
@pytest.mark.parametrize(("name", "first", "last"), REAL_EVENTS)
def test_the_scan_of_the_files_finds_the_known_roll_flips(cmu_paths, name, first, last):
    from twist_refiner.core import flip_scan, roll_flip

    clip = event_clip(cmu_paths, name)
    flips = flip_scan.scan(clip, experiment.bvh_skeleton(clip, name).hinges, name)
    hits = [f for f in flips if f.chain.parent == "RightArm" and f.first < last and f.last > first]
    assert len(hits) == 1, flips
    flip = hits[0]
    assert abs(flip.parent_change) >= 60.0 and flip.bend <= roll_flip.STRAIGHT
    assert roll_flip.cancels(flip.sum_change, flip.parent_change)


@pytest.mark.cmu
@pytest.mark.parametrize("every", [1, 4])
def test_every_roll_flip_in_the_clips_is_flagged_by_a_default_run(cmu_paths, every):
    """Read from the files' own rotations (`flip_scan`), each roll flip across the elbow or knee overlaps
    an interval of a default run on its chain, at 120 and at 30 fps: paired jumps, or where they miss
    it, the engine's roll-flip pass on its own reading of the chain, which flags and changes nothing."""
    from twist_refiner.core import bvh as B

    checks = []
    for path in cmu_paths:
        clip = B.read(path)
        clip = B.BVH(clip.joints, clip.frame_time * every, clip.motion[::every])
        checks += experiment.check_flips(experiment.bvh_skeleton(clip, path.stem), clip)
    assert len(checks) >= 40
    assert [c.flip for c in checks if not c.flagged] == []
    by_pass = [iv for c in checks for iv in c.intervals if iv.held == "roll_flip"]
    assert by_pass and not any(iv.corrected for iv in by_pass)
    assert [c.flip for c in checks if c.corrected and not c.paired] == []


@pytest.mark.cmu
@pytest.mark.parametrize("every", [1, 4])
def test_an_error_across_the_elbow_of_a_real_clip_is_removed_with_the_hand_kept(cmu_paths, every):
    # 120 and 30 fps: the upper arm's roll offset by 40° for 12 frames (0.1 s at 120 fps,
    # 0.4 s at 30), the forearm as it was, the hand turned back; away from the clip's own intervals.
    skel = experiment.load(cmu_paths[:1], every=every)[0]
    chain = next(c for c in skel.hinges if c.parent == "LeftArm")
    _, clean = engine.refine_chains(skel.rotations, skel.order, skel.geometries, fps=skel.fps)
    busy = np.zeros(skel.samples, dtype=bool)
    for iv in clean[chain].intervals:
        busy[max(iv.first - 30, 0) : iv.last + 31] = True
    first = next(f for f in range(30, skel.samples - 60) if not busy[f - 30 : f + 42].any())
    offset = np.zeros(skel.samples)
    offset[first : first + 12] = np.radians(40.0)
    bad = dict(skel.rotations)
    bad[chain.parent], bad[chain.child] = engine.add_twist(
        bad[chain.parent], bad[chain.child], skel.geometries[chain], offset, [bad[m] for m in chain.middle]
    )
    refined, results = engine.refine_chains(bad, skel.order, skel.geometries, fps=skel.fps)
    assert (first, first + 11) in [(iv.first, iv.last) for iv in results[chain].intervals if iv.corrected]
    truth = {b: np.where(busy[:, None], refined[b], skel.rotations[b]) for b in skel.rotations}
    assert metrics.error_degrees(refined[chain.parent], truth[chain.parent]).max() < 0.5
    assert all(refined[m] is bad[m] for m in chain.middle)

    # BVH joints share the world's axes at rest: the hand's orientation below the upper arm's
    # parent is the product of the chain's local rotations (the file's, from the pose rotations).
    def hand(rotations):
        local = skel.local({b: rotations[b] for b in chain.bones})
        return functools.reduce(Q.multiply, (local[b] for b in chain.bones))

    assert metrics.error_degrees(hand(refined), hand(bad)).max() < 1e-6


@pytest.mark.cmu
def test_an_error_beside_a_clips_own_interval_leaves_that_interval_as_it_reads_alone(cmu_paths):
    # 08_08's left upper arm holds a 23° counter-twist level over frames 30-98, ramped in and out.
    # Errors across the elbow over 22-37 (-110°) and 84-100 (81°) end beside that level's ramps;
    # the median of the neighbours of a step beside an error's end counted the end itself, so the
    # level's ramps read otherwise than alone and it paired with another event a hundred frames on.
    clip = event_clip(cmu_paths, "08_08")
    skel = experiment.bvh_skeleton(clip, "08_08")
    chain, clean, found = default_run(skel, "LeftArm")
    assert [(iv.first, iv.last) for iv in found[chain].intervals if iv.corrected and iv.first < 100] == [(30, 98)]

    offset = np.zeros(skel.samples)
    offset[22:38], offset[84:101] = np.radians(-110.0), np.radians(81.0)
    bad = dict(skel.rotations)
    middle = [skel.rotations[b] for b in chain.middle]
    bad[chain.parent], bad[chain.child] = engine.add_twist(
        skel.rotations[chain.parent], skel.rotations[chain.child], skel.geometries[chain], offset, middle
    )
    refined, results = engine.refine_chains(bad, skel.automatic, skel.geometries, fps=skel.fps)
    corrected = [(iv.first, iv.last) for iv in results[chain].intervals if iv.corrected and iv.first < 100]
    assert corrected == [(22, 37), (30, 98), (84, 100)]
    # The errors removed, and the level corrected about as it is alone (21° against 23°).
    assert metrics.error_degrees(refined[chain.parent], clean[chain.parent]).max() < 4.0
