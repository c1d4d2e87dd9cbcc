# SPDX-License-Identifier: GPL-3.0-or-later
"""The real Blender programs the app and window tiers run, and how to start them.

Without `BLENDER` in the environment these are Debian's builds in the roots that
`tools/blender_roots.sh` makes (trixie: Blender 4.3.2, sid: Blender 5.2.2 LTS), started
through `tools/blender_root`; with `BLENDER=/path/to/blender` the user's own binary runs
directly, alone. Every run gets its own user folders (HOME and BLENDER_USER_RESOURCES in a
temp folder), so nothing reads or writes the user's ~/.config/blender.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = REPO_ROOT / "tools" / "blender_root"
CACHE = Path(
    os.environ.get("TWIST_REFINER_CACHE")
    or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "twist_refiner"
)
# Debian's builds of the roots, oldest first, with the version each must report.
ROOT_BLENDERS = {"trixie": "4.3.2", "sid": "5.2.2"}
# What Blender prints on stderr when a script, a draw callback or a command fails.
TRACEBACK = "Traceback (most recent call last)"


def root_is_built(suite: str) -> bool:
    return any((CACHE / "roots").glob(f".{suite}.stamp-*"))


@dataclass(frozen=True)
class Blender:
    """One Blender program: `command` starts it; `suite` is the Debian root it lives in (None
    for a user's own binary)."""

    label: str
    command: tuple[str, ...]
    suite: str | None = None
    expected_version: str | None = None

    def argv(self, *args: str | os.PathLike) -> list[str]:
        return [*self.command, *map(str, args)]

    def env(self, home: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
        """The environment of one run: user folders under `home`, nothing from the host's."""
        env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_USER_", "PYTHON"))}
        home.mkdir(parents=True, exist_ok=True)
        env.update(HOME=str(home), TWIST_REFINER_HOME=str(home), BLENDER_USER_RESOURCES=str(home / "blender"))
        env["TWIST_REFINER_CACHE"] = str(CACHE)  # the launcher finds the roots by it, not by HOME
        env.update(extra or {})
        return env

    def run(
        self, *args, home: Path, timeout: float = 300, env: dict | None = None, **kw
    ) -> subprocess.CompletedProcess:
        """Run to the end; stdout and stderr captured as text."""
        return subprocess.run(
            self.argv(*args), env=self.env(home, env), capture_output=True, text=True, timeout=timeout, **kw
        )

    def popen(self, *args, home: Path, env: dict | None = None, **kw) -> subprocess.Popen:
        """Start without waiting. The launcher replaces itself with the program, so the process
        signalled is Blender itself."""
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        return subprocess.Popen(self.argv(*args), env=self.env(home, env), text=True, **kw)

    def tool(self, program: str) -> list[str]:
        """Command of a helper program (Xvfb, xdotool, xwd...): the root's when Blender lives in
        one, else the host's."""
        if self.suite is not None:
            return [str(LAUNCHER), self.suite, program]
        found = shutil.which(program)
        if found is None:
            raise FileNotFoundError(f"{program} is not installed on this machine (needed beside BLENDER)")
        return [found]


def version_of(output: str) -> str:
    """ "4.3.2" from `blender --version` output; a root's Blender prints a warning line first."""
    match = re.search(r"^Blender (\d+\.\d+\.\d+)", output, re.MULTILINE)
    if match is None:
        raise ValueError(f"no 'Blender X.Y.Z' line in:\n{output}")
    return match.group(1)


def blenders() -> list[Blender]:
    """The binaries to test: BLENDER alone if set, else every built root's."""
    own = os.environ.get("BLENDER")
    if own:
        return [Blender(f"BLENDER={own}", (own,))]
    return [
        Blender(f"{version} ({suite})", (str(LAUNCHER), suite), suite, version)
        for suite, version in ROOT_BLENDERS.items()
    ]


def missing_reason(blender: Blender) -> str | None:
    """Why `blender` cannot run here, or None."""
    if blender.suite is not None and not root_is_built(blender.suite):
        return f"the {blender.suite} root is not built (tools/blender_roots.sh {blender.suite}, or make roots)"
    if blender.suite is None and shutil.which(blender.command[0]) is None:
        return f"BLENDER={blender.command[0]} is not an executable"
    return None


def require(blender: Blender) -> Blender:
    """`blender` if it can run; else the test is skipped, or fails when the Makefile asked for the
    roots (TWIST_REFINER_ROOTS=required), so CI never passes by skipping."""
    reason = missing_reason(blender)
    if reason is None:
        return blender
    if os.environ.get("TWIST_REFINER_ROOTS") == "required":
        pytest.fail(reason)
    pytest.skip(reason)
