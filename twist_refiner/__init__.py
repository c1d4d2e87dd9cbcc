# SPDX-License-Identifier: GPL-3.0-or-later
"""Twist Refiner: find and remove axial twist errors in skeleton motion data.

The numpy core in `core` and the Blender-free parts of `pipeline` import without Blender,
so the Blender modules are imported when the add-on registers rather than at package import.
"""

from __future__ import annotations

CLI_ID = "twist_refiner"
"""`blender -c twist_refiner ...` runs the batch."""

_registered: list = []
_cli_commands: list = []


def _blender_modules() -> tuple:
    """The Blender-side modules in registration order."""
    from . import chain_ops, export, menus, operators, overlay, panels, preferences, properties, review

    return (preferences, properties, operators, review, chain_ops, export, panels, menus, overlay)


def _cli_command(argv: list[str]) -> int:
    """The batch, imported only when the command runs, after the workers it asks for have started."""
    from .pipeline import cli, launch

    early = launch.start_early(list(argv), cli.worker_command())
    from .pipeline import run

    return run.cli_command(argv, early)


def register() -> None:
    """Register every module and the command line command; on failure undo it all and re-raise."""
    import bpy

    if _registered or _cli_commands:
        unregister()
    try:
        for module in _blender_modules():
            module.register()
            _registered.append(module)
        _cli_commands.append(bpy.utils.register_cli_command(CLI_ID, _cli_command))
    except Exception:
        unregister()
        raise


def unregister() -> None:
    """Unregister what `register` registered, in reverse order; safe to call twice."""
    import bpy

    while _cli_commands:
        bpy.utils.unregister_cli_command(_cli_commands.pop())
    while _registered:
        _registered.pop().unregister()
