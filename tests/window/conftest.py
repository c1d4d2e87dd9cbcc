# SPDX-License-Identifier: GPL-3.0-or-later
"""Window tests: where their screenshots go (outside the repository), printed at the end."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

ARTIFACTS = Path(
    os.environ.get("TWIST_REFINER_ARTIFACTS") or f"/tmp/twist_refiner_artifacts/window-{time.strftime('%Y%m%d-%H%M%S')}"
)


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


def pytest_terminal_summary(terminalreporter) -> None:
    if ARTIFACTS.is_dir():
        terminalreporter.write_line(f"window test screenshots: {ARTIFACTS}")
