"""Is the numba this extension bundles the one Python imports, and does it load with this Blender's numpy?

All extensions' wheels land in one shared site-packages, so another extension's numba or llvmlite can be the one
imported; and numba refuses a numpy outside its range. Checked at the first render and when the Whitted render
panel is shown, before the tracer imports numba, so the user reads both versions instead of a traceback.
Nothing here runs at registration: numba (and LLVM with it) loads at the first check.
"""
import functools
import pathlib
import sys
import tomllib

# The installed extension's own manifest: its wheels say which versions this zip bundles for each Python.
MANIFEST = pathlib.Path(__file__).resolve().parents[1] / "blender_manifest.toml"
CHECKED = ("numba", "llvmlite")


@functools.cache
def bundled_versions(python_tag=None):
    """{package: version} of the wheels this zip bundles for a Python (default the running one: 'cp311')."""
    python_tag = python_tag or "cp%d%d" % sys.version_info[:2]
    manifest = tomllib.loads(MANIFEST.read_text())
    # the builder narrows a platform's zip to its wheels in [build.generated]
    wheels = manifest.get("build", {}).get("generated", {}).get("wheels") or manifest.get("wheels", [])
    versions = {}
    for wheel in wheels:
        name, version, python = pathlib.PurePosixPath(wheel).name.split("-")[:3]
        if python == python_tag:
            versions[name] = version
    return versions


@functools.cache
def problem():
    """'' when the bundled numba and llvmlite are the ones imported, else the message for the user.

    Imports numba the first time; the answer is kept, since a module once imported stays for the session.
    """
    import numpy
    python = "%d.%d" % sys.version_info[:2]
    bundled = bundled_versions()
    missing = [name for name in CHECKED if name not in bundled]
    if missing:
        return (f"Whitted: this zip bundles no {' or '.join(missing)} for Python {python}, which this Blender runs; "
                f"install the Whitted zip for this platform and Blender version")
    try:
        import llvmlite
        import numba
    except (ImportError, OSError) as error:     # OSError: a native library that does not load
        return (f"Whitted: the bundled numba {bundled['numba']} does not load in this Blender (numpy "
                f"{numpy.__version__}, Python {python}): {error}")
    for module in (numba, llvmlite):
        name = module.__name__
        if module.__version__ != bundled[name]:
            return (f"Whitted: Python imported {name} {module.__version__} from {pathlib.Path(module.__file__).parent}, "
                    f"not the {name} {bundled[name]} Whitted bundles for Python {python} (another extension's copy "
                    f"in the shared site-packages?); disable that extension and restart Blender")
    return ""
