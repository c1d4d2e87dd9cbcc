# SPDX-License-Identifier: GPL-3.0-or-later
"""Which files a run takes, where their outputs go, and writes that appear only complete.

Without Blender. Every output is written to a hidden temp file beside it and renamed into
place, so an interrupted or failed run leaves no partial file under its final name.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

FORMATS = {".bvh": "bvh", ".fbx": "fbx", ".blend": "blend"}
TEMP_TAG = ".twist-tmp-"
"""Temp outputs are hidden files `.twist-tmp-PID.HOST-XXXXXXXX.EXT` beside the final output: short,
so the longest legal output name still has a temp name, and tagged with the writer's process id and
host (`HOST_TAG`), so a later run can tell a dead run's leftovers from a live one's."""

HOST_TAG = hashlib.blake2s(socket.gethostname().encode(), digest_size=4).hexdigest()
"""This machine in temp names: a process id means something only on its own host (or container), and
a cluster's workers on other hosts write into the same shared folders."""


@dataclass(frozen=True)
class Item:
    """One input and where its output goes."""

    input: str
    output: str
    format: str | None  # None: unsupported suffix
    problem: str | None = None  # refused before any work (same path, duplicate output)


def collect(inputs: list[str], output_dir: Path, recursive: bool) -> list[Item]:
    """The files to process, in a stable order, with their output paths and early problems.

    Folders are walked without entering the output folder, so outputs are never read again
    as inputs; an input that is (or links to) any item's output is refused.
    """
    items: list[Item] = []
    seen_outputs: dict[str, str] = {}
    for raw in inputs:
        for src, dst in _input_pairs(Path(raw), output_dir, recursive):
            problem = _problem(src, dst)
            key = _key(dst)
            if problem is None and key in seen_outputs:
                problem = f"{seen_outputs[key]} is already written to {dst}"
            seen_outputs.setdefault(key, str(src))
            items.append(Item(str(src), str(dst), FORMATS.get(src.suffix.lower()), problem))
    return [_refuse_outputs_as_inputs(item, seen_outputs) for item in items]


def _key(path: Path) -> str:
    return os.path.normcase(os.path.realpath(path))


def _refuse_outputs_as_inputs(item: Item, outputs: dict[str, str]) -> Item:
    writer = outputs.get(_key(Path(item.input)))
    if writer is not None and writer != item.input:  # also before that output exists (a dangling link)
        problem = f"it is the output of {writer} in this run (a link to it?); not read after it is written"
        return Item(item.input, item.output, item.format, problem)
    return item


def _input_pairs(path: Path, output_dir: Path, recursive: bool) -> list[tuple[Path, Path]]:
    """(input, output) for a file argument, or for each supported file of a folder argument."""
    if not path.is_dir():
        return [(path, output_dir / path.name)]
    skip = _key(output_dir)
    found = []
    for folder, subfolders, names in os.walk(path):
        subfolders[:] = sorted(d for d in subfolders if recursive and _key(Path(folder, d)) != skip)
        found += [Path(folder, n) for n in names if n.lower().endswith(tuple(FORMATS)) and TEMP_TAG not in n]
    found = sorted(p for p in found if p.is_file())
    return [(p, output_dir / p.relative_to(path)) for p in found]


def json_list(path: str, key: str, noun: str) -> list:
    """The non-empty list a JSON file holds, as it is or under `key` ({"chains": [...]}); ValueError
    with the reason, naming the file as a `key` file and its items as `noun`, when it holds none."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {key} file {path}: {exc}") from None
    if isinstance(data, dict):
        data = data.get(key)
    if not isinstance(data, list) or not data:
        raise ValueError(f'{path}: expected a non-empty list of {noun} (or {{"{key}": [...]}})')
    return data


def folder_problem(folder: Path) -> str | None:
    """Why `folder` cannot be (or be made) a folder to write in, found without creating it."""
    if folder.exists():
        return None if folder.is_dir() else "is not a folder"
    existing = next(p for p in folder.absolute().parents if p.exists())
    return None if existing.is_dir() else f"lies under {existing}, which is not a folder"


def report_problem(path: Path) -> str | None:
    """Why the report cannot be written to `path`: tried with a scratch file before any work."""
    if path.is_dir():
        return "is a folder; give a file name"
    problem = folder_problem(path.parent)
    if problem:
        return f"its folder {problem}"
    existing = next(p for p in (path.parent.absolute(), *path.parent.absolute().parents) if p.exists())
    try:
        fd, scratch = tempfile.mkstemp(prefix=TEMP_TAG, dir=existing)
    except OSError as exc:
        return f"cannot be written ({exc.strerror})"
    os.close(fd)
    os.unlink(scratch)
    return None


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
    fd, name = tempfile.mkstemp(prefix=f"{TEMP_TAG}{os.getpid()}.{HOST_TAG}-", suffix=output.suffix, dir=output.parent)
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


def remove_temps(items: list[Item], pids: list[int] | None = None) -> None:
    """Remove temp outputs in the items' output folders: those of `pids` (workers of this host that
    were killed), or with no pids, those whose writer on this host is no longer running (a killed
    run's). Another host's temp files are left alone: this one cannot tell whether their writer runs."""
    for folder in {Path(it.output).parent for it in items}:
        if not folder.is_dir():
            continue
        for path in folder.glob(f"{TEMP_TAG}*"):
            pid = _local_writer(path)
            if pid is not None and (pid in pids if pids is not None else not _running(pid)):
                with contextlib.suppress(OSError):
                    path.unlink()


def _local_writer(path: Path) -> int | None:
    """The process id that wrote temp file `path`, if that process is (or was) on this host; a name
    without a host tag (an earlier release's) counts as this host's."""
    pid, _, host = path.name[len(TEMP_TAG) :].split("-", 1)[0].partition(".")
    return int(pid) if pid.isdigit() and host in ("", HOST_TAG) else None


def _running(pid: int) -> bool:
    """Whether process `pid` still runs: a killed worker that its parent has not reaped yet (a zombie)
    writes nothing more, so its temp file is left over."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's process
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):  # no /proc (macOS): the signal's answer
        return True


class FileError(Exception):
    """This file cannot be processed; the message is for the report."""
