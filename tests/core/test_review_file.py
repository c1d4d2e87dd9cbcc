# SPDX-License-Identifier: GPL-3.0-or-later
"""A review file given to the console command: decisions taken on one run's report carried out by the next."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tests.core.helpers import REVIEWED_WALK, console, reviewed_walk_file
from twist_refiner.core import bvh as B
from twist_refiner.core import quaternion as Q
from twist_refiner.pipeline import arguments


def decision(src: Path, role: str, what: str) -> dict:
    bone, first, last, _degrees = REVIEWED_WALK[role]
    return {"file": str(src), "bone": bone, "first_frame": first, "last_frame": last, "decision": what}


def rows(report: Path) -> dict[str, dict]:
    (record,) = json.loads(report.read_text())["files"]
    return {iv["bone"]: iv for iv in record["intervals"]}


def test_a_review_file_corrects_a_held_row_and_leaves_an_ignored_one_as_it_was(tmp_path):
    src = tmp_path / "walk.bvh"
    clean, twisted = reviewed_walk_file(src)
    held, clear = REVIEWED_WALK["held"][0], REVIEWED_WALK["clear"][0]
    first = console(src, "--output", tmp_path / "first", "--report", tmp_path / "first.json")
    assert first.returncode == 0, first.stderr
    assert rows(tmp_path / "first.json")[held]["status"] == "slight"  # held for review
    assert rows(tmp_path / "first.json")[clear]["status"] == "corrected"

    review = tmp_path / "review.json"
    unmatched = {**decision(src, "held", "accept"), "bone": "LeftLeg"}
    review.write_text(
        json.dumps({"review": [decision(src, "held", "accept"), decision(src, "clear", "ignore"), unmatched]})
    )
    done = console(src, "--output", tmp_path / "out", "--report", tmp_path / "r.json", "--review", review)
    assert done.returncode == 0, done.stderr
    found = rows(tmp_path / "r.json")
    assert found[held]["status"] == "corrected" and found[held]["reason"].startswith("accepted in the review")
    assert found[clear]["status"] == "ignored" and not found[clear]["corrected"]
    (record,) = json.loads((tmp_path / "r.json").read_text())["files"]
    assert record["warnings"] == ['"walk": review: no interval of LeftLeg 101-200 to accept']
    assert record["counts"]["corrected"] == 1
    assert "walk.bvh: 2 intervals on 2 bones, 1 warning" in done.stdout  # the console says one was not done

    out = B.read(tmp_path / "out" / "walk.bvh")
    arm = clean.index(held)
    back = np.degrees(Q.angle_between(out.local_rotations(arm), clean.local_rotations(arm)))
    assert back.max() < 0.01  # the accepted 4° offset removed
    thigh = twisted.rotation_columns(twisted.index(clear)) + twisted.rotation_columns(twisted.index("RightLeg"))
    assert np.array_equal(out.motion[:, thigh], B.read(src).motion[:, thigh])  # the ignored row untouched


def test_a_row_a_review_cannot_accept_is_said_and_left_as_it_was(tmp_path):
    src = tmp_path / "walk.bvh"
    reviewed_walk_file(src)
    review = tmp_path / "review.json"
    review.write_text(json.dumps([decision(src, "held", "accept")]))
    # Longer than --max-interval, the arm's offset is two unreturned jumps: nothing bounds it.
    done = console(
        src, "--output", tmp_path / "out", "--report", tmp_path / "r.json", "--review", review, "--max-interval", "0.5"
    )
    assert done.returncode == 0, done.stderr
    (record,) = json.loads((tmp_path / "r.json").read_text())["files"]
    arm = [iv for iv in record["intervals"] if iv["bone"] == "LeftArm"]
    assert arm and all(iv["status"] == "too_long" and not iv["corrected"] for iv in arm)
    assert record["warnings"][-1] == (
        '"walk": review: LeftArm 101-200 (Flagged only: too long) cannot be accepted: only a row held for review '
        "(low confidence, slight and long, level not held) can; fix this one by hand"
    )
    src_arm = B.read(src)
    columns = src_arm.rotation_columns(src_arm.index("LeftArm"))
    assert np.array_equal(B.read(tmp_path / "out" / "walk.bvh").motion[:, columns], src_arm.motion[:, columns])


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        ("{", "cannot read review file"),
        ("[]", "expected a non-empty list"),
        ('[{"file": "walk.bvh", "bone": "A", "first_frame": 5, "last_frame": 2, "decision": "accept"}]', "is after"),
        ('[{"file": "walk.bvh", "bone": "A", "first_frame": 1, "last_frame": 2, "decision": "fix"}]', '"decision"'),
        ('[{"file": "walk.bvh", "bone": "A", "first_frame": 1.5, "last_frame": 2, "decision": "accept"}]', "whole"),
        ('[{"file": "walk.bvh", "first_frame": 1, "last_frame": 2, "decision": "accept"}]', '"bone"'),
        ('[{"file": "other.bvh", "bone": "A", "first_frame": 1, "last_frame": 2, "decision": "accept"}]', "not among"),
        (
            '[{"file": "walk.bvh", "bone": "A", "first_frame": 1, "last_frame": 9, "decision": "accept"},'
            ' {"file": "walk.bvh", "bone": "A", "first_frame": 5, "last_frame": 20, "decision": "ignore"}]',
            "both accepted and ignored",
        ),
    ],
)
def test_bad_review_files_are_refused_before_any_file_is_read(tmp_path, entries, message):
    src = tmp_path / "walk.bvh"
    reviewed_walk_file(src)
    review = tmp_path / "review.json"
    review.write_text(entries.replace('"walk.bvh"', json.dumps(str(src))).replace('"other.bvh"', '"/nowhere/x.bvh"'))
    done = console(src, "--output", tmp_path / "out", "--review", review)
    assert done.returncode == arguments.EXIT_USAGE
    assert "--review" in done.stderr and message in done.stderr
    assert not (tmp_path / "out").exists()


def test_review_decisions_travel_to_workers_unchanged(tmp_path):
    review = tmp_path / "review.json"
    review.write_text(
        json.dumps(
            [{"file": "a.bvh", "bone": "A", "first_frame": 1, "last_frame": 2, "decision": "ignore", "object": "X"}]
        )
    )
    options = arguments.validate(
        arguments.build_parser().parse_args(["a.bvh", "-o", str(tmp_path / "o"), "--review", str(review)])
    ).options
    assert options.review[0].object == "X" and options.review[0].file == str(Path("a.bvh").resolve())
    assert arguments.Options.from_json(json.loads(json.dumps(options.to_json()))) == options


def readme_review_snippet() -> str:
    """The README's Python lines that turn a report into a review file."""
    text = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    start = text.index("```python", text.index("is turned into a review file")) + len("```python")
    return textwrap.dedent(text[start : text.index("```", start)])


def test_the_readmes_lines_turn_a_report_into_a_review_the_next_run_carries_out(tmp_path):
    src = tmp_path / "walk.bvh"
    reviewed_walk_file(src)
    first = console(src, "--output", tmp_path / "out", "--report", tmp_path / "report.json", "--detect-only")
    assert first.returncode == 0, first.stderr
    made = subprocess.run([sys.executable, "-c", readme_review_snippet()], cwd=tmp_path, capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    done = console(
        src, "--output", tmp_path / "out", "--report", tmp_path / "r.json", "--review", tmp_path / "review.json"
    )
    assert done.returncode == 0, done.stderr
    assert rows(tmp_path / "r.json")["LeftArm"]["reason"].startswith("accepted in the review")
