# SPDX-License-Identifier: GPL-3.0-or-later
"""The headless batch, run as a user runs it: `python twist_refiner/batch.py -- ...` in a subprocess.

Inputs are made in the test (the sample clip, CMU clips with injected errors, FBX and
.blend scenes built with bpy); the outputs are read back and compared with the clean motion.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

from tests.blender.helpers import REPO, SCRIPT, run_batch
from tests.core.helpers import REVIEWED_WALK, digest, motion_tokens, reviewed_walk_file
from twist_refiner.core import bvh as B
from twist_refiner.core import bvh_import, engine, sample, synthetic
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import detect_chains


def make_twisted(clean_path: Path, dest: Path, seed: int) -> tuple[B.BVH, B.BVH, list]:
    """Write `clean_path` with injected twist errors to `dest`; returns clean, twisted, errors."""
    clean = B.read(clean_path)
    twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
    B.write(dest, twisted, columns)
    return clean, B.read(dest), errors


def sample_file(path: Path, seconds: float = 1.5, seed: int = 0) -> Path:
    B.write(path, sample.walk(seconds=seconds, seed=seed))
    return path


def error_after(clean: B.BVH, refined: B.BVH, errors) -> dict[str, float]:
    """Largest rotation error (°) against the clean clip on each corrupted joint's error frames."""
    out = {}
    for name, mask in synthetic.error_masks(errors, clean.frame_count).items():
        i = clean.index(name)
        out[name] = float(np.degrees(Q.angle_between(refined.local_rotations(i), clean.local_rotations(i)))[mask].max())
    return out


def temp_leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if ".twist-tmp-" in p.name]


# --- BVH ----------------------------------------------------------------------------------


def test_importer_mapping_inverts_exactly(import_bvh, cmu_clip):
    """Import, change nothing, regenerate every joint's channels from the pose: the file's text comes back."""
    from twist_refiner import action_data, anim_io

    path = cmu_clip("09_03")
    clip = B.read(path)
    obj = import_bvh(path)
    channels = anim_io.channels_for(obj)
    for i, joint in enumerate(clip.joints):
        keys = action_data.read_bone(channels, obj.pose.bones[joint.name], None)
        rest = B.rest_rotations(np.array(obj.data.bones[joint.name].matrix_local, dtype=float)[:3, :3])
        clip.set_local_rotations(i, B.local_from_pose(rest, keys.quaternions()))
    original = B.read(path)
    # Within the printing precision (4 decimals) despite the action's float32 keys ...
    assert np.abs(clip.motion - original.motion).max() < 0.5e-4
    # ... so regenerating every column gives the input's text byte for byte.
    assert B.dumps(clip) == original.source


@pytest.mark.parametrize("name, seed", [("09_03", 1), ("09_08", 3)])
def test_cmu_clips_come_back_refined(tmp_path, cmu_clip, name, seed):
    from twist_refiner.pipeline import report as report_schema

    src = tmp_path / "in" / f"{name}.bvh"
    src.parent.mkdir()
    clean, twisted, errors = make_twisted(cmu_clip(name), src, seed)
    before = digest(src)
    out_dir, report = tmp_path / "out", tmp_path / "report.json"
    # The paper's chains, pinned: by default the chains across the knees and elbows also correct
    # the clip's own real errors, which this test, about the injected ones, does not count.
    chains = detect_chains(B.bone_records(twisted)).chains
    chains_file = tmp_path / "chains.json"
    chains_file.write_text(json.dumps([report_schema.chain_to_json(c) for c in chains]))

    result = run_batch(src, "--output", out_dir, "--report", report, "--chains", chains_file)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"[1/1] {name}.bvh: " in result.stdout and "1 ok, 0 failed" in result.stdout
    assert digest(src) == before  # the input is never written

    refined_path = out_dir / f"{name}.bvh"
    refined = B.read(refined_path)
    worst = error_after(clean, refined, errors)
    assert max(worst.values()) < 1.0, worst
    # Through Blender the result is the engine's own on the file's rotations, to print precision.
    rotations = {n: twisted.local_rotations(twisted.index(n)) for c in chains for n in (c.parent, c.child)}
    expected, _ = engine.refine_chains(
        rotations, chains, {c: bvh_import.joint_geometry(twisted, c) for c in chains}, fps=twisted.fps
    )
    for n, q in expected.items():
        assert np.degrees(Q.angle_between(q, refined.local_rotations(refined.index(n)))).max() < 1e-3, n

    # Same hierarchy text, frame count and time, line endings; every token outside the
    # corrected joints' rotation channels byte-identical.
    text_in, text_out = twisted.source, refined.source
    start_in, start_out = B._motion_values_start(text_in), B._motion_values_start(text_out)
    assert text_out[:start_out] == text_in[:start_in]
    assert text_out.count("\r\n") == text_in.count("\r\n") and text_out.count("\n") == text_in.count("\n")
    tok_in, tok_out = (
        motion_tokens(text_in).reshape(twisted.motion.shape),
        motion_tokens(text_out).reshape(twisted.motion.shape),
    )
    changed_cols = set(np.flatnonzero((tok_in != tok_out).any(axis=0)).tolist())
    record = json.loads(report.read_text())["files"][0]
    bones = {n for a in record["armatures"] for n in a["bones_changed"]}
    allowed = {c for n in bones for c in twisted.rotation_columns(twisted.index(n))}
    assert changed_cols and changed_cols <= allowed
    assert bones <= {n for e in errors for n in (e.chain.parent, e.chain.child)}

    assert record["status"] == "ok" and record["output"] == str(refined_path)
    assert record["counts"]["intervals"] == len(record["intervals"]) >= 1
    for iv in record["intervals"]:
        assert set(iv) >= {"bone", "child", "first_frame", "last_frame", "peak", "confidence"}
    assert set(record["seconds"]) == {"import", "engine", "export", "total"}


def test_detect_only_writes_no_file(tmp_path):
    src = tmp_path / "walk.bvh"
    clean = B.read(sample_file(tmp_path / "clean.bvh", seconds=2.0))
    twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(2))
    B.write(src, twisted, columns)
    before = digest(src)
    out_dir, report = tmp_path / "out", tmp_path / "report.json"

    result = run_batch(src, "--output", out_dir, "--detect-only", "--report", report)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "(detect only)" in result.stdout
    assert not out_dir.exists() or not any(out_dir.iterdir())
    assert digest(src) == before
    record = json.loads(report.read_text())["files"][0]
    assert record["output"] is None and record["counts"]["intervals"] >= 1 and record["counts"]["corrected"] == 0
    flagged = {(iv["bone"]) for iv in record["intervals"]}
    assert flagged <= {e.chain.parent for e in errors}


def test_folder_with_corrupt_files_in_two_jobs(tmp_path):
    folder = tmp_path / "clips"
    (folder / "sub").mkdir(parents=True)
    sample_file(folder / "a.bvh", seed=1)
    sample_file(folder / "sub" / "b.bvh", seed=2)
    text = B.dumps(sample.walk(seconds=1.0))
    (folder / "truncated.bvh").write_text(text[: len(text) // 2])
    (folder / "empty.bvh").write_text("")
    (folder / "garbage.fbx").write_bytes(b"\x00not an fbx at all")
    (folder / "notes.txt").write_text("not a clip: ignored in folders")
    out_dir, report = tmp_path / "out", tmp_path / "report.json"

    result = run_batch(folder, "--recursive", "--output", out_dir, "--jobs", "2", "--report", report)
    assert result.returncode == 1, result.stdout + result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("[")]
    assert len(lines) == 5 and all("/5] " in line for line in lines)

    records = {Path(r["input"]).name: r for r in json.loads(report.read_text())["files"]}
    assert sorted(records) == ["a.bvh", "b.bvh", "empty.bvh", "garbage.fbx", "truncated.bvh"]
    assert records["a.bvh"]["status"] == records["b.bvh"]["status"] == "ok"
    assert (out_dir / "a.bvh").is_file() and (out_dir / "sub" / "b.bvh").is_file()  # sub-path kept
    for bad in ("truncated.bvh", "empty.bvh", "garbage.fbx"):
        assert records[bad]["status"] == "error" and records[bad]["error"], records[bad]
        assert not (out_dir / bad).exists()
    assert "empty" in records["empty.bvh"]["error"]
    assert "expected" in records["truncated.bvh"]["error"]
    summary = json.loads(report.read_text())["summary"]
    assert (summary["files"], summary["ok"], summary["error"]) == (5, 2, 3)
    assert not temp_leftovers(out_dir)


def test_overwrite_rules_and_same_path(tmp_path):
    src = sample_file(tmp_path / "walk.bvh")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    existing = out_dir / "walk.bvh"
    existing.write_text("keep me")

    result = run_batch(src, "--output", out_dir)
    assert result.returncode == 1 and "skipped" in result.stdout and "--overwrite" in result.stdout
    assert existing.read_text() == "keep me"

    result = run_batch(src, "--output", out_dir, "--overwrite")
    assert result.returncode == 0, result.stdout + result.stderr
    assert existing.read_text() == src.read_text()  # no errors in the clip: the text comes back unchanged

    before = digest(src)
    result = run_batch(src, "--output", tmp_path, "--overwrite")
    assert result.returncode == 1 and "the input itself" in result.stdout
    assert digest(src) == before


def test_chains_file_and_unrecognized_rig(tmp_path):
    clip = sample.walk(seconds=1.0)
    src = tmp_path / "walk.bvh"
    B.write(src, clip)
    chains = tmp_path / "chains.json"
    chains.write_text(json.dumps([{"parent": "LeftArm", "child": "LeftForeArm", "grandchild": "LeftHand"}]))
    report = tmp_path / "r.json"
    result = run_batch(src, "--output", tmp_path / "out", "--chains", chains, "--report", report)
    assert result.returncode == 0, result.stdout + result.stderr
    (entry,) = json.loads(report.read_text())["files"][0]["armatures"]
    arm = {"parent": "LeftArm", "child": "LeftForeArm", "grandchild": "LeftHand", "form": "direct"}
    assert entry["chains"] == [arm]

    chains.write_text(json.dumps([{"parent": "NoSuchBone", "child": "LeftForeArm"}]))
    result = run_batch(src, "--output", tmp_path / "out2", "--chains", chains)
    assert result.returncode == 1 and "NoSuchBone" in result.stdout

    # A rig whose names say nothing and that has no mirrored limbs: reported, not guessed at.
    odd = B.BVH(
        [
            B.Joint("root", -1, np.zeros(3), list(sample.ROOT_CHANNELS), 0),
            B.Joint("seg1", 0, np.array([0.0, 10.0, 0.0]), list(sample.JOINT_CHANNELS), 6),
            B.Joint("seg2", 1, np.array([0.0, 10.0, 0.0]), list(sample.JOINT_CHANNELS), 9, np.array([0.0, 5.0, 0.0])),
        ],
        1 / 30,
        np.zeros((10, 12)),
    )
    B.write(tmp_path / "odd.bvh", odd)
    result = run_batch(tmp_path / "odd.bvh", "--output", tmp_path / "out3")
    assert result.returncode == 1 and "recognizable joint chains" in result.stdout
    assert not (tmp_path / "out3" / "odd.bvh").exists()

    result = run_batch(src, "--output", tmp_path / "out4", "--chains", tmp_path / "missing.json")
    assert result.returncode == 2 and "cannot read chains file" in result.stderr


def test_exit_statuses_without_a_traceback(tmp_path):
    """Every way out is a documented status and a message, never a traceback."""
    src = sample_file(tmp_path / "walk.bvh", seconds=0.5)
    cases = [
        (["--help"], 0),
        ([src, "--output", tmp_path / "ok"], 0),
        ([tmp_path / "missing.bvh", "--output", tmp_path / "o1"], 1),
        ([src, tmp_path / "missing.bvh", "--output", tmp_path / "o2"], 1),
        ([src, "--output", tmp_path / "o3", "--jobs", "0"], 2),
        ([src, "--output", tmp_path / "o4", "--estimator", "none"], 2),
        ([tmp_path / "nothing_here", "--output", tmp_path / "o5"], 1),
    ]
    for args, status in cases:
        result = run_batch(*args)
        assert result.returncode == status, (args, result.stdout, result.stderr)
        assert "Traceback" not in result.stdout + result.stderr, (args, result.stderr)


def test_interrupt_leaves_no_partial_output(tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    for k in range(6):
        sample_file(folder / f"c{k}.bvh", seconds=12.0, seed=k)
    out_dir, scratch = tmp_path / "out", tmp_path / "scratch"
    scratch.mkdir()  # the run's own temp folder (worker job files), to find its workers by
    # Through Blender: the BVH path could finish every clip before the interrupt arrives.
    proc = subprocess.Popen(
        [sys.executable, SCRIPT, "--", str(folder), "--output", str(out_dir), "--jobs", "2", "--bvh-through-blender"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(scratch)},
    )  # fmt: skip
    try:
        # Wait until the workers are busy. Blender may print lines of its own first (in a Debian
        # root: "WARNING Could not get a list of mounted file-systems").
        first = ""
        for line in proc.stdout:
            first += line
            if line.startswith("[1/6]"):
                break
        assert "[1/6]" in first, first + proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, first + rest + err
    assert not temp_leftovers(out_dir)
    for out in out_dir.glob("*.bvh"):  # whatever was finished is complete
        assert B.read(out).frame_count == B.read(folder / out.name).frame_count
    time.sleep(0.5)
    processes = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True).stdout
    assert str(scratch) not in processes  # every worker has ended
    assert not any(scratch.iterdir()), list(scratch.rglob("*"))  # and the run's job files are gone


# --- FBX and .blend -----------------------------------------------------------------------


def pose_quaternions(obj, names: list[str]) -> dict[str, np.ndarray]:
    from twist_refiner import action_data, anim_io

    channels = anim_io.channels_for(obj)
    return {n: action_data.read_bone(channels, obj.pose.bones[n], None).quaternions() for n in names}


def build_scene(import_bvh, tmp_path: Path, seed: int):
    """A scene with a twisted walk, an extra mesh and custom properties; returns (armature, clean, errors)."""
    clean = B.read(sample_file(tmp_path / "clean.bvh", seconds=2.0, seed=seed))
    twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
    B.write(tmp_path / "twisted.bvh", twisted, columns)
    arm = import_bvh(tmp_path / "twisted.bvh")
    arm["studio_take"] = 42
    mesh = bpy.data.meshes.new("Prop")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    prop = bpy.data.objects.new("Prop", mesh)
    prop["label"] = "keep"
    bpy.context.scene.collection.objects.link(prop)
    return arm, clean, errors


def test_fbx_round_trip_keeps_the_scene(import_bvh, tmp_path):
    _arm, clean, errors = build_scene(import_bvh, tmp_path, seed=4)
    src = tmp_path / "scene.fbx"
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, clean.frame_count
    bpy.ops.export_scene.fbx(
        filepath=str(src), use_custom_props=True, add_leaf_bones=False, bake_anim_simplify_factor=0.0
    )
    before = digest(src)
    out_dir, report = tmp_path / "out", tmp_path / "r.json"

    result = run_batch(src, "--output", out_dir, "--report", report)
    assert result.returncode == 0, result.stdout + result.stderr
    assert digest(src) == before

    names = [j.name for j in clean.joints]
    loaded = {}
    for label, path in (("in", src), ("out", out_dir / "scene.fbx")):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        bpy.ops.import_scene.fbx(filepath=str(path), use_custom_props=True)
        objs = {o.type: o for o in bpy.data.objects}
        assert objs["MESH"].name == "Prop" and objs["MESH"]["label"] == "keep"
        assert objs["ARMATURE"]["studio_take"] == 42
        assert len(objs["MESH"].data.polygons) == 1
        loaded[label] = pose_quaternions(objs["ARMATURE"], names)
    masks = synthetic.error_masks(errors, clean.frame_count)
    parents = {e.chain.parent for e in errors}
    for name in names:
        moved = np.degrees(Q.angle_between(loaded["in"][name], loaded["out"][name]))
        if name in parents:
            assert moved[masks[name]].min() > 4.0  # corrected keys changed (offsets are >= 5°)
            assert moved[~masks[name]].max() < 0.01
        elif name not in masks:
            assert moved.max() < 0.01, name  # everything else as it was


def test_blend_round_trip_keeps_the_scene_and_runs_no_scripts(import_bvh, tmp_path):
    _arm, clean, errors = build_scene(import_bvh, tmp_path, seed=5)
    marker = tmp_path / "script_ran"
    text = bpy.data.texts.new("autorun.py")
    text.write(f"open({str(marker)!r}, 'w').write('ran')\n")
    text.use_module = True  # would run on load if auto-run were on
    src = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    before = digest(src)
    out_dir = tmp_path / "out"

    result = run_batch(src, "--output", out_dir)
    assert result.returncode == 0, result.stdout + result.stderr
    assert digest(src) == before
    assert not marker.exists()
    assert not temp_leftovers(out_dir)

    bpy.ops.wm.open_mainfile(filepath=str(out_dir / "scene.blend"), load_ui=False, use_scripts=False)
    assert not marker.exists()
    prop = bpy.data.objects["Prop"]
    assert prop["label"] == "keep" and len(prop.data.polygons) == 1 and "autorun.py" in bpy.data.texts
    (arm,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert arm["studio_take"] == 42
    assert len(arm.animation_data.action.twist_refiner_results.intervals) >= 1  # the review comes along
    names = [j.name for j in clean.joints]
    refined = pose_quaternions(arm, names)
    # Against the clean clip, imported the same way (same rig, same bone frames).
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    truth = pose_quaternions(import_bvh(tmp_path / "clean.bvh"), names)
    for name, mask in synthetic.error_masks(errors, clean.frame_count).items():
        err = np.degrees(Q.angle_between(refined[name], truth[name]))
        assert err[mask].max() < 1.0, name
        assert err[~mask].max() < 0.01, name


def test_a_review_file_is_carried_out_on_a_blend_through_blender(import_bvh, tmp_path):
    clean, _twisted = reviewed_walk_file(tmp_path / "walk.bvh")
    arm = import_bvh(tmp_path / "walk.bvh")
    name = arm.name
    src = tmp_path / "walk.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    (held, *held_frames, _), (clear, *clear_frames, _) = REVIEWED_WALK["held"], REVIEWED_WALK["clear"]
    review = tmp_path / "review.json"
    review.write_text(
        json.dumps(
            [
                {"file": str(src), "object": name, "bone": held, "first_frame": held_frames[0],
                 "last_frame": held_frames[1], "decision": "accept"},
                {"file": str(src), "bone": clear, "first_frame": clear_frames[0], "last_frame": clear_frames[1],
                 "decision": "ignore"},
            ]
        )
    )  # fmt: skip
    names = [j.name for j in clean.joints]
    before = pose_quaternions(arm, names)
    out_dir, report = tmp_path / "out", tmp_path / "r.json"

    result = run_batch(src, "--output", out_dir, "--report", report, "--review", review)
    assert result.returncode == 0, result.stdout + result.stderr
    (record,) = json.loads(report.read_text())["files"]
    found = {iv["bone"]: iv for iv in record["intervals"]}
    assert found[held]["status"] == "corrected" and found[held]["reason"].startswith("accepted in the review")
    assert found[clear]["status"] == "ignored" and record["warnings"] == []

    bpy.ops.wm.open_mainfile(filepath=str(out_dir / "walk.blend"), load_ui=False, use_scripts=False)
    refined = pose_quaternions(bpy.data.objects[name], names)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    B.write(tmp_path / "clean.bvh", clean)
    truth = pose_quaternions(import_bvh(tmp_path / "clean.bvh"), names)
    assert np.degrees(Q.angle_between(refined[held], truth[held])).max() < 0.01  # the accepted offset removed
    for bone in (clear, "RightLeg"):  # the ignored row's keys as they were
        assert np.degrees(Q.angle_between(refined[bone], before[bone])).max() < 1e-6, bone


def test_blend_with_one_armature_that_cannot_be_refined(import_bvh, tmp_path):
    arm, _clean, _errors = build_scene(import_bvh, tmp_path, seed=6)
    other = arm.copy()
    other.name = "Unkeyed"
    other.animation_data.action = bpy.data.actions.new("only_location")
    bpy.context.scene.collection.objects.link(other)
    other.pose.bones["Hips"].keyframe_insert("location", frame=1)
    src, out_dir, report = tmp_path / "two.blend", tmp_path / "out", tmp_path / "r.json"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)

    result = run_batch(src, "--output", out_dir, "--report", report)
    assert result.returncode == 0, result.stdout + result.stderr
    (entry,) = json.loads(report.read_text())["files"]
    by_name = {a["object"]: a for a in entry["armatures"]}
    assert "no rotation curves on the chain bones" in by_name["Unkeyed"]["skipped"]
    assert by_name[arm.name]["intervals"] and (out_dir / "two.blend").is_file()


def test_cli_command_is_registered(addon, tmp_path):
    import twist_refiner

    assert twist_refiner._cli_commands  # `blender -c twist_refiner` reaches the batch's run
    assert twist_refiner._cli_command(["--help"]) == 0
    assert twist_refiner._cli_command(["--jobs"]) == 2
    clip = sample_file(tmp_path / "a.bvh", seconds=0.5)
    # Values the parser accepts but the run refuses also come back as a return code.
    assert twist_refiner._cli_command([str(clip), "--output", str(tmp_path / "o"), "--jobs", "0"]) == 2


@pytest.mark.cmu
def test_accuracy_goals_hold_end_to_end_over_every_cmu_clip(tmp_path, cmu_dir):
    """All 98 clips, with the paper's injected errors, through the script with --jobs 2.

    The errors are the same draw as the numpy experiment's seed 0 (one stream over the
    sorted clips), so both layers are scored on identical input. The paper's protocol runs on
    the paper's parent-child chains (--chains); the default's chains across the hinge are
    scored by benchmarks/experiment.py ("all chains")."""
    from twist_refiner.core import metrics
    from twist_refiner.pipeline import report as report_schema

    paths = sorted(cmu_dir.glob("*.bvh"))
    if not paths:
        pytest.skip(f"the CMU clips are not at {cmu_dir}")
    rng = np.random.default_rng(0)
    in_dir, out_dir = tmp_path / "in", tmp_path / "out"
    in_dir.mkdir()
    cases = {}
    for path in paths:
        clean = B.read(path)
        twisted, errors, columns = sample.with_twist_errors(clean, rng)
        B.write(in_dir / path.name, twisted, columns)
        cases[path.name] = (clean, B.read(in_dir / path.name), errors)
    chains = tmp_path / "chains.json"
    paper_chains = detect_chains(B.bone_records(B.read(paths[0]))).chains
    chains.write_text(json.dumps([report_schema.chain_to_json(c) for c in paper_chains]))
    result = run_batch(in_dir, "--output", out_dir, "--jobs", "2", "--chains", chains, timeout=1200)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]

    errors_stats, collateral = metrics.ErrorStats(), metrics.ChangeStats()
    for name, (clean, twisted, errors) in cases.items():
        refined = B.read(out_dir / name)
        masks = synthetic.error_masks(errors, clean.frame_count)
        for err in errors:
            i, span = clean.index(err.chain.parent), slice(err.first, err.last + 1)
            errors_stats.add(
                metrics.error_degrees(twisted.local_rotations(i)[span], clean.local_rotations(i)[span]),
                metrics.error_degrees(refined.local_rotations(i)[span], clean.local_rotations(i)[span]),
            )
        for joint in {n for e in errors for n in (e.chain.parent, e.chain.child)}:
            i = clean.index(joint)
            collateral.add(metrics.error_degrees(refined.local_rotations(i), clean.local_rotations(i))[~masks[joint]])
    s, c = errors_stats.summary(), collateral.summary()
    print(f"\nbatch end to end: {s}\ncollateral: {c}")
    assert s["fsr"] >= 99.5 and s["mae_after"] <= 1.0 and s["rmse_after"] <= 5.0, s
    assert c["p99"] <= 0.5 and c["max"] <= 5.0, c


def test_a_file_through_blender_detects_its_automatic_chains_once(addon, cmu_clip, tmp_path, monkeypatch):
    """The batch's job on a file through Blender detects the armature's automatic chains once
    (the job hands them to `refine_object`), and its record is what the panel's own run on the
    same import gives: the chains in the forms the action supports, the intervals, the message."""
    import re

    from twist_refiner import refine, rig_chains
    from twist_refiner.pipeline import arguments, files, job
    from twist_refiner.pipeline.report import IntervalRecord

    inputs = tmp_path / "in"
    inputs.mkdir()
    twisted, _errors, columns = sample.with_twist_errors(B.read(cmu_clip("05_13")), np.random.default_rng(2))
    B.write(inputs / "05_13.bvh", twisted, columns)
    args = [str(inputs), "--output", str(tmp_path / "out"), "--bvh-through-blender"]
    request = arguments.validate(arguments.build_parser().parse_args(args))
    (item,) = files.collect(request.inputs, request.output_dir, request.recursive)
    detected = []
    detect = rig_chains.detect
    monkeypatch.setattr(rig_chains, "detect", lambda armature: detected.append(armature.name) or detect(armature))
    record = job.process(item, request.options)
    assert record.status == "ok", record.error
    assert len(detected) == 1
    monkeypatch.undo()

    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert bpy.ops.import_anim.bvh(filepath=item.input, update_scene_fps=True) == {"FINISHED"}
    obj = bpy.context.active_object
    summary = refine.refine_object(obj, scene=bpy.context.scene, settings=request.options.settings)
    (entry,) = record.armatures
    assert any(c.form == "hinge" for c in summary.chains) and entry.chains == summary.chains
    assert entry.intervals == [IntervalRecord.from_interval(iv) for c in summary.chains for iv in summary.intervals[c]]
    assert entry.intervals and entry.bones_changed == summary.bones_changed
    seconds = r", \d+\.\d\d s"
    assert re.sub(seconds, "", entry.message) == re.sub(seconds, "", summary.message)
