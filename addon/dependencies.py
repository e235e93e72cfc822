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


# The bundled packages whose modules write_bytecode() byte-compiles, besides the extension's own.
BYTECODE_PACKAGES = ("numba", "llvmlite", "embreex")


def write_bytecode():
    """Write the bytecode (__pycache__) of every module of this extension and of its bundled packages that this
    session has imported, where it is missing or older than its source. Returns how many files it wrote.

    Python writes it itself as it imports, unless told not to: sys.dont_write_bytecode, set by
    PYTHONDONTWRITEBYTECODE in Blender started with --python-use-system-env, or in the bpy module's Python.
    Then every session compiled numba's ~270 modules from source again, about a second of its first render.
    A folder that is not writable is left alone. Called through write_bytecode_once().
    """
    import importlib.util
    import os
    import py_compile
    roots = [str(pathlib.Path(__file__).resolve().parents[1])]
    for name in BYTECODE_PACKAGES:
        module = sys.modules.get(name)
        if getattr(module, "__file__", None):
            roots.append(str(pathlib.Path(module.__file__).resolve().parent))
    roots = tuple(os.path.join(root, "") for root in roots)
    written = 0
    for module in list(sys.modules.values()):
        source = getattr(module, "__file__", None)
        if not isinstance(source, str) or not source.endswith(".py"):
            continue
        source = os.path.realpath(source)
        if not source.startswith(roots):
            continue
        try:
            cached = importlib.util.cache_from_source(source)
            if os.path.exists(cached) and os.path.getmtime(cached) >= os.path.getmtime(source):
                continue
            py_compile.compile(source, cfile=cached, doraise=True)
            written += 1
        except (OSError, ValueError, py_compile.PyCompileError):
            continue
    return written


_bytecode_checked = False


def write_bytecode_once():
    """write_bytecode() after the first render of a session (F12 or the viewport), not again in it. The first
    one after installing writes ~280 files (1.5 s); the later sessions only find them there (0.04 s), and
    write what an update replaced. Not tied to the kernels' compile: the Linux zip ships them compiled."""
    global _bytecode_checked
    if not _bytecode_checked:
        _bytecode_checked = True
        write_bytecode()
