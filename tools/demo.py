# SPDX-License-Identifier: GPL-3.0-or-later
"""The main job on the built-in example: make a clip, break it, refine it headlessly, compare.

    make demo                      (runs .venvs/bpy45/bin/python tools/demo.py)
    python tools/demo.py [--out demo_output] [--seed 7] [--estimator kinematic]

1. generates the sample walking clip (twist_refiner.core.sample; no download, no shared data),
2. injects level-shift twist errors with twist_refiner.core.synthetic,
3. runs the batch exactly as a user would: `python twist_refiner/batch.py -- ...`,
4. prints frames flagged and the twist error against the clean clip before and after.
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
from twist_refiner.core import metrics, sample, synthetic  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--out", default=str(REPO / "demo_output"), help="folder for the clips and the report (default demo_output/)"
    )
    parser.add_argument("--seed", type=int, default=7, help="random seed of the injected errors (default 7)")
    parser.add_argument("--estimator", default="kinematic", choices=("kinematic", "paper"))
    args = parser.parse_args()

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    clean_path, twisted_path = out / "sample_clean.bvh", out / "sample_twisted.bvh"
    refined_dir, report_path = out / "refined", out / "report.json"

    B.write(clean_path, sample.walk(seconds=4.0, fps=120.0))
    clean = B.read(clean_path)
    twisted, errors, columns = sample.with_twist_errors(clean, np.random.default_rng(args.seed))
    B.write(twisted_path, twisted, columns)
    names = sorted({e.chain.parent for e in errors})
    print(f"Sample clip: {len(clean.joints)} joints, {clean.frame_count} frames at {clean.fps:.0f} fps -> {clean_path}")
    print(
        f"Injected {len(errors)} twist errors on {', '.join(names)} "
        f"({sum(e.last - e.first + 1 for e in errors)} frames, {min(abs(e.offset) for e in errors):.0f}° to "
        f"{max(abs(e.offset) for e in errors):.0f}°) -> {twisted_path}"
    )

    def shown(path: Path) -> str:
        """Paths inside the repository as a user types them there."""
        return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)

    command = [
        sys.executable, "twist_refiner/batch.py", "--", shown(twisted_path),
        "--output", shown(refined_dir), "--overwrite", "--estimator", args.estimator, "--report", shown(report_path),
    ]  # fmt: skip
    print("\n$ " + " ".join(command), flush=True)
    env = dict(os.environ)
    user_dir = None
    if "BLENDER_USER_RESOURCES" not in env:
        user_dir = tempfile.mkdtemp(prefix="twist_refiner_demo_user_")
        env["BLENDER_USER_RESOURCES"] = user_dir  # keep ~/.config/blender untouched
    try:
        status = subprocess.run(command, cwd=REPO, env=env).returncode
    finally:
        if user_dir:
            shutil.rmtree(user_dir, ignore_errors=True)
    if status != 0:
        print(f"\nThe batch failed (exit status {status}); see {report_path}", file=sys.stderr)
        return status

    report = json.loads(report_path.read_text())
    record = report["files"][0]
    refined_path = REPO / record["output"]
    refined = B.read(refined_path)
    masks = synthetic.error_masks(errors, clean.frame_count)
    flagged = sum(iv["last_frame"] - iv["first_frame"] + 1 for iv in record["intervals"])
    before, after, elsewhere = [], [], []
    for name, mask in masks.items():
        i = clean.index(name)
        truth = clean.local_rotations(i)
        before.append(metrics.error_degrees(twisted.local_rotations(i), truth)[mask])
        after.append(metrics.error_degrees(refined.local_rotations(i), truth)[mask])
        elsewhere.append(metrics.error_degrees(refined.local_rotations(i), truth)[~mask])
    before, after, elsewhere = (np.concatenate(x) for x in (before, after, elsewhere))

    print("\nBefore / after (twist error against the clean clip, corrupted joints, error frames):")
    print(
        f"  frames flagged:  {flagged} in {len(record['intervals'])} intervals "
        f"({sum(e.last - e.first + 1 for e in errors)} frames were corrupted on {len(names)} chains)"
    )
    print(f"  error before:    mean {before.mean():7.2f}°   max {before.max():7.2f}°")
    print(f"  error after:     mean {after.mean():7.3f}°   max {after.max():7.3f}°")
    print(f"  other frames:    max change {elsewhere.max():.4f}° (should stay ~0)")
    print(
        f"  time:            {record['seconds']['total']:.2f} s (import {record['seconds']['import']:.2f}, "
        f"engine {record['seconds']['engine']:.2f}, export {record['seconds']['export']:.2f})"
    )
    print(f"\nRefined file: {refined_path}\nReport:       {report_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
