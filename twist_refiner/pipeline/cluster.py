# SPDX-License-Identifier: GPL-3.0-or-later
"""`--scheduler tcp://HOST:PORT`: one task per file on a running Dask cluster.

Each task runs the BVH path without Blender (`bvh_direct.process`) on a worker, which needs
the twist-refiner package and `distributed` installed (`pip install 'twist-refiner[dask]'`)
and sees the inputs and the output folder at the same paths. A file whose worker dies is run
again on another worker by the scheduler (up to its `allowed-failures`); only then is it
reported as failed (an output that was there before the run is skipped, as locally; one the
run itself wrote is replaced by the retry). Records come back as the report's JSON, so the report, the progress and
the exit status are those of a local run, and the outputs are byte for byte the same.
"""

from __future__ import annotations

import dataclasses
import os
import uuid
from collections.abc import Callable
from pathlib import Path

from .arguments import Options, UsageError
from .files import Item, remove_temps
from .report import FileRecord

CONNECT_TIMEOUT = "10s"

try:
    import distributed
except ImportError:  # an optional dependency: only --scheduler needs it
    distributed = None


def connect(address: str):
    """A client of the scheduler at `address`; UsageError when it cannot be had."""
    if distributed is None:
        raise UsageError("--scheduler needs the `distributed` package: pip install 'twist-refiner[dask]'")
    try:
        return distributed.Client(address, timeout=CONNECT_TIMEOUT)
    except OSError as exc:
        raise UsageError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def process_on_worker(item: dict, options: dict) -> dict:
    """The task: one file on a worker, its record as JSON."""
    from . import bvh_direct

    return bvh_direct.process(Item(**item), Options.from_json(options)).to_json()


def run_on_cluster(client, items: list[Item], options: Options, emit: Callable[[int, FileRecord], None]):
    """Process every item on the cluster; `emit(index, record)` as each finishes."""
    from . import bvh_direct

    records: list[FileRecord | None] = [None] * len(items)
    # An output there before the run is skipped here, as a local run skips it. The tasks may then
    # replace their outputs: a retried file finds the one its dead worker wrote.
    if not options.detect_only and not options.overwrite:
        for i in (i for i, it in enumerate(items) if Path(it.output).exists()):
            records[i] = bvh_direct.process(items[i], options)
            emit(i, records[i])
    task_options = dataclasses.replace(options, overwrite=True).to_json()
    run = uuid.uuid4().hex[:8]
    futures = {
        client.submit(process_on_worker, _absolute(item), task_options, key=f"twist-refiner-{run}-{i}"): i
        for i, item in enumerate(items)
        if records[i] is None
    }
    try:
        for future in distributed.as_completed(futures):
            i = futures[future]
            try:
                record = FileRecord.from_json(future.result())
                record.input, record.output = items[i].input, record.output and items[i].output
            except Exception as exc:  # the task could not be run: every worker that took it died
                why = f"the cluster could not process this file ({type(exc).__name__}: {exc})"
                record = FileRecord.failed(items[i].input, items[i].format, why)
            records[i] = record
            emit(i, records[i])
        return records
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise
    finally:
        client.close()
        remove_temps(items)  # what a killed worker left


def _absolute(item: Item) -> dict:
    """The item with absolute paths, for a worker whose working folder is its own; the
    records come back with the paths as given."""
    return {**item.__dict__, "input": os.path.abspath(item.input), "output": os.path.abspath(item.output)}
