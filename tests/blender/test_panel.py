# SPDX-License-Identifier: GPL-3.0-or-later
"""The Twist sidebar panels: registered in three editors, and their draw() runs on real layouts.

Blender as a module has a window, a screen and areas but never draws regions, so a panel's
draw() only runs through a popup: `wm.call_panel` builds the editor's real panel with a real
UILayout and calls its draw(). Finishing the popup then crashes headless Blender (no GPU,
no icons), so that part runs in a child process, which prints what was drawn and leaves with
os._exit(0) from inside the draw, before the popup is finished. Inside that one real draw
call every panel of the editor is drawn for each state (armature with results, without
results, a rig with no chains and no action, a mesh, nothing active) under
`context.temp_override`, into the same real layout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import traceback
from pathlib import Path

import bpy
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
EDITORS = {"VIEW_3D": "VIEW3D", "GRAPH_EDITOR": "GRAPH", "DOPESHEET_EDITOR": "DOPESHEET"}
SUFFIXES = ("", "_settings", "_chains", "_results")
STATES = ("results", "no_results", "no_chains", "mesh", "nothing")


def test_panels_register_in_the_three_editors(addon) -> None:
    for space, prefix in EDITORS.items():
        parent = f"{prefix}_PT_twist_refiner"
        for suffix in SUFFIXES:
            cls = bpy.types.Panel.bl_rna_get_subclass_py(parent + suffix)
            assert cls is not None and cls.is_registered, parent + suffix
            assert (cls.bl_space_type, cls.bl_region_type, cls.bl_category) == (space, "UI", "Twist")
            assert getattr(cls, "bl_parent_id", "") == (parent if suffix else "")
    assert bpy.types.UIList.bl_rna_get_subclass_py("TWIST_UL_intervals") is not None
    assert bpy.types.UIList.bl_rna_get_subclass_py("TWIST_UL_chains") is not None


def test_threshold_hint_and_blocking_reasons(clean_file) -> None:
    from twist_refiner import checks, panels

    scene = clean_file
    scene.render.fps, scene.render.fps_base = 120, 1.0
    scene.twist_refiner.threshold = 120.0
    assert panels.threshold_hint(scene) == "= 1° per frame at 120 fps"
    scene.render.fps = 30
    assert panels.threshold_hint(scene) == "= 4° per frame at 30 fps"
    scene.twist_refiner.max_interval = 2.0
    assert panels.interval_hint(scene) == "= 60 frames at 30 fps"
    assert checks.run_problem(bpy.context) == "Select an armature"
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    scene.collection.objects.link(arm)
    with bpy.context.temp_override(active_object=arm, object=arm):
        assert checks.run_problem(bpy.context) == '"Rig" has no animation data or no action assigned'
        arm.animation_data_create().action = bpy.data.actions.new("Act")
        assert checks.run_problem(bpy.context).startswith("No joint chains")


@pytest.fixture
def preferences(clean_file):
    """The add-on's preferences, as when it is enabled through Blender's add-on system."""
    addons = bpy.context.preferences.addons
    entry = addons.new()
    entry.module = "twist_refiner"
    yield entry.preferences
    addons.remove(addons["twist_refiner"])


def test_new_scenes_take_the_preferences_defaults(preferences, tmp_path) -> None:
    from twist_refiner import preferences as prefs_module

    assert type(preferences).__name__ == "TwistRefinerPreferences"
    preferences.threshold, preferences.estimator = 90.0, "PAPER"
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)  # runs load_post
    settings = bpy.context.scene.twist_refiner
    assert (settings.threshold, settings.estimator) == (90.0, "PAPER")

    new_scene = bpy.data.scenes.new("Second")
    prefs_module.apply_defaults(new_scene)
    assert new_scene.twist_refiner.threshold == 90.0
    # A value the user set (even the built-in default) is never overwritten.
    new_scene.twist_refiner.threshold = 120.0
    preferences.threshold = 60.0
    path = str(tmp_path / "prefs.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.data.scenes["Second"].twist_refiner.threshold == 120.0
    assert bpy.data.scenes["Second"].twist_refiner.estimator == "PAPER"


@pytest.mark.cmu
def test_the_operator_gives_a_new_scene_the_preferences_defaults(preferences, import_bvh, cmu_clip) -> None:
    preferences.threshold, preferences.estimator = 90.0, "PAPER"
    obj = import_bvh(cmu_clip("09_03"), frames=(2, 60))
    scene = bpy.data.scenes.new("Added later")  # after load_post: its settings were never set
    scene.collection.objects.link(obj)
    with bpy.context.temp_override(scene=scene, object=obj, active_object=obj, selected_objects=[obj]):
        assert bpy.ops.anim.refine_twist(detect_only=True) == {"FINISHED"}
    results = obj.animation_data.action.twist_refiner_results
    assert (results.threshold, results.estimator) == (90.0, "paper")
    assert (scene.twist_refiner.threshold, scene.twist_refiner.estimator) == (90.0, "PAPER")


def _run_child(space: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.run(
        [sys.executable, __file__, space], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("PANEL-REPORT ")]
    assert proc.returncode == 0 and lines, (
        f"rc={proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    )
    return json.loads(lines[-1][len("PANEL-REPORT ") :])


@pytest.mark.parametrize("space", list(EDITORS))
def test_every_panel_draws_in_every_state(space: str) -> None:
    report = _run_child(space)
    prefix = EDITORS[space]
    drawn = report["drawn"]
    errors = {k: v for k, v in drawn.items() if v not in ("drawn", "hidden")}
    assert not errors, "\n".join(f"{k}:\n{v}" for k, v in errors.items())
    assert report["space"] == space and report["panel"] == f"{prefix}_PT_twist_refiner"
    for state in STATES:
        for suffix in ("", "_settings"):
            assert drawn[f"{state}:{prefix}_PT_twist_refiner{suffix}"] == "drawn"
        armature = state in ("results", "no_results", "no_chains")
        for suffix in ("_chains", "_results"):
            assert drawn[f"{state}:{prefix}_PT_twist_refiner{suffix}"] == ("drawn" if armature else "hidden")
    # The UILists really drew their rows: 3 stored intervals, and the stored chain list.
    assert report["interval_rows"] == 3 and report["chain_rows"] > 0
    # filter_items sorted the intervals by first frame (they were stored out of order).
    assert report["interval_order"] == [2, 0, 1]


# ---- child process ---------------------------------------------------------------------


def _child(space: str) -> None:
    import tempfile

    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="twist_refiner_panel_")
    import bpy

    import twist_refiner
    from tests.blender.helpers import build_armature
    from tests.core.helpers import CMU, FAMILIES, humanoid_bones
    from twist_refiner import panels, results, rig_chains

    counts = {"interval_rows": 0, "chain_rows": 0, "interval_order": None}

    def count_rows(cls, key: str) -> None:
        original = cls.draw_item

        def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
            counts[key] += 1
            original(self, context, layout, data, item, icon, active_data, active_propname, index, flt_flag)

        cls.draw_item = draw_item  # Blender checks the argument count, so no *args

    original_filter = panels.TWIST_UL_intervals.filter_items

    def filter_items(self, context, data, propname):
        out = original_filter(self, context, data, propname)
        counts["interval_order"] = list(out[1])
        return out

    panels.TWIST_UL_intervals.filter_items = filter_items
    count_rows(panels.TWIST_UL_intervals, "interval_rows")
    count_rows(panels.TWIST_UL_chains, "chain_rows")
    twist_refiner.register()  # after wrapping: Blender binds a UIList's methods when it registers
    scene = bpy.context.scene

    rig = build_armature("WithResults", humanoid_bones(CMU))
    rig.animation_data_create().action = bpy.data.actions.new("Walk")
    rig.pose.bones["LeftArm"].rotation_mode = "QUATERNION"
    rig.pose.bones["LeftArm"].keyframe_insert("rotation_quaternion", frame=1)
    action = rig.animation_data.action
    results.store(
        action,
        [
            results.FrameInterval("LeftArm", "LeftForeArm", f, f + 5, p, c, False)
            for f, p, c in ((10, 40.0, 0.9), (20, -90.0, 0.5), (30, 12.0, 0.99))
        ],
        summary="Found 3 intervals on 1 bone, largest 90°, 0.01 s; nothing was changed",
        estimator="kinematic",
        threshold=120.0,
        detect_only=True,
    )
    for item, frame in zip(action.twist_refiner_results.intervals, (50, 10, 20), strict=True):
        item.frame_start, item.frame_end = frame, frame + 5
    action.twist_refiner_results.intervals[1].state = "ACCEPTED"

    bare = build_armature("NoResults", humanoid_bones(FAMILIES["unreal"]))
    bare.animation_data_create().action = bpy.data.actions.new("Idle")
    rig_chains.fill(bare.data, rig_chains.detect(bare.data).chains)
    bare.data.twist_refiner_chains.chains[0].child = "missing_bone"

    tentacle = build_armature(
        "Tentacle", [(f"T{i}", f"T{i - 1}" if i else None, (0, 0, 0.3 * i), (0, 0, 0.3 * i + 0.3)) for i in range(6)]
    )
    mesh = bpy.data.objects.new("Mesh", bpy.data.meshes.new("Mesh"))
    scene.collection.objects.link(mesh)
    states = {"results": rig, "no_results": bare, "no_chains": tentacle, "mesh": mesh, "nothing": None}
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.objects.active = rig

    window = bpy.context.window_manager.windows[0]
    area = next((a for a in window.screen.areas if a.type == space), window.screen.areas[1])
    area.type = space
    region = next(r for r in area.regions if r.type == "UI")
    classes = [c for c in panels.panel_classes if c.bl_space_type == space]
    main = classes[0]
    originals = {c: c.draw for c in classes}
    drawn: dict[str, str] = {}

    def matrix_draw(self, context):
        for state, obj in states.items():
            with bpy.context.temp_override(active_object=obj, object=obj):
                for cls in classes:
                    key = f"{state}:{cls.__name__}"
                    try:
                        if hasattr(cls, "poll") and not cls.poll(bpy.context):
                            drawn[key] = "hidden"
                            continue
                        originals[cls](self, bpy.context)
                        drawn[key] = "drawn"
                    except Exception:
                        drawn[key] = traceback.format_exc()
        report = {"space": space, "panel": main.__name__, "drawn": drawn, **counts}
        print("PANEL-REPORT " + json.dumps(report), flush=True)
        os._exit(0)

    main.draw = matrix_draw
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.wm.call_panel(name=main.bl_idname, keep_open=False)
    print("call_panel returned without drawing", flush=True)
    os._exit(3)


if __name__ == "__main__":
    _child(sys.argv[1])
