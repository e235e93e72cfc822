"""The extension zips `make extension` builds: one per platform, exactly its wheels, no development files."""
import importlib.metadata
import json
import os
import importlib.util
import pathlib
import re
import subprocess
import sys
import tomllib
import zipfile

import pytest

from conftest import REPO, build_extension, zip_path

# What the zips bundle for each Python: Blender 4.2-5.0 run 3.11, 5.1 and later 3.13. flip_evaluator is FLIP for
# Compare with Cycles, the version make compare uses (requirements-test.txt).
BUNDLED = {
    "cp311": {"embreex": "4.4.0.post1", "numba": "0.62.1", "llvmlite": "0.45.1", "flip_evaluator": "1.7"},
    "cp313": {"embreex": "4.4.0.post1", "numba": "0.68.1", "llvmlite": "0.50.0", "flip_evaluator": "1.7"},
}
# Where a zip carries another version: the registry has no flip-evaluator 1.7 for macOS x86-64, but 1.6.0.1 (whose
# FLIP numbers are the same).
PLATFORM_VERSIONS = {("macos_x64", "cp311", "flip_evaluator"): "1.6.0.1"}
# Each zip: the Pythons of the Blenders built for that platform, and the wheel platform tags it may carry.
PLATFORMS = {
    "linux_x64": (("cp311", "cp313"), r"manylinux(2014|_2_\d+)_x86_64"),
    "windows_x64": (("cp311", "cp313"), r"win_amd64"),
    "macos_arm64": (("cp311", "cp313"), r"macosx_\d+_\d+_arm64"),
    # Blender 5.x has no Intel-mac build: Python 3.11 only
    "macos_x64": (("cp311",), r"macosx_\d+_\d+_x86_64"),
}


# Where the Linux zip carries the kernels: the installed tracer's first cache folder (tracer.jit.cache_folders)
KERNELS = "tracer/__pycache__/numba-bl_ext_user_default_whitted_tracer/"

# A fresh process, a fresh user folder: installs the Linux zip as Install from Disk does, then renders a frame
# and the ray-tree inspector's scenes of every kind (tracer.warm_up's) while numba reports every compile.
FIRST_RENDER = r"""
import json, os, sys, time
os.environ["BLENDER_USER_RESOURCES"] = sys.argv[2]
import bpy
from numba.core import event
compiled = []
class Count(event.Listener):
    def on_start(self, ev): pass
    def on_end(self, ev): compiled.append(ev.data["dispatcher"].py_func.__qualname__)
event.register("numba:compile", Count())
assert bpy.ops.extensions.package_install_files(repo="user_default", filepath=sys.argv[1],
                                                enable_on_install=True) == {"FINISHED"}
import importlib
engine = importlib.import_module("bl_ext.user_default.whitted.addon.engine")
tracer = importlib.import_module("bl_ext.user_default.whitted.tracer")
ready = tracer.kernels_ready()
scene = bpy.context.scene
scene.render.engine = "WHITTED"
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 48, 100
scene.whitted.samples = 1
assert bpy.ops.render.render() == {"FINISHED"}
stats = dict(engine.last_render_stats)
tracer.warm_up()
from numba.core.registry import cpu_target
print(json.dumps({"ready": ready, "compile_seconds": stats["compile_seconds"], "rays": stats["rays"],
                  "compiled": compiled, "cpu": cpu_target.target_context.codegen().magic_tuple()[1]}))
"""


def blender_ext():
    """Blender's own extension builder, from the bpy module of the Blender these tests run on."""
    spec = importlib.util.find_spec("bpy")
    found = sorted(pathlib.Path(spec.submodule_search_locations[0]).glob(
        "*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert len(found) == 1, found
    return found[0]


def wheel_fields(wheel):
    """(name, version, python tag, platform tags) from a wheel's file name."""
    name, version, python, _abi, platforms = pathlib.PurePosixPath(wheel).name.removesuffix(".whl").split("-")
    return name, version, python, platforms.split(".")


@pytest.fixture(scope="module")
def manifest():
    build_extension()
    return tomllib.loads((REPO / "blender_manifest.toml").read_text())


def test_manifest(manifest):
    assert manifest["id"] == "whitted" and manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert sorted(manifest["platforms"]) == sorted(platform.replace("_", "-") for platform in PLATFORMS)
    assert not any("numpy" in wheel for wheel in manifest["wheels"]), "Blender ships numpy"
    assert len(manifest["wheels"]) == sum(len(BUNDLED[python]) for pythons, _tags in PLATFORMS.values()
                                          for python in pythons)


@pytest.mark.parametrize("platform", sorted(PLATFORMS))
def test_zip_carries_exactly_its_platforms_wheels(manifest, platform):
    path = zip_path(platform)
    assert path.is_file(), f"{path} missing"
    names = zipfile.ZipFile(path).namelist()
    wheels = sorted(name for name in names if name.endswith(".whl"))
    pythons, platform_tag = PLATFORMS[platform]
    carried = {}
    for wheel in wheels:
        name, version, python, tags = wheel_fields(wheel)
        assert all(re.fullmatch(platform_tag, tag) for tag in tags), f"{wheel} is not for {platform}"
        assert (name, python) not in carried, f"two {name} wheels for {python} in {path.name}"
        carried[name, python] = version
    expected = {(name, python): PLATFORM_VERSIONS.get((platform, python, name), version)
                for python in pythons for name, version in BUNDLED[python].items()}
    assert carried == expected, f"{path.name}: {sorted(carried.items())}"
    # The builder narrows each zip to its platform in a generated [build.generated] table.
    zipped = tomllib.loads(zipfile.ZipFile(path).read("blender_manifest.toml").decode())
    assert zipped["build"]["generated"]["platforms"] == [platform.replace("_", "-")]
    assert sorted(zipped["build"]["generated"]["wheels"]) == ["./" + wheel for wheel in wheels]


@pytest.mark.parametrize("platform", sorted(PLATFORMS))
def test_zip_has_the_add_on_and_no_development_files(manifest, platform):
    path = zip_path(platform)
    names = zipfile.ZipFile(path).namelist()
    for required in ("blender_manifest.toml", "__init__.py", "addon/__init__.py", "addon/engine.py",
                     "addon/dependencies.py", "tracer/__init__.py", "tracer/scene.py"):
        assert required in names, f"{required} not in {path.name}"
    kernels = [name for name in names if name.startswith(KERNELS)]
    development = [name for name in names
                   if re.match(r"(tests|scripts|\.venv.*|\.ci|\.git|dist|out|wheels/.*\.stamp|build)(/|$)", name)
                   or name in ("Makefile", "README.md") or name.startswith("requirements")
                   or ("__pycache__" in name and name not in kernels) or name.endswith((".pyc", ".blend", ".npz", ".exr"))]
    assert not development, f"development files in {path.name}: {development}"
    # The Linux zip alone carries the compiled kernels (scripts/kernel_cache.py): per Python it has wheels for,
    # numba's index files, their machine code and warm_up()'s marker; nothing else in that folder.
    if platform != "linux_x64":
        assert not kernels, f"{path.name} carries kernels compiled on Linux"
        return
    for python in ("py311", "py313"):
        indexes = [name for name in kernels if name.endswith(f".{python}.nbi")]
        code = {name.rsplit(".", 2)[0] for name in kernels if name.endswith(".nbc")}     # base.pyXY.N.nbc
        assert len(indexes) > 50 and all(name[:-4] in code for name in indexes), (python, len(indexes))
    markers = [name for name in kernels if "/ready-" in name]
    assert len(markers) == 2, markers
    assert all(name.endswith((".nbi", ".nbc")) for name in set(kernels) - set(markers))


@pytest.mark.parametrize("platform", sorted(PLATFORMS))
def test_this_blenders_validator_accepts_the_zip(manifest, platform):
    finished = subprocess.run([sys.executable, str(blender_ext()), "validate", str(zip_path(platform))],
                              capture_output=True, text=True)
    assert finished.returncode == 0, finished.stdout + finished.stderr


def test_this_environment_pins_what_the_zip_bundles_for_its_python():
    """The tests import numba and embreex from the environment too: they must be the bundled versions."""
    python = "cp%d%d" % sys.version_info[:2]
    assert python in BUNDLED, f"no Blender runs Python {sys.version.split()[0]}"
    installed = {name: importlib.metadata.version(name.replace("_", "-")) for name in BUNDLED[python]}
    assert installed == BUNDLED[python]


def test_the_linux_zips_first_render_loads_its_kernels_and_compiles_none(manifest, whitted, tmp_path):
    """On this machine (x86-64 with AVX2, FMA and BMI2: the level jit.py compiles for), the first render after
    installing finds this Python's kernels in the zip: ready at once, nothing compiled by it or by warm_up."""
    import platform
    import llvmlite.binding
    jit = whitted.tracer.jit
    if not jit.portable_cpu(platform.machine(), dict(llvmlite.binding.get_host_cpu_features())):
        pytest.fail(f"this machine ({platform.machine()}) lacks the x86-64-v3 level the Linux zip's kernels need")
    environment = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    environment["HOME"] = str(tmp_path)
    finished = subprocess.run([sys.executable, "-c", FIRST_RENDER, str(zip_path()), str(tmp_path / "user")],
                              capture_output=True, text=True, timeout=600, env=environment, cwd=tmp_path)
    assert finished.returncode == 0, finished.stdout[-3000:] + finished.stderr[-3000:]
    report = json.loads(finished.stdout.strip().splitlines()[-1])
    assert report["cpu"] == jit.PORTABLE_CPU
    assert report["ready"] and report["compile_seconds"] == 0 and report["rays"] > 0, report
    assert report["compiled"] == [], f"compiled on the first render: {sorted(set(report['compiled']))}"
