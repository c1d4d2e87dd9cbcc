# SPDX-License-Identifier: GPL-3.0-or-later
"""What keeping the original take costs: refine_object with and without keep_original, side by side.

The operator keeps a copy of the action on its first Refine Twist (so the animator can compare
and go back) and, on later runs, reads a digest of the chain keys to know whether it may work
from that copy. On the operator benchmark's armature (31 bones keyed on every one of 10,000
frames, the paper's error load), each repetition restores the twisted keys and times:

- plain: refine_object(..., keep_original=False), as the batch runs it;
- first: keep_original=True with no copy kept yet (the copy is made);
- later: keep_original=True with a copy kept (the digest is read; the keys differ, so it
  refines them as they are).

Run from the repository root with a bpy venv:
    .venvs/bpy45/bin/python benchmarks/original_speed.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import bpy
import numpy as np
from operator_speed import build, chain_curves, restore_keys, save_keys

import twist_refiner
from twist_refiner import anim_io, original, refine
from twist_refiner.core import engine


def timed(obj, *, keep: bool, drop_copy: bool) -> float:
    action = anim_io.assigned_action(obj)[0]
    kept = original.original_of(action)
    if drop_copy and kept is not None:
        original.forget(action, kept)
    bpy.context.view_layer.update()  # pending changes evaluated before the clock starts
    t0 = time.perf_counter()
    refine.refine_object(obj, scene=bpy.context.scene, settings=engine.RefineSettings(), keep_original=keep)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:])
    twist_refiner.register()
    try:
        print(f"Blender {bpy.app.version_string}, 10000 frames, 31 bones, {args.repeat} repetitions (median)")
        for variant, mode in (("Euler ZYX", "NATIVE"), ("Quaternion", "QUATERNION")):
            obj = build(mode, 10_000, np.random.default_rng(0), "paper")
            curves = chain_curves(obj)
            saved = save_keys(curves)
            runs: dict[str, list[float]] = {"plain": [], "first": [], "later": []}
            for _ in range(args.repeat):
                for name, keep, drop in (("plain", False, True), ("first", True, True), ("later", True, False)):
                    restore_keys(curves, saved)
                    runs[name].append(timed(obj, keep=keep, drop_copy=drop))
            plain, first, later = (statistics.median(runs[k]) for k in ("plain", "first", "later"))
            print(
                f"{variant:10}  plain {plain:.3f} s   first (copy made) {first:.3f} s = {first / plain:.2f}x   "
                f"later (digest read) {later:.3f} s = {later / plain:.2f}x"
            )
    finally:
        twist_refiner.unregister()


if __name__ == "__main__":
    main()
