# SPDX-License-Identifier: GPL-3.0-or-later
"""`--scheduler`: a real `dask scheduler` and two `dask worker` processes on 127.0.0.1, started
and stopped here, running the files of the `twist-refiner` command.

Runs in the Dask venv (`make test-dask`): numpy and `distributed`, no Blender. Workers and the
command import the package from this checkout (PYTHONPATH).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.core.helpers import arrays_mapped_apart
from twist_refiner.core import bvh as B
from twist_refiner.core import sample

distributed = pytest.importorskip("distributed", reason="needs Dask's distributed (run in .venvs/dask)")

REPO = Path(__file__).resolve().parents[2]
START_TIMEOUT = 60.0


def env() -> dict[str, str]:
    """The processes' environment; the workers get the allocator setting a Dask nanny gives its worker."""
    return {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "DASK_DISTRIBUTED__WORKER__DAEMON": "False",
        "MALLOC_TRIM_THRESHOLD_": "65536",
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A scheduler and its workers as child processes (each in its own process group)."""

    def __init__(self, folder: Path, workers: int = 2) -> None:
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.procs: list[subprocess.Popen] = []
        self.logs = folder
        port = self.address.rsplit(":", 1)[1]
        self.scheduler = self._start("scheduler", ["dask_scheduler", "--host", "127.0.0.1", "--port", port])
        self.workers = [
            self._start(f"worker{k}", ["dask_worker", self.address, "--nthreads", "1", "--no-nanny"])
            for k in range(workers)
        ]
        self.wait_for_workers(workers)

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        """`dask scheduler` / `dask worker` run as modules: the venv's `dask` script names its
        interpreter by the path it was installed through, which this clone may not have."""
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            [sys.executable, "-m", f"distributed.cli.{args[0]}", *args[1:], "--no-dashboard"],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env(),
            start_new_session=True,
        )
        proc.log = log
        self.procs.append(proc)
        return proc

    def wait_for_workers(self, n: int) -> None:
        """Until the scheduler has this cluster's own `n` workers (a worker left from another cluster on a
        reused port does not count)."""
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError, TimeoutError), distributed.Client(self.address, timeout="5s") as client:
                client.wait_for_workers(n, timeout=max(1.0, deadline - time.monotonic()))
                if len(self.own(client)) == n:
                    return
            time.sleep(0.5)
        raise TimeoutError(f"the cluster at {self.address} did not get its {n} workers in {START_TIMEOUT} s")

    def own(self, client) -> set[str]:
        """The addresses of the scheduler's workers that this cluster started."""
        pids = {proc.pid for proc in self.workers}
        return {address for address, pid in client.run(os.getpid).items() if pid in pids}

    def stop(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            proc.log.close()


@pytest.fixture
def cluster(tmp_path):
    running = Cluster(tmp_path)
    yield running
    running.stop()


def twisted_folder(folder: Path, count: int) -> Path:
    folder.mkdir(parents=True)
    for k in range(count):
        clean = B.parse(B.dumps(sample.walk(seconds=2.0, seed=k)))
        twisted, _errors, columns = sample.with_twist_errors(clean, np.random.default_rng(k))
        B.write(folder / f"clip{k:02d}.bvh", twisted, columns)
    return folder


def refine(*args, timeout: float = 300) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "twist_refiner.pipeline.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env(),
        cwd=REPO,
    )


def finish(proc: subprocess.Popen, timeout: float = 300) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def comparable(report: dict) -> list[dict]:
    """The per-file records without their timings (seconds, and the time a message states)."""
    records = json.loads(re.sub(r", \d+\.\d\d s", "", json.dumps(report["files"])))
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


def test_cluster_run_gives_the_local_runs_bytes_report_and_status(cluster, tmp_path):
    inputs = twisted_folder(tmp_path / "in", count=8)
    (inputs / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    local, remote = tmp_path / "local", tmp_path / "remote"
    status, out, err = finish(refine(inputs, "--output", local, "--report", tmp_path / "local.json"))
    assert status == 1, out + err  # the broken file
    status, out, err = finish(
        refine(inputs, "--output", remote, "--report", tmp_path / "remote.json", "--scheduler", cluster.address)
    )
    assert status == 1, out + err
    assert "broken.bvh: ERROR: not a readable BVH" in out and "8 ok, 1 failed, 0 skipped of 9 file(s)" in out
    assert len([line for line in out.splitlines() if line.startswith("[")]) == 9
    assert digests(remote) == digests(local) and len(digests(local)) == 8
    local_report, remote_report = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("local", "remote"))
    assert comparable(remote_report) == [
        {**r, "output": r["output"] and r["output"].replace(str(local), str(remote))} for r in comparable(local_report)
    ]
    assert remote_report["settings"]["scheduler"] == cluster.address


def test_a_file_whose_worker_dies_is_run_again_on_the_other(cluster, tmp_path):
    inputs = twisted_folder(tmp_path / "in", count=16)
    finish(refine(inputs, "--output", tmp_path / "local"))
    proc = refine(inputs, "--output", tmp_path / "remote", "--scheduler", cluster.address)
    victim = cluster.workers[0]
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any((tmp_path / "remote").glob("*.bvh")):
        time.sleep(0.05)
    os.killpg(victim.pid, signal.SIGKILL)  # mid-run: files it held go back to the scheduler
    status, out, err = finish(proc)
    assert victim.poll() is not None
    assert status == 0, out + err
    assert "16 ok, 0 failed" in out
    assert digests(tmp_path / "remote") == digests(tmp_path / "local")
    assert not [p for p in (tmp_path / "remote").iterdir() if ".twist-tmp-" in p.name]


def test_an_unreachable_scheduler_is_a_usage_error(tmp_path):
    inputs = twisted_folder(tmp_path / "in", count=1)
    address = f"tcp://127.0.0.1:{free_port()}"
    status, _out, err = finish(refine(inputs, "--output", tmp_path / "out", "--scheduler", address), timeout=120)
    assert status == 2 and f"cannot reach the Dask scheduler at {address}" in err
    assert not (tmp_path / "out").exists()


def test_a_worker_serves_the_engines_arrays_from_its_heap(cluster, tmp_path):
    """Under a nanny's MALLOC_TRIM_THRESHOLD_ every array above 128 KiB is mapped anew, page by page,
    and a file took 1.75x its CPU elsewhere; once a worker has run a file, it is not."""
    with distributed.Client(cluster.address, timeout="10s") as client:
        own = cluster.own(client)
        fresh = client.run(arrays_mapped_apart, workers=sorted(own))
        if -1 in fresh.values():
            pytest.skip("this C library has no mallinfo2 (glibc 2.33 or newer) to count its mapped chunks")
        assert len(fresh) == 2 and min(fresh.values()) >= 24, fresh  # the setting they start with
    status, out, err = finish(
        refine(twisted_folder(tmp_path / "in", count=4), "--output", tmp_path / "out", "--scheduler", cluster.address)
    )
    assert status == 0, out + err
    with distributed.Client(cluster.address, timeout="10s") as client:
        after = client.run(arrays_mapped_apart, workers=sorted(own))
    assert min(after.values()) == 0, after  # each worker that ran a file (one at least)
