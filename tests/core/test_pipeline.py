# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch's Blender-free parts: command line, file collection, atomic writes, report, pool.

Runs in the numpy-only venv, which has no bpy: importing these modules there is itself the
check that they need no Blender.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.core.helpers import twisted_walk_file
from twist_refiner.core.chains import Chain
from twist_refiner.pipeline import arguments, bvh_direct, cli, files, launch, pool, report
from twist_refiner.pipeline.files import Item


def parse(*argv: str) -> arguments.Request:
    return arguments.validate(arguments.build_parser().parse_args(list(argv)))


def test_blender_free_modules_import_without_bpy():
    assert "bpy" not in sys.modules


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--jobs", "0"], "--jobs must be at least 1"),
        (["--threshold", "0"], "--threshold: threshold must be a number above 0 and at most"),
        (["--threshold", "nan"], "--threshold: threshold must be a number above 0 and at most"),
        (["--max-interval", "-1"], "--max-interval: max_interval must be a number above 0 and at most"),
        (["--max-interval", "inf"], "--max-interval: max_interval must be a number above 0 and at most"),
        (["--timeout", "-1"], r"--timeout must be 0 \(no limit\) or a number of seconds above 0"),
        (["--timeout", "nan"], r"--timeout must be 0 \(no limit\) or a number of seconds above 0"),
        (["--timeout", "5", "--scheduler", "tcp://h:1"], "--timeout does not apply with --scheduler"),
    ],
)
def test_bad_option_values_are_refused(tmp_path, argv, message):
    with pytest.raises(arguments.UsageError, match=message):
        parse("a.bvh", "--output", str(tmp_path), *argv)


def test_files_through_blender_have_a_time_limit_unless_told_otherwise(tmp_path):
    """Blender's importers can get stuck on a file; the BVH path's reader cannot."""
    out = str(tmp_path)
    default = parse("a.bvh", "--output", out)
    assert default.time_limit(through_blender=True) == arguments.DEFAULT_TIMEOUT
    assert default.time_limit(through_blender=False) is None
    given = parse("a.bvh", "--output", out, "--timeout", "7.5")
    assert given.time_limit(through_blender=True) == given.time_limit(through_blender=False) == 7.5
    lifted = parse("a.bvh", "--output", out, "--timeout", "0")
    assert lifted.time_limit(through_blender=True) is None
    cluster = parse("a.bvh", "--output", out, "--scheduler", "tcp://h:1")  # the cluster runs the files itself
    assert cluster.time_limit(through_blender=True) is None


def test_a_run_of_the_command_reports_the_time_limit_it_had(tmp_path):
    """The console command in a real process, as a dataset pipeline starts it: its files take the
    BVH path, so without --timeout they run unwatched, in the command's own process; with it,
    under that limit (in a worker process, watched from outside). The report says which."""
    clip = twisted_walk_file(tmp_path / "walk.bvh")
    repo = Path(__file__).resolve().parents[2]
    for extra, limit in (([], None), (["--timeout", "60"], 60.0)):
        out, report_path = tmp_path / f"out{len(extra)}", tmp_path / f"report{len(extra)}.json"
        argv = [str(clip), "--output", str(out), "--report", str(report_path), *extra]
        done = subprocess.run(
            [sys.executable, "-m", "twist_refiner.pipeline.cli", *argv],
            cwd=repo,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, done.stdout + done.stderr
        data = json.loads(report_path.read_text())
        assert data["settings"]["timeout"] == limit
        assert [f["status"] for f in data["files"]] == ["ok"] and (out / "walk.bvh").is_file()


def test_output_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(arguments.UsageError, match="is not a folder"):
        parse("a.bvh", "--output", str(tmp_path / "f"))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("not json", "cannot read chains file"),
        ("[]", "expected a non-empty list of chains"),
        ('[{"parent": "A"}]', 'chain 1 needs "parent" and "child"'),
        ('[{"parent": "A", "child": "B", "grandchild": 3}]', '"grandchild" must be a bone name'),
    ],
)
def test_bad_chains_files_are_refused(tmp_path, content, message):
    path = tmp_path / "chains.json"
    path.write_text(content)
    with pytest.raises(arguments.UsageError, match=message):
        parse("a.bvh", "--output", str(tmp_path), "--chains", str(path))


def test_options_travel_to_workers_unchanged(tmp_path):
    path = tmp_path / "chains.json"
    path.write_text(
        json.dumps({"chains": [{"parent": "A", "child": "B"}, {"parent": "C", "child": "D", "grandchild": "E"}]})
    )
    options = parse("a.bvh", "-o", str(tmp_path), "--chains", str(path), "--detect-only", "--threshold", "90").options
    assert options.chains == [Chain("A", "B", None), Chain("C", "D", "E")]
    assert arguments.Options.from_json(json.loads(json.dumps(options.to_json()))) == options
    assert options.settings.threshold == 90 and options.detect_only


def test_usage_error_prints_like_argparse(capsys):
    parser = arguments.build_parser("prog")
    assert arguments.print_usage_error(parser, "bad thing") == arguments.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("usage: prog") and err.rstrip().endswith("prog: error: bad thing")


def test_collect_orders_files_and_names_each_problem(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    (src / "sub").mkdir(parents=True)
    for name in ("b.bvh", "a.BVH", "c.fbx", "notes.txt", ".x.twist-tmp-1-abc.bvh", "sub/d.blend"):
        (src / name).write_text("x")
    (tmp_path / "a.bvh").write_text("x")

    flat = files.collect([str(src)], out, recursive=False)
    assert [Path(it.input).name for it in flat] == ["a.BVH", "b.bvh", "c.fbx"]
    assert [it.format for it in flat] == ["bvh", "bvh", "fbx"] and not any(it.problem for it in flat)

    deep = files.collect([str(src)], out, recursive=True)
    assert Path(deep[-1].output) == out / "sub" / "d.blend"

    odd = files.collect(
        [str(tmp_path / "missing.bvh"), str(src / "notes.txt"), str(src), str(src / "b.bvh"), str(tmp_path / "a.bvh")],
        src,
        recursive=False,
    )
    problems = [it.problem for it in odd]
    assert problems[0] == "no such file"
    assert problems[1].startswith("unsupported file type '.txt'")
    assert all("the output would be the input itself" in p for p in problems[2:5])
    assert odd[-1].problem is None and Path(odd[-1].output) == src / "a.bvh"  # a.BVH is another name


def test_two_inputs_with_one_output_name_are_told_apart(tmp_path):
    for folder in ("x", "y"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "clip.bvh").write_text("x")
    items = files.collect([str(tmp_path / "x"), str(tmp_path / "y")], tmp_path / "out", recursive=False)
    assert items[0].problem is None
    assert items[1].problem == f"{tmp_path / 'x' / 'clip.bvh'} is already written to {tmp_path / 'out' / 'clip.bvh'}"


def test_atomic_json_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "r" / "report.json"
    files.write_json_atomic(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1}
    with pytest.raises(TypeError):
        files.write_json_atomic(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 1}
    assert os.listdir(path.parent) == ["report.json"]
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~files._UMASK)


def _record() -> report.FileRecord:
    record = report.FileRecord("in/a.bvh", "bvh", output="out/a.bvh", status="ok")
    iv = report.IntervalRecord("LeftArm", "LeftForeArm", 10, 20, 91.23456, 0.98765, True)
    record.armatures.append(
        report.ArmatureRecord(
            "a",
            "a_action",
            [1.0, 100.0],
            [Chain("LeftArm", "LeftForeArm", "LeftHand")],
            None,
            [iv],
            ["LeftArm"],
            "Refined 1 interval",
        )
    )
    record.armatures.append(report.ArmatureRecord("b", "b_action", [1.0, 5.0], skipped="no chains"))
    record.intervals.append(iv)
    record.counts = report.Counts(1, 1, 1, 1, 1, 2, 100)
    record.seconds = report.Seconds(0.5, 0.25, 0.125, 1.0)
    return record


def test_file_record_json_round_trip_and_keys():
    data = json.loads(json.dumps(_record().to_json()))
    assert list(data) == [
        "input",
        "output",
        "format",
        "status",
        "error",
        "armatures",
        "intervals",
        "counts",
        "seconds",
        "warnings",
    ]
    assert set(data["seconds"]) == {"import", "engine", "export", "total"}
    assert data["armatures"][1] == {
        "object": "b",
        "action": "b_action",
        "frame_range": [1.0, 5.0],
        "chains": [],
        "skipped": "no chains",
    }
    assert data["armatures"][0]["chains"] == [
        {"parent": "LeftArm", "child": "LeftForeArm", "grandchild": "LeftHand", "form": "direct"}
    ]
    assert report.FileRecord.from_json(data) == _record()


def test_interval_record_rounds_values_from_any_interval():
    class Stored:
        bone, child, frame_start, frame_end, peak, confidence, corrected = "A", "B", 3, 4, -12.34567, 0.5, 1
        status, reason = "TOO_LONG", "the offset lasts longer than Longest Interval"

    assert report.IntervalRecord.from_interval(Stored()).to_json() == {
        "bone": "A",
        "child": "B",
        "first_frame": 3,
        "last_frame": 4,
        "peak": -12.346,
        "confidence": 0.5,
        "corrected": True,
        "status": "too_long",
        "reason": "the offset lasts longer than Longest Interval",
    }
    data = report.IntervalRecord.from_interval(Stored()).to_json()
    assert report.IntervalRecord.from_json(data) == report.IntervalRecord.from_interval(Stored())


def test_summary_and_progress_lines():
    ok, failed = _record(), report.FileRecord.failed("in/b.bvh", "bvh", "the file is empty")
    skipped = report.FileRecord("in/c.bvh", "bvh", status="skipped", error="out/c.bvh exists")
    summary = report.summarize([ok, failed, skipped], wall=2.0)
    assert (summary["files"], summary["ok"], summary["error"], summary["skipped"]) == (3, 1, 1, 1)
    assert (summary["intervals"], summary["corrected"], summary["frames"]) == (1, 1, 100)
    assert summary["files_per_second"] == 1.5 and summary["frames_per_second"] == 50.0
    assert summary["seconds"] == {"import": 0.5, "engine": 0.25, "export": 0.125, "total": 1.0}
    assert report.progress_line(1, 3, ok) == "[1/3] a.bvh: 1 interval on 1 bone (1.0 s)"
    ok.warnings.append("review: no interval of A 1-9 to accept")
    assert report.progress_line(1, 3, ok) == "[1/3] a.bvh: 1 interval on 1 bone, 1 warning (1.0 s)"
    assert report.progress_line(2, 3, failed) == "[2/3] b.bvh: ERROR: the file is empty"
    assert report.progress_line(3, 3, skipped) == "[3/3] c.bvh: skipped: out/c.bvh exists"
    assert report.done_line(summary, 2.0, "r.json").startswith("Done: 1 ok, 1 failed, 1 skipped of 3 file(s)")


def test_shares_balance_sizes_and_keep_every_file(tmp_path):
    items = []
    for i, size in enumerate([900, 100, 500, 400, 50, 0]):
        path = tmp_path / f"{i}.bvh"
        path.write_bytes(b"x" * size)
        items.append(Item(str(path), str(tmp_path / "o" / path.name), "bvh"))
    items.append(Item(str(tmp_path / "missing.bvh"), "o", "bvh", problem="no such file"))
    split = pool.shares(items, 2)
    assert sorted(i for s in split for i in s) == list(range(len(items)))
    loads = [sum(os.path.getsize(items[i].input) for i in s if items[i].problem is None) for s in split]
    assert max(loads) - min(loads) <= 100
    assert pool.shares(items[:1], 3) == [[0]]
    assert pool.orders(items, 1, [0, 2, 3, 5]) == [[0, 2, 3, 5]]  # one taker: as listed, as in one process


def test_files_of_a_worker_that_dies_are_reported_failed(tmp_path):
    """A real worker process that exits at once: every file of its share fails with the reason."""
    items = [Item(str(tmp_path / f"{i}.bvh"), str(tmp_path / "o" / f"{i}.bvh"), "bvh") for i in range(3)]
    for it in items:
        Path(it.input).write_text("x")
    options = parse("a.bvh", "--output", str(tmp_path)).options
    seen = []
    command = [sys.executable, "-c", "import sys; print('cannot start'); sys.exit(3)"]
    records = pool.run_parallel(items, options, 2, command, lambda i, r: seen.append(i))
    assert sorted(seen) == [0, 1, 2]
    assert all(r.status == "error" for r in records)
    assert all(r.error.startswith("the worker process ended (exit code 3)") for r in records)
    assert all(r.error.endswith(": cannot start") for r in records)


def test_a_workers_records_are_taken_once_each_as_its_lines_are_completed(tmp_path):
    """The parent reads a worker's partial report from where it stopped: a half-written line waits
    for its end, and no record is taken twice however often the parent looks."""
    partial = tmp_path / "partial0.jsonl"
    line = [json.dumps({"index": i, "record": _record().to_json()}) + "\n" for i in range(3)]
    worker = pool._Worker(subprocess.Popen([sys.executable, "-c", "pass"]), 1, [0, 1, 2], partial, tmp_path / "log")
    worker.proc.wait()
    records, seen = [None] * 3, []
    partial.write_text(line[0] + line[1][:10])
    worker.take_finished(records, lambda i, r: seen.append(i))
    worker.take_finished(records, lambda i, r: seen.append(i))
    assert seen == [0] and records[1] is None
    with open(partial, "a") as f:
        f.write(line[1][10:] + line[2])
    worker.take_finished(records, lambda i, r: seen.append(i))
    assert seen == [0, 1, 2] and all(r is not None for r in records)


def _exit_after_last_line(tmp_path: Path, n: int, item: Item, options: arguments.Options) -> float:
    """Seconds between a real worker's last line (all its files written) and its exit."""
    workdir = tmp_path / f"run{n}"
    (workdir / pool.CLAIMS).mkdir(parents=True)
    worker = pool._start(workdir, 1, [0], [item], options, cli.worker_command())
    while b'"done"' not in (worker.partial.read_bytes() if worker.partial.exists() else b""):
        assert worker.proc.poll() is None, worker.log.read_text()
        time.sleep(0.0005)
    seen = time.perf_counter()
    worker.proc.wait(timeout=60)
    return time.perf_counter() - seen


def test_a_worker_ends_as_soon_as_its_last_file_is_written(tmp_path):
    """The parent of a parallel run waits for its workers' exits, often as the run's last step: a
    worker's exit does not wait for the interpreter to free its modules (some 20 ms)."""
    clip = twisted_walk_file(tmp_path / "walk.bvh")
    item = Item(str(clip), str(tmp_path / "out" / "walk.bvh"), "bvh")
    options = parse(str(clip), "--output", str(tmp_path / "out")).options
    waits = [_exit_after_last_line(tmp_path, n, item, options) for n in range(3)]
    assert Path(item.output).is_file()
    assert statistics.median(waits) < 0.008, waits


def test_a_chain_read_with_the_bones_above_its_parent_keeps_them_in_reports_and_chain_files(tmp_path):
    chain = Chain("lShldrTwist", "lForearmTwist", "lHand", ("lForearmBend",), ("lShldrBend",))
    assert report.chain_to_json(chain)["above"] == ["lShldrBend"]
    assert report.chain_from_json(report.chain_to_json(chain)) == chain
    path = tmp_path / "chains.json"
    path.write_text(json.dumps([report.chain_to_json(chain)]))
    assert arguments.load_chains(str(path)) == [chain]
    path.write_text(json.dumps([{"parent": "lShldrTwist", "child": "lForearmBend", "above": "lShldrBend"}]))
    with pytest.raises(arguments.UsageError, match='"above" must be a list'):
        arguments.load_chains(str(path))


REPO = Path(__file__).resolve().parents[2]
BESIDE = min(2, os.cpu_count() or 1) - 1
"""Workers `--jobs 2` starts beside the parent: none on a machine of one CPU."""


def test_the_workers_a_run_asks_for_are_read_from_its_arguments_before_they_are_checked():
    assert launch.asked_workers(["a.bvh", "--jobs", "2", "-o", "out"]) == BESIDE
    assert launch.asked_workers(["a.bvh", "-j2", "--threshold", "0"]) == BESIDE
    for argv in (
        ["a.bvh", "-o", "out"],
        ["--jobs", "2", "--scheduler", "tcp://h:1"],
        ["--jobs", "2", "--bvh-through-blender"],
        ["--jobs", "two"],
        ["--jobs"],
        [launch.WORKER_FLAG, launch.FROM_STDIN],
    ):
        assert launch.asked_workers(argv) == 0, argv


def test_a_worker_started_early_does_its_job_or_ends_unused(tmp_path, monkeypatch):
    """`--jobs 2` starts its worker with the program, before the run has found its files: the run
    hands it its job; one the run does not take, or whose parent is gone, ends with nothing left."""
    if not BESIDE:
        pytest.skip("one CPU: --jobs 2 starts no worker beside the parent")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the run folders
    clip = twisted_walk_file(tmp_path / "walk.bvh")
    item = Item(str(clip), str(tmp_path / "out" / "walk.bvh"), "bvh")
    options = parse(str(clip), "--output", str(tmp_path / "out")).options
    early = launch.start_early([str(clip), "--jobs", "2"], cli.worker_command())
    worker = pool._start(early.workdir, 1, [0], [item], options, early.command, early)
    assert worker.proc.wait(timeout=60) == 0, worker.log.read_text()
    assert Path(item.output).is_file() and b'"done"' in worker.partial.read_bytes()
    early.stop()
    unused = launch.start_early([str(clip), "--jobs", "2"], cli.worker_command())
    proc = unused.waiting[1]
    unused.stop()
    assert proc.poll() is not None and not list(tmp_path.glob("twist_refiner_batch_*"))
    code = (
        f"import sys; sys.path.insert(0, {str(REPO)!r}); from twist_refiner.pipeline import cli, launch; "
        "e = launch.start_early(['--jobs', '2'], cli.worker_command()); print(e.waiting[1].pid)"
    )
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    orphan = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env).stdout)
    deadline = time.monotonic() + 30
    while files._running(orphan) and time.monotonic() < deadline:  # gone, or a zombie
        time.sleep(0.05)
    assert not files._running(orphan)


def test_workers_started_early_for_more_files_than_the_run_has_end_when_it_starts(tmp_path, monkeypatch):
    """Two workers started early for a run of one file beside the parent: the one without a share
    is stopped as the run hands out its shares, not kept waiting until the run ends."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    clip = twisted_walk_file(tmp_path / "walk.bvh")
    items = [Item(str(clip), str(tmp_path / "out" / f"walk{k}.bvh"), "bvh") for k in range(2)]
    options = parse(str(clip), "--output", str(tmp_path / "out")).options
    early = launch.Early(cli.worker_command(), launch.run_folder())
    early.waiting = {n: launch.launch(early.workdir, n, early.command, launch.FROM_STDIN) for n in (1, 2)}
    spare = early.waiting[2]
    records = pool.run_parallel(
        items, options, 2, early.command, lambda i, r: None, own=bvh_direct.process, early=early
    )
    assert [r.status for r in records] == ["ok", "ok"]
    assert spare.poll() is not None and not early.waiting


def test_a_run_that_takes_no_worker_stops_the_one_it_started(tmp_path):
    """A bad argument, or one file (which the parent takes alone), leaves no worker process and no
    run folder behind, in a real process of the command."""
    clip = twisted_walk_file(tmp_path / "walk.bvh")
    runs = tmp_path / "runs"
    runs.mkdir()
    env = {**os.environ, "TMPDIR": str(runs)}
    for extra, status in ((["--threshold", "0"], arguments.EXIT_USAGE), ([], arguments.EXIT_OK)):
        argv = [str(clip), "--jobs", "2", "--output", str(tmp_path / "out"), "--overwrite", *extra]
        done = subprocess.run(
            [sys.executable, "-m", "twist_refiner.pipeline.cli", *argv],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == status, done.stdout + done.stderr
        assert not list(runs.iterdir())
        assert not [d for d in Path("/proc").iterdir() if d.name.isdigit() and _environ_names(d, runs)]


def _environ_names(proc: Path, folder: Path) -> bool:
    """Whether a process's environment names `folder` (a worker's TMPDIR lies in its run folder)."""
    try:
        return str(folder).encode() in (proc / "environ").read_bytes()
    except OSError:
        return False


MAPPED_AFTER_A_FILE = """
import sys
sys.path.insert(0, {repo!r})
from tests.core.helpers import arrays_mapped_apart as mapped
from twist_refiner.pipeline import cli

first = mapped()
status = cli.main([{src!r}, "--output", {out!r}])
print(first, mapped(), status)
"""


def test_the_bvh_path_serves_the_engines_arrays_from_its_heap(tmp_path):
    """glibc maps every array above its mmap threshold anew and unmaps it again, page by page; with
    the threshold pinned low, as a Dask nanny pins it, that is every array the engine makes. Once the
    command has refined a file, its process serves them from the heap: the 98 CMU clips at `--jobs 1`
    take 14-18% less time so (`bvh_direct.keep_arrays_in_heap`)."""
    src = twisted_walk_file(tmp_path / "walk.bvh")
    code = MAPPED_AFTER_A_FILE.format(repo=str(REPO), src=str(src), out=str(tmp_path / "out"))
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    before, after, status = (int(x) for x in done.stdout.split()[-3:])
    assert status == 0 and (tmp_path / "out" / "walk.bvh").exists()
    if before < 0:
        pytest.skip("this C library has no mallinfo2 (glibc 2.33 or newer) to count its mapped chunks")
    assert before >= 24 and after == 0, (before, after)
