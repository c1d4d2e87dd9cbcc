# SPDX-License-Identifier: GPL-3.0-or-later
"""Twist Refiner: find and remove axial twist errors in skeleton motion data.

The numpy core in `core` imports without Blender, so the Blender modules are imported
when the add-on registers rather than at package import.
"""

from __future__ import annotations

_registered: list = []


def _blender_modules() -> tuple:
    """The Blender-side modules in registration order."""
    from . import chain_ops, menus, operators, panels, preferences, properties, review

    return (preferences, properties, operators, review, chain_ops, panels, menus)


def register() -> None:
    """Register every module; on failure undo what was registered and re-raise."""
    if _registered:
        unregister()
    try:
        for module in _blender_modules():
            module.register()
            _registered.append(module)
        from . import batch

        batch.register_cli()
        _registered.append(batch)
    except Exception:
        unregister()
        raise


def unregister() -> None:
    """Unregister what `register` registered, in reverse order; safe to call twice."""
    while _registered:
        module = _registered.pop()
        if module.__name__.endswith(".batch"):
            module.unregister_cli()
        else:
            module.unregister()
