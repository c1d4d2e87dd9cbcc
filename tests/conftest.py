# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared test set-up.

At import, before any test module can import bpy:
- Blender's user folders (config, scripts, extensions) go to a temp dir removed at exit, so
  tests never read or write ~/.config/blender and always start from factory preferences;
- the repository root goes on sys.path, so `import twist_refiner` is this checkout.

bpy is only imported inside the Blender fixtures, so tests/core runs without it.

Fixtures:
- repo_root, cmu_dir: paths.
- cmu_clip: `cmu_clip("02_01")` -> Path of ../shared/data/cmu/02_01.bvh; the test is skipped
  when that folder is absent (tests using it are marked `cmu`).
- addon (session): the add-on registered from this checkout, unregistered at the end.
- clean_file: an empty factory-startup file, add-on still registered; returns the scene.
- import_bvh: `import_bvh(path, frames=(2, 121), rotate_mode="QUATERNION")` imports with
  Blender's own BVH importer into the clean file and returns the armature object.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import settings

REPO_ROOT = Path(__file__).resolve().parent.parent
CMU_DIR = REPO_ROOT.parent / "shared" / "data" / "cmu"

_USER_DIR = tempfile.mkdtemp(prefix="twist_refiner_blender_user_")
atexit.register(shutil.rmtree, _USER_DIR, ignore_errors=True)
os.environ["BLENDER_USER_RESOURCES"] = _USER_DIR
for _name in ("BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS", "BLENDER_USER_DATAFILES"):
    os.environ.pop(_name, None)  # these would override BLENDER_USER_RESOURCES

if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

# No deadline: timings on a shared two-core machine vary too much. Fixed examples on CI.
settings.register_profile("twist_refiner", deadline=None, derandomize=bool(os.environ.get("CI")))
settings.load_profile("twist_refiner")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "cmu_clip" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.cmu)


def _unregister_addon() -> None:
    """Unregister the checkout's add-on if it was imported: 4.2 segfaults and 4.5 hangs at exit
    while Python classes are still registered."""
    module = sys.modules.get("twist_refiner")
    if module is not None and "bpy" in sys.modules:
        module.unregister()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _unregister_addon()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def cmu_dir() -> Path:
    return CMU_DIR


@pytest.fixture
def cmu_clip() -> Callable[[str], Path]:
    if not CMU_DIR.is_dir():
        pytest.skip(f"CMU clips not found: {CMU_DIR} (../shared/data/cmu beside the repository) is absent")

    def clip(name: str) -> Path:
        path = CMU_DIR / (name if name.endswith(".bvh") else f"{name}.bvh")
        if not path.is_file():
            raise FileNotFoundError(f"no CMU clip {path.name} in {CMU_DIR}")
        return path

    return clip


@pytest.fixture(scope="session")
def addon():
    """The add-on registered once for the session, as `import twist_refiner; register()`."""
    pytest.importorskip("bpy", reason="needs Blender's bpy module (run in a .venvs/bpy* venv)")
    import twist_refiner

    atexit.register(_unregister_addon)
    twist_refiner.register()
    yield twist_refiner
    twist_refiner.unregister()


@pytest.fixture
def clean_file(addon):
    """An empty factory-startup file. read_homefile keeps registered add-ons, unlike
    read_factory_settings; the assertion guards that."""
    import bpy

    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert "twist_refiner" in bpy.types.Scene.bl_rna.properties, "reading the home file dropped the add-on"
    return bpy.context.scene


def _trim_bvh(source: Path, first: int, last: int, dest: Path) -> Path:
    """Write file frames first..last (1-based, inclusive) of a BVH to `dest`, text unchanged."""
    head, sep, motion = source.read_text().partition("MOTION")
    lines = [line for line in motion.splitlines() if line.strip()]
    frames_line, time_line, data = lines[0], lines[1], lines[2:]
    if not sep or not frames_line.startswith("Frames:") or not 1 <= first <= last <= len(data):
        raise ValueError(f"cannot keep frames {first}..{last} of {source} ({len(data)} frames)")
    kept = data[first - 1 : last]
    dest.write_text(f"{head}MOTION\nFrames: {len(kept)}\n{time_line}\n" + "\n".join(kept) + "\n")
    return dest


@pytest.fixture
def import_bvh(clean_file, tmp_path: Path):
    """Import a BVH with Blender's importer (bpy.ops.import_anim.bvh) into the clean file.

    `frames=(first, last)` keeps only those file frames (1-based; frame 1 of a CMU clip is the
    T-pose the conversion added). Other keywords go to the importer (use_cyclic, frame_start,
    global_scale, update_scene_duration, ...); update_scene_fps defaults to True so the scene
    runs at the clip's rate. Returns the new armature object, active and selected.
    """
    import bpy

    def run(path: Path, *, rotate_mode: str = "NATIVE", frames: tuple[int, int] | None = None, **options):
        path = Path(path)
        if frames is not None:
            path = _trim_bvh(path, *frames, tmp_path / f"{path.stem}_{frames[0]}-{frames[1]}.bvh")
        options.setdefault("update_scene_fps", True)
        before = set(bpy.data.objects)
        result = bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode=rotate_mode, **options)
        assert result == {"FINISHED"}, f"BVH import of {path} returned {result}"
        (armature,) = [ob for ob in bpy.data.objects if ob not in before and ob.type == "ARMATURE"]
        return armature

    return run
