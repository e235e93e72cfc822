"""The extension zips `make extension` builds: one per platform, the right wheels, no development files."""
import re
import subprocess
import sys
import tomllib
import zipfile

import pytest

from conftest import REPO, build_extension, zip_path

PLATFORM_WHEEL_TAG = {
    "linux_x64": "manylinux_2_28_x86_64",
    "windows_x64": "win_amd64",
    "macos_arm64": "macosx_13_0_arm64",
    "macos_x64": "macosx_13_0_x86_64",
}
BLENDER_EXT = next((REPO / ".venv" / "lib").glob("python3.*/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/"
                                                   "blender_ext.py"), None)


@pytest.fixture(scope="module")
def manifest():
    build_extension()
    return tomllib.loads((REPO / "blender_manifest.toml").read_text())


def test_manifest(manifest):
    assert manifest["id"] == "whitted" and manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert sorted(manifest["platforms"]) == ["linux-x64", "macos-arm64", "macos-x64", "windows-x64"]
    wheels = manifest["wheels"]
    for tag in PLATFORM_WHEEL_TAG.values():
        for python in ("cp311", "cp313"):
            assert sum(f"-{python}-{python}-" in wheel and tag in wheel for wheel in wheels) == 1, (python, tag)
    assert not any("numpy" in wheel for wheel in wheels), "Blender ships numpy"


@pytest.mark.parametrize("platform", sorted(PLATFORM_WHEEL_TAG))
def test_zip_per_platform(manifest, platform):
    path = zip_path(platform)
    assert path.is_file(), f"{path} missing"
    names = zipfile.ZipFile(path).namelist()
    wheels = sorted(name for name in names if name.endswith(".whl"))
    assert len(wheels) == 2 and all(PLATFORM_WHEEL_TAG[platform] in wheel for wheel in wheels), wheels
    assert {"cp311", "cp313"} == {re.search(r"-(cp3\d+)-", wheel).group(1) for wheel in wheels}
    for required in ("blender_manifest.toml", "__init__.py", "addon/__init__.py", "addon/engine.py",
                     "tracer/__init__.py", "tracer/scene.py"):
        assert required in names, f"{required} not in {path.name}"
    development = [name for name in names
                   if re.match(r"(tests|scripts|\.venv|\.ci|\.git|dist|out|wheels/.*\.stamp|build)(/|$)", name)
                   or name in ("Makefile", "README.md", "requirements-dev.txt")
                   or "__pycache__" in name or name.endswith((".pyc", ".blend", ".npz", ".exr"))]
    assert not development, f"development files in {path.name}: {development}"
    zipped = tomllib.loads(zipfile.ZipFile(path).read("blender_manifest.toml").decode())
    # The builder narrows each zip to its platform in a generated [build.generated] table.
    assert zipped["build"]["generated"]["platforms"] == [platform.replace("_", "-")]
    assert sorted(zipped["build"]["generated"]["wheels"]) == ["./" + wheel for wheel in wheels]


@pytest.mark.parametrize("platform", sorted(PLATFORM_WHEEL_TAG))
def test_blenders_validator_accepts_the_zip(manifest, platform):
    assert BLENDER_EXT is not None, "Blender's extension builder not found in .venv"
    finished = subprocess.run([sys.executable, str(BLENDER_EXT), "validate", str(zip_path(platform))],
                              capture_output=True, text=True)
    assert finished.returncode == 0, finished.stdout + finished.stderr
