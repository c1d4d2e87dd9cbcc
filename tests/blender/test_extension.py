# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension as users get it: Blender's own tool validates and builds it, and the zip
installs through Blender's installer and works.

The install runs in a separate Blender process with its own user folder, so the installed
`bl_ext.user_default.twist_refiner` and this checkout's `twist_refiner` never register the
same classes in one process.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

EXTENSION_MODULE = "bl_ext.user_default.twist_refiner"

# Run in a fresh Blender process: install the zip, call the add-on's operator, disable the
# add-on, exit normally. argv: zip, module name, and a BVH clip to refine ("" for none).
INSTALL_SCRIPT = r"""
import importlib.util, json, sys
import bpy

zip_path, module, clip = sys.argv[1:4]


def call_refine():
    try:
        return sorted(bpy.ops.anim.refine_twist())
    except RuntimeError as error:
        return str(error)


out = {"checkout_importable": importlib.util.find_spec("twist_refiner") is not None}
out["install"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True))
out["enabled"] = module in bpy.context.preferences.addons
out["installed_init"] = bpy.utils.user_resource("EXTENSIONS", path="user_default/twist_refiner/__init__.py")
operator = bpy.types.Operator.bl_rna_get_subclass_py("ANIM_OT_refine_twist")
out["operator_module"] = operator.__module__ if operator else None

bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
out["scene_threshold"] = bpy.context.scene.twist_refiner.threshold
out["poll_empty"] = bpy.ops.anim.refine_twist.poll()
out["call_empty"] = call_refine()
empty = bpy.data.objects.new("Empty", None)
bpy.context.scene.collection.objects.link(empty)
bpy.context.view_layer.objects.active = empty
out["call_not_armature"] = call_refine()
if clip:
    bpy.ops.import_anim.bvh(filepath=clip, update_scene_fps=True)
    out["call_clip"] = call_refine()
    out["clip_summary"] = bpy.context.active_object.animation_data.action.twist_refiner_results.summary

bpy.ops.preferences.addon_disable(module=module)
out["operator_after_disable"] = bpy.types.Operator.bl_rna_get_subclass_py("ANIM_OT_refine_twist") is not None
print("RESULT " + json.dumps(out))
"""
POLL_PREFIX = "Operator bpy.ops.anim.refine_twist.poll() "


@pytest.fixture(scope="module")
def tool(repo_root: Path):
    """tools/build_extension.py, loaded as a module."""
    spec = importlib.util.spec_from_file_location("build_extension", repo_root / "tools" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def built_zip(tool, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tool.build(tmp_path_factory.mktemp("dist"))


def test_staged_source_validates(tool, tmp_path: Path):
    staged = tool.stage(tmp_path / "twist_refiner")
    assert (staged / "__init__.py").is_file() and (staged / "blender_manifest.toml").is_file()
    assert "Success" in tool.validate(staged)


def test_built_zip_validates_and_holds_only_the_package(tool, built_zip: Path):
    assert built_zip.name == "twist_refiner-0.1.0.zip"
    assert "Success" in tool.validate(built_zip)
    names = zipfile.ZipFile(built_zip).namelist()
    assert {"blender_manifest.toml", "LICENSE", "__init__.py", "properties.py", "core/quaternion.py"} <= set(names)
    assert not [name for name in names if "__pycache__" in name or name.endswith(".pyc") or name.startswith("tests/")]


def test_zip_installs_and_operator_is_callable(built_zip: Path, tmp_path: Path, cmu_dir: Path):
    clip = cmu_dir / "02_01.bvh"  # 344 frames; without ../shared the refine call is left out
    script = tmp_path / "install_and_call.py"
    script.write_text(INSTALL_SCRIPT)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_USER_", "PYTHONPATH"))}
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "user")
    done = subprocess.run(
        [sys.executable, str(script), str(built_zip), EXTENSION_MODULE, str(clip) if clip.is_file() else ""],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, f"Blender exited with {done.returncode}:\n{done.stdout}\n{done.stderr}"
    (line,) = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    out = json.loads(line.removeprefix("RESULT "))

    assert out["checkout_importable"] is False  # the extension runs from the zip, not this checkout
    assert out["install"] == ["FINISHED"]
    assert out["enabled"]
    assert Path(out["installed_init"]).is_file()
    assert out["operator_module"].startswith(EXTENSION_MODULE)
    assert out["scene_threshold"] > 0
    # Without an armature the operator refuses with its own poll message, not Blender's generic one.
    assert out["poll_empty"] is False
    for call in (out["call_empty"], out["call_not_armature"]):
        assert call.startswith(POLL_PREFIX) and "context is incorrect" not in call, call
    assert "armature" in out["call_not_armature"].lower()
    if clip.is_file():
        assert out["call_clip"] == ["FINISHED"], out["call_clip"]
        assert out["clip_summary"]
    assert out["operator_after_disable"] is False
