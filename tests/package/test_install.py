# SPDX-License-Identifier: GPL-3.0-or-later
"""The Python package as a user installs it: `pip install` of the repository into a fresh venv
(no Blender), then the `twist-refiner` command in a subprocess, on a terminal and off one.

Runs in the numpy-only venv; the venv under test is made in a temp folder and removed after.
The repository's package files are copied first, so the build writes nothing into the checkout.
"""

from __future__ import annotations

import hashlib
import json
import os
import pty
import select
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from twist_refiner.core import bvh as B
from twist_refiner.core import sample

REPO = Path(__file__).resolve().parents[2]
PACKAGE_FILES = ("pyproject.toml", "README.md", "LICENSE", "twist_refiner")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The bin folder of a fresh venv with the package pip-installed from a copy of the repository."""
    root = tmp_path_factory.mktemp("package")
    source = root / "source"
    source.mkdir()
    for name in PACKAGE_FILES:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, source / name)
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    result = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", str(source)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return venv / "bin"


def twisted_folder(folder: Path, count: int = 3) -> Path:
    folder.mkdir(parents=True)
    for k in range(count):
        clean = B.parse(B.dumps(sample.walk(seconds=1.5, seed=k)))
        twisted, _errors, columns = sample.with_twist_errors(clean, np.random.default_rng(k))
        B.write(folder / f"clip{k}.bvh", twisted, columns)
    return folder


def command(bin_dir: Path, *args, **kwargs) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [str(bin_dir / "twist-refiner"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        **kwargs,
    )


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.bvh"))}


def test_the_package_installs_without_blender_and_its_core_imports(installed):
    code = (
        "import importlib.util, twist_refiner, twist_refiner.core.refine_bvh, twist_refiner.pipeline.cli; "
        "from importlib.metadata import version; "
        "print(version('twist-refiner'), importlib.util.find_spec('bpy') is None, twist_refiner.__file__)"
    )
    result = subprocess.run([str(installed / "python"), "-c", code], capture_output=True, text=True, cwd="/")
    assert result.returncode == 0, result.stderr
    version, no_bpy, where = result.stdout.split()
    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text())
    assert version == manifest["version"] and no_bpy == "True"
    assert str(installed.parent) in where  # the installed copy, not the checkout


def test_the_command_refines_a_folder_with_the_batchs_report_and_statuses(installed, tmp_path):
    inputs = twisted_folder(tmp_path / "in")
    (inputs / "scene.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    before = digests(inputs)
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    result = command(installed, inputs, "--output", out, "--report", report_path)
    assert result.returncode == 1, result.stdout + result.stderr  # the .fbx needs Blender
    assert "scene.fbx: ERROR: .fbx files need Blender" in result.stdout
    assert "3 ok, 1 failed, 0 skipped of 4 file(s)" in result.stdout
    assert digests(inputs) == before
    report = json.loads(report_path.read_text())
    assert report["blender"] is None and report["summary"]["ok"] == 3
    for record in report["files"]:
        if record["format"] == "bvh":
            assert record["status"] == "ok" and record["counts"]["corrected"] >= 1
            assert Path(record["output"]).is_file()
    # The same run in two worker processes writes the same bytes.
    result = command(installed, *sorted(inputs.glob("*.bvh")), "--output", tmp_path / "out2", "--jobs", "2")
    assert result.returncode == 0, result.stdout + result.stderr
    assert digests(tmp_path / "out2") == digests(out)


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        (["--help"], 0, "--scheduler"),
        (["IN", "--output", "OUT", "--jobs", "0"], 2, "--jobs must be at least 1"),
        (["IN", "--output", "OUT", "--bvh-through-blender"], 2, "needs Blender"),
        (["IN", "--output", "OUT", "--scheduler", "nowhere"], 2, "expected tcp://HOST:PORT"),
    ],
)
def test_help_and_bad_arguments_give_the_batchs_exit_statuses(installed, tmp_path, args, status, message):
    twisted_folder(tmp_path / "IN", count=1)
    result = command(installed, *args, cwd=tmp_path)
    assert result.returncode == status, result.stdout + result.stderr
    assert message in result.stdout + result.stderr


def run_on_a_terminal(argv: list[str], timeout: float = 120) -> tuple[int, str]:
    """Run `argv` with its stdout and stderr on a pseudo-terminal; returns (status, what it showed)."""
    pid, fd = pty.fork()
    if pid == 0:  # the child
        os.environ.pop("PYTHONPATH", None)
        os.execv(argv[0], argv)
    chunks, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 1.0)
        if ready:
            try:
                data = os.read(fd, 4096)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    return os.waitstatus_to_exitcode(status), b"".join(chunks).decode(errors="replace")


def test_progress_is_a_bar_on_a_terminal_and_plain_lines_otherwise(installed, tmp_path):
    inputs = twisted_folder(tmp_path / "in", count=4)
    status, shown = run_on_a_terminal([str(installed / "twist-refiner"), str(inputs), "--output", str(tmp_path / "a")])
    assert status == 0, shown
    assert "[####" in shown and "4/4 files" in shown and "files/s" in shown and "left" in shown
    assert "\r\x1b[K[4/4] clip3.bvh:" in shown  # each file's line replaces the bar, which comes back below it
    assert "Done: 4 ok" in shown
    piped = command(installed, inputs, "--output", tmp_path / "b")
    assert piped.returncode == 0
    assert "\r" not in piped.stdout and "[#" not in piped.stdout and " left" not in piped.stdout
    assert [line.split(":")[0] for line in piped.stdout.splitlines()[:4]] == [
        f"[{k}/4] clip{k - 1}.bvh" for k in range(1, 5)
    ]
