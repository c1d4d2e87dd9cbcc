# SPDX-License-Identifier: GPL-3.0-or-later
"""The twist-error engine: detection, correction, both estimators, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.core.helpers import AXIS, GEOMETRY, child_global, inject, limb_motion
from twist_refiner.core import engine, metrics, synthetic
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain


def refine(parent, child, fps=120.0, **kw):
    settings_kw = {k: kw.pop(k) for k in ("estimator", "threshold", "max_interval") if k in kw}
    return engine.refine_chain(parent, child, GEOMETRY, fps=fps, settings=engine.RefineSettings(**settings_kw), **kw)


unit = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda v: np.linalg.norm(v) > 1e-3)


@settings(max_examples=50)
@given(
    st.lists(unit, min_size=5, max_size=5),
    st.lists(unit, min_size=5, max_size=5),
    unit,
    st.lists(st.floats(-4, 4), min_size=5, max_size=5),
)
def test_add_twist_keeps_the_child_global_orientation(ps, cs, rest, offsets):
    geom = engine.ChainGeometry(Q.normalize_vector(np.add(rest[1:], [0, 1e-3, 0])), Q.normalize(np.array(rest)))
    p, c = Q.normalize(np.array(ps)), Q.normalize(np.array(cs))
    p2, c2 = engine.add_twist(p, c, geom, np.array(offsets))
    assert np.all(np.degrees(Q.angle_between(child_global(p2, c2, geom), child_global(p, c, geom))) < 1e-6)
    # and the parent changed by a pure twist of exactly the offset
    np.testing.assert_allclose(
        np.abs(Q.wrap(Q.twist_angle(Q.multiply(Q.conjugate(p), p2), geom.axis) - offsets)), 0, atol=1e-9
    )


@pytest.mark.parametrize("estimator", engine.ESTIMATORS)
def test_correction_preserves_child_global_orientation(estimator):
    parent, child = limb_motion(4.0, 120.0)
    bad_p, bad_c = inject(parent, child, [(100, 110, 60.0), (300, 302, -120.0)])
    result = refine(bad_p, bad_c, estimator=estimator)
    err = np.degrees(Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c)))
    assert err.max() < 1e-6


@pytest.mark.parametrize("fps", [30.0, 60.0, 120.0])
@pytest.mark.parametrize("seed", range(4))
def test_injected_errors_are_recovered(fps, seed):
    parent, child = limb_motion(5.0, fps, seed)
    n = len(parent)
    rng = np.random.default_rng(seed)
    picks = synthetic.draw_intervals(n, rng, (3, 3), (1, max(2, int(fps / 6))), 2)
    intervals = [(first, last, float(rng.choice([-1, 1]) * rng.uniform(20, 175))) for first, last in picks]
    bad_p, bad_c = inject(parent, child, intervals)
    result = refine(bad_p, bad_c, fps=fps)
    err = metrics.error_degrees(result.parent, parent)
    assert err.max() < 2.0, (intervals, result.intervals)
    assert metrics.error_degrees(result.child, child).max() < 2.0
    corrected = [iv for iv in result.intervals if iv.corrected]
    assert [(iv.first, iv.last) for iv in corrected] == [(first, last) for first, last, _ in intervals]
    for iv, (_, _, deg) in zip(corrected, intervals, strict=True):
        assert iv.peak == pytest.approx(deg, abs=2.0)
        assert 0.0 < iv.confidence <= 1.0


@pytest.mark.parametrize("degrees", [180.0, -180.0, 179.9, 5.0, -5.0])
def test_extreme_and_small_offsets(degrees):
    parent, child = limb_motion(3.0, 120.0, seed=7)
    bad_p, bad_c = inject(parent, child, [(150, 160, degrees)])
    result = refine(bad_p, bad_c)
    assert metrics.error_degrees(result.parent, parent).max() < 1.0


def test_offset_across_the_wrap_point():
    # The parent's own twist sits near 170°, so the erroneous twist crosses ±180°.
    parent, child = limb_motion(3.0, 120.0, seed=3)
    parent = Q.multiply(parent, Q.from_axis_angle(AXIS, np.radians(170.0)))
    bad_p, bad_c = inject(parent, child, [(100, 119, 45.0)])
    result = refine(bad_p, bad_c)
    assert metrics.error_degrees(result.parent, parent).max() < 1.0


@pytest.mark.parametrize("kind", ["plain", "fast_twist", "child_twist"])
def test_clean_motion_is_left_alone(kind):
    kw = {"plain": {}, "fast_twist": {"twist_speed": 720.0}, "child_twist": {"child_twist": 60.0}}[kind]
    parent, child = limb_motion(6.0, 120.0, seed=11, **kw)
    result = refine(parent, child)
    assert metrics.error_degrees(result.parent, parent).max() < 0.5
    assert not [iv for iv in result.intervals if iv.corrected]


def test_refining_twice_changes_nothing_more():
    parent, child = limb_motion(4.0, 120.0, seed=5)
    once = refine(*inject(parent, child, [(200, 215, 90.0), (320, 320, -40.0)]))
    twice = refine(once.parent, once.child)
    assert metrics.error_degrees(twice.parent, once.parent).max() < 0.5
    assert metrics.error_degrees(twice.child, once.child).max() < 0.5


def test_tpose_first_frame_and_zero_frames_are_not_errors():
    parent, child = limb_motion(3.0, 120.0, seed=2)
    parent[0] = child[0] = Q.identity()  # the T-pose frame of a CMU clip
    parent[1:4] = child[1:4] = Q.identity()  # all-zero frames as in 09_10
    result = refine(parent, child)
    assert np.array_equal(result.parent, parent)  # unit rotations come back bit for bit
    assert not [iv for iv in result.intervals if iv.corrected]


@pytest.mark.parametrize(
    ("swing", "twist", "back"), [(150.0, -144.0, 60.0), (120.0, -100.0, 60.0), (170.0, -150.0, 100.0)]
)
def test_a_whole_limb_flip_is_not_taken_for_a_twist_error(swing: float, twist: float, back: float) -> None:
    """For 17 frames the upper limb flips its whole orientation (a swing of 120-170° with a twist,
    as CMU 05_16's thigh does at frames 203-219), the limb below turning back part of the twist.
    Its counter-twist is large, but so is its non-twist motion, by more than half a turn: that is
    no twist error, and nothing is corrected."""
    parent, child = limb_motion(4.0, 120.0, seed=3)
    bad_p, bad_c = parent.copy(), child.copy()
    flip = Q.multiply(Q.from_axis_angle([1.0, 0.0, 0.0], np.radians(swing)), Q.from_axis_angle(AXIS, np.radians(twist)))
    bad_p[300:317] = Q.multiply(parent[300:317], flip)
    bad_c[300:317] = Q.multiply(child[300:317], Q.from_axis_angle(AXIS, np.radians(back)))
    result = refine(bad_p, bad_c)
    assert not [iv for iv in result.intervals if iv.corrected]
    assert np.array_equal(result.parent, bad_p) and np.array_equal(result.child, bad_c)


def test_an_offset_that_never_returns_is_flagged_not_corrected():
    parent, child = limb_motion(4.0, 120.0, seed=4)
    bad_p, bad_c = inject(parent, child, [(200, len(parent) - 1, 70.0), (60, 70, -50.0)])
    result = refine(bad_p, bad_c)
    assert metrics.error_degrees(result.parent, parent)[60:71].max() < 1.0
    # The open offset is left as it was, so the rest of the clip is not spoiled either way.
    np.testing.assert_allclose(metrics.error_degrees(result.parent, bad_p)[72:], 0.0, atol=1e-9)
    open_ones = [iv for iv in result.intervals if not iv.corrected]
    assert [iv.first for iv in open_ones] == [200]
    assert open_ones[0].peak == pytest.approx(70.0, abs=2.0)


def test_longest_interval_setting():
    parent, child = limb_motion(6.0, 120.0, seed=6)
    bad_p, bad_c = inject(parent, child, [(100, 399, 80.0)])  # 2.5 s
    assert not [iv for iv in refine(bad_p, bad_c, max_interval=2.0).intervals if iv.corrected]
    assert metrics.error_degrees(refine(bad_p, bad_c, max_interval=3.0).parent, parent).max() < 1.0


def test_keep_corrects_only_the_kept_intervals():
    parent, child = limb_motion(4.0, 120.0, seed=8)
    bad_p, bad_c = inject(parent, child, [(100, 110, 60.0), (300, 305, -90.0)])
    result = refine(bad_p, bad_c, keep=[(295, 310)])
    assert metrics.error_degrees(result.parent, parent)[300:306].max() < 1.0
    np.testing.assert_allclose(metrics.error_degrees(result.parent, bad_p)[:200], 0.0, atol=1e-9)
    assert [(iv.first, iv.corrected) for iv in result.intervals] == [(100, False), (300, True)]


def test_threshold_is_a_speed():
    # A 4° counter-twist: 480°/s at 120 fps but 120°/s at 30 fps.
    for fps, expect in ((120.0, True), (30.0, False)):
        parent, child = limb_motion(4.0, fps, seed=9)
        bad_p, bad_c = inject(parent, child, [(int(fps), int(fps * 1.1), 4.0)])
        result = refine(bad_p, bad_c, fps=fps, threshold=300.0)
        assert bool([iv for iv in result.intervals if iv.corrected]) is expect


def test_paper_estimator_follows_eq13():
    # Hand-made chain: the child is bent 90° so the azimuth is well defined.
    n = 10
    parent = Q.identity((n,))
    child = np.repeat(Q.from_axis_angle([1.0, 0.0, 0.0], np.pi / 2)[None], n, axis=0)
    geom = engine.ChainGeometry(AXIS, Q.identity(), np.array([0.0, 1.0, 0.0]))
    offset = np.zeros(n)
    offset[4:7] = np.radians(30.0)
    bad_p, bad_c = engine.add_twist(parent, child, geom, offset)
    d_parent, d_child = engine.paper_changes(bad_p, bad_c, geom)
    np.testing.assert_allclose(np.degrees(d_parent)[[3, 6]], [30.0, -30.0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(d_child)[[3, 6]], [-30.0, 30.0], atol=1e-9)
    result = engine.refine_chain(bad_p, bad_c, geom, fps=30.0, settings=engine.RefineSettings(estimator="paper"))
    np.testing.assert_allclose(result.offset, np.degrees(offset), atol=1e-9)
    assert [(iv.first, iv.last) for iv in result.intervals] == [(4, 6)]


def test_paper_estimator_fails_near_collinear_where_kinematic_does_not():
    # A nearly straight limb (child-grandchild 0.5° off the axis) with 0.1° of jitter:
    # the azimuth of the grandchild vector swings wildly, the child's twist does not.
    parent, _ = limb_motion(3.0, 120.0, seed=10)
    jitter = np.random.default_rng(0).normal(0.0, np.radians(0.1), size=(len(parent), 3))
    child = Q.multiply(
        Q.from_axis_angle([1.0, 0.0, 0.0], np.radians(0.5) * np.ones(len(parent))),
        Q.from_axis_angle(jitter, np.linalg.norm(jitter, axis=1)),
    )
    geom = engine.ChainGeometry(AXIS, Q.identity(), AXIS)
    bad_p, bad_c = engine.add_twist(
        parent,
        child,
        geom,
        np.where((np.arange(len(parent)) >= 100) & (np.arange(len(parent)) < 120), np.radians(60.0), 0.0),
    )
    paper = engine.refine_chain(bad_p, bad_c, geom, fps=120.0, settings=engine.RefineSettings(estimator="paper"))
    kinematic = engine.refine_chain(bad_p, bad_c, geom, fps=120.0)
    assert metrics.error_degrees(paper.parent, parent).mean() > 5.0  # false jumps accumulate into drift
    assert metrics.error_degrees(kinematic.parent, parent).max() < 1.0


def test_the_paper_estimator_gives_float32_and_float64_rest_geometry_the_same_intervals():
    # A knee-like chain straight along the axis at rest, held exactly straight (the child's rotation
    # zero) on a T-pose frame and over two spans, as CMU clips hold knees, and bent 20° otherwise,
    # while the parent twists 1.5° a frame (above τ = 1°). Where the limb is straight, Eq. 11's
    # azimuth is rounding, which float32 rest matrices (Blender's) and float64 ones decide apart;
    # it must neither flag nor differ between them, and the injected errors must be found in both.
    n = 480
    rest = Q.from_axis_angle(Q.normalize_vector(np.array([0.2, -0.5, 0.8])), np.radians(70.0))
    axis = Q.normalize_vector(np.array([0.3, 0.9, -0.2]))
    along_child = Q.rotate(Q.conjugate(rest), axis)
    straight = np.zeros(n, dtype=bool)
    straight[[0, *range(100, 140), *range(300, 330)]] = True
    child = Q.from_axis_angle(Q.perpendicular(along_child), np.where(straight, 0.0, np.radians(20.0)))
    rate = np.full(n, np.radians(1.5))
    rate[190:221] = rate[390:416] = 0.0
    parent = Q.from_axis_angle(axis, np.cumsum(rate))
    exact = engine.ChainGeometry(axis, rest, along_child)
    offset = np.zeros(n)
    offset[200:211], offset[400:406] = np.radians(60.0), np.radians(-90.0)
    bad_p, bad_c = engine.add_twist(parent, child, exact, offset)
    rounded = engine.ChainGeometry(*(np.asarray(x, dtype=np.float32).astype(float) for x in (axis, rest, along_child)))
    paper = engine.RefineSettings(estimator="paper")
    for geometry in (exact, rounded):
        result = engine.refine_chain(bad_p, bad_c, geometry, fps=120.0, settings=paper)
        assert [(iv.first, iv.last) for iv in result.intervals] == [(200, 210), (400, 405)]


@pytest.mark.parametrize("n", [0, 1, 2])
def test_one_or_two_frames_are_returned_unchanged(n):
    parent, child = limb_motion(1.0, 120.0)
    result = refine(parent[:n], child[:n])
    assert result.parent.shape == (n, 4) and result.intervals == []
    np.testing.assert_allclose(result.parent, Q.normalize(parent[:n]))


def test_bad_input_raises_clear_errors():
    parent, child = limb_motion(1.0, 120.0)
    nan = parent.copy()
    nan[7, 2] = np.nan
    with pytest.raises(ValueError, match=r"NaN or infinite values .*sample 7"):
        refine(nan, child)
    with pytest.raises(ValueError, match="no twist axis"):
        engine.refine_chain(parent, child, engine.ChainGeometry(np.zeros(3)), fps=120.0)
    with pytest.raises(ValueError, match="unknown estimator"):
        refine(parent, child, estimator="magic")
    with pytest.raises(ValueError, match="same number of samples"):
        refine(parent, child[:-1])
    with pytest.raises(ValueError, match="frame rate"):
        refine(parent, child, fps=0.0)


def test_refine_chains_runs_root_first_and_keeps_other_bones():
    shoulder, arm = limb_motion(3.0, 120.0, seed=1)
    forearm = limb_motion(3.0, 120.0, seed=2)[1]
    rotations = {"Shoulder": shoulder, "Arm": arm, "ForeArm": forearm, "Head": Q.identity((len(arm),))}
    chains = [Chain("Shoulder", "Arm"), Chain("Arm", "ForeArm")]
    geoms = dict.fromkeys(chains, GEOMETRY)
    offset = np.zeros(len(arm))
    offset[100:110] = np.radians(70.0)
    bad = dict(rotations)
    bad["Arm"], bad["ForeArm"] = engine.add_twist(arm, forearm, GEOMETRY, offset)
    new, results = engine.refine_chains(bad, chains, geoms, fps=120.0)
    assert metrics.error_degrees(new["Arm"], arm).max() < 1.0
    assert new["Head"] is rotations["Head"]
    assert [iv.first for iv in results[chains[1]].intervals if iv.corrected] == [100]


def hinge_limb(seconds: float, fps: float, seed: int = 0):
    """Upper arm, an elbow that only bends (no twist about the chain axis) and a hand that turns."""
    parent, middle = limb_motion(seconds, fps, seed)
    rng = np.random.default_rng(seed + 100)
    n = len(parent)
    hand = Q.multiply(
        Q.from_axis_angle([0.0, 0.0, 1.0], synthetic.smooth_noise(n, fps, rng, 30.0)),
        Q.from_axis_angle(AXIS, synthetic.smooth_noise(n, fps, rng, 40.0)),
    )
    return parent, middle, hand


HINGE = engine.ChainGeometry(
    AXIS,
    Q.from_axis_angle([1.0, 0.0, 0.0], np.radians(15.0)),
    np.array([0.0, 1.0, 0.0]),
    (Q.from_axis_angle(AXIS, np.radians(10.0)),),  # rolled at rest; the elbow still bends about an axis ⊥ a
)


def hand_global(parent, middle, child, geometry=HINGE):
    """The child's orientation in the parent's rest frame, through the middle bone."""
    (rest,) = geometry.middle_rest
    mid = Q.multiply(Q.multiply(parent, rest), middle)
    return Q.multiply(Q.multiply(mid, Q.multiply(Q.conjugate(rest), geometry.child_rest)), child)


@settings(max_examples=50)
@given(
    st.lists(unit, min_size=4, max_size=4),
    st.lists(unit, min_size=4, max_size=4),
    st.lists(unit, min_size=4, max_size=4),
    unit,
    unit,
    st.lists(st.floats(-4, 4), min_size=4, max_size=4),
)
def test_add_twist_across_a_hinge_keeps_the_child_global_orientation(ps, ms, cs, mid_rest, child_rest, offsets):
    geom = engine.ChainGeometry(AXIS, Q.normalize(np.array(child_rest)), AXIS, (Q.normalize(np.array(mid_rest)),))
    p, m, c = (Q.normalize(np.array(x)) for x in (ps, ms, cs))
    p2, c2 = engine.add_twist(p, c, geom, np.array(offsets), [m])
    err = np.degrees(Q.angle_between(hand_global(p2, m, c2, geom), hand_global(p, m, c, geom)))
    assert err.max() < 1e-6
    np.testing.assert_allclose(
        np.abs(Q.wrap(Q.twist_angle(Q.multiply(Q.conjugate(p), p2), AXIS) - offsets)), 0, atol=1e-9
    )


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_an_error_across_a_hinge_is_removed_with_the_middle_untouched(fps):
    parent, middle, hand = hinge_limb(4.0, fps, seed=3)
    offset = np.zeros(len(parent))
    first, last = int(fps), int(fps * 1.1)
    offset[first : last + 1] = np.radians(75.0)
    bad_p, bad_c = engine.add_twist(parent, hand, HINGE, offset, [middle])
    # A parent-child chain sees the parent twist alone: across the hinge nothing counter-rotates.
    direct = engine.refine_chain(bad_p, middle, GEOMETRY, fps=fps)
    assert not [iv for iv in direct.intervals if iv.corrected]
    result = engine.refine_chain(bad_p, bad_c, HINGE, fps=fps, middle=[middle])
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(first, last)]
    assert metrics.error_degrees(result.parent, parent).max() < 1.0
    assert metrics.error_degrees(result.child, hand).max() < 1.0
    err = np.degrees(
        Q.angle_between(hand_global(result.parent, middle, result.child), hand_global(bad_p, middle, bad_c))
    )
    assert err.max() < 1e-6


def test_a_chain_whose_middle_bone_twists_is_left_alone():
    parent, middle, hand = hinge_limb(3.0, 120.0, seed=4)
    n = len(parent)
    (rest,) = HINGE.middle_rest
    axis_in_middle = Q.rotate(Q.conjugate(rest), AXIS)
    twisting = Q.multiply(middle, Q.from_axis_angle(axis_in_middle, np.radians(20.0) * np.ones(n)))
    chain = Chain("Arm", "Hand", middle=("ForeArm",))
    rotations = {"Arm": parent, "ForeArm": twisting, "Hand": hand}
    new, results = engine.refine_chains(rotations, [chain], {chain: HINGE}, fps=120.0)
    assert "not a hinge" in results[chain].skipped and "ForeArm" in results[chain].skipped
    assert new["Arm"] is rotations["Arm"] and results[chain].intervals == []
    with pytest.raises(ValueError, match="middle bone"):
        engine.refine_chains(rotations, [Chain("Arm", "Hand")], {Chain("Arm", "Hand"): HINGE}, fps=120.0)


@pytest.mark.parametrize(("onset", "back"), [(6, 4), (10, 10), (2, 3)])
def test_a_ramped_onset_and_return_are_one_interval_with_the_whole_offset(onset, back):
    parent, child = limb_motion(4.0, 120.0, seed=12)
    offset = np.zeros(len(parent))
    first, last = 150, 230
    offset[first : last + 1] = np.radians(150.0)
    offset[first : first + onset] *= np.arange(1, onset + 1) / (onset + 1)  # the solver turns over several frames
    offset[last - back + 1 : last + 1] *= np.arange(back, 0, -1) / (back + 1)
    bad_p, bad_c = engine.add_twist(parent, child, GEOMETRY, offset)
    result = refine(bad_p, bad_c)
    corrected = [iv for iv in result.intervals if iv.corrected]
    assert [(iv.first, iv.last) for iv in corrected] == [(first, last)]
    assert corrected[0].peak == pytest.approx(150.0, abs=2.0)
    assert metrics.error_degrees(result.parent, parent).max() < 2.0
    # no step of the corrected twist is left anywhere near the ramp's own steps
    assert np.degrees(np.abs(Q.wrap(np.diff(Q.twist_angle(result.parent, AXIS))))).max() < 10.0


def test_an_interval_below_the_confidence_floor_is_flagged_with_its_offset_not_corrected():
    parent, child = limb_motion(4.0, 120.0, seed=13)
    offset = np.zeros(len(parent))
    offset[200:261] = np.radians(60.0)
    offset[261:] = np.radians(13.0)  # the return falls short: weak evidence on one side
    bad_p, bad_c = engine.add_twist(parent, child, GEOMETRY, offset)
    result = refine(bad_p, bad_c)
    held = [iv for iv in result.intervals if iv.first == 200]
    assert held and not held[0].corrected and held[0].held == "low_confidence"
    assert held[0].confidence < engine.DEFAULT_MIN_CONFIDENCE
    assert held[0].peak == pytest.approx(60.0, abs=3.0)  # the whole offset is reported
    np.testing.assert_allclose(result.parent[190:270], bad_p[190:270], atol=1e-12)
    no_floor = engine.RefineSettings(min_confidence=0.0)
    floorless = engine.refine_chain(bad_p, bad_c, GEOMETRY, fps=120.0, settings=no_floor)
    assert [iv.corrected for iv in floorless.intervals if iv.first == 200] == [True]


def test_held_says_why_an_interval_is_not_corrected():
    parent, child = limb_motion(4.0, 120.0, seed=4)
    bad_p, bad_c = inject(parent, child, [(200, len(parent) - 1, 70.0), (60, 70, -50.0)])
    result = refine(bad_p, bad_c, keep=[(0, 40)])
    assert {iv.first: iv.held for iv in result.intervals} == {60: "kept", 200: "unreturned"}
    with pytest.raises(ValueError, match="min_confidence"):
        engine.check_settings(engine.RefineSettings(min_confidence=1.5))


def test_an_error_after_unreturned_twists_is_paired_with_its_own_return():
    # Earlier counter-twists that never return (a real error whose return is gradual, or
    # intended motion) add up to the next error's onset: that error's own onset and return,
    # not a long interval sweeping up the earlier ones, must be corrected.
    parent, child = limb_motion(4.0, 120.0, seed=5)
    steps = np.zeros(len(parent))
    for start, degrees in ((100, 30.0), (120, 35.0), (130, -25.0)):
        steps[start:] += np.radians(degrees)
    clip_p, clip_c = engine.add_twist(parent, child, GEOMETRY, steps)
    error = np.zeros(len(parent))
    error[160:180] = np.radians(-40.0)
    bad_p, bad_c = engine.add_twist(clip_p, clip_c, GEOMETRY, error)
    result = refine(bad_p, bad_c)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(160, 179)]
    assert metrics.error_degrees(result.parent, clip_p).max() < 0.5
    kept = Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert np.degrees(kept).max() < 1e-6


@pytest.mark.parametrize("seed", range(4))
def test_a_two_frame_counter_rotation_at_30_fps_is_found_and_removed(seed):
    # Full 3-DOF solver output at a low frame rate: natural child twist and jitter on both
    # bones raise the chain's noise, and a 20° error lasts only two frames.
    parent, child = limb_motion(6.0, 30.0, seed=seed, twist_speed=90.0, child_twist=25.0)
    rng = np.random.default_rng(seed)
    parent, child = (
        Q.multiply(q, Q.from_axis_angle(rng.normal(size=(len(q), 3)), np.radians(np.full(len(q), 0.5))))
        for q in (parent, child)
    )
    first = 60 + 7 * seed
    bad_p, bad_c = inject(parent, child, [(first, first + 1, 20.0 if seed % 2 else -20.0)])
    result = refine(bad_p, bad_c, fps=30.0)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(first, first + 1)]
    assert metrics.error_degrees(result.parent, parent).max() < 4.0
    kept = Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert np.degrees(kept).max() < 1e-6


@pytest.mark.parametrize("natural", [-8.0, 8.0])
def test_an_error_whose_onset_shares_its_step_with_natural_counter_twist_is_paired_and_removed(natural):
    # At 30 fps one step holds four times the motion of one at 120 fps: a natural counter-twist of 8°
    # on the step of a 30° error's onset reads the onset as 22° or 38° against a 30° return, too far
    # apart for the pairing's closing rule or for a confident correction. Two pure jumps that nothing
    # else explains are still that one error, corrected within a fifth of its size; the natural
    # twist stays as it was.
    parent, child = limb_motion(6.0, 30.0, seed=3)
    clip_p, clip_c = inject(parent, child, [(60, len(parent) - 1, natural)])
    bad_p, bad_c = inject(clip_p, clip_c, [(60, 75, 30.0)])
    result = refine(bad_p, bad_c, fps=30.0)
    assert [(iv.first, iv.last, iv.corrected) for iv in result.intervals] == [(60, 75, True)]
    inside, outside = slice(60, 76), np.r_[0:60, 76 : len(parent)]
    assert metrics.error_degrees(result.parent[inside], clip_p[inside]).max() < 0.2 * 30.0
    assert metrics.error_degrees(result.parent[outside], clip_p[outside]).max() < 1e-6
    kept = Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert np.degrees(kept).max() < 1e-6


def test_a_small_error_is_paired_across_a_smaller_unreturned_twist_inside_it():
    # An 18° error with a natural 8° counter-twist inside it that never returns: the error's
    # onset and return must pair without the smaller jump, which is left flagged on its own.
    parent, child = limb_motion(4.0, 120.0, seed=5)
    clip_p, clip_c = inject(parent, child, [(170, len(parent) - 1, 8.0)])
    bad_p, bad_c = inject(clip_p, clip_c, [(160, 179, 18.0)])
    result = refine(bad_p, bad_c)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(160, 179)]
    assert [(iv.first, iv.held) for iv in result.intervals if not iv.corrected] == [(170, "unreturned")]
    assert metrics.error_degrees(result.parent, clip_p).max() < 0.5


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_an_error_just_after_the_tpose_frame_is_found_and_removed(fps):
    # The jump from the T-pose frame to the first captured one is far larger than the chain's
    # noise; it must count once, not once per missing neighbour, in the noise around an error
    # that starts right after it.
    parent, child = limb_motion(3.0, fps, seed=0)
    parent[0] = Q.from_axis_angle(AXIS, np.radians(-100.0))  # the arm's roll and the elbow far
    child[0] = Q.from_axis_angle(AXIS, np.radians(60.0))  # from the first captured frame
    bad_p, bad_c = inject(parent, child, [(2, 6, -40.0)])
    result = refine(bad_p, bad_c, fps=fps)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(2, 6)]
    assert metrics.error_degrees(result.parent, parent)[1:].max() < 1.0


def test_of_two_pairings_that_close_alike_the_shorter_is_corrected():
    # A natural -30° counter-twist that never returns, 1.5 s before a 27° error whose return
    # coincides with a natural 3° step: the error's onset closes the earlier jump about as well
    # as its own return does, and the error's own, much shorter pairing must win.
    parent, child = limb_motion(4.0, 120.0, seed=1)
    clip_p, clip_c = inject(parent, child, [(20, 229, -30.0), (230, len(parent) - 1, -27.0)])
    bad_p, bad_c = inject(clip_p, clip_c, [(200, 229, 27.0)])
    result = refine(bad_p, bad_c)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(200, 229)]
    assert [(iv.first, iv.held) for iv in result.intervals if not iv.corrected] == [(20, "unreturned")]
    assert metrics.error_degrees(result.parent, clip_p).max() < 2.0


def test_the_engines_median_is_numpys():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 17, 1000, 1001):
        for x in (rng.normal(size=(5, n)), rng.integers(0, 3, size=(5, n)).astype(float)):
            assert np.array_equal(engine._median(x), np.median(x, axis=-1)), n


def _jittered_limb(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A limb's parent and child as solver output: 4 s at 120 fps with 0.5° jitter on both bones."""
    parent, child = limb_motion(4.0, 120.0, seed=seed)
    rng = np.random.default_rng(seed)
    return tuple(
        Q.multiply(q, Q.from_axis_angle(rng.normal(size=(len(q), 3)), np.radians(np.full(len(q), 0.5))))
        for q in (parent, child)
    )


def _eased(n: int, first: int, frames: int, degrees: float) -> np.ndarray:
    """Radians per sample: 0 before `first`, easing (cosine) to `degrees` over `frames` samples."""
    t = np.clip((np.arange(n) - first) / frames, 0.0, 1.0)
    return np.radians(degrees) * (0.5 - 0.5 * np.cos(np.pi * t))


@pytest.mark.parametrize(("seed", "degrees", "frames"), [(19, 20.0, 6), (26, 30.0, 8), (29, 30.0, 8)])
def test_a_smooth_counter_twist_out_and_back_is_left_alone_beside_an_error(seed, degrees, frames):
    # An intended counter-twist that eases out over a few frames and back 20 frames later breaks
    # the motion nowhere, unlike an error's onset; measured against quiet steps outside it, its
    # steps still look like a ramp's.
    parent, child = _jittered_limb(seed)
    natural = _eased(len(parent), 130, frames, degrees) - _eased(len(parent), 150, frames, degrees)
    clip_p, clip_c = engine.add_twist(parent, child, GEOMETRY, natural)
    bad_p, bad_c = inject(clip_p, clip_c, [(300, 312, -70.0)])
    result = refine(bad_p, bad_c)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(300, 312)]
    np.testing.assert_array_equal(result.parent[:290], bad_p[:290])
    assert metrics.error_degrees(result.parent, clip_p).max() < 1.0


def _steady(n: int, first: int, frames: int, pace: float) -> np.ndarray:
    """Radians per sample: a counter-twist turning at `pace` °/frame for `frames` frames from `first`, then held."""
    return np.radians(pace) * np.clip(np.arange(n) - first, 0, frames)


@pytest.mark.parametrize(
    ("seed", "pace", "frames", "flip"), [(0, -8.0, 20, 120.0), (3, 6.0, 25, -100.0), (4, -6.0, 25, 100.0)]
)
def test_a_steady_counter_twist_around_an_error_is_not_paired_with_a_later_flip(seed, pace, frames, flip):
    # A steady counter-twist of 150-160° over 20-25 frames holds an error; the limb flips the
    # other way 130 frames later and stays. Measured against quiet steps outside the stretch,
    # its steps after the error's return look like a ramp that the flip closes; but it goes on
    # at its pace before the error, which no onset does, so the frames around the error keep
    # their pose.
    parent, child = _jittered_limb(seed)
    natural = _steady(len(parent), 100, frames, pace) + _steady(len(parent), 250, 6, flip / 6)
    clip_p, clip_c = engine.add_twist(parent, child, GEOMETRY, natural)
    bad_p, bad_c = inject(clip_p, clip_c, [(106, 113, -np.sign(pace) * 58.0)])
    result = refine(bad_p, bad_c)
    outside = np.ones(len(parent), dtype=bool)
    outside[106:114] = False
    assert metrics.error_degrees(result.parent[outside], clip_p[outside]).max() < 1.0


def _swing(n: int, first: int, frames: int, pace: float) -> np.ndarray:
    """Radians per sample: a counter-twist turning out at `pace` °/frame for `frames` frames and straight back."""
    t = np.arange(n) - first
    return np.radians(pace) * (np.clip(t, 0, frames) - np.clip(t - frames, 0, frames))


@pytest.mark.parametrize(("seed", "frames", "pace"), [(0, 8, 10.0), (3, 6, 8.0), (7, 8, 6.0)])
def test_a_counter_twist_that_swings_out_and_straight_back_is_left_alone_beside_an_error(seed, frames, pace):
    # An intended counter-twist of 48-80° that ramps out and turns straight back holds no level:
    # its ramps pair as an onset and a return, but an error shifts the twist and holds it.
    parent, child = _jittered_limb(seed)
    clip_p, clip_c = engine.add_twist(parent, child, GEOMETRY, _swing(len(parent), 130, frames, pace))
    bad_p, bad_c = inject(clip_p, clip_c, [(300, 312, -70.0)])
    result = refine(bad_p, bad_c)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(300, 312)]
    np.testing.assert_array_equal(result.parent[:290], bad_p[:290])
    assert metrics.error_degrees(result.parent, clip_p).max() < 1.0


@pytest.mark.parametrize(("seed", "turn"), [(0, 20.0), (1, 24.0), (2, 24.0)])
def test_an_error_whose_onset_step_holds_a_natural_twist_of_the_upper_limb_is_removed_at_30_fps(seed, turn):
    # At 30 fps a step holds four times the motion of one at 120 fps: the upper limb's own twist
    # of 20-24° on the error's onset step, in a fast swing, the lower limb not following, adds
    # half of it to the onset's reading, so the return closes the onset only to within that half.
    parent, child = limb_motion(4.0, 30.0, seed=seed)
    frames = np.arange(len(parent))
    swinging = Q.multiply(Q.from_axis_angle([1.0, 0.0, 0.0], np.radians(20.0) * frames), parent)
    clip_p = Q.multiply(swinging, Q.from_axis_angle(AXIS, np.where(frames >= 60, np.radians(turn), 0.0)))
    assert not refine(clip_p, child, fps=30.0).intervals
    bad_p, bad_c = inject(clip_p, child, [(60, 70, 40.0)])
    result = refine(bad_p, bad_c, fps=30.0)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(60, 70)]
    assert metrics.error_degrees(result.parent, clip_p).max() < 0.2 * 40.0
    kept = Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert np.degrees(kept).max() < 1e-6


@pytest.mark.parametrize(("seed", "swing"), [(0, 30.0), (2, 20.0), (2, 25.0), (3, 25.0)])
def test_an_error_returning_just_before_the_next_ones_blurred_onset_is_paired_with_its_own_onset(seed, swing):
    # At 30 fps: a -60° error, then six frames later a +60° one whose onset step also holds a
    # 20-30° swing of the whole limb (the capture catching up), so that step is only weakly
    # counter-twist. Read on clear jumps alone, the first error's return pairs with the second
    # one's (a shorter span closing as well), the first onset is left alone, and the six clean
    # frames between take the second error's offset.
    parent, child = limb_motion(4.0, 30.0, seed=seed)
    frames = np.arange(len(parent))
    clip_p = Q.multiply(Q.from_axis_angle([1.0, 0.0, 0.0], np.where(frames >= 56, np.radians(swing), 0.0)), parent)
    assert not refine(clip_p, child, fps=30.0).intervals
    bad_p, bad_c = inject(clip_p, child, [(30, 49, -60.0), (56, 62, 60.0)])
    result = refine(bad_p, bad_c, fps=30.0)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [(30, 49), (56, 62)]
    assert metrics.error_degrees(result.parent, clip_p).max() < 0.2 * 60.0
    kept = Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert np.degrees(kept).max() < 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_an_errors_return_next_to_the_following_ones_onset_is_not_one_ramp(seed):
    # At 30 fps with a longest interval of 1 s: -45° over frames 10-29, -45° over 45-46, and one
    # clean frame later +25° over 48-75. The second error's return and the third one's onset are
    # neighbouring steps of one sign, read as one +70° ramp that nothing returns; the first
    # error's return then pairs with the second one's onset (a shorter span), and the rest is
    # left alone or corrected wrongly.
    parent, child = limb_motion(4.0, 30.0, seed=seed)
    assert not refine(parent, child, fps=30.0).intervals
    errors = [(10, 29, -45.0), (45, 46, -45.0), (48, 75, 25.0)]
    bad_p, bad_c = inject(parent, child, errors)
    result = refine(bad_p, bad_c, fps=30.0, max_interval=1.0)
    assert [(iv.first, iv.last) for iv in result.intervals if iv.corrected] == [e[:2] for e in errors]
    assert metrics.error_degrees(result.parent, parent).max() < 0.2 * 25.0
    kept = Q.angle_between(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert np.degrees(kept).max() < 1e-6


def test_a_parent_read_with_the_bones_above_it_is_read_as_the_whole_segment():
    """Daz's lShldrBend (swing) above lShldrTwist (roll) is CMU's one upper-arm bone: refining the
    twist bone with the Bend bone above it gives the one bone's intervals and offsets, and only the
    twist bone changes."""
    parent, child = limb_motion(6.0, 120.0, seed=3)
    parent, child = inject(parent, child, [(200, 230, 70.0), (400, 405, -40.0)])
    whole = engine.refine_chain(parent, child, GEOMETRY, fps=120.0)
    swing, roll = Q.swing_twist(parent, AXIS)
    split_geometry = engine.ChainGeometry(
        AXIS, GEOMETRY.child_rest, GEOMETRY.grandchild_dir, above_rest=(Q.identity(),)
    )
    split = engine.refine_chain(roll, child, split_geometry, fps=120.0, above=[swing])
    assert [(iv.first, iv.last) for iv in split.intervals] == [(iv.first, iv.last) for iv in whole.intervals]
    assert np.allclose(split.offset, whole.offset, atol=1e-9)
    assert np.degrees(Q.angle_between(Q.multiply(swing, split.parent), whole.parent)).max() < 1e-9


def test_chains_refined_together_give_what_each_gives_alone_bit_for_bit():
    """The block pass over chains, the batched geometry normalization and the per-chain split of the
    jumps must not move a bit: each chain alone, with its own unnormalized geometry, gives the same."""
    rng = np.random.default_rng(7)
    rotations, chains, geoms = {}, [], {}
    for k in range(5):
        chain = Chain(f"P{k}", f"C{k}")
        unit = engine.ChainGeometry(
            Q.normalize_vector(rng.normal(size=3)), Q.from_axis_angle(rng.normal(size=3), rng.uniform(0.0, 2.0))
        )
        offset = np.zeros(480)
        first = int(rng.integers(50, 300))
        offset[first : first + 20] = np.radians(60.0 - 25.0 * k)
        rotations[chain.parent], rotations[chain.child] = engine.add_twist(
            *limb_motion(4.0, 120.0, seed=k), unit, offset
        )
        geoms[chain] = engine.ChainGeometry(3.0 * unit.axis, 2.0 * unit.child_rest, rng.normal(size=3))
        chains.append(chain)
    _, together = engine.refine_chains(rotations, chains, geoms, fps=120.0)
    for chain in chains:
        alone = engine.refine_chain(rotations[chain.parent], rotations[chain.child], geoms[chain], fps=120.0)
        for got, want in zip(
            (together[chain].parent, together[chain].child, together[chain].offset),
            (alone.parent, alone.child, alone.offset),
            strict=True,
        ):
            assert np.array_equal(got, want)
        assert together[chain].intervals == alone.intervals
    assert any(together[chain].intervals for chain in chains)


def _straight_elbow(n: int, seed: int, bend: float) -> np.ndarray:
    """An elbow held at `bend` degrees with 0.5° of solver jitter, bending only (no twist about the axis)."""
    rng = np.random.default_rng(seed)
    return Q.from_axis_angle([1.0, 0.0, 0.0], np.radians(bend + 0.5 * rng.normal(size=n)))


@pytest.mark.parametrize("seed", [0, 3])
def test_an_even_roll_flip_across_a_straight_elbow_is_flagged_for_review_and_left_alone(seed):
    # A solver's roll flip: 110° over 10 frames, riding a counter-rotation of 4° a frame for ten
    # frames on each side, never turned back. No step stands out from its neighbours, so no jumps
    # pair; the whole turn, with the hand turned back and the elbow nearly straight, is the sign.
    parent, _, hand = hinge_limb(4.0, 120.0, seed)
    n = len(parent)
    flip = _steady(n, 190, 10, 4.0) + _steady(n, 200, 10, 11.0) + _steady(n, 210, 10, 4.0)
    straight = _straight_elbow(n, seed, 12.0)
    bad_p, bad_c = engine.add_twist(parent, hand, HINGE, flip, [straight])
    result = engine.refine_chain(bad_p, bad_c, HINGE, fps=120.0, middle=[straight])
    (found,) = result.intervals
    assert (found.held, found.corrected) == ("roll_flip", False)
    assert 198 <= found.first <= 203 and 207 <= found.last <= 211 and 100.0 <= found.peak <= 125.0
    assert 0.75 <= found.confidence <= 1.0  # the share of the turn the hand takes back
    np.testing.assert_array_equal(result.parent, bad_p)
    np.testing.assert_array_equal(result.child, bad_c)
    # Bent 60°, the roll is plain to see and the turn is motion; with the hand turning along, it is too.
    bent = _straight_elbow(n, seed, 60.0)
    bad_p, bad_c = engine.add_twist(parent, hand, HINGE, flip, [bent])
    assert engine.refine_chain(bad_p, bad_c, HINGE, fps=120.0, middle=[bent]).intervals == []
    along = Q.multiply(parent, Q.from_axis_angle(AXIS, flip))
    assert engine.refine_chain(along, hand, HINGE, fps=120.0, middle=[straight]).intervals == []
    # The direct chain has no hinge to read across: the pass is for chains across one.
    assert not [iv for iv in engine.refine_chain(bad_p, bad_c, GEOMETRY, fps=120.0).intervals if iv.held == "roll_flip"]


@pytest.mark.parametrize("seed", [0, 3])
def test_an_interval_holding_its_offset_across_a_roll_flip_is_flagged_and_left_alone(seed):
    # Two sharp counter-twists 200 frames apart that cancel pair as one level shift. A roll flip
    # between them (110° over 10 frames, the hand turned back, the elbow straight) is no step of
    # that level: correcting it would move the 200 frames between and leave the flip as it was.
    parent, _, hand = hinge_limb(4.0, 120.0, seed)
    n = len(parent)
    straight = _straight_elbow(n, seed, 12.0)
    level = np.zeros(n)
    level[100:300] = np.radians(60.0)
    flip = _steady(n, 190, 10, 4.0) + _steady(n, 200, 10, 11.0) + _steady(n, 210, 10, 4.0)
    bad_p, bad_c = engine.add_twist(parent, hand, HINGE, level + flip, [straight])
    result = engine.refine_chain(bad_p, bad_c, HINGE, fps=120.0, middle=[straight])
    (found,) = result.intervals
    assert (found.first, found.last, found.held, found.corrected) == (100, 299, "across_flip", False)
    assert abs(found.peak - 60.0) < 3.0
    np.testing.assert_array_equal(result.parent, bad_p)
    np.testing.assert_array_equal(result.child, bad_c)
    # Without the flip the same two counter-twists are one error, corrected.
    bad_p, bad_c = engine.add_twist(parent, hand, HINGE, level, [straight])
    result = engine.refine_chain(bad_p, bad_c, HINGE, fps=120.0, middle=[straight])
    (found,) = result.intervals
    assert (found.first, found.last, found.corrected) == (100, 299, True)
    assert np.degrees(Q.angle_between(result.parent, parent)).max() < 1.0


@pytest.mark.parametrize("seed", range(3))
def test_a_long_offset_smaller_than_the_twist_inside_it_is_flagged_and_left_alone(seed):
    # Two sharp 10° counter-twists that cancel 1.25 s apart, with a slow natural counter-twist of 30°
    # out and back between them (a forearm turning with the elbow bent): no level holds between the
    # ends, so the pair is flagged only. A 40° pair over the same span holds its level above what the
    # twist inside does, and a 10° pair over 0.8 s is too short to judge so: both are corrected.
    parent, child = limb_motion(5.0, 120.0, seed=seed)
    n = len(parent)
    natural = np.zeros(n)
    natural[230:330] = np.radians(30.0) * np.sin(np.linspace(0.0, np.pi, 100)) ** 2
    clip_p, clip_c = engine.add_twist(parent, child, GEOMETRY, natural)

    def refined(first: int, last: int, degrees: float):
        bad_p, bad_c = inject(clip_p, clip_c, [(first, last, degrees)])
        return bad_p, bad_c, refine(bad_p, bad_c)

    _assert_flagged_and_left_alone(*refined(200, 349, 10.0), (200, 349, "wandering"), 10.0, at=280)
    for first, last, degrees in ((200, 349, 40.0), (230, 329, 10.0)):
        _assert_corrected(refined(first, last, degrees)[2], (first, last), clip_p, at=280)


def _assert_flagged_and_left_alone(bad_p, bad_c, result, expected: tuple[int, int, str], peak: float, at: int):
    """The one interval over sample `at` is `expected` (first, last, held), its offset `peak` (to 0.5°),
    and the rotations come back exactly as they went in."""
    (found,) = [iv for iv in result.intervals if iv.first <= at <= iv.last]
    assert (found.first, found.last, found.held, found.corrected) == (*expected, False)
    assert abs(found.peak - peak) < 0.5
    np.testing.assert_array_equal(result.parent, bad_p)
    np.testing.assert_array_equal(result.child, bad_c)


def _assert_corrected(result, span: tuple[int, int], truth, at: int):
    """The one interval over sample `at` spans `span` and is corrected, the parent back within 0.5° of `truth`."""
    (found,) = [iv for iv in result.intervals if iv.first <= at <= iv.last]
    assert (found.first, found.last, found.corrected) == (*span, True)
    assert metrics.error_degrees(result.parent, truth).max() < 0.5


@pytest.mark.parametrize("seed", [0, 3])
def test_a_slight_level_held_over_half_a_second_is_flagged_and_left_alone(seed):
    # Two sharp counter-twists of 4° that cancel, 120 frames (1 s) apart: over that long a few degrees
    # of natural counter-twist close an onset that small by chance, so the pair is flagged only. The
    # same steps 30 frames apart, or 12° ones a second apart, are an error and corrected.
    parent, child = limb_motion(4.0, 120.0, seed=seed)
    n = len(parent)

    def refined(first: int, last: int, degrees: float):
        level = np.zeros(n)
        level[first : last + 1] = np.radians(degrees)
        bad_p, bad_c = engine.add_twist(parent, child, GEOMETRY, level)
        return bad_p, bad_c, engine.refine_chain(bad_p, bad_c, GEOMETRY, fps=120.0)

    _assert_flagged_and_left_alone(*refined(100, 219, 4.0), (100, 219, "slight"), 4.0, at=150)
    for first, last, degrees in ((100, 129, 4.0), (100, 219, 12.0)):
        _assert_corrected(refined(first, last, degrees)[2], (first, last), parent, at=110)


@pytest.mark.parametrize("seed", [0, 3])
def test_an_interval_held_for_review_and_accepted_is_corrected_with_the_child_kept(seed):
    # Held for review: a slight 4° level over a second, a 60° level whose return falls 13° short (low
    # confidence), and a 70° jump that never returns. Accepted in the review (a range covering half of
    # the interval or more), the two paired ones are corrected as any other interval, the child keeping
    # its global orientation; the unreturned jump has no return to bound its offset and stays as it is.
    parent, child = limb_motion(8.0, 120.0, seed=seed)
    n = len(parent)
    offset = np.zeros(n)
    offset[100:220] = np.radians(4.0)
    offset[400:461] = np.radians(60.0)
    offset[461:] = np.radians(13.0)
    offset[800:] += np.radians(70.0)
    bad_p, bad_c = engine.add_twist(parent, child, GEOMETRY, offset)
    held = {iv.first: (iv.last, iv.held) for iv in refine(bad_p, bad_c).intervals}
    assert held == {100: (219, "slight"), 400: (460, "low_confidence"), 800: (800, "unreturned")}

    result = refine(bad_p, bad_c, accept=[(100, 219), (400, 460), (800, 800)])  # the rows the review saw
    found = {iv.first: (iv.last, iv.corrected, iv.held) for iv in result.intervals}
    assert found == {100: (219, True, ""), 400: (460, True, ""), 800: (800, False, "unreturned")}
    assert metrics.error_degrees(result.parent[:300], parent[:300]).max() < 0.5
    assert metrics.error_degrees(result.parent[400:461], parent[400:461]).max() < 15.0  # was 60°
    np.testing.assert_array_equal(result.parent[620:], bad_p[620:])
    kept = metrics.error_degrees(child_global(result.parent, result.child), child_global(bad_p, bad_c))
    assert kept.max() < 1e-6

    assert [iv.accepted for iv in result.intervals] == [True, True, False]

    # Accepting one leaves the other held, and a range that only touches an interval is not its own.
    only_one = refine(bad_p, bad_c, accept=[(110, 200), (455, 470)])
    assert {iv.first: iv.held for iv in only_one.intervals} == {100: "", 400: "low_confidence", 800: "unreturned"}
