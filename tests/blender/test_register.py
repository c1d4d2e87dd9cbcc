# SPDX-License-Identifier: GPL-3.0-or-later
"""Registering and unregistering never crash Blender and leave nothing behind."""

from __future__ import annotations

import bpy
import pytest

import twist_refiner
from twist_refiner import properties

RNA_PROPERTIES = (
    (bpy.types.Scene, "twist_refiner"),
    (bpy.types.Armature, "twist_refiner_chains"),
    (bpy.types.Action, "twist_refiner_results"),
)


def _subclasses(cls: type):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def registered_classes() -> set[str]:
    """Names of the add-on's classes that Blender currently has registered."""
    return {
        cls.__qualname__
        for cls in _subclasses(bpy.types.bpy_struct)
        if cls.__module__.startswith("twist_refiner.") and getattr(cls, "is_registered", False)
    }


def rna_properties() -> list[str]:
    return [name for owner, name in RNA_PROPERTIES if name in owner.bl_rna.properties]


def assert_fully_registered() -> None:
    assert rna_properties() == [name for _owner, name in RNA_PROPERTIES]
    assert bpy.context.scene.twist_refiner.threshold > 0
    assert bpy.types.Operator.bl_rna_get_subclass_py("ANIM_OT_refine_twist") is not None
    assert bpy.ops.anim.refine_twist.get_rna_type().identifier == "ANIM_OT_refine_twist"


def assert_nothing_registered() -> None:
    assert registered_classes() == set()
    assert rna_properties() == []
    assert not hasattr(bpy.context.scene, "twist_refiner")
    assert bpy.types.Operator.bl_rna_get_subclass_py("ANIM_OT_refine_twist") is None


@pytest.fixture
def unregistered():
    """Start unregistered; afterwards restore the session's registration if there was one."""
    was_registered = bool(rna_properties())
    twist_refiner.unregister()
    assert_nothing_registered()
    yield
    twist_refiner.unregister()
    if was_registered:
        twist_refiner.register()


def test_register_twice_keeps_one_working_registration(unregistered):
    twist_refiner.register()
    first = registered_classes()
    twist_refiner.register()
    assert registered_classes() == first
    assert_fully_registered()
    twist_refiner.unregister()
    assert_nothing_registered()


def test_unregister_twice_is_safe(unregistered):
    twist_refiner.register()
    twist_refiner.unregister()
    twist_refiner.unregister()
    assert_nothing_registered()


def test_failed_register_rolls_back_and_unregister_is_safe(unregistered):
    # A real failure: the properties module is already registered on its own, so the
    # add-on's own registration of it fails after the preferences module succeeded.
    properties.register()
    only_properties = registered_classes()
    try:
        with pytest.raises(ValueError, match="already registered"):
            twist_refiner.register()
        assert registered_classes() == only_properties
        twist_refiner.unregister()
    finally:
        properties.unregister()
    assert_nothing_registered()
    twist_refiner.register()
    assert_fully_registered()


def test_unregister_removes_rna_properties(unregistered):
    twist_refiner.register()
    assert_fully_registered()
    twist_refiner.unregister()
    assert_nothing_registered()
    for owner, name in RNA_PROPERTIES:
        assert not hasattr(owner, name)
