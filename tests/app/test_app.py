# SPDX-License-Identifier: GPL-3.0-or-later
"""The real Blender program, as pipeline TDs run it: the batch under `blender -b --python`,
Blender's own extension command on the sources, the built zip installed, then
`blender -c twist_refiner`. Each test runs on every binary of `binaries.blenders()` (Debian's
4.3.2 and 5.2.2 LTS, or a user's own BLENDER), in subprocesses, with real signals.

The commands are the README's own (its "Batch processing" block), so what it tells users is what
runs here. A handful of short CMU clips keeps the tier to a few minutes.
"""

from __future__ import annotations

import json
import shlex
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.core.helpers import REVIEWED_WALK, digest, reviewed_walk_file
from tests.realblender import extension
from tests.realblender.binaries import TRACEBACK, Blender, blenders, require, version_of
from twist_refiner.core import bvh as B
from twist_refiner.core import quaternion as Q
from twist_refiner.core import sample, synthetic

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
CLIPS = ("02_01", "09_03")  # 344 and 316 frames
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def readme_batch_commands() -> list[list[str]]:
    """The `blender ...` lines of the README's batch block, comments stripped, as argv lists."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Batch processing") :]
    block = section[section.index("```sh") + len("```sh") : section.index("```", section.index("```sh") + 5)]
    lines = [line.split("#", 1)[0].strip() for line in block.splitlines()]
    return [shlex.split(line) for line in lines if line.startswith("blender ")]


def readme_command(kind: str) -> list[str]:
    """The README's `--python` or `-c` command."""
    (command,) = [c for c in readme_batch_commands() if kind in c]
    return command


def fill(command: list[str], inputs: list[Path], output: Path, *options: str) -> list[str]:
    """The README's placeholders replaced: INPUT... by the inputs, DIR by the output folder,
    [options] by the options; `blender` itself is left to the caller."""
    out: list[str] = []
    for word in command[1:]:
        if word == "INPUT...":
            out += map(str, inputs)
        elif word == "DIR":
            out.append(str(output))
        elif word == "[options]":
            out += options
        else:
            out.append(word)
    return out


def no_traceback(done: subprocess.CompletedProcess | tuple[str, str]) -> str:
    """Assert neither stream holds a Python traceback; return both for messages."""
    out, err = (done.stdout, done.stderr) if isinstance(done, subprocess.CompletedProcess) else done
    assert TRACEBACK not in out + err, f"stdout:\n{out[-4000:]}\nstderr:\n{err[-4000:]}"
    return f"stdout:\n{out[-3000:]}\nstderr:\n{err[-3000:]}"


def twisted_clips(cmu_dir: Path, folder: Path) -> dict[str, tuple[B.BVH, list]]:
    """CMU clips with injected twist errors written to `folder`; name -> (clean clip, errors)."""
    if not cmu_dir.is_dir():
        pytest.skip(f"CMU clips not found: {cmu_dir} (../shared/data/cmu beside the repository) is absent")
    folder.mkdir(parents=True, exist_ok=True)
    made = {}
    for seed, name in enumerate(CLIPS):
        clean = B.read(cmu_dir / f"{name}.bvh")
        twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
        B.write(folder / f"{name}.bvh", twisted, columns)
        made[name] = (clean, errors)
    return made


def assert_refined(made: dict[str, tuple[B.BVH, list]], out_dir: Path) -> None:
    """Every output exists, keeps its frames, and its injected errors are gone (< 1°)."""
    for name, (clean, errors) in made.items():
        refined = B.read(out_dir / f"{name}.bvh")
        assert refined.frame_count == clean.frame_count
        for joint, mask in synthetic.error_masks(errors, clean.frame_count).items():
            i = clean.index(joint)
            error = np.degrees(Q.angle_between(refined.local_rotations(i), clean.local_rotations(i)))[mask]
            assert error.max() < 1.0, (name, joint, error.max())


def long_clips(folder: Path, count: int = 6, seconds: float = 120.0) -> Path:
    """Clips long enough that a run is still busy when it is interrupted (the BVH path refines a
    12 s clip in a few hundredths of a second)."""
    folder.mkdir(parents=True)
    for k in range(count):
        B.write(folder / f"c{k}.bvh", sample.walk(seconds=seconds, seed=k))
    return folder


def interrupt(blender: Blender, args: list[str], home: Path, scratch: Path) -> tuple[int, str, str]:
    """Start a batch, wait for its first progress line, send SIGINT (what Ctrl-C sends)."""
    scratch.mkdir()
    proc = blender.popen(*args, home=home, cwd=REPO, env={"TMPDIR": str(scratch)})
    seen = []
    try:
        for line in proc.stdout:  # Blender prints its own lines first
            seen.append(line)
            if line.startswith("[1/"):
                break
        assert seen and seen[-1].startswith("[1/"), "".join(seen) + proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, "".join(seen) + rest, err


def assert_no_partial_output(folder: Path, out_dir: Path, scratch: Path) -> None:
    assert not [p for p in out_dir.rglob("*") if ".twist-tmp-" in p.name]
    for out in out_dir.glob("*.bvh"):  # whatever was finished is complete
        assert B.read(out).frame_count == B.read(folder / out.name).frame_count
    time.sleep(0.5)
    processes = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True).stdout
    assert str(scratch) not in processes  # every worker has ended
    # and the run's job files are gone (Blender's own sound client may leave an empty pulse-* folder)
    assert not list(scratch.glob("twist_refiner_batch_*"))


@pytest.fixture(scope="module", params=blenders(), ids=lambda b: b.label)
def blender(request) -> Blender:
    return require(request.param)


def test_binary_reports_its_version(blender: Blender, tmp_path: Path):
    done = blender.run("--version", home=tmp_path)
    assert done.returncode == 0, no_traceback(done)
    version = version_of(done.stdout)
    assert tuple(map(int, version.split("."))) >= (4, 2, 0)
    if blender.expected_version:
        assert version == blender.expected_version


# --- blender -b --python twist_refiner/batch.py -- ... -----------------------------------


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_script_refines_clips_exit_0(blender: Blender, tmp_path: Path, cmu_dir: Path, jobs: str):
    """In one process, and with a worker started with the program beside it (`--jobs 2`)."""
    made = twisted_clips(cmu_dir, tmp_path / "in")
    inputs = sorted((tmp_path / "in").iterdir())
    before = {p: digest(p) for p in inputs}
    out_dir = tmp_path / "out"
    args = fill(readme_command("--python"), inputs, out_dir, "--report", str(tmp_path / "report.json"), "--jobs", jobs)
    done = blender.run(*args, home=tmp_path / "home", cwd=REPO)
    context = no_traceback(done)
    assert done.returncode == EXIT_OK, context
    assert f"2 ok, 0 failed, 0 skipped of {len(CLIPS)} file(s)" in done.stdout, context
    assert {p: digest(p) for p in inputs} == before  # inputs are never written
    assert_refined(made, out_dir)


@pytest.mark.parametrize(
    "case, options, status, message",
    [
        ("missing input", ["--threshold", "120"], EXIT_FAILED, "0 ok, 1 failed"),
        ("bad threshold", ["--threshold", "-3"], EXIT_USAGE, "error: --threshold"),
        ("unknown option", ["--no-such-option"], EXIT_USAGE, "unrecognized arguments"),
    ],
)
def test_script_exit_status(blender: Blender, tmp_path: Path, case, options, status, message):
    clip = tmp_path / "walk.bvh"
    B.write(clip, sample.walk(seconds=1.0))
    inputs = [tmp_path / "no_such_clip.bvh"] if case == "missing input" else [clip]
    args = fill(readme_command("--python"), inputs, tmp_path / "out", *options)
    done = blender.run(*args, home=tmp_path / "home", cwd=REPO)
    context = no_traceback(done)
    assert done.returncode == status, context
    assert message in done.stdout + done.stderr, context
    if status != EXIT_OK:
        assert not (tmp_path / "out" / "walk.bvh").exists()


def test_script_interrupt_exit_130_no_partial_output(blender: Blender, tmp_path: Path):
    folder = long_clips(tmp_path / "clips")
    out_dir, scratch = tmp_path / "out", tmp_path / "scratch"
    args = fill(readme_command("--python"), [folder], out_dir, "--jobs", "2")
    status, out, err = interrupt(blender, args, tmp_path / "home", scratch)
    no_traceback((out, err))
    assert status == EXIT_INTERRUPTED, f"{status}\n{out}\n{err}"
    assert "Interrupted" in err
    assert_no_partial_output(folder, out_dir, scratch)


# --- blender --command extension ..., then blender -c twist_refiner -----------------------


@pytest.fixture(scope="module")
def installed(blender: Blender, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sources validated and built by this Blender's own extension command, the zip
    installed and enabled in a fresh user folder; returns that user folder (HOME)."""
    return extension.install(blender, tmp_path_factory.mktemp("extension"))


def test_extension_validate_build_install(installed: Path):
    manifest = installed / "blender" / "extensions" / "user_default" / "twist_refiner" / "blender_manifest.toml"
    assert 'id = "twist_refiner"' in manifest.read_text()


def _older_copy(staged: Path) -> None:
    """Make the staged copy an older one: its results have no `refined` pointer yet."""
    properties = staged / "properties.py"
    text = properties.read_text()
    start = text.index("    refined: PointerProperty(")
    properties.write_text(text[:start] + text[text.index("    )\n", start) + len("    )\n") :])


def test_script_runs_its_own_copy_beside_an_older_installed_one(blender: Blender, tmp_path: Path, cmu_dir: Path):
    """An enabled extension that is another copy (older here) is set aside for the run, said on
    stderr: the script's own copy refines, through Blender's importer, where the other's classes
    would fail."""
    home = extension.install(blender, tmp_path / "older", edit=_older_copy)
    made = twisted_clips(cmu_dir, tmp_path / "in")
    out_dir = tmp_path / "out"
    args = fill(readme_command("--python"), sorted((tmp_path / "in").iterdir()), out_dir, "--bvh-through-blender")
    done = blender.run(*args, home=home, cwd=REPO)
    context = no_traceback(done)
    assert done.returncode == EXIT_OK, context
    assert "bl_ext.user_default.twist_refiner is set aside for this run" in done.stderr, context
    assert_refined(made, out_dir)
    left = home / "blender" / "extensions" / "user_default" / "twist_refiner" / "properties.py"
    assert "refined: PointerProperty" not in left.read_text()  # the installed copy is left as it was


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_command_refines_clips_exit_0(blender: Blender, installed: Path, tmp_path: Path, cmu_dir: Path, jobs: str):
    made = twisted_clips(cmu_dir, tmp_path / "in")
    report = tmp_path / "report.json"
    args = fill(readme_command("-c"), [tmp_path / "in"], tmp_path / "out", "--report", str(report), "--jobs", jobs)
    done = blender.run(*args, home=installed, cwd=tmp_path)
    context = no_traceback(done)
    assert done.returncode == EXIT_OK, context
    assert report.is_file() and '"status": "ok"' in report.read_text()
    assert_refined(made, tmp_path / "out")


@pytest.mark.parametrize("path", ["bvh path", "through Blender"])
def test_command_carries_out_a_review_file(blender: Blender, installed: Path, tmp_path: Path, path: str):
    """Accept a row held for review and ignore a corrected one, on the BVH path and through Blender's
    importer (the Blender job, `refine_object`)."""
    src = tmp_path / "walk.bvh"
    clean, twisted = reviewed_walk_file(src)
    decisions = [
        {"file": str(src), "bone": bone, "first_frame": first, "last_frame": last, "decision": what}
        for (bone, first, last, _), what in zip(REVIEWED_WALK.values(), ("accept", "ignore"), strict=True)
    ]
    (tmp_path / "review.json").write_text(json.dumps(decisions))
    report = tmp_path / "report.json"
    options = ["--report", str(report), "--review", str(tmp_path / "review.json")]
    options += ["--bvh-through-blender"] if path == "through Blender" else []
    done = blender.run(*fill(readme_command("-c"), [src], tmp_path / "out", *options), home=installed, cwd=tmp_path)
    context = no_traceback(done)
    assert done.returncode == EXIT_OK, context
    (record,) = json.loads(report.read_text())["files"]
    status = {iv["bone"]: iv["status"] for iv in record["intervals"]}
    assert status == {"LeftArm": "corrected", "RightUpLeg": "ignored"} and record["warnings"] == [], context
    out = B.read(tmp_path / "out" / "walk.bvh")
    for bone, reference, limit in (
        ("LeftArm", clean, 0.05),
        ("RightUpLeg", twisted, 1e-6),
        ("RightLeg", twisted, 1e-6),
    ):
        i = out.index(bone)
        moved = np.degrees(Q.angle_between(out.local_rotations(i), reference.local_rotations(i)))
        assert moved.max() < limit, (bone, moved.max())


@pytest.mark.parametrize(
    "case, options, status",
    [("missing input", [], EXIT_FAILED), ("bad threshold", ["--threshold", "0"], EXIT_USAGE)],
)
def test_command_exit_status(blender: Blender, installed: Path, tmp_path: Path, case, options, status):
    clip = tmp_path / "walk.bvh"
    B.write(clip, sample.walk(seconds=1.0))
    inputs = [clip, tmp_path / "no_such_clip.bvh"] if case == "missing input" else [clip]
    args = fill(readme_command("-c"), inputs, tmp_path / "out", *options)
    done = blender.run(*args, home=installed, cwd=tmp_path)
    context = no_traceback(done)
    assert done.returncode == status, context
    if status == EXIT_FAILED:
        assert "1 ok, 1 failed" in done.stdout, context


def test_command_interrupt_exit_130_no_partial_output(blender: Blender, installed: Path, tmp_path: Path):
    folder = long_clips(tmp_path / "clips")
    out_dir, scratch = tmp_path / "out", tmp_path / "scratch"
    args = fill(readme_command("-c"), [folder], out_dir, "--jobs", "2")
    status, out, err = interrupt(blender, args, installed, scratch)
    no_traceback((out, err))
    assert status == EXIT_INTERRUPTED, f"{status}\n{out}\n{err}"
    assert_no_partial_output(folder, out_dir, scratch)
