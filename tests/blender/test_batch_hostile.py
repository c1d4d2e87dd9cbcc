# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch against hostile and careless input, run as a user runs it (a real process).

The promise: for any input the batch ends (never hangs) with a documented exit status and a
clear message, leaves every input byte-identical, writes only complete outputs, and its
counts say only what was written.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from twist_refiner.core import bvh as B
from twist_refiner.core import sample

REPO = Path(__file__).resolve().parents[2]
SCRIPT = "twist_refiner/batch.py"
SCENES = Path(__file__).with_name("scenes.py")
EXIT_STATUSES = {0, 1, 2, 130}
TEMP_TAG = ".twist-tmp-"


def run_batch(*args, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """The batch exactly as a user starts it; a hang fails the test (TimeoutExpired)."""
    return subprocess.run(
        [sys.executable, SCRIPT, "--", *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=timeout, **kw
    )


def output_of(result: subprocess.CompletedProcess) -> str:
    return f"rc={result.returncode}\n{result.stdout}\n{result.stderr}"


def twisted_file(path: Path, seconds: float = 1.5, seed: int = 0) -> Path:
    """A sample walk with injected twist errors (so there is something to correct)."""
    clean = sample.walk(seconds=seconds, seed=seed)
    twisted, _errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
    path.parent.mkdir(parents=True, exist_ok=True)
    B.write(path, twisted, columns)
    return path


def scene(kind: str, path: Path, seed: int = 0) -> Path:
    result = subprocess.run(
        [sys.executable, str(SCENES), kind, str(path), str(seed)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0 and path.is_file(), result.stdout + result.stderr
    return path


def digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


def leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if TEMP_TAG in p.name] if folder.exists() else []


def report_of(path: Path) -> dict:
    return json.loads(path.read_text())


# --- 1. A .blend with a Python driver ---------------------------------------------------


@pytest.mark.parametrize("jobs", [1, 2])
def test_blend_with_a_python_driver_does_not_hang_at_exit(tmp_path, jobs):
    inputs = [scene("driver", tmp_path / f"driver{k}.blend", seed=k) for k in range(jobs)]
    result = run_batch(*inputs, "--output", tmp_path / "out", "--jobs", jobs, timeout=90)
    assert result.returncode == 0, output_of(result)
    assert all((tmp_path / "out" / p.name).is_file() for p in inputs)


# --- 4. Importer errors keep their cause ----------------------------------------------------


def test_importer_errors_keep_the_line_that_says_why(tmp_path):
    bad = tmp_path / "broken.fbx"
    bad.write_bytes(b"Kaydara FBX Binary  \x00\x1a\x00" + b"\xe8\x1c\x00\x00" + b"\x00" * 40)
    report = tmp_path / "r.json"
    result = run_batch(bad, "--output", tmp_path / "out", "--report", report)
    assert result.returncode == 1, output_of(result)
    (record,) = report_of(report)["files"]
    assert record["status"] == "error"
    assert "Location:" not in record["error"] and "ops.py" not in record["error"], record["error"]
    assert "Error" in record["error"] or "error" in record["error"], record["error"]


# --- 5. Outputs are never re-ingested --------------------------------------------------------


def test_output_folder_inside_the_input_folder_is_not_read_again(tmp_path):
    clips = tmp_path / "clips"
    twisted_file(clips / "a.bvh")
    out = clips / "refined"
    for _ in range(3):
        result = run_batch(clips, "--recursive", "--output", out, "--overwrite")
        assert result.returncode == 0, output_of(result)
        assert "of 1 file(s)" in result.stdout, output_of(result)
    assert sorted(p.relative_to(clips).as_posix() for p in clips.rglob("*.bvh")) == ["a.bvh", "refined/a.bvh"]


def test_input_linked_to_another_inputs_output_is_refused(tmp_path):
    clips, out = tmp_path / "clips", tmp_path / "out"
    twisted_file(clips / "a.bvh")
    out.mkdir()
    (clips / "b.bvh").symlink_to(out / "a.bvh")  # dangling until a is written
    result = run_batch(clips / "a.bvh", clips / "b.bvh", "--output", out)
    assert result.returncode == 1, output_of(result)
    assert "b.bvh" in result.stdout and "output" in result.stdout.split("b.bvh", 1)[1].splitlines()[0]
    assert not (out / "b.bvh").exists()


# --- 6. Counts say only what was written -----------------------------------------------------


def test_a_failed_file_counts_nothing_as_corrected(tmp_path):
    src = twisted_file(tmp_path / "a.bvh")
    out = tmp_path / "out"
    (out / "a.bvh").mkdir(parents=True)  # the output cannot be written: a folder is in the way
    report = tmp_path / "r.json"
    result = run_batch(src, "--output", out, "--overwrite", "--report", report)
    assert result.returncode == 1, output_of(result)
    data = report_of(report)
    (record,) = data["files"]
    assert record["status"] == "error" and record["output"] is None
    assert record["counts"]["corrected"] == 0 and data["summary"]["corrected"] == 0
    assert not any(iv["corrected"] for iv in record["intervals"])
    assert "0 corrected" in result.stdout, output_of(result)


# --- 7. A bad --report path is refused before any work ------------------------------------------


@pytest.mark.parametrize("where", ["folder", "under_a_file", "missing_folder"])
def test_bad_report_path_is_refused_before_any_work(tmp_path, where):
    src = twisted_file(tmp_path / "a.bvh")
    (tmp_path / "afile").write_text("x")
    report = {
        "folder": tmp_path,
        "under_a_file": tmp_path / "afile" / "r.json",
        "missing_folder": tmp_path / "no" / "r.json",
    }[where]
    result = run_batch(src, "--output", tmp_path / "out", "--report", report)
    if where == "missing_folder":  # created, like --output
        assert result.returncode == 0 and report.is_file(), output_of(result)
        return
    assert result.returncode == 2, output_of(result)
    assert "--report" in result.stderr and "Traceback" not in result.stderr, output_of(result)
    assert not (tmp_path / "out").exists()  # no work was done


# --- 8. Long legal names ---------------------------------------------------------------------


def test_longest_legal_file_names_work(tmp_path):
    name = "n" * (255 - len(".bvh")) + ".bvh"
    src = twisted_file(tmp_path / "in" / name)
    result = run_batch(src, "--output", tmp_path / "out")
    assert result.returncode == 0, output_of(result)
    assert B.read(tmp_path / "out" / name).frame_count == B.read(src).frame_count


# --- 9. Two armatures sharing one action -----------------------------------------------------


def test_an_action_shared_by_armatures_that_differ_is_not_refined_silently(tmp_path):
    src = scene("shared", tmp_path / "shared.blend")
    report = tmp_path / "r.json"
    result = run_batch(src, "--output", tmp_path / "out", "--report", report)
    (record,) = report_of(report)["files"]
    # Refused, saying why and naming both armatures, with nothing written.
    assert result.returncode == 1 and record["status"] == "error", output_of(result)
    assert "shared with" in record["error"] and "rest pose differs" in record["error"], record["error"]
    assert '"shared.source"' in record["error"] and '"shared.source.001"' in record["error"], record["error"]
    assert not (tmp_path / "out" / "shared.blend").exists()


def test_an_action_shared_by_identical_armatures_is_refined_once_and_says_so(tmp_path):
    src = scene("shared_same", tmp_path / "same.blend")
    report = tmp_path / "r.json"
    result = run_batch(src, "--output", tmp_path / "out", "--report", report)
    assert result.returncode == 0, output_of(result)
    (record,) = report_of(report)["files"]
    assert record["counts"]["corrected"] > 0
    assert any("shared with" in w and "refined once" in w for w in record["warnings"]), record["warnings"]


# --- 10. Float options -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "option, value",
    [("--max-interval", "inf"), ("--max-interval", "1e308"), ("--max-interval", "nan"), ("--threshold", "inf"),
     ("--threshold", "nan"), ("--threshold", "-5"), ("--max-interval", "0")],
)  # fmt: skip
def test_every_float_option_is_range_checked(tmp_path, option, value):
    src = twisted_file(tmp_path / "a.bvh")
    result = run_batch(src, "--output", tmp_path / "out", option, value)
    assert result.returncode == 2, output_of(result)
    assert option in result.stderr and "Traceback" not in result.stderr, output_of(result)
    assert not (tmp_path / "out").exists()


# --- 11. Duplicate chains ---------------------------------------------------------------------


def test_a_chain_listed_twice_is_refused(tmp_path):
    src = twisted_file(tmp_path / "a.bvh")
    chain = {"parent": "LeftArm", "child": "LeftForeArm", "grandchild": "LeftHand"}
    chains = tmp_path / "chains.json"
    chains.write_text(json.dumps([chain, {"parent": "RightArm", "child": "RightForeArm"}, dict(chain)]))
    result = run_batch(src, "--output", tmp_path / "out", "--chains", chains)
    assert result.returncode == 2, output_of(result)
    assert "LeftArm" in result.stderr and "twice" in result.stderr, output_of(result)
    assert not (tmp_path / "out").exists()


def test_a_file_over_the_time_limit_is_stopped_and_reported(tmp_path):
    inputs = [twisted_file(tmp_path / f"{k}.bvh", seed=k) for k in range(2)]
    report = tmp_path / "r.json"
    # Through Blender: a worker that only starts Blender takes longer than the limit, so the test
    # does not race a BVH-path worker that may finish both small files before the first check.
    args = ("--output", tmp_path / "out", "--timeout", "0.01", "--report", report, "--bvh-through-blender")
    result = run_batch(*inputs, *args)
    assert result.returncode == 1, output_of(result)
    data = report_of(report)
    assert [r["error"] for r in data["files"]] == ["stopped: it took longer than --timeout 0.01 s"] * 2
    assert data["settings"]["timeout"] == 0.01 and not leftovers(tmp_path)
    assert not list((tmp_path / "out").rglob("*.bvh"))


# --- Killed and interrupted runs ---------------------------------------------------------------


def wait_for_line(proc: subprocess.Popen, start: str) -> str:
    """Read the run's output up to its line starting with `start` (Blender may print its own first); that line."""
    seen = ""
    for line in proc.stdout:
        seen += line
        if line.startswith(start):
            return line
    raise AssertionError(f"no line starting with {start!r}: {seen}")


def children_of(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_workers_stop_when_the_parent_is_killed_and_the_next_run_leaves_no_temp_files(tmp_path):
    clips, out = tmp_path / "clips", tmp_path / "out"
    for k in range(6):
        twisted_file(clips / f"c{k}.bvh", seconds=12.0, seed=k)
    # Through Blender: a BVH-path worker may be done with its share before it is counted.
    proc = subprocess.Popen(
        [sys.executable, SCRIPT, "--", str(clips), "--output", str(out), "--jobs", "2", "--bvh-through-blender"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        wait_for_line(proc, "[1/6]")
        workers = children_of(proc.pid)
        assert len(workers) == 2
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 20
        while any(alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(alive(w) for w in workers), "workers kept running after their parent was killed"
    finally:
        if proc.poll() is None:
            proc.kill()
    # A temp file left by a killed run (any pid) is never taken for an output, and the next run removes it.
    dead = subprocess.Popen(["true"])  # a process id no process has any more
    dead.wait()
    stale = out / f"{TEMP_TAG}{dead.pid}-abcd.bvh"
    stale.write_text("")
    result = run_batch(clips, "--output", out, "--overwrite")
    assert result.returncode == 0, output_of(result)
    assert not leftovers(out) and not leftovers(clips)


def test_an_interrupted_run_writes_its_report(tmp_path):
    clips = tmp_path / "clips"
    for k in range(4):
        twisted_file(clips / f"c{k}.bvh", seconds=12.0, seed=k)
    report = tmp_path / "r.json"
    # Through Blender: the BVH path could finish every clip before the interrupt arrives.
    proc = subprocess.Popen(
        [sys.executable, SCRIPT, "--", str(clips), "--output", str(tmp_path / "out"), "--report", str(report),
         "--bvh-through-blender"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        first = wait_for_line(proc, "[1/4]")  # "[1/4] c2.bvh: ...": the worker walks its own order
        proc.send_signal(signal.SIGINT)
        rest, _err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "Interrupted: " in rest
    data = report_of(report)
    assert data["summary"]["interrupted"] is True
    statuses = {Path(r["input"]).name: r["status"] for r in data["files"]}
    assert set(statuses) == {f"c{k}.bvh" for k in range(4)}
    assert statuses[first.split("] ", 1)[1].split(":", 1)[0]] == "ok"
    assert all(s in ("ok", "interrupted") for s in statuses.values())


# --- Property: any arguments, any files ---------------------------------------------------------

FILE_KINDS = ["good", "good", "truncated", "empty", "nan", "garbage_fbx", "folder", "missing", "link_to_good", "txt"]
OPTIONS = [
    [], ["--recursive"], ["--detect-only"], ["--overwrite"], ["--jobs", "2"], ["--jobs", "0"], ["--threshold", "nan"],
    ["--threshold", "300"], ["--max-interval", "inf"], ["--max-interval", "0.5"], ["--estimator", "paper"],
    ["--estimator", "bogus"], ["--chains", "{root}/missing.json"], ["--report", "{root}"],
    ["--report", "{root}/r.json"], ["--bogus"],
]  # fmt: skip


def make_input(folder: Path, k: int, kind: str) -> Path:
    path = folder / f"f{k}.{'fbx' if kind == 'garbage_fbx' else 'txt' if kind == 'txt' else 'bvh'}"
    if kind in ("good", "link_to_good"):
        twisted_file(folder / f"g{k}.bvh" if kind == "link_to_good" else path, seconds=0.5, seed=k)
        if kind == "link_to_good":
            path.symlink_to(folder / f"g{k}.bvh")
    elif kind == "truncated":
        text = B.dumps(sample.walk(seconds=0.5))
        path.write_text(text[: len(text) * 2 // 3])
    elif kind == "empty":
        path.write_text("")
    elif kind == "nan":
        text = B.dumps(sample.walk(seconds=0.5)).splitlines()
        text[-2] = "nan " + text[-2].split(" ", 1)[1]
        path.write_text("\n".join(text) + "\n")
    elif kind == "garbage_fbx":
        path.write_bytes(b"\x00not an fbx")
    elif kind == "folder":
        path = folder / f"d{k}"
        twisted_file(path / "inner.bvh", seconds=0.5, seed=k)
    elif kind == "txt":
        path.write_text("not a clip")
    return path


@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    kinds=st.lists(st.sampled_from(FILE_KINDS), min_size=1, max_size=4),
    options=st.lists(st.sampled_from(OPTIONS), max_size=3),
    output_inside=st.booleans(),
)
def test_property_any_arguments_end_with_a_documented_status_and_intact_inputs(
    tmp_path_factory, kinds, options, output_inside
):
    root = tmp_path_factory.mktemp("prop")
    inputs = root / "in"
    inputs.mkdir()
    paths = [make_input(inputs, k, kind) for k, kind in enumerate(kinds)]
    out = inputs / "out" if output_inside else root / "out"
    before = digests(inputs)
    args = [a.format(root=root) for opt in options for a in opt]
    result = run_batch(*paths, "--output", out, *args, timeout=120)
    assert result.returncode in EXIT_STATUSES, output_of(result)
    assert "Traceback" not in result.stdout + result.stderr, output_of(result)
    assert {k: v for k, v in digests(inputs).items() if not k.startswith("out/")} == before
    assert not leftovers(root)
    for written in out.rglob("*.bvh") if out.exists() else []:
        B.read(written)  # every output is a complete, valid file
