# SPDX-License-Identifier: GPL-3.0-or-later
"""Parallel runs: the files in worker processes, each one a Blender of its own.

Without Blender: the parent is given the command that starts a worker, and a worker is given
the per-file job. Each worker walks its share of the files, then the others' from their ends,
and takes a file by claiming it (a file created in the run's folder that only one process can
create), so one that is done early takes what the others would reach last. Workers append one
JSON line per finished file to a partial report, so the parent can print progress as files
finish and knows which files a dead worker left. Where a file's job cannot crash the parent
(the BVH path needs no Blender), the parent takes files too instead of waiting for the workers.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from . import launch
from .arguments import EXIT_INTERRUPTED, EXIT_OK, Options
from .files import Item, remove_temps
from .launch import CLAIMS
from .report import FileRecord

EXIT_GRACE = 20.0
"""Seconds a worker whose parent is gone gets to stop cleanly before it ends itself."""

PARENT_POLL = 0.5
"""Seconds between a worker's checks that its parent is still there."""

WORKER_POLL = 0.05
"""Seconds between the parent's looks at its workers: a short run is not kept waiting for the last look."""

Emit = Callable[[int, FileRecord], None]
"""`emit(index, record)`: called in the parent as each file finishes."""


def shares(items: list[Item], jobs: int, among: list[int] | None = None) -> list[list[int]]:
    """Split item indices (all, or those `among`) into `jobs` shares of similar total size, each largest first."""
    among = list(range(len(items))) if among is None else among
    sizes = {
        i: os.path.getsize(items[i].input) if items[i].problem is None and os.path.isfile(items[i].input) else 0
        for i in among
    }
    out: list[list[int]] = [[] for _ in range(jobs)]
    load = [0] * jobs
    for i in sorted(among, key=lambda k: -sizes[k]):
        j = load.index(min(load))
        out[j].append(i)
        load[j] += sizes[i] + 1
    return [s for s in out if s]


def orders(items: list[Item], jobs: int, among: list[int]) -> list[list[int]]:
    """Each taker's order of the files: its own share, largest first, then the others' from their ends,
    so that what is left to take from another at the end is its smallest files. One taker has nothing
    to balance: it walks the files as listed, as a run in one process does."""
    if jobs == 1:
        return [list(among)]
    own = shares(items, jobs, among)
    return [
        share + [i for k, other in enumerate(own) if k != n for i in reversed(other)] for n, share in enumerate(own)
    ]


def claim(claims: Path, index: int, who: int) -> bool:
    """Take file `index` for taker `who` (0: the parent); False when another has taken it."""
    try:
        fd = os.open(claims / str(index), os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        f.write(str(who))
    return True


def _claimed(claims: Path) -> dict[int, int]:
    """File index -> the taker that claimed it (-1 while its claim is being written)."""
    return {int(p.name): int(p.read_text() or -1) for p in claims.iterdir()}


@dataclass
class _Worker:
    proc: subprocess.Popen
    who: int  # its claims' mark
    order: list[int]  # the files it may take, in its order
    partial: Path  # JSON lines: {"index": i, "record": {...}} per finished file, then {"done": true}
    log: Path
    offset: int = 0  # bytes of `partial` already taken
    done: bool = False  # it has walked all its files
    since: float = field(default_factory=time.monotonic)  # start, or the last record taken
    timed_out: bool = False

    def watch(self, timeout: float | None) -> None:
        """Kill a worker that has walked all its files, or that has spent longer than `timeout` on one file.

        Once a worker has written its last line, every file it took is written and recorded:
        its exit (Blender's teardown, which can take long or hang) has nothing left to give."""
        if self.proc.poll() is not None:
            return
        if self.done:
            self.proc.kill()
        elif timeout is not None and time.monotonic() - self.since > timeout:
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
            if entry.get("done"):
                self.done = True
                continue
            index, record = entry["index"], FileRecord.from_json(entry["record"])
            records[index] = record
            emit(index, record)

    def death_note(self) -> str:
        """Why the files this worker did not finish failed: its exit code and last log line."""
        lines = self.log.read_text(errors="replace").strip().splitlines()
        return f"the worker process ended (exit code {self.proc.returncode}) before this file was done" + (
            f": {lines[-1]}" if lines else ""
        )


def _start(
    workdir: Path,
    n: int,
    order: list[int],
    items: list[Item],
    options: Options,
    command: list[str],
    early: launch.Early | None = None,
) -> _Worker:
    """Write worker `n`'s job file (the files it may take, in its order) and hand it to the worker
    started early with that number, or start one."""
    job, partial = workdir / f"job{n}.json", workdir / f"partial{n}.jsonl"
    job.write_text(
        json.dumps(
            {
                "items": [items[i].__dict__ for i in order],
                "indices": order,
                "who": n,
                "claims": str(workdir / CLAIMS),
                "options": options.to_json(),
                "partial": str(partial),
                "parent": os.getpid(),
            }
        )
    )
    proc = (early.take(n, job) if early is not None else None) or launch.launch(workdir, n, command, str(job))
    return _Worker(proc, n, order, partial, workdir / f"worker{n}.log")


def run_parallel(
    items: list[Item],
    options: Options,
    jobs: int,
    command: list[str],
    emit: Emit,
    timeout: float | None = None,
    own: Callable[[Item, Options], FileRecord] | None = None,
    early: launch.Early | None = None,
) -> list[FileRecord]:
    """Process the items in `jobs` takers: worker processes started with `command` (those started
    `early` with it, first), and, with `own` (the per-file job, where it cannot crash the parent)
    and no `timeout`, the parent itself as one of them. A file that takes longer than `timeout`
    seconds is stopped and reported; the others go on."""
    records: list[FileRecord | None] = [None] * len(items)
    if early is not None and early.command != command:
        early.stop()  # started for the BVH path, and these files go through Blender
        early = None
    workdir = early.workdir if early is not None else launch.run_folder()
    workers: list[_Worker] = []
    takes = own is not None and timeout is None
    try:
        todo = list(range(len(items)))
        while todo:
            plan = orders(items, min(jobs, len(todo)), todo)
            mine = plan.pop(0) if takes and len(plan) > 1 else []
            batch = [
                _start(workdir, len(workers) + n + 1, order, items, options, command, early)
                for n, order in enumerate(plan)
            ]
            if early is not None:
                early.release()  # those started for more files than the run has
            workers += batch
            for index in mine:
                _look(batch, records, emit, timeout)
                if claim(workdir / CLAIMS, index, 0):
                    records[index] = own(items[index], options)
                    emit(index, records[index])
            while alive := [w for w in batch if w.proc.poll() is None]:
                _look(batch, records, emit, timeout)
                with contextlib.suppress(subprocess.TimeoutExpired):  # back at once when it ends
                    alive[0].proc.wait(timeout=WORKER_POLL)
            todo = _settle(batch, items, records, emit, timeout, workdir / CLAIMS)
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


def _look(batch: list[_Worker], records: list, emit: Emit, timeout: float | None) -> None:
    for w in batch:
        w.take_finished(records, emit)
        w.watch(timeout)


def _settle(batch: list[_Worker], items: list[Item], records: list, emit: Emit, timeout, claims: Path):
    """Record what the ended workers left undone; returns the files to give new workers (those
    nobody took because every worker left was stopped on a file that took too long)."""
    for w in batch:
        w.take_finished(records, emit)
    if all(r is not None for r in records):
        return []
    claimed = _claimed(claims)
    for w in batch:
        mine = sorted(i for i, who in claimed.items() if who == w.who and records[i] is None)
        if w.timed_out and not mine:  # stopped while it started: the file it would have taken is the one stopped
            mine = [i for i in w.order if records[i] is None and i not in claimed][:1]
            claimed.update(dict.fromkeys(mine, w.who))
        for i in mine:
            why = f"stopped: it took longer than --timeout {timeout:g} s" if w.timed_out else w.death_note()
            records[i] = FileRecord.failed(items[i].input, items[i].format, why)
            emit(i, records[i])
    left = [i for i, r in enumerate(records) if r is None]
    if left and not any(w.timed_out for w in batch):  # no worker could take them: they end as the last one did
        for i in left:
            records[i] = FileRecord.failed(items[i].input, items[i].format, batch[-1].death_note())
            emit(i, records[i])
        return []
    return left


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


def run_worker(argument: str, process: Callable[[Item, Options], FileRecord]) -> int:
    """Process the files of a job (its file, or the path sent on stdin) that no other taker has
    claimed, appending one JSON line per file to the partial report, and a last one when every
    file is done. A worker started early whose run needs it not ends at once."""
    job_path = launch.job_path(argument)
    if job_path is None:
        return EXIT_OK
    job = json.loads(Path(job_path).read_text())
    _stop_with_parent(job["parent"])
    options = Options.from_json(job["options"])
    claims = Path(job["claims"])
    with open(job["partial"], "a", encoding="utf-8") as out:
        for index, data in zip(job["indices"], job["items"], strict=True):
            if not claim(claims, index, job["who"]):
                continue
            record = process(Item(**data), options)
            out.write(json.dumps({"index": index, "record": record.to_json()}) + "\n")
            out.flush()
        out.write(json.dumps({"done": True}) + "\n")
    return EXIT_OK
