"""One benchmark scene in this (fresh) process: build it, render with WHITTED, then optionally with Cycles.

    BLENDER_USER_RESOURCES=<folder with the extension installed> \\
        .venv/bin/python scripts/bench/render_one.py classic_540p --out out/bench --cycles --record rec.json

Run by scripts/bench/run.py, one process per scene, so that peak_rss_mb is this scene's own high-water
mark (taken right after the Whitted render, before Cycles runs).
"""
import argparse
import json
import os
import pathlib
import resource
import sys
import time

ENGINE_MODULE = "bl_ext.user_default.whitted.addon.engine"


def rss_mb(field):
    """VmRSS or VmHWM of this process in MB (from /proc/self/status)."""
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    return None


def render(bpy, engines, scene, path):
    """Render into path (scene-linear OpenEXR, as make compare writes them), or without writing when path is None.
    Returns the wall-clock seconds of bpy.ops.render.render."""
    if path is not None:
        return engines.render_exr(bpy, scene, path)
    started = time.perf_counter()
    result = bpy.ops.render.render(write_still=False)
    if result != {"FINISHED"}:
        sys.exit(f"bench: rendering {scene.name} with {scene.render.engine} failed: {result}")
    return time.perf_counter() - started


def compare_reference(bpy, bench_scenes, engines, name):
    """Where make compare caches its high-sample Cycles render of this row's scene (None if it is not one of its
    scenes); the file may not exist yet. The key is make compare's own (scripts/compare/run.py cache_key)."""
    if name not in bench_scenes.COMPARE_ROWS:
        return None
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "compare_run", pathlib.Path(__file__).resolve().parents[1] / "compare" / "run.py")
    compare_run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare_run)
    width, height = bench_scenes.COMPARE_SIZE
    compare_name, samples = bench_scenes.COMPARE_ROWS[name], bench_scenes.COMPARE_REFERENCE_SAMPLES
    key = compare_run.cache_key(compare_name, {"width": width, "height": height}, samples, 0, engines.WHITTED_PATHS)
    return str(bench_scenes.COMPARE_OUT / "cache" / f"{compare_name}-cycles{samples}-{key}.exr")


def bench_reference(bpy, engines, bench_scenes, folder, name, resolution, samples):
    """Where this bench scene's own high-sample Cycles reference is cached in folder (out/bench/cache), for
    the rows that are not make compare's scenes. The key hashes the code that builds the scene (its builders
    in bench_scenes.py, bench_scenes.reference_source, and demo_scene.py) and sets Cycles up (engines.py and
    addon/cycles_paths.py), the frame size, the samples and Blender's version, as make compare's does."""
    import hashlib
    digest = hashlib.sha256()
    scripts = pathlib.Path(__file__).resolve().parents[1]
    digest.update(bench_scenes.reference_source(name).encode())
    for source in ("demo_scene.py", "compare/engines.py", "../addon/cycles_paths.py"):
        digest.update((scripts / source).read_bytes())
    digest.update(json.dumps([name, list(resolution), samples, 0, engines.WHITTED_PATHS,
                              bpy.app.version_string], sort_keys=True).encode())
    return pathlib.Path(folder) / f"{name}-cycles{samples}-{digest.hexdigest()[:16]}.exr"


# The settings whose defaults changed since the numpy tracer (the baseline zip, scripts/bench/baseline_zip.py):
# Max Depth 8 -> 64 and Roulette, which it did not have. With these its image and this version's are the same
# ray tree: the speed-up column compares them at the same image, as issue 16 asks.
NUMPY_LIMITS = {"max_depth": (64, 8), "roulette": (None, 0.0)}


def numpy_limits(settings):
    """Set scene.whitted's NUMPY_LIMITS where the scene keeps this version's default (None: always)."""
    for name, (default, value) in NUMPY_LIMITS.items():
        if default is None or getattr(settings, name) == default:
            setattr(settings, name, value)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene")
    parser.add_argument("--out", required=True, help="folder for the rendered images")
    parser.add_argument("--record", required=True, help="write this scene's JSON record here")
    parser.add_argument("--cycles", action="store_true", help="also render Cycles at --cycles-samples")
    parser.add_argument("--cycles-samples", type=int, default=64)
    parser.add_argument("--no-images", action="store_true", help="do not write the rendered images")
    parser.add_argument("--resolution", help="WxH instead of the scene's own frame size (for quick checks)")
    parser.add_argument("--numpy-limits", action="store_true",
                        help="render at the numpy tracer's ray-tree limits (NUMPY_LIMITS), the image the baseline "
                             "zip renders, for the speed-up at the same image")
    parser.add_argument("--make-reference", action="store_true",
                        help="after the Whitted render, render this scene's high-sample Cycles reference when "
                             "it is not cached (slow: about 32 x the Cycles 64 time)")
    parser.add_argument("--reference-samples", type=int, default=None,
                        help="samples of the bench's own references (default 2048, as make compare's)")
    parser.add_argument("--reference-dir", default=None, help="where they are cached (default out/bench/cache)")
    arguments = parser.parse_args()
    out = pathlib.Path(arguments.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    import bpy
    import importlib
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "compare"))
    import engines   # scripts/compare/engines.py: Cycles set to Whitted's light paths, shared with make compare
    import bench_scenes
    import blender_env

    # Blender loads the user preferences (the enabled extension) at startup; the bpy module does not.
    blender_env.load_user_preferences(bpy)
    engine = importlib.import_module(ENGINE_MODULE)
    started = time.perf_counter()
    scene = bench_scenes.build(arguments.scene)
    if arguments.resolution:
        scene.render.resolution_x, scene.render.resolution_y = map(int, arguments.resolution.lower().split("x"))
    if arguments.numpy_limits:
        numpy_limits(scene.whitted)
    bpy.context.view_layer.update()
    build_seconds = time.perf_counter() - started

    rss_before = rss_mb("VmRSS")
    load_before = os.getloadavg()[0]
    whitted_image = None if arguments.no_images else out / f"{arguments.scene}_whitted.exr"
    wall_seconds = render(bpy, engines, scene, whitted_image)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # KB on Linux
    stats = dict(engine.last_render_stats)
    if not stats:
        sys.exit("bench: the engine left no last_render_stats (is the installed extension older than the hook?)")

    record = {
        "scene": arguments.scene,
        "triangles": stats["triangles"],
        "width": scene.render.resolution_x,
        "height": scene.render.resolution_y,
        "pixels": scene.render.resolution_x * scene.render.resolution_y,
        "samples": scene.whitted.samples ** 2,      # camera rays per pixel (N x N)
        "max_depth": scene.whitted.max_depth,       # the ray tree's limits (--numpy-limits sets them); the
        "roulette": getattr(scene.whitted, "roulette", None),   # baseline zip's version has no Roulette
        "rays": stats["rays"],
        "primary_rays": stats["primary_rays"],
        "shadow_rays": stats["shadow_rays"],
        "secondary_rays": stats["secondary_rays"],
        "render_seconds": stats["render_seconds"],
        "embree_seconds": stats["embree_seconds"],
        "embree_thread_seconds": stats["embree_thread_seconds"],   # the queries, summed over threads
        "embree_build_seconds": stats["embree_build_seconds"],     # building the BVH (in embree_seconds)
        # the tiles' thread-seconds and their Embree share, camera samples' pass and adaptive supersampling's
        **{key: stats.get(key) for key in ("base_thread_seconds", "base_embree_thread_seconds",
                                           "adaptive_thread_seconds", "adaptive_embree_thread_seconds",
                                           "adaptive_primary_rays", "adaptive_rays")},
        "export_seconds": stats["export_seconds"],
        # compiling (or loading) the kernels before the render, the first time after installing (0 after it)
        "compile_seconds": stats.get("compile_seconds"),
        # of it, Blender building what it builds lazily of the evaluated meshes (a Subdivision's result,
        # loop triangles, normals) on their first read
        "blender_evaluation_seconds": stats.get("blender_evaluation_seconds"),
        "whitted_wall_seconds": wall_seconds,       # bpy.ops.render.render, all of it
        "threads": stats.get("threads"),
        "scene_build_seconds": build_seconds,
        "rss_before_render_mb": rss_before,
        # Other work on the machine slows every timing: the 1-minute load average when Whitted started.
        "load_average": load_before,
        "peak_rss_mb": peak_rss,
        # The engine's own: RSS when its render() started (Blender's render copy of the scene already
        # evaluated), after the export, and the peaks of the export and of the whole engine render.
        "engine_rss_start_mb": stats.get("rss_start_mb"),
        "engine_rss_exported_mb": stats.get("rss_exported_mb"),
        "engine_export_peak_rss_mb": stats.get("export_peak_rss_mb"),
        "engine_peak_rss_mb": stats.get("render_peak_rss_mb"),
        "whitted_image": str(whitted_image) if whitted_image else None,
        "cycles_samples": None,
        "cycles_seconds": None,
        "cycles_image": None,
    }

    reference = compare_reference(bpy, bench_scenes, engines, arguments.scene)
    if reference is None:
        samples = arguments.reference_samples or bench_scenes.COMPARE_REFERENCE_SAMPLES
        reference = bench_reference(bpy, engines, bench_scenes, arguments.reference_dir or bench_scenes.BENCH_REFERENCES,
                                    arguments.scene, (scene.render.resolution_x, scene.render.resolution_y), samples)
        if arguments.make_reference and not reference.is_file():
            # Seed 0, as make compare's references; the Cycles 64 render below uses seed 1.
            engines.use_cycles(scene, samples, seed=0)
            print(f"bench: {arguments.scene}: Cycles {samples} samples reference ...", flush=True)
            seconds = render(bpy, engines, scene, reference)
            reference.with_suffix(".json").write_text(json.dumps({"seconds": seconds, "scene": arguments.scene}))
        reference = str(reference)
    record["reference_image"] = reference
    if arguments.cycles:
        # Seed 1: the references are seed 0, and shared noise would flatter the 64-sample FLIP (as make compare does).
        engines.use_cycles(scene, arguments.cycles_samples, seed=1)
        cycles_image = None if arguments.no_images else out / f"{arguments.scene}_cycles{arguments.cycles_samples}.exr"
        record["cycles_seconds"] = render(bpy, engines, scene, cycles_image)
        record["cycles_samples"] = arguments.cycles_samples
        record["cycles_image"] = str(cycles_image) if cycles_image else None

    pathlib.Path(arguments.record).write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
