# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch command in Blender: `drive.run` with Blender's per-file job and worker command.

Entry points: `main_from_script` for `blender -b --python twist_refiner/batch.py -- ...` and
`python twist_refiner/batch.py -- ...` (the script passes the status to `sys.exit`, the only
way a `--python` script sets Blender's exit status), and `cli_command` for
`blender -c twist_refiner ...` (Blender exits with the integer it returns).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import NoReturn

import bpy

from .. import CLI_ID
from . import arguments, cli, drive, formats, job, launch
from .arguments import Options
from .files import Item

SCRIPT = Path(__file__).resolve().parent.parent / "batch.py"


def _bvh_path_only(items: list[Item], options: Options) -> bool:
    """Every file takes the BVH path, whose job needs no Blender."""
    return not options.bvh_through_blender and all(it.format == "bvh" for it in items)


def _worker_command(items: list[Item], options: Options) -> list[str]:
    """How to start a worker: the batch script in a new process of the same Blender, or, when
    every file takes the BVH path, the command without Blender in Blender's own Python (the same
    job on those files; it starts in a tenth of the time)."""
    if _bvh_path_only(items, options):
        return cli.worker_command()
    if bpy.app.binary_path:
        # Inside a Blender binary: factory start-up so an installed copy of the add-on
        # does not register beside the one the script loads from its own folder.
        return [bpy.app.binary_path, "-b", "--factory-startup", "--python", str(SCRIPT), "--"]
    return [sys.executable, str(SCRIPT), "--"]


BACKEND = drive.Backend(
    job.process, _worker_command, bpy.app.version_string, finish=formats.empty_file, parent_takes=_bvh_path_only
)
"""Ends with the empty factory file loaded, so what Blender does at exit never depends on the
last input (a .blend with a Python driver makes 4.5's module hang in its teardown)."""


def run(argv: list[str], prog: str = arguments.PROG, early: launch.Early | None = None) -> int:
    """The batch command: parse `argv` (the arguments after `--`), process, report; `early`: the
    workers started from the arguments before Blender's module was imported."""
    return drive.run(argv, prog, BACKEND, early)


def main_from_script(early: launch.Early | None = None) -> int:
    """Entry point for `blender -b --python batch.py -- ...` and `python batch.py -- ...`.

    Sets aside any other enabled copy, registers this one unless it is registered already, and
    always unregisters what it registered: 4.2 crashes and 4.5 hangs at exit with Python classes
    registered.
    """
    from .. import register, unregister

    def main() -> int:
        _set_aside_other_copies()
        registered_here = "twist_refiner" not in bpy.types.Scene.bl_rna.properties  # the scene settings
        if registered_here:
            register()
        try:
            return run(launch.script_arguments(sys.argv), early=early)
        finally:
            if registered_here:
                unregister()

    return drive.no_traceback(main, arguments.PROG)


def _set_aside_other_copies() -> None:
    """Disable, for this process only, an enabled copy of the add-on other than the one the
    script loads (an installed extension, `bl_ext.<repository>.twist_refiner`): its classes
    and settings would stand in for this copy's, which may be newer. The preferences are left
    as they are; the process ends when the batch does."""
    import addon_utils

    ours = __package__.rsplit(".", 1)[0]
    for name in list(bpy.context.preferences.addons.keys()):
        if name != ours and name.rsplit(".", 1)[-1] == CLI_ID:
            addon_utils.disable(name, default_set=False)
            print(
                f"{arguments.PROG}: the enabled add-on {name} is set aside for this run; the batch runs the copy "
                f"in {SCRIPT.parent}",
                file=sys.stderr,
                flush=True,
            )


def exit_now(status: int) -> NoReturn:
    """End the script's process with `status`, without Blender's teardown (which can hang);
    the one thing that teardown does for us, removing its session temp folder, is done here."""
    session = Path(bpy.app.tempdir)
    if session.name.startswith("blender_"):
        shutil.rmtree(session, ignore_errors=True)
    drive.end_process(status)


def cli_command(argv: list[str], early: launch.Early | None = None) -> int:
    """`blender -c twist_refiner ...`: Blender exits with the status returned here."""
    prog = f"blender -c {CLI_ID}"
    return drive.no_traceback(lambda: run(list(argv), prog=prog, early=early), prog)
