# SPDX-License-Identifier: GPL-3.0-or-later
"""What the animator sees in the editors: flagged frame ranges shaded in the Graph Editor and
Dope Sheet, and the twist plot of the selected interval in the Graph Editor, drawn with the
`gpu` module from draw handlers.

Draw callbacks only read: the plot's series are computed once per selection and action state
(`plot_for`) and kept until an action changes (a depsgraph handler drops them).
"""

from __future__ import annotations

from typing import NamedTuple

import blf
import bpy
import gpu
import numpy as np
from bpy.app.handlers import persistent
from gpu_extras.batch import batch_for_shader

from . import action_data, anim_io, checks, original, refine, rig, rig_chains
from .core import engine, outcome, twist_plot
from .core import quaternion as Q
from .core.blend import Span, weights

STATUS_COLORS = {
    "to_correct": (1.0, 0.75, 0.1, 0.16),
    "corrected": (0.2, 0.85, 0.3, 0.14),
    "blended": (0.2, 0.75, 0.85, 0.16),
    "ignored": (0.6, 0.6, 0.6, 0.10),
}
FLAGGED_COLOR = (1.0, 0.25, 0.15, 0.20)
ACTIVE_BOOST = 2.0
"""The active interval's shading is this much more opaque."""

LINE_COLORS = {
    "parent_before": (1.0, 0.8, 0.55, 0.9),
    "parent_after": (1.0, 0.55, 0.2, 1.0),
    "child_before": (0.65, 0.85, 1.0, 0.9),
    "child_after": (0.35, 0.65, 1.0, 1.0),
}
PLOT_SHARE = (0.46, 0.42)
"""The plot's width and height as shares of the Graph Editor's main region."""

_cache: dict = {}
_handlers: list = []


def status_color(status: str, active: bool) -> tuple[float, float, float, float]:
    r, g, b, a = FLAGGED_COLOR if status in outcome.FLAGGED_ONLY else STATUS_COLORS.get(status, FLAGGED_COLOR)
    return r, g, b, min(1.0, a * (ACTIVE_BOOST if active else 1.0))


def _results(context) -> bpy.types.Action | None:
    obj = checks.active_armature(context)
    return original.results_action(obj) if obj is not None else None


def shade_rects(context) -> list[tuple[float, float, tuple]]:
    """(first x, last x, colour) in frames of every stored interval of the active armature."""
    action = _results(context)
    settings = getattr(context.scene, "twist_refiner", None)
    if action is None or settings is None or not settings.show_shading:
        return []
    res = action.twist_refiner_results
    out = []
    for i, iv in enumerate(res.intervals):
        status = "ignored" if iv.state == "IGNORED" else iv.status.lower()
        if status in outcome.FLAGGED_ONLY and outcome.refine_corrects(status, iv.state):
            status = "to_correct"  # a held row the review accepted: the next Refine Twist corrects it
        out.append((iv.frame_start - 0.5, iv.frame_end + 0.5, status_color(status, i == res.active_index)))
    return out


def _rectangles(shader, rects: list, y0: float, y1: float) -> None:
    for x0, x1, color in rects:
        batch = batch_for_shader(
            shader, "TRIS", {"pos": [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]}, indices=[(0, 1, 2), (0, 2, 3)]
        )
        shader.uniform_float("color", color)
        batch.draw(shader)


def draw_shading() -> None:
    """POST_VIEW in the Graph Editor and Dope Sheet: the flagged frames shaded top to bottom."""
    context = bpy.context
    rects = shade_rects(context)
    region = context.region
    if not rects or region is None:
        return
    view = region.view2d
    _x0, y0 = view.region_to_view(0, 0)
    _x1, y1 = view.region_to_view(region.width, region.height)
    shader = gpu.shader.from_builtin("UNIFORM_COLOR")
    gpu.state.blend_set("ALPHA")
    _rectangles(shader, rects, y0, y1)
    gpu.state.blend_set("NONE")


def _row(action):
    res = action.twist_refiner_results
    if not 0 <= res.active_index < len(res.intervals):
        return None
    return res.intervals[res.active_index]


class _ChainKeys(NamedTuple):
    """A chain's keyed rotations on the parent's frames; middle: the carried bones', above: the bones'
    above the parent in its split segment (rest where unkeyed)."""

    frames: np.ndarray
    parent: np.ndarray
    child: np.ndarray
    middle: list[np.ndarray]
    above: list[np.ndarray]


def _chain_keys(obj, channels, chain) -> _ChainKeys | None:
    """The chain bones' keys, or None where parent, child and keyed middle or above bones are not keyed
    on the same frames."""
    bones = (chain.parent, chain.child, *chain.middle, *chain.above)
    keys = [action_data.read_bone(channels, obj.pose.bones[b], None) for b in bones]
    parent, child = keys[0], keys[1]
    middle, above = keys[2 : 2 + len(chain.middle)], keys[2 + len(chain.middle) :]
    if (
        parent is None
        or child is None
        or any(k is not None and not np.array_equal(k.frames, parent.frames) for k in keys)
    ):
        return None
    rest = Q.identity((len(parent.frames),))
    return _ChainKeys(
        parent.frames,
        parent.quaternions(),
        child.quaternions(),
        [rest if k is None else k.quaternions() for k in middle],
        [rest if k is None else k.quaternions() for k in above],
    )


def _twists(keys: _ChainKeys, geometry, parent: np.ndarray, child: np.ndarray) -> twist_plot.Series:
    """The plotted twists; across a hinge the child's is that of the middle bones and the child together,
    and a parent in a split segment's is that of the bones above it and the parent together."""
    track = engine.ChainTrack(
        parent, child, geometry, engine.carried(geometry, keys.middle), engine.lifted(geometry, keys.above)
    )
    return twist_plot.twists(keys.frames, track.reading, track.composite, geometry)


def _series(obj, channels, chain, geometry) -> twist_plot.Series | None:
    keys = _chain_keys(obj, channels, chain)
    return None if keys is None else _twists(keys, geometry, keys.parent, keys.child)


def _preview(obj, channels, chain, geometry, row, scene) -> twist_plot.Series | None:
    """What Refine Twist would make of the interval: the engine on the chain, at the row's strength."""
    keys = _chain_keys(obj, channels, chain)
    if keys is None or len(keys.frames) < 3:
        return None
    frames = keys.frames
    settings = scene.twist_refiner
    fps = refine.scene_fps(scene) / float(np.median(np.diff(frames)))
    rows = np.flatnonzero((frames >= row.frame_start) & (frames <= row.frame_end))
    if not rows.size:
        return None
    span = (int(rows[0]), int(rows[-1]))
    result = engine.refine_chain(
        keys.parent,
        keys.child,
        geometry,
        fps=fps,
        settings=engine.RefineSettings(
            settings.threshold, settings.estimator.lower(), settings.max_interval, settings.min_confidence
        ),
        keep=[span],
        middle=keys.middle,
        above=keys.above,
        accept=[span] if row.state == "ACCEPTED" else (),
    )
    share = weights(len(frames), [Span(*span, row.strength, row.ease)])
    new_parent, new_child = engine.add_twist(
        keys.parent, keys.child, geometry, -np.radians(result.offset) * share, keys.middle
    )
    return _twists(keys, geometry, new_parent, new_child)


def plot_for(context) -> twist_plot.Plot | None:
    """The plot of the active interval of the active armature (computed once, then cached)."""
    obj = context.active_object
    action = _results(context)
    row = _row(action) if action is not None else None
    if row is None:
        return None
    kept = original.original_of(action)
    key = (
        action.as_pointer(),
        kept.as_pointer() if kept else 0,
        row.as_pointer(),
        row.frame_start,
        row.frame_end,
        row.strength,
        row.ease,
        row.applied,
        row.status,
        row.state,
    )
    if key not in _cache:
        _cache.clear()
        _cache[key] = _compute(context, obj, action, kept, row)
    return _cache[key]


def _compute(context, obj, action, kept, row) -> twist_plot.Plot | None:
    chain = rig_chains.chain_of(obj.data, row.bone, row.child, None, row.form)
    try:
        geometry = rig.chain_geometry(obj.data, chain)
        current = anim_io.channels_in(obj, action)
        before_channels = anim_io.channels_in(obj, kept) if kept is not None else current
        before = _series(obj, before_channels, chain, geometry)
        if row.applied:
            after, label = _series(obj, current, chain, geometry), "after"
        elif not outcome.refine_corrects(row.status.lower(), row.state):
            after, label = before, "unchanged"
        else:
            after, label = _preview(obj, current, chain, geometry, row, context.scene), "preview"
    except (rig.RigError, action_data.KeyDataError, KeyError, ValueError):
        return None
    if before is None or after is None or len(before.frames) != len(after.frames):
        return None
    rows = twist_plot.window(before.frames, row.frame_start, row.frame_end)
    if rows.size < 2:
        return None
    title = chain.label
    return twist_plot.Plot(
        title, row.frame_start, row.frame_end, twist_plot.clip(before, rows), twist_plot.clip(after, rows), label
    )


def plot_box(region) -> twist_plot.Box:
    """Where the plot sits: the upper right of the Graph Editor's main region."""
    width, height = region.width * PLOT_SHARE[0], region.height * PLOT_SHARE[1]
    return twist_plot.Box(region.width - width - 20, region.height - height - 20, width, height)


def _lines(shader, points: np.ndarray, color, width: float) -> None:
    batch = batch_for_shader(shader, "LINE_STRIP", {"pos": points.tolist()})
    shader.uniform_float("color", color)
    gpu.state.line_width_set(width)
    batch.draw(shader)


def draw_plot() -> None:
    """POST_PIXEL in the Graph Editor: the twist plot box of the active interval."""
    context = bpy.context
    settings = getattr(context.scene, "twist_refiner", None)
    region = context.region
    if settings is None or not settings.show_plot or region is None or region.width < 200:
        return
    plot = plot_for(context)
    if plot is None:
        return
    box = plot_box(region)
    x_range = (float(plot.before.frames[0]), float(plot.before.frames[-1]))
    y_range = twist_plot.value_range(plot)
    shader = gpu.shader.from_builtin("UNIFORM_COLOR")
    gpu.state.blend_set("ALPHA")
    corners = [
        (box.x, box.y),
        (box.x + box.width, box.y),
        (box.x + box.width, box.y + box.height),
        (box.x, box.y + box.height),
    ]
    background = batch_for_shader(shader, "TRIS", {"pos": corners}, indices=[(0, 1, 2), (0, 2, 3)])
    shader.uniform_float("color", (0.08, 0.08, 0.08, 0.85))
    background.draw(shader)
    span = twist_plot.to_pixels([plot.first - 0.5, plot.last + 0.5], [y_range[0], y_range[1]], box, x_range, y_range)
    _rectangles(shader, [(span[0, 0], span[1, 0], (1.0, 0.75, 0.1, 0.18))], box.y, box.y + box.height)
    frame = context.scene.frame_current
    if x_range[0] <= frame <= x_range[1]:
        x = twist_plot.to_pixels([frame], [0.0], box, x_range, y_range)[0, 0]
        _lines(shader, np.array([[x, box.y], [x, box.y + box.height]]), (0.3, 0.5, 1.0, 0.8), 1.0)
    for name, series, attr, width in (
        ("parent_before", plot.before, "parent", 1.0),
        ("child_before", plot.before, "child", 1.0),
        ("parent_after", plot.after, "parent", 2.5),
        ("child_after", plot.after, "child", 2.5),
    ):
        points = twist_plot.to_pixels(series.frames, getattr(series, attr), box, x_range, y_range)
        _lines(shader, points, LINE_COLORS[name], width)
    gpu.state.line_width_set(1.0)
    gpu.state.blend_set("NONE")
    _legend(plot, box, y_range)


def _legend(plot: twist_plot.Plot, box: twist_plot.Box, y_range: tuple[float, float]) -> None:
    font = 0
    size = 11 * bpy.context.preferences.system.ui_scale
    blf.size(font, size)
    blf.color(font, 0.9, 0.9, 0.9, 1.0)
    blf.position(font, box.x + 6, box.y + box.height - size - 4, 0)
    blf.draw(font, plot.title)
    line = box.y + box.height - 2 * size - 8
    for text, color in (
        (f"parent: before (thin), {plot.after_label} (thick)", LINE_COLORS["parent_after"]),
        (f"child: before (thin), {plot.after_label} (thick)", LINE_COLORS["child_after"]),
    ):
        blf.color(font, *color)
        blf.position(font, box.x + 6, line, 0)
        blf.draw(font, text)
        line -= size + 3
    blf.color(font, 0.7, 0.7, 0.7, 1.0)
    blf.position(font, box.x + 6, box.y + 4, 0)
    blf.draw(
        font, f"{y_range[0]:.0f}° to {y_range[1]:.0f}°, frames {plot.before.frames[0]:.0f}-{plot.before.frames[-1]:.0f}"
    )


def tag_redraw(context=None) -> None:
    """Redraw the editors that show the shading or the plot."""
    window_manager = (context or bpy.context).window_manager
    for window in window_manager.windows if window_manager else ():
        for area in window.screen.areas:
            if area.type in ("GRAPH_EDITOR", "DOPESHEET_EDITOR"):
                area.tag_redraw()


@persistent
def _on_depsgraph_update(_scene, depsgraph) -> None:
    if depsgraph.id_type_updated("ACTION"):
        _cache.clear()


@persistent
def _on_load(*_args) -> None:
    _cache.clear()


def register() -> None:
    for space, callback, kind in (
        (bpy.types.SpaceGraphEditor, draw_shading, "POST_VIEW"),
        (bpy.types.SpaceDopeSheetEditor, draw_shading, "POST_VIEW"),
        (bpy.types.SpaceGraphEditor, draw_plot, "POST_PIXEL"),
    ):
        _handlers.append((space, space.draw_handler_add(callback, (), "WINDOW", kind)))
    bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph_update)
    bpy.app.handlers.load_post.append(_on_load)


def unregister() -> None:
    while _handlers:
        space, handle = _handlers.pop()
        space.draw_handler_remove(handle, "WINDOW")
    for handlers, callback in (
        (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
        (bpy.app.handlers.load_post, _on_load),
    ):
        if callback in handlers:
            handlers.remove(callback)
    _cache.clear()
