# SPDX-License-Identifier: GPL-3.0-or-later
"""Parallel runs: shares of the files in worker processes, each one a Blender of its own.

Without Blender: the parent is given the command that starts a worker, and a worker is given
the per-file job. Workers append one JSON line per finished file to a partial report, so
the parent can print progress as files finish and knows which files a dead worker left.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .arguments import EXIT_INTERRUPTED, EXIT_OK, Options
from .files import Item, remove_temps
from .report import FileRecord

WORKER_FLAG = "--twist-refiner-worker"
"""`batch.py -- --twist-refiner-worker JOB.json`: how the parent starts a worker (internal)."""

EXIT_GRACE = 20.0
"""Seconds a worker that has reported every file of its share gets to exit before it is killed
(Blender's module can hang in its own teardown; nothing of the worker's is lost by then)."""

PARENT_POLL = 0.5
"""Seconds between a worker's checks that its parent is still there."""

WORKER_POLL = 0.05
"""Seconds between the parent's looks at its workers: a short run is not kept waiting for the last look."""

Emit = Callable[[int, FileRecord], None]
"""`emit(index, record)`: called in the parent as each file finishes."""


def shares(items: list[Item], jobs: int) -> list[list[int]]:
    """Split item indices into `jobs` shares of similar total size (largest first)."""
    sizes = [os.path.getsize(it.input) if it.problem is None and os.path.isfile(it.input) else 0 for it in items]
    out: list[list[int]] = [[] for _ in range(jobs)]
    load = [0] * jobs
    for i in sorted(range(len(items)), key=lambda k: -sizes[k]):
        j = load.index(min(load))
        out[j].append(i)
        load[j] += sizes[i] + 1
    return [sorted(s) for s in out if s]


@dataclass
class _Worker:
    proc: subprocess.Popen
    share: list[int]  # indices into the item list
    partial: Path  # JSON lines: {"index": i, "record": {...}} per finished file
    log: Path
    read: int = 0  # lines of `partial` already taken
    offset: int = 0  # bytes of `partial` already taken
    since: float = field(default_factory=time.monotonic)  # start, or the last record taken
    timed_out: bool = False

    def watch(self, timeout: float | None) -> None:
        """Kill a worker that has reported its whole share and still has not exited, or that
        has spent longer than `timeout` on one file."""
        if self.proc.poll() is not None:
            return
        waited = time.monotonic() - self.since
        if self.read == len(self.share) and waited > EXIT_GRACE:
            self.proc.kill()
        elif self.read < len(self.share) and timeout is not None and waited > timeout:
            self.timed_out = True
            self.proc.kill()

    def take_finished(self, records: list[FileRecord | None], emit: Emit) -> None:
        """Take the records written since the last call (read from where the last one stopped, so a
        long run's poll does not read its whole partial report again)."""
        if not self.partial.exists():
            return
        with open(self.partial, "rb") as f:
            f.seek(self.offset)
            new = f.read()
        end = new.rfind(b"\n") + 1  # a last line without its newline is still being written
        if not end:
            return
        self.offset += end
        self.since = time.monotonic()
        for line in new[:end].decode("utf-8").split("\n")[:-1]:
            entry = json.loads(line)
            index, record = entry["index"], FileRecord.from_json(entry["record"])
            records[index] = record
            emit(index, record)
            self.read += 1

    def death_note(self) -> str:
        """Why the files this worker did not finish failed: its exit code and last log line."""
        lines = self.log.read_text(errors="replace").strip().splitlines()
        return f"the worker process ended (exit code {self.proc.returncode}) before this file was done" + (
            f": {lines[-1]}" if lines else ""
        )


def _start(workdir: Path, n: int, share: list[int], items: list[Item], options: Options, command: list[str]) -> _Worker:
    """Write worker `n`'s job file and start it."""
    job, partial, log = workdir / f"job{n}.json", workdir / f"partial{n}.jsonl", workdir / f"worker{n}.log"
    job.write_text(
        json.dumps(
            {
                "items": [items[i].__dict__ for i in share],
                "indices": share,
                "options": options.to_json(),
                "partial": str(partial),
                "parent": os.getpid(),
            }
        )
    )
    # The worker's own temp folder inside the run's: what it leaves there (Blender's session
    # folder, when it is stopped before it can remove it) goes with the run's folder.
    scratch = workdir / f"tmp{n}"
    scratch.mkdir()
    env = {**os.environ, "TMPDIR": str(scratch)}
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [*command, WORKER_FLAG, str(job)], stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env
        )
    return _Worker(proc, share, partial, log)


def run_parallel(
    items: list[Item], options: Options, jobs: int, command: list[str], emit: Emit, timeout: float | None = None
) -> list[FileRecord]:
    """Process the items in `jobs` worker processes started with `command`. A file that takes
    longer than `timeout` seconds is stopped and reported; the rest of its share goes on."""
    records: list[FileRecord | None] = [None] * len(items)
    workdir = Path(tempfile.mkdtemp(prefix="twist_refiner_batch_"))
    workers: list[_Worker] = []
    try:
        todo = shares(items, jobs)
        while todo:
            batch = [_start(workdir, len(workers) + n, share, items, options, command) for n, share in enumerate(todo)]
            workers += batch
            while any(w.proc.poll() is None for w in batch):
                for w in batch:
                    w.take_finished(records, emit)
                    w.watch(timeout)
                time.sleep(WORKER_POLL)
            todo = [rest for w in batch if (rest := _settle(w, items, records, emit, timeout))]
        return records
    except KeyboardInterrupt:
        for w in workers:
            if w.proc.poll() is None:
                w.proc.terminate()  # the worker cleans its temp file and stops
        for w in workers:
            with contextlib.suppress(subprocess.TimeoutExpired):
                w.proc.wait(timeout=15)
        raise
    finally:
        for w in workers:
            if w.proc.poll() is None:
                w.proc.kill()
                w.proc.wait()
        remove_temps(items, [w.proc.pid for w in workers])
        shutil.rmtree(workdir, ignore_errors=True)


def _settle(w: _Worker, items: list[Item], records: list, emit: Emit, timeout: float | None) -> list[int]:
    """Record what an ended worker left undone; returns the files to give a new worker (the
    rest of a share whose worker was stopped on a file that took too long)."""
    w.take_finished(records, emit)
    left = [i for i in w.share if records[i] is None]
    if w.timed_out and left:
        stuck, left = left[0], left[1:]
        why = f"stopped: it took longer than --timeout {timeout:g} s"
        records[stuck] = FileRecord.failed(items[stuck].input, items[stuck].format, why)
        emit(stuck, records[stuck])
        return left
    for i in left:
        records[i] = FileRecord.failed(items[i].input, items[i].format, w.death_note())
        emit(i, records[i])
    return []


def _stop_with_parent(parent: int) -> None:
    """SIGTERM this worker (it cleans up and stops, as on Ctrl-C) once its parent is gone, even
    killed with SIGKILL: a watcher thread sees the worker handed to another parent process."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(EXIT_GRACE)  # stuck in Blender's C code: end without it (the next run removes the temp)
        os._exit(EXIT_INTERRUPTED)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def run_worker(job_path: str, process: Callable[[Item, Options], FileRecord]) -> int:
    """Process a share of the files, appending one JSON line per file to the partial report."""
    job = json.loads(Path(job_path).read_text())
    _stop_with_parent(job["parent"])
    options = Options.from_json(job["options"])
    with open(job["partial"], "a", encoding="utf-8") as out:
        for index, data in zip(job["indices"], job["items"], strict=True):
            record = process(Item(**data), options)
            out.write(json.dumps({"index": index, "record": record.to_json()}) + "\n")
            out.flush()
    return EXIT_OK
