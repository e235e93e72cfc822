"""The Rendered viewport and Persistent Data, without a window (issue 18).

There is no screen in background mode, so a 3D view's region and region_data are stood in for: the camera
view's window matrix is the scene camera's own projection (Object.calc_matrix_camera), scaled and shifted for
zoom and offset. The update rules are checked on the depsgraph Blender hands its depsgraph_update_post
handlers after real edits. Drawing needs gpu.init() (blender_versions.HEADLESS_GPU). Timings are printed
(pytest -s shows them), never asserted: speed is measured in benchmarks (scripts/bench_viewport.py).
"""
import pathlib
import time

import bpy
import numpy as np
import pytest

import blender_versions

WIDTH, HEIGHT = 64, 48
ARTIFACTS = pathlib.Path(__file__).resolve().parents[2] / "out" / "test-artifacts"


@pytest.fixture(autouse=True)
def modules(whitted):
    """The add-on's modules these tests reach as whitted.addon.viewport, ... (the add-on imports them lazily)."""
    import importlib
    for name in ("addon.export", "addon.sync", "addon.viewport", "tracer.session", "tracer.imageio"):
        importlib.import_module(f"{whitted.__name__}.{name}")


@pytest.fixture
def save_images(request, whitted):
    """save_images(name=array, ...): bottom-up RGBA float images as PNGs in out/test-artifacts, to open."""
    def save(**images):
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        for name, image in images.items():
            image = np.nan_to_num(np.asarray(image, np.float32))
            if image.shape[2] == 3:
                image = np.concatenate([image, np.ones(image.shape[:2] + (1,), np.float32)], axis=2)
            whitted.tracer.imageio.write_image(str(ARTIFACTS / f"{request.node.name}-{name}.png"), image)
    return save


def viewport_settings(scene):
    """Deterministic enough to compare two renders pixel by pixel: a hard point light, the classic ambient
    term, camera rays at the pixel centres (a filter of 0.01 px)."""
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    scene.render.resolution_percentage = 100
    scene.whitted.samples = 1
    scene.whitted.env_samples = 0
    scene.whitted.light_samples = 1
    scene.whitted.adaptive_threshold = 0.0
    scene.whitted.filter_width = 0.01
    scene.whitted.threads = 2
    bpy.data.objects["Light"].data.shadow_soft_size = 0.0
    return scene


def camera_view(camera_object, depsgraph, width, height, zoom=1.0, offset=(0.0, 0.0)):
    """(window matrix, view matrix) of a 3D view looking through camera_object with the camera frame
    `zoom` times the region's size, its centre `offset` (NDC units) off the region's centre."""
    projection = np.array(camera_object.calc_matrix_camera(depsgraph, x=width, y=height))
    view_in_ndc = np.eye(4)
    view_in_ndc[0, 0] = view_in_ndc[1, 1] = zoom
    view_in_ndc[0, 3], view_in_ndc[1, 3] = offset
    view = np.array(camera_object.matrix_world.normalized().inverted())
    return view_in_ndc @ projection, view


def render_with(whitted, scene, camera, settings=None):
    tracer = whitted.tracer
    scene.camera = camera
    return tracer.render(scene, settings or scene.settings).combined


def exported(whitted, depsgraph):
    scene = whitted.addon.export.export_scene(depsgraph, lambda level, message: None)
    scene.settings = whitted.addon.properties.settings_from_scene(depsgraph.scene, depsgraph.view_layer)
    return scene


@pytest.mark.parametrize("case", ["perspective", "shift_and_vertical_fit", "orthographic", "depth_of_field"])
def test_the_camera_view_renders_what_f12_renders(whitted, default_file, case, save_images):
    scene = viewport_settings(default_file)
    camera_object = bpy.data.objects["Camera"]
    camera = camera_object.data
    if case == "shift_and_vertical_fit":
        camera.shift_x, camera.shift_y, camera.sensor_fit = 0.1, -0.05, "VERTICAL"
    elif case == "orthographic":
        camera.type, camera.ortho_scale = "ORTHO", 6.0
    elif case == "depth_of_field":
        camera.dof.use_dof, camera.dof.aperture_fstop, camera.dof.focus_distance = True, 0.5, 7.0
    depsgraph = bpy.context.evaluated_depsgraph_get()
    viewport = whitted.addon.viewport
    f12_scene = exported(whitted, depsgraph)
    window, view = camera_view(camera_object.evaluated_get(depsgraph), depsgraph, WIDTH, HEIGHT)
    view_camera = viewport.view_camera(window, view, WIDTH, HEIGHT, f12_scene.camera.aperture_radius,
                                       f12_scene.camera.focus_distance)
    # the same primary rays through the same film points
    px, py = np.meshgrid(np.linspace(0, WIDTH, 5), np.linspace(0, HEIGHT, 4))
    f12_rays = whitted.tracer.camera.primary_rays(f12_scene.camera, px.ravel(), py.ravel())
    view_rays = whitted.tracer.camera.primary_rays(view_camera, px.ravel(), py.ravel())
    np.testing.assert_allclose(view_rays[1], f12_rays[1], atol=1e-6)
    np.testing.assert_allclose(view_rays[0], f12_rays[0], atol=1e-5)
    # and the same image (depth of field: the same lens samples, as keys are per pixel)
    f12 = render_with(whitted, f12_scene, f12_scene.camera)
    seen = render_with(whitted, f12_scene, view_camera)
    save_images(f12=f12, view=seen, difference=np.abs(f12 - seen) * 10)
    np.testing.assert_allclose(seen, f12, atol=2e-3)


def test_zoom_and_offset_of_the_camera_view_show_the_f12_frame_where_the_view_draws_it(whitted, default_file,
                                                                                        save_images):
    scene = viewport_settings(default_file)
    camera_object = bpy.data.objects["Camera"]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    f12_scene = exported(whitted, depsgraph)
    # a view twice the frame's size, the frame half of it and its centre a quarter of the view right of centre
    width, height = 2 * WIDTH, 2 * HEIGHT
    window, view = camera_view(camera_object.evaluated_get(depsgraph), depsgraph, width, height, zoom=0.5,
                               offset=(0.25, 0.0))
    view_camera = whitted.addon.viewport.view_camera(window, view, width, height)
    f12 = render_with(whitted, f12_scene, f12_scene.camera)
    frame = whitted.addon.viewport.camera_frame(
        window @ view, [tuple(camera_object.matrix_world @ corner) for corner in camera_object.data.view_frame(
            scene=scene)], width, height)
    np.testing.assert_allclose(frame, (WIDTH * 0.75, HEIGHT * 0.5, WIDTH * 1.75, HEIGHT * 1.5), atol=1e-3)
    seen = render_with(whitted, f12_scene, view_camera)
    x0, y0 = int(WIDTH * 0.75), int(HEIGHT * 0.5)
    crop = seen[y0:y0 + HEIGHT, x0:x0 + WIDTH]
    save_images(f12=f12, view=seen, crop=crop)
    # filter width 0.01: pixel centres, so the crop is F12's image up to round-off at edges
    assert np.mean(np.abs(crop - f12).max(axis=2) > 1e-2) < 0.01


def test_a_perspective_and_an_orthographic_view_look_where_the_view_matrix_says(whitted):
    viewport = whitted.addon.viewport
    view = np.eye(4)
    view[:3, 3] = (0, 0, -10)       # the view 10 m up the z axis looking down -Z
    # Blender's perspective: lens 50 mm on a 72 mm sensor in a 200 x 100 view, clip 0.01 .. 1000
    near, far, half_width = 0.01, 1000.0, 0.72
    perspective = np.array([[1 / half_width, 0, 0, 0], [0, 2 / half_width, 0, 0],
                            [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]])
    camera = viewport.view_camera(perspective, view, 200, 100)
    origin, direction, _, _ = whitted.tracer.camera.primary_rays(camera, [200.0, 100.0], [50.0, 100.0])
    np.testing.assert_allclose(direction[0], np.array([half_width, 0, -1]) / np.hypot(half_width, 1), atol=1e-9)
    np.testing.assert_allclose(direction[1], np.array([0, half_width / 2, -1]) / np.hypot(half_width / 2, 1),
                               atol=1e-9)
    assert camera.clip_start == pytest.approx(near) and camera.clip_end == pytest.approx(far)
    # orthographic, 8 m across, clipping from 5 m behind the view to 50 m in front (Blender's ortho views)
    near, far = -5.0, 50.0
    orthographic = np.array([[2 / 8, 0, 0, 0], [0, 4 / 8, 0, 0], [0, 0, -2 / (far - near), -(far + near) / (far - near)],
                             [0, 0, 0, 1]])
    camera = viewport.view_camera(orthographic, view, 200, 100)
    origin, direction, _, _ = whitted.tracer.camera.primary_rays(camera, [200.0, 0.0], [100.0, 50.0])
    np.testing.assert_allclose(direction, [[0, 0, -1], [0, 0, -1]], atol=1e-12)
    np.testing.assert_allclose(origin, [[4, 2, 15], [-4, 0, 15]], atol=1e-9)


@pytest.mark.parametrize("orthographic", [False, True])
def test_a_coarse_pixel_sees_what_the_view_pixels_under_it_see(whitted, orthographic):
    viewport = whitted.addon.viewport
    view = np.eye(4)
    if orthographic:
        projection = np.array([[0.25, 0, 0, 0.1], [0, 0.4, 0, -0.05], [0, 0, -0.04, -1.0], [0, 0, 0, 1]])
    else:
        projection = np.array([[1.4, 0, 0.2, 0], [0, 2.24, -0.1, 0], [0, 0, -1.0002, -0.2], [0, 0, -1, 0]])
    camera = viewport.view_camera(projection, view, 203, 127)     # not multiples of the divisor
    coarse = viewport.coarse_camera(camera, 8)
    assert (coarse.width, coarse.height) == (26, 16)
    i, j = np.meshgrid(np.arange(26) + 0.5, np.arange(16) + 0.5)
    rays = whitted.tracer.camera.primary_rays(coarse, i.ravel(), j.ravel())
    expected = whitted.tracer.camera.primary_rays(camera, 8 * i.ravel(), 8 * j.ravel())
    np.testing.assert_allclose(rays[1], expected[1], atol=1e-9)
    np.testing.assert_allclose(rays[0], expected[0], atol=1e-9)


def test_the_border_of_the_camera_view_is_the_render_border_of_the_frame(whitted):
    viewport = whitted.addon.viewport
    assert viewport.border_pixels((0.25, 0.5, 0.75, 1.0), (10.0, 20.0, 110.0, 70.0), 200, 100) == (35, 45, 85, 70)
    assert viewport.border_pixels((0.0, 0.0, 1.0, 1.0), (-50.0, -10.0, 250.0, 90.0), 200, 100) == (0, 0, 200, 90)
    assert viewport.border_pixels((0.9, 0.9, 1.0, 1.0), (300.0, 0.0, 400.0, 10.0), 200, 100) is None


def test_half_float_textures_get_values_they_can_hold(whitted):
    image = np.array([[[np.nan, 1.0, 7e4, 1.0], [-np.inf, 0.5, np.inf, 0.0]]], np.float32)
    pixels = whitted.addon.viewport.texture_pixels(image).reshape(1, 2, 4)
    np.testing.assert_array_equal(pixels, [[[0, 1, 65504, 1], [-65504, 0.5, 65504, 0]]])
    assert np.all(np.isfinite(pixels.astype(np.float16)))


# -- the update rules -----------------------------------------------------------------------------------

class Updates:
    """SceneSync fed by Blender's depsgraph_update_post handler: each edit() returns the Changes it gave."""

    def __init__(self, whitted, scene):
        self.sync = whitted.addon.sync.SceneSync(lambda level, message: None)
        self.changes = None
        self.scene, self.objects = self.sync.full(bpy.context.evaluated_depsgraph_get())
        bpy.app.handlers.depsgraph_update_post.append(self.handler)

    def handler(self, scene, depsgraph):
        found = self.sync.update(depsgraph)
        self.changes = (self.changes or []) + (found if found is not None else ["full"])

    def edit(self, action):
        self.changes = None
        before = dict(self.sync.counts)
        action()
        bpy.context.view_layer.update()
        counts = {key: value - before[key] for key, value in self.sync.counts.items() if value != before[key]}
        return [getattr(change, "kind", change) for change in self.changes or []], counts

    def close(self):
        bpy.app.handlers.depsgraph_update_post.remove(self.handler)


@pytest.fixture
def updates(whitted, default_file):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(2, 0, 0))
    watcher = Updates(whitted, default_file)
    yield watcher
    watcher.close()


def test_a_transform_replaces_instances_without_reading_meshes(updates):
    cube = bpy.data.objects["Cube"]
    kinds, counts = updates.edit(lambda: setattr(cube, "location", (0.5, 0, 0.2)))
    assert kinds == ["move"] and counts == {"moves": 1}


def test_a_material_edit_rebuilds_the_material_table_only(updates):
    material = bpy.data.objects["Cube"].active_material
    node = material.node_tree.nodes["Principled BSDF"]
    kinds, counts = updates.edit(lambda: setattr(node.inputs["Roughness"], "default_value", 0.1))
    assert kinds == ["materials"] and counts == {"material_tables": 1}


def test_a_geometry_edit_rereads_that_mesh_only(updates):
    cube = bpy.data.objects["Cube"]

    def reshape():
        cube.data.vertices[0].co.x += 0.3
        cube.data.update()

    kinds, counts = updates.edit(reshape)
    assert kinds == ["mesh", "materials"]
    assert counts == {"mesh_reads": 1, "merges": 1, "material_tables": 1}


def test_a_light_or_world_edit_reexports_those_only(updates):
    light = bpy.data.objects["Light"]
    assert updates.edit(lambda: setattr(light.data, "energy", 50.0)) == (["lights"], {"light_exports": 1})
    assert updates.edit(lambda: setattr(light, "location", (1, 2, 3))) == (["lights"], {"light_exports": 1})
    world = bpy.context.scene.world
    background = world.node_tree.nodes["Background"]
    kinds, counts = updates.edit(lambda: setattr(background.inputs["Strength"], "default_value", 2.0))
    assert kinds == ["world"] and counts == {"world_exports": 1}


def test_hiding_an_object_merges_without_reading_any_mesh(updates):
    sphere = bpy.data.objects["Sphere"]
    # the viewport's depsgraph: hidden in the viewport (F12's would take hide_render)
    kinds, counts = updates.edit(lambda: setattr(sphere, "hide_viewport", True))
    assert "mesh" in kinds and "mesh_reads" not in counts
    assert updates.sync.placed and all(placed.name != "Sphere" for placed in updates.sync.placed)


def test_changes_applied_to_a_session_render_what_a_fresh_export_does(whitted, updates):
    session = whitted.tracer.session.Session(updates.scene, updates.objects)
    scene = viewport_settings(bpy.context.scene)
    settings = whitted.addon.properties.settings_from_scene(scene, bpy.context.view_layer)
    session.render(settings)
    cube = bpy.data.objects["Cube"]

    def edit():
        cube.active_material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.1, 0.6, 0.1, 1)
        cube.rotation_euler = (0.3, 0.2, 0.5)
        cube.location = (-0.5, 0.3, 0.0)

    updates.edit(edit)
    whitted.addon.sync.apply_changes(session, [c for c in updates.changes if c != "full"])
    camera = whitted.addon.export.export_camera(bpy.context.evaluated_depsgraph_get())
    kept = session.render(settings, camera=camera).combined
    fresh_scene = exported(whitted, bpy.context.evaluated_depsgraph_get())
    fresh = whitted.tracer.render(fresh_scene, settings).combined
    assert session.counts["bvh_builds"] == 1
    assert np.mean(np.abs(kept - fresh).max(axis=2) > 1e-2) < 0.01


# -- the worker ----------------------------------------------------------------------------------------

def wait_until(condition, timeout=120.0):
    deadline = time.perf_counter() + timeout
    while not condition():
        assert time.perf_counter() < deadline, "the viewport worker did not get there in time"
        time.sleep(0.005)


def a_view(whitted, scene, samples=2, width=WIDTH, height=HEIGHT):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    camera_object = bpy.data.objects["Camera"].evaluated_get(depsgraph)
    window, view = camera_view(camera_object, depsgraph, width, height)
    viewport = whitted.addon.viewport
    settings = whitted.addon.properties.settings_from_scene(scene, bpy.context.view_layer)
    return viewport.View(viewport.view_camera(window, view, width, height), (0, 0, width, height), settings,
                         samples)


def test_the_worker_refines_coarse_then_sample_by_sample_then_stops(whitted, default_file):
    scene = viewport_settings(default_file)
    scene.whitted.env_samples = 4
    sync = whitted.addon.sync.SceneSync(lambda level, message: None)
    renderer = whitted.addon.viewport.ViewportRenderer()
    try:
        renderer.reset(*sync.full(bpy.context.evaluated_depsgraph_get(), with_camera=False))
        renderer.set_view(a_view(whitted, scene, samples=2))
        wait_until(lambda: not renderer.busy)
        kinds = [kind for kind, _ in renderer.timings]
        assert kinds.count("coarse") == 1 and kinds.count("pass") == 4
        assert kinds.index("coarse") < kinds.index("pass")
        assert renderer.passes_done == 4
        version, image = renderer.image()
        assert image.shape == (HEIGHT, WIDTH, 4) and np.all(np.isfinite(image))
        # finished: nothing more happens (the worker waits on its condition, no CPU)
        time.sleep(0.3)
        assert renderer.image()[0] == version and not renderer.busy
        # an unchanged view changes nothing; more Viewport Samples go on from the passes done
        assert not renderer.set_view(a_view(whitted, scene, samples=2))
        assert renderer.set_view(a_view(whitted, scene, samples=3))
        wait_until(lambda: not renderer.busy)
        kinds = [kind for kind, _ in renderer.timings]
        assert renderer.passes_done == 9 and kinds.count("coarse") == 1 and kinds.count("pass") == 9
        # a changed view starts again from the coarse pass
        scene.whitted.max_depth = 2
        assert renderer.set_view(a_view(whitted, scene, samples=1))
        wait_until(lambda: not renderer.busy)
        kinds = [kind for kind, _ in renderer.timings]
        assert renderer.passes_done == 1 and kinds.count("coarse") == 2
        print("viewport timings:", [(kind, round(seconds, 4)) for kind, seconds in renderer.timings])
    finally:
        renderer.stop()
        renderer.join(5)


def test_an_edit_cancels_the_running_pass_and_restarts_from_the_coarse_one(whitted, default_file):
    scene = viewport_settings(default_file)
    scene.whitted.env_samples = 16
    sync = whitted.addon.sync.SceneSync(lambda level, message: None)
    renderer = whitted.addon.viewport.ViewportRenderer()
    try:
        renderer.reset(*sync.full(bpy.context.evaluated_depsgraph_get(), with_camera=False))
        renderer.set_view(a_view(whitted, scene, samples=8, width=320, height=240))
        wait_until(lambda: renderer.passes_done >= 1)
        version = renderer.version
        changed = time.perf_counter()
        renderer.set_view(a_view(whitted, scene, samples=8, width=160, height=120))
        wait_until(lambda: renderer.image()[1] is not None and renderer.image()[1].shape[1] == 160)
        print(f"view change to the coarse image: {time.perf_counter() - changed:.3f} s")
        assert renderer.version > version and renderer.passes_done == 0
        renderer.set_paused(True)
        time.sleep(0.2)
        paused_at = renderer.version
        time.sleep(0.3)
        assert renderer.version == paused_at and not renderer.busy
        renderer.set_paused(False)
        wait_until(lambda: renderer.passes_done >= 1)
    finally:
        renderer.stop()
        renderer.join(5)


def test_a_failure_in_the_worker_becomes_an_error_message(whitted, default_file, monkeypatch):
    scene = viewport_settings(default_file)
    sync = whitted.addon.sync.SceneSync(lambda level, message: None)
    reported = []
    renderer = whitted.addon.viewport.ViewportRenderer(on_error=reported.append)

    def broken(*args, **kwargs):
        raise ZeroDivisionError("simulated tracer bug")

    monkeypatch.setattr(whitted.tracer.session.Session, "render", broken)
    try:
        renderer.reset(*sync.full(bpy.context.evaluated_depsgraph_get(), with_camera=False))
        renderer.set_view(a_view(whitted, scene))
        wait_until(lambda: renderer.error is not None)
        assert "simulated tracer bug" in renderer.error and reported == [renderer.error]
        assert not renderer.busy
        # the next edit tries again
        monkeypatch.undo()
        renderer.set_view(a_view(whitted, scene, samples=1))
        wait_until(lambda: renderer.passes_done == 1 and not renderer.busy)
        assert renderer.error is None
    finally:
        renderer.stop()
        renderer.join(5)


def test_the_header_and_status_bar_show_the_viewport_error(whitted, monkeypatch):
    engine = whitted.addon.engine
    ui = whitted.addon.ui

    class Layout:
        def __init__(self):
            self.labels = []
            self.alert = False

        def row(self):
            return self

        def label(self, text, icon=None):
            self.labels.append((text, icon))

    monkeypatch.setattr(engine, "viewport_error", "Whitted: ZeroDivisionError: simulated tracer bug")
    panel = type("Header", (), {"layout": Layout()})()
    ui.draw_status_bar(panel, None)
    assert panel.layout.labels == [("Whitted: ZeroDivisionError: simulated tracer bug", "ERROR")]
    assert panel.layout.alert


# -- Persistent Data ----------------------------------------------------------------------------------

def animate(scene):
    """The camera and the cube move over frames 1-3."""
    cube, camera = bpy.data.objects["Cube"], bpy.data.objects["Camera"]
    for frame, x in ((1, 0.0), (3, 1.0)):
        scene.frame_set(frame)
        cube.location.x = x
        cube.keyframe_insert("location", index=0)
        camera.location.z = 5.0 + x
        camera.keyframe_insert("location", index=2)
    scene.frame_set(1)


def test_persistent_data_updates_what_moved_and_renders_what_a_fresh_export_does(whitted, default_file,
                                                                                  tmp_path):
    from test_engine import render_passes
    scene = viewport_settings(default_file)
    animate(scene)
    stats = whitted.addon.engine.last_render_stats
    fresh = {}
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        fresh[frame] = render_passes(scene, tmp_path, f"fresh{frame}")["Combined"]
        assert "persistent_changes" not in stats
    scene.render.use_persistent_data = True
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        kept = render_passes(scene, tmp_path, f"kept{frame}")["Combined"]
        if frame > 1:
            # the cube moves (no mesh read, no merge); the camera is read each frame anyway
            assert set(stats["persistent_changes"]) == {"move", "camera"}, stats["persistent_changes"]
            assert stats["persistent_counts"]["bvh_builds"] == 1
        print(f"frame {frame}: changes {stats['persistent_changes']}, export {stats['export_seconds']:.4f} s, "
              f"BVH {stats['persistent_bvh_seconds']:.4f} s")
        assert np.mean(np.abs(kept - fresh[frame]).max(axis=2) > 1e-2) < 0.01


# -- drawing (gpu.init(): the newest Blender) -------------------------------------------------------------

@blender_versions.needs_headless_gpu
def test_view_draw_draws_the_scene_linear_image_for_the_view_transform(whitted, default_file, monkeypatch):
    import gpu
    import mathutils
    blender_versions.init_headless_gpu()
    viewport = whitted.addon.viewport
    scene = viewport_settings(default_file)
    scene.render.film_transparent = True
    depsgraph = bpy.context.evaluated_depsgraph_get()
    image = whitted.tracer.render(exported(whitted, depsgraph)).combined
    image[0, 0] = (7e4, np.nan, -1.0, 1.0)      # beyond half float, not a number
    background = (0.25, 0.5, 0.75, 1.0)
    drawn = {}

    def draw_in_a_real_engine(engine, depsgraph):
        # an engine instance exists only while Blender runs one of its callbacks: draw from inside render()
        offscreen = gpu.types.GPUOffScreen(WIDTH, HEIGHT, format="RGBA16F")
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            framebuffer.clear(color=background)
            with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
                gpu.matrix.load_identity()
                # view pixels to clip space, as a 3D view's region draws its engine's image
                gpu.matrix.load_projection_matrix(mathutils.Matrix(
                    ((2 / WIDTH, 0, 0, -1), (0, 2 / HEIGHT, 0, -1), (0, 0, 1, 0), (0, 0, 0, 1))))
                started = time.perf_counter()
                viewport.draw_image(engine, depsgraph.scene, image)
                drawn["seconds"] = time.perf_counter() - started
            drawn["pixels"] = np.array(framebuffer.read_color(0, 0, WIDTH, HEIGHT, 4, 0, "FLOAT").to_list(),
                                       np.float32).reshape(HEIGHT, WIDTH, 4)
        offscreen.free()

    monkeypatch.setattr(whitted.addon.engine.WhittedRenderEngine, "_render", draw_in_a_real_engine)
    bpy.ops.render.render()
    pixels = drawn["pixels"]
    print(f"uploading and drawing {WIDTH} x {HEIGHT}: {drawn['seconds'] * 1000:.1f} ms")
    # premultiplied alpha over the view's background: what the viewport then puts through the view transform
    expected = viewport.texture_pixels(image).reshape(HEIGHT, WIDTH, 4).astype(np.float16).astype(np.float32)
    over = expected + (1.0 - expected[..., 3:4]) * np.float32(background)
    np.testing.assert_allclose(pixels[..., :3], over[..., :3], rtol=2e-3, atol=2e-3)
    assert pixels[0, 0, 0] == 65504.0 and np.all(np.isfinite(pixels))
    world = image[..., 3] == 0
    assert world.any() and np.allclose(pixels[world][:, :3], background[:3], atol=1e-3)


@blender_versions.needs_synchronous_previews
def test_the_material_preview_sphere_renders_with_whitted(whitted, default_file):
    calls = []
    engine = whitted.addon.engine.WhittedRenderEngine
    real = engine._render

    def watched(self, depsgraph):
        calls.append((self.is_preview, {obj.name for obj in depsgraph.scene.objects}))
        real(self, depsgraph)
        calls.append(dict(whitted.addon.engine.last_render_stats))

    engine._render = watched
    try:
        material = bpy.data.materials["Material"]
        with bpy.context.temp_override(id=material):
            assert bpy.ops.ed.lib_id_generate_preview() == {"FINISHED"}
        # the preview renders on a job thread: wait for it (leaving earlier, the next file reset would wait
        # for that job while holding the GIL the job needs)
        wait_until(lambda: len(calls) >= 2)
    finally:
        engine._render = real
    assert calls and calls[0][0], "the preview render ran with is_preview"
    assert calls[1].get("rays", 0) > 0 and not calls[1]["cancelled"]


class StandInView:
    """What view_draw reads of a 3D view looking through the scene camera: region, space_data, region_data."""

    def __init__(self, window, view, width, height):
        import mathutils
        self.region = type("Region", (), dict(width=width, height=height))()
        self.space_data = type("Space", (), dict(use_render_border=False, type="VIEW_3D"))()
        window_matrix, view_matrix = mathutils.Matrix(window.tolist()), mathutils.Matrix(view.tolist())
        self.region_data = type("RegionData", (), dict(
            window_matrix=window_matrix, view_matrix=view_matrix, perspective_matrix=window_matrix @ view_matrix,
            view_perspective="CAMERA"))()


@blender_versions.needs_headless_gpu
def test_view_update_and_view_draw_of_the_engine_show_what_f12_renders(whitted, default_file, monkeypatch):
    import gpu
    import mathutils
    blender_versions.init_headless_gpu()
    scene = viewport_settings(default_file)
    scene.whitted.viewport_samples = 1
    depsgraph = bpy.context.evaluated_depsgraph_get()
    camera_object = bpy.data.objects["Camera"].evaluated_get(depsgraph)
    window, view = camera_view(camera_object, depsgraph, WIDTH, HEIGHT)
    f12 = whitted.tracer.render(exported(whitted, depsgraph), whitted.addon.viewport.pass_settings(
        whitted.addon.properties.settings_from_scene(scene, bpy.context.view_layer))).combined
    seen, stats = {}, []
    engine_class = whitted.addon.engine.WhittedRenderEngine

    def as_a_viewport(engine, depsgraph):
        # the engine's own view_update and view_draw, called where Blender lets an engine instance exist
        engine.view_update(None, depsgraph)
        offscreen = gpu.types.GPUOffScreen(WIDTH, HEIGHT, format="RGBA16F")
        context = StandInView(window, view, WIDTH, HEIGHT)
        deadline = time.perf_counter() + 120
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
                gpu.matrix.load_identity()
                gpu.matrix.load_projection_matrix(mathutils.Matrix(
                    ((2 / WIDTH, 0, 0, -1), (0, 2 / HEIGHT, 0, -1), (0, 0, 1, 0), (0, 0, 0, 1))))
                while not stats or not stats[-1].startswith("Done"):
                    assert time.perf_counter() < deadline, stats[-3:]
                    framebuffer.clear(color=(0, 0, 0, 0))
                    engine.view_draw(context, depsgraph)
                    stats.append(engine.viewport_status)
                    time.sleep(0.01)
            seen["pixels"] = np.array(framebuffer.read_color(0, 0, WIDTH, HEIGHT, 4, 0, "FLOAT").to_list(),
                                      np.float32).reshape(HEIGHT, WIDTH, 4)
        offscreen.free()

    monkeypatch.setattr(engine_class, "_render", as_a_viewport)
    bpy.ops.render.render()
    assert stats[-1] == "Done | Sample 1/1", stats[-1]
    # Viewport Samples 1: the one full pass, salt 0, is F12's image at Samples 1 (in half floats)
    np.testing.assert_allclose(seen["pixels"], f12.astype(np.float16).astype(np.float32), rtol=2e-3, atol=2e-3)
    assert whitted.addon.engine.viewport_error is None


def test_instances_follow_their_object_and_their_parent(whitted, default_file):
    # the Cube's collection instanced by an empty: moving the empty moves the instance, reshaping the cube
    # re-reads it for the cube and for its instance
    collection = bpy.data.collections["Collection"]
    instancer = bpy.data.objects.new("Instancer", None)
    instancer.instance_type, instancer.instance_collection = "COLLECTION", collection
    instancer.location = (3, 0, 0)
    bpy.context.scene.collection.objects.link(instancer)
    bpy.context.view_layer.update()
    watcher = Updates(whitted, default_file)
    try:
        keys = [placed.key for placed in watcher.sync.placed]
        assert ("object", "Cube") in keys and any(key[0] == "instance" and key[1] == "Instancer" for key in keys)
        kinds, counts = watcher.edit(lambda: setattr(instancer, "location", (3, 1, 0)))
        assert kinds == ["move"] and counts == {"moves": 1}

        def reshape():
            bpy.data.objects["Cube"].data.vertices[0].co.z += 0.5
            bpy.data.objects["Cube"].data.update()

        kinds, counts = watcher.edit(reshape)
        assert "mesh" in kinds and counts["mesh_reads"] == 2
    finally:
        watcher.close()
