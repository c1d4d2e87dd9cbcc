#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Validate and build the extension zip with Blender's own extension tool.

The manifest lives at the repository top level, beside README.md and LICENSE, but Blender's
tool wants `__init__.py` in the folder that holds the manifest. So the package is staged:
the contents of twist_refiner/ plus blender_manifest.toml and LICENSE are copied into a
temporary folder, which is validated and built; the built zip is validated as well.

The tool (`blender_ext.py`, the one behind `blender --command extension ...`) ships inside
the bpy wheel, so run this with a Python that has bpy installed:

    .venvs/bpy42/bin/python tools/build_extension.py                  # zip into dist/
    .venvs/bpy42/bin/python tools/build_extension.py --validate-only  # staged source only
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE_DIR = REPO_ROOT / "twist_refiner"
MANIFEST = REPO_ROOT / "blender_manifest.toml"
STAGED_FILES = (MANIFEST, REPO_ROOT / "LICENSE")
# Build leftovers never belong in the package; the manifest's [build] section excludes them
# too, this keeps them out of the staging folder in the first place.
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", ".*")


class ExtensionToolError(RuntimeError):
    """Blender's extension tool rejected the package; the message holds its output."""


def blender_ext_path() -> Path:
    """Path of blender_ext.py inside this interpreter's bpy package (without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit(f"bpy is not installed for {sys.executable}; run this with a bpy venv's python")
    for location in spec.submodule_search_locations:
        found = sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if found:
            return found[-1]
    raise SystemExit(f"blender_ext.py not found in the bpy package at {list(spec.submodule_search_locations)}")


def run_tool(*args: str) -> str:
    """Run blender_ext.py with `args`; return its output, raise ExtensionToolError on failure."""
    command = [sys.executable, str(blender_ext_path()), *args]
    done = subprocess.run(command, capture_output=True, text=True)
    output = (done.stdout + done.stderr).strip()
    if done.returncode != 0:
        raise ExtensionToolError(f"{' '.join(args)} failed (exit {done.returncode}):\n{output}")
    return output


def stage(dest: Path) -> Path:
    """Copy the package and the top-level manifest and licence into `dest` (created if needed)."""
    shutil.copytree(PACKAGE_DIR, dest, ignore=IGNORE, dirs_exist_ok=True)
    for path in STAGED_FILES:
        shutil.copy2(path, dest / path.name)
    return dest


def validate(path: Path) -> str:
    """Run Blender's validate on a staged folder or a built zip; return the tool's output."""
    return run_tool("validate", str(path))


def zip_name() -> str:
    """The file name Blender's build gives the zip: `{id}-{version}.zip` from the manifest."""
    manifest = tomllib.loads(MANIFEST.read_text(encoding="utf-8"))
    return f"{manifest['id']}-{manifest['version']}.zip"


def build(output_dir: Path, log: Callable[[str], object] = lambda output: None) -> Path:
    """Stage, validate, build into `output_dir` and validate the zip; return the zip's path.

    `log` receives the tool's output of each step.
    """
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    zip_path = output_dir / zip_name()
    zip_path.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="twist_refiner_stage_") as tmp:
        source = stage(Path(tmp) / "twist_refiner")
        log(validate(source))
        log(run_tool("build", "--source-dir", str(source), "--output-dir", str(output_dir)))
    if not zip_path.is_file():
        raise ExtensionToolError(f"build reported success but {zip_path} does not exist")
    log(validate(zip_path))
    return zip_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--output-dir", type=Path, default=REPO_ROOT / "dist", help="where the zip goes (default: dist/)"
    )
    parser.add_argument("--validate-only", action="store_true", help="validate the staged source, build nothing")
    args = parser.parse_args(argv)
    try:
        if args.validate_only:
            with tempfile.TemporaryDirectory(prefix="twist_refiner_stage_") as tmp:
                print(validate(stage(Path(tmp) / "twist_refiner")))
            return 0
        zip_path = build(args.output_dir, log=print)
    except ExtensionToolError as error:
        print(error, file=sys.stderr)
        return 1
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
