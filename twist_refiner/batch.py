# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless batch: refine whole folders of .bvh, .fbx and .blend clips from the command line.

    blender -b --python twist_refiner/batch.py -- INPUT... --output DIR [options]
    python twist_refiner/batch.py -- INPUT... --output DIR [options]      (bpy as a module)
    blender -c twist_refiner INPUT... --output DIR [options]             (extension installed)

This file is the script those commands start; the batch itself is the `pipeline` package.
Every file goes through the same Blender-side job as the panel's button, in a fresh empty
file; inputs are never written and outputs appear only complete.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

if __name__ == "__main__":
    if importlib.util.find_spec("bpy") is None:
        sys.exit("twist_refiner/batch.py needs Blender: run it as `blender -b --python twist_refiner/batch.py -- ...`")
    # Run as a file: load the package from the folder that holds it (the repository root,
    # or the extensions folder for an installed copy).
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
    from twist_refiner.pipeline import cli, launch

    # Workers of the BVH path start before Blender's module is imported, which their start overlaps.
    early = launch.start_early(launch.script_arguments(sys.argv), cli.worker_command())
    from twist_refiner.pipeline import run

    run.exit_now(run.main_from_script(early))
