"""The Rendered viewport: the view's camera, progressive passes on a worker thread, and drawing.

Threads: Blender's main thread reads everything Blender-side (view_update: the scene through sync.SceneSync;
view_draw: the view's camera, the settings) and hands it to a ViewportRenderer as plain tracer data. The
renderer's worker thread owns the tracer Session, applies the changes between passes and renders: first a
coarse pass (a fraction of the resolution, within about 0.1 s), then passes of one camera sample each at full
resolution, each with its own salt, averaged, until Viewport Samples x Viewport Samples; then it sleeps.
Any change cancels the running pass (render() polls every 10 ms) and starts again from the coarse pass. The
worker never touches bpy; a failure in it is kept as an error message for the main thread to show.
"""
import threading
import time
import traceback

import numpy as np

# The coarse pass: a pixel of it covers COARSE_START x COARSE_START view pixels at first, then the divisor
# follows its measured time towards COARSE_SECONDS (between 2 and 32).
COARSE_START = 8
COARSE_SECONDS = 0.05
# Largest value an RGBA16F texture holds (half float); larger ones would turn into inf.
HALF_MAX = 65504.0
# Full-resolution passes trace in tiles of this size: small enough to show progress and stop fast.
VIEW_TILE = 64


# -- the view's camera -------------------------------------------------------------------------------

def view_camera(window_matrix, view_matrix, width, height, aperture_radius=0.0, focus_distance=10.0):
    """A tracer.Camera that sees what a 3D view of width x height pixels shows.

    window_matrix (4, 4): the region's projection (OpenGL clip space), with the view's zoom and offset and,
    looking through the scene camera, its lens, shift and the frame's place in the view; view_matrix (4, 4)
    world-to-view. Perspective: x_ndc = (P00 x + P02 z) / -z, so at unit depth the view spans 2 / P00 across
    centred on P02 / P00; orthographic: x_ndc = P00 x + P03. The tracer's camera is horizontal-fit with those
    extents, its shift the centre's offset in units of the fitted size.
    """
    from .. import tracer
    projection = np.asarray(window_matrix, np.float64)
    view = np.asarray(view_matrix, np.float64)
    matrix = np.linalg.inv(view)
    lengths = np.linalg.norm(matrix[:3, :3], axis=0)
    matrix[:3, :3] /= np.where(lengths > 1e-30, lengths, 1.0)
    p00, p11 = projection[0, 0], projection[1, 1]
    perspective = projection[3, 3] == 0.0
    # half extents at unit depth (perspective) or in metres (orthographic), from either axis' scale
    half_x = 1.0 / p00
    # half_y = half_x x height x pixel_aspect_y / width must be 1 / P11 (1 for square pixels)
    pixel_aspect = (p00 * width) / (p11 * height)
    if perspective:
        centre_x, centre_y = projection[0, 2] / p00, projection[1, 2] / p11
        near = projection[2, 3] / (projection[2, 2] - 1.0)
        far = projection[2, 3] / (projection[2, 2] + 1.0)
        sensor = 36.0
        fitted = 2.0 * half_x
        kwargs = dict(projection=tracer.scene.PERSPECTIVE, sensor_width=sensor, lens=sensor / fitted)
    else:
        centre_x, centre_y = -projection[0, 3] / p00, -projection[1, 3] / p11
        near = (projection[2, 3] + 1.0) / projection[2, 2]
        far = (projection[2, 3] - 1.0) / projection[2, 2]
        fitted = 2.0 * half_x
        kwargs = dict(projection=tracer.scene.ORTHOGRAPHIC, ortho_scale=fitted)
    return tracer.Camera(matrix=matrix, sensor_fit=tracer.scene.FIT_HORIZONTAL, shift_x=centre_x / fitted,
                         shift_y=centre_y / fitted, clip_start=near, clip_end=far, width=max(int(width), 1),
                         height=max(int(height), 1), pixel_aspect_x=1.0, pixel_aspect_y=float(pixel_aspect),
                         aperture_radius=aperture_radius, focus_distance=focus_distance, **kwargs)


def camera_frame(perspective_matrix, frame_corners, width, height):
    """The scene camera's frame in view pixels (x0, y0, x1, y1), from its corners in world space (4, 3)."""
    corners = np.c_[np.asarray(frame_corners, np.float64), np.ones(len(frame_corners))] @ np.asarray(
        perspective_matrix, np.float64).T
    ndc = corners[:, :2] / corners[:, 3:4]
    x = (ndc[:, 0] + 1.0) * 0.5 * width
    y = (ndc[:, 1] + 1.0) * 0.5 * height
    return x.min(), y.min(), x.max(), y.max()


def border_pixels(border, frame, width, height):
    """The pixel rect (x0, y0, x1, y1) of border fractions (min_x, min_y, max_x, max_y) of frame (x0, y0, x1,
    y1 in view pixels, floats), clipped to the view; None when nothing of it is in view."""
    fx0, fy0, fx1, fy1 = frame
    x0 = int(round(fx0 + border[0] * (fx1 - fx0)))
    x1 = int(round(fx0 + border[2] * (fx1 - fx0)))
    y0 = int(round(fy0 + border[1] * (fy1 - fy0)))
    y1 = int(round(fy0 + border[3] * (fy1 - fy0)))
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def coarse_camera(camera, divisor):
    """The camera of a coarse pass: each of its pixels covers divisor x divisor pixels of camera (a view camera
    of view_camera), its frame grown to whole coarse pixels from the bottom-left corner."""
    import dataclasses
    from ..tracer.camera import frame_extent
    width, height = -(-camera.width // divisor), -(-camera.height // divisor)
    half_x, half_y, fitted = frame_extent(camera)
    grow_x, grow_y = width * divisor / camera.width, height * divisor / camera.height
    # the centre moves by half of what the frame grows, to keep its bottom-left corner
    centre_x = camera.shift_x * fitted + half_x * (grow_x - 1.0)
    centre_y = camera.shift_y * fitted + half_y * (grow_y - 1.0)
    half_x, half_y = half_x * grow_x, half_y * grow_y
    if camera.projection == ORTHOGRAPHIC_PROJECTION:
        size = dict(ortho_scale=2.0 * half_x)
    else:
        size = dict(lens=camera.sensor_width / (2.0 * half_x))
    return dataclasses.replace(camera, width=width, height=height, shift_x=centre_x / (2.0 * half_x),
                               shift_y=centre_y / (2.0 * half_x), pixel_aspect_x=1.0,
                               pixel_aspect_y=half_y * width / (half_x * height), **size)


# tracer.scene.ORTHOGRAPHIC, without importing the tracer when this module loads
ORTHOGRAPHIC_PROJECTION = 1


def pass_settings(settings, coarse=False):
    """Settings of one viewport pass: one camera sample, no adaptive supersampling (the passes refine), no
    extra passes; a coarse pass also takes one light, glossy and a few world samples, to come within 0.1 s."""
    import dataclasses
    changes = dict(samples=1, adaptive_threshold=0.0, depth_pass=False, normal_pass=False, tile_size=VIEW_TILE,
                   border=(0.0, 0.0, 1.0, 1.0))
    if coarse:
        changes.update(light_samples=1, glossy_samples=min(settings.glossy_samples, 1),
                       env_samples=min(settings.env_samples, 4), tile_size=1024)
    return dataclasses.replace(settings, **changes)


class View:
    """What the view shows: the tracer camera for its whole region, the rect to render (x0, y0, x1, y1) and
    the settings; equal views render the same image."""
    __slots__ = ("camera", "rect", "settings", "samples")

    def __init__(self, camera, rect, settings, samples):
        self.camera, self.rect, self.settings, self.samples = camera, rect, settings, max(int(samples), 1)

    def key(self):
        from ..tracer.session import _camera_key
        return (_camera_key(self.camera), self.rect, repr(self.settings), self.samples)


# -- the worker ----------------------------------------------------------------------------------------

class ViewportRenderer:
    """The worker thread and its Session. Main-thread calls: reset(scene, objects), push(changes),
    set_view(view), set_paused(flag), image(), stop(). Everything else happens on the worker."""

    def __init__(self, on_error=None):
        self._condition = threading.Condition()
        self._cancel = threading.Event()
        self._reset = None
        self._changes = []
        self._view = None
        self._view_key = None
        self._paused = False
        self._quit = False
        self._restart = False
        self._finished = False
        self.error = None
        self.on_error = on_error
        self.passes_done = 0        # full-resolution passes in the image now
        self.compiling = False      # the worker compiles the tracer's kernels (once after installing)
        self.coarse_divisor = COARSE_START
        self.version = 0            # bumps whenever image() changes
        self.timings = []           # (what, seconds) of recent events, for benchmarks
        self._display = None        # (H, W, 4) float32 what view_draw shows
        self._sum = self._count = None
        self._last_restart = None
        self._thread = threading.Thread(target=self._run, name="Whitted viewport", daemon=True)
        self._thread.start()

    # -- main thread ---------------------------------------------------------------------------------
    def reset(self, scene, objects):
        """A whole new scene (the first export, or one after a change update() could not follow)."""
        with self._condition:
            self._reset, self._changes = (scene, objects), []
            self._restart_locked()

    def push(self, changes):
        if not changes:
            return
        with self._condition:
            self._changes.extend(changes)
            self._restart_locked()

    def set_view(self, view):
        """The view's camera, rect and settings; an unchanged view changes nothing, and a new Viewport Samples
        alone goes on from the passes done (or stops at it) instead of starting again."""
        key = view.key()
        with self._condition:
            if key == self._view_key:
                return False
            same_but_samples = self._view_key is not None and key[:3] == self._view_key[:3]
            self._view, self._view_key = view, key
            if same_but_samples and self.error is None:
                self._finished = self.passes_done >= view.samples * view.samples
                self._condition.notify_all()
            else:
                self._restart_locked()
            return True

    def set_paused(self, paused):
        with self._condition:
            if paused == self._paused:
                return
            self._paused = paused
            if paused:
                self._cancel.set()
            self._condition.notify_all()

    def _restart_locked(self):
        self.error = None           # an edit or a new view tries again
        self._restart = True
        self._finished = False
        self._last_restart = time.perf_counter()
        self._cancel.set()
        self._condition.notify_all()

    @property
    def busy(self):
        """Rendering, or about to: the main thread keeps polling for new images while this holds."""
        with self._condition:
            return self._thread.is_alive() and not self._paused and not self._finished and self.error is None

    def image(self):
        """(version, (H, W, 4) float32 scene-linear image or None), the latest the worker made."""
        with self._condition:
            return self.version, self._display

    def stop(self):
        with self._condition:
            self._quit = True
            self._cancel.set()
            self._condition.notify_all()

    def join(self, timeout=None):
        self._thread.join(timeout)

    # -- worker --------------------------------------------------------------------------------------
    def _run(self):
        from .. import tracer
        from ..tracer.session import Session
        from .sync import apply_changes
        session, pass_index, view = None, 0, None
        try:
            # once after installing, before the first pass (F12 does the same in the engine)
            if not tracer.kernels_ready():
                self.compiling = True
                tracer.warm_up()
            from . import dependencies
            dependencies.write_bytecode_once()
        except Exception as error:  # noqa: BLE001 - shown in the view
            traceback.print_exc()
            self.error = f"{type(error).__name__}: {error}"
        finally:
            self.compiling = False
        while True:
            with self._condition:
                while not self._quit and (self._paused or self.error is not None or self._view is None
                                          or (self._finished and not self._restart)
                                          or (session is None and self._reset is None)):
                    self._condition.wait()
                if self._quit:
                    return
                reset, self._reset = self._reset, None
                changes, self._changes = self._changes, []
                restart, self._restart = self._restart, False
                view = self._view
                self._cancel.clear()
            try:
                started = time.perf_counter()
                if reset is not None:
                    session = Session(*reset)
                if changes:
                    apply_changes(session, changes)
                if reset is not None or changes:
                    session.accel()     # build now: the coarse pass's time is its own
                    self.timings.append(("apply", time.perf_counter() - started))
                if restart:
                    pass_index = 0
                if view.rect is None:   # the border lies outside the view: nothing to render
                    with self._condition:
                        self._display = np.zeros((view.camera.height, view.camera.width, 4), np.float32)
                        self.version += 1
                        self._finished = not self._restart
                    continue
                if pass_index == 0:
                    done = self._coarse_pass(session, view)
                else:
                    done = self._full_pass(session, view, pass_index - 1)
                if done:
                    pass_index += 1
                    if pass_index > view.samples * view.samples:
                        with self._condition:
                            if not self._restart:
                                self._finished = True
            except Exception as error:  # noqa: BLE001 - shown in the view, never a crash or a frozen UI
                traceback.print_exc()
                with self._condition:
                    self.error = f"{type(error).__name__}: {error}"
                if self.on_error is not None:
                    self.on_error(self.error)

    def _cancelled(self):
        """A pass stopped by a change: how long after the change it returned (the cancel latency)."""
        if self._last_restart is not None:
            self.timings.append(("cancel", time.perf_counter() - self._last_restart))

    def _coarse_pass(self, session, view):
        camera, (x0, y0, x1, y1) = view.camera, view.rect
        divisor = self.coarse_divisor
        small = coarse_camera(camera, divisor)
        width, height = small.width, small.height
        region = (x0 // divisor, y0 // divisor, max(-(-x1 // divisor), x0 // divisor + 1),
                  max(-(-y1 // divisor), y0 // divisor + 1))
        region = (region[0], region[1], min(region[2], width), min(region[3], height))
        started = time.perf_counter()
        result = session.render(pass_settings(view.settings, coarse=True), camera=small, region=region,
                                cancel=self._cancel.is_set, exact=False, preview=True)
        seconds = time.perf_counter() - started
        if result.cancelled:
            self._cancelled()
            return False
        # the next coarse pass aims at COARSE_SECONDS: its pixel count scales with 1 / divisor^2
        if seconds > 2 * COARSE_SECONDS and divisor < 32:
            self.coarse_divisor = divisor * 2
        elif seconds < COARSE_SECONDS / 3 and divisor > 2:
            self.coarse_divisor = divisor // 2
        display = np.zeros((camera.height, camera.width, 4), np.float32)
        block = np.repeat(np.repeat(result.combined, divisor, axis=0), divisor, axis=1)
        top, left = region[1] * divisor, region[0] * divisor
        view_rows = slice(y0, y1)
        view_columns = slice(x0, x1)
        display[view_rows, view_columns] = block[y0 - top:y1 - top, x0 - left:x1 - left]
        with self._condition:
            if self._cancel.is_set():
                return False
            self._sum = np.zeros((camera.height, camera.width, 4), np.float32)
            self._count = 0
            self._display = display
            self.passes_done = 0
            self.version += 1
            if self._last_restart is not None:
                self.timings.append(("coarse_after_change", time.perf_counter() - self._last_restart))
        self.timings.append(("coarse", seconds))
        return True

    def _full_pass(self, session, view, salt):
        camera, rect = view.camera, view.rect
        first = salt == 0
        accumulated = self._sum

        def on_tile(x, y, tile):
            h, w = tile.combined.shape[:2]
            rows, columns = slice(rect[1] + y, rect[1] + y + h), slice(rect[0] + x, rect[0] + x + w)
            if first:
                # the first full pass replaces the coarse image tile by tile, as it comes
                with self._condition:
                    if self._cancel.is_set():
                        return
                    display = self._display.copy()
                    display[rows, columns] = tile.combined
                    self._display = display
                    self.version += 1
            accumulated[rows, columns] += tile.combined

        started = time.perf_counter()
        result = session.render(pass_settings(view.settings), camera=camera, region=rect, salt=salt,
                                cancel=self._cancel.is_set, on_tile=on_tile, keep_image=False, exact=False)
        if result.cancelled:
            self._cancelled()
            return False
        with self._condition:
            if self._cancel.is_set():
                return False
            self._count += 1
            display = np.zeros_like(accumulated)
            display[rect[1]:rect[3], rect[0]:rect[2]] = (accumulated[rect[1]:rect[3], rect[0]:rect[2]]
                                                         / np.float32(self._count))
            self._display = display
            self.passes_done = self._count
            self.version += 1
        self.timings.append(("pass", time.perf_counter() - started))
        return True


def view_from_context(depsgraph, region, space, region_data):
    """The View of a 3D view (main thread: reads bpy): its camera from the region's matrices, the render
    border (the scene's through the camera, else the view's own), the settings and Viewport Samples."""
    from . import export, properties
    scene = depsgraph.scene
    width, height = region.width, region.height
    aperture_radius, focus_distance = 0.0, 10.0
    rect = (0, 0, width, height)
    if region_data.view_perspective == "CAMERA" and scene.camera is not None:
        camera_object = scene.camera.evaluated_get(depsgraph)
        if camera_object.type == "CAMERA":
            matrix = export._without_scale(export._matrix(camera_object.matrix_world))
            # depth of field only through the camera, as Cycles' viewport
            aperture_radius, focus_distance = export.depth_of_field(camera_object.data, matrix, depsgraph)
            if scene.render.use_border:
                corners = [camera_object.matrix_world @ corner for corner in camera_object.data.view_frame(scene=scene)]
                frame = camera_frame(region_data.perspective_matrix, [tuple(c) for c in corners], width, height)
                render = scene.render
                rect = border_pixels((render.border_min_x, render.border_min_y, render.border_max_x,
                                      render.border_max_y), frame, width, height)
    elif getattr(space, "use_render_border", False):
        rect = border_pixels((space.render_border_min_x, space.render_border_min_y, space.render_border_max_x,
                              space.render_border_max_y), (0, 0, width, height), width, height)
    camera = view_camera(region_data.window_matrix, region_data.view_matrix, width, height, aperture_radius,
                         focus_distance)
    settings = properties.settings_from_scene(scene, depsgraph.view_layer)
    return View(camera, rect, settings, scene.whitted.viewport_samples)


# -- drawing ---------------------------------------------------------------------------------------------

def texture_pixels(image):
    """image (H, W, 4) float32 as the flat float32 values an RGBA16F texture holds: NaN -> 0, +-inf and
    beyond the half-float range clamped to +-65504 (half float would turn them into inf)."""
    return np.nan_to_num(np.clip(image, -HALF_MAX, HALF_MAX), nan=0.0).astype(np.float32).reshape(-1)


class TextureCache:
    """The GPUTexture of the image last drawn, uploaded again only when the worker has a newer one."""

    def __init__(self):
        self.version, self.texture = None, None

    def get(self, version, image):
        import gpu
        if version != self.version or self.texture is None:
            height, width = image.shape[:2]
            self.texture = gpu.types.GPUTexture(
                (width, height), format="RGBA16F",
                data=gpu.types.Buffer("FLOAT", width * height * 4, texture_pixels(image)))
            # drawn pixel for pixel: no filtering, which would bleed a bright pixel into its neighbours
            self.texture.filter_mode(False)
            self.version = version
        return self.texture


def draw_image(engine, scene, image, position=(0, 0), cache=None, version=None):
    """Draw image (H, W, 4) scene-linear, premultiplied alpha, at position (view pixels) with Blender's
    display-space shader: the view's transform and look are applied by the viewport, as in Cycles.
    Film Transparent's alpha 0 lets the view's own background show through. cache: a TextureCache that
    keeps the texture while version stays the same."""
    import gpu
    from gpu_extras.presets import draw_texture_2d
    height, width = image.shape[:2]
    texture = (cache or TextureCache()).get(version, image)
    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(scene)
    try:
        draw_texture_2d(texture, position, width, height)
    finally:
        engine.unbind_display_space_shader()
        gpu.state.blend_set("NONE")
