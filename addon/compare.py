"""Compare with Cycles: render the scene with Whitted at its settings and with Cycles set to Whitted's light paths,
show both and their FLIP map, and report FLIP, PSNR, the brightness ratio and both times.

The same settings and metrics as `make compare` (cycles_paths.py, metrics.py). What the comparison changes on the
scene (engine, output path and format, compositing and sequencer, Cycles' settings) is put back afterwards, whether
it finished, failed or was cancelled. In Blender's window it is a modal operator over two render jobs (their
progress in the status bar, Esc cancels either, or the wait between them); from a script or `blender -b` it renders
the two in a row.
"""
import json
import pathlib
import shutil
import sys
import tempfile
import time
import traceback

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import compat, cycles_paths, engine, metrics

ENGINES = ("WHITTED", "CYCLES")
LABELS = {"WHITTED": "Whitted", "CYCLES": "Cycles"}
# The images the comparison adds: the strip, and each panel on its own (Blender adds .001 ... to a taken name).
IMAGE_NAME = "Whitted vs Cycles"
STRIP_GAP = 4               # pixels of dark grey between the strip's panels
STRIP_GAP_VALUE = 0.1
TIMER_SECONDS = 0.2         # how often the modal operator looks at the render job


class ComparisonError(Exception):
    """A comparison that cannot go on; the message is for the user."""


class Cancelled(Exception):
    """The user cancelled one of the renders (Esc) or the comparison between them."""


def _comparable(value):
    """An RNA value that compares by value: arrays as tuples."""
    if isinstance(value, (str, set, bool, int, float)) or value is None:
        return value
    return tuple(value)


class _SavedSettings:
    """A struct's writable scalar properties (no pointers, no collections), put back where they changed.

    first: names restored before the others, since setting them resets others (a new file format picks its own
    colour depth).
    """

    def __init__(self, struct, first=()):
        names = [prop.identifier for prop in struct.bl_rna.properties
                 if not prop.is_readonly and prop.type not in ("POINTER", "COLLECTION")]
        self.struct = struct
        self.names = [name for name in first if name in names] + [name for name in names if name not in first]
        self.values = {name: _comparable(getattr(struct, name)) for name in self.names}

    def restore(self):
        """Put every changed value back; the names of those Blender refused (an empty list when all went back)."""
        refused = []
        for name in self.names:
            if _comparable(getattr(self.struct, name)) != self.values[name]:
                try:
                    setattr(self.struct, name, self.values[name])
                except (AttributeError, TypeError, ValueError):
                    refused.append(name)
        return refused


def read_exr(path):
    """(h, w, 4) float32 scene-linear RGBA, top row first (as make compare reads it), from an EXR Blender wrote.

    Loaded as an image data-block of its own (Blender names it uniquely), read and removed again."""
    image = bpy.data.images.load(str(path), check_existing=False)
    try:
        width, height = image.size
        pixels = np.empty(width * height * 4, np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    return pixels.reshape(height, width, 4)[::-1].copy()


def strip(panels):
    """(h, w, 3) display images side by side with a gap between them."""
    height = panels[0].shape[0]
    gap = np.full((height, STRIP_GAP, 3), STRIP_GAP_VALUE, np.float32)
    pieces = []
    for panel in panels:
        pieces += [panel, gap]
    return np.concatenate(pieces[:-1], axis=1)


def new_image(name, display):
    """A new image data-block holding display ((h, w, 3) sRGB-encoded values in [0, 1], top row first)."""
    height, width = display.shape[:2]
    image = bpy.data.images.new(name, width, height, alpha=False)
    rgba = np.ones((height, width, 4), np.float32)
    rgba[..., :3] = display
    image.pixels.foreach_set(rgba[::-1].reshape(-1))
    image.update()
    return image


class Comparison:
    """One comparison of a scene: set up each render, read it, measure, put the scene back.

    The renders themselves are the caller's (bpy.ops.render.render, blocking or as a job), between prepare() and
    collect(); restore() must run whatever happens, once the last render has ended.
    """

    def __init__(self, scene, samples, seed=0, output_folder=""):
        if scene.camera is None:
            raise ComparisonError("the scene has no camera")
        if not hasattr(scene, "cycles"):
            raise ComparisonError("Cycles is not enabled (Edit > Preferences > Add-ons > Cycles)")
        self.folder = None
        if output_folder:
            if output_folder.startswith("//") and not bpy.data.filepath:
                raise ComparisonError(f"the output folder {output_folder} is relative to the .blend file, which is "
                                      "not saved yet; save it or give an absolute folder")
            self.folder = pathlib.Path(bpy.path.abspath(output_folder))
        self.scene, self.samples, self.seed = scene, samples, seed
        # Cycles follows as many specular bounces as Whitted and filters its pixels alike.
        self.paths = cycles_paths.whitted_paths(scene.whitted.max_depth, scene.whitted.filter_width)
        render = scene.render
        self.saved = [_SavedSettings(render, first=("engine",)),
                      _SavedSettings(render.image_settings, first=("media_type", "file_format")),
                      _SavedSettings(scene.cycles)]
        self.work = pathlib.Path(tempfile.mkdtemp(prefix="whitted-compare-"))
        self.images, self.seconds = {}, {}
        self.restored = False

    def exr_path(self, engine_name):
        return self.work / f"{engine_name.lower()}.exr"

    def prepare(self, engine_name):
        """Set the scene up for engine_name ('WHITTED' or 'CYCLES') to write its EXR; returns that path."""
        scene, render = self.scene, self.scene.render
        if engine_name == "CYCLES":
            cycles_paths.use_cycles(scene, self.samples, seed=self.seed, paths=self.paths)
        else:
            render.engine = "WHITTED"
            # filled in by the engine when (and only when) its render gets to the end
            engine.last_render_stats.clear()
        compat.exr_output(render.image_settings)
        render.image_settings.color_mode = "RGBA"
        path = self.exr_path(engine_name)
        path.unlink(missing_ok=True)
        render.filepath = str(path)
        render.use_file_extension = False
        # Each engine's own image: a compositor tree or sequencer strips would change both after the fact.
        render.use_compositing = False
        render.use_sequencer = False
        return path

    def collect(self, engine_name, seconds):
        """Read the render prepare(engine_name) set up. Raises Cancelled when Whitted was stopped before the end,
        ComparisonError when the engine left no image."""
        if engine_name == "WHITTED":
            if engine.last_render_stats.get("cancelled"):
                raise Cancelled()
            if not engine.last_render_stats:
                raise ComparisonError("Whitted did not finish its render (its message is in the Info editor or the "
                                      "console)")
        path = self.exr_path(engine_name)
        if not path.is_file():
            raise ComparisonError(f"{LABELS[engine_name]} wrote no image")
        self.images[engine_name] = read_exr(path)
        self.seconds[engine_name] = float(seconds)
        if engine_name == "WHITTED":
            # the first render after installing compiles the kernels (once): part of the seconds, said apart
            self.seconds["WHITTED_COMPILE"] = float(engine.last_render_stats.get("compile_seconds") or 0.0)

    def measure(self):
        """The numbers and display images of the two renders (Cycles is the reference, as in make compare)."""
        reference, test = self.images["CYCLES"][..., :3], self.images["WHITTED"][..., :3]
        problem = metrics.flip_problem()
        if problem:
            flip, error_map = -1.0, metrics.difference(reference, test)
        else:
            flip, error_map = metrics.flip(reference, test)
        height, width = reference.shape[:2]
        numbers = {
            "scene": self.scene.name,
            "width": width, "height": height,
            "flip": flip, "flip_available": not problem, "message": problem,
            "psnr": metrics.psnr(reference, test),
            "brightness_ratio": metrics.mean_ratio(reference, test),
            "whitted_seconds": self.seconds["WHITTED"], "cycles_seconds": self.seconds["CYCLES"],
            "whitted_compile_seconds": self.seconds["WHITTED_COMPILE"],
            "cycles_samples": self.samples, "cycles_seed": self.seed,
            "error_map": "FLIP" if not problem else f"|sRGB difference| x {metrics.DIFFERENCE_GAIN:g}",
            "whitted_settings": {prop.identifier: _comparable(getattr(self.scene.whitted, prop.identifier))
                                 for prop in self.scene.whitted.bl_rna.properties
                                 if prop.type not in ("POINTER", "COLLECTION") and prop.identifier != "name"},
            "cycles_settings": dict(self.paths, samples=self.samples, seed=self.seed),
            "blender": bpy.app.version_string,
        }
        displays = {"Whitted": metrics.srgb(test), f"Cycles {self.samples}": metrics.srgb(reference),
                    "FLIP" if not problem else "Difference": error_map}
        return numbers, displays

    def restore(self):
        """Put the scene's settings back (once); the names of those Blender refused."""
        if self.restored:
            return []
        self.restored = True
        refused = []
        for saved in self.saved:
            refused += saved.restore()
        return refused

    def remove_work(self):
        """Remove the folder the renders were written to."""
        shutil.rmtree(self.work, ignore_errors=True)

    def publish(self, numbers, displays):
        """Add the result images, write the output folder (if any) and the scene's numbers; returns the strip."""
        images = {label: new_image(f"{IMAGE_NAME}: {label}", display) for label, display in displays.items()}
        strip_image = new_image(IMAGE_NAME, strip(list(displays.values())))
        numbers = dict(numbers, image=strip_image.name, images={label: image.name for label, image in images.items()},
                       folder=str(self.folder) if self.folder else "")
        if self.folder:
            self.folder.mkdir(parents=True, exist_ok=True)
            files = {"strip": "strip.png", **{label: _file_name(label) for label in images}}
            for label, image in [("strip", strip_image), *images.items()]:
                _save_png(image, self.folder / files[label])
            for engine_name in ENGINES:
                shutil.copyfile(self.exr_path(engine_name), self.folder / f"{engine_name.lower()}.exr")
            numbers["files"] = dict(files, whitted="whitted.exr", cycles="cycles.exr")
            (self.folder / "comparison.json").write_text(json.dumps(numbers, indent=1))
        else:
            # kept in the .blend when saved, and no "modified images" question on quitting
            for image in (strip_image, *images.values()):
                image.pack()
        text = json.dumps(numbers, indent=1)
        strip_image["whitted_comparison"] = text
        result = self.scene.whitted.comparison
        result.done = True
        for name in ("flip", "flip_available", "psnr", "brightness_ratio", "whitted_seconds", "cycles_seconds",
                     "cycles_samples", "message", "image", "folder"):
            setattr(result, name, numbers[name])
        result.json = text
        return strip_image, numbers


def render_blocking():
    """Render the scene's frame to its output file, one render after the other (scripts, blender -b); returns the
    operator's result, raises RuntimeError with the engine's reported error."""
    return bpy.ops.render.render(write_still=True)


def start_render_job():
    """Start rendering the scene's frame to its output file as a render job (Blender's window); the operator's
    result ({'RUNNING_MODAL'} once started)."""
    return bpy.ops.render.render("INVOKE_DEFAULT", write_still=True)


def render_job_running():
    return bpy.app.is_job_running("RENDER")


def has_window():
    """Blender runs with its window (not blender -b, not the bpy module)."""
    return not bpy.app.background


def _file_name(label):
    return label.lower().split()[0] + ".png"          # "Cycles 256" -> cycles.png


def _save_png(image, path):
    image.filepath_raw = str(path)
    image.file_format = "PNG"
    image.save()


def _internal(error):
    """A bug in our code, for the report: its traceback goes to the console."""
    traceback.print_exc(file=sys.stderr)
    return ComparisonError(f"internal error: {type(error).__name__}: {error}")


def summary(numbers):
    """The one-line report of a finished comparison."""
    flip = f"FLIP {numbers['flip']:.4f}, " if numbers["flip_available"] else ""
    compile_seconds = numbers.get("whitted_compile_seconds", 0.0)
    compiling = f" ({compile_seconds:.0f} s of it compiling its kernels, once)" if compile_seconds >= 0.5 else ""
    text = (f"Whitted vs Cycles {numbers['cycles_samples']}: {flip}PSNR {numbers['psnr']:.2f} dB, brightness "
            f"{numbers['brightness_ratio']:.3f}, Whitted {numbers['whitted_seconds']:.1f} s{compiling}, Cycles "
            f"{numbers['cycles_seconds']:.1f} s")
    if not numbers["flip_available"]:
        text += f"; no FLIP: {numbers['message']} (image {numbers['image']!r} shows {numbers['error_map']})"
    if numbers["folder"]:
        text += f"; written to {numbers['folder']}"
    return text


def show(context, image):
    """Show image in an Image Editor: the one showing the render, another, or the render view Blender opens."""
    def editors():
        spaces = [area.spaces.active for window in context.window_manager.windows for area in window.screen.areas
                  if area.type == "IMAGE_EDITOR"]
        return sorted(spaces, key=lambda space: space.image is None or space.image.type != "RENDER_RESULT")

    spaces = editors()
    if not spaces and bpy.ops.render.view_show.poll():
        bpy.ops.render.view_show("INVOKE_DEFAULT")
        spaces = editors()
    if spaces:
        spaces[0].image = image


class _RenderSlot:
    """In Blender's window, the comparison renders into a Render Result slot of its own, so that the user's last
    render stays in theirs; afterwards their slot is the active one again and ours is removed.

    Only there: removing a slot that holds the latest render needs the Image Editor that shows it (Blender swaps
    the renders between slots through its image user), which blender -b does not have.
    """

    def __init__(self):
        self.image = next((image for image in bpy.data.images if image.type == "RENDER_RESULT"), None)
        if self.image is None:      # no render yet: nothing of the user's to keep
            return
        slots = self.image.render_slots
        self.user_index = slots.active_index
        slots.new(name=IMAGE_NAME)
        self.index = len(slots) - 1
        slots.active_index = self.index

    def restore(self, context):
        if self.image is None:
            return
        slots = self.image.render_slots
        for window in context.window_manager.windows:
            for area in window.screen.areas:
                space = area.spaces.active
                if area.type == "IMAGE_EDITOR" and space.image == self.image:
                    slots.active_index = self.index
                    with context.temp_override(window=window, area=area, space_data=space):
                        if bpy.ops.image.remove_render_slot.poll():
                            bpy.ops.image.remove_render_slot()
                    break
            else:
                continue
            break
        slots.active_index = min(self.user_index, len(slots) - 1)
        self.image = None


class _RenderSignals:
    """What Blender's render handlers say about the render job in progress (they run in its thread: flags only)."""

    def __init__(self):
        self.handlers = ((bpy.app.handlers.render_init, self._started), (bpy.app.handlers.render_cancel,
                         self._cancelled), (bpy.app.handlers.render_complete, self._completed))
        for handlers, function in self.handlers:
            handlers.append(function)
        self.reset()

    def reset(self):
        self.started = self.ended = None
        self.cancelled = False

    def _started(self, *args):
        self.started = time.perf_counter()

    def _cancelled(self, *args):
        self.cancelled = True
        self.ended = time.perf_counter()

    def _completed(self, *args):
        self.ended = time.perf_counter()

    def remove(self):
        for handlers, function in self.handlers:
            if function in handlers:
                handlers.remove(function)


class WHITTED_OT_compare_with_cycles(bpy.types.Operator):
    """Render the scene with Whitted and with Cycles set to Whitted's light paths (no caustics, no diffuse bounces), \
then show both and their FLIP error map and report FLIP, PSNR, the brightness ratio and both times. The scene's \
settings are left as they were"""
    bl_idname = "whitted.compare_with_cycles"
    bl_label = "Compare with Cycles"
    bl_options = {"REGISTER", "UNDO"}

    samples: IntProperty(
        name="Cycles Samples", description="Samples per pixel of the Cycles render (no adaptive sampling, no denoiser)",
        default=256, min=1, soft_max=4096, max=1 << 24)
    seed: IntProperty(name="Cycles Seed", description="Cycles' noise seed (make compare's reference uses 0)",
                      default=0, min=0)
    output_folder: StringProperty(
        name="Output Folder", subtype="DIR_PATH", default="",
        description="Where to write whitted.exr, cycles.exr, the PNGs and comparison.json ('' for none: the images "
                    "stay in the file only)")
    # set by the button (invoke): render as jobs, with progress and Esc, instead of one blocking render after another
    use_jobs: BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        if render_job_running():
            cls.poll_message_set("A render is running")
            return False
        return True

    def invoke(self, context, event):
        """The button: ask for the options, then run over render jobs (execute with use_jobs)."""
        if not has_window():
            return self.execute(context)
        self.use_jobs = True
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        comparison = self._begin(context)
        if comparison is None:
            return {"CANCELLED"}
        if self.use_jobs and context.window is not None and has_window():
            try:
                return self._start_jobs(context, comparison)
            except Exception:
                comparison.restore()
                comparison.remove_work()
                raise
        return self._render_in_a_row(context, comparison)

    # -- from scripts and blender -b: the two renders in a row ------------------------------------------------------
    def _render_in_a_row(self, context, comparison):
        window_manager = context.window_manager
        window_manager.progress_begin(0, len(ENGINES))
        try:
            for step, engine_name in enumerate(ENGINES):
                comparison.prepare(engine_name)
                started = time.perf_counter()
                try:
                    finished = render_blocking()
                except RuntimeError as error:       # the engine's reported errors
                    message = str(error).strip().removeprefix("Error: ")
                    raise ComparisonError(f"{LABELS[engine_name]}: {message}") from None
                if finished != {"FINISHED"}:        # Ctrl+C in blender -b breaks a render
                    raise Cancelled()
                comparison.collect(engine_name, time.perf_counter() - started)
                window_manager.progress_update(step + 1)
            measured = comparison.measure()
        except Cancelled:
            return self._end(context, comparison, cancelled=True)
        except ComparisonError as error:
            return self._end(context, comparison, error=error)
        except Exception as error:  # noqa: BLE001 - a bug in our code: reported, and the scene still put back
            return self._end(context, comparison, error=_internal(error))
        finally:
            window_manager.progress_end()
        return self._end(context, comparison, measured=measured)

    # -- from the button: a modal operator over two render jobs -----------------------------------------------------
    def _start_jobs(self, context, comparison):
        self._comparison = comparison
        self._slot = _RenderSlot()
        self._signals = _RenderSignals()
        self._step = -1
        self._rendering = False
        self._waited = 0
        window_manager = context.window_manager
        self._timer = window_manager.event_timer_add(TIMER_SECONDS, window=context.window)
        window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and not self._rendering:
            return self._end(context, self._comparison, cancelled=True)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            if self._rendering:
                if not self._render_ended():
                    return {"PASS_THROUGH"}
                self._rendering = False
                if self._signals.cancelled:
                    raise Cancelled()
                signals = self._signals
                seconds = (signals.ended or time.perf_counter()) - (signals.started or self._requested)
                self._comparison.collect(ENGINES[self._step], seconds)
            if self._step + 1 == len(ENGINES):
                return self._end(context, self._comparison, measured=self._comparison.measure())
            self._start_render(context)
        except Cancelled:
            return self._end(context, self._comparison, cancelled=True)
        except ComparisonError as error:
            return self._end(context, self._comparison, error=error)
        except Exception as error:  # noqa: BLE001 - a bug in our code: reported, and the scene still put back
            return self._end(context, self._comparison, error=_internal(error))
        return {"PASS_THROUGH"}

    def cancel(self, context):
        """Blender ends the modal operator (a file loaded, Blender quits): put the scene back if it is still there."""
        try:
            self._end(context, self._comparison, cancelled=True)
        except ReferenceError:      # the scene went with the file that was closed
            pass

    def _start_render(self, context):
        self._step += 1
        engine_name = ENGINES[self._step]
        self._comparison.prepare(engine_name)
        self._signals.reset()
        self._waited = 0
        self._requested = time.perf_counter()
        context.workspace.status_text_set(
            f"Compare with Cycles: rendering with {LABELS[engine_name]} ({self._step + 1} of {len(ENGINES)}), "
            "Esc to cancel")
        if start_render_job() != {"RUNNING_MODAL"}:
            raise ComparisonError(f"{LABELS[engine_name]} could not start its render (see the Info editor)")
        self._rendering = True

    def _render_ended(self):
        """The render job has ended: its handlers said so and the job is gone, or it never showed up (10 s)."""
        if render_job_running():
            return False
        self._waited += 1
        return self._signals.ended is not None or self._waited * TIMER_SECONDS > 10.0

    # -- shared --------------------------------------------------------------------------------------------------------
    def _begin(self, context):
        try:
            return Comparison(context.scene, self.samples, self.seed, self.output_folder)
        except ComparisonError as error:
            self.report({"ERROR"}, f"Compare with Cycles: {error}")
            return None

    def _end(self, context, comparison, measured=None, cancelled=False, error=None):
        """Restore the scene, then report (and publish the result when there is one)."""
        if getattr(self, "_timer", None) is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
            self._signals.remove()
            if context.workspace is not None:
                context.workspace.status_text_set(None)
            self._slot.restore(context)
        try:
            refused = comparison.restore()
            if refused:
                self.report({"ERROR"}, "Compare with Cycles: Blender refused to restore " + ", ".join(refused))
            if cancelled:
                self.report({"WARNING"}, "Compare with Cycles: cancelled; the scene is as it was")
                return {"CANCELLED"}
            if error is not None:
                self.report({"ERROR"}, f"Compare with Cycles: {error}; the scene is as it was")
                return {"CANCELLED"}
            try:
                image, numbers = comparison.publish(*measured)
            except OSError as error:
                self.report({"ERROR"}, f"Compare with Cycles: could not write the results: {error}")
                return {"CANCELLED"}
        finally:
            comparison.remove_work()
        self.report({"INFO"} if numbers["flip_available"] else {"WARNING"}, summary(numbers))
        if has_window():
            show(context, image)
        return {"FINISHED"}


classes = (WHITTED_OT_compare_with_cycles,)
