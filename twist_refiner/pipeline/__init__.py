# SPDX-License-Identifier: GPL-3.0-or-later
"""The headless batch over whole folders of .bvh, .fbx and .blend clips.

Modules, in the order a run uses them (* needs Blender):
- `arguments`: the command line, validation of every option, exit statuses;
- `files`: which files, their output paths, atomic writes;
- `formats`*: reading and writing .bvh, .fbx and .blend through Blender;
- `job`*: one file, start to end, into a typed `report.FileRecord`;
- `launch`: starting those workers, as the program starts where `--jobs` asks for them;
- `pool`: worker processes for `--jobs N`;
- `report`: the report's JSON schema (also for exports of the panel's results);
- `run`*: the entry points and their exit statuses.

`twist_refiner/batch.py` is the documented script that starts it. Importing this package
imports nothing from Blender.
"""
