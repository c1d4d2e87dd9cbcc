# SPDX-License-Identifier: GPL-3.0-or-later
"""Throughput of the headless batch: files and frames per second for --jobs 1 and --jobs 2.

    .venvs/bpy45/bin/python benchmarks/batch_speed.py [--limit N] [--jobs 1 2] [--clean]

Runs `python twist_refiner/batch.py -- FOLDER --output TMP --report TMP/report.json` exactly
as a user would, over the CMU clips in ../shared/data/cmu (all 98 by default). By default
each clip first gets injected twist errors (seeded, as in the tests), so every file is
really corrected and written; --clean runs the clips as they are. Prints wall time,
files/s, frames/s and the share of the per-file time spent in import, engine and export
(from the batch's own report).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from twist_refiner.core import bvh as B  # noqa: E402
from twist_refiner.core import sample  # noqa: E402

CMU = REPO.parent / "shared" / "data" / "cmu"


def prepare(files: list[Path], folder: Path, inject: bool) -> None:
    """Copy (or corrupt, with seeded twist errors) the clips into `folder`."""
    for k, path in enumerate(files):
        if inject:
            clip = B.read(path)
            twisted, _errors, columns = sample.with_twist_errors(clip, np.random.default_rng(k))
            B.write(folder / path.name, twisted, columns)
        else:
            shutil.copy(path, folder / path.name)


def run(folder: Path, jobs: int, work: Path) -> dict:
    out = work / f"out_jobs{jobs}"
    report = work / f"report_jobs{jobs}.json"
    command = [
        sys.executable,
        "twist_refiner/batch.py",
        "--",
        str(folder),
        "--output",
        str(out),
        "--jobs",
        str(jobs),
        "--report",
        str(report),
        "--overwrite",
    ]
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    if result.returncode not in (0, 1):
        raise SystemExit(f"batch failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    data = json.loads(report.read_text())
    shutil.rmtree(out, ignore_errors=True)
    return data


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--limit", type=int, default=0, help="only the first N clips (default: all)")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="job counts to measure (default 1 2)")
    parser.add_argument("--clean", action="store_true", help="run the clips unchanged instead of with injected errors")
    args = parser.parse_args()
    if not CMU.is_dir():
        print(f"skipped: no CMU clips at {CMU}")
        return 0
    files = sorted(CMU.glob("*.bvh"))
    if args.limit:
        files = files[: args.limit]
    import bpy

    env_user = tempfile.mkdtemp(prefix="twist_refiner_bench_user_")
    os.environ.setdefault("BLENDER_USER_RESOURCES", env_user)
    work = Path(tempfile.mkdtemp(prefix="twist_refiner_bench_"))
    try:
        folder = work / "clips"
        folder.mkdir()
        prepare(files, folder, inject=not args.clean)
        frames = sum(B.read(folder / f.name).frame_count for f in files)
        print(
            f"Blender {bpy.app.version_string}, {len(files)} CMU clips, {frames} frames, "
            f"{'clips as they are' if args.clean else 'with injected twist errors'}, {os.cpu_count()} CPUs"
        )
        print(
            f"{'jobs':>4} {'wall s':>7} {'files/s':>8} {'frames/s':>9} {'ok':>4} {'intervals':>9}  "
            "import / engine / export share"
        )
        for jobs in args.jobs:
            data = run(folder, jobs, work)
            s = data["summary"]
            split = s["seconds"]
            busy = split["import"] + split["engine"] + split["export"]
            shares = " / ".join(f"{100 * split[k] / busy:4.1f}%" for k in ("import", "engine", "export"))
            print(
                f"{jobs:>4} {s['wall_seconds']:7.1f} {s['files_per_second']:8.2f} {s['frames_per_second']:9.0f} "
                f"{s['ok']:>4} {s['intervals']:>9}  {shares}"
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(env_user, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
