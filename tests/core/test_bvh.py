# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH writing that keeps the file's text, the built-in sample clip, and BVH-frame helpers (numpy only)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.core.helpers import motion_tokens
from twist_refiner.core import bvh as B
from twist_refiner.core import bvh_import, motion_text, sample, synthetic
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain, detect_chains

SMALL = """HIERARCHY\r
ROOT Hips\r
{\r
\tOFFSET 0.00 0.00 0.00\r
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\r
\tJOINT Arm\r
\t{\r
\t\tOFFSET 10.0 0 0\r
\t\tCHANNELS 3 Zrotation Yrotation Xrotation\r
\t\tEnd Site\r
\t\t{\r
\t\t\tOFFSET 5 0 0\r
\t\t}\r
\t}\r
}\r
MOTION\r
Frames: 3\r
Frame Time: .0333333\r
0 90 0 -0.0000 0 0   1.5 .25 -3\r
0.1000 90.0000 0.0000 1.0000 2.0000  3.0000 4.0000 5.0000 6.0000\r
0.2000 90.0000 0.0000 1.0000 2.0000 3.0000 -4.1250 5.0000 6.0000\r
"""


# --- Writing a file that was read -------------------------------------------------------


def test_unchanged_clip_is_written_byte_for_byte():
    clip = B.parse(SMALL)
    assert B.dumps(clip) == SMALL
    assert B.dumps(clip, columns=[]) == SMALL


def test_only_changed_tokens_are_rewritten_with_the_files_precision():
    clip = B.parse(SMALL)
    clip.motion[1, 7] = 10.123456  # frame 2, Arm Yrotation: on the second line of that frame
    clip.motion[0, 0] = 0.00004  # below half a unit of 4 decimals: the token stays
    text = B.dumps(clip)
    old, new = motion_tokens(SMALL), motion_tokens(text)
    assert [k for k, (a, b) in enumerate(zip(old, new, strict=True)) if a != b] == [9 + 7]
    assert new[9 + 7] == "10.1235"  # the file's precision is 4 decimals
    assert text.replace("10.1235", "5.0000", 1) == SMALL  # everything else, CRLF included, is identical


def test_columns_limit_what_is_rewritten():
    clip = B.parse(SMALL)
    clip.motion[:, 6] += 1.0
    clip.motion[:, 3] += 1.0
    new = motion_tokens(B.dumps(clip, columns=[6]))
    old = motion_tokens(SMALL)
    changed = sorted({k % 9 for k, (a, b) in enumerate(zip(old, new, strict=True)) if a != b})
    assert changed == [6]


def test_read_keeps_line_endings(tmp_path):
    path = tmp_path / "crlf.bvh"
    path.write_bytes(SMALL.encode())
    clip = B.read(path)
    clip.motion[2, 6] = 7.5
    out = tmp_path / "out.bvh"
    B.write(out, clip)
    data = out.read_bytes()
    assert data.count(b"\r\n") == SMALL.count("\r\n") and b"\n" not in data.replace(b"\r\n", b"")
    assert B.read(out).motion[2, 6] == 7.5


def test_shape_change_is_refused():
    clip = B.parse(SMALL)
    clip.motion = clip.motion[:2]
    with pytest.raises(B.BVHError, match="layout"):
        B.dumps(clip)


@given(st.lists(st.floats(-720.0, 720.0, allow_nan=False), min_size=27, max_size=27))
def test_any_new_values_read_back_within_print_precision(values):
    clip = B.parse(SMALL)
    clip.motion[:] = np.reshape(values, clip.motion.shape)
    again = B.parse(B.dumps(clip))
    assert np.all(np.abs(again.motion - clip.motion) <= 0.5e-4 + 1e-9)


# --- The sample clip ----------------------------------------------------------------------

REQUIRED = [
    "Hips", "Spine", "Spine1", "Neck", "Head",
    *[
        f"{s}{n}"
        for s in ("Left", "Right")
        for n in ("UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm", "ForeArm", "Hand")
    ],
]  # fmt: skip


def world_positions(clip: B.BVH) -> dict[str, np.ndarray]:
    """Forward kinematics: (T, 3) world head position of every joint."""
    glob, pos = {}, {}
    for i, j in enumerate(clip.joints):
        q = clip.local_rotations(i)
        if j.parent < 0:
            glob[i], pos[i] = q, clip.motion[:, :3] + j.offset
        else:
            glob[i] = Q.multiply(glob[j.parent], q)
            pos[i] = pos[j.parent] + Q.rotate(glob[j.parent], j.offset)
    return {clip.joints[i].name: p for i, p in pos.items()}


def test_sample_skeleton_has_the_mocap_names_and_hierarchy():
    clip = sample.walk(seconds=2.0, fps=60.0)
    names = [j.name for j in clip.joints]
    assert sorted(names) == sorted(REQUIRED)
    parent = {j.name: clip.joints[j.parent].name if j.parent >= 0 else None for j in clip.joints}
    assert parent["LeftArm"] == "LeftShoulder" and parent["LeftShoulder"] == "Spine1" and parent["RightUpLeg"] == "Hips"
    assert parent["Head"] == "Neck" and parent["LeftToeBase"] == "LeftFoot"
    assert clip.joints[0].channels == sample.ROOT_CHANNELS
    assert all(j.channels == ["Zrotation", "Yrotation", "Xrotation"] for j in clip.joints[1:])
    assert clip.frame_count == 120 and clip.fps == pytest.approx(60.0)
    chains = detect_chains(B.bone_records(clip)).chains
    assert {(c.parent, c.child) for c in chains} >= {("LeftArm", "LeftForeArm"), ("RightUpLeg", "RightLeg")}


def test_sample_motion_is_a_plausible_walk():
    clip = sample.walk(seconds=4.4, fps=120.0)
    pos = world_positions(clip)
    hips = pos["Hips"]
    assert np.all(np.diff(hips[:, 2]) > 0)  # walks forward (+Z)
    for side in ("Left", "Right"):
        foot, hand = pos[f"{side}Foot"], pos[f"{side}Hand"]
        assert np.all(foot[:, 1] < hips[:, 1] - 50)  # feet stay well below the hips
        assert 10 < np.ptp(foot[:, 1]) < 40  # and lift in swing
        assert np.all((hand[:, 1] > 70) & (hand[:, 1] < hips[:, 1] + 10))  # arms hang down
        # The arm swings opposite the leg on the same side.
        assert np.corrcoef(foot[:, 2] - hips[:, 2], hand[:, 2] - hips[:, 2])[0, 1] < -0.5
    # Elbows and knees bend, upper arms and thighs twist about their own axes.
    for name, joint_axis in (("LeftForeArm", "Y"), ("LeftLeg", "X")):
        angles = clip.motion[:, clip.rotation_columns(clip.index(name))["XYZ".index(joint_axis)]]
        assert np.ptp(angles) > 10
    for name in ("LeftArm", "LeftUpLeg"):
        i = clip.index(name)
        axis = bvh_import.joint_geometry(clip, Chain(name, clip.joints[clip.children(i)[0]].name)).axis
        assert np.ptp(np.degrees(Q.twist_angle(clip.local_rotations(i), axis))) > 10


def test_sample_is_deterministic_and_seeded():
    a, b, c = sample.walk(seed=3), sample.walk(seed=3), sample.walk(seed=4)
    assert np.array_equal(a.motion, b.motion)
    assert not np.array_equal(a.motion, c.motion)


def test_sample_written_and_read_back():
    clip = sample.walk(seconds=1.0)
    text = B.dumps(clip)
    assert text.startswith("HIERARCHY\nROOT Hips\n{\n\tOFFSET ") and "\r" not in text
    again = B.parse(text)
    assert [j.name for j in again.joints] == [j.name for j in clip.joints]
    assert [j.parent for j in again.joints] == [j.parent for j in clip.joints]
    assert all(np.array_equal(a.offset, b.offset) for a, b in zip(again.joints, clip.joints, strict=True))
    assert [j.channels for j in again.joints] == [j.channels for j in clip.joints]
    assert all((a.end_site is None) == (b.end_site is None) for a, b in zip(again.joints, clip.joints, strict=True))
    assert again.frame_time == pytest.approx(clip.frame_time, rel=1e-8)
    assert np.max(np.abs(again.motion - clip.motion)) <= 0.5e-6 + 1e-12
    assert B.dumps(again) == text  # written again unchanged: the same text


def test_generating_needs_depth_first_order():
    clip = sample.walk(seconds=0.1)
    clip.joints[1], clip.joints[2] = clip.joints[2], clip.joints[1]
    with pytest.raises(B.BVHError, match="depth-first"):
        B.dumps(clip)


# --- Injected errors and BVH frames -------------------------------------------------------


def test_injected_errors_change_only_the_returned_columns():
    clean = B.parse(B.dumps(sample.walk(seconds=3.0)))
    bad, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(5))
    assert errors
    text = B.dumps(bad, columns)
    old, new = motion_tokens(clean.source), motion_tokens(text)
    count = clean.motion.shape[1]
    assert {k % count for k, (a, b) in enumerate(zip(old, new, strict=True)) if a != b} <= set(columns)
    masks = synthetic.error_masks(errors, clean.frame_count)
    for err in errors:
        i = clean.index(err.chain.parent)
        angle = np.degrees(Q.angle_between(bad.local_rotations(i), clean.local_rotations(i)))
        assert angle[err.first : err.last + 1] == pytest.approx(abs(err.offset), abs=1e-6)
        assert np.all(angle[~masks[err.chain.parent]] < 1e-9)


def test_chain_geometry_in_bvh_frames():
    clip = sample.walk(seconds=0.1)
    g = bvh_import.joint_geometry(clip, Chain("LeftArm", "LeftForeArm", "LeftHand"))
    assert g.axis == pytest.approx([1.0, 0.0, 0.0])
    assert g.child_rest == pytest.approx([1.0, 0.0, 0.0, 0.0])
    assert g.grandchild_dir == pytest.approx([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="is not below"):
        bvh_import.joint_geometry(clip, Chain("LeftArm", "RightHand"))


def test_pose_to_local_inverts_the_importers_mapping():
    rng = np.random.default_rng(0)
    rest = Q.normalize(rng.normal(size=(50, 4)))
    local = Q.normalize(rng.normal(size=(50, 4)))
    # The importer: pose = R_rest⁻¹ · local · R_rest, with R_rest in BVH axes and the
    # bone's matrix_local = axis conversion · R_rest.
    pose = Q.multiply(Q.multiply(Q.conjugate(rest), local), rest)
    matrix_local = B.BLENDER_FROM_BVH @ Q.to_matrix(rest)
    recovered_rest = B.rest_rotations(matrix_local)
    assert np.degrees(Q.angle_between(recovered_rest, rest)).max() < 1e-9
    assert np.degrees(Q.angle_between(B.local_from_pose(recovered_rest, pose), local)).max() < 1e-9


def test_with_twist_errors_does_not_touch_the_input():
    clean = sample.walk(seconds=1.0)
    before = copy.deepcopy(clean.motion)
    sample.with_twist_errors(clean, np.random.default_rng(1))
    assert np.array_equal(clean.motion, before)


def test_joint_names_with_spaces_and_lowercase_keywords():
    # 3ds Max Biped exports "Bip01 L Thigh"; Blender's importer names that bone Bip01_L_Thigh.
    text = (
        "hierarchy\nroot Bip01 Pelvis\n{\n  offset 0 0 0\n"
        "  channels 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "  joint Bip01 L Thigh\n  {\n    offset 1 0 0\n    channels 3 Zrotation Xrotation Yrotation\n"
        "    End Site\n    {\n      OFFSET 0 -1 0\n    }\n  }\n}\n"
        "Motion\nFrames: 2\nFrame Time: 0.033333\n0 0 0 0 0 0 10 20 30\n0 0 0 0 0 0 11 21 31\n"
    )
    clip = B.parse(text)
    assert [j.name for j in clip.joints] == ["Bip01_Pelvis", "Bip01_L_Thigh"]
    assert clip.frame_count == 2 and clip.joints[1].end_site.tolist() == [0.0, -1.0, 0.0]
    assert B.dumps(clip) == text


def test_motion_is_found_as_a_line_of_its_own():
    text = (
        "HIERARCHY\nROOT MOTION_root\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
        "\tEnd Site\n\t{\n\t\tOFFSET 0 1 0\n\t}\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n1 2 3\n"
    )
    clip = B.parse(text)
    assert clip.joints[0].name == "MOTION_root" and clip.motion.tolist() == [[1.0, 2.0, 3.0]]


def test_motion_numbers_from_bytes_are_floats_values_and_the_line_by_line_layout():
    """The fast scan gives exactly float() of every token, and the same lines, tokens and precision
    as the line-by-line path, on tables (lines of numbers as many each, blank lines between)."""
    rng = np.random.default_rng(4)
    fast_used = 0
    for _ in range(300):
        pieces = []
        width = rng.integers(1, 7)
        for _line in range(rng.integers(1, 8)):
            count = width if rng.integers(4) else 0
            tokens = [f"{v:.{rng.integers(0, 8)}f}" for v in rng.normal(size=count) * 10.0 ** rng.integers(-3, 5)]
            if count and rng.integers(2):
                tokens[-1] = ["+1.5", "-.25", "7.", "-0.000"][rng.integers(4)]
            pad = ["", " ", "\t", "  "]
            pieces.append(
                pad[rng.integers(4)]
                + pad[1 + rng.integers(3)].join(tokens)
                + pad[rng.integers(4)]
                + ["\n", "\r\n", "\r"][rng.integers(3)]
            )
        body = "".join(pieces)[: None if rng.integers(2) else -1]
        slow = motion_text._scan_lines(body)
        fast = motion_text._scan_bytes(body)
        if fast is None:
            continue
        fast_used += 1
        assert np.array_equal(fast.values, np.array(body.split(), dtype=float)), repr(body)
        assert np.array_equal(np.signbit(fast.values), np.signbit(slow.values)), repr(body)
        assert np.array_equal(fast.token_starts, slow.token_starts), repr(body)
        assert np.array_equal(fast.first_tokens, slow.first_tokens), repr(body)
        assert fast.decimals == slow.decimals, repr(body)
    assert fast_used > 250


def test_a_table_printed_at_one_precision_and_its_odd_tokens_are_read_as_float_reads_them():
    """One precision throughout (the common file), then with tokens of other shapes among it:
    no point, other precisions, and more digits than float64 holds as an integer."""
    rng = np.random.default_rng(7)
    for decimals in range(9):
        table = rng.normal(size=(40, 6)) * 10.0 ** rng.integers(-2, 5, size=(40, 6))
        tokens = [f"{v:.{decimals}f}" for v in table.ravel()]
        odd = ["0", "-12", "+3.5", "5.", "-.125", "123456789012.3456", "-0.1234567890123456789", "98765432109876543"]
        for case in (tokens, [odd[k % len(odd)] if k % 7 == 3 else t for k, t in enumerate(tokens)]):
            body = "\n".join(" ".join(case[r * 6 : r * 6 + 6]) for r in range(40)) + "\n"
            fast = motion_text._scan_bytes(body)
            assert fast is not None, body[:80]
            assert np.array_equal(fast.values, np.array(body.split(), dtype=float)), body[:80]
            assert np.array_equal(np.signbit(fast.values), np.signbit(np.array(body.split(), dtype=float)))
            assert fast.decimals == motion_text._scan_lines(body).decimals


def test_tokens_of_random_digits_signs_and_points_are_read_as_float_reads_them_or_left_to_it():
    """Whatever a token of those bytes is ("-.5", "1.2.3", "+-1", "0000000000000000001.5"), the bulk
    reader gives float()'s value, or declines and leaves the verdict to the line-by-line path."""
    rng = np.random.default_rng(11)
    alphabet = list("0123456789" * 3 + "+-.")
    read = 0
    for _ in range(2500):
        width = rng.integers(1, 5)
        lines = [" ".join("".join(rng.choice(alphabet, size=rng.integers(1, 22))) for _ in range(width))]
        lines += [lines[0]] * int(rng.integers(0, 3))
        body = "\n".join(lines) + "\n"
        fast = motion_text._scan_bytes(body)
        if fast is None:
            continue
        read += 1
        expected = np.array(body.split(), dtype=float)  # raises where float() refuses a token
        assert np.array_equal(fast.values, expected) and np.array_equal(np.signbit(fast.values), np.signbit(expected))
        assert fast.decimals == motion_text._scan_lines(body).decimals, body
    assert read > 200


@pytest.mark.parametrize("body", ["1 2\n3\n", "1 2 3\n\n4 5\r\n", "1\n2 3 4\x0c5 6 7\n"])
def test_lines_of_unequal_length_take_the_line_by_line_path_with_the_same_numbers(body):
    assert motion_text._scan_bytes(body) is None
    assert np.array_equal(motion_text.scan(body).values, np.array(body.split(), dtype=float))


@pytest.mark.parametrize("token", ["1e5", "nan", "1-2", ".", "-", "1.2.3", "--1", "1+"])
def test_other_numbers_take_the_line_by_line_path_with_floats_own_verdict(token):
    body = f"1.0 {token} 2\n"
    assert motion_text._scan_bytes(body) is None
    try:
        expected = np.array(body.split(), dtype=float)
    except ValueError:
        with pytest.raises(ValueError):
            motion_text.scan(body)
    else:
        assert np.array_equal(motion_text.scan(body).values, expected, equal_nan=True)
