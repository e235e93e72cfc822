"""make compare: render the parity scenes with Cycles (Whitted's light paths, 2048 and 64 samples) and WHITTED,
and write out/compare/ (a strip per scene, report.md, index.html, results.json).

    .venv/bin/python scripts/compare/run.py --zip dist/whitted-0.1.0-linux_x64.zip --out out/compare

Cycles renders are cached under <out>/cache/, keyed by a hash of the code that builds that scene (scenes.py's
shared helpers and the scene's own builder), of engines.py and addon/cycles_paths.py and of the render settings, so a
second run renders the 2048-sample references only for new or changed scenes. The 64-sample render Whitted must beat
is rendered again in every run (unless --cached-low), so that its time and Whitted's are measured on the same machine
in the same state: this machine's speed drifts by 10-50 % between days, for Cycles as for Whitted.
"""
import argparse
import hashlib
import inspect
import json
import pathlib
import shutil
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import addon_source  # noqa: E402
import blender_env  # noqa: E402  (sets Blender's user folder before bpy is imported)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True, help="the linux-x64 extension zip (make extension)")
    parser.add_argument("--out", default="out/compare", help="output folder")
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=270)
    parser.add_argument("--samples", type=int, default=2048, help="Cycles reference samples per pixel")
    parser.add_argument("--low-samples", type=int, default=64, help="the Cycles render Whitted must beat")
    parser.add_argument("--scenes", nargs="*", help="only these scenes (default: all)")
    parser.add_argument("--cached-low", action="store_true",
                        help="reuse a cached --low-samples render and the time it took then, instead of rendering it "
                             "again beside Whitted (quicker; the speed comparison is then against another run)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a Whitted setting (scene.whitted.NAME) other than its default, e.g. --set env_samples=4; "
                             "repeatable. The report then no longer shows the defaults.")
    arguments = parser.parse_args()
    overrides = {}
    for item in arguments.set:
        name, _, value = item.partition("=")
        overrides[name] = value
    out = pathlib.Path(arguments.out).resolve()
    settings = {"width": arguments.width, "height": arguments.height, "samples": arguments.samples,
                "low_samples": arguments.low_samples, "whitted": overrides, "cached_low": arguments.cached_low}
    import engines
    settings["reference_depth"] = engines.REFERENCE_DEPTH
    started = time.perf_counter()
    with blender_env.installed(arguments.zip) as bpy:
        import scenes
        names = arguments.scenes or list(scenes.ALL)
        unknown = set(names) - set(scenes.ALL)
        if unknown:
            sys.exit(f"compare: unknown scenes {sorted(unknown)}; known: {sorted(scenes.ALL)}")
        results = [compare_scene(bpy, name, out, settings) for name in names]
    total_seconds = time.perf_counter() - started

    import report
    parity = [result for result in results if result["parity"]]
    limits = [result for result in results if not result["parity"]]
    report.write_markdown(out / "report.md", parity, limits, settings, total_seconds)
    report.write_html(out / "index.html", parity, limits, settings, total_seconds)
    (out / "results.json").write_text(json.dumps({"settings": settings, "total_seconds": total_seconds,
                                                  "scenes": results}, indent=1))
    passed = sum(result["passed"] for result in parity)
    for result in results:
        print(f"compare: {result['name']:32s} FLIP Whitted {result['flip_whitted']:.4f}  "
              + (f"Cycles {settings['low_samples']} {result['flip_low']:.4f}  "
                 f"{'pass' if result['passed'] else 'FAIL'}" if result["parity"] else "(limits, not counted)"))
    print(f"compare: target met on {passed} of {len(parity)} scenes in {total_seconds:.0f} s; "
          f"{report.speed_summary(parity, settings)}; see {out / 'index.html'} and {out / 'report.md'}")


def scene_code(name):
    """The code that builds scene `name`: scenes.py's shared part (materials, textures, objects: everything
    above its scene builders) and that scene's builder. Adding or editing another scene keeps this one's key."""
    import scenes
    source = (HERE / "scenes.py").read_text()
    shared = source[:source.index(SCENES_MARKER)]
    builder = inspect.getsource(scenes.ALL[name])
    # a builder that writes its assets as glTF (gltf_assets.py) depends on that module's code too
    if "gltf_assets." in builder:
        builder += (HERE / "gltf_assets.py").read_text()
    return shared + builder


SCENES_MARKER = "# -- the scenes --"


def cache_key(name, settings, samples, seed, paths):
    """A hash of the code that builds the scene and sets Cycles up, and of everything the render depends on."""
    import bpy
    digest = hashlib.sha256()
    digest.update(scene_code(name).encode())
    for module in (HERE / "engines.py", addon_source.path("cycles_paths")):
        digest.update(module.read_bytes())
    digest.update(json.dumps([name, settings["width"], settings["height"], samples, seed, paths,
                              bpy.app.version_string], sort_keys=True).encode())
    return digest.hexdigest()[:16]


def cycles_render(bpy, scene, name, out, settings, samples, seed, paths, reuse=True):
    """(EXR path, seconds, cached) of the Cycles render, from the cache when the key matches and reuse; else
    rendered (again) and cached."""
    import engines
    key = cache_key(name, settings, samples, seed, paths)
    image_path = out / "cache" / f"{name}-cycles{samples}-{key}.exr"
    meta_path = image_path.with_suffix(".json")
    cached = reuse and image_path.is_file() and meta_path.is_file()
    if cached:
        seconds = json.loads(meta_path.read_text())["seconds"]
    else:
        engines.use_cycles(scene, samples, seed=seed, paths=paths)
        print(f"compare: {name}: Cycles {samples} samples ...", flush=True)
        seconds = engines.render_exr(bpy, scene, image_path)
        meta_path.write_text(json.dumps({"seconds": seconds, "scene": name, "samples": samples, "seed": seed}))
    return image_path, seconds, cached


def compare_scene(bpy, name, out, settings):
    import engines
    import metrics
    import report
    import scenes

    parity = name in scenes.PARITY
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    scene = scenes.build(name, settings["width"], settings["height"], out / "assets")
    paths = engines.WHITTED_PATHS if parity else engines.FULL_PATHS
    reference_path, seconds_reference, reference_cached = cycles_render(
        bpy, scene, name, out, settings, settings["samples"], 0, paths)
    shutil.copyfile(reference_path, folder / f"cycles_{settings['samples']}.exr")
    reference = engines.read_exr(reference_path)
    result = {"name": name, "parity": parity, "description": scenes.describe(name),
              "seconds_reference": seconds_reference, "reference_cached": reference_cached}
    if parity:
        low_path, seconds_low, low_cached = cycles_render(
            bpy, scene, name, out, settings, settings["low_samples"], 1, paths, reuse=settings["cached_low"])
        low = engines.read_exr(low_path)
        flip_low, low_heatmap = metrics.flip(reference, low)
        result.update(seconds_low=seconds_low, low_cached=low_cached,
                      flip_low=flip_low, psnr_low=metrics.psnr(reference, low))

    engines.use_whitted(scene)
    for key, value in settings["whitted"].items():
        current = getattr(scene.whitted, key)  # AttributeError names an unknown setting
        setattr(scene.whitted, key, type(current)(float(value)) if isinstance(current, (int, float)) else value)
    print(f"compare: {name}: Whitted ...", flush=True)
    result["seconds_whitted"] = engines.render_exr(bpy, scene, folder / "whitted.exr")
    whitted = engines.read_exr(folder / "whitted.exr")
    flip_whitted, heatmap = metrics.flip(reference, whitted)
    result.update(flip_whitted=flip_whitted, psnr_whitted=metrics.psnr(reference, whitted),
                  brightness_ratio=metrics.mean_ratio(reference, whitted))
    result["passed"] = bool(parity and result["flip_whitted"] <= result["flip_low"])
    reference_label = f"Cycles {settings['samples']}" + ("" if parity else " (full GI)")
    strip = folder / "strip.png"
    panels = [whitted, reference, (heatmap, True)]
    labels = [f"Whitted ({result['seconds_whitted']:.1f} s)", f"{reference_label} ({seconds_reference:.0f} s)",
              f"FLIP map, Whitted: {flip_whitted:.4f}"]
    if parity:
        # the same map for the render Whitted must beat, so the reader sees where each one's error lies
        panels.append((low_heatmap, True))
        labels.append(f"FLIP map, Cycles {settings['low_samples']}: {result['flip_low']:.4f}")
    report.write_strip(panels, labels, strip)
    result["strip"] = strip.relative_to(out).as_posix()
    print(f"compare: {name}: FLIP {flip_whitted:.4f}, {strip}", flush=True)
    return result


if __name__ == "__main__":
    main()
