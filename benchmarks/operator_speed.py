# SPDX-License-Identifier: GPL-3.0-or-later
"""Speed of anim.refine_twist against a bare bulk read, write and update() of the same curves.

A 31-bone CMU skeleton is keyed on every frame for 10,000 frames (smooth synthetic motion,
clean or with injected twist errors at three loads), in an Euler (ZYX, as the BVH importer
makes it) and a quaternion variant. Each repetition restores the twisted keys, then times side by side:

- bare: foreach_get('co') of every rotation F-curve of the chain bones, foreach_set of the
  same arrays, and update() of those curves;
- operator: bpy.ops.anim.refine_twist() on the armature, with its automatic chains.

Run from the repository root with a bpy venv:
    .venvs/bpy45/bin/python benchmarks/operator_speed.py [--frames 10000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CLIP = REPO.parent / "shared" / "data" / "cmu" / "09_03.bvh"
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="twist_refiner_bench_"))
sys.path.insert(0, str(REPO))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import twist_refiner  # noqa: E402
from twist_refiner import action_data, anim_io, refine, rig, rig_chains  # noqa: E402
from twist_refiner.core import engine, synthetic  # noqa: E402
from twist_refiner.core import quaternion as Q  # noqa: E402

LOADS = {
    "none": None,
    "paper": {"targets": 2, "intervals": (2, 5)},
    "heavy": {"targets": 4, "intervals": (20, 40)},
    "max": {"targets": 6, "intervals": (20, 40)},
}
"""Injected errors: none (a clean take), the paper's protocol (2 joints, 2-5 intervals
each), heavy (4 joints, 20-40 intervals each: 8 of the 14 chain bones rewritten) and max
(6 joints, as many as can be picked with no two in one chain: 12 of 14 rewritten)."""


def build(rotate_mode: str, frames: int, rng: np.random.Generator, load: str) -> bpy.types.Object:
    """The CMU skeleton with every bone's rotation keyed on `frames` frames, LINEAR."""
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(CLIP), rotate_mode=rotate_mode, update_scene_fps=True)
    obj = bpy.context.active_object
    fps = refine.scene_fps(bpy.context.scene)
    x = np.arange(1, frames + 1, dtype=np.float32)
    rotations = {}
    for pb in obj.pose.bones:
        axes = np.eye(3)
        q = Q.identity((frames,))
        for axis in axes:
            q = Q.multiply(Q.from_axis_angle(axis, synthetic.smooth_noise(frames, fps, rng, 40.0)), q)
        rotations[pb.name] = q
    chains = direct_chains(obj)
    geometries = rig.chain_geometries(obj.data, chains)
    if LOADS[load] is not None:
        rotations, _errors = synthetic.inject_level_shifts(rotations, chains, geometries, rng, **LOADS[load])
    channels = anim_io.channels_for(obj)
    for pb in obj.pose.bones:
        prop, n = action_data.rotation_path(pb.rotation_mode)
        q = Q.make_continuous(rotations[pb.name])
        values = q if n == 4 else np.unwrap(Q.to_euler(q, pb.rotation_mode), axis=0)
        for i in range(n):
            fc = channels.find(pb.path_from_id(prop), i)
            kp = fc.keyframe_points
            kp.clear()
            kp.add(frames)
            kp.foreach_set("co", np.stack((x, values[:, i].astype(np.float32)), axis=1).ravel())
            kp.foreach_set("interpolation", np.full(frames, 1, np.int32))  # LINEAR
            fc.update()
    for fc in channels.fcurves:  # location curves: keep them on the same frame span
        if len(fc.keyframe_points) != frames:
            kp = fc.keyframe_points
            value = kp[0].co.y
            kp.clear()
            kp.add(frames)
            kp.foreach_set("co", np.stack((x, np.full(frames, value, np.float32)), axis=1).ravel())
            fc.update()
    return obj


def direct_chains(obj: bpy.types.Object) -> list:
    """The automatic parent-child chains: every bone here twists on all three axes, so the operator
    keeps each limb direct, and the loads inject through the chains it refines."""
    return [c for c in rig_chains.chains_for_object(obj) if not c.middle]


def chain_curves(obj: bpy.types.Object) -> list[bpy.types.FCurve]:
    channels = anim_io.channels_for(obj)
    bones = dict.fromkeys(n for c in direct_chains(obj) for n in (c.parent, c.child))
    out = []
    for name in bones:
        pb = obj.pose.bones[name]
        prop, n = action_data.rotation_path(pb.rotation_mode)
        out += [channels.find(pb.path_from_id(prop), i) for i in range(n)]
    return out


def save_keys(curves) -> list[np.ndarray]:
    out = []
    for fc in curves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out.append(co)
    return out


def restore_keys(curves, saved) -> None:
    for fc, co in zip(curves, saved, strict=True):
        fc.keyframe_points.foreach_set("co", co)
        fc.update()


def bare(curves) -> float:
    t0 = time.perf_counter()
    buffers = []
    for fc in curves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        buffers.append(co)
    for fc, co in zip(curves, buffers, strict=True):
        fc.keyframe_points.foreach_set("co", co)
    for fc in curves:
        fc.update()
    return time.perf_counter() - t0


def engine_only(obj) -> float:
    """The engine's share: refine_chains on the chain rotations, nothing read or written."""
    chains = rig_chains.chains_for_object(obj)
    channels = anim_io.channels_for(obj)
    rotations = {
        n: action_data.read_bone(channels, obj.pose.bones[n], None).quaternions()
        for n in dict.fromkeys(n for c in chains for n in (c.parent, c.child))
    }
    geometries = rig.chain_geometries(obj.data, chains)
    fps = refine.scene_fps(bpy.context.scene)
    t0 = time.perf_counter()
    engine.refine_chains(rotations, chains, geometries, fps=fps, settings=engine.RefineSettings())
    return time.perf_counter() - t0


def operator(obj) -> tuple[float, str]:
    # bpy.ops first evaluates changes still pending from before the call (here: the keys
    # this script just restored), which a user clicking the button has long had evaluated.
    bpy.context.view_layer.update()
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        t0 = time.perf_counter()
        result = bpy.ops.anim.refine_twist()
        seconds = time.perf_counter() - t0
    assert result == {"FINISHED"}, result
    return seconds, anim_io.assigned_action(obj)[0].twist_refiner_results.summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:])
    twist_refiner.register()
    try:
        print(f"Blender {bpy.app.version_string}, {args.frames} frames, 31 bones, {args.repeat} repetitions (median)")
        print(
            f"{'variant':<11} {'errors':<6} {'curves':>6} {'keys':>8} {'bare s':>8} {'operator s':>10} "
            f"{'ratio':>6} {'engine s':>8}  summary"
        )
        for (variant, mode), load in itertools.product((("Euler ZYX", "NATIVE"), ("Quaternion", "QUATERNION")), LOADS):
            obj = build(mode, args.frames, np.random.default_rng(1), load)
            curves = chain_curves(obj)
            saved = save_keys(curves)
            bare_t, op_t, engine_t = [], [], []
            summary = ""
            for _ in range(args.repeat):
                restore_keys(curves, saved)
                bare_t.append(bare(curves))
                restore_keys(curves, saved)
                engine_t.append(engine_only(obj))
                seconds, summary = operator(obj)
                op_t.append(seconds)
                curves = chain_curves(obj)
            b, o, e = (statistics.median(t) for t in (bare_t, op_t, engine_t))
            keys = sum(len(c) for c in saved) // 2
            print(
                f"{variant:<11} {load:<6} {len(curves):>6} {keys:>8} {b:>8.3f} {o:>10.3f} "
                f"{o / b:>6.2f} {e:>8.3f}  {summary}"
            )
    finally:
        twist_refiner.unregister()


if __name__ == "__main__":
    main()
