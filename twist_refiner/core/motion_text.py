# SPDX-License-Identifier: GPL-3.0-or-later
"""The numbers of a BVH MOTION section: their values, and where each line and token lies.

Reading a library at speed means not handing every number to Python's float(): a body of
plain decimals (`-12.3456`: ASCII digits, signs, points and whitespace) is parsed by numpy in
C and laid out from its bytes in a few vectorized passes. Anything else (exponents, nan,
other characters) takes the line-by-line path, which gives the same values and layout. The
layout lets `bvh.dumps` rewrite a changed token without splitting the whole text again.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MotionText:
    """The motion values of a text body and their layout (offsets are into the body)."""

    values: np.ndarray  # every number, in order
    token_starts: np.ndarray  # (values,) offset of each number's text
    first_tokens: np.ndarray  # (lines,) index of each line's first number, lines as str.splitlines cuts them
    decimals: int  # the most digits after a decimal point


def scan(body: str) -> MotionText:
    """The numbers of `body` (whitespace-separated); ValueError at a token that is not one."""
    fast = _scan_bytes(body) if body.isascii() else None
    return fast if fast is not None else _scan_lines(body)


def _scan_lines(body: str) -> MotionText:
    lines = body.splitlines(keepends=True)
    tokens = [line.split() for line in lines]
    values = np.array([t for words in tokens for t in words], dtype=float)
    counts = np.array([len(words) for words in tokens], dtype=np.int64)
    token_starts = np.fromiter((m.start() for m in TOKEN.finditer(body)), dtype=np.int64, count=values.size)
    decimals = max(map(len, re.findall(r"\.(\d+)", body)), default=0)
    firsts = np.concatenate(([0], np.cumsum(counts, dtype=np.int64)))[:-1]
    return MotionText(values, token_starts, firsts, decimals)


TOKEN = re.compile(r"\S+")
"""A token as str.split() cuts them (the same whitespace)."""


_PLAIN = b"0123456789+-. \t\n\r\x0b\x0c"
"""The bytes of a body of plain decimals: digits, sign, point, whitespace and line breaks."""


def _scan_bytes(body: str) -> MotionText | None:
    """The fast path, for a table of plain decimals (every line that holds numbers holds as many);
    None where the text needs the line-by-line one.

    The layout comes from comparisons and searches on the bytes (no per-byte lookup tables or
    running sums, which cost ten times more), the values from numpy's C table reader. A byte
    other than those of `_PLAIN` (the other characters `str.splitlines` breaks at among them)
    takes the line-by-line path.
    """
    raw = body.encode("ascii")
    if raw.translate(None, _PLAIN):
        return None
    data = np.frombuffer(raw, dtype=np.uint8)
    space = data <= ord(" ")
    first = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    starts = _line_starts(raw, data)
    first_tokens = np.searchsorted(first, starts[:-1]).astype(np.int64, copy=False)
    counts = np.diff(np.append(first_tokens, first.size))
    if ((counts != 0) & (counts != counts.max(initial=0))).any():
        return None
    values = _table_values(body) if first.size else np.empty(0)
    if values is None or values.size != first.size:
        return None
    return MotionText(values, first.astype(np.int64, copy=False), first_tokens, _decimals(body, data, space))


def _line_starts(raw: bytes, data: np.ndarray) -> np.ndarray:
    """Where each line starts as `str.splitlines` cuts them (\n, \r\n, \r, \v, \f), then the end."""
    if any(c in raw for c in (b"\r", b"\v", b"\f")):
        breaks = np.flatnonzero(
            (data == 10) | (data == 11) | (data == 12) | ((data == 13) & np.append(data[1:] != 10, True))
        )
    else:
        breaks = np.flatnonzero(data == 10)
    ends = breaks + 1 if breaks.size and breaks[-1] == data.size - 1 else np.append(breaks + 1, data.size)
    return np.concatenate(([0], ends)).astype(np.int64, copy=False)


def _table_values(body: str) -> np.ndarray | None:
    """Every number of a regular table of plain decimals, in order; None at a token that is not
    one ("1-2", "1.2.3"): float's verdict then comes from the line-by-line path."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return np.loadtxt(body.splitlines(), dtype=np.float64, ndmin=2).reshape(-1)
        except (ValueError, UserWarning):
            return None


def _decimals(body: str, data: np.ndarray, space: np.ndarray) -> int:
    """The most digits after a decimal point (all that follows a point in a checked token is digits).

    A table is printed with one precision: the first point's count is taken when one gather shows
    that no point runs on past it; otherwise each pass keeps the points that run on one digit more.
    """
    dots = np.flatnonzero(data == ord("."))
    if dots.size == 0:
        return 0
    first = int(dots[0])
    guess = len(body[first + 1 : first + 64]) - len(body[first + 1 : first + 64].lstrip("0123456789"))
    if _ended(space, dots + guess + 1).all():
        return guess
    run = 0
    while dots.size:
        dots = dots[~_ended(space, dots + run + 1)]
        run += dots.size > 0
    return run


def _ended(space: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Whether a token has ended by each offset: a space there, or the end of the text."""
    return np.take(space, at, mode="clip") | (at >= space.size)
