# SPDX-License-Identifier: GPL-3.0-or-later
"""Progress a person can follow on a long run.

Every finished file gets its line (`report.progress_line`). On a terminal a bar stays below
the lines with the share done, the rate and the time left; into a pipe or a log, only the
lines, so nothing there is garbled by carriage returns.
"""

from __future__ import annotations

import time
from typing import TextIO

from . import report

BAR_WIDTH = 30


def clock(seconds: float) -> str:
    """H:MM:SS."""
    s = max(0, round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def bar(done: int, total: int, elapsed: float) -> str:
    """`[######----------] 37/98 files, 2.31 files/s, 0:00:26 left`"""
    filled = round(BAR_WIDTH * done / total) if total else BAR_WIDTH
    rate = done / elapsed if elapsed > 0 else 0.0
    left = clock((total - done) / rate) if rate > 0 else "?"
    return f"[{'#' * filled}{'-' * (BAR_WIDTH - filled)}] {done}/{total} files, {rate:.2f} files/s, {left} left"


class Progress:
    """`emit(index, record)` as each file finishes; `close()` at the end."""

    def __init__(self, total: int, stream: TextIO) -> None:
        self.total = total
        self.stream = stream
        self.done = 0
        self.started = time.perf_counter()
        try:
            self.terminal = stream.isatty()
        except (AttributeError, ValueError):
            self.terminal = False
        if self.terminal:
            self._write(bar(0, total, 0.0))

    def emit(self, index: int, record: report.FileRecord) -> None:
        self.done += 1
        line = report.progress_line(self.done, self.total, record)
        if self.terminal:
            self._write(f"\r\x1b[K{line}\n{bar(self.done, self.total, time.perf_counter() - self.started)}")
        else:
            self._write(line + "\n")

    def close(self) -> None:
        """Take the bar off the terminal, so the summary line follows the last file's line."""
        if self.terminal:
            self._write("\r\x1b[K")

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()
