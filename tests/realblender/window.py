# SPDX-License-Identifier: GPL-3.0-or-later
"""A real Blender window under Xvfb, driven by real X input events (xdotool), for tests of what
a person sees and does.

    with WindowSession(blender, workdir, artifacts) as s:      # Xvfb + Blender's full UI
        s.call("bpy.ops.import_anim.bvh(filepath=...)")         # set-up inside Blender
        s.key("n", at=s.region_center("VIEW_3D", "WINDOW"))    # real key press over the viewport
        s.open_tab("VIEW_3D", "Twist")                         # click the sidebar tab
        s.click(*s.find_button("VIEW_3D", "anim.refine_twist(detect_only=True)"))
        s.screenshot("after_detect")                           # PNG in `artifacts`
        s.call("result = reports()")                           # what the Info editor lists
        s.stderr()                                             # what Blender printed (draw errors)

Positions come from Blender itself: `layout()` gives every area and region in window pixels;
a button is found by hovering points of a region and pressing Ctrl+C, which makes Blender copy
the Python command of the operator button under the mouse to the clipboard (read back with
`call`). So no coordinates are hard-coded and the panels may change without breaking the tests.
The helpers the driver offers to `call` are in window_driver.py (layout, reports, clipboard,
override, set_area_type, area_of).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
import select
import shlex
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from . import extension
from .binaries import TRACEBACK, Blender

DRIVER = Path(__file__).with_name("window_driver.py")
SCREEN = (1280, 800)
XDOTOOL_ALIASES = {"alt": "Alt_L", "ctrl": "Control_L", "control": "Control_L", "meta": "Meta_L", "super": "Super_L",
                   "shift": "Shift_L"}  # fmt: skip
"""The names xdotool's `key` reads as other keys' names (its symbol_map, matched in any case)."""


class WindowError(RuntimeError):
    """Blender or the X server did not do what the harness asked; the message says what."""


@dataclass(frozen=True)
class Point:
    """A point on the X screen (origin top left), where xdotool moves the mouse."""

    x: int
    y: int


class WindowSession:
    """Xvfb, one Blender with its full UI filling the screen, the driver script inside it."""

    def __init__(self, blender: Blender, workdir: Path, artifacts: Path, *, home: Path | None = None,
                 size: tuple[int, int] = SCREEN, args: tuple[str, ...] = ()):  # fmt: skip
        """`home`: user folders to start with (an installed extension, see extension.install);
        without it Blender starts from factory settings in a fresh folder."""
        self.blender, self.size, self.args = blender, size, args
        self.workdir, self.artifacts = Path(workdir), Path(artifacts)
        self.session = self.workdir / "session"
        self.factory_startup = home is None
        self.home = Path(home) if home is not None else self.workdir / "home"
        self.display: str | None = None
        self._xvfb: subprocess.Popen | None = None
        self._blender: subprocess.Popen | None = None
        self._shell: subprocess.Popen | None = None
        self._numbers = itertools.count()
        self._shots = itertools.count(1)
        self._keycodes: dict[str, int] | None = None

    # --- start and stop -------------------------------------------------------------------

    def __enter__(self) -> WindowSession:
        self.session.mkdir(parents=True, exist_ok=True)
        self.artifacts.mkdir(parents=True, exist_ok=True)
        try:
            self._start_xvfb()
            self._start_shell()
            self._start_blender()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start_shell(self) -> None:
        self._shell = subprocess.Popen(
            [*self.blender.tool("/bin/sh")], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            bufsize=0, env={**os.environ, "DISPLAY": self.display},
        )  # fmt: skip

    def _start_xvfb(self) -> None:
        width, height = self.size
        read, write = os.pipe()
        command = [*self.blender.tool("Xvfb"), "-displayfd", str(write), "-screen", "0", f"{width}x{height}x24",
                   "-nolisten", "tcp", "-dpi", "96"]  # fmt: skip
        self._xvfb = subprocess.Popen(command, pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.close(write)
        with os.fdopen(read) as pipe:
            number = pipe.readline().strip()
        if not number.isdigit():
            raise WindowError(f"Xvfb did not start: {self._xvfb.stderr.read().decode(errors='replace')}")
        self.display = f":{number}"

    def _start_blender(self, timeout: float = 120) -> None:
        width, height = self.size
        self._stdout = open(self.workdir / "blender.stdout", "w")  # noqa: SIM115 (closed in close())
        self._stderr = open(self.workdir / "blender.stderr", "w")  # noqa: SIM115
        startup = ["--factory-startup"] if self.factory_startup else []
        geometry = ["--window-geometry", "0", "0", str(width), str(height)]
        self._blender = self.blender.popen(
            *startup, "-noaudio", *geometry, *self.args, "--python", DRIVER, "--", self.session,
            home=self.home, env={"DISPLAY": self.display}, stdout=self._stdout, stderr=self._stderr,
        )  # fmt: skip
        ready = self.session / "ready.json"
        deadline = time.monotonic() + timeout
        while not ready.exists():
            if self._blender.poll() is not None:
                raise WindowError(f"Blender exited with {self._blender.returncode}:\n{self.stderr()[-3000:]}")
            if time.monotonic() > deadline:
                raise WindowError(f"Blender's window did not come up in {timeout} s:\n{self.stderr()[-3000:]}")
            time.sleep(0.2)
        self.version = json.loads(ready.read_text())["blender"]
        win = self.layout()["window"]
        if (win["width"], win["height"]) != self.size:
            raise WindowError(f"the window is {win['width']}x{win['height']}, not the screen's {self.size}")

    def close(self) -> None:
        if self._shell is not None and self._shell.poll() is None:
            self._shell.stdin.close()
            self._shell.wait(timeout=20)
        for proc in (self._blender, self._xvfb):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        for stream in ("_stdout", "_stderr"):
            if hasattr(self, stream):
                getattr(self, stream).close()

    # --- asking Blender -------------------------------------------------------------------

    def call(self, code: str, timeout: float = 120):
        """Run Python `code` inside Blender (driver helpers in scope); return what it put in `result`."""
        number = f"{next(self._numbers):06d}"
        command, answer = self.session / f"cmd-{number}.py", self.session / f"result-{number}.json"
        tmp = command.with_suffix(".tmp")
        tmp.write_text(code)
        os.replace(tmp, command)
        deadline = time.monotonic() + timeout
        while not answer.exists():
            if self._blender.poll() is not None:
                raise WindowError(f"Blender exited with {self._blender.returncode}:\n{self.stderr()[-3000:]}")
            if time.monotonic() > deadline:
                raise WindowError(f"no answer in {timeout} s to:\n{code}")
            time.sleep(0.01)
        out = json.loads(answer.read_text())
        answer.unlink()
        if not out["ok"]:
            raise WindowError(f"in Blender:\n{code}\n{out['error']}")
        return out["result"]

    def layout(self) -> dict:
        return self.call("result = layout()")

    def stderr(self) -> str:
        """All Blender printed on stderr so far (Python errors in panels' draw() land here)."""
        self._stderr.flush()
        return (self.workdir / "blender.stderr").read_text(errors="replace")

    def python_errors(self) -> list[str]:
        """The tracebacks Blender printed on stderr so far."""
        text = self.stderr()
        return [TRACEBACK + part for part in text.split(TRACEBACK)[1:]]

    # --- geometry -------------------------------------------------------------------------

    def area(self, space_type: str) -> dict:
        """The first area of `space_type`: x, y, width, height (window pixels) and its regions."""
        for area in self.layout()["areas"]:
            if area["type"] == space_type:
                return area
        raise WindowError(f"no {space_type} area in the window")

    def region(self, space_type: str, region_type: str) -> dict:
        for area in self.layout()["areas"]:
            if area["type"] == space_type:
                for region in area["regions"]:
                    if region["type"] == region_type and region["width"] > 1 and region["height"] > 1:
                        return region
        raise WindowError(f"no visible {region_type} region in a {space_type} area")

    def to_screen(self, x: float, y: float) -> Point:
        """Window pixels (origin bottom left, as Blender counts) to X screen pixels (top left)."""
        return Point(round(x), round(self.size[1] - 1 - y))

    def region_point(self, region: dict, fx: float, fy: float) -> Point:
        """The point at fractions (fx from the left, fy from the top) of a region."""
        return self.to_screen(region["x"] + fx * region["width"], region["y"] + (1 - fy) * region["height"])

    def region_center(self, space_type: str, region_type: str) -> Point:
        return self.region_point(self.region(space_type, region_type), 0.5, 0.5)

    # --- real input -----------------------------------------------------------------------

    def xdotool(self, *args: str | int) -> None:
        self.sh("xdotool " + " ".join(shlex.quote(str(a)) for a in args))

    def sh(self, command: str, timeout: float = 60) -> str:
        """Run a shell command where the X tools are (the root's shell, kept open: starting a
        program in the root each time would cost a mount namespace per event); return its output."""
        marker = f"--done-{next(self._numbers)}--"
        self._shell.stdin.write(f"( {command} ) 2>&1; echo '{marker}' $?\n".encode())
        self._shell.stdin.flush()
        out, deadline = b"", time.monotonic() + timeout
        fd = self._shell.stdout.fileno()
        while marker.encode() not in out or not out.endswith(b"\n"):
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            chunk = os.read(fd, 1 << 16) if ready else b""
            if not chunk:
                raise WindowError(f"the shell {'ended' if ready else 'hung'} on: {command}\n{out.decode()}")
            out += chunk
        text, _, status = out.decode(errors="replace").partition(marker)
        if int(status) != 0:
            raise WindowError(f"{command} exited with {status.strip()}: {text}")
        return text

    def move(self, at: Point) -> None:
        self.xdotool("mousemove", "--sync", at.x, at.y)

    def click(self, at: Point, button: int = 1, settle: float = 0.3) -> None:
        """Move there, press and release a mouse button, let Blender handle it and redraw."""
        self.move(at)
        self.xdotool("click", button)
        self.settle(settle)

    def key(self, keys: str, at: Point | None = None, settle: float = 0.3) -> None:
        """Press keys (xdotool names: "n", "ctrl+z", "F3") with the mouse at `at` (Blender sends keys
        to the region under the mouse), each as the keyboard's own key (see keycode)."""
        if at is not None:
            self.move(at)
        self.xdotool("key", "+".join(self.keycode(name) for name in keys.split("+")))
        self.settle(settle)

    def keycode(self, name: str) -> str:
        """The key that gives `name` with no modifier held, as xdotool reads a keycode (three digits,
        since "9" would be the keysym 9); a name no key gives unmodified (a capital) stays a name.

        By name, xdotool also holds the modifiers of the first rule of the key's type that leads to
        the level holding the name. In xkeyboard-config 2.48 (Debian sid) the F-keys' type CTRL+ALT
        has the rule map[Alt]= Level1 (2.42, trixie's, has none), so `xdotool key F3` there presses
        Alt+F3, which Blender's F3 keymap items (alt off, not "any") ignore. A keycode is sent alone,
        as a keyboard sends it."""
        if self._keycodes is None:
            self._keycodes = unmodified_keycodes(self.sh(f"xkbcomp -xkb {self.display} - 2>/dev/null"))
        code = self._keycodes.get(XDOTOOL_ALIASES.get(name.lower(), name))
        return name if code is None else f"{code:03d}"

    def settle(self, seconds: float) -> None:
        """Wait, then make one round trip to Blender: the events before it have been handled."""
        time.sleep(seconds)
        self.call("result = None")

    # --- finding widgets ------------------------------------------------------------------

    def button_at(self, at: Point) -> str:
        """The Python command of the operator button under `at` ("" if none): Ctrl+C over an
        operator button copies it to the clipboard."""
        self.key("ctrl+c", at=at, settle=0)
        return self.call("result = clipboard()\nset_clipboard('')")

    def scan(self, space_type: str, fx: float, step: int = 10, region_type: str = "UI") -> Iterator[tuple[Point, str]]:
        """Hover down a region at fraction `fx` of its width, top to bottom, `step` pixels apart;
        yields each point and the operator command found there."""
        self.call("set_clipboard('')")
        region = self.region(space_type, region_type)
        x = region["x"] + fx * region["width"]
        for y in range(region["y"] + region["height"] - step // 2, region["y"], -step):
            at = self.to_screen(x, y)
            yield at, self.button_at(at)

    def scroll(self, space_type: str, clicks: int, region_type: str = "UI") -> None:
        """Turn the mouse wheel over a region: positive scrolls its content up (shows what is below). At
        the region's left edge, beside its widgets: over a list the wheel would scroll the list's rows."""
        at = self.region_point(self.region(space_type, region_type), 0.02, 0.5)
        self.move(at)
        self.xdotool("click", "--repeat", abs(clicks), "--delay", 20, 5 if clicks > 0 else 4)
        self.settle(0.2)

    def find_button(self, space_type: str, command: str, fx: float = 0.3, region_type: str = "UI",
                    pages: int = 4) -> Point:  # fmt: skip
        """Where the operator button whose Python command contains `command` is, in a region:
        looked for in what the region shows, then from its top down, a few wheel turns at a time
        (a sidebar taller than the window scrolls)."""
        seen = []
        for page in range(pages + 2):
            if page == 1:
                self.scroll(space_type, -40, region_type)
            elif page > 1:
                self.scroll(space_type, 8, region_type)
            for at, found in self.scan(space_type, fx, region_type=region_type):
                if command in found:
                    return at
                if found and found not in seen:
                    seen.append(found)
        raise WindowError(f"no button '{command}' in the {space_type} {region_type} region at {fx}; saw {seen}")

    def open_sidebar(self, space_type: str) -> None:
        """Show the editor's sidebar with its shortcut, N, pressed over the editor (if hidden)."""
        if not self._visible(space_type, "UI"):
            self.key("n", at=self.region_center(space_type, "WINDOW"))
        if not self._visible(space_type, "UI"):
            raise WindowError(f"N over the {space_type} did not open its sidebar")

    def _visible(self, space_type: str, region_type: str) -> bool:
        try:
            self.region(space_type, region_type)
        except WindowError:
            return False
        return True

    def open_tab(self, space_type: str, category: str, region_type: str = "UI") -> None:
        """Click down the sidebar's tab strip (at its right edge) until `category` is the active tab."""
        region = self.region(space_type, region_type)
        if region["category"] == category:
            return
        tab_x = region["x"] + region["width"] - 10
        for y in range(region["y"] + region["height"] - 15, region["y"], -12):
            self.click(self.to_screen(tab_x, y), settle=0.15)
            if self.region(space_type, region_type)["category"] == category:
                return
        raise WindowError(f"no '{category}' tab in the {space_type} sidebar")

    # --- pictures -------------------------------------------------------------------------

    def screenshot(self, name: str) -> Path:
        """The whole X screen as a PNG in the artifacts folder, numbered in order of taking."""
        path = self.artifacts / f"{next(self._shots):02d}_{name}.png"
        self.sh(f"xwd -root -silent -display {self.display} | xwdtopnm 2>/dev/null | pnmtopng > '{path}'")
        if not path.is_file() or path.stat().st_size == 0:
            raise WindowError(f"screenshot {path} is empty")
        return path

    def crop(self, shot: Path, region: dict, dest: Path) -> Path:
        """Cut one region or area (window pixels, from layout()) out of a screenshot, as a PNG."""
        top_left = self.to_screen(region["x"], region["y"] + region["height"] - 1)
        self.sh(
            f"pngtopnm '{shot}' | pnmcut {top_left.x} {top_left.y} {region['width']} {region['height']}"
            f" | pnmtopng > '{dest}'"
        )
        return dest


def unmodified_keycodes(keymap: str) -> dict[str, int]:
    """Keysym name -> keycode of the first key whose first level gives it, from `xkbcomp -xkb` text."""
    keycodes, _, rest = keymap.partition("xkb_types")
    codes = {name.strip(): int(code) for name, code in re.findall(r"<([^>]+)>\s*=\s*(\d+)\s*;", keycodes)}
    symbols = rest.partition("xkb_symbols")[2].partition("xkb_geometry")[0]
    found: dict[str, int] = {}
    for name, body in re.findall(r"\bkey\s*<([^>]+)>\s*\{([^}]*)\}", symbols):
        first = re.search(r"symbols\[Group1\]\s*=\s*\[\s*([^\s,\]]+)", body) or re.match(r"\s*\[\s*([^\s,\]]+)", body)
        if first and name.strip() in codes:
            found.setdefault(first.group(1), codes[name.strip()])
    return found


CURVES = """
import bpy
def curves(ob):
    ad = ob.animation_data
    if bpy.app.version < (4, 4, 0):
        return ad.action.fcurves
    from bpy_extras import anim_utils
    return anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves
"""
"""Code for `WindowSession.call`: `curves(ob)`, the F-curves of an object's action (4.4 moved them
into the slot's channel bag)."""


@contextlib.contextmanager
def installed_window(blender: Blender, work: Path, artifacts: Path, prefix: str, clip: Path) -> Iterator[WindowSession]:
    """A windowed `blender` with this checkout's zip installed in a fresh user folder under `work`,
    screenshots in artifacts/<prefix>_<version>; skips when the CMU clip the test reads is absent."""
    if not clip.is_file():
        pytest.skip(f"CMU clips not found: {clip.parent} (../shared/data/cmu beside the repository) is absent")
    home = extension.install(blender, work)
    label = (blender.expected_version or "own").replace(".", "_")
    with WindowSession(blender, work, artifacts / f"{prefix}_{label}", home=home) as session:
        yield session
