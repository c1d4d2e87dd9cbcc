# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless batch: refine whole folders of .bvh, .fbx and .blend clips from the command line.

    blender -b --python twist_refiner/batch.py -- INPUT... --output DIR [options]
    python twist_refiner/batch.py -- INPUT... --output DIR [options]      (bpy as a module)
    blender -c twist_refiner INPUT... --output DIR [options]             (extension installed)

Every file goes through the same Blender-side job as the panel's button
(`refine.refine_object`), in a fresh empty file. BVH output keeps the input's text and
changes only the corrected joints' rotation values; FBX goes through Blender's exporter;
a .blend is saved as a copy. Inputs are never written; outputs appear only complete
(temp file beside the output, then rename), so an interrupted run leaves no partial file.
"""

from __future__ import annotations

if __name__ == "__main__" and not __package__:
    # Run as a file: relative imports need the package, so load it from the folder that
    # holds it (the repository root, or the extensions folder for an installed copy).
    import pathlib
    import sys

    try:
        import bpy
    except ImportError:
        sys.exit("twist_refiner/batch.py needs Blender: run it as `blender -b --python twist_refiner/batch.py -- ...`")
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
    from twist_refiner import batch as _batch

    sys.exit(_batch.main_from_script())

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

import bpy
import numpy as np

from . import action_data, anim_io, refine, rig_chains
from .core import bvh as core_bvh
from .core import engine
from .core import quaternion as Q
from .core.chains import Chain

CLI_ID = "twist_refiner"
FORMATS = {".bvh": "bvh", ".fbx": "fbx", ".blend": "blend"}
TEMP_TAG = ".twist-tmp-"
"""Temp outputs are hidden files `.NAME.twist-tmp-PID-XXXX.EXT` beside the final output."""

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

WORKER_FLAG = "--twist-refiner-worker"
"""`batch.py -- --twist-refiner-worker JOB.json`: how the parent starts a worker (internal)."""

FBX_EXPORT = dict(
    use_selection=False,
    use_custom_props=True,
    add_leaf_bones=False,
    bake_anim=True,
    bake_anim_use_all_bones=True,
    bake_anim_use_nla_strips=False,
    bake_anim_use_all_actions=False,
    bake_anim_force_startend_keying=True,
    bake_anim_step=1.0,
    bake_anim_simplify_factor=0.0,
)
"""Exporter options: every frame of the refined action, custom properties, no added bones."""


# --- Arguments ---------------------------------------------------------------------------


def build_parser(prog: str = "twist_refiner/batch.py") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description=(
            "Find and remove axial twist errors in .bvh, .fbx and .blend files. Each refined file is "
            "written under --output with the same name and format; inputs are never modified."
        ),
        epilog=(
            "Exit status: 0 when every file was refined (or checked, with --detect-only), 1 when any "
            "file failed or was skipped, 2 for bad arguments, 130 when interrupted."
        ),
    )
    parser.add_argument("inputs", nargs="+", metavar="INPUT", help="files, or folders of .bvh/.fbx/.blend files")
    parser.add_argument(
        "--output", "-o", required=True, metavar="DIR", help="folder for the refined files (created if missing)"
    )
    parser.add_argument(
        "--recursive", "-r", action="store_true", help="also take files in sub-folders, keeping their relative paths"
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=engine.DEFAULT_THRESHOLD,
        metavar="DEG_PER_S",
        help=f"smallest counter-rotation speed flagged, degrees per second (default {engine.DEFAULT_THRESHOLD:g})",
    )
    parser.add_argument(
        "--estimator", choices=engine.ESTIMATORS, default="kinematic", help="child-twist estimator (default kinematic)"
    )
    parser.add_argument(
        "--max-interval",
        type=float,
        default=engine.DEFAULT_MAX_INTERVAL,
        metavar="SECONDS",
        help=f"an offset lasting longer than this is flagged but not corrected (default {engine.DEFAULT_MAX_INTERVAL:g})",
    )
    parser.add_argument(
        "--chains",
        default="auto",
        metavar="auto|FILE.json",
        help='"auto" (default: detected from bone names, or the chains stored with the armature) or a JSON '
        'file: [{"parent": "LeftArm", "child": "LeftForeArm", "grandchild": "LeftHand"}, ...]',
    )
    parser.add_argument(
        "--detect-only", action="store_true", help="only flag intervals: write the report, no output files"
    )
    parser.add_argument("--jobs", "-j", type=int, default=1, metavar="N", help="parallel Blender processes (default 1)")
    parser.add_argument("--report", metavar="PATH", help="write a JSON report of the run to PATH")
    parser.add_argument("--overwrite", action="store_true", help="replace output files that already exist")
    return parser


def load_chains(path: str) -> list[Chain]:
    """Chains from a JSON file: a list (or {"chains": list}) of {parent, child[, grandchild]}."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read chains file {path}: {exc}") from None
    if isinstance(data, dict):
        data = data.get("chains")
    if not isinstance(data, list) or not data:
        raise ValueError(f"{path}: expected a non-empty list of chains")
    chains = []
    for i, item in enumerate(data):
        if (
            not isinstance(item, dict)
            or not isinstance(item.get("parent"), str)
            or not isinstance(item.get("child"), str)
        ):
            raise ValueError(f'{path}: chain {i + 1} needs "parent" and "child" bone names')
        grandchild = item.get("grandchild") or None
        if grandchild is not None and not isinstance(grandchild, str):
            raise ValueError(f'{path}: chain {i + 1}: "grandchild" must be a bone name')
        chains.append(Chain(item["parent"], item["child"], grandchild))
    return chains


@dataclasses.dataclass(frozen=True)
class Options:
    """Everything a worker needs to process files the way the parent was asked to."""

    threshold: float
    estimator: str
    max_interval: float
    chains: list[Chain] | None
    chains_source: str
    detect_only: bool
    overwrite: bool

    @property
    def settings(self) -> engine.RefineSettings:
        return engine.RefineSettings(self.threshold, self.estimator, self.max_interval)

    def to_json(self) -> dict:
        return {
            "threshold": self.threshold,
            "estimator": self.estimator,
            "max_interval": self.max_interval,
            "chains": None if self.chains is None else [_chain_json(c) for c in self.chains],
            "chains_source": self.chains_source,
            "detect_only": self.detect_only,
            "overwrite": self.overwrite,
        }

    @classmethod
    def from_json(cls, data: dict) -> Options:
        chains = data["chains"]
        return cls(
            data["threshold"],
            data["estimator"],
            data["max_interval"],
            None if chains is None else [Chain(c["parent"], c["child"], c.get("grandchild")) for c in chains],
            data["chains_source"],
            data["detect_only"],
            data["overwrite"],
        )


def _chain_json(chain: Chain) -> dict:
    return {"parent": chain.parent, "child": chain.child, "grandchild": chain.grandchild}


# --- Which files -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Item:
    """One input and where its output goes."""

    input: str
    output: str
    format: str | None  # None: unsupported suffix
    problem: str | None = None  # refused before any work (same path, duplicate output)


def collect(inputs: list[str], output_dir: Path, recursive: bool) -> list[Item]:
    """The files to process, in a stable order, with their output paths and early problems."""
    items: list[Item] = []
    seen_outputs: dict[str, str] = {}
    for raw in inputs:
        path = Path(raw)
        if path.is_dir():
            pattern = path.rglob("*") if recursive else path.glob("*")
            found = sorted(p for p in pattern if p.is_file() and p.suffix.lower() in FORMATS and TEMP_TAG not in p.name)
            pairs = [(p, output_dir / p.relative_to(path)) for p in found]
        else:
            pairs = [(path, output_dir / path.name)]
        for src, dst in pairs:
            fmt = FORMATS.get(src.suffix.lower())
            problem = None
            if not src.is_file():
                problem = "no such file" if not src.exists() else "not a regular file"
            elif fmt is None:
                problem = f"unsupported file type {src.suffix or '(none)'!r}; use .bvh, .fbx or .blend"
            elif _same_path(src, dst):
                problem = "the output would be the input itself; choose another --output folder"
            key = os.path.normcase(os.path.abspath(dst))
            if problem is None and key in seen_outputs:
                problem = f"{seen_outputs[key]} is already written to {dst}"
            seen_outputs.setdefault(key, str(src))
            items.append(Item(str(src), str(dst), fmt, problem))
    return items


def _same_path(a: Path, b: Path) -> bool:
    if b.exists():
        try:
            return os.path.samefile(a, b)
        except OSError:
            return False
    return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


# --- One file ----------------------------------------------------------------------------


class FileError(Exception):
    """This file cannot be processed; the message is for the report."""


_interrupted = threading.Event()
"""Set by Ctrl-C or SIGTERM. Blender turns an exception raised inside an operator (an
importer, say) into a RuntimeError, so the flag is what tells an interrupt apart."""


def _interrupt(signum, frame):
    _interrupted.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def _quiet():
    """Send what Blender and its importers print to stdout (C and Python) to /dev/null."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


_UMASK = os.umask(0o022)
os.umask(_UMASK)
"""The process's umask: reading it means setting it, so it is read once, at import."""


def _temp_path(output: Path) -> Path:
    """A fresh hidden temp file beside `output` (same folder, so the rename is atomic)."""
    fd, name = tempfile.mkstemp(
        prefix=f".{output.stem}{TEMP_TAG}{os.getpid()}-", suffix=output.suffix, dir=output.parent
    )
    os.close(fd)
    os.chmod(name, 0o666 & ~_UMASK)  # mkstemp makes it private; outputs get the usual mode
    return Path(name)


def _armatures() -> list[bpy.types.Object]:
    """Armature objects with an assigned action, one per action (a shared action is refined once)."""
    seen = set()
    out = []
    for obj in sorted(bpy.data.objects, key=lambda o: o.name):
        if obj.type != "ARMATURE":
            continue
        action, _slot = anim_io.assigned_action(obj)
        if action is None or action.name in seen:
            continue
        seen.add(action.name)
        out.append(obj)
    return out


def _read_rotations(obj: bpy.types.Object, names: list[str]) -> dict[str, action_data.BoneKeys]:
    channels = anim_io.channels_for(obj)
    out = {}
    for name in names:
        keys = action_data.read_bone(channels, obj.pose.bones[name], None)
        if keys is not None:
            out[name] = keys
    return out


def _bvh_joint_bones(obj: bpy.types.Object, clip: core_bvh.BVH) -> list[str]:
    """The bone of each BVH joint (the importer names bones after joints)."""
    bones = obj.data.bones
    missing = [j.name for j in clip.joints if bones.get(j.name) is None]
    if missing:
        raise FileError(f"the imported armature has no bone for joint(s) {', '.join(missing[:5])}")
    return [j.name for j in clip.joints]


def _refined_bvh_text(obj, clip: core_bvh.BVH, before: dict[str, action_data.BoneKeys], changed: list[str]) -> str:
    """The input's text with the changed joints' rotation channels recomputed.

    The importer sets pose = R_rest⁻¹ · R_bvh · R_rest, so the file's new rotation is
    (R_rest · Δ · R_rest⁻¹) · R_bvh with Δ = pose_new · pose_old⁻¹ the change refine made;
    frames refine left alone get Δ = identity and keep their exact values.
    """
    after = _read_rotations(obj, changed)
    columns: list[int] = []
    for name in changed:
        i = clip.index(name)
        old, new = before[name], after[name]
        if not np.array_equal(old.frames, new.frames) or len(new.frames) != clip.frame_count:
            raise FileError(f'"{name}" is keyed on {len(new.frames)} frames, the file has {clip.frame_count}')
        try:
            cols = clip.rotation_columns(i)
        except core_bvh.BVHError as exc:
            raise FileError(str(exc)) from None
        rest = core_bvh.rest_rotations(np.array(obj.data.bones[name].matrix_local, dtype=float)[:3, :3])
        delta = Q.multiply(new.quaternions(), Q.conjugate(old.quaternions()))
        local_delta = core_bvh.local_from_pose(rest, delta)
        clip.set_local_rotations(i, Q.multiply(local_delta, clip.local_rotations(i)))
        columns += cols
    return core_bvh.dumps(clip, columns)


def _import(item: Item) -> core_bvh.BVH | None:
    """Load the input into a fresh file; returns the parsed BVH for .bvh inputs."""
    path = item.input
    if os.path.getsize(path) == 0:
        raise FileError("the file is empty")
    if item.format == "blend":
        try:
            with _quiet():
                bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
        except RuntimeError as exc:
            raise FileError(f"cannot open the .blend: {_blender_message(exc)}") from None
        return None
    with _quiet():
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    if item.format == "bvh":
        try:
            clip = core_bvh.read(path)
        except (core_bvh.BVHError, OSError) as exc:
            raise FileError(f"not a readable BVH: {exc}") from None
        if clip.frame_count < 1:
            raise FileError("the BVH has no frames")
        try:
            with _quiet():
                result = bpy.ops.import_anim.bvh(filepath=path, rotate_mode="NATIVE", update_scene_fps=True)
        except Exception as exc:  # the importer raises plain Exceptions on bad input
            raise FileError(f"Blender's BVH importer failed: {_blender_message(exc)}") from None
        if result != {"FINISHED"}:
            raise FileError("Blender's BVH importer did not finish")
        return clip
    try:
        with _quiet():
            result = bpy.ops.import_scene.fbx(filepath=path, use_custom_props=True, use_anim=True)
    except Exception as exc:
        raise FileError(f"Blender's FBX importer failed: {_blender_message(exc)}") from None
    if result != {"FINISHED"}:
        raise FileError("Blender's FBX importer did not finish")
    return None


def _blender_message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


def _export(item: Item, tmp: Path, clip, refined: list[tuple], before) -> None:
    """Write the refined file to `tmp` in the input's format."""
    if item.format == "bvh":
        changed = [name for obj, summary in refined for name in summary.bones_changed]
        if changed:
            obj = refined[0][0]
            text = _refined_bvh_text(obj, clip, before, changed)
        else:
            text = clip.source
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)
    elif item.format == "fbx":
        scene = bpy.context.scene
        starts, ends = zip(*(anim_io.assigned_action(obj)[0].frame_range for obj, _ in refined))
        scene.frame_start, scene.frame_end = int(np.floor(min(starts))), int(np.ceil(max(ends)))
        with _quiet():
            result = bpy.ops.export_scene.fbx(filepath=str(tmp), **FBX_EXPORT)
        if result != {"FINISHED"}:
            raise FileError("Blender's FBX exporter did not finish")
    else:
        # Blender keeps an existing file as a .blend1 backup: let it save a new file.
        tmp.unlink()
        with _quiet():
            bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True)


def _interval_json(iv) -> dict:
    return {
        "bone": iv.bone,
        "child": iv.child,
        "first_frame": iv.frame_start,
        "last_frame": iv.frame_end,
        "peak": round(float(iv.peak), 3),
        "confidence": round(float(iv.confidence), 3),
        "corrected": bool(iv.corrected),
    }


def process(item: Item, options: Options) -> dict:
    """Process one file; returns its report record. Never raises for a bad file."""
    t_start = time.perf_counter()
    record: dict = {
        "input": item.input,
        "output": None,
        "format": item.format,
        "status": "error",
        "error": None,
        "armatures": [],
        "intervals": [],
        "counts": {
            "armatures": 0,
            "chains": 0,
            "intervals": 0,
            "corrected": 0,
            "bones_flagged": 0,
            "bones_changed": 0,
            "frames": 0,
        },
        "seconds": {"import": 0.0, "engine": 0.0, "export": 0.0, "total": 0.0},
        "warnings": [],
    }
    tmp: Path | None = None
    output = Path(item.output)
    try:
        if item.problem:
            raise FileError(item.problem)
        if not options.detect_only and output.exists() and not options.overwrite:
            record["status"] = "skipped"
            record["error"] = f"{output} exists; use --overwrite to replace it"
            return record

        t0 = time.perf_counter()
        clip = _import(item)
        record["seconds"]["import"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        armatures = _armatures()
        if not armatures:
            raise FileError("no armature with an assigned action")
        refined = []
        before: dict[str, action_data.BoneKeys] = {}
        frames = 0
        for obj in armatures:
            action, _slot = anim_io.assigned_action(obj)
            entry = {
                "object": obj.name,
                "action": action.name,
                "frame_range": [float(v) for v in action.frame_range],
                "chains": [],
            }
            record["armatures"].append(entry)
            chains = list(options.chains if options.chains is not None else rig_chains.chains_for_object(obj))
            if not chains:
                entry["skipped"] = "no recognizable joint chains (bone names unknown; pass --chains FILE.json)"
                continue
            entry["chains"] = [_chain_json(c) for c in chains]
            if clip is not None and not options.detect_only:
                before = _read_rotations(obj, _bvh_joint_bones(obj, clip))
            try:
                summary = refine.refine_object(
                    obj,
                    settings=options.settings,
                    chains=chains,
                    frame_range="ACTION",
                    detect_only=options.detect_only,
                )
            except refine.RefineError as exc:
                if len(armatures) == 1:
                    raise FileError(f'"{obj.name}": {exc}') from None
                # One armature of a .blend that cannot be refined leaves the others to be.
                entry["skipped"] = str(exc)
                continue
            ivs = [iv for c in chains for iv in summary.intervals.get(c, [])]
            entry["intervals"] = [_interval_json(iv) for iv in ivs]
            entry["bones_changed"] = list(summary.bones_changed)
            entry["message"] = summary.message
            record["intervals"] += entry["intervals"]
            record["warnings"] += [f'"{obj.name}": {w}' for w in summary.warnings]
            frames = max(
                frames,
                clip.frame_count if clip is not None else round(action.frame_range[1] - action.frame_range[0]) + 1,
            )
            refined.append((obj, summary))
        record["seconds"]["engine"] = time.perf_counter() - t0
        if not refined:
            reasons = "; ".join(f'"{e["object"]}": {e["skipped"]}' for e in record["armatures"])
            raise FileError(f"no armature could be refined ({reasons})")

        counts = record["counts"]
        counts["armatures"] = len(refined)
        counts["chains"] = sum(len(e["chains"]) for e in record["armatures"])
        counts["intervals"] = len(record["intervals"])
        counts["corrected"] = 0 if options.detect_only else sum(iv["corrected"] for iv in record["intervals"])
        counts["bones_flagged"] = len({iv["bone"] for iv in record["intervals"]})
        counts["bones_changed"] = sum(len(s.bones_changed) for _, s in refined)
        counts["frames"] = frames

        if not options.detect_only:
            t0 = time.perf_counter()
            output.parent.mkdir(parents=True, exist_ok=True)
            tmp = _temp_path(output)
            _export(item, tmp, clip, refined, before)
            if output.exists() and not options.overwrite:
                raise FileError(f"{output} appeared during the run; not replaced without --overwrite")
            os.replace(tmp, output)
            tmp = None
            record["output"] = str(output)
            record["seconds"]["export"] = time.perf_counter() - t0
        record["status"] = "ok"
    except FileError as exc:
        if _interrupted.is_set():
            raise KeyboardInterrupt from None
        record["error"] = str(exc)
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        if _interrupted.is_set():
            raise KeyboardInterrupt from None
        record["error"] = f"{type(exc).__name__}: {_blender_message(exc)}"
        record["traceback"] = traceback.format_exc(limit=6)
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.unlink()
        record["seconds"]["total"] = time.perf_counter() - t_start
        record["seconds"] = {k: round(v, 4) for k, v in record["seconds"].items()}
    return record


def progress_line(done: int, total: int, record: dict) -> str:
    name = Path(record["input"]).name
    secs = record["seconds"]["total"]
    if record["status"] == "error":
        return f"[{done}/{total}] {name}: ERROR: {record['error']}"
    if record["status"] == "skipped":
        return f"[{done}/{total}] {name}: skipped: {record['error']}"
    c = record["counts"]
    n, b = c["intervals"], c["bones_flagged"]
    what = f"{n} interval{'s' if n != 1 else ''} on {b} bone{'s' if b != 1 else ''}"
    if record["output"] is None:
        what += " (detect only)"
    return f"[{done}/{total}] {name}: {what} ({secs:.1f} s)"


# --- The run -----------------------------------------------------------------------------


def summarize(records: list[dict], wall: float) -> dict:
    ok = [r for r in records if r["status"] == "ok"]
    frames = sum(r["counts"]["frames"] for r in ok)
    split = {k: round(sum(r["seconds"][k] for r in records), 3) for k in ("import", "engine", "export", "total")}
    return {
        "files": len(records),
        "ok": len(ok),
        "error": sum(r["status"] == "error" for r in records),
        "skipped": sum(r["status"] == "skipped" for r in records),
        "intervals": sum(r["counts"]["intervals"] for r in records),
        "corrected": sum(r["counts"]["corrected"] for r in records),
        "frames": frames,
        "seconds": split,
        "wall_seconds": round(wall, 3),
        "files_per_second": round(len(records) / wall, 3) if wall > 0 else None,
        "frames_per_second": round(frames / wall, 1) if wall > 0 else None,
    }


def _write_json_atomic(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_path(path)
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _worker_command(script: str) -> list[str]:
    """How to start this script in a new process of the same Blender."""
    if bpy.app.binary_path:
        # Inside a Blender binary: factory start-up so an installed copy of the add-on
        # does not register beside the one the script loads from its own folder.
        return [bpy.app.binary_path, "-b", "--factory-startup", "--python", script, "--"]
    return [sys.executable, script, "--"]


def _shares(items: list[Item], jobs: int) -> list[list[int]]:
    """Split item indices into `jobs` shares of similar total size (largest first)."""
    sizes = [os.path.getsize(it.input) if it.problem is None and os.path.isfile(it.input) else 0 for it in items]
    shares: list[list[int]] = [[] for _ in range(jobs)]
    load = [0] * jobs
    for i in sorted(range(len(items)), key=lambda k: -sizes[k]):
        j = load.index(min(load))
        shares[j].append(i)
        load[j] += sizes[i] + 1
    return [sorted(s) for s in shares if s]


@dataclasses.dataclass
class _Worker:
    proc: subprocess.Popen
    share: list[int]  # indices into the item list
    partial: Path  # JSON lines: {"index": i, "record": {...}} per finished file
    log: Path
    read: int = 0  # lines of `partial` already taken


def _run_parallel(items: list[Item], options: Options, jobs: int, emit) -> list[dict]:
    """Process the items in `jobs` worker processes; `emit(index, record)` as each finishes."""
    records: list[dict | None] = [None] * len(items)
    script = str(Path(__file__).resolve())
    workdir = Path(tempfile.mkdtemp(prefix="twist_refiner_batch_"))
    workers: list[_Worker] = []

    def collect_finished(w: _Worker) -> None:
        if not w.partial.exists():
            return
        with open(w.partial, encoding="utf-8") as f:
            lines = f.read().split("\n")[:-1]  # a last line without its newline is still being written
        for line in lines[w.read :]:
            entry = json.loads(line)
            records[entry["index"]] = entry["record"]
            emit(entry["index"], entry["record"])
        w.read = len(lines)

    try:
        for n, share in enumerate(_shares(items, jobs)):
            job, partial, log = (
                workdir / f"{kind}{n}{ext}"
                for kind, ext in (("job", ".json"), ("partial", ".jsonl"), ("worker", ".log"))
            )
            job.write_text(
                json.dumps(
                    {
                        "items": [items[i].__dict__ for i in share],
                        "indices": share,
                        "options": options.to_json(),
                        "partial": str(partial),
                    }
                )
            )
            with open(log, "wb") as out:
                proc = subprocess.Popen(
                    _worker_command(script) + [WORKER_FLAG, str(job)], stdin=subprocess.DEVNULL, stdout=out, stderr=out
                )
            workers.append(_Worker(proc, share, partial, log))
        while any(w.proc.poll() is None for w in workers):
            for w in workers:
                collect_finished(w)
            time.sleep(0.2)
        for w in workers:
            collect_finished(w)
            lines = w.log.read_text(errors="replace").strip().splitlines()
            why = f"the worker process ended (exit code {w.proc.returncode}) before this file was done" + (
                f": {lines[-1]}" if lines else ""
            )
            for i in (i for i in w.share if records[i] is None):
                records[i] = process(dataclasses.replace(items[i], problem=why), options)
                emit(i, records[i])
        return records
    except KeyboardInterrupt:
        for w in workers:
            if w.proc.poll() is None:
                w.proc.terminate()  # the worker cleans its temp file and stops
        for w in workers:
            try:
                w.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                pass
        raise
    finally:
        for w in workers:
            if w.proc.poll() is None:
                w.proc.kill()
                w.proc.wait()
        _remove_temps(items, [w.proc.pid for w in workers])
        shutil.rmtree(workdir, ignore_errors=True)


def _remove_temps(items: list[Item], pids: list[int]) -> None:
    """Remove temp outputs that killed workers could not clean up themselves."""
    folders = {Path(it.output).parent for it in items}
    for folder in folders:
        if not folder.is_dir():
            continue
        for pid in pids:
            for path in folder.glob(f".*{TEMP_TAG}{pid}-*"):
                with contextlib.suppress(OSError):
                    path.unlink()


def _worker(job_path: str) -> int:
    """Process a share of the files, appending one JSON line per file to the partial report."""
    job = json.loads(Path(job_path).read_text())
    options = Options.from_json(job["options"])
    with open(job["partial"], "a", encoding="utf-8") as out:
        for index, data in zip(job["indices"], job["items"]):
            record = process(Item(**data), options)
            out.write(json.dumps({"index": index, "record": record}) + "\n")
            out.flush()
    return EXIT_OK


def run(argv: list[str], prog: str = "twist_refiner/batch.py") -> int:
    """The batch command: parse `argv` (the arguments after `--`), process, report."""
    worker = argv[1] if len(argv) == 2 and argv[0] == WORKER_FLAG else None
    parser = build_parser(prog)
    if worker is None:
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:
            return EXIT_USAGE if exc.code else EXIT_OK
    _interrupted.clear()
    old_handlers = (
        {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
        if threading.current_thread() is threading.main_thread()
        else {}
    )
    try:
        if worker is not None:
            return _worker(worker)
        return _run(parser, args)
    except SystemExit as exc:  # parser.error() on a bad value: a return code, also under `blender -c`
        return EXIT_USAGE if exc.code else EXIT_OK
    except KeyboardInterrupt:
        print("Interrupted: no partial output files were left.", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        for s, h in old_handlers.items():
            signal.signal(s, h)


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    if not args.threshold > 0:
        parser.error("--threshold must be positive")
    if not args.max_interval > 0:
        parser.error("--max-interval must be positive")
    chains = None
    if args.chains != "auto":
        try:
            chains = load_chains(args.chains)
        except ValueError as exc:
            parser.error(str(exc))
    options = Options(
        args.threshold, args.estimator, args.max_interval, chains, args.chains, args.detect_only, args.overwrite
    )
    output_dir = Path(args.output)
    if output_dir.exists() and not output_dir.is_dir():
        parser.error(f"--output {output_dir} is not a folder")
    items = collect(args.inputs, output_dir, args.recursive)
    if not items:
        parser.error(
            "no .bvh, .fbx or .blend files found in the inputs"
            + ("" if args.recursive else " (sub-folders need --recursive)")
        )

    total = len(items)
    done = [0]

    def emit(index: int, record: dict) -> None:
        done[0] += 1
        print(progress_line(done[0], total, record), flush=True)

    t0 = time.perf_counter()
    jobs = min(args.jobs, total)
    if jobs > 1:
        records = _run_parallel(items, options, jobs, emit)
    else:
        records = []
        for i, item in enumerate(items):
            records.append(process(item, options))
            emit(i, records[-1])
    wall = time.perf_counter() - t0
    summary = summarize(records, wall)
    if args.report:
        report = {
            "tool": "twist_refiner batch",
            "blender": bpy.app.version_string,
            "settings": {**options.to_json(), "jobs": jobs, "output": str(output_dir), "recursive": args.recursive},
            "files": records,
            "summary": summary,
        }
        _write_json_atomic(Path(args.report), report)
    s = summary
    print(
        f"Done: {s['ok']} ok, {s['error']} failed, {s['skipped']} skipped of {s['files']} file(s); "
        f"{s['intervals']} interval(s) flagged, {s['corrected']} corrected; "
        f"{s['frames']} frames in {wall:.1f} s ({s['files_per_second']} files/s, {s['frames_per_second']} frames/s)"
        + (f"; report: {args.report}" if args.report else ""),
        flush=True,
    )
    return EXIT_OK if s["ok"] == s["files"] else EXIT_FAILED


def _script_argv() -> list[str]:
    argv = sys.argv
    return argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]


def main_from_script() -> int:
    """Entry point for `blender -b --python batch.py -- ...` and `python batch.py -- ...`.

    Registers the add-on if no copy of it is registered yet, and always unregisters what
    it registered: 4.2 crashes and 4.5 hangs at exit with Python classes registered.
    """
    from . import register, unregister

    registered_here = "twist_refiner" not in bpy.types.Scene.bl_rna.properties
    if registered_here:
        register()
    try:
        return run(_script_argv())
    finally:
        if registered_here:
            unregister()


# --- blender -c twist_refiner ------------------------------------------------------------

_cli_handle = None


def _cli_execute(argv: list[str]) -> int:
    return run(list(argv), prog=f"blender -c {CLI_ID}")


def register_cli() -> None:
    """Make `blender -c twist_refiner ...` run the batch (Blender 4.2+)."""
    global _cli_handle
    if _cli_handle is None:
        _cli_handle = bpy.utils.register_cli_command(CLI_ID, _cli_execute)


def unregister_cli() -> None:
    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
