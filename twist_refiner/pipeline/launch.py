# SPDX-License-Identifier: GPL-3.0-or-later
"""Starting worker processes, and starting them early.

A worker of the BVH path spends its first 0.15-0.2 s of CPU on its start (a Python, numpy, this
package). Started when the run has found its files, that start came out of the run's time on the
second core; started as the program itself starts, from the arguments alone, it overlaps the
parent's own start (Blender's module or numpy, and this package), and the worker waits, imported,
for its job. The guess costs little when wrong: a worker the run does not take is stopped unused.
This module imports only the standard library, so it runs before anything heavy is loaded.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

WORKER_FLAG = "--twist-refiner-worker"
"""`... --twist-refiner-worker JOB.json`: how the parent starts a worker (internal); with `-` for
JOB.json the worker reads its job's path from stdin, and ends at once when stdin closes first."""

FROM_STDIN = "-"

CLAIMS = "claims"
"""The run folder's folder of claims, one file per file taken (`pool.claim`)."""


def run_folder() -> Path:
    """A new folder for one parallel run: jobs, claims, partial reports, logs and workers' temp files."""
    workdir = Path(tempfile.mkdtemp(prefix="twist_refiner_batch_"))
    (workdir / CLAIMS).mkdir()
    return workdir


def launch(workdir: Path, n: int, command: list[str], job: str) -> subprocess.Popen:
    """Start worker `n` with `command`, its output in the run's folder; `job` is its job file's path,
    or FROM_STDIN for a worker that waits for it."""
    # The worker's own temp folder inside the run's: what it leaves there (Blender's session
    # folder, when it is stopped before it can remove it) goes with the run's folder.
    scratch = workdir / f"tmp{n}"
    scratch.mkdir(exist_ok=True)  # an early worker that died left its own
    env = {**os.environ, "TMPDIR": str(scratch)}
    stdin = subprocess.PIPE if job == FROM_STDIN else subprocess.DEVNULL
    with open(workdir / f"worker{n}.log", "wb") as out:
        return subprocess.Popen([*command, WORKER_FLAG, job], stdin=stdin, stdout=out, stderr=out, env=env)


def job_path(argument: str) -> str | None:
    """The worker's job file: its argument, or the line the parent sends (None: not needed after all)."""
    if argument != FROM_STDIN:
        return argument
    return sys.stdin.readline().strip() or None


@dataclass
class Early:
    """Workers started before the run knew its files, by number, each waiting on stdin for its job."""

    command: list[str]
    workdir: Path
    waiting: dict[int, subprocess.Popen] = field(default_factory=dict)

    def take(self, n: int, job: Path) -> subprocess.Popen | None:
        """Worker `n`, handed `job`; None when it was not started or has died meanwhile."""
        proc = self.waiting.pop(n, None)
        if proc is None:
            return None
        try:
            proc.stdin.write(f"{job}\n".encode())
            proc.stdin.close()
            return proc
        except OSError:
            proc.kill()
            proc.wait()
            return None

    def release(self) -> None:
        """Stop the workers no run took; the run folder stays, for a run that took some."""
        for proc in self.waiting.values():
            proc.kill()
            proc.wait()
        self.waiting = {}

    def stop(self) -> None:
        """Stop the workers no run took and remove the run folder (a run that took some removes it too)."""
        self.release()
        shutil.rmtree(self.workdir, ignore_errors=True)


def script_arguments(argv: list[str]) -> list[str]:
    """The batch's arguments in a script's `sys.argv`: those after `--` (Blender's own come before)."""
    return argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]


def asked_workers(argv: list[str]) -> int:
    """How many workers beside the parent `argv` asks for on the BVH path (`--jobs N`: N - 1), read
    before the arguments are checked: 0 for anything else (a cluster, files through Blender, an
    argument it cannot read). The check itself is `arguments.validate`'s."""
    guess = argparse.ArgumentParser(add_help=False, allow_abbrev=False, exit_on_error=False)
    guess.add_argument("--jobs", "-j", type=int, default=1)
    guess.add_argument("--scheduler")
    guess.add_argument("--bvh-through-blender", action="store_true")
    try:
        args, _ = guess.parse_known_args(argv)
    except (argparse.ArgumentError, SystemExit):
        return 0
    if args.scheduler is not None or args.bvh_through_blender:
        return 0
    return max(0, min(args.jobs, os.cpu_count() or 1) - 1)


def start_early(argv: list[str], command: list[str]) -> Early | None:
    """The workers `argv` asks for, started now with `command`; None when it asks for none."""
    count = asked_workers(argv)
    if not count:
        return None
    early = Early(command, run_folder())
    early.waiting = {n: launch(early.workdir, n, command, FROM_STDIN) for n in range(1, count + 1)}
    return early
