# SPDX-License-Identifier: GPL-3.0-or-later
"""The animator's workflow of issue 15 in Blender's full UI under Xvfb, with real key presses and
clicks (xdotool), on each real binary, the extension installed from its zip:

find Detect Twist Errors with F3 menu search; import a 120 fps BVH with the importer's defaults
(the scene stays at 24 fps) and be told what to do about the frame rate; the entries in the
Graph Editor's Channel menu; detect, pick an interval and see its twist plot and the shaded
frames; blend one interval, ignore another, refine; the redo panel; save, reopen and compare
with the original take (A/B); export the results.

Set-up that is not the point of a step (importing the file, setting the frame rate the advice
names, a slider value, saving and reopening, the export's path) goes through `call`; every
step under test is a real event. Screenshots of each step go to the artifacts folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.realblender.binaries import Blender, blenders, require
from tests.realblender.window import CURVES, WindowSession, installed_window
from twist_refiner.core import bvh as B
from twist_refiner.core import bvh_import, engine
from twist_refiner.core.chains import Chain

CLIP = "02_01"  # 344 frames of walking at 120 fps
LONG = (Chain("LeftArm", "LeftForeArm"), 100, 173, 95.0)  # 0.6 s at 120 fps, 3.1 s read at 24 fps
BLENDED = (Chain("RightArm", "RightForeArm"), 40, 55, 60.0)
IGNORED = (Chain("RightUpLeg", "RightLeg"), 220, 235, -70.0)
"""(chain, first and last Blender frame, degrees) of the twist errors put into the clip."""

PARENT_AFTER = np.array([255, 140, 51])  # overlay.LINE_COLORS["parent_after"] as 8-bit RGB

SETUP = """
import bpy
with override("VIEW_3D"):
    bpy.ops.import_anim.bvh(filepath=PATH)  # the importer's defaults: Update Scene FPS off
ob = bpy.context.view_layer.objects.active
areas = [a.type for a in window().screen.areas]
set_area_type(areas.index("OUTLINER"), "INFO")
timeline = area_of("DOPESHEET_EDITOR")
timeline.spaces.active.ui_mode = "DOPESHEET"
bpy.ops.ed.undo_push(message="Import clip")
result = {"fps": bpy.context.scene.render.fps, "object": ob.name, "action": ob.animation_data.action.name}
"""

RESULTS = """
import bpy
ob = bpy.data.objects[NAME]
res = ob.animation_data.action.twist_refiner_results
result = {"advice": res.advice, "summary": res.summary, "active_index": res.active_index,
          "action": ob.animation_data.action.name,
          "intervals": [{"bone": iv.bone, "frame_start": iv.frame_start, "frame_end": iv.frame_end,
                         "status": iv.status, "state": iv.state, "strength": iv.strength, "applied": iv.applied}
                        for iv in res.intervals]}
"""

# The largest twist (degrees) of each error's parent against the clean clip over its frames.
ERRORS = (
    CURVES
    + """
import numpy as np
from mathutils import Euler
ob = bpy.data.objects[NAME]
clean = CLEAN
result = {}
for bone, first, last in SPANS:
    pb = ob.pose.bones[bone]
    fcs = [fc for fc in curves(ob) if fc.data_path == pb.path_from_id("rotation_euler")]
    worst = 0.0
    for frame in range(first, last + 1):
        e = Euler([fc.evaluate(frame) for fc in sorted(fcs, key=lambda f: f.array_index)], pb.rotation_mode)
        c = Euler(clean[bone][frame - 1], pb.rotation_mode)
        worst = max(worst, np.degrees(e.to_quaternion().rotation_difference(c.to_quaternion()).angle))
    result[bone] = worst
"""
)

VIEW_X = """
import bpy
with override("GRAPH_EDITOR"):
    region = bpy.context.region
    result = [region.view2d.view_to_region(f, 0, clip=False)[0] for f in FRAMES]
"""


def _inject(clip: B.BVH, chain: Chain, first: int, last: int, degrees: float) -> list[int]:
    """Twist the parent over Blender frames first..last (BVH frame = Blender frame - 1), the child
    counter-rotated; returns the motion columns that changed."""
    geometry = bvh_import.joint_geometry(clip, chain)
    p, c = clip.index(chain.parent), clip.index(chain.child)
    offset = np.zeros(clip.frame_count)
    offset[first - 1 : last] = np.radians(degrees)
    parent, child = engine.add_twist(clip.local_rotations(p), clip.local_rotations(c), geometry, offset)
    clip.set_local_rotations(p, parent)
    clip.set_local_rotations(c, child)
    return clip.rotation_columns(p) + clip.rotation_columns(c)


def _clean_eulers(path: Path, session: WindowSession) -> dict:
    """The clean clip's Euler keys per bone, read by Blender's own importer."""
    code = f"""
import bpy
before = set(bpy.data.objects)
with override("VIEW_3D"):
    bpy.ops.import_anim.bvh(filepath={str(path)!r})
ob = next(o for o in bpy.data.objects if o not in before)
result = {{}}
for name in {[c.parent for c, *_ in (LONG, BLENDED, IGNORED)]!r}:
    pb = ob.pose.bones[name]
    path = pb.path_from_id("rotation_euler")
    ad = ob.animation_data
    if bpy.app.version < (4, 4, 0):
        fcs = ad.action.fcurves
    else:
        from bpy_extras import anim_utils
        fcs = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves
    cols = sorted((fc for fc in fcs if fc.data_path == path), key=lambda f: f.array_index)
    result[name] = [[kp.co[1] for kp in fc.keyframe_points] for fc in cols]
action = ob.animation_data.action
bpy.data.objects.remove(ob)
bpy.data.actions.remove(action)
"""
    cols = session.call(code)
    return {name: np.array(values).T.tolist() for name, values in cols.items()}


def read_ppm(path: Path) -> np.ndarray:
    """(height, width, 3) uint8 pixels of a binary PPM (P6, maxval 255)."""
    data = path.read_bytes()
    fields, pos = [], 0
    while len(fields) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos)
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    width, height = int(fields[1]), int(fields[2])
    return np.frombuffer(data, np.uint8, width * height * 3, pos + 1).reshape(height, width, 3)


def pixels(s: WindowSession, shot: Path) -> np.ndarray:
    ppm = shot.with_suffix(".ppm")
    s.sh(f"pngtopnm '{shot}' > '{ppm}'")
    return read_ppm(ppm)


def region_pixels(s: WindowSession, image: np.ndarray, region: dict) -> np.ndarray:
    """The part of a screenshot a region covers, top row first."""
    top = s.to_screen(region["x"], region["y"] + region["height"] - 1)
    return image[top.y : top.y + region["height"], top.x : top.x + region["width"]]


def results(s: WindowSession, name: str) -> dict:
    return s.call(f"NAME = {name!r}\n" + RESULTS)


def assert_no_python_errors(s: WindowSession, step: str) -> None:
    errors = s.python_errors()
    assert not errors, f"Python errors printed by Blender up to '{step}':\n" + "\n".join(errors)


def index_of(found: dict, bone: str) -> int:
    return next(i for i, iv in enumerate(found["intervals"]) if iv["bone"] == bone)


def open_menu_search(s: WindowSession) -> None:
    """Open menu search with its key, F3, over the 3D Viewport."""
    s.move(s.region_center("VIEW_3D", "WINDOW"))
    s.settle(0.5)
    s.key("F3", settle=2.5)  # the first search builds its index


def assert_f9_opens_a_panel(s: WindowSession) -> None:
    """F9 over the Graph Editor shows the last operator's redo panel: a block of changed pixels
    there, mostly filled and at least as large as its rows of settings (nothing else moves)."""
    graph = s.region("GRAPH_EDITOR", "WINDOW")
    s.move(s.region_center("GRAPH_EDITOR", "WINDOW"))
    s.settle(0.5)
    before = region_pixels(s, pixels(s, s.screenshot("before_f9")), graph)
    s.key("F9", settle=0.8)
    after = region_pixels(s, pixels(s, s.screenshot("redo_panel")), graph)
    rows, cols = np.nonzero(np.abs(after.astype(int) - before.astype(int)).max(axis=-1) > 8)
    assert rows.size, "F9 changed nothing in the Graph Editor"
    height, width = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
    filled = rows.size / (height * width)
    assert height > 120 and width > 200 and filled > 0.5, f"F9 showed no redo panel: {width}x{height}, {filled:.0%}"


def scroll(s: WindowSession, space: str, clicks: int, down: bool = True) -> None:
    """Turn the mouse wheel over an editor's sidebar."""
    s.move(s.region_center(space, "UI"))
    s.xdotool("click", "--repeat", clicks, "--delay", 30, 5 if down else 4)
    s.settle(0.3)


def find_in_menu(s: WindowSession, at, command: str, down: bool, step: int = 10):
    """Hover from `at` down (or up, for a menu that opened above the mouse) to the screen's edge
    beside the menu's items and return where the item running `command` is. (Going far outside
    an open menu the other way would close it.)"""
    seen = []
    ys = range(at.y - 30, s.size[1] - 5, step) if down else range(at.y + 30, 5, -step)
    for y in ys:
        point = type(at)(at.x + 40, y)
        found = s.button_at(point)
        if command in found:
            return point
        if found and found not in seen:
            seen.append(found)
    raise AssertionError(f"no '{command}' in the menu; saw {seen}")


@pytest.fixture(scope="module", params=blenders(), ids=lambda b: b.label)
def session(request, tmp_path_factory, artifacts: Path, cmu_dir: Path):
    """One windowed Blender per binary, the zip installed, the 120 fps clip imported at 24 fps."""
    blender: Blender = require(request.param)
    work = tmp_path_factory.mktemp("workflow")
    with installed_window(blender, work, artifacts, "workflow", cmu_dir / f"{CLIP}.bvh") as s:
        clip = B.read(cmu_dir / f"{CLIP}.bvh")
        columns = [col for spec in (LONG, BLENDED, IGNORED) for col in _inject(clip, *spec)]
        B.write(work / "capture_120fps.bvh", clip, columns)
        s.work = work
        s.clean = _clean_eulers(cmu_dir / f"{CLIP}.bvh", s)
        s.setup = s.call(f"PATH = {str(work / 'capture_120fps.bvh')!r}\n" + SETUP)
        yield s


def errors(s: WindowSession, name: str) -> dict[str, float]:
    spans = [(c.parent, first, last) for c, first, last, _deg in (LONG, BLENDED, IGNORED)]
    return s.call(f"NAME = {name!r}\nCLEAN = {s.clean!r}\nSPANS = {spans!r}\n" + ERRORS)


def test_the_done_when_scenario(session: WindowSession) -> None:
    s = session
    name = s.setup["object"]
    assert s.setup["fps"] == 24, "the importer's defaults should leave the scene at 24 fps"
    before = errors(s, name)
    assert min(before.values()) > 50.0, before

    # 1. F3 menu search finds the tool, and running it from there tells what to do about the frame rate.
    open_menu_search(s)
    s.screenshot("f3_search_open")
    s.xdotool("type", "--delay", "80", "detect twist")
    s.settle(0.8)
    s.screenshot("f3_search_detect_twist")
    s.key("Return", settle=1.5)
    found = results(s, name)
    assert found["intervals"], "Detect Twist Errors from F3 flagged nothing"
    long_rows = [iv for iv in found["intervals"] if iv["bone"] == LONG[0].parent]
    assert long_rows and all(iv["status"] == "TOO_LONG" for iv in long_rows), found["intervals"]
    assert "Update Scene FPS off" in found["advice"] and "120" in found["advice"], found["advice"]
    report = s.call("result = reports()")
    assert any("Longest Interval" in line for line in report), report
    assert_no_python_errors(s, "F3 Detect")

    # 2. The Twist tab in the Graph Editor shows the advice; the user sets the capture rate.
    s.call("set_area_type([a.type for a in window().screen.areas].index('VIEW_3D'), 'GRAPH_EDITOR')")
    s.key("Home", at=s.region_center("GRAPH_EDITOR", "WINDOW"))
    s.open_sidebar("GRAPH_EDITOR")
    s.open_tab("GRAPH_EDITOR", "Twist")
    shot = s.screenshot("advice_in_the_panel")
    s.crop(shot, s.region("GRAPH_EDITOR", "UI"), s.artifacts / "panel_advice.png")
    s.call("import bpy\nbpy.context.scene.render.fps = 120")

    # 3. The entries in Graph Editor > Channel and Dope Sheet > Key, after Discontinuity (Euler) Filter.
    # The Graph Editor's menu opens below the mouse; the short Dope Sheet's opens above it.
    for space, menu, fy, down in (
        ("GRAPH_EDITOR", "GRAPH_MT_channel", 0.1, True),
        ("DOPESHEET_EDITOR", "DOPESHEET_MT_key", 0.5, False),
    ):
        at = s.region_point(s.region(space, "WINDOW"), 0.3, fy)
        s.move(at)
        s.settle(0.3)  # Blender has seen the mouse there: the menu opens by it
        s.call(f"import bpy\nwith override({space!r}):\n    bpy.ops.wm.call_menu(name={menu!r})")
        s.settle(0.5)
        s.screenshot(menu.lower())
        find_in_menu(s, at, "anim.detect_twist", down)
        s.key("Escape", settle=0.3)

    # 4. Detect from the panel at 120 fps: every error is correctable now.
    s.click(s.find_button("GRAPH_EDITOR", "anim.detect_twist(", fx=0.25), settle=1.5)
    found = results(s, name)
    assert found["advice"] == "", found["advice"]
    bones = {iv["bone"] for iv in found["intervals"] if iv["status"] == "TO_CORRECT"}
    assert {c.parent for c, *_ in (LONG, BLENDED, IGNORED)} <= bones, found["intervals"]

    # 5. Pick the interval to blend: its plot in the Graph Editor, the frames shaded.
    blended = index_of(found, BLENDED[0].parent)
    scroll(s, "GRAPH_EDITOR", 15)  # the list is below the Chains panel: scroll the sidebar down to it
    s.click(s.find_button("GRAPH_EDITOR", f"anim.twist_interval_select(index={blended})", fx=0.25), settle=1.0)
    shot = s.screenshot("plot_and_shading")
    picked = results(s, name)
    assert picked["active_index"] == blended
    graph = s.region("GRAPH_EDITOR", "WINDOW")
    image = region_pixels(s, pixels(s, shot), graph)
    plot = image[: int(0.5 * graph["height"]), int(0.5 * graph["width"]) :]  # the upper right quarter
    orange = np.all(np.abs(plot.astype(int) - PARENT_AFTER) < 40, axis=-1)
    assert orange.sum() > 50, f"no parent twist line in the plot ({orange.sum()} pixels)"
    iv = picked["intervals"][blended]
    frames = [0.5 * (iv["frame_start"] + iv["frame_end"]), iv["frame_start"] - 6]
    inside, outside = s.call(f"FRAMES = {frames!r}\n" + VIEW_X)
    below = image[int(0.6 * graph["height"]) : int(0.95 * graph["height"])]  # rows below the plot
    tint_in = np.median(below[:, int(inside)].astype(int), axis=0)
    tint_out = np.median(below[:, int(outside)].astype(int), axis=0)
    assert tint_in[0] - tint_in[2] > tint_out[0] - tint_out[2] + 10, (tint_in, tint_out)  # amber over the grey

    # 6. Blend one at half strength, ignore another with its ✗ button, refine.
    s.call(
        f"import bpy\nres = bpy.data.objects[{name!r}].animation_data.action.twist_refiner_results\n"
        f"res.intervals[{blended}].strength = 0.5"
    )
    ignored = index_of(picked, IGNORED[0].parent)
    s.screenshot("results_list")
    s.click(s.find_button("GRAPH_EDITOR", f"anim.twist_interval_review(index={ignored}, state='IGNORED')", fx=0.8))
    s.screenshot("ignored")
    scroll(s, "GRAPH_EDITOR", 15, down=False)
    s.click(s.find_button("GRAPH_EDITOR", "anim.refine_twist(", fx=0.6), settle=2.0)
    shot = s.screenshot("refined")
    s.crop(shot, s.region("GRAPH_EDITOR", "UI"), s.artifacts / "panel_refined.png")
    assert_no_python_errors(s, "Refine Twist")
    done = results(s, name)
    status = {iv["bone"]: iv["status"] for iv in done["intervals"]}
    assert status[LONG[0].parent] == "CORRECTED" and status[BLENDED[0].parent] == "BLENDED", status
    assert status[IGNORED[0].parent] == "IGNORED", status
    after = errors(s, name)
    assert after[LONG[0].parent] < 1.0
    assert 0.3 * BLENDED[3] < after[BLENDED[0].parent] < 0.7 * BLENDED[3]
    assert after[IGNORED[0].parent] == pytest.approx(before[IGNORED[0].parent], abs=1e-3)
    assert_f9_opens_a_panel(s)
    s.key("Escape", settle=0.3)

    # 7. Save, reopen, compare with the original take (A/B), and back.
    blend = s.work / "refined.blend"
    s.call(
        f"import bpy\nbpy.ops.wm.save_as_mainfile(filepath={str(blend)!r})\n"
        f"bpy.ops.wm.open_mainfile(filepath={str(blend)!r})"
    )
    s.settle(1.5)
    s.open_sidebar("GRAPH_EDITOR")
    s.open_tab("GRAPH_EDITOR", "Twist")
    s.click(s.find_button("GRAPH_EDITOR", "anim.twist_compare_original(", fx=0.25), settle=1.0)
    s.screenshot("original_take_playing")
    playing = s.call(f"import bpy\nresult = bpy.data.objects[{name!r}].animation_data.action.name")
    assert playing == s.setup["action"] + " [original]"
    original = errors(s, name)
    assert original == pytest.approx(before, abs=1e-3)
    s.click(s.find_button("GRAPH_EDITOR", "anim.twist_compare_original(", fx=0.25), settle=1.0)
    assert errors(s, name) == pytest.approx(after, abs=1e-3)

    # 8. Export the results (the file browser's path set by the call, the operator the panel's).
    out = s.work / "results.json"
    s.call(
        f"import bpy\nob = bpy.data.objects[{name!r}]\n"
        "with bpy.context.temp_override(object=ob, active_object=ob):\n"
        f"    bpy.ops.anim.twist_results_export(filepath={str(out)!r})"
    )
    exported = json.loads(out.read_text())
    statuses = {iv["bone"]: iv["status"] for iv in exported["files"][0]["intervals"]}
    assert statuses[BLENDED[0].parent] == "blended" and statuses[IGNORED[0].parent] == "ignored"
    assert_no_python_errors(s, "the whole scenario")
