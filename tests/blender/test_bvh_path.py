# SPDX-License-Identifier: GPL-3.0-or-later
"""The BVH path without Blender gives what the Blender path gives.

Blender's own importer is the reference: every clip is imported with `import_anim.bvh` and
refined with `refine.refine_object` (what the button and the batch run), and the same file
goes through `core.refine_bvh` with no Blender at all. Rest frames, pose rotations, refined
rotations and intervals must agree. In Blender's own Python, the BVH path keeps to one core.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
import pytest

from twist_refiner.core import bvh as B
from twist_refiner.core import bvh_import, engine, experiment, refine_bvh, sample
from twist_refiner.core import quaternion as Q
from twist_refiner.core.chains import Chain
from twist_refiner.pipeline import arguments

TOLERANCE = 1e-4
"""Degrees. Beyond it, only the Blender path's own float32 rounding: its Euler keys (NATIVE) are
converted in float32 and lose up to ~2e-3° near gimbal lock; its quaternion keys ~1e-5°."""


def blender_path(import_bvh, path, mode: str, settings: engine.RefineSettings, chains: list[Chain] | None = None):
    """Import with Blender's importer, refine the action (on `chains` stored with the armature, if
    given), map it back into the file as the batch does."""
    from twist_refiner import action_data, anim_io, refine, rig_chains

    obj = import_bvh(path, rotate_mode=mode)
    if chains is not None:
        rig_chains.fill(obj.data, chains)
    clip = B.read(path)
    channels = anim_io.channels_for(obj)
    chains = rig_chains.chains_for_object(obj)
    names = list(dict.fromkeys(n for c in chains for n in (c.parent, c.child)))
    before = {n: action_data.read_bone(channels, obj.pose.bones[n], None).quaternions() for n in names}
    summary = refine.refine_object(obj, scene=bpy.context.scene, settings=settings, frame_range="ACTION")
    rests = {n: B.rest_rotations(np.array(obj.data.bones[n].matrix_local, dtype=float)[:3, :3]) for n in names}
    B.apply_pose_changes(
        clip,
        [
            B.PoseChange(
                clip.index(n),
                rests[n],
                before[n],
                action_data.read_bone(channels, obj.pose.bones[n], None).quaternions(),
            )
            for n in summary.bones_changed
        ],
    )
    # What the import kept of each file rotation (in the file's frames, whatever the rest frame).
    keyed = {n: B.local_from_pose(rests[n], before[n]) for n in names}
    return summary.chains, summary, clip, keyed


SECONDS = r", \d+\.\d\d s"
"""The time a message states, which differs between the runs."""


def interval_keys(intervals) -> list[tuple]:
    return sorted((iv.bone, iv.child, iv.frame_start, iv.frame_end, iv.corrected) for iv in intervals)


@dataclass
class Agreement:
    """How close the BVH path's refined values came to the Blender path's (degrees)."""

    rotation: float = 0.0  # largest angle between refined rotations
    channel: float = 0.0  # largest difference of a refined channel value
    within: int = 0  # refined channel values within TOLERANCE
    values: int = 0  # refined channel values
    rounding: float = 0.0  # largest angle between Blender's keyed rotations and the file's
    excess: float = 0.0  # largest refined difference beyond twice the bone's own rounding

    def add(self, ours: B.BVH, theirs: B.BVH, names: list[str], rounding: dict[str, float]) -> None:
        self.rounding = max(self.rounding, *rounding.values())
        for name in names:
            i = ours.index(name)
            diff = np.abs(ours.motion[:, ours.rotation_columns(i)] - theirs.motion[:, theirs.rotation_columns(i)])
            angle = float(np.degrees(Q.angle_between(ours.local_rotations(i), theirs.local_rotations(i))).max())
            self.rotation = max(self.rotation, angle)
            self.excess = max(self.excess, angle - 2.0 * rounding[name])
            self.channel = max(self.channel, float(diff.max()))
            self.within += int(np.count_nonzero(diff <= TOLERANCE))
            self.values += diff.size


def compare(import_bvh, path, mode: str, settings: engine.RefineSettings, agreement: Agreement) -> None:
    """Both paths on one file: the same chains, bones, intervals and message; refined values into `agreement`."""
    chains, summary, expected, keyed = blender_path(import_bvh, path, mode, settings)
    clip = B.read(path)
    got = refine_bvh.refine_bvh(clip, settings)
    assert got.chains == [c for c in chains if c in summary.intervals]
    assert got.bones_changed == summary.bones_changed
    ours = [iv for ivs in got.intervals.values() for iv in ivs]
    theirs = [iv for ivs in summary.intervals.values() for iv in ivs]
    assert interval_keys(ours) == interval_keys(theirs), path.name
    peaks = {(iv.bone, iv.child, iv.frame_start): iv.peak for iv in theirs}
    for iv in ours:
        assert iv.peak == pytest.approx(peaks[(iv.bone, iv.child, iv.frame_start)], abs=1e-2)
    assert re.sub(SECONDS, "", got.message) == re.sub(SECONDS, "", summary.message)
    rounding = {
        n: float(np.degrees(Q.angle_between(q, clip.local_rotations(clip.index(n)))).max()) for n, q in keyed.items()
    }
    agreement.add(got.clip, expected, got.bones_changed, rounding)


def test_rest_frames_and_pose_rotations_are_the_importers(import_bvh, cmu_clip, tmp_path):
    """Bone names, heads, tails, matrix_local and every keyed rotation, against the imported armature."""
    from twist_refiner import action_data, anim_io

    # One clip from the database, and the sample rig: straight legs point exactly along -Y,
    # where Blender's bone matrix leaves its general formula.
    sample_path = tmp_path / "walk.bvh"
    B.write(sample_path, sample.walk(seconds=0.5))
    for path in (cmu_clip("02_01"), sample_path):
        for mode in ("NATIVE", "QUATERNION"):
            obj = import_bvh(path, rotate_mode=mode)
            clip = B.read(path)
            rig = bvh_import.import_rig(clip)
            bones = obj.data.bones
            assert rig.names == [b.name for b in bones]
            channels = anim_io.channels_for(obj)
            for i, name in enumerate(rig.names):
                bone = bones[name]
                assert np.abs(np.array(bone.head_local) - rig.heads[i]).max() < 1e-5, name
                if bpy.app.version < (4, 5, 0) and len(clip.children(i)) > 1:
                    continue  # 4.2's importer measures such a bone's length differently (bvh_import)
                assert np.abs(np.array(bone.tail_local) - rig.tails[i]).max() < 1e-5, name
                assert np.abs(np.array(bone.matrix_local, dtype=float)[:3, :3] - rig.matrices[i]).max() < 1e-5, name
                keys = action_data.read_bone(channels, obj.pose.bones[name], None)
                if keys is None:
                    continue
                assert keys.mode == (clip.rotation_order(i)[::-1] if mode == "NATIVE" else "QUATERNION")
                pose = bvh_import.pose_rotations(clip, rig, [i])[0]
                assert np.degrees(Q.angle_between(pose, keys.quaternions())).max() < TOLERANCE, name
            bpy.data.objects.remove(obj)


def test_spaced_joint_names_become_the_importers_bone_names(import_bvh, tmp_path):
    text = B.dumps(sample.walk(seconds=0.2))
    text = text.replace("JOINT LeftFoot", "JOINT Left Foot", 1).replace("JOINT RightHand", "JOINT Right  Hand", 1)
    path = tmp_path / "names.bvh"
    path.write_text(text)
    obj = import_bvh(path)
    assert bvh_import.import_rig(B.read(path)).names == [b.name for b in obj.data.bones]


@pytest.mark.cmu
@pytest.mark.parametrize("mode", ["NATIVE", "QUATERNION"])
def test_both_paths_agree_on_every_cmu_clip_with_injected_errors(import_bvh, cmu_dir, tmp_path, mode):
    """The 98 clips, with the paper's error load (the accuracy test's draw): the same intervals,
    bones and messages; refined rotations within 1e-4° beyond twice the Blender path's own
    rounding of that bone's keys (with QUATERNION keys that rounding is ~1e-5°)."""
    paths = sorted(cmu_dir.glob("*.bvh"))
    if not paths:
        pytest.skip(f"the CMU clips are not at {cmu_dir}")
    rng = np.random.default_rng(0)
    agreement = Agreement()
    for path in paths:
        twisted, _errors, columns = sample.with_twist_errors(B.read(path), rng)
        src = tmp_path / path.name
        B.write(src, twisted, columns)
        compare(import_bvh, src, mode, engine.RefineSettings(), agreement)
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        src.unlink()
    a = agreement
    print(
        f"\n{mode}: refined rotations within {a.rotation:.1e}° (Blender's own key rounding up to {a.rounding:.1e}°, "
        f"beyond twice that {a.excess:.1e}°); channel values within {a.channel:.1e}°, "
        f"{a.within} of {a.values} ({100 * a.within / a.values:.3f}%) within {TOLERANCE:g}°"
    )
    assert a.values > 0 and a.excess < TOLERANCE


def branches_differently(clip: B.BVH, chain: Chain) -> bool:
    """Whether Blender 4.2's importer gives the chain's child another rest frame (several children: bvh_import)."""
    return bpy.app.version < (4, 5, 0) and len(clip.children(clip.index(chain.child))) > 1


def test_the_experiments_geometry_is_blenders_for_every_default_chain(import_bvh, cmu_clip):
    """The experiment's rest geometry (the paper's grandchild vector included: the hand's Z axis)
    is what the Blender path reads from the armature Blender's importer made, chain by chain."""
    from twist_refiner import rig

    path = cmu_clip("05_13")
    obj = import_bvh(path)
    clip = B.read(path)
    skel = experiment.bvh_skeleton(clip)
    assert len(skel.order) == 14
    for chain in skel.order:
        if branches_differently(clip, chain):
            continue
        ours, blenders = skel.geometries[chain], rig.chain_geometry(obj.data, chain)
        assert np.abs(ours.grandchild_dir - blenders.grandchild_dir).max() < 1e-5, chain.label
        assert np.abs(ours.axis - blenders.axis).max() < 1e-5, chain.label
        assert np.degrees(Q.angle_between(ours.child_rest, blenders.child_rest)) < 1e-4, chain.label
        for a, b in zip(ours.middle_rest, blenders.middle_rest, strict=True):
            assert np.degrees(Q.angle_between(a, b)) < 1e-4, chain.label


PAPER = engine.RefineSettings(estimator="paper")
PAPER_CLIPS = 12
"""Clips of the paper-protocol comparison (sorted, from the first)."""


@pytest.mark.cmu
def test_the_experiment_and_both_paths_give_every_chain_the_same_paper_intervals(import_bvh, cmu_dir, tmp_path):
    """The paper's protocol (its injected errors, its parent-child chains pinned, its estimator),
    the T-pose frame Hahne's release adds left in: the experiment, Blender's importer with
    `refine_object` (float32 rest matrices), and the BVH path (float64) list the same intervals on
    every chain. Where a limb lies straight along the axis (that T-pose, a knee the file holds
    straight) Eq. 11's azimuth is rounding and the step cannot flag (engine.AZIMUTH_FLOOR); before,
    those steps' flags differed between the paths."""
    if bpy.app.version < (4, 5, 0):
        pytest.skip("Blender 4.2's importer gives a hand (several children) another rest frame (bvh_import)")
    paths = sorted(cmu_dir.glob("*.bvh"))[:PAPER_CLIPS]
    if not paths:
        pytest.skip(f"the CMU clips are not at {cmu_dir}")
    rng = np.random.default_rng(0)
    found = 0
    for path in paths:
        twisted, _errors, _columns = sample.with_twist_errors(B.read(path), rng)
        src = tmp_path / path.name
        B.write(src, twisted)
        skel = experiment.bvh_skeleton(twisted)
        _x, results = engine.refine_chains(skel.rotations, skel.chains, skel.geometries, fps=skel.fps, settings=PAPER)
        _chains, summary, _clip, _keyed = blender_path(import_bvh, src, "NATIVE", PAPER, skel.chains)
        direct = refine_bvh.refine_bvh(B.read(src), PAPER, chains=skel.chains)
        for chain in skel.chains:
            ours = [(iv.first + 1, iv.last + 1) for iv in results[chain].intervals]
            for layer in (summary, direct):
                got = [(iv.frame_start, iv.frame_end) for iv in layer.intervals.get(chain, [])]
                assert got == ours, (path.name, chain)
            found += len(ours)
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert found > 0


def test_the_batch_reads_bvh_without_blender_unless_asked_and_both_agree(cmu_clip, tmp_path):
    """`batch.py` as a user runs it: the default (no importer) and `--bvh-through-blender` give the
    same intervals and bones, and values within the Blender path's own key rounding."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    inputs = tmp_path / "in"
    inputs.mkdir()
    for seed, name in enumerate(("09_03", "02_01")):
        twisted, _errors, columns = sample.with_twist_errors(B.read(cmu_clip(name)), np.random.default_rng(seed))
        B.write(inputs / f"{name}.bvh", twisted, columns)
    repo = Path(__file__).resolve().parents[2]
    reports = {}
    for label, extra in (("direct", []), ("blender", ["--bvh-through-blender"])):
        report = tmp_path / f"{label}.json"
        result = subprocess.run(
            [
                sys.executable,
                "twist_refiner/batch.py",
                "--",
                str(inputs),
                "--output",
                str(tmp_path / label),
                "--report",
                str(report),
                *extra,
            ],
            cwd=repo,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert result.returncode == 0, result.stdout + result.stderr
        reports[label] = json.loads(report.read_text())
    assert reports["blender"]["settings"]["bvh_through_blender"] is True
    # Files through Blender's importer run under the default time limit, watched from outside;
    # the BVH path's reader cannot get stuck, and its run has none.
    assert reports["blender"]["settings"]["timeout"] == arguments.DEFAULT_TIMEOUT
    assert reports["direct"]["settings"]["timeout"] is None
    for direct, blender in zip(reports["direct"]["files"], reports["blender"]["files"], strict=True):
        assert [(iv["bone"], iv["first_frame"], iv["last_frame"]) for iv in direct["intervals"]] == [
            (iv["bone"], iv["first_frame"], iv["last_frame"]) for iv in blender["intervals"]
        ]
        assert direct["armatures"][0]["bones_changed"] == blender["armatures"][0]["bones_changed"]
        assert direct["seconds"]["import"] < blender["seconds"]["import"]
        a, b = B.read(direct["output"]), B.read(blender["output"])
        assert np.abs(a.motion - b.motion).max() < 2e-3


def _other_threads_cpu() -> int:
    """Clock ticks used so far by this process's threads other than the main one (Linux)."""
    total = 0
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        if int(task.name) != os.getpid():
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime
    return total


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc to read per-thread CPU")
def test_the_bvh_path_keeps_to_one_core_in_blenders_python():
    """With the numpy Blender 4.5 and 5.0 pin, a matrix-vector product goes to OpenBLAS, whose
    second thread spins after each call: every process of a --jobs N run (or of a dataset
    pipeline's own pool) would take two cores from the others."""
    twisted, _errors, columns = sample.with_twist_errors(sample.walk(seconds=30.0), np.random.default_rng(0))
    clip = B.parse(B.dumps(twisted, columns))
    refine_bvh.refine_bvh(clip, name="warm-up")
    before = _other_threads_cpu()
    for _ in range(3):
        refine_bvh.refine_bvh(clip, name="walk")
    assert _other_threads_cpu() - before <= 2  # ticks of 10 ms: none but a stray one


@pytest.mark.parametrize("mode", ["NATIVE", "QUATERNION"])
def test_a_rig_with_in_line_twist_bones_refines_alike_through_blenders_importer(import_bvh, cmu_clip, tmp_path, mode):
    """A Daz-like split of a CMU clip (`sample.split_twist_joints`) with roll errors on the twist
    bones across the elbow and knee, and one of the real 05_13 with its elbow flip: Blender's
    importer and the BVH path give the same chains (read with the bones above their parents),
    intervals and refined rotations."""
    from tests.core.helpers import daz_hinge_errors

    _cmu, _daz, twisted, errors = daz_hinge_errors(cmu_clip("02_01"))
    real = B.parse(B.dumps(sample.split_twist_joints(B.read(cmu_clip("05_13")))))
    agreement = Agreement()
    for name, clip in (("daz_errors.bvh", twisted), ("daz_05_13.bvh", real)):
        src = tmp_path / name
        B.write(src, clip)
        compare(import_bvh, src, mode, engine.RefineSettings(), agreement)
        chains, summary, _clip, _keyed = blender_path(import_bvh, src, mode, engine.RefineSettings())
        assert any(c.above == ("lShldrBend",) and c.middle for c in chains)
        if clip is twisted:
            rows = [(iv.bone, iv.child, iv.frame_start - 1) for ivs in summary.intervals.values() for iv in ivs]
            assert all((e.chain.parent, e.chain.child, e.first) in rows for e in errors)
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert agreement.values > 0 and agreement.excess < TOLERANCE
