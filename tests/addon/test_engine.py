"""The WHITTED engine inside Blender, through the installed extension zip (see conftest.py).

Renders are tiny (64 x 48, 1 x 1 samples) and read back from a multilayer EXR written by Blender,
so what is checked is what a user gets on disk.
"""
import pathlib
import textwrap
import types

import bpy
import numpy as np
import OpenEXR
import pytest

import blender_versions

WIDTH, HEIGHT = 64, 48


def tiny(scene, samples=1, tile_size=16):
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    scene.render.resolution_percentage = 100
    scene.whitted.samples = samples
    scene.whitted.tile_size = tile_size
    return scene


def read_exr(path):
    """{pass name: (h, w, c) float32, rows bottom-up as in Blender} from a multilayer EXR."""
    passes = {}
    exr = OpenEXR.File(str(path), separate_channels=True)
    for part in exr.parts:
        for name, channel in part.channels.items():
            _layer, pass_name, component = name.rsplit(".", 2)
            passes.setdefault(pass_name, {})[component] = channel.pixels[::-1]
    order = {"Combined": "RGBA", "Depth": "Z", "Normal": "XYZ"}
    return {name: np.stack([components[c] for c in order.get(name, sorted(components)) if c in components],
                           axis=-1).astype(np.float32)
            for name, components in passes.items()}


def render_passes(scene, tmp_path, name="render"):
    """Render the scene with bpy.ops.render.render(write_still=True) and read every pass back."""
    blender_versions.openexr_output(scene.render.image_settings, multilayer=True)
    path = pathlib.Path(tmp_path) / f"{name}.exr"
    scene.render.filepath = str(path)
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    assert path.is_file(), f"Blender did not write {path}"
    return read_exr(path)


def center_and_corner(image):
    h, w = image.shape[:2]
    return image[h // 2, w // 2], image[1, 1]


def test_engine_is_listed(whitted, fresh_file):
    assert "WHITTED" in {getattr(engine, "bl_idname", None) for engine in bpy.types.RenderEngine.__subclasses__()}
    assert fresh_file.render.engine == "WHITTED"
    engine = whitted.addon.engine.WhittedRenderEngine
    assert engine.bl_use_preview and not engine.bl_use_shading_nodes_custom


def test_default_cube_renders(default_file, tmp_path):
    combined = render_passes(tiny(default_file), tmp_path)["Combined"]
    assert combined.shape == (HEIGHT, WIDTH, 4)
    assert np.all(np.isfinite(combined))
    cube, world = center_and_corner(combined)
    # The grey cube lit by the default point light is far brighter than the dark grey world.
    assert abs(float(cube[:3].mean()) - float(world[:3].mean())) > 0.05, (cube, world)
    assert np.allclose(combined[..., 3], 1.0), "without film_transparent every pixel is opaque"
    assert combined[..., :3].std() > 0.01


def test_resolution_percentage(default_file, tmp_path):
    scene = tiny(default_file)
    scene.render.resolution_percentage = 50
    combined = render_passes(scene, tmp_path)["Combined"]
    assert combined.shape == (HEIGHT // 2, WIDTH // 2, 4)


def test_film_transparent_gives_alpha_zero_on_the_world(default_file, tmp_path):
    scene = tiny(default_file)
    scene.render.film_transparent = True
    combined = render_passes(scene, tmp_path)["Combined"]
    cube, world = center_and_corner(combined)
    assert world[3] == pytest.approx(0.0, abs=1e-6)
    assert cube[3] == pytest.approx(1.0, abs=1e-6)


def test_border_render_gives_the_right_region(default_file, tmp_path):
    # The tracer seeds each tile's samples from its full-frame position: with 8 px tiles the border's
    # tiles (starting at x 16, y 24) line up with the full frame's, so the pixels must agree exactly.
    scene = tiny(default_file, tile_size=8)
    full = render_passes(scene, tmp_path, "full")["Combined"]
    render = scene.render
    render.use_border = True
    render.border_min_x, render.border_max_x = 0.25, 0.75
    render.border_min_y, render.border_max_y = 0.5, 1.0
    x0, x1, y0, y1 = WIDTH // 4, 3 * WIDTH // 4, HEIGHT // 2, HEIGHT

    render.use_crop_to_border = True
    cropped = render_passes(scene, tmp_path, "cropped")["Combined"]
    assert cropped.shape == (y1 - y0, x1 - x0, 4)
    np.testing.assert_allclose(cropped, full[y0:y1, x0:x1], atol=1e-5)

    render.use_crop_to_border = False
    uncropped = render_passes(scene, tmp_path, "uncropped")["Combined"]
    assert uncropped.shape == full.shape
    np.testing.assert_allclose(uncropped[y0:y1, x0:x1], full[y0:y1, x0:x1], atol=1e-5)
    outside = np.ones((HEIGHT, WIDTH), bool)
    outside[y0:y1, x0:x1] = False
    assert np.all(uncropped[outside] == 0), "pixels outside the border are left empty"


def test_border_fractions_round_as_blender_does(default_file, tmp_path):
    # Blender multiplies the float32 fractions in float32: 0.7 x 40 is exactly 28 there, 27.99999952 in
    # doubles. Truncating the double left an empty column and row at the crop's edge.
    scene = tiny(default_file, tile_size=8)
    scene.render.resolution_x, scene.render.resolution_y = 40, 30
    render = scene.render
    render.use_border, render.use_crop_to_border = True, True
    render.border_min_x, render.border_max_x = 0.1, 0.7
    render.border_min_y, render.border_max_y = 0.1, 0.7
    cropped = render_passes(scene, tmp_path, "cropped")["Combined"]
    assert cropped.shape == (21 - 3, 28 - 4, 4)
    assert cropped[..., 3].min() > 0.99, "every pixel of the crop is rendered"


def test_depth_and_normal_passes_when_enabled(default_file, tmp_path):
    scene = tiny(default_file)
    view_layer = scene.view_layers[0]
    view_layer.use_pass_z = True
    view_layer.use_pass_normal = True
    passes = render_passes(scene, tmp_path)
    assert {"Combined", "Depth", "Normal"} <= set(passes)
    depth, normal = passes["Depth"][..., 0], passes["Normal"]
    assert depth.shape == (HEIGHT, WIDTH) and normal.shape == (HEIGHT, WIDTH, 3)
    cube_depth, world_depth = center_and_corner(depth)
    # The default camera is 11.2 m from the cube's centre; the nearest faces are 1-2 m closer.
    assert 8.0 < cube_depth < 11.2, cube_depth
    assert world_depth > cube_depth
    cube_normal, _ = center_and_corner(normal)
    assert np.linalg.norm(cube_normal) == pytest.approx(1.0, abs=1e-3)


def test_passes_absent_by_default(default_file, tmp_path):
    passes = render_passes(tiny(default_file), tmp_path)
    assert set(passes) == {"Combined"}


def test_cancel_stops_the_render(whitted, default_file, tmp_path, monkeypatch):
    scene = tiny(default_file, tile_size=8)     # 8 x 6 = 48 tiles
    engine = whitted.addon.engine.WhittedRenderEngine
    polls, tiles, results = [], [], []
    # Esc is pressed right after the export: the first poll says no, every later one yes.
    monkeypatch.setattr(engine, "cancel_requested", lambda self: polls.append(1) or len(polls) > 1)
    real_render = whitted.tracer.render

    def counting_render(*args, on_tile=None, **kwargs):
        def counting_on_tile(x, y, tile):
            tiles.append((x, y))
            on_tile(x, y, tile)
        results.append(real_render(*args, on_tile=counting_on_tile, **kwargs))
        return results[-1]

    monkeypatch.setattr(whitted.tracer, "render", counting_render)
    render_passes(scene, tmp_path)
    assert len(results) == 1 and results[0].cancelled
    assert len(tiles) < 48, f"{len(tiles)} of 48 tiles rendered after the cancel"


def test_exception_in_tracer_is_reported_and_blender_goes_on(whitted, default_file, tmp_path, monkeypatch):
    scene = tiny(default_file)

    def broken_render(*args, **kwargs):
        raise ZeroDivisionError("simulated tracer bug")

    monkeypatch.setattr(whitted.tracer, "render", broken_render)
    # An ERROR report makes bpy.ops raise; in the UI it is shown in the status bar and the image header.
    with pytest.raises(RuntimeError, match="simulated tracer bug"):
        bpy.ops.render.render()
    monkeypatch.undo()
    combined = render_passes(scene, tmp_path)["Combined"]
    assert combined[..., :3].std() > 0.01, "the next render works"


def test_export_error_is_reported_naming_the_problem(default_file):
    bpy.data.objects.remove(bpy.data.objects["Camera"])
    with pytest.raises(RuntimeError, match="(?i)camera"):
        bpy.ops.render.render()


def test_blend_renders_in_a_fresh_process(default_file, tmp_path, blender_subprocess):
    scene = tiny(default_file)
    scene.render.image_settings.file_format = "PNG"
    scene.frame_start = scene.frame_end = 1
    blend = tmp_path / "whitted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    # A process that only shares the user folder: a still, then what `blender -b whitted.blend
    # -o //frame_#### -f 1` does (an animation render of frame 1 with # replaced by the frame number).
    code = textwrap.dedent(f"""
        import bpy
        bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
        scene = bpy.context.scene
        assert scene.render.engine == "WHITTED", scene.render.engine
        scene.render.filepath = "//still"
        bpy.ops.render.render(write_still=True)
        scene.render.filepath = "//frame_####"
        bpy.ops.render.render(animation=True)
        print("RENDERED")
    """)
    finished = blender_subprocess(code)
    log = finished.stdout + finished.stderr
    assert finished.returncode == 0 and "RENDERED" in finished.stdout, log
    import imageio.v3 as iio
    for name in ("still.png", "frame_0001.png"):
        written = tmp_path / name
        assert written.is_file(), f"{name} not written:\n{log}"
        pixels = iio.imread(written)
        assert pixels.shape[:2] == (HEIGHT, WIDTH) and pixels.std() > 1, name


def test_settings_from_scene(whitted, fresh_file):
    scene, view_layer = fresh_file, fresh_file.view_layers[0]
    scene.whitted.samples, scene.whitted.max_depth, scene.whitted.fresnel = 3, 4, "SCHLICK"
    scene.whitted.shadows, scene.whitted.min_contribution, scene.whitted.filter_width = False, 0.01, 2.0
    assert scene.whitted.roulette == pytest.approx(whitted.tracer.Settings().roulette)
    scene.whitted.roulette = 0.05
    scene.whitted.threads, scene.whitted.tile_size = 2, 32
    scene.whitted.light_samples, scene.whitted.env_samples, scene.whitted.glossy_samples = 4, 0, 5
    scene.whitted.adaptive_threshold, scene.whitted.adaptive_samples = 0.05, 6
    view_layer.use_pass_z, view_layer.use_pass_normal = True, False
    scene.render.film_transparent = True
    scene.render.use_border = True
    scene.render.border_min_x, scene.render.border_min_y = 0.1, 0.2
    scene.render.border_max_x, scene.render.border_max_y = 0.6, 0.7
    settings = whitted.addon.properties.settings_from_scene(scene, view_layer)
    assert isinstance(settings, whitted.tracer.Settings)
    assert (settings.samples, settings.max_depth, settings.fresnel, settings.shadows) == (3, 4, "SCHLICK", False)
    assert settings.min_contribution == pytest.approx(0.01) and settings.filter_width == pytest.approx(2.0)
    assert settings.roulette == pytest.approx(0.05)
    assert (settings.threads, settings.tile_size) == (2, 32)
    assert (settings.light_samples, settings.env_samples, settings.glossy_samples) == (4, 0, 5)
    assert settings.adaptive_threshold == pytest.approx(0.05) and settings.adaptive_samples == 6
    assert settings.depth_pass and not settings.normal_pass and settings.film_transparent
    assert settings.border == pytest.approx((0.1, 0.2, 0.6, 0.7))
    scene.render.use_border = False
    assert whitted.addon.properties.settings_from_scene(scene, view_layer).border == (0.0, 0.0, 1.0, 1.0)


def test_defaults_match_the_tracer_and_every_setting_has_a_tooltip(whitted, fresh_file):
    properties = whitted.addon.properties
    defaults = whitted.tracer.Settings()
    for group in (properties.WhittedRenderSettings, properties.WhittedMaterialSettings):
        for prop in group.bl_rna.properties:
            if prop.identifier in ("rna_type", "name"):
                continue
            assert prop.description.strip(), f"{group.__name__}.{prop.identifier} has no tooltip"
            if hasattr(defaults, prop.identifier):
                assert prop.default == pytest.approx(getattr(defaults, prop.identifier)) or \
                    prop.default == getattr(defaults, prop.identifier), prop.identifier
    material = bpy.data.materials.new("Glass")
    assert material.whitted.abbe_number == 0.0


def test_standard_panels_are_shown_for_whitted(whitted):
    for name in ("EEVEE_MATERIAL_PT_surface", "EEVEE_MATERIAL_PT_context_material", "EEVEE_WORLD_PT_surface",
                 "DATA_PT_light", "DATA_PT_spot", "DATA_PT_camera", "DATA_PT_lens", "RENDER_PT_format",
                 "MATERIAL_PT_preview", "WORLD_PT_context_world", "DATA_PT_camera_dof",
                 "DATA_PT_camera_dof_aperture"):
        assert "WHITTED" in getattr(bpy.types, name).COMPAT_ENGINES, name
    for name in ("WHITTED_RENDER_PT_settings", "WHITTED_MATERIAL_PT_settings", "WHITTED_WORLD_PT_settings",
                 "WHITTED_WORLD_PT_ray_visibility"):
        assert getattr(bpy.types, name).COMPAT_ENGINES == {"WHITTED"}


def test_world_settings_panel_shows_the_cycles_map_settings_whitted_reads(whitted, fresh_file):
    """World > Settings under Whitted: Cycles' Sampling Method, and its Map Resolution, active when Manual; World >
    Ray Visibility: Camera, Diffuse, Glossy, Transmission."""
    class Layout:
        def __init__(self):
            self.__dict__.update(props=[], active=[], labels=[])

        def label(self, text=""):
            self.labels.append(text)

        def column(self):
            return self

        def row(self):
            return self

        def prop(self, data, name, **kwargs):
            self.props.append((data, name))

        def __setattr__(self, name, value):
            if name == "active":
                self.__dict__["active"].append(value)
            else:
                self.__dict__[name] = value

    def draw(panel_class, world):
        """The layout panel_class draws for world (a stand-in for the panel: there is no window)."""
        layout = Layout()
        members = {name: getattr(panel_class, name) for name in ("source", "missing", "draw_settings")}
        panel = type("Panel", (), dict(members, layout=layout, split_layout=lambda self: self.layout))()
        panel_class.draw(panel, types.SimpleNamespace(world=world))
        return layout

    world = bpy.data.worlds.new("World")
    fresh_file.world = world
    for method, active in (("AUTOMATIC", False), ("MANUAL", True)):
        world.cycles.sampling_method = method
        layout = draw(bpy.types.WHITTED_WORLD_PT_settings, world)
        assert layout.props == [(world.cycles, "sampling_method"), (world.cycles, "sample_map_resolution")]
        assert layout.active == [active]
    layout = draw(bpy.types.WHITTED_WORLD_PT_ray_visibility, world)
    assert layout.props == [(world.cycles_visibility, name) for name in ("camera", "diffuse", "glossy", "transmission")]
    # without the Cycles add-on (no world.cycles): what Whitted does instead
    layout = draw(bpy.types.WHITTED_WORLD_PT_settings, types.SimpleNamespace())
    assert layout.props == [] and layout.labels == ["Importance map: a cell per texel (enable Cycles to set it)"]


def test_export_operator_writes_the_scene_the_engine_renders(whitted, default_file, tmp_path):
    scene = tiny(default_file)
    scene.whitted.max_depth = 3
    path = tmp_path / "scene.npz"
    assert bpy.ops.whitted.export_scene(filepath=str(path)) == {"FINISHED"}
    exported = whitted.tracer.Scene.load(str(path))
    assert exported.settings.max_depth == 3 and exported.settings.samples == 1
    assert exported.mesh.triangle_count == 12
    assert (exported.camera.width, exported.camera.height) == (WIDTH, HEIGHT)


def test_cycles_and_whitted_render_in_one_process(default_file, tmp_path):
    # embreex carries its own Embree; Cycles has its own: both must work side by side.
    scene = tiny(default_file)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.device = "CPU"
    cycles = render_passes(scene, tmp_path, "cycles")["Combined"]
    scene.render.engine = "WHITTED"
    whitted = render_passes(scene, tmp_path, "whitted")["Combined"]
    for image in (cycles, whitted):
        assert np.all(np.isfinite(image)) and image[..., :3].std() > 0.01


def test_disable_removes_and_enable_restores_everything(whitted, fresh_file):
    import addon_utils
    module = whitted.__name__
    addon_utils.disable(module, default_set=True)
    try:
        with pytest.raises(TypeError):      # the engine enum no longer offers WHITTED
            fresh_file.render.engine = "WHITTED"
        assert "WHITTED" not in bpy.types.DATA_PT_light.COMPAT_ENGINES
        assert not hasattr(bpy.types.Scene, "whitted") and not hasattr(bpy.types.Material, "whitted")
    finally:
        addon_utils.enable(module, default_set=True)
    assert "WHITTED" in bpy.types.DATA_PT_light.COMPAT_ENGINES
    fresh_file.render.engine = "WHITTED"


def test_bundled_embreex_wheel_is_installed_and_renders(tmp_path, blender_subprocess, user_resources):
    # The development .venv has its own embreex; Blender does not. Put the extension's site-packages
    # (where Blender unpacked the bundled wheel) first so the render uses the bundled copy.
    code = textwrap.dedent(f"""
        import sys
        import bpy
        bundled = [path for path in sys.path if path.startswith({str(user_resources)!r})
                   and path.endswith("site-packages")]
        assert bundled, sys.path
        sys.path.remove(bundled[0])
        sys.path.insert(0, bundled[0])
        assert "embreex" not in sys.modules
        bpy.ops.wm.read_homefile()
        scene = bpy.context.scene
        scene.render.engine = "WHITTED"
        scene.render.resolution_x, scene.render.resolution_y = {WIDTH}, {HEIGHT}
        scene.whitted.samples = 1
        scene.render.filepath = {str(tmp_path / "bundled.png")!r}
        bpy.ops.render.render(write_still=True)
        print("EMBREEX", sys.modules["embreex"].__file__)
    """)
    finished = blender_subprocess(code)
    log = finished.stdout + finished.stderr
    assert finished.returncode == 0 and "EMBREEX" in finished.stdout, log
    embreex_file = finished.stdout.split("EMBREEX", 1)[1].split()[0]
    assert embreex_file.startswith(str(user_resources)), embreex_file
    assert (tmp_path / "bundled.png").is_file(), log


def test_every_view_layer_is_rendered(default_file, tmp_path):
    scene = tiny(default_file)
    scene.view_layers.new("Second")
    render_passes(scene, tmp_path)
    layers = {}
    for part in OpenEXR.File(str(tmp_path / "render.exr"), separate_channels=True).parts:
        for name, channel in part.channels.items():
            layer, pass_name, component = name.rsplit(".", 2)
            if pass_name == "Combined" and component == "R":
                layers[layer] = channel.pixels
    assert set(layers) == {"ViewLayer", "Second"}
    assert layers["Second"].std() > 0.01
    np.testing.assert_array_equal(layers["Second"], layers["ViewLayer"])


def test_exported_scene_renders_the_same_pixels_outside_blender(whitted, default_file, tmp_path):
    import subprocess
    import sys
    scene = tiny(default_file, samples=2)
    in_blender = render_passes(scene, tmp_path)["Combined"]
    exported = tmp_path / "scene.npz"
    assert bpy.ops.whitted.export_scene(filepath=str(exported)) == {"FINISHED"}
    # `python -m tracer` run from the installed extension's folder: the tracer needs no Blender.
    output = tmp_path / "outside.exr"
    finished = subprocess.run([sys.executable, "-m", "tracer", "render", str(exported), "-o", str(output), "--quiet"],
                              cwd=pathlib.Path(whitted.__file__).parent, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stdout + finished.stderr
    outside = OpenEXR.File(str(output)).parts[0].channels["RGBA"].pixels[::-1]
    np.testing.assert_array_equal(outside, in_blender)


def test_a_render_without_the_kernels_ready_compiles_them_and_says_so(whitted, default_file, tmp_path, capfd):
    # The installed tracer's kernels are compiled once (tracer.warm_up) and cached beside it (the Linux zip
    # ships them: test_packaging): with the marker that says so removed, as on a machine the shipped ones do
    # not serve, the next render compiles (here: loads from the cache), tells the console and the stats, and
    # leaves the marker; the render after it compiles nothing.
    from bl_ext.user_default.whitted.addon import engine
    tracer = whitted.tracer
    scene = tiny(default_file)
    render_passes(scene, tmp_path, "first")
    assert tracer.kernels_ready()
    folder = pathlib.Path(tracer.jit.cache_folders()[0])
    assert folder.is_relative_to(pathlib.Path(tracer.__file__).parent), "cached in the installed extension"
    for marker in folder.glob("ready-*"):
        marker.unlink()
    assert not tracer.kernels_ready()
    # A session's first render writes the bytecode of the modules it imported (numba's, the extension's), which
    # Python does not where it is told not to (PYTHONDONTWRITEBYTECODE): removed here, written again by the
    # next render once this session counts as new.
    import importlib.util
    import numba
    import numba.core.dispatcher
    from bl_ext.user_default.whitted.addon import dependencies
    modules = (numba, numba.core.dispatcher, engine, tracer.shading)
    for module in modules:
        pathlib.Path(importlib.util.cache_from_source(module.__file__)).unlink(missing_ok=True)
    dependencies._bytecode_checked = False
    capfd.readouterr()
    render_passes(scene, tmp_path, "again")
    assert engine.last_render_stats["compile_seconds"] > 0 and tracer.kernels_ready()
    assert "compiled its kernels" in capfd.readouterr().out
    for module in modules:
        cached = pathlib.Path(importlib.util.cache_from_source(module.__file__))
        assert cached.is_file() and cached.stat().st_mtime >= pathlib.Path(module.__file__).stat().st_mtime, cached
    render_passes(scene, tmp_path, "warm")
    assert engine.last_render_stats["compile_seconds"] == 0
