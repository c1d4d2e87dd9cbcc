# SPDX-License-Identifier: GPL-3.0-or-later
"""The paper's experiment and the hinge-crossing one on a folder of BVH clips, and the clips as they are.

    python benchmarks/experiment.py [FOLDER] [--seeds 0 1 2] [--threshold 120] [--real-data-only]

FOLDER defaults to ../shared/data/cmu beside the repository. Needs numpy only. Prints, side by
side in one run: the paper's protocol (published figures, both estimators, natural motion,
60 and 30 fps, the paper's chains and every chain), the hinge-crossing protocol (both
estimators at 120, 60 and 30 fps, natural motion), every interval found in the clips without
injection with its evidence, the known real events, the roll flips an independent scan finds
(`flip_scan`) and what the engine makes of them, and the core's throughput.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from twist_refiner.core import bvh, engine, experiment, roll_flip  # noqa: E402

PAPER_JOINTS = ("Shoulder", "Arm", "ForeArm", "UpLeg", "Leg")
THROUGHPUT_PASSES = 7
HINGE_JOINTS = ("Arm", "UpLeg")

REAL_EVENTS = (
    ("05_13", "RightArm", 434, 444),
    ("05_13", "RightArm", 476, 484),
    ("05_03", "RightArm", 53, 56),
    ("05_06", "RightArm", 530, 533),
    ("05_08", "RightArm", 246, 249),
    ("05_11", "RightArm", 280, 283),
    ("05_16", "RightArm", 248, 251),
    ("05_17", "RightArm", 389, 392),
    ("05_20", "RightArm", 766, 769),
)
"""Real errors of CMU clips (clip, parent, first and last frame, 0-based with the T-pose frame):
the upper arm's roll flips as the elbow straightens and the hand turns the other way."""

ROWS = [
    ("error frames", "frames", 0),
    ("refined frames", "refined", 0),
    ("FSR %", "fsr", 2),
    ("MAE before °", "mae_before", 2),
    ("MAE after °", "mae_after", 2),
    ("RMSE before °", "rmse_before", 2),
    ("RMSE after °", "rmse_after", 2),
    ("errors removed %", "removed", 2),
]


def fmt(value, digits=2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def print_table(title: str, columns, joints, published: bool) -> None:
    """One markdown table: a column per (name, Tally or None for the published figures)."""
    print(f"\n{title}\n")
    print("| metric | " + " | ".join(name for name, _ in columns) + " |")
    print("|" + "---|" * (len(columns) + 1))
    summaries = [None if t is None else t.overall.summary() for _, t in columns]
    for label, key, digits in ROWS:
        cells = [fmt(experiment.PAPER_TABLE.get(key) if s is None else s[key], digits) for s in summaries]
        print(f"| {label} | " + " | ".join(cells) + " |")
    for joint in joints:
        cells = []
        for _, tally in columns:
            if tally is None:
                cells.append(experiment.PAPER_JOINTS[joint])
                continue
            s = tally.joints.get(joint)
            s = s.summary() if s else None
            cells.append("-" if not s or not s["frames"] else f"FSR {s['fsr']:.2f}, RER {s['rer']:.2f}")
        print(f"| {joint} | " + " | ".join(cells) + " |")
    away = ["-" if t is None else _away(t) for _, t in columns]
    print("| FSR % away from the clip's own intervals (frames) | " + " | ".join(away) + " |")
    for label, attr in (
        ("collateral change p99 / max °", "collateral"),
        ("clean clips, outside their listed intervals, p99 / max °", "clean_outside"),
        ("clean clips, every frame, p99 / max °", "clean"),
    ):
        cells = []
        for _, tally in columns:
            if tally is None:
                cells.append("-")
                continue
            s = getattr(tally, attr).summary()
            cells.append(f"{s['p99']:.3f} / {s['max']:.3f}")
        print(f"| {label} | " + " | ".join(cells) + " |")


def _away(tally: experiment.Tally) -> str:
    s = tally.away.summary()
    worst = min((v.summary()["fsr"] for v in tally.away_joints.values() if v.summary()["frames"]), default=None)
    return f"{s['fsr']:.2f} ({s['frames']}; worst joint {fmt(worst)})"


def synthetic_tables(paths, seeds, threshold) -> None:
    """Both protocols, both estimators, at 120, 60 and 30 fps."""
    runs = {}
    kw = {"seeds": seeds, "threshold": threshold}
    for every in (1, 2, 4):
        clips = experiment.load(paths, every=every)
        full = every == 1
        paper_protocols = ("plain", "natural") if full else ("plain",)
        hinge_protocols = ("hinge", "hinge natural") if full else ("hinge",)
        ests = engine.ESTIMATORS if full else ("kinematic",)
        runs[every, "paper chains"] = experiment.run(clips, estimators=ests, protocols=paper_protocols, **kw)
        runs[every, "all chains"] = experiment.run(
            clips, estimators=("kinematic",), protocols=("plain",), hinges=True, **kw
        )
        runs[every, "hinge"] = experiment.run(clips, estimators=engine.ESTIMATORS, protocols=hinge_protocols, **kw)
    trimmed = experiment.run(experiment.load(paths, drop_first=1), estimators=("paper",), protocols=("plain",), **kw)
    paper = [
        ("paper (published)", None),
        ("paper", runs[1, "paper chains"]["plain"]["paper"]),
        ("paper, T-pose dropped", trimmed["plain"]["paper"]),
        ("kinematic", runs[1, "paper chains"]["plain"]["kinematic"]),
        ("kinematic, natural", runs[1, "paper chains"]["natural"]["kinematic"]),
        ("paper, natural", runs[1, "paper chains"]["natural"]["paper"]),
        ("kinematic, 60 fps", runs[2, "paper chains"]["plain"]["kinematic"]),
        ("kinematic, 30 fps", runs[4, "paper chains"]["plain"]["kinematic"]),
        ("kinematic, all chains", runs[1, "all chains"]["plain"]["kinematic"]),
        ("kinematic, all chains, 60 fps", runs[2, "all chains"]["plain"]["kinematic"]),
        ("kinematic, all chains, 30 fps", runs[4, "all chains"]["plain"]["kinematic"]),
    ]
    print_table("The paper's protocol (offset on a parent, its child compensated)", paper, PAPER_JOINTS, True)
    hinge = [
        ("kinematic", runs[1, "hinge"]["hinge"]["kinematic"]),
        ("paper", runs[1, "hinge"]["hinge"]["paper"]),
        ("kinematic, natural", runs[1, "hinge"]["hinge natural"]["kinematic"]),
        ("paper, natural", runs[1, "hinge"]["hinge natural"]["paper"]),
        ("kinematic, 60 fps", runs[2, "hinge"]["hinge"]["kinematic"]),
        ("paper, 60 fps", runs[2, "hinge"]["hinge"]["paper"]),
        ("kinematic, 30 fps", runs[4, "hinge"]["hinge"]["kinematic"]),
        ("paper, 30 fps", runs[4, "hinge"]["hinge"]["paper"]),
    ]
    print_table(
        "The hinge-crossing protocol (offset on the upper arm or thigh, forearm or shin as it was, "
        "hand or foot compensated; every chain refined)",
        hinge,
        HINGE_JOINTS,
        False,
    )


def real_data(paths) -> None:
    """Every interval found in the clips as they are, with its evidence, and the known events."""
    print("\nThe clips as they are (no injection), the default chains (each limb in the form the clip supports)\n")
    header = ("clip", "chain", "frames", "offset °", "confidence", "corrected", "parent twist °", "child twist °")
    print("| " + " | ".join((*header, "sum °", "hinge °")) + " |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    found = corrected = 0
    flips = []
    for path in paths:
        clip = bvh.read(path)
        skel = experiment.bvh_skeleton(clip, path.stem)
        listed, refined = experiment.real_intervals(skel)
        flips += experiment.check_flips(skel, clip, listed, refined)
        for r in listed:
            iv = r.interval
            found += 1
            corrected += iv.corrected
            twist = " -> ".join(f"{v:.0f}" for v in r.parent_twist), " -> ".join(f"{v:.0f}" for v in r.child_twist)
            total = " -> ".join(f"{v:.0f}" for v in r.twist_sum)
            print(
                f"| {r.clip} | {r.chain.label} | {iv.first}-{iv.last} | {iv.peak:.1f} | {iv.confidence:.2f} | "
                f"{'yes' if iv.corrected else 'no'} | {twist[0]} | {twist[1]} | {total} | {r.hinge:.0f} |"
            )
    print(f"\n{found} intervals in {len(paths)} clips, {corrected} corrected, {found - corrected} flagged only")
    print("\nKnown real events (RightArm across the elbow)\n")
    print("| clip | frames | flagged | corrected | largest twist step after ° | hand moved ° |")
    print("|---|---|---|---|---|---|")
    folder = Path(paths[0]).parent
    for name, parent, first, last in REAL_EVENTS:
        path = folder / f"{name}.bvh"
        if not path.exists():
            print(f"| {name} | {first}-{last} | clip not in {folder} | | | |")
            continue
        clip = bvh.read(path)
        check = experiment.check_event(experiment.bvh_skeleton(clip, name), clip, parent, first, last)
        step = f"{check.largest_step:.1f}" if check.corrected else "-"
        print(
            f"| {name} | {first}-{last} | {'yes' if check.flagged else 'no'} | {'yes' if check.corrected else 'no'} | "
            f"{step} | {check.child_moved:.2e} |"
        )
    flip_table(flips)


def flip_table(checks) -> None:
    """The roll flips the scan of the files' own rotations finds (`flip_scan`), how many the engine flags
    (by paired jumps, or by its roll-flip pass alone) and corrects, and each one it does not correct, with
    its evidence."""
    flagged = sum(c.flagged for c in checks)
    corrected = sum(c.corrected for c in checks)
    paired = sum(c.paired for c in checks)
    print(
        f"\nRoll flips in the files (flip_scan: parent twist >= {roll_flip.FLIP_TWIST:g}° within "
        f"{roll_flip.FLIP_SECONDS:g} s, the child across the hinge cancelling >= {1 - roll_flip.CANCEL_SHARE:.0%}, "
        f"hinge bent <= {roll_flip.STRAIGHT:g}°): {len(checks)}, flagged {flagged} ({paired} by paired jumps, "
        f"{flagged - paired} by the roll-flip pass alone), corrected {corrected}"
    )
    for title, rows in (
        ("not flagged", [c for c in checks if not c.flagged]),
        ("flagged, not corrected", [c for c in checks if c.flagged and not c.corrected]),
    ):
        print(f"\nScan events {title}: {len(rows)}\n")
        head = ("clip", "chain", "frames", "parent twist °", "child twist °", "sum change °", "hinge °", "after °")
        print("| " + " | ".join((*head, "intervals")) + " |")
        print("|---|---|---|---|---|---|---|---|---|")
        for c in rows:
            f = c.flip
            listed = ", ".join(
                f"{iv.first}-{iv.last} {iv.peak:.0f}° {iv.held or 'corrected'} {iv.confidence:.2f}"
                for iv in c.intervals
            )
            print(
                f"| {f.clip} | {f.chain.parent} | {f.first}-{f.last} | {f.parent[0]:.0f} -> {f.parent[1]:.0f} | "
                f"{f.child[0]:.0f} -> {f.child[1]:.0f} | {f.sum_change:.1f} | {f.bend:.0f} | {c.residual:.0f} | "
                f"{listed or '-'} |"
            )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", nargs="?", default=str(REPO.parent / "shared" / "data" / "cmu"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="injection seeds (default 0 1 2)")
    parser.add_argument("--threshold", type=float, default=engine.DEFAULT_THRESHOLD, help="degrees per second")
    parser.add_argument("--real-data-only", action="store_true", help="only the clips as they are")
    args = parser.parse_args(argv)

    paths = sorted(Path(args.folder).glob("*.bvh"))
    if not paths:
        print(f"no .bvh files in {args.folder}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    print(f"{len(paths)} clips from {args.folder}; seeds {args.seeds}; threshold {args.threshold:g} deg/s")
    if not args.real_data_only:
        synthetic_tables(paths, args.seeds, args.threshold)
    real_data(paths)
    if not args.real_data_only:
        clips = experiment.load(paths)
        # The best pass: on a shared machine one pass can take a third longer than the next.
        speeds = {e: experiment.throughput(clips, e, repeats=THROUGHPUT_PASSES) for e in engine.ESTIMATORS}
        frames = sum(c.samples for c in clips)
        chain_frames = sum(len(c.order) * c.samples for c in clips)
        print(
            f"\nCore throughput (refine_chains on the {len(clips)} clean clips, every chain, {frames} frames, "
            f"{chain_frames} chain-frames, one core, best of {THROUGHPUT_PASSES}): "
            + ", ".join(f"{e} {v / 1e6:.2f} M chain-frames/s" for e, v in speeds.items())
        )
    print(f"finished in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
