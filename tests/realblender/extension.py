# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension as a user gets it on a real binary: the sources validated and built by that
Blender's own `--command extension`, the zip installed and enabled with `install-file -e`."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

from .binaries import REPO_ROOT, TRACEBACK, Blender


def _build_tool():
    """tools/build_extension.py (staging and the zip's name), loaded as a module."""
    spec = importlib.util.spec_from_file_location("build_extension", REPO_ROOT / "tools" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def install(blender: Blender, work: Path, edit: Callable[[Path], object] | None = None) -> Path:
    """Validate and build the staged sources in `work`, validate the zip, install and enable it in
    a fresh user folder; return that folder (the HOME to run Blender with). `edit` may change the
    staged folder first (to make another copy than this checkout's)."""
    tool = _build_tool()
    home, dist = work / "home", work / "dist"
    staged = tool.stage(work / "twist_refiner")
    if edit is not None:
        edit(staged)
    dist.mkdir(parents=True, exist_ok=True)  # Blender's build writes into an existing folder
    zip_path = dist / tool.zip_name()
    steps = [
        ("validate", str(staged)),
        ("build", "--source-dir", str(staged), "--output-dir", str(dist)),
        ("validate", str(zip_path)),
        ("install-file", "-r", "user_default", "-e", str(zip_path)),
    ]
    for step in steps:
        done = blender.run("--command", "extension", *step, home=home)
        output = f"stdout:\n{done.stdout[-3000:]}\nstderr:\n{done.stderr[-3000:]}"
        assert done.returncode == 0 and TRACEBACK not in done.stdout + done.stderr, f"extension {step}: {output}"
    if not list(home.glob("blender/extensions/user_default/twist_refiner/__init__.py")):
        raise AssertionError(f"install-file reported success but nothing is installed under {home / 'blender'}")
    return home
