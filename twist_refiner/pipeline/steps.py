# SPDX-License-Identifier: GPL-3.0-or-later
"""One file's run, whatever reads and refines it: its report record, status and timings, and
the atomic write of its output.

Without Blender: the Blender job (`job`) and the BVH path without Blender (`bvh_direct`) both
go through `process`, so a file fails, is skipped and is timed the same way on either.
"""

from __future__ import annotations

import os
import re
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from .arguments import Options
from .files import FileError, Item, temp_output
from .report import FileRecord

interrupted = threading.Event()
"""Set by Ctrl-C or SIGTERM. Blender turns an exception raised inside an operator (an
importer, say) into a RuntimeError, so the flag is what tells an interrupt apart."""

NO_CHAINS = "no recognizable joint chains (bone names unknown; pass --chains FILE.json)"

RefineFile = Callable[[Item, Options, FileRecord], None]
"""`refine_file(item, options, record)`: load, refine and write one file, filling in `record`;
raises FileError (or OSError, RuntimeError, ValueError, KeyError) when the file cannot be done."""


_CAUSE = re.compile(r"^\w+(?:Error|Exception)\b")
"""A Python exception line ("ValueError: cannot convert float NaN to integer")."""


def error_message(exc: BaseException) -> str:
    """The line that says why, from what an exception holds: a Blender operator's error
    carries the importer's whole traceback and then its own "Location: .../ops.py:109"."""
    lines = [line.strip() for line in str(exc).splitlines()]
    lines = [line for line in lines if line and not line.startswith("Location:")]
    causes = [line for line in lines if _CAUSE.match(line)]
    return (causes or lines or [type(exc).__name__])[-1]


def process(item: Item, options: Options, refine_file: RefineFile) -> FileRecord:
    """Process one file; returns its report record. Never raises for a bad file."""
    _reraise_interrupt()  # an interrupt that Blender swallowed (raised inside one of its handlers)
    t_start = time.perf_counter()
    record = FileRecord(item.input, item.format)
    try:
        if item.problem:
            raise FileError(item.problem)
        output = Path(item.output)
        if not options.detect_only and output.exists() and not options.overwrite:
            record.status = "skipped"
            record.error = f"{output} exists; use --overwrite to replace it"
            return record
        refine_file(item, options, record)
        record.status = "ok"
    except FileError as exc:
        _reraise_interrupt()
        record.error = str(exc)
        record.nothing_written()
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        _reraise_interrupt()
        record.error = f"{type(exc).__name__}: {error_message(exc)}"
        record.traceback = traceback.format_exc(limit=6)
        record.nothing_written()
    finally:
        record.seconds.total = time.perf_counter() - t_start
        for name in ("import_", "engine", "export", "total"):
            setattr(record.seconds, name, round(getattr(record.seconds, name), 4))
    return record


def _reraise_interrupt() -> None:
    if interrupted.is_set():
        raise KeyboardInterrupt from None


def write_output(item: Item, options: Options, record: FileRecord, write: Callable[[Path], None]) -> None:
    """`write(tmp)` the output beside its final path, then rename it there; timed as export."""
    t0 = time.perf_counter()
    output = Path(item.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with temp_output(output) as tmp:
        write(tmp)
        if output.exists() and not options.overwrite:
            raise FileError(f"{output} appeared during the run; not replaced without --overwrite")
        os.replace(tmp, output)
    record.output = str(output)
    record.seconds.export = time.perf_counter() - t0


def count(record: FileRecord, detect_only: bool) -> None:
    """The record's counts from its armatures and intervals (frames are set by the caller)."""
    refined = [e for e in record.armatures if e.intervals is not None]
    counts = record.counts
    counts.armatures = len(refined)
    counts.chains = sum(len(e.chains) for e in record.armatures)
    counts.intervals = len(record.intervals)
    counts.corrected = 0 if detect_only else sum(iv.corrected for iv in record.intervals)
    counts.bones_flagged = len({iv.bone for iv in record.intervals})
    counts.bones_changed = sum(len(e.bones_changed or []) for e in refined)
