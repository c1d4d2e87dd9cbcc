# SPDX-License-Identifier: GPL-3.0-or-later
"""The Twist tab as an animator uses it, in Blender's full UI under Xvfb, with real mouse clicks
and key presses (xdotool): the extension installed from its zip, a CMU clip with twist errors
imported, the sidebar opened with N, the Twist tab clicked, Detect pressed, a result row picked,
Refine Twist pressed, Ctrl+Z pressed; in the 3D Viewport and then in the Graph Editor.

What is asserted is what the user sees or gets: no Python error printed while the panels drew,
the report in the Info editor, the keys after Refine (the clean motion back on the injected
frames) and after undo (exactly the keys before). Screenshots of every step go to the artifacts
folder printed at the end of the run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.realblender.binaries import Blender, blenders, require
from tests.realblender.window import CURVES, WindowSession, installed_window
from twist_refiner.core import bvh as B
from twist_refiner.core import sample

CLIP = "02_01"  # 344 frames of walking
ARMATURE, CLEAN = "Twisted", "Clean"

SETUP = """
import bpy
for name, path in ((CLEAN, CLEAN_PATH), (ARMATURE, TWISTED_PATH)):
    with override("VIEW_3D"):
        bpy.ops.import_anim.bvh(filepath=path, rotate_mode="QUATERNION", update_scene_fps=True,
                                update_scene_duration=True)
    bpy.context.view_layer.objects.active.name = name
bpy.ops.ed.undo_push(message="Import clips")
set_area_type([a.type for a in window().screen.areas].index("DOPESHEET_EDITOR"), "INFO")
result = None
"""

# Rotation keys of an armature's action, per curve: {"pose.bones[...].rotation_quaternion 0": [...]}.
KEYS = (
    CURVES
    + """
import numpy as np
result = {}
for fc in curves(bpy.data.objects[NAME]):
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float64)
    fc.keyframe_points.foreach_get("co", co)
    result[f"{fc.data_path} {fc.array_index}"] = co[1::2].tolist()
"""
)

RESULTS = """
import bpy
ob = bpy.data.objects[NAME]
res = ob.animation_data.action.twist_refiner_results
result = {"active_index": res.active_index, "frame": bpy.context.scene.frame_current,
          "active_bone": ob.data.bones.active.name if ob.data.bones.active else None,
          "intervals": [{"bone": iv.bone, "frame_start": iv.frame_start, "frame_end": iv.frame_end,
                         "applied": iv.applied, "status": iv.status, "state": iv.state} for iv in res.intervals]}
"""


def quaternions(keys: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """Bone name -> (frames, 4) quaternions from KEYS' curves."""
    out: dict[str, list] = {}
    for name, values in keys.items():
        path, index = name.rsplit(" ", 1)
        if path.endswith(".rotation_quaternion"):
            bone = path.split('"')[1]
            out.setdefault(bone, [None] * 4)[int(index)] = values
    return {bone: np.array(q).T for bone, q in out.items()}


def worst_angle(a: dict[str, np.ndarray], b: dict[str, np.ndarray], bones) -> float:
    """Largest rotation angle (°) between the two armatures' keys over `bones` and all frames."""
    worst = 0.0
    for bone in bones:
        dot = np.abs(np.sum(a[bone] * b[bone], axis=1)) / (
            np.linalg.norm(a[bone], axis=1) * np.linalg.norm(b[bone], axis=1)
        )
        worst = max(worst, float(np.degrees(2 * np.arccos(np.clip(dot, 0, 1))).max()))
    return worst


@pytest.fixture(scope="module", params=blenders(), ids=lambda b: b.label)
def session(request, tmp_path_factory, artifacts: Path, cmu_dir: Path):
    """One windowed Blender per binary, the zip installed, the two clips imported."""
    blender: Blender = require(request.param)
    work = tmp_path_factory.mktemp("window")
    with installed_window(blender, work, artifacts, "blender", cmu_dir / f"{CLIP}.bvh") as s:
        clean = B.read(cmu_dir / f"{CLIP}.bvh")
        twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(4))
        B.write(work / "clean.bvh", clean)
        B.write(work / "twisted.bvh", twisted, columns)
        s.call(
            f"CLEAN, ARMATURE = {CLEAN!r}, {ARMATURE!r}\n"
            f"CLEAN_PATH, TWISTED_PATH = {str(work / 'clean.bvh')!r}, {str(work / 'twisted.bvh')!r}\n" + SETUP
        )
        s.errors = errors
        yield s


def keys(s: WindowSession, name: str) -> dict[str, list[float]]:
    return s.call(f"NAME = {name!r}\n" + KEYS)


def results(s: WindowSession) -> dict:
    return s.call(f"NAME = {ARMATURE!r}\n" + RESULTS)


def assert_no_python_errors(s: WindowSession, step: str) -> None:
    errors = s.python_errors()
    assert not errors, f"Python errors printed by Blender up to '{step}':\n" + "\n".join(errors)


@pytest.mark.parametrize("space", ["VIEW_3D", "GRAPH_EDITOR"])
def test_detect_pick_refine_undo(session: WindowSession, space: str):
    s = session
    tag = space.lower()
    if space != "VIEW_3D":
        s.call(f"set_area_type([a.type for a in window().screen.areas].index('VIEW_3D'), {space!r})")
    s.key("Home", at=s.region_center(space, "WINDOW"))  # frame everything
    s.open_sidebar(space)
    s.open_tab(space, "Twist")
    s.screenshot(f"{tag}_twist_tab")
    assert_no_python_errors(s, "Twist tab")

    before = keys(s, ARMATURE)
    detect = s.find_button(space, "anim.detect_twist(", fx=0.25)
    s.click(detect, settle=1.0)
    s.screenshot(f"{tag}_detected")
    found = results(s)
    assert found["intervals"], "Detect flagged nothing on a clip with injected twist errors"
    assert keys(s, ARMATURE) == before, "Detect changed keys"
    assert_no_python_errors(s, "Detect")

    row = s.find_button(space, "anim.twist_interval_select(", fx=0.25)
    s.click(row)
    s.screenshot(f"{tag}_row_picked")
    picked = results(s)
    interval = picked["intervals"][picked["active_index"]]
    assert picked["frame"] == interval["frame_start"] and picked["active_bone"] == interval["bone"]

    refine = s.find_button(space, "anim.refine_twist(", fx=0.75)
    s.click(refine, settle=1.0)
    shot = s.screenshot(f"{tag}_refined")
    s.crop(shot, s.region(space, "UI"), s.artifacts / f"panel_{tag}.png")
    s.crop(shot, s.area(space), s.artifacts / f"editor_{tag}.png")  # the README's picture (Graph Editor, 5.2)
    assert_no_python_errors(s, "Refine Twist")
    report = s.call("result = reports()")
    assert any("Refined" in line for line in report), report
    refined, clean = quaternions(keys(s, ARMATURE)), quaternions(keys(s, CLEAN))
    injected = {e.chain.parent for e in s.errors} | {e.chain.child for e in s.errors}
    assert worst_angle(quaternions(before), clean, injected) > 5.0  # the errors were there ...
    assert worst_angle(refined, clean, injected) < 1.0  # ... and are gone
    assert any(iv["applied"] for iv in results(s)["intervals"]), "the list does not mark what was corrected"

    s.key("ctrl+z", at=s.region_center(space, "WINDOW"), settle=1.0)
    s.screenshot(f"{tag}_undone")
    assert keys(s, ARMATURE) == before, "Ctrl+Z did not bring back the keys from before Refine Twist"
    assert_no_python_errors(s, "Ctrl+Z")
    (s.artifacts / f"{tag}_report.json").write_text(json.dumps({"report": report, "results": found}, indent=1))


def test_a_row_held_for_review_accepted_in_the_list_is_corrected_by_refine(session: WindowSession):
    """With Minimum Confidence at 1 every paired row is only flagged. Picking one, clicking its Accept
    and then Refine Twist corrects that interval (its parent's keys back to the clean clip's); every
    other chain keeps its keys exactly."""
    s, space = session, "GRAPH_EDITOR"
    s.call(  # set-up: the Graph Editor in place of the 3D Viewport (as the test before leaves it), every row held
        "areas = [a.type for a in window().screen.areas]\n"
        "if 'GRAPH_EDITOR' not in areas:\n    set_area_type(areas.index('VIEW_3D'), 'GRAPH_EDITOR')\n"
        "bpy.context.scene.twist_refiner.min_confidence = 1.0\nresult = None"
    )
    s.open_sidebar(space)
    s.open_tab(space, "Twist")
    before = keys(s, ARMATURE)
    s.click(s.find_button(space, "anim.detect_twist(", fx=0.25), settle=1.0)
    rows = results(s)["intervals"]
    k = next((k for k, iv in enumerate(rows) if iv["status"] == "LOW_CONFIDENCE"), None)
    assert k is not None, rows
    s.click(s.find_button(space, f"anim.twist_interval_select(index={k})", fx=0.25))
    s.click(s.find_button(space, f"anim.twist_interval_review(index={k}, state='ACCEPTED')", fx=0.3))
    s.screenshot("held_row_accepted")
    accepted = results(s)["intervals"][k]
    assert accepted["state"] == "ACCEPTED", "clicking Accept on a row held for review did not accept it"
    s.click(s.find_button(space, "anim.refine_twist(", fx=0.6), settle=1.0)
    s.screenshot("held_row_refined")
    assert_no_python_errors(s, "Accept and Refine Twist on a held row")
    after = results(s)["intervals"]
    (row,) = [iv for iv in after if (iv["bone"], iv["frame_start"]) == (accepted["bone"], accepted["frame_start"])]
    assert (row["status"], row["state"], row["applied"]) == ("CORRECTED", "ACCEPTED", True), after
    assert not any(iv["applied"] for iv in after if iv is not row), after
    refined, clean, held = quaternions(keys(s, ARMATURE)), quaternions(keys(s, CLEAN)), quaternions(before)
    bone, span = row["bone"], slice(row["frame_start"] - 1, row["frame_end"])  # keys from frame 1
    assert worst_angle({bone: held[bone][span]}, {bone: clean[bone][span]}, [bone]) > 5.0
    assert worst_angle({bone: refined[bone][span]}, {bone: clean[bone][span]}, [bone]) < 1.0
    own = next(e.chain for e in s.errors if e.chain.parent == bone)
    others = {b for e in s.errors for b in (e.chain.parent, e.chain.child)} - {own.parent, own.child}
    now = keys(s, ARMATURE)
    assert others and all(now[key] == before[key] for key in before if key.split('"')[1] in others)
