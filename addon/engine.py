"""The WHITTED RenderEngine: export the depsgraph, trace it, hand the tiles to Blender. Thin on purpose."""
import math
import os
import sys
import time
import traceback

import bpy
import numpy as np

from . import dependencies, properties

# The Rendered viewport's error, shown in the 3D view's header and the status bar (ui.py) while it lasts.
viewport_error = None
# Each engine's viewport worker by id(engine): __del__ may run after Blender freed the engine's RNA struct,
# when its attributes can no longer be read.
_viewports = {}

# The last finished render's numbers (tracer stats plus export_seconds, total_seconds, triangles), for
# scripts/bench and anyone else scripting Blender: update_stats text is for people, this is for programs.
last_render_stats = {}


def render_region(width, height, render_settings):
    """The pixel rect (x0, y0, x1, y1) of a width x height frame that Blender renders, bottom-up rows.

    Blender truncates border fractions times the frame size to whole pixels (render_init_from_main), the
    product taken in float32: 0.7 x 40 is 28 there but 27.99999952 in Python's doubles.
    """
    if not render_settings.use_border:
        return 0, 0, width, height

    def edge(fraction, size):
        return int(np.float32(fraction) * np.float32(size))

    x0, x1 = edge(render_settings.border_min_x, width), edge(render_settings.border_max_x, width)
    y0, y1 = edge(render_settings.border_min_y, height), edge(render_settings.border_max_y, height)
    x0, y0 = min(max(x0, 0), width - 1), min(max(y0, 0), height - 1)
    x1, y1 = min(max(x1, x0 + 1), width), min(max(y1, y0 + 1), height)
    return x0, y0, x1, y1


def _memory(reset_peak=False):
    """(resident MB, peak resident MB) of this process from /proc/self/status (Linux), or (None, None).

    reset_peak first resets the kernel's high-water mark (/proc/self/clear_refs), so the peak read after a
    render is the render's own. Only when WHITTED_MEASURE_MEMORY=1 (scripts/bench sets it): resetting a
    process statistic is not something a render engine should do to a user's Blender.
    """
    if os.environ.get("WHITTED_MEASURE_MEMORY") != "1":
        return None, None
    try:
        if reset_peak:
            with open("/proc/self/clear_refs", "w") as clear:
                clear.write("5")
        values = {}
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    values[line.split(":")[0]] = int(line.split()[1]) / 1024.0
        return values.get("VmRSS"), values.get("VmHWM")
    except OSError:
        return None, None


class WhittedRenderEngine(bpy.types.RenderEngine):
    bl_idname = "WHITTED"
    bl_label = "Whitted"
    bl_use_preview = True
    # False keeps the Cycles shader nodes (Principled, Glass, ...) in the editor for this engine.
    bl_use_shading_nodes_custom = False
    # Material Preview in the viewport uses EEVEE; Rendered mode is Whitted's own (view_update / view_draw).
    bl_use_eevee_viewport = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._viewport = None       # viewport.ViewportRenderer: the Rendered view's worker
        self._viewport_sync = None  # sync.SceneSync of the view
        self._persistent = None     # (sync.SceneSync, tracer Session) kept between frames: Persistent Data
        self.viewport_status = ""       # the view's stats text
        self._viewport_problem = None   # what view_update could not do (an export error), until it can
        self._textures = None       # viewport.TextureCache of the image on screen

    def __del__(self):
        viewport = _viewports.pop(id(self), None)
        if viewport is not None:
            viewport.stop()

    def render(self, depsgraph):
        try:
            self._render(depsgraph)
        except Exception as error:  # noqa: BLE001 - a bug in our code is reported, never crashes Blender
            traceback.print_exc(file=sys.stderr)
            self._error(f"Whitted: internal error: {type(error).__name__}: {error}")

    # -- the Rendered viewport (viewport.py): Blender-side reads here, the tracing on the worker ------------
    def view_update(self, context, depsgraph):
        try:
            self._view_update(depsgraph)
        except Exception as error:  # noqa: BLE001 - shown in the view, never a crash
            traceback.print_exc(file=sys.stderr)
            self._show_viewport_error(f"Whitted: internal error: {type(error).__name__}: {error}")

    def view_draw(self, context, depsgraph):
        try:
            self._view_draw(context, depsgraph)
        except Exception as error:  # noqa: BLE001 - shown in the view, never a crash
            traceback.print_exc(file=sys.stderr)
            self._show_viewport_error(f"Whitted: internal error: {type(error).__name__}: {error}")

    def _show_viewport_error(self, message):
        global viewport_error
        self._viewport_problem = viewport_error = message
        self._viewport_stats(message)

    def _viewport_stats(self, text):
        """The view's stats text (kept in viewport_status too: RNA functions cannot be watched from Python)."""
        self.viewport_status = text
        self.update_stats("", text)

    def _view_update(self, depsgraph):
        if problem := dependencies.problem():
            self._show_viewport_error(problem)
            return
        from . import export, sync, viewport
        if self._viewport is None:
            self._viewport = _viewports[id(self)] = viewport.ViewportRenderer()
            self._viewport_sync = sync.SceneSync(self._report_viewport)
        try:
            changes = self._viewport_sync.update(depsgraph, with_camera=False)
            if changes is None:
                self._viewport.reset(*self._viewport_sync.full(depsgraph, with_camera=False))
            else:
                self._viewport.push(changes)
        except (export.ExportError, ValueError) as error:
            self._show_viewport_error(f"Whitted: {error}")
            return
        self._viewport_problem = None
        self._viewport.set_paused(bool(depsgraph.scene.whitted.preview_pause))
        _poll_viewport(self._viewport)

    def _report_viewport(self, level, message):
        # the viewport has no report list: warnings go to the console, as Cycles' viewport does
        print(f"{level.title()}: {message}", file=sys.stderr)

    def _view_draw(self, context, depsgraph):
        global viewport_error
        renderer = self._viewport
        if renderer is None:
            return
        from . import viewport
        scene = depsgraph.scene
        renderer.set_paused(bool(scene.whitted.preview_pause))
        renderer.set_view(viewport.view_from_context(depsgraph, context.region, context.space_data,
                                                     context.region_data))
        version, image = renderer.image()
        region = context.region
        if image is not None and image.shape[:2] == (region.height, region.width):
            if self._textures is None:
                self._textures = viewport.TextureCache()
            viewport.draw_image(self, scene, image, cache=self._textures, version=version)
        renderer.drawn_version = version
        # the header and the status bar show it (ui.py), the view's stats text too
        viewport_error = self._viewport_problem or (f"Whitted: {renderer.error}" if renderer.error else None)
        if viewport_error:
            self._viewport_stats(viewport_error)
            return
        if renderer.compiling:
            self._viewport_stats("Whitted: compiling its ray tracing kernels, once after installing (about a "
                                 "minute)")
            _poll_viewport(renderer)
            return
        samples = renderer._view.samples ** 2 if renderer._view is not None else 0
        state = "Paused" if scene.whitted.preview_pause else ("Done" if not renderer.busy else "Rendering")
        self._viewport_stats(f"{state} | Sample {renderer.passes_done}/{samples}")
        _poll_viewport(renderer)

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        if renderlayer.use_pass_z:
            self.register_pass(scene, renderlayer, "Depth", 1, "Z", "VALUE")
        if renderlayer.use_pass_normal:
            self.register_pass(scene, renderlayer, "Normal", 3, "XYZ", "VECTOR")

    def cancel_requested(self):
        """True once the user pressed Esc. A Python method (not test_break itself) so tests can stand in
        for it: RNA functions such as test_break cannot be overridden from Python."""
        return self.test_break()

    # -- the render, step by step ------------------------------------------------------------------
    def _error(self, message):
        self.report({"ERROR"}, message)
        self.error_set(message)

    def _compile_kernels(self, tracer):
        """Compile the tracer's kernels if this install has not yet (once: they are cached on disk), saying so
        in the status bar. Returns the seconds it took (0 when they were ready)."""
        if tracer.kernels_ready():
            return 0.0
        self.update_stats("", "Whitted: compiling its ray tracing kernels, once after installing (about a "
                              "minute)")
        started = time.perf_counter()
        tracer.warm_up()
        seconds = time.perf_counter() - started
        print(f"Whitted: compiled its kernels in {seconds:.1f} s (cached for the next renders)")
        self.update_stats("", "Tracing")
        return seconds

    def _render(self, depsgraph):
        # A numba the tracer cannot use (refused numpy, another extension's copy) is named before it is imported.
        if problem := dependencies.problem():
            self._error(problem)
            return
        # Imported here so that an extension whose native library fails to load still registers and
        # says why on the first render instead of vanishing from the engine list.
        from .. import tracer
        from . import export

        scene = depsgraph.scene
        view_layer = depsgraph.view_layer
        # Blender has evaluated its render copy of the scene by now: what this engine adds starts here.
        rss_start, _ = _memory(reset_peak=True)
        started = time.perf_counter()
        self.update_stats("", "Exporting scene")
        session = None
        self._persistent_changes = None
        try:
            if scene.render.use_persistent_data:
                session = self._persistent_session(depsgraph)
                tracer_scene = session.scene
            else:
                self._persistent = None     # nothing kept: the memory goes back
                tracer_scene = export.export_scene(depsgraph, self._report_export)
            tracer_scene.settings = properties.settings_from_scene(scene, view_layer)
        except (export.ExportError, tracer.SceneError) as error:
            self._persistent = None
            self._error(f"Whitted: {error}")
            return
        if self.cancel_requested():
            return

        # Blender's own idea of the frame size (resolution percentage and preview sizes included) wins.
        width, height = self.resolution_x, self.resolution_y
        tracer_scene.camera.width, tracer_scene.camera.height = width, height
        region = render_region(width, height, scene.render)
        # register_pass (above) only tells the compositor; the render result gets its passes here.
        settings = tracer_scene.settings
        if settings.depth_pass:
            self.add_pass("Depth", 1, "Z", layer=view_layer.name)
        if settings.normal_pass:
            self.add_pass("Normal", 3, "XYZ", layer=view_layer.name)
        writer = _TileWriter(self, view_layer.name, region, tracer.integrator.tile_size_for(settings, region))
        export_seconds = time.perf_counter() - started
        rss_exported, peak_export = _memory()
        compile_seconds = self._compile_kernels(tracer)

        def progress(fraction):
            self.update_progress(fraction)

        try:
            # Tiles go straight into Blender's result: the tracer keeps no second full frame (8K stays lean).
            if session is not None:
                counts = dict(session.counts)
                session.accel()     # built now at the first frame (or after a merge), else kept
                bvh_seconds = sum(session.counts[k] - counts[k] for k in ("bvh_seconds", "instance_seconds"))
                result = session.render(tracer_scene.settings, camera=tracer_scene.camera, progress=progress,
                                        cancel=self.cancel_requested, on_tile=writer.write, region=region,
                                        keep_image=False)
            else:
                result = tracer.render(tracer_scene, progress=progress, cancel=self.cancel_requested,
                                       on_tile=writer.write, region=region, keep_image=False)
        except tracer.SceneError as error:
            self._error(f"Whitted: {error}")
            return

        if result.cancelled and not writer.written:
            writer.blank()
        stats = result.stats
        seconds = time.perf_counter() - started
        last_render_stats.clear()
        last_render_stats.update(stats, export_seconds=export_seconds, total_seconds=seconds,
                                 compile_seconds=compile_seconds,
                                 triangles=tracer_scene.mesh.triangle_count, cancelled=result.cancelled,
                                 blender_evaluation_seconds=export.last_export_stats.get("blender_evaluation_seconds"))
        if session is not None:
            # Persistent Data: what this frame re-exported and rebuilt; moved objects' own BVHs are in bvh_seconds
            last_render_stats.update(persistent_changes=self._persistent_changes, persistent_bvh_seconds=bvh_seconds,
                                     persistent_counts=dict(session.counts))
        if rss_start is not None:
            _, peak = _memory()
            last_render_stats.update(rss_start_mb=rss_start, rss_exported_mb=rss_exported,
                                     export_peak_rss_mb=peak_export, render_peak_rss_mb=peak)
        state = "Cancelled" if result.cancelled else "Done"
        info = (f"{state} | {stats.get('rays', 0):,} rays ({stats.get('primary_rays', 0):,} camera, "
                f"{stats.get('shadow_rays', 0):,} shadow, {stats.get('secondary_rays', 0):,} secondary) | "
                f"export {export_seconds:.2f} s, trace {stats.get('render_seconds', 0.0):.2f} s, "
                f"total {seconds:.2f} s")
        self.update_stats("", info)
        if stats.get("dropped_triangles"):
            self.report({"WARNING"}, f"Whitted: {stats['dropped_triangles']} degenerate triangles were skipped")
        self.update_progress(1.0)
        dependencies.write_bytecode_once()      # the next session's start: after the image, once per session

    def _report_export(self, level, message):
        self.report({level}, message)

    def _persistent_session(self, depsgraph):
        """Persistent Data: the scene exported at the first frame, updated by what changed since (sync.py),
        with its Embree scene kept in a tracer Session; a fresh export when update() cannot follow."""
        from ..tracer.session import Session
        from . import export, sync
        if self._persistent is not None:
            scene_sync, session = self._persistent
            scene_sync.report = self._report_export
            changes = scene_sync.update(depsgraph)
            if changes is not None:
                sync.apply_changes(session, changes)
                # the camera is read each frame (a few numbers): animated lenses and focus need no update flag
                session.set_camera(export.export_camera(depsgraph, self._report_export))
                self._persistent_changes = [change.kind for change in changes]
                return session
        scene_sync = sync.SceneSync(self._report_export)
        session = Session(*scene_sync.full(depsgraph))
        self._persistent = (scene_sync, session)
        self._persistent_changes = ["full"]
        return session


def _poll_viewport(renderer):
    """While the viewport's worker renders, redraw the 3D views whenever it has a newer image (a timer on the
    main thread: the worker never touches bpy); the timer ends when the worker is done, paused or failed."""
    if getattr(renderer, "_polling", False):
        return
    renderer._polling = True

    def poll():
        if renderer.version != getattr(renderer, "drawn_version", -1) or renderer.error is not None:
            for window in bpy.context.window_manager.windows:
                for area in window.screen.areas:
                    if area.type == "VIEW_3D":
                        area.tag_redraw()
        if renderer.busy or renderer.version != getattr(renderer, "drawn_version", -1):
            return 1.0 / 30.0
        renderer._polling = False
        return None

    if not bpy.app.background:
        bpy.app.timers.register(poll, first_interval=1.0 / 30.0)
    else:
        renderer._polling = False


class _TileWriter:
    """Copies finished tiles into Blender's render result: one begin/foreach_set/end per tile."""

    def __init__(self, engine, layer_name, region, tile_size):
        self.engine, self.layer_name = engine, layer_name
        x0, y0, x1, y1 = region
        self.tiles = math.ceil((x1 - x0) / tile_size) * math.ceil((y1 - y0) / tile_size)
        self.written = 0
        self.rays = 0
        self.started = time.perf_counter()
        self.size = (x1 - x0, y1 - y0)

    def blank(self):
        """One empty (black) result over the whole region, so that Blender has a frame to write: a render
        cancelled before its first tile otherwise leaves Blender 4.2-5.3 a result without buffers, which it
        crashes writing to a file when its own break flag is not set (the engine's cancel is not only Esc)."""
        result = self.engine.begin_result(0, 0, *self.size, layer=self.layer_name)
        self.engine.end_result(result)

    def write(self, x, y, tile):
        height, width = tile.combined.shape[:2]
        # Coordinates are relative to the render region (Blender's border), as begin_result expects.
        result = self.engine.begin_result(x, y, width, height, layer=self.layer_name)
        try:
            layer = result.layers[0]
            _set_pass(layer, "Combined", tile.combined)
            _set_pass(layer, "Depth", getattr(tile, "depth", None))
            _set_pass(layer, "Normal", getattr(tile, "normal", None))
        finally:
            self.engine.end_result(result)
        self.written += 1
        counts = getattr(tile, "counts", None) or {}
        self.rays += sum(counts.get(kind, 0) for kind in ("primary_rays", "shadow_rays", "secondary_rays"))
        self.engine.update_stats("", f"Tile {self.written}/{self.tiles} | {self.rays:,} rays | "
                                     f"{time.perf_counter() - self.started:.1f} s")


def _set_pass(layer, name, pixels):
    """Write pixels ((h, w) or (h, w, c), rows bottom-up) into the pass called name, if both exist."""
    if pixels is None:
        return
    render_pass = layer.passes.find_by_name(name, "")
    if render_pass is None:
        return
    render_pass.rect.foreach_set(np.ascontiguousarray(pixels, dtype=np.float32).reshape(-1))


classes = (WhittedRenderEngine,)
