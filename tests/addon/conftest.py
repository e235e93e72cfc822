"""Blender with the built extension installed as a user would (Install from Disk), in a throwaway user folder.

Nothing here puts the source tree on sys.path: the add-on under test is the one inside the linux-x64 zip.
"""
import atexit
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import warnings

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
MODULE = "bl_ext.user_default.whitted"

# Blender reads its user folder once, when bpy is first imported, so the throwaway folder is set at
# import time of this conftest, before any test module can import bpy.
USER_RESOURCES = pathlib.Path(tempfile.mkdtemp(prefix="whitted-blender-user-"))
os.environ["BLENDER_USER_RESOURCES"] = str(USER_RESOURCES)
# Removed at exit rather than in a fixture, so runs that never install (test_packaging only) clean up too.
atexit.register(shutil.rmtree, USER_RESOURCES, ignore_errors=True)


def pytest_report_header(config):
    import bpy
    import numpy
    return (f"Blender {bpy.app.version_string} (the bpy module), Python {sys.version.split()[0]}, "
            f"numpy {numpy.__version__}")


def pytest_sessionstart(session):
    """make test names the Blender each run is for (WHITTED_BLENDER=4.2): another one fails the run."""
    import bpy
    expected = os.environ.get("WHITTED_BLENDER")
    if expected and "%d.%d" % bpy.app.version[:2] != expected:
        pytest.exit(f"WHITTED_BLENDER={expected} but {sys.executable} runs Blender {bpy.app.version_string}",
                    returncode=1)


def manifest_version():
    for line in (REPO / "blender_manifest.toml").read_text().splitlines():
        if line.startswith("version = "):
            return line.split('"')[1]
    raise RuntimeError("blender_manifest.toml has no version")


def zip_path(platform="linux_x64"):
    return REPO / "dist" / f"whitted-{manifest_version()}-{platform}.zip"


def build_extension():
    """Run `make extension` (a no-op when dist/ is up to date) unless WHITTED_SKIP_BUILD is set."""
    if not os.environ.get("WHITTED_SKIP_BUILD"):
        subprocess.run(["make", "--no-print-directory", "-s", "-C", str(REPO), "extension"], check=True,
                       stdout=subprocess.DEVNULL)
    path = zip_path()
    if not path.is_file():
        pytest.exit(f"{path} was not built (run `make extension`)", returncode=1)
    return path


@pytest.fixture(autouse=True)
def no_blender_deprecations():
    """A Blender deprecation ("'Material.use_nodes' is expected to be removed in Blender 6.0") met by the add-on,
    the scripts or the tests fails the test: the next Blender turns it into an error.

    Recorded rather than raised: raised inside bpy's attribute access, the warning surfaces later as an unrelated
    MemoryError or SystemError. Other warnings go on to pytest as usual.
    """
    with warnings.catch_warnings(record=True) as caught:
        yield
    deprecations = [warning for warning in caught if issubclass(warning.category, DeprecationWarning)
                    and "is expected to be removed in Blender" in str(warning.message)]
    for warning in caught:
        if warning not in deprecations:
            warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
    assert not deprecations, "Blender deprecations: " + "; ".join(
        f"{warning.filename}:{warning.lineno}: {warning.message}" for warning in deprecations)


@pytest.fixture(scope="session")
def extension_zip():
    return build_extension()


@pytest.fixture(scope="session")
def user_resources():
    """The throwaway Blender user folder (BLENDER_USER_RESOURCES) this session's Blender uses."""
    return USER_RESOURCES


@pytest.fixture(scope="session")
def whitted(extension_zip, user_resources):
    """The installed add-on module (bl_ext.user_default.whitted), installed from the linux-x64 zip."""
    import bpy
    import importlib

    assert pathlib.Path(bpy.utils.user_resource("EXTENSIONS")).is_relative_to(user_resources), \
        "Blender is not using the throwaway user folder"
    result = bpy.ops.extensions.package_install_files(
        repo="user_default", filepath=str(extension_zip), enable_on_install=True)
    assert result == {"FINISHED"}, f"installing {extension_zip} failed: {result}"
    # Fresh processes (blender_subprocess) see the add-on enabled only through the saved preferences.
    bpy.ops.wm.save_userpref()
    module = importlib.import_module(MODULE)
    # The add-on imports the tracer (and with it embreex from the bundled wheel) lazily, at the first
    # render; tests reach it as whitted.tracer from the start.
    importlib.import_module(MODULE + ".tracer")
    assert pathlib.Path(module.__file__).resolve().is_relative_to(user_resources.resolve()), \
        f"{MODULE} was imported from {module.__file__}, not from the installed zip"
    assert "WHITTED" in engine_ids()
    yield module


def engine_ids():
    import bpy
    return {getattr(engine, "bl_idname", None) for engine in bpy.types.RenderEngine.__subclasses__()}


def _reset(use_empty):
    import bpy
    bpy.ops.wm.read_homefile(use_empty=use_empty)
    bpy.context.scene.render.engine = "WHITTED"
    return bpy.context.scene


@pytest.fixture
def fresh_file(whitted):
    """An empty file (no objects) with the render engine set to WHITTED; returns the scene."""
    return _reset(use_empty=True)


@pytest.fixture
def default_file(whitted):
    """Blender's default startup file (cube, camera, light) with the engine set to WHITTED."""
    return _reset(use_empty=False)


# What Blender does at startup and the bpy module does not: load the user preferences, which enable the
# installed extension (scripts/compare/blender_env.py knows how on each Blender).
LOAD_USER_PREFERENCES = f"""
import sys
import bpy
sys.path.insert(0, {str(REPO / "scripts" / "compare")!r})
import blender_env
blender_env.load_user_preferences(bpy)
sys.path.remove({str(REPO / "scripts" / "compare")!r})
"""


@pytest.fixture
def blender_subprocess(whitted, user_resources):
    """Run Python code in a fresh process with bpy and the same user folder, its preferences loaded (the
    extension installed and enabled) before the code runs."""
    def run(code, timeout=300):
        env = dict(os.environ, BLENDER_USER_RESOURCES=str(user_resources), WHITTED_SKIP_BUILD="1")
        return subprocess.run([sys.executable, "-c", LOAD_USER_PREFERENCES + code], env=env, capture_output=True,
                              text=True, timeout=timeout, cwd=tempfile.gettempdir())
    return run
