"""The bench table and the issue's targets, from the records of out/bench.json. No bpy.

    .venv/bin/python scripts/bench/report.py out/bench.json        # print them again without rendering
"""
import json
import math
import os
import pathlib
import sys

# Embree's own BVH, measured (FACTS.md): what "bytes per triangle beyond Embree's BVH" leaves out.
EMBREE_BVH_BYTES_PER_TRIANGLE = 70
# issue 16: render / Embree on scenes of at least this many triangles, and on the smaller ones
LARGE_SCENE_TRIANGLES = 100_000
TARGET_EMBREE_RATIO, TARGET_SMALL_EMBREE_RATIO = 1.5, 3.0
TARGET_SPEEDUP = 1.5            # over the numpy tracer (the baseline zip), the same image
TARGET_COLD_SECONDS, TARGET_WARM_SECONDS = 20.0, 1.0
TARGET_EXPORT_TRIANGLES_PER_SECOND = 5e6
TARGET_BYTES_PER_TRIANGLE = 150
# Rows that export another row's mesh (traced differently): the export verdict counts each mesh once.
SAME_MESH = {"memory_sphere_1m": "glass_sphere_1m", "memory_sphere_10k": "glass_sphere_10k"}

COLUMNS = [
    # header, record -> text
    ("scene", lambda r: r["scene"]),
    ("triangles", lambda r: f"{r['triangles']:,}"),
    ("pixels", lambda r: f"{r['width']}x{r['height']}"),
    ("spp", lambda r: str(r["samples"])),
    ("Mrays", lambda r: f"{r['rays'] / 1e6:.1f}"),
    ("export s", lambda r: f"{r['export_seconds']:.2f}"),
    ("render s", lambda r: f"{r['render_seconds']:.2f}"),
    ("embree s", lambda r: f"{r['embree_seconds']:.2f}"),
    ("render/embree", lambda r: f"{ratio(r):.1f}"),
    ("x numpy", lambda r: "-" if r.get("baseline_render_seconds") is None else f"{speedup(r):.1f}"),
    ("adaptive", lambda r: "-" if r.get("adaptive_thread_seconds") is None else f"{_adaptive_share(r):.0%}"),
    ("whitted s", lambda r: f"{r['whitted_wall_seconds']:.1f}"),
    ("cycles64 s", lambda r: "-" if r["cycles_seconds"] is None else f"{r['cycles_seconds']:.1f}"),
    ("peak MB", lambda r: f"{r['peak_rss_mb']:.0f}"),
    ("FLIP W", lambda r: "-" if r.get("flip_whitted") is None else f"{r['flip_whitted']:.3f}"),
    ("FLIP C64", lambda r: "-" if r.get("flip_cycles64") is None else f"{r['flip_cycles64']:.3f}"),
    ("load", lambda r: "-" if r.get("load_average") is None else f"{r['load_average']:.1f}"),
]


def machine():
    """'<n> CPUs, <model name>' of this machine (os.cpu_count and /proc/cpuinfo)."""
    model = "unknown CPU"
    for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            model = line.split(":", 1)[1].strip()
            break
    return f"{os.cpu_count()} CPUs, {model}"


def ratio(record):
    return record["render_seconds"] / max(record["embree_seconds"], 1e-9)


def speedup(record, defaults=False):
    """How many times faster the tracer rendered the scene than the baseline version (its render_seconds): at
    the baseline's ray-tree limits (the same image, limits_render_seconds) where the record has that render,
    else (or with defaults) at this version's own defaults."""
    seconds = record.get("limits_render_seconds")
    if defaults or seconds is None:
        seconds = record["render_seconds"]
    return record["baseline_render_seconds"] / max(seconds, 1e-9)


def startup_path(json_path):
    """Where run.py keeps the start-up measurement beside the scenes' records."""
    json_path = pathlib.Path(json_path)
    return json_path.with_name(json_path.stem + "-startup.json")


def _pass_ratio(record, name):
    """Thread-seconds of one pass of the tiles ('base' or 'adaptive') over its thread-seconds in Embree."""
    return record[f"{name}_thread_seconds"] / max(record[f"{name}_embree_thread_seconds"], 1e-9)


def _pass_split(record):
    adaptive = f"{_pass_ratio(record, 'adaptive'):.1f}" if record["adaptive_thread_seconds"] else "-"
    return (f"{_pass_ratio(record, 'base'):.1f} | {adaptive}, {_adaptive_share(record):.0%} of the time, "
            f"{record['adaptive_primary_rays'] / max(record['primary_rays'], 1):.0%} of camera rays")


def _adaptive_share(record):
    tiles = record["base_thread_seconds"] + record["adaptive_thread_seconds"]
    return record["adaptive_thread_seconds"] / max(tiles, 1e-9)


def table(records, markdown=False):
    """The records as an aligned text table, or a Markdown table."""
    rows = [[header for header, _ in COLUMNS]] + [[cell(r) for _, cell in COLUMNS] for r in records]
    if markdown:
        lines = ["| " + " | ".join(rows[0]) + " |", "|" + "|".join(" --- " for _ in rows[0]) + "|"]
        return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows[1:]])
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(text.ljust(w) if i == 0 else text.rjust(w) for i, (text, w) in
                               enumerate(zip(row, widths))) for row in rows)


def _by_name(records):
    return {r["scene"]: r for r in records}


def _exponent(small, large, key):
    """b in time ~ size**b between two records, size = key (pixels or triangles)."""
    return math.log(large["render_seconds"] / small["render_seconds"]) / math.log(large[key] / small[key])


def _added_per_triangle(large, small, value, start):
    """Bytes per triangle that record `large` added (its `value` minus its `start`, MB) more than `small` did."""
    grown = (large[value] - large[start]) - (small[value] - small[start])
    return grown * 2**20 / (large["triangles"] - small["triangles"])


def targets(records, startup=None):
    """The issue's targets, one line each, with the numbers and met / MISSED."""
    named = _by_name(records)
    lines = []

    def verdict(ok):
        return "met" if ok else "MISSED"

    for large, limit in ((True, TARGET_EMBREE_RATIO), (False, TARGET_SMALL_EMBREE_RATIO)):
        rows = [r for r in records if (r["triangles"] >= LARGE_SCENE_TRIANGLES) == large]
        if rows:
            what = f"{LARGE_SCENE_TRIANGLES:,} triangles or more" if large else "the smaller scenes"
            lines.append(f"render/embree on {what}: " + ", ".join(f"{r['scene']} {ratio(r):.2f}" for r in rows)
                         + f" (target <= {limit}): {verdict(all(ratio(r) <= limit for r in rows))}")
    split = [r for r in records if r.get("adaptive_thread_seconds") is not None]
    if split:
        lines.append("  the tiles' thread-seconds over their Embree thread-seconds, camera samples' pass | adaptive "
                     "supersampling's, and the adaptive pass's share of the tiles' time and of the camera rays:")
        lines.extend(f"    {r['scene']}: {_pass_split(r)}" for r in split)
    compared = [r for r in records if r.get("baseline_render_seconds") is not None]
    if compared:
        same = all(r.get("limits_render_seconds") is not None for r in compared)
        lines.append("speed-up over the numpy tracer (its render of the same scene in the same round"
                     + (", this version at its ray-tree limits, Max Depth 8 and no Roulette: the same image): "
                        if same else "): ")
                     + ", ".join(f"{r['scene']} {speedup(r):.1f}x" for r in compared)
                     + f" (target >= {TARGET_SPEEDUP}x on every scene): "
                     + verdict(all(speedup(r) >= TARGET_SPEEDUP for r in compared)))
        if same:
            lines.append("  at each version's own defaults (this one's deeper tree, Max Depth 64 with Roulette, "
                         "is more work): " + ", ".join(f"{r['scene']} {speedup(r, defaults=True):.1f}x"
                                                      for r in compared))
    if startup:
        cold, warm = startup["cold"], startup["warm"]
        line = (f"kernels' start-up, the demo scene at 160 x 90 in a fresh process: cold (just installed) first "
                f"render {cold['render_seconds']:.1f} s, of it compiling {cold['compile_seconds']:.1f} s "
                f"(target <= {TARGET_COLD_SECONDS:.0f} s): {verdict(cold['compile_seconds'] <= TARGET_COLD_SECONDS)}; ")
        if "compiling" in startup:
            bare = startup["compiling"]
            line += (f"without the zip's compiled kernels (other platforms, CPUs below x86-64-v3) first render "
                     f"{bare['render_seconds']:.1f} s, of it compiling {bare['compile_seconds']:.1f} s: "
                     f"{verdict(bare['compile_seconds'] <= TARGET_COLD_SECONDS)}; ")
        lines.append(line + f"warm first render {warm['render_seconds']:.2f} s (target <= {TARGET_WARM_SECONDS:.0f} s): "
                            f"{verdict(warm['render_seconds'] <= TARGET_WARM_SECONDS)}")

    raced = [r for r in records if r["cycles_seconds"]]
    if raced:
        faster = [r for r in raced if r["whitted_wall_seconds"] < r["cycles_seconds"]]
        lines.append(f"Whitted (whole render) faster than Cycles 64 spp: {len(faster)}/{len(raced)} scenes: "
                     + ", ".join(f"{r['scene']} {r['cycles_seconds'] / r['whitted_wall_seconds']:.1f}x" for r in raced))
        # How much of the race shading speed alone could win: Whitted's time inside Embree (its rays at the
        # default settings, spread over the threads) is a floor no faster shading goes below.
        lines.append("  Whitted's time inside Embree alone, as a share of Cycles 64's whole render (above 100 %: no "
                     "faster shading wins the race, only fewer rays): "
                     + ", ".join(f"{r['scene']} {r['embree_seconds'] / r['cycles_seconds']:.0%}" for r in raced))
        scored = [r for r in raced if r.get("flip_whitted") is not None and r.get("flip_cycles64") is not None]
        better = [r for r in scored if r["flip_whitted"] <= r["flip_cycles64"]]
        if scored:
            lines.append(f"Whitted FLIP <= Cycles 64 FLIP: {len(better)}/{len(scored)} scenes with a cached reference: "
                         + ", ".join(f"{r['scene']} {r['flip_whitted']:.4f} vs {r['flip_cycles64']:.4f}" for r in scored))
        # The target is both at once: Cycles 64's quality (FLIP against the reference) in less time. A scene
        # without a cached reference (make bench BENCH_ARGS=--references) cannot be judged on quality.
        both = [r for r in faster if r in better]
        unscored = [r["scene"] for r in raced if r not in scored]
        lines.append(f"Cycles 64's quality in less time: {len(both)}/{len(raced)} scenes"
                     + (f" ({len(unscored)} without a reference, not judged on quality: {', '.join(unscored)})"
                        if unscored else "") + f": {verdict(len(both) == len(raced))}")

    big = [r for r in records if r["triangles"] >= 100_000]
    if big:
        # One rate per mesh: rows that export the same mesh are samples of one export; its rate is from
        # their mean export time.
        exports = {}
        for r in big:
            exports.setdefault(SAME_MESH.get(r["scene"], r["scene"]), []).append(r)
        rates = {mesh: rows[0]["triangles"] * len(rows) / max(sum(r["export_seconds"] for r in rows), 1e-9)
                 for mesh, rows in exports.items()}
        samples = {mesh: "" if len(rows) == 1 else " (their mean export time; each: " + ", ".join(
                       f"{r['scene']} {r['triangles'] / max(r['export_seconds'], 1e-9) / 1e6:.1f}" for r in rows) + ")"
                   for mesh, rows in exports.items()}
        lines.append("export triangles/s: " + ", ".join(f"{n} {v / 1e6:.1f} M/s{samples[n]}" for n, v in rates.items())
                     + f" (target >= {TARGET_EXPORT_TRIANGLES_PER_SECOND / 1e6:.0f} M/s): "
                     + verdict(min(rates.values()) >= TARGET_EXPORT_TRIANGLES_PER_SECOND))
        lazy = {r["scene"]: r.get("blender_evaluation_seconds") for r in big}
        if all(v is not None for v in lazy.values()):
            conversion = {r["scene"]: r["triangles"] / max(r["export_seconds"] - lazy[r["scene"]], 1e-9) for r in big}
            lines.append("  of the export, Blender building lazily evaluated mesh data on first read: "
                         + ", ".join(f"{n} {lazy[n]:.2f} s" for n in lazy) + "; the conversion alone: "
                         + ", ".join(f"{n} {v / 1e6:.1f} M/s" for n, v in conversion.items()))
            # Blender's own evaluation alone caps the rate, whatever the conversion costs
            capped = {r["scene"]: r["triangles"] / lazy[r["scene"]] for r in big if lazy[r["scene"]] > 0}
            capped = {n: v for n, v in capped.items() if v < TARGET_EXPORT_TRIANGLES_PER_SECOND}
            if capped:
                lines.append("  Blender's evaluation alone is slower than the target, so no conversion meets it on: "
                             + ", ".join(f"{n} (at most {v / 1e6:.1f} M/s)" for n, v in capped.items()))

    # Memory per triangle: two renders that differ in their triangles alone. The memory_sphere rows trace the
    # 10 k and 1 M spheres at Samples 1 without adaptive supersampling, so that the render's working set is
    # small and the same in both; the glass_sphere rows (default Samples) are the fallback, where that working
    # set (a tile's camera samples and their ray trees) varies by more than the mesh adds.
    pairs = [("memory_sphere_1m", "memory_sphere_10k"), ("glass_sphere_1m", "glass_sphere_10k")]
    pair = next(((named[a], named[b]) for a, b in pairs if a in named and b in named), None)
    if pair is not None:
        full, small = pair
        names = f"{full['scene']} minus {small['scene']}"
        process = ((full["peak_rss_mb"] - small["peak_rss_mb"]) * 2**20 / (full["triangles"] - small["triangles"])
                   - EMBREE_BVH_BYTES_PER_TRIANGLE)
        # what the render added to RSS (peak minus RSS before it): Blender's own mesh, built before, drops out
        render_added = (_added_per_triangle(full, small, "peak_rss_mb", "rss_before_render_mb")
                        - EMBREE_BVH_BYTES_PER_TRIANGLE)
        if full.get("engine_peak_rss_mb") is not None and small.get("engine_peak_rss_mb") is not None:
            # The engine's own numbers: from the moment its render() starts (Blender has evaluated its render
            # copy of the scene, which Cycles makes too) to its own peak: export and trace.
            start = "engine_rss_start_mb"
            engine = _added_per_triangle(full, small, "engine_peak_rss_mb", start) - EMBREE_BVH_BYTES_PER_TRIANGLE
            export = _added_per_triangle(full, small, "engine_export_peak_rss_mb", start)
            kept = _added_per_triangle(full, small, "engine_rss_exported_mb", start)
            lines.append(f"bytes/triangle beyond Embree's BVH, what Whitted's render adds ({names}, from its "
                         f"start to its peak, minus {EMBREE_BVH_BYTES_PER_TRIANGLE}): {engine:.0f} (target <= "
                         f"{TARGET_BYTES_PER_TRIANGLE}): {verdict(engine <= TARGET_BYTES_PER_TRIANGLE)}; of it the "
                         f"export peaks at {export:.0f} and keeps {kept:.0f} (the tracer.Scene)")
            also = f"; what the render adds to RSS: {render_added:.0f}"
        else:
            # Without the engine's own numbers (make bench sets WHITTED_MEASURE_MEMORY=1), what the render adds
            # to the process's RSS is the nearest measure of the same thing: judged on it.
            lines.append(f"bytes/triangle beyond Embree's BVH, what the render adds to RSS ({names}, peak minus "
                         f"RSS before it, minus {EMBREE_BVH_BYTES_PER_TRIANGLE}): {render_added:.0f} (target <= "
                         f"{TARGET_BYTES_PER_TRIANGLE}; the engine's own numbers missing): "
                         f"{verdict(render_added <= TARGET_BYTES_PER_TRIANGLE)}")
            also = ""
        lines.append(f"  the whole process's peak RSS, {names}: {process:.0f} bytes/triangle beyond Embree's "
                     f"BVH (with Blender's own mesh and its render copy){also}")

    if "floor_8k_memory" in named:
        r = named["floor_8k_memory"]
        grown = r["peak_rss_mb"] - r["rss_before_render_mb"]
        lines.append(f"8K ({r['width']}x{r['height']}, {r['samples']} spp) peak RSS {r['peak_rss_mb']:.0f} MB, "
                     f"{grown:.0f} MB above the loaded scene = {grown * 2**20 / r['pixels']:.0f} bytes/pixel "
                     f"(one RGBA float32 frame is 16 bytes/pixel = {r['pixels'] * 16 / 2**20:.0f} MB)")

    if "classic_540p" in named and "classic_1080p" in named:
        b = _exponent(named["classic_540p"], named["classic_1080p"], "pixels")
        lines.append(f"render time ~ pixels^{b:.3f} (540p -> 1080p; 1 = linear, about linear: 0.85 to 1.15): "
                     f"{verdict(0.85 <= b <= 1.15)}")
    scaling = [named[n] for n in ("glass_sphere_10k", "glass_sphere_100k", "glass_sphere_1m") if n in named]
    if len(scaling) >= 2:
        steps = [f"{a['triangles']:,} -> {b['triangles']:,}: ^{_exponent(a, b, 'triangles'):.2f}"
                 for a, b in zip(scaling, scaling[1:])]
        overall = _exponent(scaling[0], scaling[-1], "triangles")
        lines.append(f"render time ~ triangles^b (b < 1 = sub-linear): {'; '.join(steps)}; overall ^{overall:.2f}: "
                     + verdict(overall < 0.5))
    return "\n".join(lines)


def flip_scores(record, out):
    """flip_whitted / flip_cycles64 against make compare's cached reference for this scene, when there is one."""
    scores = {"flip_whitted": None, "flip_cycles64": None}
    reference = record.get("reference_image")
    if not reference or not pathlib.Path(reference).is_file():
        return scores
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "compare"))
    import engines   # make compare's EXR reader and FLIP, so both targets score images the same way
    import metrics
    expected = engines.read_exr(reference)
    for key, image in (("flip_whitted", record["whitted_image"]), ("flip_cycles64", record["cycles_image"])):
        if image:
            actual = engines.read_exr(image)
            if actual.shape == expected.shape:
                scores[key] = metrics.flip(expected, actual)[0]
    return scores


def main():
    path = pathlib.Path(next((a for a in sys.argv[1:] if not a.startswith("--")), "out/bench.json"))
    records = json.loads(path.read_text())
    startup = json.loads(startup_path(path).read_text()) if startup_path(path).is_file() else None
    print(table(records, markdown="--markdown" in sys.argv))
    print()
    print(targets(records, startup))


if __name__ == "__main__":
    main()
