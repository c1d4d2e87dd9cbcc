# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH in, BVH out, without Blender: the core's reader, the armature Blender's importer would
make, the same engine call (`core.refine_bvh`), and the layout-keeping writer.

The report reads as the Blender path's does: one armature named after the file, its chains,
intervals in frames counted from 1, the same messages. The console command (`cli`) runs this
for every .bvh; the batch in Blender runs it too unless `--bvh-through-blender` is given.
"""

from __future__ import annotations

import ctypes
import functools
import time
from pathlib import Path

from ..core import bvh as core_bvh
from ..core import refine_bvh
from ..core.bvh_import import import_rig
from . import review_file, steps
from .arguments import Options
from .files import FileError, Item
from .report import ArmatureRecord, FileRecord, IntervalRecord

NEEDS_BLENDER = "{fmt} files need Blender: run the batch in Blender (blender -b --python twist_refiner/batch.py -- ...)"


def process(item: Item, options: Options) -> FileRecord:
    """Process one file without Blender; .fbx and .blend are reported as needing Blender."""
    return steps.process(item, options, refine_file)


M_TOP_PAD, M_MMAP_THRESHOLD = -2, -3
"""glibc's mallopt parameters (malloc.h)."""


@functools.cache
def keep_arrays_in_heap() -> None:
    """Let this process's allocator serve the engine's arrays from its heap, once per process.

    The engine makes and drops many arrays of 0.1-10 MiB per file. glibc maps each one above its
    mmap threshold anew and unmaps it again, page by page: a Dask nanny's MALLOC_TRIM_THRESHOLD_=65536
    fixes that threshold at 128 KiB, and a file took 1.75x the CPU it takes in the command's own
    process (the 98 clips in one worker: 4.2-4.5 s against 2.4 s); even the default, which adapts,
    leaves the command and the batch 14-18% slower (the 98 clips at `--jobs 1`: 2.06-2.14 s
    against 1.71-1.75 s, 2.51-2.61 s against 2.15-2.30 s in Blender's Python) at the same peak RSS.
    With arrays below 32 MiB in the heap and 64 MiB of slack at its top, that work is gone; memory
    beyond the slack is still given back. Only the BVH path calls it, in the process that refines a
    .bvh (the command, the batch in Blender, their workers, a cluster's tasks), never an interactive
    Blender session. No-op where the C library has no mallopt (macOS)."""
    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is not None:
        mallopt(M_MMAP_THRESHOLD, 32 << 20)
        mallopt(M_TOP_PAD, 64 << 20)


def read(path: str) -> core_bvh.BVH:
    """The parsed clip; FileError with the reason (the Blender path's messages) when it cannot be read."""
    if Path(path).stat().st_size == 0:
        raise FileError("the file is empty")
    try:
        clip = core_bvh.read(path)
    except (core_bvh.BVHError, OSError) as exc:
        raise FileError(f"not a readable BVH: {exc}") from None
    if clip.frame_count < 1:
        raise FileError("the BVH has no frames")
    return clip


def refine_file(item: Item, options: Options, record: FileRecord) -> None:
    """Read, refine and (unless detect-only) write one .bvh, timing each step into `record`."""
    if item.format != "bvh":
        raise FileError(NEEDS_BLENDER.format(fmt=f".{item.format}"))
    keep_arrays_in_heap()
    t0 = time.perf_counter()
    clip = read(item.input)
    record.seconds.import_ = time.perf_counter() - t0

    t0 = time.perf_counter()
    name = Path(item.input).stem  # the importer names the armature and its action after the file
    first = refine_bvh.FIRST_FRAME
    entry = ArmatureRecord(name, name, [float(first), float(first + clip.frame_count - 1)])
    record.armatures.append(entry)
    rig = import_rig(clip)
    chains = list(options.chains if options.chains is not None else refine_bvh.detected_chains(clip, rig))
    if not chains:
        entry.skipped = steps.NO_CHAINS
        raise FileError(f'no armature could be refined ("{name}": {entry.skipped})')
    entry.chains = chains
    decided = review_file.for_armature(options.review, item.input, name)
    try:
        result = refine_bvh.refine_bvh(
            clip,
            options.settings,
            chains=options.chains,
            detect_only=options.detect_only,
            name=name,
            rig=rig,
            candidates=chains,
            review=review_file.decisions(decided),
        )
    except (refine_bvh.RefineError, core_bvh.BVHError) as exc:
        raise FileError(f'"{name}": {exc}') from None
    entry.chains = result.chains
    entry.intervals = [IntervalRecord.from_interval(iv) for c in result.chains for iv in result.intervals.get(c, [])]
    entry.bones_changed = list(result.bones_changed)
    entry.message = result.message
    record.intervals += entry.intervals
    record.warnings += [f'"{name}": {w}' for w in result.warnings + review_file.unmet(decided, entry.intervals)]
    record.counts.frames = clip.frame_count
    steps.count(record, options.detect_only)
    record.seconds.engine = time.perf_counter() - t0

    if not options.detect_only:
        text = result.text
        steps.write_output(item, options, record, lambda tmp: _write_text(tmp, text))


def _write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(text)
