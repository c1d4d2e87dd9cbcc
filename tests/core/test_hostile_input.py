# SPDX-License-Identifier: GPL-3.0-or-later
"""Hostile and careless input without Blender: BVH files, engine settings, the batch's arguments and files.

Every bad value is refused before any work, with the line and the reason; nothing else may
escape (no RecursionError, OverflowError, IndexError), and nothing may hang. The fuzz tests
mutate the text of a real CMU clip (the built-in sample clip where ../shared is absent).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from twist_refiner.core import bvh as B
from twist_refiner.core import engine, sample
from twist_refiner.core.chains import Chain, detect_chains
from twist_refiner.pipeline import arguments, files, pool, report

REPO = Path(__file__).resolve().parents[2]
CMU_CLIP = REPO.parent / "shared" / "data" / "cmu" / "02_01.bvh"

TWO_JOINTS = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Arm
\t{
\t\tOFFSET 10 0 0
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 5 0 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 1.5 0.25 -3
0.1 90 0 1 2 3 4 5 6
0.2 90 0 1 2 3 -4.125 5 6
"""
"""Lines 19-21 hold the three frames; line 18 the Frame Time; lines 8 and 9 the Arm's offset and channels."""


def replaced(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def refused(text: str, match: str | None = None) -> B.BVHError:
    with pytest.raises(B.BVHError, match=match) as info:
        B.parse(text)
    return info.value


@contextlib.contextmanager
def time_limit(seconds: float):
    """Fail (instead of hanging the suite) when the block takes longer than `seconds`."""

    def expire(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# --- Values: non-finite, absurd, out of range (issue items 2 and 3) ----------------------


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e400", "123456789"])
def test_non_finite_or_absurd_motion_values_are_refused_with_their_line(value):
    error = refused(replaced(TWO_JOINTS, "4 5 6\n0.2", f"4 {value} 6\n0.2"), "Arm Yrotation")
    assert error.line == 20 and "frame 2" in str(error) and str(error).startswith("line 20: ")


@pytest.mark.parametrize("value", ["nan", "inf", "1e308", "-2e6"])
def test_non_finite_or_absurd_positions_and_offsets_are_refused(value):
    assert refused(replaced(TWO_JOINTS, "0.2 90 0", f"{value} 90 0"), "Hips Xposition").line == 21
    assert refused(replaced(TWO_JOINTS, "OFFSET 10 0 0", f"OFFSET 10 {value} 0"), "OFFSET").line == 8


@pytest.mark.parametrize("value", ["0", "0.0", "-0.0333333", "-1", "nan", "inf", "1e308", "1e-300", "1e9"])
def test_frame_time_must_be_a_positive_finite_rate(value):
    assert refused(replaced(TWO_JOINTS, "0.0333333", value), "Frame Time").line == 18


def test_values_at_the_limits_are_read():
    edge = replaced(TWO_JOINTS, "4 5 6\n0.2", f"4 {B.MAX_ANGLE:g} -{B.MAX_ANGLE:g}\n0.2")
    edge = replaced(edge, "0.0333333", f"{B.FRAME_TIME_RANGE[0]:g}")
    clip = B.parse(edge)
    assert clip.motion[1, 7] == B.MAX_ANGLE and clip.frame_time == B.FRAME_TIME_RANGE[0]


# --- Layout: counts that disagree, duplicates, depth ---------------------------------------


def test_channel_count_must_match_the_names_given():
    # Blender's importer takes the names on the line and ignores the count; reading the count
    # would shift every column after it. Either way the file is inconsistent: refused.
    refused(
        replaced(TWO_JOINTS, "CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Yrotation"), "CHANNELS"
    )
    refused(replaced(TWO_JOINTS, "CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"), "CHANNELS says 4 but names 3")


@pytest.mark.parametrize(
    "channels", ["Zrotation Zrotation Xrotation", "Zrotation Yrotation Wrotation", "Zrotation Yrotation Xposition"]
)
def test_channels_must_be_known_distinct_and_three_rotations(channels):
    err = refused(replaced(TWO_JOINTS, "CHANNELS 3 Zrotation Yrotation Xrotation", f"CHANNELS 3 {channels}"))
    assert err.line == 9


def test_every_frame_line_holds_one_frame():
    # The same number of values in all, but one frame wrapped onto the next line: the importer
    # reads frames line by line, so this file is not what it seems.
    wrapped = replaced(TWO_JOINTS, "0.1 90 0 1 2 3 4 5 6\n", "0.1 90 0 1 2\n3 4 5 6\n")
    assert refused(replaced(wrapped, "Frames: 3", "Frames: 4"), "the HIERARCHY has 9 channels").line == 20
    refused(replaced(TWO_JOINTS, "Frames: 3", "Frames: 2"), "expected 2 frame lines [(]Frames: 2[)], found 3")
    refused(replaced(TWO_JOINTS, "Frames: 3", "Frames: 99999999999999999999"), "frame line")
    refused(replaced(TWO_JOINTS, "Frames: 3", "Frames: -3"), "not a frame count")


def test_duplicate_joint_names_are_refused():
    # "Bip01 Arm" becomes Bip01_Arm, as Blender names the bone: the same name twice.
    text = replaced(TWO_JOINTS, "ROOT Hips", "ROOT Bip01_Arm").replace("JOINT Arm", "JOINT Bip01 Arm")
    assert refused(text, "used twice").line == 6


@pytest.mark.parametrize(
    "old, new, line",
    [
        ("\t{\n\t\tOFFSET 10", "\t\tOFFSET 10", 7),  # no brace after JOINT
        ("\t\tEnd Site\n", "\t\tEnd\n", 10),
        ("MOTION\n", "MOTION extra\n", 16),
        ("\t}\n}\n", "\t}\n", 15),  # unbalanced
        ("Frame Time:", "Frame Rate:", 18),
        ("ROOT Hips", "JOINT Hips", 2),
    ],
)
def test_malformed_layout_is_refused_at_its_line(old, new, line):
    assert refused(replaced(TWO_JOINTS, old, new)).line == line


def test_read_names_the_file_and_the_line(tmp_path):
    path = tmp_path / "clip.bvh"
    path.write_text(replaced(TWO_JOINTS, "0.0333333", "0"))
    with pytest.raises(B.BVHError) as info:
        B.read(path)
    assert str(info.value).startswith(f"{path}, line 18: Frame Time")
    path.write_bytes(b"HIERARCHY\n\xff\xfe")
    with pytest.raises(B.BVHError, match=f"^{path}: not a UTF-8 text file"):
        B.read(path)


def deep_hierarchy(depth: int) -> str:
    lines = [
        "HIERARCHY",
        "ROOT J0",
        "{",
        "OFFSET 0 0 0",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ]
    for i in range(1, depth):
        lines += [f"JOINT J{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    width = 6 + 3 * (depth - 1)
    return "\n".join(lines + ["MOTION", "Frames: 2", "Frame Time: 0.01"] + [" ".join(["0"] * width)] * 2) + "\n"


def test_a_2000_level_hierarchy_is_read_detected_and_written():
    with time_limit(20):
        clip = B.parse(deep_hierarchy(2000))
        assert len(clip.joints) == 2000 and clip.joints[-1].parent == 1998
        assert detect_chains(B.bone_records(clip)).chains == []
        made = B.BVH(clip.joints, clip.frame_time, clip.motion)  # no source text: written in full
        assert B.parse(B.dumps(made)).motion.shape == (2, 6 + 3 * 1999)


def test_line_endings_of_every_kind_give_the_same_clip():
    ref = B.parse(TWO_JOINTS)
    for newline in ("\r\n", "\r"):
        text = TWO_JOINTS.replace("\n", newline)
        clip = B.parse(text)
        assert np.array_equal(clip.motion, ref.motion) and B.dumps(clip) == text
        clip.motion[1, 7] = 9.5
        assert B.parse(B.dumps(clip)).motion[1, 7] == 9.5


# --- Engine settings (issue item 10) -----------------------------------------------------


@pytest.mark.parametrize("name", ["threshold", "max_interval"])
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 1e308, 0.0, -1.0, "2"])
def test_every_float_setting_is_range_checked(name, value):
    settings_ = engine.RefineSettings(**{name: value})
    rotations = {"A": np.tile([1.0, 0, 0, 0], (10, 1)), "B": np.tile([1.0, 0, 0, 0], (10, 1))}
    chain = Chain("A", "B")
    geometry = engine.ChainGeometry(np.array([0.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match=f"^{name} must be a number above 0 and at most"):
        engine.refine_chains(rotations, [chain], {chain: geometry}, fps=120.0, settings=settings_)
    with pytest.raises(ValueError, match=name):
        engine.check_settings(settings_)


@pytest.mark.parametrize("fps", [0.0, -1.0, math.inf, math.nan])
def test_the_frame_rate_must_be_finite_and_positive(fps):
    p = np.tile([1.0, 0, 0, 0], (10, 1))
    with pytest.raises(ValueError, match="frame rate"):
        engine.refine_chain(p, p, engine.ChainGeometry(np.array([0.0, 1.0, 0.0])), fps=fps)


def test_the_largest_allowed_settings_run():
    top = engine.RefineSettings(threshold=engine.SETTING_LIMITS["threshold"][1], max_interval=1e6)
    p = np.tile([1.0, 0, 0, 0], (10, 1))
    result = engine.refine_chain(p, p, engine.ChainGeometry(np.array([0.0, 1.0, 0.0])), fps=10000.0, settings=top)
    assert result.intervals == []


# --- Fuzz: mutations of a real clip --------------------------------------------------------


def _seed_text() -> str:
    """The first 40 frames of a real CMU clip (or of the built-in sample without ../shared)."""
    text = CMU_CLIP.read_text() if CMU_CLIP.is_file() else B.dumps(sample.walk(seconds=0.4, seed=0))
    head, _, motion = text.partition("MOTION")
    rows = motion.strip().splitlines()
    return f"{head}MOTION\nFrames: 40\n{rows[1]}\n" + "\n".join(rows[2:42]) + "\n"


SEED = _seed_text()
SEED_LINES = SEED.splitlines(keepends=True)

NASTY = [
    "nan", "inf", "-inf", "1e308", "-1e308", "1e400", "0", "-0", "1e-320", "", " ", "\t", "abc", "{", "}",
    "ROOT", "JOINT", "End Site", "MOTION", "HIERARCHY", "CHANNELS", "CHANNELS 3", "OFFSET", "Frames:",
    "Frame Time:", "Frame Time: 0", "99999999999999999999", "\r", "\x00", "\x0c", "\u2028", "é", "1_0",
]  # fmt: skip


FIRST_FRAME_LINE = next(k for k, line in enumerate(SEED_LINES) if line.startswith("Frame Time")) + 1


@st.composite
def mutated(draw) -> str:
    """The seed text with 1-4 mutations: a value or a token replaced, a line deleted, doubled or
    swapped, text inserted, or the file cut short. Most land in the motion, where most bytes are."""
    lines = list(SEED_LINES)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(
            st.sampled_from(["value", "value", "value", "token", "token", "delete", "double", "swap", "insert", "cut"])
        )
        first = draw(st.sampled_from([0, FIRST_FRAME_LINE, FIRST_FRAME_LINE]))
        k = draw(st.integers(min(first, len(lines) - 1), len(lines) - 1))
        words = lines[k].split(" ")
        w = draw(st.integers(0, len(words) - 1))
        if kind == "value":
            value = draw(st.floats(allow_nan=True, allow_infinity=True) | st.floats(-400, 400))
            words[w] = repr(value) + ("\n" if words[w].endswith("\n") else "")
            lines[k] = " ".join(words)
        elif kind == "token":
            words[w] = draw(st.sampled_from(NASTY) | st.text(max_size=4))
            lines[k] = " ".join(words)  # a last word replaced takes its newline: lines merge
        elif kind == "delete" and len(lines) > 1:
            del lines[k]
        elif kind == "double":
            lines.insert(k, lines[k])
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[j] = lines[j], lines[k]
        elif kind == "insert":
            lines.insert(k, draw(st.sampled_from(NASTY) | st.text(max_size=20)) + "\n")
        elif kind == "cut":
            text = "".join(lines)
            lines = [text[: draw(st.integers(0, len(text)))]]
    return "".join(lines)


def assert_valid(clip: B.BVH) -> None:
    """What a parsed clip promises: consistent layout, every value finite and in range."""
    width = sum(len(j.channels) for j in clip.joints)
    assert clip.motion.shape[1] == width and clip.motion.dtype == np.float64
    assert [j.channel_start for j in clip.joints] == list(np.cumsum([0] + [len(j.channels) for j in clip.joints])[:-1])
    assert all(-1 <= j.parent < i for i, j in enumerate(clip.joints))
    assert len({j.name for j in clip.joints}) == len(clip.joints)
    assert B.FRAME_TIME_RANGE[0] <= clip.frame_time <= B.FRAME_TIME_RANGE[1]
    limits = np.array(
        [B.MAX_ANGLE if c.lower().endswith("rotation") else B.MAX_DISTANCE for j in clip.joints for c in j.channels]
    )
    assert np.all(np.abs(clip.motion) <= limits)
    for j in clip.joints:
        assert np.all(np.isfinite(j.offset)) and (j.end_site is None or np.all(np.isfinite(j.end_site)))
        assert sum(c.lower().endswith("rotation") for c in j.channels) in (0, 3)


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzz_mutated_real_clip_parses_to_valid_data_or_a_bvh_error(text):
    with time_limit(10):
        try:
            clip = B.parse(text)
        except B.BVHError as exc:
            assert exc.reason and (exc.line is None or exc.line >= 1)
            return
        assert_valid(clip)
        assert B.dumps(clip) == text  # unchanged: the text comes back byte for byte
        rotated = [i for i, j in enumerate(clip.joints) if len(j.channels) >= 3]
        if clip.frame_count and rotated:
            clip.set_local_rotations(rotated[-1], clip.local_rotations(rotated[-1])[::-1].copy())
            assert_valid(B.parse(B.dumps(clip, clip.rotation_columns(rotated[-1]))))


@settings(max_examples=200)
@given(st.text(max_size=300) | st.binary(max_size=300).map(lambda b: b.decode("latin-1")))
def test_fuzz_arbitrary_text_never_raises_anything_but_a_bvh_error(text):
    with time_limit(5), contextlib.suppress(B.BVHError):
        assert_valid(B.parse("HIERARCHY\n" + text))


# --- The batch's arguments and files (Blender-free parts) -----------------------------------


def parse_args(*argv: str) -> arguments.Request:
    return arguments.validate(arguments.build_parser().parse_args(list(argv)))


def test_a_chain_listed_twice_is_a_usage_error(tmp_path):
    chains = tmp_path / "chains.json"
    same = {"parent": "LeftArm", "child": "LeftForeArm"}
    chains.write_text(json.dumps([same, {"parent": "LeftForeArm", "child": "LeftHand"}, {**same, "grandchild": "X"}]))
    with pytest.raises(arguments.UsageError, match=r"chain 3 \(LeftArm > LeftForeArm\) is listed twice \(as chain 1\)"):
        parse_args("a.bvh", "--output", str(tmp_path / "out"), "--chains", str(chains))


@pytest.mark.parametrize("where", ["folder", "under_a_file", "output_under_a_file"])
def test_unwritable_report_or_output_is_a_usage_error(tmp_path, where):
    (tmp_path / "afile").write_text("x")
    out, report = tmp_path / "out", tmp_path / "r.json"
    if where == "folder":
        report = tmp_path
    elif where == "under_a_file":
        report = tmp_path / "afile" / "r.json"
    else:
        out = tmp_path / "afile" / "out"
    with pytest.raises(arguments.UsageError, match=r"^--report|^--output"):
        parse_args("a.bvh", "--output", str(out), "--report", str(report))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing was made


def test_the_output_folder_is_never_collected_as_input(tmp_path):
    clips = tmp_path / "clips"
    for name in ("a.bvh", "refined/a.bvh", "refined/refined/a.bvh", "sub/b.bvh"):
        (clips / name).parent.mkdir(parents=True, exist_ok=True)
        (clips / name).write_text("x")
    items = files.collect([str(clips)], clips / "refined", recursive=True)
    assert [Path(it.input).relative_to(clips).as_posix() for it in items] == ["a.bvh", "sub/b.bvh"]


def test_an_input_that_links_to_an_output_of_the_run_is_refused(tmp_path):
    clips, out = tmp_path / "clips", tmp_path / "out"
    clips.mkdir()
    out.mkdir()
    (clips / "a.bvh").write_text("x")
    (clips / "b.bvh").symlink_to(out / "a.bvh")
    (out / "a.bvh").write_text("an earlier output")
    a, b = files.collect([str(clips / "a.bvh"), str(clips / "b.bvh")], out, recursive=False)
    assert a.problem is None and "is the output of" in b.problem and str(clips / "a.bvh") in b.problem


def test_temp_names_fit_the_longest_legal_name(tmp_path):
    output = tmp_path / ("n" * 251 + ".bvh")
    with files.temp_output(output) as tmp:
        assert tmp.parent == output.parent and len(tmp.name) < 48 and tmp.name.startswith(files.TEMP_TAG)
        tmp.write_text("x")
        os.replace(tmp, output)
    assert output.read_text() == "x"


def test_leftover_temp_files_of_dead_runs_are_removed_and_live_ones_kept(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f"{files.TEMP_TAG}{dead.pid}-abcd.bvh"
    live = tmp_path / f"{files.TEMP_TAG}{os.getpid()}-abcd.bvh"
    other = tmp_path / "a.bvh"
    for path in (stale, live, other):
        path.write_text("")
    files.remove_temps([files.Item("x.bvh", str(tmp_path / "x.bvh"), "bvh")])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other.name])


def test_a_temp_file_another_host_writes_is_left_alone(tmp_path):
    """A cluster's workers on other hosts write into the same shared folder: a process id there means
    nothing here, so only this host's dead writers' files go (names of an earlier release, with no
    host, count as this host's)."""
    dead = subprocess.Popen(["true"])
    dead.wait()
    with files.temp_output(tmp_path / "x.bvh") as tmp:
        mine = tmp.name.split("-")[2]
    assert mine == f"{os.getpid()}.{files.HOST_TAG}"
    ours = tmp_path / f"{files.TEMP_TAG}{dead.pid}.{files.HOST_TAG}-abcd.bvh"
    theirs = tmp_path / f"{files.TEMP_TAG}{dead.pid}.0badf00d-abcd.bvh"
    older = tmp_path / f"{files.TEMP_TAG}{dead.pid}-abcd.bvh"
    for path in (ours, theirs, older):
        path.write_text("")
    files.remove_temps([files.Item("x.bvh", str(tmp_path / "x.bvh"), "bvh")])
    files.remove_temps([files.Item("x.bvh", str(tmp_path / "x.bvh"), "bvh")], [dead.pid])
    assert [p.name for p in tmp_path.iterdir()] == [theirs.name]


def test_the_temp_file_of_a_killed_writer_not_yet_reaped_is_left_over(tmp_path):
    """A worker killed mid-write whose parent has not waited for it yet is a zombie: its pid still
    answers a signal, but it writes nothing more, so its temp file goes."""
    ended = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 30
    while Path(f"/proc/{ended.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
        assert time.monotonic() < deadline
        time.sleep(0.01)
    stale = tmp_path / f"{files.TEMP_TAG}{ended.pid}-abcd.bvh"
    stale.write_text("")
    files.remove_temps([files.Item("x.bvh", str(tmp_path / "x.bvh"), "bvh")])
    ended.wait()
    assert not stale.exists()


def test_a_failed_file_reports_nothing_corrected():
    interval = report.IntervalRecord("LeftArm", "LeftForeArm", 1, 5, 40.0, 0.9, True)
    written = report.FileRecord("a.bvh", "bvh", output="out/a.bvh", status="ok", intervals=[interval])
    written.counts.corrected = 1
    failed = report.FileRecord("b.bvh", "bvh", output="out/b.bvh", intervals=[interval])
    failed.counts.corrected = failed.counts.bones_changed = 1
    failed.armatures = [
        report.ArmatureRecord("arm", "act", [1.0, 9.0], intervals=[interval], bones_changed=["LeftArm"])
    ]
    failed.nothing_written()
    assert failed.output is None and failed.counts.corrected == 0 and failed.counts.bones_changed == 0
    assert not failed.intervals[0].corrected and not failed.armatures[0].intervals[0].corrected
    assert report.summarize([written, failed], 1.0)["corrected"] == 1


OPTION_WORDS = [
    "--output", "--threshold", "--max-interval", "--estimator", "--chains", "--jobs", "--report", "--recursive",
    "--detect-only", "--overwrite", "-o", "-j", "-r", "--", "--bogus", "nan", "inf", "-inf", "1e308", "0", "-1", "2",
    "120", "paper", "kinematic", "auto", "a.bvh", "", " ", "é", "/", "/dev/null", "{tmp}", "{tmp}/r.json",
    "{tmp}/missing.json", "{tmp}/file", "{tmp}/file/x",
]  # fmt: skip


@settings(max_examples=300)
@given(st.lists(st.sampled_from(OPTION_WORDS) | st.text(max_size=6), max_size=10))
def test_fuzz_any_command_line_is_a_request_or_a_usage_error(tmp_path_factory, words):
    tmp = tmp_path_factory.getbasetemp() / "argv"
    tmp.mkdir(exist_ok=True)
    (tmp / "file").write_text("x")
    argv = [w.format(tmp=tmp) if "{tmp}" in w else w for w in words]
    parser = arguments.build_parser()
    try:
        request = arguments.validate(parser.parse_args(argv))
    except SystemExit as exc:  # argparse's own refusal: status 2 (or 0 for --help)
        assert exc.code in (0, 2)
    except arguments.UsageError as exc:
        assert str(exc)
    else:
        engine.check_settings(request.options.settings)
        assert request.jobs >= 1 and files.folder_problem(request.output_dir) is None


# --- The batch's worker watchdog (real worker processes, no Blender) ---------------------------

WORKER = """
import os, sys, time
sys.path.insert(0, {repo!r})
from twist_refiner.pipeline import pool, report
def process(item, options):
    if item.input.endswith("slow.bvh"):
        time.sleep(3600)  # an import that never returns
    if item.input.endswith("die.bvh"):
        os._exit(5)  # Blender crashing on the file
    time.sleep(0.05)
    return report.FileRecord(item.input, item.format, status="ok", warnings=["worker"])
status = pool.run_worker(sys.argv[-1], process)
time.sleep({linger})  # Blender's module hanging in its teardown
sys.exit(status)
"""


def worker_items(tmp_path: Path, names: list[str]) -> list[files.Item]:
    items = [files.Item(str(tmp_path / n), str(tmp_path / "out" / n), "bvh") for n in names]
    for it in items:
        Path(it.input).write_text("x")
    return items


def test_a_file_that_takes_too_long_is_stopped_and_the_rest_of_its_share_goes_on(tmp_path):
    items = worker_items(tmp_path, ["a.bvh", "slow.bvh", "z.bvh"])
    command = [sys.executable, "-c", WORKER.format(repo=str(REPO), linger=0), "--"]
    options = arguments.validate(arguments.build_parser().parse_args(["a.bvh", "-o", str(tmp_path)])).options
    with time_limit(60):
        records = pool.run_parallel(items, options, 1, command, lambda i, r: None, timeout=2.0)
    assert [r.status for r in records] == ["ok", "error", "ok"]
    assert records[1].error == "stopped: it took longer than --timeout 2 s"


def test_a_worker_that_hangs_after_its_last_file_is_killed_at_once(tmp_path):
    items = worker_items(tmp_path, ["a.bvh", "b.bvh"])
    command = [sys.executable, "-c", WORKER.format(repo=str(REPO), linger=3600), "--"]
    options = arguments.validate(arguments.build_parser().parse_args(["a.bvh", "-o", str(tmp_path)])).options
    t0 = time.monotonic()
    with time_limit(60):
        records = pool.run_parallel(items, options, 2, command, lambda i, r: None)
    assert [r.status for r in records] == ["ok", "ok"] and time.monotonic() - t0 < 5


def test_a_workers_crash_costs_its_file_and_the_other_worker_takes_the_rest(tmp_path):
    items = worker_items(tmp_path, ["a.bvh", "die.bvh", *(f"f{k}.bvh" for k in range(6))])
    command = [sys.executable, "-c", WORKER.format(repo=str(REPO), linger=0), "--"]
    options = arguments.validate(arguments.build_parser().parse_args(["a.bvh", "-o", str(tmp_path)])).options
    emitted = []
    with time_limit(60):
        records = pool.run_parallel(items, options, 2, command, lambda i, r: emitted.append(i))
    assert sorted(emitted) == list(range(len(items)))  # each file reported once
    assert records[1].status == "error" and records[1].error.startswith("the worker process ended (exit code 5)")
    assert all(r.status == "ok" for k, r in enumerate(records) if k != 1)


def test_the_parent_takes_files_beside_its_worker_and_each_file_is_done_once(tmp_path, monkeypatch):
    """With the per-file job given (the BVH path, which cannot crash the parent), the parent works
    on files while its worker starts; every file is processed by one of them, once.

    The parent's job lasts until the worker has claimed a file, so that however slowly the
    worker starts on a loaded machine, both take files."""
    items = worker_items(tmp_path, [f"f{k}.bvh" for k in range(12)])
    command = [sys.executable, "-c", WORKER.format(repo=str(REPO), linger=0), "--"]
    options = arguments.validate(arguments.build_parser().parse_args(["a.bvh", "-o", str(tmp_path)])).options
    runs = tmp_path / "runs"
    runs.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(runs))  # the run's folder, with its claims
    done = []

    def worker_claimed() -> bool:
        return any(p.read_text() not in ("", "0") for p in runs.glob(f"*/{pool.CLAIMS}/*"))

    def own(item, options):
        done.append(item.input)
        deadline = time.monotonic() + 30
        while not worker_claimed() and time.monotonic() < deadline:
            time.sleep(0.01)
        return report.FileRecord(item.input, item.format, status="ok", warnings=["parent"])

    emitted = []
    with time_limit(60):
        records = pool.run_parallel(items, options, 2, command, lambda i, r: emitted.append(i), own=own)
    assert sorted(emitted) == list(range(len(items)))
    takers = [r.warnings[0] for r in records]
    assert takers.count("parent") == len(done) and len(set(done)) == len(done)
    assert 0 < takers.count("parent") < len(items) and "worker" in takers


def test_workers_stopped_before_they_take_a_file_still_end_the_run(tmp_path):
    """A time limit shorter than a worker's start: each start is charged to the file it would have
    taken, so every file is reported and the run ends."""
    items = worker_items(tmp_path, ["a.bvh", "b.bvh", "c.bvh"])
    command = [sys.executable, "-c", WORKER.format(repo=str(REPO), linger=0), "--"]
    options = arguments.validate(arguments.build_parser().parse_args(["a.bvh", "-o", str(tmp_path)])).options
    with time_limit(60):
        records = pool.run_parallel(items, options, 2, command, lambda i, r: None, timeout=0.001)
    assert [r.error for r in records] == ["stopped: it took longer than --timeout 0.001 s"] * 3
