# SPDX-License-Identifier: GPL-3.0-or-later
"""Fixtures of the Blender tests (helpers that are not fixtures are in helpers.py).

Every module here needs Blender's `bpy` (a .venvs/bpy* venv): without it none is collected,
and the header of the run says why.
"""

from __future__ import annotations

import importlib.util

import pytest

HAVE_BPY = importlib.util.find_spec("bpy") is not None
collect_ignore_glob = [] if HAVE_BPY else ["test_*.py"]


def pytest_report_header(config: pytest.Config) -> str | None:
    if HAVE_BPY:
        return None
    return "tests/blender: not collected, Blender's bpy module is not installed (use a .venvs/bpy* venv)"


@pytest.fixture
def twisted_clip(import_bvh, cmu_clip):
    """CMU 09_03 (file frames 2-121, Euler as imported) with two injected twist errors
    (`helpers.INJECTED_FOR_REVIEW`). Returns (object, clean rotations per chain bone).

    Its chains are the parent-child ones, stored: the review sees the two injected errors only,
    not what the chains across the hinge find in the clip itself (test_chain_forms_blender.py)."""
    from tests.blender.helpers import INJECTED_FOR_REVIEW, bone_quats, inject
    from twist_refiner import rig_chains

    obj = import_bvh(cmu_clip("09_03"), frames=(2, 121))
    rig_chains.fill(obj.data, rig_chains.detect(obj.data).chains)
    clean = {name: bone_quats(obj, name)[1] for chain in INJECTED_FOR_REVIEW for name in (chain.parent, chain.child)}
    for chain, (first, last, degrees) in INJECTED_FOR_REVIEW.items():
        inject(obj, chain, first, last, degrees)
    return obj, clean
