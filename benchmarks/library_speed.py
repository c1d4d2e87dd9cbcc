# SPDX-License-Identifier: GPL-3.0-or-later
"""Whole libraries: the BVH path without Blender against the Blender path, side by side in one run.

    .venvs/bpy45/bin/python benchmarks/library_speed.py [--limit N] [--rounds 3] [--pairs 3] [--repeat 10] [--no-dask]

Over the CMU clips in ../shared/data/cmu (all 98 by default, each with seeded injected
twist errors, as the tests draw them), every run exactly as a user starts it:
1. `batch.py --bvh-through-blender --jobs 1` (Blender's importer) and `batch.py --jobs 1`
   (the BVH path): files/s and their ratio;
2. the BVH path at `--jobs 2` against `--jobs 1`, and two `--jobs 1` runs at once against one
   alone: what the machine itself gives two processes that share nothing (where its two CPUs
   share a physical core, or the host is busy, that is well under 2x), the most --jobs 2 can reach;
   1 and 2 in ROUNDS rounds: a Blender path run, then PAIRS times the BVH path at --jobs 1, at
   --jobs 2 and twice at once, in turn, so that a drift of the machine's speed (here it can change
   a run by a quarter within minutes) falls on the runs compared alike; every ratio is printed,
   then their medians; each run also prints the CPU time other processes on the machine used
   meanwhile;
3. peak RSS of the batch process (`--jobs 1`) over the clips, and over the same clips listed
   REPEAT times (REPEAT folders of links, `--recursive`): memory must stay flat; then those files
   at `--jobs 2`, where a worker's start weighs less than on 98 clips;
4. the `twist-refiner` command on a Dask cluster started here (a scheduler and two workers on
   127.0.0.1, from .venvs/dask), its files/s, and whether its outputs are byte for byte the
   local run's; then over the REPEAT-times list, where the client's start and connection weigh
   less.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from twist_refiner.core import bvh as B  # noqa: E402
from twist_refiner.core import sample  # noqa: E402

CMU = REPO.parent / "shared" / "data" / "cmu"
DASK_BIN = REPO / ".venvs" / "dask" / "bin"
# Run as modules, not through the `dask` script: a venv's scripts name the interpreter by the path it
# was installed through, which another clone sharing the cached venv may not have.
SCHEDULER, WORKER = "distributed.cli.dask_scheduler", "distributed.cli.dask_worker"


def prepare(files: list[Path], folder: Path) -> None:
    """The clips with seeded twist errors (one stream over the sorted clips, as the accuracy tests)."""
    rng = np.random.default_rng(0)
    folder.mkdir()
    for path in files:
        twisted, _errors, columns = sample.with_twist_errors(B.read(path), rng)
        B.write(folder / path.name, twisted, columns)


class Run(NamedTuple):
    report: dict
    rss: float  # the batch process's peak RSS, MB
    others: float | None  # CPU seconds other processes on this machine used meanwhile (None: not known here)
    cpu: float = 0.0  # CPU seconds the batch process used


def batch(args: list[str], out: Path, work: Path) -> Run:
    """Run the batch script."""
    return _finish(*_launch(args, out, work))


def side_by_side(args: list[str], outs: tuple[Path, Path], work: Path) -> tuple[Run, Run]:
    """Two runs of the batch script at once, each in its own process: what the machine gives two
    processes that share nothing, the most `--jobs 2` can reach on it."""
    started = [_launch(args, out, work) for out in outs]
    first, second = (_finish(*s) for s in started)
    if first.others is None or second.others is None:
        return first, second
    # Each ran while the other did: its "others" holds the other's CPU time.
    return first._replace(others=first.others - second.cpu), second._replace(others=second.others - first.cpu)


def _launch(args: list[str], out: Path, work: Path):
    report = work / f"{out.name}.json"
    command = [sys.executable, "twist_refiner/batch.py", "--", *args, "--output", str(out), "--report", str(report)]
    before = machine_cpu()
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return proc, report, before


def _finish(proc: subprocess.Popen, report: Path, before: float | None) -> Run:
    _, status, usage = os.wait4(proc.pid, 0)
    after = machine_cpu()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"batch failed ({proc.returncode}): {proc.stderr.read().decode()[-2000:]}")
    proc.stderr.close()
    cpu = usage.ru_utime + usage.ru_stime
    others = None if before is None or after is None else after - before - cpu
    return Run(json.loads(report.read_text()), usage.ru_maxrss / 1024.0, others, cpu)


def machine_cpu() -> float | None:
    """CPU seconds every process on this machine has used (Linux's /proc/stat), to tell a run that
    shared the cores with other work; None where it cannot be read."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    user, nice, system = (int(v) for v in fields[:3])
    return (user + nice + system) / os.sysconf("SC_CLK_TCK")


def digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*.bvh"))
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dask_cluster(work: Path, workers: int = 2):
    """A scheduler and `workers` workers on 127.0.0.1 (the Dask venv, this checkout on PYTHONPATH)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    address = f"tcp://127.0.0.1:{free_port()}"
    logs = open(work / "dask.log", "wb")  # noqa: SIM115 (closed below)
    start = {"stdout": logs, "stderr": subprocess.STDOUT, "env": env, "start_new_session": True}
    dask = [str(DASK_BIN / "python"), "-m"]
    port = address.rsplit(":", 1)[1]
    procs = [subprocess.Popen([*dask, SCHEDULER, "--host", "127.0.0.1", "--port", port, "--no-dashboard"], **start)]
    procs += [
        subprocess.Popen([*dask, WORKER, address, "--nthreads", "1", "--no-dashboard"], **start) for _ in range(workers)
    ]
    try:
        wait = (
            f"import distributed; c = distributed.Client({address!r}, timeout='60s'); "
            f"c.wait_for_workers({workers}, timeout=60); c.close()"
        )
        subprocess.run([str(DASK_BIN / "python"), "-c", wait], check=True, env=env, timeout=120)
        yield address, env
    finally:
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        logs.close()


def command_run(args: list[str], env: dict) -> float:
    """The `twist-refiner` command (the Dask venv's Python); returns its wall seconds."""
    t0 = time.perf_counter()
    result = subprocess.run(
        [str(DASK_BIN / "python"), "-m", "twist_refiner.pipeline.cli", *args], env=env, cwd=REPO, capture_output=True
    )
    wall = time.perf_counter() - t0
    if result.returncode not in (0, 1):
        raise SystemExit(f"twist-refiner failed ({result.returncode}): {result.stderr.decode()[-2000:]}")
    return wall


def rate(report: dict) -> float:
    return report["summary"]["files_per_second"]


def speed_rounds(clips: Path, work: Path, rounds: int, pairs: int) -> float:
    """`rounds` times: the Blender path once, then `pairs` times the BVH path at --jobs 1, at
    --jobs 2 and as two --jobs 1 runs at once, in turn; prints each run, the ratios (a round's BVH
    runs against its Blender run, each --jobs 2 run and each pair of runs at once against the
    --jobs 1 run before it) and their medians. Returns the BVH path's peak RSS at --jobs 1 (MB)."""
    print(f"{'round':<6} {'run':<28} {'wall s':>7} {'files/s':>8} {'peak RSS MB':>12} {'others CPU s':>13}")
    ratios, jobs, machine, rss = [], [], [], 0.0
    for k in range(rounds):
        blender = batch([str(clips), "--bvh-through-blender"], work / f"blender{k}", work)
        _show(k, "Blender path, --jobs 1", blender)
        shutil.rmtree(work / f"blender{k}", ignore_errors=True)
        for n in range(pairs):
            first, second = work / f"direct1_{k}_{n}", work / f"direct2_{k}_{n}"
            one = batch([str(clips)], first, work)
            two = batch([str(clips), "--jobs", "2"], second, work)
            apart = (work / f"apart_a_{k}_{n}", work / f"apart_b_{k}_{n}")
            at_once = side_by_side([str(clips)], apart, work)
            _show(k, "BVH path, --jobs 1", one)
            _show(k, "BVH path, --jobs 2", two)
            _show(k, "two --jobs 1 runs at once", at_once[0])
            _show(k, "", at_once[1])
            same = digests(first) == digests(second)
            ratios.append(rate(one.report) / rate(blender.report))
            jobs.append(rate(two.report) / rate(one.report))
            machine.append(sum(rate(r.report) for r in at_once) / rate(one.report))
            rss = one.rss
            print(
                f"{'':<6} {ratios[-1]:.1f}x the Blender path; --jobs 2 {jobs[-1]:.2f}x --jobs 1, two runs at once "
                f"{machine[-1]:.2f}x; same files: {same}"
            )
            for folder in (second, *apart):
                shutil.rmtree(folder, ignore_errors=True)
            if (k, n) != (0, 0):
                shutil.rmtree(first, ignore_errors=True)
    print(f"BVH path / Blender path at --jobs 1, median of {len(ratios)}: {np.median(ratios):.1f}x (goal 10x)")
    print(f"BVH path --jobs 2 / --jobs 1, median of {len(jobs)}: {np.median(jobs):.2f}x (goal 1.8x)")
    print(
        f"two --jobs 1 runs at once / one alone, median of {len(machine)}: {np.median(machine):.2f}x "
        f"(what this machine gives two processes); --jobs 2 reaches {np.median(np.divide(jobs, machine)):.0%} of it"
    )
    return rss


def _show(k: int, label: str, run: Run) -> None:
    others = f"{run.others:13.2f}" if run.others is not None else ""
    summary = run.report["summary"]
    print(f"{k + 1:<6} {label:<28} {summary['wall_seconds']:7.1f} {rate(run.report):8.2f} {run.rss:12.0f} {others}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--limit", type=int, default=0, help="only the first N clips (default: all)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the speed runs (default 3)")
    parser.add_argument("--pairs", type=int, default=3, help="BVH path --jobs 1 / --jobs 2 pairs per round (default 3)")
    parser.add_argument("--repeat", type=int, default=10, help="times the clips are listed for the memory run")
    parser.add_argument("--no-dask", action="store_true", help="leave out the Dask run")
    args = parser.parse_args()
    if not CMU.is_dir():
        print(f"skipped: no CMU clips at {CMU}")
        return 0
    files = sorted(CMU.glob("*.bvh"))[: args.limit or None]
    import bpy

    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="twist_refiner_bench_user_"))
    work = Path(tempfile.mkdtemp(prefix="twist_refiner_library_"))
    try:
        clips = work / "clips"
        prepare(files, clips)
        frames = sum(B.read(p).frame_count for p in clips.glob("*.bvh"))
        print(
            f"Blender {bpy.app.version_string}, {len(files)} CMU clips, {frames} frames, injected errors, "
            f"{os.cpu_count()} CPUs"
        )
        rss1 = speed_rounds(clips, work, args.rounds, args.pairs)
        many = work / "many"
        for k in range(args.repeat):
            (many / f"copy{k}").mkdir(parents=True)
            for p in clips.glob("*.bvh"):
                (many / f"copy{k}" / p.name).symlink_to(p)
        repeated = batch([str(many), "--recursive"], work / "repeated", work)
        listed = repeated.report["summary"]["files"]
        print(
            f"peak RSS, --jobs 1: {rss1:.0f} MB for {len(files)} clips, {repeated.rss:.0f} MB for the same clips "
            f"listed {args.repeat} times ({listed} files, {rate(repeated.report):.2f} files/s)"
        )
        shutil.rmtree(work / "repeated", ignore_errors=True)
        both = batch([str(many), "--recursive", "--jobs", "2"], work / "repeated", work).report
        gain = rate(both) / rate(repeated.report)
        print(f"the same {both['summary']['files']} files at --jobs 2: {rate(both):.2f} files/s, {gain:.2f}x --jobs 1")
        shutil.rmtree(work / "repeated", ignore_errors=True)

        if args.no_dask or not (DASK_BIN / "python").exists():
            print("Dask: skipped (no .venvs/dask; `make test-dask` makes it)" if not args.no_dask else "Dask: left out")
            return 0
        with dask_cluster(work) as (address, env):
            local = command_run([str(clips), "--output", str(work / "local")], env)
            remote = command_run([str(clips), "--output", str(work / "remote"), "--scheduler", address], env)
            remote_many = command_run(
                [str(many), "--recursive", "--output", str(work / "remote_many"), "--scheduler", address], env
            )
        same = digests(work / "local") == digests(work / "remote") and digests(work / "local") == digests(
            work / "direct1_0_0"
        )
        print(
            f"twist-refiner, local --jobs 1: {len(files) / local:.2f} files/s; Dask, 2 workers on 127.0.0.1: "
            f"{len(files) / remote:.2f} files/s; outputs byte-identical to the local runs: {same}"
        )
        print(
            f"the {listed} files on Dask: {listed / remote_many:.2f} files/s (the command's whole wall, its start and "
            f"the connection included; locally {rate(repeated.report):.2f} at --jobs 1, {rate(both):.2f} at --jobs 2)"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
