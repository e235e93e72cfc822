"""addon/dependencies.py and the bundled numba inside Blender, through the installed extension."""
import importlib
import sys
import textwrap

import bpy
import pytest

from test_packaging import BUNDLED

PYTHON = "cp%d%d" % sys.version_info[:2]


@pytest.fixture
def dependencies(whitted):
    module = importlib.import_module(whitted.__name__ + ".addon.dependencies")
    module.problem.cache_clear()
    yield module
    module.problem.cache_clear()


def tiny_whitted(scene):
    scene.render.engine = "WHITTED"
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    scene.whitted.samples = 1
    return scene


def test_the_installed_manifest_names_the_bundled_versions_for_this_python(dependencies):
    assert dependencies.bundled_versions() == BUNDLED[PYTHON]


def test_the_bundled_numba_passes(dependencies):
    assert dependencies.problem() == ""


def test_another_numba_is_reported_naming_both_versions(dependencies, default_file, monkeypatch):
    import numba
    monkeypatch.setattr(numba, "__version__", "0.57.0")
    expected = BUNDLED[PYTHON]["numba"].replace(".", r"\.")
    # An ERROR report makes bpy.ops raise; in the UI it is shown in the status bar and the image header.
    with pytest.raises(RuntimeError, match=rf"numba 0\.57\.0 from .* not the numba {expected} Whitted bundles"):
        bpy.ops.render.render()
    monkeypatch.undo()
    dependencies.problem.cache_clear()
    tiny_whitted(default_file)
    assert bpy.ops.render.render() == {"FINISHED"}, "renders once the right numba is back"


def test_no_numba_for_this_python_is_reported(dependencies, default_file, monkeypatch):
    monkeypatch.setattr(dependencies, "bundled_versions", lambda: {"embreex": "4.4.0.post1"})
    python = "%d.%d" % sys.version_info[:2]
    with pytest.raises(RuntimeError, match=rf"bundles no numba or llvmlite for Python {python}"):
        bpy.ops.render.render()


class _Layout:
    """Stands in for a panel's UILayout (there is no window in the tests): records the labels drawn."""

    def __init__(self, labels):
        self.labels = labels

    def __getattr__(self, name):       # column(), box(), prop(), row() ... and use_property_split etc.
        return lambda *args, **kwargs: self

    def label(self, text="", **kwargs):
        self.labels.append(text)


def test_render_panel_shows_the_problem_when_whitted_is_chosen(whitted, dependencies, default_file, monkeypatch):
    import numba
    panel_class = bpy.types.WHITTED_RENDER_PT_settings
    labels = []
    panel = type("Panel", (), {"layout": _Layout(labels), "split_layout": lambda self: self.layout})()
    panel_class.draw(panel, bpy.context)
    assert labels == [], "nothing shown while numba is fine"
    monkeypatch.setattr(numba, "__version__", "0.57.0")
    dependencies.problem.cache_clear()
    panel_class.draw(panel, bpy.context)
    shown = " ".join(labels)
    assert "numba 0.57.0" in shown and f"numba {BUNDLED[PYTHON]['numba']}" in shown, labels


def test_a_numpy_numba_refuses_is_reported_and_the_add_on_stays(blender_subprocess, tmp_path):
    # A fresh process: numba is not imported yet, and this Blender's numpy claims a version numba refuses.
    code = textwrap.dedent("""
        import sys
        import bpy
        import numpy
        assert "numba" not in sys.modules, "registering the add-on imported numba"
        numpy.__version__ = "2.99.0"
        bpy.ops.wm.read_homefile()
        scene = bpy.context.scene
        scene.render.engine = "WHITTED"
        scene.render.resolution_x, scene.render.resolution_y = 32, 24
        try:
            bpy.ops.render.render()
        except RuntimeError as error:
            print("REPORTED", error)
        engines = {getattr(e, "bl_idname", None) for e in bpy.types.RenderEngine.__subclasses__()}
        print("ENGINES", sorted(e for e in engines if e))
    """)
    finished = blender_subprocess(code)
    log = finished.stdout + finished.stderr
    assert finished.returncode == 0 and "REPORTED" in finished.stdout, log
    reported = finished.stdout.split("REPORTED", 1)[1].splitlines()[0]
    assert f"numba {BUNDLED[PYTHON]['numba']}" in reported and "numpy 2.99.0" in reported, reported
    assert "WHITTED" in finished.stdout.split("ENGINES", 1)[1], log


KERNEL = '''
import numba
import numpy as np


@numba.njit(nogil=True, cache=True)
def scale(values, factor, out):
    for i in range(values.shape[0]):
        out[i] = values[i] * factor
'''


def test_bundled_numba_compiles_a_nogil_kernel_after_cycles_with_embreex(blender_subprocess, user_resources,
                                                                       tmp_path):
    # The bundled wheels (the extension's site-packages put first, as in the embreex test) in one Blender
    # process with Cycles (OSL: Blender's own LLVM) and WHITTED (embreex): a cache=True nogil kernel then
    # compiles and runs from two threads at once.
    (tmp_path / "kernel.py").write_text(KERNEL)
    code = textwrap.dedent(f"""
        import sys
        import threading
        import bpy
        bundled = [path for path in sys.path if path.startswith({str(user_resources)!r})
                   and path.endswith("site-packages")]
        assert bundled, sys.path
        sys.path.remove(bundled[0])
        sys.path.insert(0, bundled[0])
        assert "numba" not in sys.modules
        bpy.ops.wm.read_homefile()
        scene = bpy.context.scene
        scene.render.resolution_x, scene.render.resolution_y = 32, 24
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.samples = 1
        scene.cycles.shading_system = True
        assert bpy.ops.render.render() == {{"FINISHED"}}
        scene.render.engine = "WHITTED"
        scene.whitted.samples = 1
        assert bpy.ops.render.render() == {{"FINISHED"}}
        import numba, embreex, numpy as np
        sys.path.insert(0, {str(tmp_path)!r})
        import kernel
        values = np.arange(100_000, dtype=np.float64)
        kernel.scale(values[:1], 2.0, np.empty(1))      # compiles (or loads numba's cache)
        assert kernel.scale.stats.cache_misses or kernel.scale.stats.cache_hits
        outs = [np.empty_like(values) for _ in range(2)]
        threads = [threading.Thread(target=kernel.scale, args=(values, 2.0, out)) for out in outs]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert all(np.array_equal(out, values * 2.0) for out in outs)
        print("NUMBA", numba.__version__, numba.__file__)
        print("EMBREEX", embreex.__file__)
    """)
    finished = blender_subprocess(code)
    log = finished.stdout + finished.stderr
    assert finished.returncode == 0 and "NUMBA" in finished.stdout, log
    version, numba_file = finished.stdout.split("NUMBA", 1)[1].split()[:2]
    assert version == BUNDLED[PYTHON]["numba"]
    assert numba_file.startswith(str(user_resources)), numba_file
    assert finished.stdout.split("EMBREEX", 1)[1].split()[0].startswith(str(user_resources))
