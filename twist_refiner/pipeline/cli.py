# SPDX-License-Identifier: GPL-3.0-or-later
"""`twist-refiner INPUT... --output DIR [options]`: the batch without Blender.

The console command a `pip install` of the repository gives. Same options, report and exit
statuses as the batch in Blender (`drive.run`, `arguments`, `report`, `pool`), with the BVH path
without Blender for every .bvh; .fbx and .blend files are reported as needing Blender.
`--jobs N` runs worker processes of this command, `--scheduler` a Dask cluster.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NoReturn

from . import launch

PROG = "twist-refiner"
ROOT = Path(__file__).resolve().parents[2]
"""The folder that holds the twist_refiner package (site-packages, or the repository)."""


def worker_command(items=None, options=None) -> list[str]:
    """This command in a new process of the same Python, with the same package (for any items)."""
    code = f"import sys; sys.path.insert(0, {str(ROOT)!r}); from twist_refiner.pipeline import cli; cli.worker_main()"
    return [sys.executable, "-c", code]


def worker_main() -> NoReturn:
    """A worker process: its job, then its end without the interpreter's teardown, since the
    parent waits for that end, often as the last thing of a run."""
    from . import drive

    drive.end_process(main())


def main(argv: list[str] | None = None) -> int:
    """The console command; returns its exit status. Its workers start first, so that their start
    overlaps this process's imports."""
    args = list(sys.argv[1:] if argv is None else argv)
    early = launch.start_early(args, worker_command())
    from . import bvh_direct, drive

    backend = drive.Backend(bvh_direct.process, worker_command, None, "worker processes")
    return drive.no_traceback(lambda: drive.run(args, PROG, backend, early), PROG)


if __name__ == "__main__":
    sys.exit(main())
