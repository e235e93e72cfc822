"""Compare with Cycles (addon/compare.py) through the installed zip, headless: bpy.ops.whitted.compare_with_cycles().

Its numbers are make compare's for the same scene, samples and seed (one copy of the metrics and of Cycles'
settings), and the scene is put back field by field after success, a failed or cancelled render, and an error
before any render. Renders are tiny (64 x 48, Cycles 16-32 samples).
"""
import json
import pathlib
import sys
import tempfile

import bpy
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "scripts" / "compare"))

WIDTH, HEIGHT = 64, 48
SAMPLES = 32


# -- a snapshot of everything the comparison could touch -------------------------------------------------------------
def _struct_values(struct, prefix, out, depth=0):
    """Every property of struct (and of the structs it points to or holds, to a few levels) as {path: value}."""
    for prop in struct.bl_rna.properties:
        name = prop.identifier
        if name == "rna_type":
            continue
        path = f"{prefix}.{name}"
        value = getattr(struct, name)
        if prop.type == "POINTER":
            if value is None:
                out[path] = None
            elif isinstance(value, bpy.types.ID):
                out[path] = value.name
            elif depth < 4:
                _struct_values(value, path, out, depth + 1)
        elif prop.type == "COLLECTION":
            items = list(value)
            out[path + "[len]"] = len(items)
            if depth < 4:
                for index, item in enumerate(items):
                    _struct_values(item, f"{path}[{index}]", out, depth + 1)
        elif isinstance(value, (str, bool, int, float, set)) or value is None:
            out[path] = value
        else:
            out[path] = tuple(value)
    return out


def snapshot(scene):
    """{path: value} of the scene's render, Cycles, colour management, Whitted settings (not the last comparison's
    numbers), frame, camera and view layers, and the name of every data-block in the file."""
    values = {}
    for name in ("render", "cycles", "view_settings", "display_settings", "sequencer_colorspace_settings"):
        _struct_values(getattr(scene, name), name, values)
    whitted = {}
    _struct_values(scene.whitted, "whitted", whitted)
    values.update({path: value for path, value in whitted.items() if not path.startswith("whitted.comparison")})
    values.update(frame_current=scene.frame_current, frame_subframe=scene.frame_subframe,
                  camera=scene.camera.name if scene.camera else None, engine=scene.render.engine,
                  view_layers=[(layer.name, layer.use, layer.use_pass_z) for layer in scene.view_layers])
    for collection in ("images", "scenes", "objects", "materials", "worlds", "node_groups", "texts", "meshes"):
        values[f"bpy.data.{collection}"] = sorted(block.name for block in getattr(bpy.data, collection))
    return values


def differences(before, after):
    return {key: (before.get(key), after.get(key)) for key in sorted(set(before) | set(after))
            if before.get(key) != after.get(key)}


def leftover_work_folders():
    return sorted(pathlib.Path(tempfile.gettempdir()).glob("whitted-compare-*"))


# -- scenes ---------------------------------------------------------------------------------------------------------
def parity_scene(tmp_path):
    import scenes
    return scenes.build("glass_sphere_checker", WIDTH, HEIGHT, tmp_path / "assets")


def user_scene(default_file, tmp_path):
    """Blender's default scene as a user left it: another engine, a PNG output, Cycles and colour settings of their
    own, frame 7, an earlier render in the Render Result, and an image of their own named as the result images."""
    scene = default_file
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = WIDTH, HEIGHT, 100
    scene.whitted.samples = 2
    bpy.ops.render.render()                         # the user's own last render, in the Render Result
    scene.render.engine = "BLENDER_WORKBENCH"
    settings = scene.render.image_settings
    settings.file_format = "PNG"
    settings.color_mode = "RGB"
    settings.color_depth = "16"
    settings.compression = 90
    scene.render.filepath = "//renders/frame_####"
    scene.render.use_file_extension = True
    scene.render.use_compositing = True
    scene.render.use_sequencer = True
    scene.cycles.samples = 12
    scene.cycles.use_denoising = True
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.caustics_reflective = True
    scene.cycles.max_bounces = 5
    scene.cycles.diffuse_bounces = 3
    scene.cycles.seed = 42
    scene.cycles.use_animated_seed = True
    scene.cycles.pixel_filter_type = "GAUSSIAN"
    scene.cycles.filter_width = 2.5
    scene.frame_current = 7
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.exposure = 0.5
    mine = bpy.data.images.new("Whitted vs Cycles", 4, 4)
    mine.pixels.foreach_set(np.full(64, 0.25, np.float32))
    mine.pack()
    return scene


def user_image_pixels():
    image = bpy.data.images["Whitted vs Cycles"]
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    return pixels


# -- tests ----------------------------------------------------------------------------------------------------------
def test_the_scripts_measure_with_the_add_ons_metrics_and_cycles_settings(whitted):
    """One copy: make compare's metrics and Cycles settings are the installed add-on's very files."""
    import addon_source
    import engines
    import metrics

    assert metrics.flip is addon_source.load("metrics").flip
    assert engines.WHITTED_PATHS == whitted.addon.cycles_paths.whitted_paths(max_depth=engines.REFERENCE_DEPTH)
    for name in ("metrics", "cycles_paths"):
        installed = pathlib.Path(getattr(whitted.addon, name).__file__).read_bytes()
        assert installed == addon_source.path(name).read_bytes(), f"addon/{name}.py differs from the installed one"


def test_numbers_are_make_compares(whitted, tmp_path):
    """The operator on a make compare scene gives make compare's FLIP, PSNR and brightness, to float precision."""
    import engines
    import metrics

    scene = parity_scene(tmp_path)
    # make compare's references follow REFERENCE_DEPTH bounces; the operator's follow Max Depth: the same here
    scene.whitted.max_depth = engines.REFERENCE_DEPTH
    # make compare's path (scripts/compare/run.py): Cycles reference with seed 0, then Whitted, then the metrics
    engines.use_cycles(scene, SAMPLES, seed=0)
    engines.render_exr(bpy, scene, tmp_path / "cycles.exr")
    engines.use_whitted(scene)
    engines.render_exr(bpy, scene, tmp_path / "whitted.exr")
    reference, test = engines.read_exr(tmp_path / "cycles.exr"), engines.read_exr(tmp_path / "whitted.exr")
    expected_flip, _heatmap = metrics.flip(reference, test)
    expected = {"flip": expected_flip, "psnr": metrics.psnr(reference, test),
                "brightness_ratio": metrics.mean_ratio(reference, test)}

    folder = tmp_path / "comparison"
    assert bpy.ops.whitted.compare_with_cycles(samples=SAMPLES, seed=0, output_folder=str(folder)) == {"FINISHED"}
    written = json.loads((folder / "comparison.json").read_text())
    for name, value in expected.items():
        assert written[name] == pytest.approx(value, rel=1e-12, abs=1e-12), name
        assert getattr(scene.whitted.comparison, name) == pytest.approx(value, rel=1e-6), name  # float32 there
    assert json.loads(scene.whitted.comparison.json) == written
    # the very same images as make compare's
    for name, image in (("cycles", reference), ("whitted", test)):
        np.testing.assert_array_equal(engines.read_exr(folder / f"{name}.exr"), image, err_msg=name)
    assert written["flip_available"] and written["cycles_samples"] == SAMPLES and written["cycles_seed"] == 0
    assert written["cycles_settings"] == dict(engines.WHITTED_PATHS, samples=SAMPLES, seed=0)
    assert written["whitted_seconds"] > 0 and written["cycles_seconds"] > 0
    assert (written["width"], written["height"]) == (WIDTH, HEIGHT)
    for name in ("strip.png", "whitted.png", "cycles.png", "flip.png"):
        assert (folder / name).is_file(), name
    strip = bpy.data.images[written["image"]]
    assert tuple(strip.size) == (3 * WIDTH + 8, HEIGHT)
    assert set(written["images"]) == {"Whitted", f"Cycles {SAMPLES}", "FLIP"}
    print(f"FLIP {written['flip']:.4f} PSNR {written['psnr']:.2f} brightness {written['brightness_ratio']:.4f}")


def test_success_leaves_the_scene_as_it_was(default_file, tmp_path):
    scene = user_scene(default_file, tmp_path)
    mine = user_image_pixels()
    before, folders = snapshot(scene), leftover_work_folders()
    assert bpy.ops.whitted.compare_with_cycles(samples=16) == {"FINISHED"}
    after = snapshot(scene)
    result = json.loads(scene.whitted.comparison.json)
    added = {result["image"], *result["images"].values()}
    assert len(added) == 4 and "Whitted vs Cycles" not in added    # Blender named them uniquely
    assert sorted(set(after["bpy.data.images"]) - set(before["bpy.data.images"])) == sorted(added)
    after["bpy.data.images"] = before["bpy.data.images"]
    assert differences(before, after) == {}
    np.testing.assert_array_equal(user_image_pixels(), mine)
    assert leftover_work_folders() == folders
    assert scene.whitted.comparison.done and scene.whitted.comparison.cycles_samples == 16
    assert all(bpy.data.images[name].packed_file is not None for name in added)


def _fail_cycles(whitted, monkeypatch, outcome):
    """Stand in for bpy.ops.render.render when Cycles renders: it reports an error (bpy raises it), or it is
    cancelled (Ctrl+C in blender -b)."""
    compare = whitted.addon.compare
    real_render = compare.render_blocking

    def render():
        if bpy.context.scene.render.engine == "CYCLES":
            if outcome == "error":
                raise RuntimeError("Error: simulated Cycles failure\n")
            return {"CANCELLED"}
        return real_render()
    monkeypatch.setattr(compare, "render_blocking", render)


# outcome: the error the operator reports (bpy raises it as RuntimeError), or None for a cancel (a warning)
OUTCOMES = {
    "cycles_error": "Compare with Cycles: Cycles: simulated Cycles failure; the scene is as it was",
    "cycles_cancelled": None,
    "whitted_cancelled": None,
    "internal_error": "Compare with Cycles: internal error: ValueError: simulated bug; the scene is as it was",
    "no_camera": "Compare with Cycles: the scene has no camera",
}


@pytest.mark.parametrize("outcome", sorted(OUTCOMES))
def test_failure_and_cancel_leave_the_scene_as_it_was(whitted, default_file, tmp_path, monkeypatch, outcome):
    scene = user_scene(default_file, tmp_path)
    if outcome == "cycles_error":
        _fail_cycles(whitted, monkeypatch, "error")
    elif outcome == "cycles_cancelled":
        _fail_cycles(whitted, monkeypatch, "cancel")
    elif outcome == "whitted_cancelled":
        # Esc in Whitted's render, as test_engine has it: the first check (after the export) says no, every later
        # one yes, so the render stops before its first tile (the engine then writes an empty frame: Blender
        # 4.2-5.3 crash writing a result that has no buffers, unless their own break flag is set as by Esc)
        polls = []
        monkeypatch.setattr(whitted.addon.engine.WhittedRenderEngine, "cancel_requested",
                            lambda self: polls.append(1) or len(polls) > 1)
    elif outcome == "internal_error":
        def broken(*args):
            raise ValueError("simulated bug")
        monkeypatch.setattr(whitted.addon.metrics, "psnr", broken)
    else:
        scene.camera = None
    mine = user_image_pixels()
    before, folders = snapshot(scene), leftover_work_folders()
    folder = tmp_path / "comparison"
    if OUTCOMES[outcome] is None:
        assert bpy.ops.whitted.compare_with_cycles(samples=16, output_folder=str(folder)) == {"CANCELLED"}
    else:
        with pytest.raises(RuntimeError) as raised:
            bpy.ops.whitted.compare_with_cycles(samples=16, output_folder=str(folder))
        assert str(raised.value).strip() == "Error: " + OUTCOMES[outcome]
    assert differences(before, snapshot(scene)) == {}
    np.testing.assert_array_equal(user_image_pixels(), mine)
    assert leftover_work_folders() == folders
    assert not scene.whitted.comparison.done and not folder.exists()


def test_without_flip_it_reports_psnr_and_a_difference_image(whitted, default_file, tmp_path, monkeypatch):
    scene = user_scene(default_file, tmp_path)
    monkeypatch.setitem(sys.modules, "flip_evaluator", None)       # import flip_evaluator raises ImportError
    folder = tmp_path / "comparison"
    assert bpy.ops.whitted.compare_with_cycles(samples=16, output_folder=str(folder)) == {"FINISHED"}
    comparison = scene.whitted.comparison
    assert not comparison.flip_available and comparison.flip == -1.0
    assert "flip-evaluator" in comparison.message and comparison.psnr > 10
    written = json.loads((folder / "comparison.json").read_text())
    assert set(written["images"]) == {"Whitted", "Cycles 16", "Difference"} and (folder / "difference.png").is_file()
    assert written["error_map"].startswith("|sRGB difference|")
    # the difference image is |sRGB(Cycles) - sRGB(Whitted)| x 4
    import engines
    import metrics
    expected = metrics.difference(engines.read_exr(folder / "cycles.exr"), engines.read_exr(folder / "whitted.exr"))
    image = bpy.data.images[written["images"]["Difference"]]
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    shown = pixels.reshape(HEIGHT, WIDTH, 4)[::-1, :, :3]
    assert np.abs(shown - expected).max() <= 0.5 / 255 + 1e-6


def test_summary_names_the_numbers(whitted):
    numbers = {"flip": 0.01234, "flip_available": True, "message": "", "psnr": 38.456, "brightness_ratio": 0.9987,
               "whitted_seconds": 1.25, "cycles_seconds": 20.5, "cycles_samples": 256, "image": "Whitted vs Cycles",
               "error_map": "FLIP", "folder": ""}
    summary = whitted.addon.compare.summary
    assert summary(numbers) == (
        "Whitted vs Cycles 256: FLIP 0.0123, PSNR 38.46 dB, brightness 0.999, Whitted 1.2 s, Cycles 20.5 s")
    numbers.update(whitted_seconds=31.0, whitted_compile_seconds=29.6, folder="/tmp/out")
    assert summary(numbers) == (
        "Whitted vs Cycles 256: FLIP 0.0123, PSNR 38.46 dB, brightness 0.999, Whitted 31.0 s (30 s of it compiling "
        "its kernels, once), Cycles 20.5 s; written to /tmp/out")
    numbers.update(flip_available=False, flip=-1.0, message="FLIP needs the flip-evaluator package, which does not "
                   "load here (No module named 'flip_evaluator')", error_map="|sRGB difference| x 4",
                   whitted_compile_seconds=0.0, folder="")
    assert summary(numbers) == (
        "Whitted vs Cycles 256: PSNR 38.46 dB, brightness 0.999, Whitted 31.0 s, Cycles 20.5 s; no FLIP: FLIP needs "
        "the flip-evaluator package, which does not load here (No module named 'flip_evaluator') (image "
        "'Whitted vs Cycles' shows |sRGB difference| x 4)")


def test_blender_b_python_expr(blender_subprocess, fresh_file, tmp_path):
    """The documented headless call: open a .blend, compare, read the numbers from the scene and the JSON file."""
    scene = parity_scene(tmp_path)
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    folder = tmp_path / "out"
    finished = blender_subprocess(f"""
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
print("RESULT", bpy.ops.whitted.compare_with_cycles(samples=16, output_folder="//out"))
print("FLIP", bpy.context.scene.whitted.comparison.flip)
""")
    assert "RESULT {'FINISHED'}" in finished.stdout, finished.stdout + finished.stderr
    written = json.loads((folder / "comparison.json").read_text())
    flip = [float(line.split()[1]) for line in finished.stdout.splitlines() if line.startswith("FLIP ")]
    assert flip == [pytest.approx(written["flip"], rel=1e-6)]
    assert written["scene"] == scene.name and written["folder"] == str(folder) and written["flip_available"]


def test_the_bundled_flip_evaluator_loads_and_measures_as_make_compare(whitted, user_resources):
    """The zip's own flip-evaluator wheel (installed in the extensions' site-packages), not this environment's copy:
    it loads with this Blender's numpy and gives the FLIP the environment's gives."""
    import subprocess

    import metrics
    site_packages = sorted(pathlib.Path(bpy.utils.user_resource("EXTENSIONS")).glob(
        ".local/lib/python*/site-packages"))
    assert len(site_packages) == 1 and (site_packages[0] / "flip_evaluator").is_dir(), site_packages
    rng = np.random.default_rng(7)
    reference = rng.random((24, 32, 3)).astype(np.float32)
    test = np.clip(reference + rng.normal(0, 0.05, reference.shape), 0, 1).astype(np.float32)
    code = f"""
import sys
sys.path.insert(0, {str(site_packages[0])!r})
import numpy as np, flip_evaluator
assert flip_evaluator.__file__.startswith({str(site_packages[0])!r}), flip_evaluator.__file__
rng = np.random.default_rng(7)
reference = rng.random((24, 32, 3)).astype(np.float32)
test = np.clip(reference + rng.normal(0, 0.05, reference.shape), 0, 1).astype(np.float32)
print(repr(flip_evaluator.evaluate(reference, test, "LDR")[1]))
"""
    finished = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert finished.returncode == 0, finished.stderr
    import flip_evaluator
    assert float(finished.stdout.strip()) == flip_evaluator.evaluate(reference, test, "LDR")[1]
    assert metrics.flip_problem() == ""


# -- the button's path: a modal operator over render jobs, driven here by hand ----------------------------------------
class _Timer:
    pass


class _Context:
    """What the modal operator asks of its context: a window manager with timers and windows, a workspace."""

    def __init__(self, scene):
        self.scene = scene
        self.window = object()
        self.window_manager = self
        self.windows = []                   # no Image Editor: the result is not shown, the slot not removed
        self.workspace = self
        self.status = []

    def event_timer_add(self, seconds, window=None):
        return _Timer()

    def event_timer_remove(self, timer):
        pass

    def modal_handler_add(self, operator):
        pass

    def status_text_set(self, text):
        self.status.append(text)


class _Event:
    def __init__(self, kind):
        self.type = kind


def _modal_operator(compare, samples=16):
    """An object with the operator's methods and options (a bpy Operator cannot be made from Python)."""
    operator_class = compare.WHITTED_OT_compare_with_cycles
    methods = {name: getattr(operator_class, name) for name in
               ("execute", "modal", "cancel", "_start_jobs", "_start_render", "_render_ended", "_begin", "_end")}
    fake = type("ModalCompare", (), dict(methods, report=lambda self, level, text: self.reports.append(
        (next(iter(level)), text))))()
    fake.samples, fake.seed, fake.output_folder, fake.use_jobs, fake.reports = samples, 0, "", True, []
    return fake


def _render_jobs(whitted, monkeypatch, cancel_cycles=False):
    """Render jobs that run at once: a blocking render (its render_init / render_complete handlers fire as in a
    job), or for Cycles, when cancel_cycles, a job that Esc stopped (the render_cancel handlers fire)."""
    compare = whitted.addon.compare

    def start():
        if cancel_cycles and bpy.context.scene.render.engine == "CYCLES":
            for handler in list(bpy.app.handlers.render_cancel):
                handler(bpy.context.scene)
            return {"RUNNING_MODAL"}
        assert compare.render_blocking() == {"FINISHED"}
        return {"RUNNING_MODAL"}
    monkeypatch.setattr(compare, "start_render_job", start)
    monkeypatch.setattr(compare, "render_job_running", lambda: False)
    monkeypatch.setattr(compare, "has_window", lambda: True)


def _user_render_pixels(tmp_path, name):
    path = tmp_path / f"{name}.png"
    bpy.data.images["Render Result"].save_render(str(path))
    image = bpy.data.images.load(str(path))
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    bpy.data.images.remove(image)
    return pixels


@pytest.mark.parametrize("outcome", ["finished", "esc_before_rendering", "esc_in_cycles"])
def test_the_modal_path_renders_as_jobs_and_leaves_the_scene_as_it_was(whitted, default_file, tmp_path,
                                                                       monkeypatch, outcome):
    compare = whitted.addon.compare
    scene = user_scene(default_file, tmp_path)
    _render_jobs(whitted, monkeypatch, cancel_cycles=outcome == "esc_in_cycles")
    user_render = _user_render_pixels(tmp_path, "before")
    slots = bpy.data.images["Render Result"].render_slots
    active_slot = slots.active_index
    before, folders = snapshot(scene), leftover_work_folders()
    context, operator = _Context(scene), _modal_operator(compare)
    assert operator.execute(context) == {"RUNNING_MODAL"}
    assert slots.active_index == len(slots) - 1, "the comparison renders into a slot of its own"
    # Blender sends events until the operator returns something other than PASS_THROUGH; a mouse move between
    events = ["ESC"] if outcome == "esc_before_rendering" else ["TIMER", "MOUSEMOVE", "TIMER", "TIMER", "TIMER"]
    results = []
    for kind in events:
        results.append(operator.modal(context, _Event(kind)))
        if results[-1] != {"PASS_THROUGH"}:
            break
    ending = {"finished": {"FINISHED"}, "esc_before_rendering": {"CANCELLED"}, "esc_in_cycles": {"CANCELLED"}}
    assert results[-1] == ending[outcome], (results, operator.reports)
    # Whitted's job, then Cycles' (started as Whitted's is collected), then the measuring
    assert len(results) == {"finished": 4, "esc_before_rendering": 1, "esc_in_cycles": 4}[outcome]
    after = snapshot(scene)
    if outcome == "finished":
        result = json.loads(scene.whitted.comparison.json)
        added = {result["image"], *result["images"].values()}
        assert sorted(set(after["bpy.data.images"]) - set(before["bpy.data.images"])) == sorted(added)
        after["bpy.data.images"] = before["bpy.data.images"]
        assert operator.reports[-1][0] == "INFO" and operator.reports[-1][1] == compare.summary(result)
        assert "rendering with Whitted (1 of 2)" in context.status[0] and context.status[-1] is None
    else:
        assert operator.reports[-1] == ("WARNING", "Compare with Cycles: cancelled; the scene is as it was")
    assert differences(before, after) == {}
    assert leftover_work_folders() == folders
    # the user's last render is in their slot, active again (removing ours needs an Image Editor: none here)
    assert slots.active_index == active_slot
    np.testing.assert_array_equal(_user_render_pixels(tmp_path, "after"), user_render)
    assert not any("_RenderSignals" in repr(handler) for handler in bpy.app.handlers.render_complete)


def _compare_report():
    """scripts/compare/report.py by its path (scripts/bench has a report module of the same name)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("compare_report", REPO / "scripts" / "compare" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_make_compares_report_races_cycles_64_and_says_whether_it_was_timed_in_the_same_run(tmp_path):
    """make compare renders Cycles 64 again beside Whitted (its speed drifts between days); the report counts
    the scenes where Whitted was faster, names the slower ones with their ratio, and says when a time was
    cached (--cached-low)."""
    report = _compare_report()
    settings = {"width": 8, "height": 8, "samples": 2048, "low_samples": 64, "reference_depth": 128, "whitted": {}}

    def result(name, whitted, low, cached=False):
        return {"name": name, "parity": True, "description": name, "flip_whitted": 0.01, "flip_low": 0.02,
                "psnr_whitted": 40.0, "psnr_low": 38.0, "brightness_ratio": 1.0, "seconds_whitted": whitted,
                "seconds_low": low, "low_cached": cached, "seconds_reference": 100.0, "reference_cached": True,
                "passed": True, "strip": f"{name}/strip.png"}

    parity = [result("quick", 2.0, 4.0), result("slow", 15.0, 10.0)]
    summary = report.speed_summary(parity, settings)
    assert summary == ("Whitted faster than Cycles 64 on 1 of 2 scenes (both timed in this run); "
                       "slower on slow 1.50 x"), summary
    parity[1]["low_cached"] = True
    assert "1 of the Cycles 64 times cached from an earlier run (--cached-low)" in report.speed_summary(parity, settings)
    report.write_markdown(tmp_path / "report.md", parity, [], settings, 30.0)
    report.write_html(tmp_path / "index.html", parity, [], settings, 30.0)
    for page in ("report.md", "index.html"):
        assert "Whitted faster than Cycles 64 on 1 of 2 scenes" in (tmp_path / page).read_text(), page
