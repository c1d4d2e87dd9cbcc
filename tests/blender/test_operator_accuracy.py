# SPDX-License-Identifier: GPL-3.0-or-later
"""The engine's accuracy goals, measured through anim.refine_twist on every CMU clip.

Each clip is imported with Blender's BVH importer (Euler as imported, and quaternion),
errors are injected into its action by the paper's protocol, the operator refines it as
a user would, and the keys read back are scored against the clean keys. Keys are read
and written here with foreach_get/foreach_set, independently of the add-on's key code.
"""

from __future__ import annotations

import bpy
import numpy as np
import pytest

from tests.blender.helpers import read_values, rotation_curves
from twist_refiner import rig, rig_chains
from twist_refiner.core import metrics, synthetic
from twist_refiner.core import quaternion as Q


def read(obj, name) -> np.ndarray:
    _frames, values = read_values(obj, name)
    mode = obj.pose.bones[name].rotation_mode
    return Q.normalize(values) if mode == "QUATERNION" else Q.from_euler(values, mode)


def write(obj, name, q) -> None:
    mode = obj.pose.bones[name].rotation_mode
    fcs = rotation_curves(obj, name)
    co = []
    for fc in fcs:
        a = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", a)
        co.append(a)
    old = np.stack([a[1::2] for a in co], axis=1).astype(float)
    values = Q.make_continuous(q) if mode == "QUATERNION" else Q.to_euler(q, mode, reference=old)
    for i, (fc, a) in enumerate(zip(fcs, co, strict=True)):
        a[1::2] = values[:, i]
        fc.keyframe_points.foreach_set("co", a)
        fc.update()


@pytest.mark.cmu
@pytest.mark.parametrize("rotate_mode", ["NATIVE", "QUATERNION"])
def test_accuracy_goals_hold_through_the_operator(rotate_mode, clean_file, cmu_dir):
    paths = sorted(cmu_dir.glob("*.bvh"))
    if not paths:
        pytest.skip(f"the CMU clips are not at {cmu_dir}")
    rng = np.random.default_rng(0)
    errors_stats, collateral = metrics.ErrorStats(), metrics.ChangeStats()
    for path in paths:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        assert bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode=rotate_mode, update_scene_fps=True) == {
            "FINISHED"
        }
        obj = bpy.context.active_object
        # The paper's protocol on the paper's parent-child chains, stored with the armature; the
        # default's chains across the hinge are scored by benchmarks/experiment.py ("all chains").
        chains = rig_chains.detect(obj.data).chains
        assert len(chains) == 10, path.name
        rig_chains.fill(obj.data, chains)
        geometries = rig.chain_geometries(obj.data, chains)
        bones = sorted({b for c in chains for b in (c.parent, c.child)})
        truth = {b: read(obj, b) for b in bones}
        corrupted, errors = synthetic.inject_level_shifts(truth, chains, geometries, rng)
        for b in {b for e in errors for b in (e.chain.parent, e.chain.child)}:
            write(obj, b, corrupted[b])
        with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
            assert bpy.ops.anim.refine_twist() == {"FINISHED"}
        refined = {b: read(obj, b) for b in bones}
        masks = synthetic.error_masks(errors, len(truth[bones[0]]))
        for err in errors:
            span = slice(err.first, err.last + 1)
            bone = err.chain.parent
            errors_stats.add(
                metrics.error_degrees(corrupted[bone][span], truth[bone][span]),
                metrics.error_degrees(refined[bone][span], truth[bone][span]),
            )
        for b in bones:
            untouched = ~masks.get(b, np.zeros(len(truth[b]), dtype=bool))
            collateral.add(metrics.error_degrees(refined[b], truth[b])[untouched])
    s = errors_stats.summary()
    print(f"\n{rotate_mode}: {s}\ncollateral: {collateral.summary()}")
    assert s["fsr"] >= 99.5 and s["mae_after"] <= 1.0 and s["rmse_after"] <= 5.0, s
    c = collateral.summary()
    assert c["p99"] <= 0.5 and c["max"] <= 5.0, c
