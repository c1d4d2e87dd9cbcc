# SPDX-License-Identifier: GPL-3.0-or-later
"""Build a test .blend in a process of its own: `python tests/blender/scenes.py KIND OUT.blend [SEED]`.

Some scenes (a Python driver) make Blender's module hang at exit once they were open, so they
are made in a separate process that loads the empty factory file before it ends. Kinds:
- driver: a walk with twist errors and a scripted Python driver on a custom property;
- shared: two armatures with different bone rolls sharing one action;
- shared_same: two identical armatures sharing one action;
- rotation_driver: a driver on a chain bone's rotation channel;
- limit_rotation: a Limit Rotation constraint on a chain bone.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import bpy
import numpy as np

from twist_refiner.core import bvh as B
from twist_refiner.core import sample


def imported_walk(out: Path, seed: int) -> bpy.types.Object:
    clean = sample.walk(seconds=2.0, seed=seed)
    twisted, _errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
    src = out.with_suffix(".source.bvh")
    B.write(src, twisted, columns)
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(src), rotate_mode="NATIVE", update_scene_fps=True)
    src.unlink()
    (arm,) = [o for o in bpy.data.objects if o not in before]
    return arm


def assign(obj: bpy.types.Object, action: bpy.types.Action) -> None:
    obj.animation_data_create()
    obj.animation_data.action = action
    if getattr(obj.animation_data, "action_slot", False) is None:  # 4.4+: the action's one slot
        obj.animation_data.action_slot = action.slots[0]


def build(kind: str, out: Path, seed: int) -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    arm = imported_walk(out, seed)
    if kind == "driver":
        arm["custom"] = 0.0
        driver = arm.driver_add('["custom"]').driver
        driver.type = "SCRIPTED"
        driver.expression = "__import__('math').sin(frame)"
    elif kind in ("shared", "shared_same"):
        second = imported_walk(out, seed)
        if kind == "shared":
            bpy.context.view_layer.objects.active = second
            bpy.ops.object.mode_set(mode="EDIT")
            for bone in second.data.edit_bones:
                bone.roll += math.radians(90.0)
            bpy.ops.object.mode_set(mode="OBJECT")
        spare = second.animation_data.action
        assign(second, arm.animation_data.action)
        bpy.data.actions.remove(spare)
    elif kind == "rotation_driver":
        driver = arm.pose.bones["LeftForeArm"].driver_add("rotation_euler", 1).driver
        driver.type = "AVERAGE"
        var = driver.variables.new()
        var.targets[0].id = arm
        var.targets[0].data_path = 'pose.bones["LeftArm"].rotation_euler[1]'
    elif kind == "limit_rotation":
        con = arm.pose.bones["LeftArm"].constraints.new("LIMIT_ROTATION")
        con.use_limit_x = con.use_limit_y = con.use_limit_z = True
    else:
        raise SystemExit(f"unknown kind {kind!r}")
    bpy.ops.wm.save_as_mainfile(filepath=str(out), copy=True)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)


if __name__ == "__main__":
    build(sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 0)
    sys.stdout.flush()
    os._exit(0)
