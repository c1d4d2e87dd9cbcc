# SPDX-License-Identifier: GPL-3.0-or-later
"""Which files a run takes, where their outputs go, and writes that appear only complete.

Without Blender. Every output is written to a hidden temp file beside it and renamed into
place, so an interrupted or failed run leaves no partial file under its final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

FORMATS = {".bvh": "bvh", ".fbx": "fbx", ".blend": "blend"}
TEMP_TAG = ".twist-tmp-"
"""Temp outputs are hidden files `.NAME.twist-tmp-PID-XXXX.EXT` beside the final output."""


@dataclass(frozen=True)
class Item:
    """One input and where its output goes."""

    input: str
    output: str
    format: str | None  # None: unsupported suffix
    problem: str | None = None  # refused before any work (same path, duplicate output)


def collect(inputs: list[str], output_dir: Path, recursive: bool) -> list[Item]:
    """The files to process, in a stable order, with their output paths and early problems."""
    items: list[Item] = []
    seen_outputs: dict[str, str] = {}
    for raw in inputs:
        for src, dst in _input_pairs(Path(raw), output_dir, recursive):
            problem = _problem(src, dst)
            key = os.path.normcase(os.path.abspath(dst))
            if problem is None and key in seen_outputs:
                problem = f"{seen_outputs[key]} is already written to {dst}"
            seen_outputs.setdefault(key, str(src))
            items.append(Item(str(src), str(dst), FORMATS.get(src.suffix.lower()), problem))
    return items


def _input_pairs(path: Path, output_dir: Path, recursive: bool) -> list[tuple[Path, Path]]:
    """(input, output) for a file argument, or for each supported file of a folder argument."""
    if not path.is_dir():
        return [(path, output_dir / path.name)]
    pattern = path.rglob("*") if recursive else path.glob("*")
    found = sorted(p for p in pattern if p.is_file() and p.suffix.lower() in FORMATS and TEMP_TAG not in p.name)
    return [(p, output_dir / p.relative_to(path)) for p in found]


def _problem(src: Path, dst: Path) -> str | None:
    """Why `src` cannot be processed into `dst`, found without reading it."""
    if not src.is_file():
        return "no such file" if not src.exists() else "not a regular file"
    if src.suffix.lower() not in FORMATS:
        return f"unsupported file type {src.suffix or '(none)'!r}; use .bvh, .fbx or .blend"
    if _same_path(src, dst):
        return "the output would be the input itself; choose another --output folder"
    return None


def _same_path(a: Path, b: Path) -> bool:
    if b.exists():
        try:
            return os.path.samefile(a, b)
        except OSError:
            return False
    return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


_UMASK = os.umask(0o022)
os.umask(_UMASK)
"""The process's umask: reading it means setting it, so it is read once, at import."""


def temp_path(output: Path) -> Path:
    """A fresh hidden temp file beside `output` (same folder, so the rename is atomic)."""
    fd, name = tempfile.mkstemp(
        prefix=f".{output.stem}{TEMP_TAG}{os.getpid()}-", suffix=output.suffix, dir=output.parent
    )
    os.close(fd)
    os.chmod(name, 0o666 & ~_UMASK)  # mkstemp makes it private; outputs get the usual mode
    return Path(name)


@contextlib.contextmanager
def temp_output(output: Path) -> Iterator[Path]:
    """A temp path beside `output` to write and rename; removed on the way out if still there."""
    tmp = temp_path(output)
    try:
        yield tmp
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def write_json_atomic(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with temp_output(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1)
            f.write("\n")
        os.replace(tmp, path)


def remove_temps(items: list[Item], pids: list[int]) -> None:
    """Remove temp outputs that killed workers could not clean up themselves."""
    for folder in {Path(it.output).parent for it in items}:
        if not folder.is_dir():
            continue
        for pid in pids:
            for path in folder.glob(f".*{TEMP_TAG}{pid}-*"):
                with contextlib.suppress(OSError):
                    path.unlink()


class FileError(Exception):
    """This file cannot be processed; the message is for the report."""
