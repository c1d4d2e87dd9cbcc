# SPDX-License-Identifier: GPL-3.0-or-later
"""Menu entries beside Blender's own curve clean-up tools, so F3 menu search finds them.

- Graph Editor > Channel, after Discontinuity (Euler) Filter;
- Dope Sheet > Key, after Discontinuity (Euler) Filter;
- Object > Animation and Pose > Animation (Blender uses one menu for both).
"""

from __future__ import annotations

import bpy

MENUS = ("GRAPH_MT_channel", "DOPESHEET_MT_key", "VIEW3D_MT_object_animation")
"""The Blender menus that get the entries."""

DETECT_ICON = "VIEWZOOM"
REFINE_ICON = "FORCE_VORTEX"


def draw_entries(menu: bpy.types.Menu, _context: bpy.types.Context) -> None:
    """Detect Twist Errors and Refine Twist, after a separator."""
    layout = menu.layout
    layout.separator()
    # The Channel menu leaves its operator context on the channel region; run these where the menu was opened.
    layout.operator_context = "INVOKE_DEFAULT"
    layout.operator("anim.detect_twist", icon=DETECT_ICON)
    layout.operator("anim.refine_twist", icon=REFINE_ICON)


def register() -> None:
    for name in MENUS:
        getattr(bpy.types, name).append(draw_entries)


def unregister() -> None:
    for name in MENUS:
        menu = getattr(bpy.types, name, None)
        if menu is not None:
            menu.remove(draw_entries)
