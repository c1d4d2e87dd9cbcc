# SPDX-License-Identifier: GPL-3.0-or-later
"""The Debian roots and their launcher (tools/blender_roots.sh, tools/blender_root): a second
build is a no-op, a run leaves no mount behind, paths mean the same inside and out, and Blender's
user folders stay in the run's own folder. Only for the roots: skipped with BLENDER set."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

from tests.realblender.binaries import CACHE, LAUNCHER, REPO_ROOT, ROOT_BLENDERS, Blender, require

ROOTS_SCRIPT = REPO_ROOT / "tools" / "blender_roots.sh"


@pytest.fixture(scope="module", params=sorted(ROOT_BLENDERS))
def root_blender(request) -> Blender:
    if os.environ.get("BLENDER"):
        pytest.skip("tests of the Debian roots; BLENDER is set, so no root is used")
    return require(Blender(request.param, (str(LAUNCHER), request.param), request.param))


def mounts_under(folder: Path) -> list[str]:
    targets = subprocess.run(["findmnt", "-rno", "TARGET"], capture_output=True, text=True, check=True).stdout
    return [t for t in targets.splitlines() if t.startswith(str(folder))]


def test_built_roots_are_not_built_again(root_blender: Blender):
    start = time.monotonic()
    done = subprocess.run([str(ROOTS_SCRIPT), root_blender.suite], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout + done.stderr == ""  # nothing installed, nothing fetched
    assert time.monotonic() - start < 10


def test_unknown_root_is_refused():
    done = subprocess.run([str(ROOTS_SCRIPT), "bookworm"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "unknown root" in done.stderr
    done = subprocess.run([str(LAUNCHER), "bookworm", "--version"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "usage" in done.stderr


def test_launcher_keeps_paths_and_leaves_no_mount(root_blender: Blender, tmp_path: Path):
    (tmp_path / "note.txt").write_text("seen inside")
    code = "import os; print(os.getcwd()); print(os.environ['HOME']); print(open('note.txt').read())"
    done = subprocess.run(
        [str(LAUNCHER), root_blender.suite, "python3", "-c", code],
        cwd=tmp_path, env={**os.environ, "TWIST_REFINER_HOME": str(tmp_path / "home")},
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-3:] == [str(tmp_path), str(tmp_path / "home"), "seen inside"]
    assert mounts_under(CACHE / "roots") == []


def test_blender_user_folders_stay_in_the_run_folder(root_blender: Blender, tmp_path: Path):
    code = (
        "import bpy; print('USER', bpy.utils.resource_path('USER')); print('CONFIG', bpy.utils.user_resource('CONFIG'))"
    )
    done = root_blender.run("-b", "--factory-startup", "--python-expr", code, home=tmp_path / "home")
    assert done.returncode == 0, done.stderr
    folders = [line.split(" ", 1)[1] for line in done.stdout.splitlines() if line.startswith(("USER ", "CONFIG "))]
    assert len(folders) == 2 and all(f.startswith(str(tmp_path / "home")) for f in folders), done.stdout
