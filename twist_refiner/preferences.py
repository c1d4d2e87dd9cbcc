# SPDX-License-Identifier: GPL-3.0-or-later
"""Add-on preferences: the threshold and estimator a scene starts with.

A scene's settings that were never set take the preferences' values. `apply_defaults`
copies them into a scene once (a value the user set, even to the built-in default, is never
overwritten: `is_property_set` tells them apart). It runs from a `load_post` handler for
every scene of an opened or new file, and from the operators before they read the settings.
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import properties

_DEFAULTED = ("threshold", "estimator")


class TwistRefinerPreferences(bpy.types.AddonPreferences):
    """Defaults for new scenes."""

    bl_idname = __package__

    threshold: properties.threshold_property("Default Threshold (°/s)")
    estimator: properties.estimator_property("Default Estimator")

    def draw(self, context: bpy.types.Context) -> None:
        col = self.layout.column()
        col.use_property_split = True
        col.prop(self, "threshold")
        col.prop(self, "estimator")
        col.label(text="Used by scenes whose settings were never changed.", icon="INFO")


def get(context: bpy.types.Context | None = None) -> TwistRefinerPreferences | None:
    """The preferences, or None when the package was registered without the add-on system."""
    addon = (context or bpy.context).preferences.addons.get(__package__)
    return addon.preferences if addon else None


def apply_defaults(scene: bpy.types.Scene, context: bpy.types.Context | None = None) -> None:
    """Give the scene's unset threshold and estimator the preferences' values."""
    prefs = get(context)
    settings = getattr(scene, "twist_refiner", None)
    if prefs is None or settings is None:
        return
    for name in _DEFAULTED:
        if not settings.is_property_set(name):
            setattr(settings, name, getattr(prefs, name))


@persistent
def _on_load_post(*_args) -> None:
    for scene in bpy.data.scenes:
        if scene.library is None:  # linked scenes cannot be written
            apply_defaults(scene)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory((TwistRefinerPreferences,))


def register() -> None:
    _register_classes()
    bpy.app.handlers.load_post.append(_on_load_post)


def unregister() -> None:
    if _on_load_post in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_on_load_post)
    _unregister_classes()
