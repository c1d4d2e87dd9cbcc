# SPDX-License-Identifier: GPL-3.0-or-later
"""Wording shared by the panel, the operators' reports and the batch (no Blender needed)."""

from __future__ import annotations


def plural(n: int, word: str) -> str:
    """ "1 interval", "2 intervals"."""
    return f"{n} {word}" + ("" if n == 1 else "s")
