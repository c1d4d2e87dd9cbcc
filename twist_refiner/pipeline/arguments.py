# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch's command line: the parser, the validation of every option, exit statuses.

Without Blender, so the same options and messages serve every entry point, and a bad
argument is refused before any file is read.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

from ..core import engine
from ..core.chains import Chain
from . import files, report, review_file

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PROG = "twist_refiner/batch.py"
MAX_TIMEOUT = 1e6
"""Seconds: the largest --timeout (about 11 days)."""
DEFAULT_TIMEOUT = 1800.0
"""Seconds a file that goes through Blender may take when --timeout is not given: far beyond any
real file's import and refinement, so that a file an importer gets stuck on cannot hang a library
run. The BVH path's own reader cannot get stuck, and its files run unwatched by default."""
SETTING_OPTIONS = {"threshold": "--threshold", "max_interval": "--max-interval"}
"""The engine settings (`engine.RefineSettings` fields) given as options."""


class UsageError(Exception):
    """A bad argument; the message says which and why (exit status 2)."""


def build_parser(prog: str = PROG, worker_noun: str = "Blender processes") -> argparse.ArgumentParser:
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
        help=(
            f"an offset lasting longer than this is flagged but not corrected (default {engine.DEFAULT_MAX_INTERVAL:g})"
        ),
    )
    parser.add_argument(
        "--chains",
        default="auto",
        metavar="auto|FILE.json",
        help='"auto" (default: detected from bone names, or the chains stored with the armature) or a JSON '
        'file: [{"parent": "LeftArm", "child": "LeftForeArm", "grandchild": "LeftHand"}, ...]',
    )
    parser.add_argument(
        "--review",
        metavar="FILE.json",
        help='decisions taken on an earlier report: [{"file": "takes/05_13.bvh", "bone": "RightArm", '
        '"first_frame": 434, "last_frame": 490, "decision": "accept"}, ...]; "accept" corrects a row held for '
        'review, "ignore" leaves a row as it was; an optional "object" names the armature',
    )
    parser.add_argument(
        "--detect-only", action="store_true", help="only flag intervals: write the report, no output files"
    )
    parser.add_argument("--jobs", "-j", type=int, default=1, metavar="N", help=f"parallel {worker_noun} (default 1)")
    parser.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="send one task per file to a running Dask cluster (workers need the twist-refiner package and "
        "`distributed`; .bvh only, without Blender)",
    )
    parser.add_argument(
        "--bvh-through-blender",
        action="store_true",
        help="read and write .bvh files through Blender's importer instead of the built-in reader (same "
        "result, over 10x slower; .fbx and .blend always go through Blender)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        metavar="SECONDS",
        help=f"stop a file that takes longer than this and report it (default {DEFAULT_TIMEOUT:g} for files that go "
        "through Blender, none on the BVH path; 0: no limit). With a limit, files run in worker processes",
    )
    parser.add_argument("--report", metavar="PATH", help="write a JSON report of the run to PATH")
    parser.add_argument("--overwrite", action="store_true", help="replace output files that already exist")
    return parser


def load_chains(path: str) -> list[Chain]:
    """Chains from a JSON file: a list (or {"chains": list}) of {parent, child[, grandchild][, middle][, above]};
    `middle` lists the bones between parent and child for a chain across a hinge, `above` the bones
    above the parent in its split limb segment (Daz's lShldrBend above lShldrTwist), root-first."""
    try:
        data = files.json_list(path, "chains", "chains")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    chains: list[Chain] = []
    for i, item in enumerate(data):
        if (
            not isinstance(item, dict)
            or not isinstance(item.get("parent"), str)
            or not isinstance(item.get("child"), str)
        ):
            raise UsageError(f'{path}: chain {i + 1} needs "parent" and "child" bone names')
        grandchild = item.get("grandchild") or None
        if grandchild is not None and not isinstance(grandchild, str):
            raise UsageError(f'{path}: chain {i + 1}: "grandchild" must be a bone name')
        for key, where in (("middle", "between parent and child"), ("above", "above the parent")):
            names = item.get(key) or []
            if not isinstance(names, list) or not all(isinstance(m, str) for m in names):
                raise UsageError(f'{path}: chain {i + 1}: "{key}" must be a list of the bone names {where}')
        chain = report.chain_from_json(item)
        twin = next((k for k, c in enumerate(chains) if (c.parent, c.child) == (chain.parent, chain.child)), None)
        if twin is not None:
            # Refined twice, the second pass finds nothing left and hides what the first changed.
            raise UsageError(
                f"{path}: chain {i + 1} ({chain.parent} > {chain.child}) is listed twice (as chain {twin + 1})"
            )
        chains.append(chain)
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
    bvh_through_blender: bool = False
    review: tuple[review_file.Entry, ...] = ()
    """The review file's decisions (`--review`), for every file of the run."""

    @property
    def settings(self) -> engine.RefineSettings:
        return engine.RefineSettings(self.threshold, self.estimator, self.max_interval)

    def to_json(self) -> dict:
        data = dataclasses.asdict(self)
        data["chains"] = None if self.chains is None else [report.chain_to_json(c) for c in self.chains]
        data["review"] = [e.to_json() for e in self.review]
        return data

    @classmethod
    def from_json(cls, data: dict) -> Options:
        chains = data["chains"]
        return cls(
            **{
                **data,
                "chains": None if chains is None else [report.chain_from_json(c) for c in chains],
                "review": review_file.from_json(data.get("review", [])),
            }
        )


@dataclasses.dataclass(frozen=True)
class Request:
    """A validated command line: what to read, where to write, how."""

    inputs: list[str]
    output_dir: Path
    recursive: bool
    jobs: int
    report: str | None
    options: Options
    scheduler: str | None = None
    timeout: float | None = None
    """--timeout as given: seconds per file, 0 for no limit, None when not given (see `time_limit`)."""

    def time_limit(self, through_blender: bool) -> float | None:
        """Seconds a file may take in this run (None: no limit): --timeout; without it DEFAULT_TIMEOUT
        where files go through Blender, whose importers can get stuck on a file, and none on the BVH
        path or on a cluster, which runs the files itself."""
        if self.scheduler is not None or self.timeout == 0:
            return None
        if self.timeout is not None:
            return self.timeout
        return DEFAULT_TIMEOUT if through_blender else None


def validate(args: argparse.Namespace) -> Request:
    """Check every option's value; raises UsageError with the first problem."""
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    if args.scheduler is not None:
        if not re.fullmatch(r"(tcp|tls)://[^\s/:]+:\d+", args.scheduler):
            raise UsageError(f"--scheduler {args.scheduler!r}: expected tcp://HOST:PORT")
        if args.jobs != 1:
            raise UsageError("--jobs does not apply with --scheduler: the cluster's workers run the files")
        if args.bvh_through_blender:
            raise UsageError("--bvh-through-blender does not apply with --scheduler: the cluster runs without Blender")
    _check_timeout(args)
    for name, option in SETTING_OPTIONS.items():  # the engine's own range check, one setting at a time
        try:
            engine.check_settings(dataclasses.replace(engine.RefineSettings(), **{name: getattr(args, name)}))
        except ValueError as exc:
            raise UsageError(f"{option}: {exc}") from None
    chains = None if args.chains == "auto" else load_chains(args.chains)
    try:
        review = () if args.review is None else review_file.load(args.review)
    except review_file.ReviewFileError as exc:
        raise UsageError(f"--review: {exc}") from None
    output_dir = Path(args.output)
    problem = files.folder_problem(output_dir)
    if problem:
        raise UsageError(f"--output {output_dir}: {problem}")
    if args.report is not None:
        problem = files.report_problem(Path(args.report))
        if problem:
            raise UsageError(f"--report {args.report}: {problem}")
    options = Options(
        args.threshold,
        args.estimator,
        args.max_interval,
        chains,
        args.chains,
        args.detect_only,
        args.overwrite,
        args.bvh_through_blender,
        review,
    )
    return Request(
        list(args.inputs), output_dir, args.recursive, args.jobs, args.report, options, args.scheduler, args.timeout
    )


def _check_timeout(args: argparse.Namespace) -> None:
    if args.timeout is None:
        return
    if args.scheduler is not None:
        raise UsageError("--timeout does not apply with --scheduler: the cluster runs the files")
    if not (args.timeout == 0 or 0 < args.timeout <= MAX_TIMEOUT):
        raise UsageError(f"--timeout must be 0 (no limit) or a number of seconds above 0 and at most {MAX_TIMEOUT:g}")


def print_usage_error(parser: argparse.ArgumentParser, message: str) -> int:
    """What `parser.error` prints, as a return code rather than SystemExit (for `blender -c`)."""
    parser.print_usage(sys.stderr)
    print(f"{parser.prog}: error: {message}", file=sys.stderr)
    return EXIT_USAGE
