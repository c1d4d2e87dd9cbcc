# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch command in Blender: parse, process every file (here or in workers), report,
and hand back an exit status on every path.

Entry points: `main_from_script` for `blender -b --python twist_refiner/batch.py -- ...` and
`python twist_refiner/batch.py -- ...` (the script passes the status to `sys.exit`, the only
way a `--python` script sets Blender's exit status), and `cli_command` for
`blender -c twist_refiner ...` (Blender exits with the integer it returns).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NoReturn

import bpy

from .. import CLI_ID
from . import arguments, files, formats, job, pool, report
from .arguments import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE

SCRIPT = Path(__file__).resolve().parent.parent / "batch.py"


def _interrupt(signum, frame):
    job.interrupted.set()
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


def run(argv: list[str], prog: str = arguments.PROG) -> int:
    """The batch command: parse `argv` (the arguments after `--`), process, report.

    Ends with the empty factory file loaded, so what Blender does at exit never depends on
    the last input (a .blend with a Python driver makes 4.5's module hang in its teardown).
    """
    job.interrupted.clear()
    try:
        with _interrupts_raise():
            if len(argv) == 2 and argv[0] == pool.WORKER_FLAG:
                return pool.run_worker(argv[1], job.process)
            return _run(argv, prog)
    except KeyboardInterrupt:
        print("Interrupted: no partial output files were left.", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        formats.empty_file()


def _run(argv: list[str], prog: str) -> int:
    parser = arguments.build_parser(prog)
    try:
        request = arguments.validate(parser.parse_args(argv))
        items = files.collect(request.inputs, request.output_dir, request.recursive)
        if not items:
            raise arguments.UsageError(
                "no .bvh, .fbx or .blend files found in the inputs"
                + ("" if request.recursive else " (sub-folders need --recursive)")
            )
    except SystemExit as exc:  # argparse: --help (0) or a bad argument (2)
        return EXIT_USAGE if exc.code else EXIT_OK
    except arguments.UsageError as exc:
        return arguments.print_usage_error(parser, str(exc))
    return _process_all(request, items)


def _process_all(request: arguments.Request, items: list[files.Item]) -> int:
    """Process the items, print a line per file and the totals; write the report, also when
    interrupted (the files not done are listed as such)."""
    finished: dict[int, report.FileRecord] = {}

    def emit(index: int, record: report.FileRecord) -> None:
        finished[index] = record
        print(report.progress_line(len(finished), len(items), record), flush=True)

    t0 = time.perf_counter()
    jobs = min(request.jobs, len(items))
    if not request.options.detect_only:
        files.remove_temps(items)  # a killed run's leftovers
    try:
        if jobs > 1:
            pool.run_parallel(items, request.options, jobs, _worker_command(), emit)
        else:
            for i, item in enumerate(items):
                emit(i, job.process(item, request.options))
    except KeyboardInterrupt:
        _finish(request, items, finished, jobs, time.perf_counter() - t0, interrupted=True)
        raise
    return _finish(request, items, finished, jobs, time.perf_counter() - t0, interrupted=False)


def _finish(request, items, finished, jobs: int, wall: float, *, interrupted: bool) -> int:
    """Write the report and the last line; the exit status of a run that was not interrupted."""
    records = [finished.get(i) or report.FileRecord.interrupted(it.input, it.format) for i, it in enumerate(items)]
    summary = report.summarize(records, wall, interrupted=interrupted)
    if request.report:
        settings = {
            **request.options.to_json(),
            "jobs": jobs,
            "output": str(request.output_dir),
            "recursive": request.recursive,
        }
        document = report.run_report(bpy.app.version_string, settings, records, summary)
        files.write_json_atomic(Path(request.report), document)
    print(report.done_line(summary, wall, request.report), flush=True)
    return EXIT_OK if summary["ok"] == summary["files"] else EXIT_FAILED


def _worker_command() -> list[str]:
    """How to start the batch script in a new process of the same Blender."""
    if bpy.app.binary_path:
        # Inside a Blender binary: factory start-up so an installed copy of the add-on
        # does not register beside the one the script loads from its own folder.
        return [bpy.app.binary_path, "-b", "--factory-startup", "--python", str(SCRIPT), "--"]
    return [sys.executable, str(SCRIPT), "--"]


def _no_traceback(call: Callable[[], int], prog: str) -> int:
    """Run an entry point so that every way out is an exit status and a message."""
    try:
        return call()
    except KeyboardInterrupt:
        print("Interrupted: no partial output files were left.", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        print(f"{prog}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED


def _script_argv() -> list[str]:
    argv = sys.argv
    return argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]


def main_from_script() -> int:
    """Entry point for `blender -b --python batch.py -- ...` and `python batch.py -- ...`.

    Registers the add-on if no copy of it is registered yet, and always unregisters what
    it registered: 4.2 crashes and 4.5 hangs at exit with Python classes registered.
    """
    from .. import register, unregister

    def main() -> int:
        registered_here = "twist_refiner" not in bpy.types.Scene.bl_rna.properties  # the scene settings
        if registered_here:
            register()
        try:
            return run(_script_argv())
        finally:
            if registered_here:
                unregister()

    return _no_traceback(main, arguments.PROG)


def exit_now(status: int) -> NoReturn:
    """End the script's process with `status`, without Blender's teardown (which can hang);
    the one thing that teardown does for us, removing its session temp folder, is done here."""
    session = Path(bpy.app.tempdir)
    if session.name.startswith("blender_"):
        shutil.rmtree(session, ignore_errors=True)
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(status)


def cli_command(argv: list[str]) -> int:
    """`blender -c twist_refiner ...`: Blender exits with the status returned here."""
    prog = f"blender -c {CLI_ID}"
    return _no_traceback(lambda: run(list(argv), prog=prog), prog)
