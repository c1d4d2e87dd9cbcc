# SPDX-License-Identifier: GPL-3.0-or-later
"""The paper's experiment on a folder of BVH clips, side by side with the published figures.

    python benchmarks/experiment.py [FOLDER] [--seeds 0 1 2] [--threshold 120]

FOLDER defaults to ../shared/data/cmu beside the repository. Needs numpy only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from twist_refiner.core import engine, experiment  # noqa: E402

JOINTS = ("Shoulder", "Arm", "ForeArm", "UpLeg", "Leg")


def fmt(value, digits=2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", nargs="?", default=str(REPO.parent / "shared" / "data" / "cmu"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="injection seeds (default 0 1 2)")
    parser.add_argument("--threshold", type=float, default=engine.DEFAULT_THRESHOLD, help="degrees per second")
    args = parser.parse_args(argv)

    paths = sorted(Path(args.folder).glob("*.bvh"))
    if not paths:
        print(f"no .bvh files in {args.folder}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    clips = experiment.load(paths)
    full = experiment.run(clips, seeds=args.seeds, threshold=args.threshold)
    trimmed = experiment.run(
        experiment.load(paths, drop_first=1),
        seeds=args.seeds,
        threshold=args.threshold,
        estimators=("paper",),
        protocols=("plain",),
    )
    rates = {
        every: experiment.run(
            experiment.load(paths, every=every),
            seeds=args.seeds,
            threshold=args.threshold,
            estimators=("kinematic",),
            protocols=("plain",),
        )
        for every in (2, 4)
    }
    speeds = {e: experiment.throughput(clips, e) for e in engine.ESTIMATORS}
    elapsed = time.perf_counter() - started

    columns = [
        ("paper (published)", None),
        ("paper", full["plain"]["paper"]),
        ("paper, T-pose dropped", trimmed["plain"]["paper"]),
        ("kinematic", full["plain"]["kinematic"]),
        ("kinematic, natural", full["natural"]["kinematic"]),
        ("paper, natural", full["natural"]["paper"]),
        ("kinematic, 60 fps", rates[2]["plain"]["kinematic"]),
        ("kinematic, 30 fps", rates[4]["plain"]["kinematic"]),
    ]
    print(f"{len(paths)} clips from {args.folder}; seeds {args.seeds}; threshold {args.threshold:g} deg/s\n")
    header = "| metric | " + " | ".join(name for name, _ in columns) + " |"
    print(header)
    print("|" + "---|" * (len(columns) + 1))
    rows = [
        ("error frames", "frames", 0),
        ("refined frames", "refined", 0),
        ("FSR %", "fsr", 2),
        ("MAE before °", "mae_before", 2),
        ("MAE after °", "mae_after", 2),
        ("RMSE before °", "rmse_before", 2),
        ("RMSE after °", "rmse_after", 2),
        ("errors removed %", "removed", 2),
    ]
    summaries = [None if t is None else t.overall.summary() for _, t in columns]
    for label, key, digits in rows:
        cells = []
        for s in summaries:
            value = experiment.PAPER_TABLE.get(key) if s is None else s[key]
            cells.append(fmt(value, digits))
        print(f"| {label} | " + " | ".join(cells) + " |")
    for joint in JOINTS:
        cells = []
        for _, tally in columns:
            if tally is None:
                cells.append(experiment.PAPER_JOINTS[joint])
                continue
            s = tally.joints.get(joint)
            s = s.summary() if s else None
            cells.append("-" if not s or not s["frames"] else f"FSR {s['fsr']:.2f}, RER {s['rer']:.2f}")
        print(f"| {joint} | " + " | ".join(cells) + " |")
    for label, attr in (("collateral change p99 / max °", "collateral"), ("clean clips p99 / max °", "clean")):
        cells = ["-"]
        for _, tally in columns[1:]:
            s = getattr(tally, attr).summary()
            cells.append(f"{s['p99']:.3f} / {s['max']:.3f}")
        print(f"| {label} | " + " | ".join(cells) + " |")
    frames = sum(next(iter(c.rotations.values())).shape[0] for c in clips)
    chain_frames = sum(len(c.chains) * next(iter(c.rotations.values())).shape[0] for c in clips)
    print(
        f"\nCore throughput (refine_chains on the {len(clips)} clean clips, {frames} frames, "
        f"{chain_frames} chain-frames, one core, best of 3): "
        + ", ".join(f"{e} {v / 1e6:.2f} M chain-frames/s" for e, v in speeds.items())
    )
    print(f"finished in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
