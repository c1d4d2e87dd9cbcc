# SPDX-License-Identifier: GPL-3.0-or-later
"""Runs inside a windowed Blender (`blender --python window_driver.py -- SESSION_DIR`) and lets
the test process ask it questions, while every user action comes from real X input events.

A timer polls SESSION_DIR for `cmd-N.py` files; each is executed with this module's globals (so
its helpers are at hand) inside a context override of the first window, and whatever it stores
in `result` is written, as JSON, to `result-N.json`. `ready.json` appears once the window is up.
Errors in a command go back to the test in the result, never to Blender's stderr, so stderr
holds only what Blender itself printed (draw errors among it).
"""

import json
import os
import sys
import traceback
from pathlib import Path

import bpy

SESSION = Path(sys.argv[sys.argv.index("--") + 1])
POLL_SECONDS = 0.02


def write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def window() -> bpy.types.Window:
    return bpy.context.window_manager.windows[0]


def layout() -> dict:
    """Window, areas and regions in window pixels (origin bottom left), and the UI scale."""
    win = window()
    areas = []
    for index, area in enumerate(win.screen.areas):
        regions = [
            {
                "type": r.type,
                "x": r.x,
                "y": r.y,
                "width": r.width,
                "height": r.height,
                "alignment": r.alignment,
                "category": getattr(r, "active_panel_category", None),
            }
            for r in area.regions
        ]
        areas.append(
            {"index": index, "type": area.type, "x": area.x, "y": area.y, "width": area.width,
             "height": area.height, "regions": regions}
        )  # fmt: skip
    prefs = bpy.context.preferences
    return {
        "window": {"x": win.x, "y": win.y, "width": win.width, "height": win.height},
        "ui_scale": prefs.view.ui_scale,
        "pixel_size": prefs.system.pixel_size,
        "widget_unit": prefs.system.ui_scale * 20,
        "areas": areas,
    }


def area_of(space_type: str) -> bpy.types.Area:
    area = next((a for a in window().screen.areas if a.type == space_type), None)
    if area is None:
        raise LookupError(f"no {space_type} area in the window")
    return area


def override(space_type: str):
    """A context override for the main region of the first area of `space_type`."""
    area = area_of(space_type)
    region = next(r for r in area.regions if r.type == "WINDOW")
    return bpy.context.temp_override(window=window(), screen=window().screen, area=area, region=region)


def clipboard() -> str:
    return bpy.context.window_manager.clipboard


def set_clipboard(text: str) -> None:
    bpy.context.window_manager.clipboard = text


def reports() -> list[str]:
    """The report lines the Info editor shows (needs an INFO area, see show_info)."""
    saved = clipboard()
    with override("INFO"):
        bpy.ops.info.select_all(action="SELECT")
        bpy.ops.info.report_copy()
        bpy.ops.info.select_all(action="DESELECT")
    text = clipboard()
    set_clipboard(saved)
    return [line for line in text.splitlines() if line.strip()]


def set_area_type(index: int, space_type: str) -> None:
    window().screen.areas[index].type = space_type


def _run(path: Path) -> None:
    number = path.stem.removeprefix("cmd-")
    namespace = {**globals(), "result": None}
    try:
        with bpy.context.temp_override(window=window(), screen=window().screen):
            exec(compile(path.read_text(), str(path), "exec"), namespace)
        out = {"ok": True, "result": namespace["result"]}
    except Exception:
        out = {"ok": False, "error": traceback.format_exc()}
    try:
        json.dumps(out)
    except TypeError as exc:
        out = {"ok": False, "error": f"result is not JSON: {exc}"}
    path.unlink()
    write_json(SESSION / f"result-{number}.json", out)


def poll() -> float:
    for path in sorted(SESSION.glob("cmd-*.py")):
        _run(path)
    return POLL_SECONDS


def announce() -> None:
    write_json(SESSION / "ready.json", {"blender": bpy.app.version_string, "layout": layout()})


bpy.context.preferences.view.show_splash = False
bpy.app.timers.register(poll, first_interval=0.5, persistent=True)
bpy.app.timers.register(announce, first_interval=1.0)
