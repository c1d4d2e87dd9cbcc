# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch's run, whichever program runs it: parse, collect, process every file (here, in
worker processes or on a cluster), print progress, write the report, and hand back an exit
status on every path.

Without Blender. What differs between the batch in Blender (`run`) and the console command
without it (`cli`) is a `Backend`: the per-file job, the command that starts a worker, and the
Blender version the report names.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from . import arguments, files, launch, pool, progress, report, review_file, steps
from .arguments import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, Options


@dataclass(frozen=True)
class Backend:
    """How this program processes a file and starts a worker process."""

    process: Callable[[files.Item, Options], report.FileRecord]
    worker_command: Callable[[list[files.Item], Options], list[str]]  # for these items; the flag and job follow
    blender: str | None  # the Blender version, for the report (None without Blender)
    worker_noun: str = "Blender processes"  # what --jobs starts, for --help
    finish: Callable[[], None] | None = None  # called as the run ends, on every path
    # Whether the parent may take files of a parallel run itself: only where no file's job can
    # crash it (a worker's crash costs its file; the parent's, the whole run).
    parent_takes: Callable[[list[files.Item], Options], bool] = lambda items, options: True


def _interrupt(signum, frame):
    steps.interrupted.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def _interrupts_raise() -> Iterator[None]:
    """Ctrl-C and SIGTERM raise KeyboardInterrupt while the run lasts.

    A real Blender binary handles SIGINT in C: `signal.getsignal` then gives None, which
    cannot be installed again, so the default action is restored in its place.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in saved:
        signal.signal(s, _interrupt)
    try:
        yield
    finally:
        for s, handler in saved.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


def run(argv: list[str], prog: str, backend: Backend, early: launch.Early | None = None) -> int:
    """The batch command: parse `argv` (the arguments after `--`), process, report. `early`: the
    workers the entry point started from the arguments, which the run takes or stops."""
    steps.interrupted.clear()
    try:
        with _interrupts_raise():
            if len(argv) == 2 and argv[0] == launch.WORKER_FLAG:
                return pool.run_worker(argv[1], backend.process)
            return _run(argv, prog, backend, early)
    except KeyboardInterrupt:
        print("Interrupted: no partial output files were left.", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if early is not None:
            early.stop()
        if backend.finish is not None:
            backend.finish()


def _run(argv: list[str], prog: str, backend: Backend, early: launch.Early | None) -> int:
    parser = arguments.build_parser(prog, backend.worker_noun)
    try:
        request = arguments.validate(parser.parse_args(argv))
        if request.options.bvh_through_blender and backend.blender is None:
            raise arguments.UsageError("--bvh-through-blender needs Blender: run the batch in Blender")
        items = files.collect(request.inputs, request.output_dir, request.recursive)
        if not items:
            raise arguments.UsageError(
                "no .bvh, .fbx or .blend files found in the inputs"
                + ("" if request.recursive else " (sub-folders need --recursive)")
            )
        stray = review_file.not_among_inputs(request.options.review, [it.input for it in items])
        if stray:
            raise arguments.UsageError(f"--review: {stray}")
        client = None
        if request.scheduler:
            from . import cluster  # imports the optional `distributed` package

            client = cluster.connect(request.scheduler)
    except SystemExit as exc:  # argparse: --help (0) or a bad argument (2)
        return EXIT_USAGE if exc.code else EXIT_OK
    except arguments.UsageError as exc:
        return arguments.print_usage_error(parser, str(exc))
    return _process_all(request, items, backend, client, early)


def _process_all(
    request: arguments.Request, items: list[files.Item], backend: Backend, client, early: launch.Early | None
) -> int:
    """Process the items (on the cluster of `client`, if any), show progress and the totals;
    write the report, also when interrupted (the files not done are listed as such)."""
    finished: dict[int, report.FileRecord] = {}
    shown = progress.Progress(len(items), sys.stdout)

    def emit(index: int, record: report.FileRecord) -> None:
        finished[index] = record
        shown.emit(index, record)

    t0 = time.perf_counter()
    jobs = 1 if client is not None else min(request.jobs, len(items))
    # A job that cannot crash the parent needs no Blender, so no importer that could get stuck.
    parent_takes = backend.parent_takes(items, request.options)
    limit = request.time_limit(through_blender=not parent_takes)
    if not request.options.detect_only:
        files.remove_temps(items)  # a killed run's leftovers
    try:
        if client is not None:
            from . import cluster

            cluster.run_on_cluster(client, items, request.options, emit)
        elif jobs > 1 or limit is not None:  # a time limit is kept from outside the worker
            own = backend.process if parent_takes else None
            command = backend.worker_command(items, request.options)
            pool.run_parallel(items, request.options, jobs, command, emit, limit, own, early)
        else:
            if early is not None:
                early.stop()  # the run needs no worker: it ends now, not with the run
            for i, item in enumerate(items):
                emit(i, backend.process(item, request.options))
    except KeyboardInterrupt:
        shown.close()
        _finish(request, items, finished, time.perf_counter() - t0, backend, jobs=jobs, limit=limit, interrupted=True)
        raise
    shown.close()
    return _finish(
        request, items, finished, time.perf_counter() - t0, backend, jobs=jobs, limit=limit, interrupted=False
    )


def _finish(
    request, items, finished, wall: float, backend: Backend, *, jobs: int, limit: float | None, interrupted: bool
) -> int:
    """Write the report (with the takers and the per-file time limit the run had) and the last line;
    the exit status of a run that was not interrupted."""
    records = [finished.get(i) or report.FileRecord.interrupted(it.input, it.format) for i, it in enumerate(items)]
    summary = report.summarize(records, wall, interrupted=interrupted)
    if request.report:
        settings = {
            **request.options.to_json(),
            "jobs": jobs,
            "scheduler": request.scheduler,
            "output": str(request.output_dir),
            "recursive": request.recursive,
            "timeout": limit,
        }
        document = report.run_report(backend.blender, settings, records, summary)
        files.write_json_atomic(Path(request.report), document)
    print(report.done_line(summary, wall, request.report), flush=True)
    return EXIT_OK if summary["ok"] == summary["files"] else EXIT_FAILED


def no_traceback(call: Callable[[], int], prog: str) -> int:
    """Run an entry point so that every way out is an exit status and a message."""
    try:
        return call()
    except KeyboardInterrupt:
        print("Interrupted: no partial output files were left.", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        print(f"{prog}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED


def end_process(status: int) -> NoReturn:
    """End this process with `status` once its output is flushed, without the interpreter's
    teardown: everything the run wrote is closed by then, and the teardown takes time (freeing
    the modules, some 20 ms) or, in Blender, can hang."""
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(status)
