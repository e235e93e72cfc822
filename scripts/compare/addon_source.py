"""The add-on's bpy-free modules (addon/metrics.py, addon/cycles_paths.py) loaded from this checkout by file.

The Compare with Cycles operator ships them in the extension; make compare, the bench and the tests use the very
same files, without importing the add-on package (which imports bpy and defines its Blender classes).
"""
import importlib.util
import pathlib
import sys

ADDON = pathlib.Path(__file__).resolve().parents[2] / "addon"


def path(name):
    """The source file of the add-on module called name."""
    return ADDON / f"{name}.py"


def load(name):
    """The add-on module called name (a file of addon/ that imports neither bpy nor its package), loaded once."""
    key = f"whitted_addon_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, path(name))
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]
