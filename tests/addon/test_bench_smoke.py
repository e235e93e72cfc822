"""make bench's per-scene runner on one small scene: every field of the record is there and sane (no timings judged)."""
import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import types

REPO = pathlib.Path(__file__).resolve().parents[2]
BENCH = REPO / "scripts" / "bench"
FIELDS = ("scene", "triangles", "pixels", "samples", "rays", "render_seconds", "embree_seconds", "export_seconds",
          "peak_rss_mb", "cycles_seconds")


def test_bench_record_of_a_small_scene(whitted, user_resources, tmp_path):
    record_path = tmp_path / "record.json"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user_resources), WHITTED_SKIP_BUILD="1")
    finished = subprocess.run(
        [sys.executable, str(BENCH / "render_one.py"), "glass_sphere_10k", "--resolution", "64x36",
         "--out", str(tmp_path), "--record", str(record_path), "--cycles", "--cycles-samples", "1",
         "--make-reference", "--reference-samples", "16", "--reference-dir", str(tmp_path / "cache")],
        env=env, capture_output=True, text=True, timeout=300, cwd=tempfile.gettempdir())
    assert finished.returncode == 0, finished.stdout[-2000:] + finished.stderr[-2000:]
    record = json.loads(record_path.read_text())

    missing = [field for field in FIELDS if field not in record]
    assert not missing, f"record lacks {missing}: {record}"
    assert record["scene"] == "glass_sphere_10k"
    # A sphere of about 10,000 triangles, the mirror sphere (64 x 32 UV sphere: 3,968) and the two-triangle floor.
    assert abs(record["triangles"] - (10_000 + 3_968 + 2)) <= 100, record["triangles"]
    assert (record["width"], record["height"], record["pixels"]) == (64, 36, 64 * 36)
    assert record["samples"] == 16                                  # the default Samples 4: 4 x 4 camera rays
    assert record["max_depth"] == 64 and abs(record["roulette"] - 0.01) < 1e-6    # the defaults' ray tree
    assert record["primary_rays"] >= record["pixels"]                # adaptive sampling may add camera rays
    assert record["rays"] == record["primary_rays"] + record["shadow_rays"] + record["secondary_rays"]
    for field in ("render_seconds", "embree_seconds", "export_seconds", "whitted_wall_seconds", "cycles_seconds"):
        assert math.isfinite(record[field]) and record[field] > 0, (field, record[field])
    # wall time in embreex: the BVH build plus the queries' thread-seconds shared among the threads
    assert 0 < record["embree_build_seconds"] < record["embree_seconds"]
    assert record["embree_seconds"] <= record["embree_build_seconds"] + record["embree_thread_seconds"] + 1e-9
    # the tiles' time split between the camera samples' pass and adaptive supersampling's, Embree's share
    # of each adding up to all the queries' thread-seconds
    for name in ("base", "adaptive"):
        assert 0 <= record[f"{name}_embree_thread_seconds"] <= record[f"{name}_thread_seconds"], (name, record)
    assert math.isclose(record["base_embree_thread_seconds"] + record["adaptive_embree_thread_seconds"],
                        record["embree_thread_seconds"], rel_tol=1e-6)
    assert 0 <= record["adaptive_primary_rays"] < record["primary_rays"]
    assert record["adaptive_primary_rays"] <= record["adaptive_rays"] < record["rays"]
    assert record["peak_rss_mb"] >= record["rss_before_render_mb"] > 50
    assert record["cycles_samples"] == 1
    for image in (record["whitted_image"], record["cycles_image"]):
        assert pathlib.Path(image).is_file(), image

    # --make-reference: the scene's own Cycles reference, cached under a key of its frame size and samples,
    # against which both renders get a FLIP score (Cycles 1 spp is far noisier than 16 spp).
    reference = pathlib.Path(record["reference_image"])
    assert reference.is_file() and reference.parent == tmp_path / "cache" and "-cycles16-" in reference.name
    sys.path.insert(0, str(BENCH))
    import report
    scores = report.flip_scores(record, tmp_path)
    assert 0 < scores["flip_whitted"] < scores["flip_cycles64"] < 1, scores

    # The table and the targets print for any set of records, including one without the scaling rows.
    assert "glass_sphere_10k" in report.table([record]) and report.targets([record]) is not None


def test_bench_judges_cycles_quality_and_time_together():
    """A scene meets "Cycles 64's quality in less time" only when it is faster and its FLIP is no worse;
    one without a reference is not judged on quality, so the target cannot be met."""
    sys.path.insert(0, str(BENCH))
    import report

    def row(scene, whitted, cycles, flip_whitted, flip_cycles):
        return {"scene": scene, "triangles": 10, "pixels": 100, "render_seconds": whitted, "embree_seconds": 1.0,
                "whitted_wall_seconds": whitted, "cycles_seconds": cycles, "flip_whitted": flip_whitted,
                "flip_cycles64": flip_cycles, "export_seconds": 0.1}

    rows = [row("fast_good", 1.0, 2.0, 0.01, 0.02), row("fast_noisy", 1.0, 2.0, 0.03, 0.02),
            row("slow_good", 3.0, 2.0, 0.01, 0.02), row("fast_unscored", 1.0, 2.0, None, None)]
    lines = report.targets(rows).splitlines()
    [line] = [line for line in lines if line.startswith("Cycles 64's quality in less time")]
    assert line == ("Cycles 64's quality in less time: 1/4 scenes (1 without a reference, not judged on quality: "
                    "fast_unscored): MISSED")
    [line] = [line for line in report.targets(rows[:1]).splitlines() if line.startswith("Cycles 64's quality")]
    assert line == "Cycles 64's quality in less time: 1/1 scenes: met"
    # Embree's 1.0 s against Cycles' 2.0 s: half of the race is left to shading
    [line] = [line for line in lines if "time inside Embree alone" in line]
    assert line.endswith(": fast_good 50%, fast_noisy 50%, slow_good 50%, fast_unscored 50%"), line


def test_bench_rounds_keep_each_scenes_fastest_renders():
    """--rounds N: per scene the Whitted fields of its fastest render, the fastest Cycles time on its own,
    and every round's times listed; one round passes its records through."""
    sys.path.insert(0, str(BENCH))
    import run
    first = [{"scene": "a", "render_seconds": 5.0, "whitted_wall_seconds": 5.2, "embree_seconds": 2.0,
              "cycles_seconds": 3.0, "peak_rss_mb": 100},
             {"scene": "b", "render_seconds": 1.0, "whitted_wall_seconds": 1.1, "embree_seconds": 0.5,
              "cycles_seconds": None, "peak_rss_mb": 50}]
    second = [{"scene": "a", "render_seconds": 4.0, "whitted_wall_seconds": 4.1, "embree_seconds": 1.5,
               "cycles_seconds": 3.5, "peak_rss_mb": 120},
              {"scene": "b", "render_seconds": 1.5, "whitted_wall_seconds": 1.6, "embree_seconds": 0.7,
               "cycles_seconds": None, "peak_rss_mb": 60}]
    assert run.merge_rounds([first]) is first
    a, b = run.merge_rounds([first, second])
    assert (a["scene"], a["render_seconds"], a["embree_seconds"], a["peak_rss_mb"]) == ("a", 4.0, 1.5, 120)
    assert a["cycles_seconds"] == 3.0 and a["cycles_seconds_rounds"] == [3.0, 3.5]
    assert a["render_seconds_rounds"] == [5.0, 4.0] and a["rounds"] == 2
    assert (b["render_seconds"], b["cycles_seconds"], b["whitted_wall_seconds_rounds"]) == (1.0, None, [1.1, 1.6])
    assert first[0]["render_seconds"] == 5.0        # the round's own records are left as they were


def test_bench_memory_per_triangle_from_the_memory_rows():
    """Bytes per triangle come from the two memory_sphere rows (same small render, 10 k against 1 M
    triangles) when they are there, the engine's own peak from its start, less Embree's BVH; without
    them, from the glass_sphere rows."""
    sys.path.insert(0, str(BENCH))
    import report

    def row(scene, triangles, engine_peak, peak):
        return {"scene": scene, "triangles": triangles, "pixels": 100, "render_seconds": 1.0,
                "embree_seconds": 1.0, "whitted_wall_seconds": 1.0, "cycles_seconds": None, "export_seconds": 0.1,
                "peak_rss_mb": peak, "rss_before_render_mb": 300.0, "engine_rss_start_mb": 400.0,
                "engine_peak_rss_mb": engine_peak, "engine_export_peak_rss_mb": 450.0,
                "engine_rss_exported_mb": 420.0}

    extra = 1_000_000 - 10_000
    # the 1 M row's engine peak is 200 B/tri x the extra triangles higher: 200 - 70 (Embree's BVH) = 130
    small = row("memory_sphere_10k", 10_000, 500.0, 900.0)
    full = row("memory_sphere_1m", 1_000_000, 500.0 + 200 * extra / 2**20, 900.0 + 400 * extra / 2**20)
    noisy = [row("glass_sphere_10k", 10_000, 1500.0, 1500.0), row("glass_sphere_1m", 1_000_000, 1400.0, 1400.0)]
    [line] = [line for line in report.targets(noisy + [small, full]).splitlines() if line.startswith("bytes/triangle")]
    assert line.startswith("bytes/triangle beyond Embree's BVH, what Whitted's render adds (memory_sphere_1m minus "
                           "memory_sphere_10k, from its start to its peak, minus 70): 130 (target <= 150): met;"), line
    [process] = [line for line in report.targets([small, full]).splitlines() if "whole process" in line]
    assert ": 330 bytes/triangle beyond Embree's BVH" in process, process
    [line] = [line for line in report.targets(noisy).splitlines() if line.startswith("bytes/triangle")]
    assert "(glass_sphere_1m minus glass_sphere_10k," in line and line.endswith(
        f"{(-100 * 2**20 / extra) - 70:.0f} (target <= 150): met; of it the export peaks at 0 and keeps 0 "
        "(the tracer.Scene)"), line
    # Without the engine's own numbers the verdict is on what the render added to the process's RSS:
    # (peak - before) grew by 400 B/tri x the extra triangles: 400 - 70 = 330.
    bare = [{k: v for k, v in r.items() if not k.startswith("engine_")} for r in (small, full)]
    [line] = [line for line in report.targets(bare).splitlines() if line.startswith("bytes/triangle")]
    assert line.startswith("bytes/triangle beyond Embree's BVH, what the render adds to RSS (memory_sphere_1m minus "
                           "memory_sphere_10k, peak minus RSS before it, minus 70): 330 (target <= 150") and \
        line.endswith(": MISSED"), line


def test_bench_export_verdict_counts_each_mesh_once():
    """memory_sphere_1m exports glass_sphere_1m's mesh again: the two are one export's samples (rated by their
    mean time), not a second mesh whose slower sample alone decides the verdict."""
    sys.path.insert(0, str(BENCH))
    import report

    def row(scene, triangles, export_seconds):
        return {"scene": scene, "triangles": triangles, "pixels": 100, "render_seconds": 1.0, "embree_seconds": 1.0,
                "whitted_wall_seconds": 1.0, "cycles_seconds": None, "export_seconds": export_seconds,
                "peak_rss_mb": 500.0, "rss_before_render_mb": 300.0}

    # 1 M triangles in 0.125 s (8 M/s) and 0.25 s (4 M/s): 2 M triangles in 0.375 s = 5.3 M/s, met.
    rows = [row("glass_sphere_1m", 1_000_000, 0.125), row("memory_sphere_1m", 1_000_000, 0.25),
            row("glass_suzanne_1m", 1_000_000, 0.1)]
    [line] = [line for line in report.targets(rows).splitlines() if line.startswith("export triangles/s")]
    assert line == ("export triangles/s: glass_sphere_1m 5.3 M/s (their mean export time; each: glass_sphere_1m 8.0, "
                    "memory_sphere_1m 4.0), "
                    "glass_suzanne_1m 10.0 M/s (target >= 5 M/s): met"), line
    # a distinct mesh below the target still misses
    [line] = [line for line in report.targets(rows + [row("instances_1000", 1_280_000, 0.5)]).splitlines()
              if line.startswith("export triangles/s")]
    assert "instances_1000 2.6 M/s" in line and line.endswith(": MISSED"), line
    # Blender's lazy evaluation taking 0.25 s of 1 M triangles caps that mesh at 4 M/s whatever the conversion
    for r, lazy in zip(rows, (0.01, 0.01, 0.25)):
        r["blender_evaluation_seconds"] = lazy
    [line] = [line for line in report.targets(rows).splitlines() if "no conversion" in line]
    assert line.endswith("so no conversion meets it on: glass_suzanne_1m (at most 4.0 M/s)"), line


def test_bench_reference_keys_hash_only_the_scenes_own_builders():
    """A bench scene's cached Cycles reference is keyed by the source of the builders it calls (and its
    SCENES entry), so that editing another scene or adding a row keeps 75 minutes of references."""
    sys.path.insert(0, str(BENCH))
    import bench_scenes
    import inspect
    suzanne = bench_scenes.reference_source("glass_suzanne_1m")
    assert inspect.getsource(bench_scenes.glass_suzanne) in suzanne
    assert inspect.getsource(bench_scenes._classic) in suzanne
    for other in (bench_scenes.instances, bench_scenes.memory_sphere, bench_scenes.glass_sphere):
        assert inspect.getsource(other) not in suzanne
    # the entry's arguments are part of it: the 10 k and 100 k spheres differ
    assert bench_scenes.reference_source("glass_sphere_10k") != bench_scenes.reference_source("glass_sphere_100k")
    assert "glass_sphere(100_000)" in bench_scenes.reference_source("glass_sphere_100k")
    # every scene Cycles renders that is not one of make compare's has its builders listed
    raced = {name for name, (_, cycles, _) in bench_scenes.SCENES.items() if cycles}
    assert raced - set(bench_scenes.COMPARE_ROWS) == set(bench_scenes.REFERENCE_CODE)
    # a scene not listed hashes the whole file
    assert bench_scenes.reference_source("floor_8k_memory") == pathlib.Path(bench_scenes.__file__).read_text()


def test_bench_memory_row_traces_one_sample_without_refinement(whitted, user_resources, tmp_path):
    """The memory rows trace Samples 1 with no adaptive supersampling, so that 10 k and 1 M triangles
    trace the same small render and their difference in memory is the mesh's."""
    record_path = tmp_path / "record.json"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user_resources), WHITTED_SKIP_BUILD="1")
    finished = subprocess.run(
        [sys.executable, str(BENCH / "render_one.py"), "memory_sphere_10k", "--resolution", "64x36",
         "--out", str(tmp_path), "--record", str(record_path), "--no-images", "--numpy-limits"],
        env=env, capture_output=True, text=True, timeout=300, cwd=tempfile.gettempdir())
    assert finished.returncode == 0, finished.stdout[-2000:] + finished.stderr[-2000:]
    record = json.loads(record_path.read_text())
    assert record["scene"] == "memory_sphere_10k" and abs(record["triangles"] - (10_000 + 3_968 + 2)) <= 100
    assert record["samples"] == 1 and record["primary_rays"] == 64 * 36
    assert record["adaptive_primary_rays"] == 0 and record["adaptive_thread_seconds"] == 0
    assert record["whitted_image"] is None and record["cycles_seconds"] is None
    assert record["max_depth"] == 8 and record["roulette"] == 0.0    # --numpy-limits


def test_bench_judges_the_compiled_kernels_targets():
    """render / Embree against 1.5 on scenes of 100,000 triangles or more and 3 on the others; the speed-up
    over the baseline (numpy) version's render of the same scene; the kernels' cold and warm start."""
    sys.path.insert(0, str(BENCH))
    import report

    def row(scene, triangles, render, embree, baseline):
        return {"scene": scene, "triangles": triangles, "pixels": 100, "render_seconds": render,
                "embree_seconds": embree, "whitted_wall_seconds": render, "cycles_seconds": None,
                "export_seconds": 0.1, "baseline_render_seconds": baseline}

    rows = [row("big", 1_000_000, 1.4, 1.0, 3.0), row("small", 1_000, 2.9, 1.0, 6.0)]
    startup = {"cold": {"render_seconds": 19.0, "compile_seconds": 18.0}, "warm": {"render_seconds": 0.9}}
    lines = report.targets(rows, startup).splitlines()
    assert "render/embree on 100,000 triangles or more: big 1.40 (target <= 1.5): met" in lines
    assert "render/embree on the smaller scenes: small 2.90 (target <= 3.0): met" in lines
    [speed] = [line for line in lines if line.startswith("speed-up")]
    assert speed.endswith(": big 2.1x, small 2.1x (target >= 1.5x on every scene): met"), speed
    [start] = [line for line in lines if line.startswith("kernels' start-up")]
    assert "compiling 18.0 s (target <= 20 s): met" in start and start.endswith("(target <= 1 s): met"), start
    rows[1]["baseline_render_seconds"] = 3.0
    startup["warm"]["render_seconds"] = 1.2
    startup["compiling"] = {"render_seconds": 52.0, "compile_seconds": 50.5}
    lines = report.targets(rows + [row("slow", 200_000, 1.6, 1.0, 3.0)], startup).splitlines()
    [start] = [line for line in lines if line.startswith("kernels' start-up")]
    assert "without the zip's compiled kernels (other platforms, CPUs below x86-64-v3) first render 52.0 s, of it " \
           "compiling 50.5 s: MISSED; warm" in start, start
    assert "render/embree on 100,000 triangles or more: big 1.40, slow 1.60 (target <= 1.5): MISSED" in lines
    assert any(line.startswith("speed-up") and line.endswith("MISSED") for line in lines)
    assert any(line.startswith("kernels' start-up") and line.endswith("(target <= 1 s): MISSED") for line in lines)
    assert "x numpy" in report.table([dict(r, width=10, height=10, samples=1, rays=1, peak_rss_mb=1) for r in rows])
    # with this version's render at the numpy tracer's ray-tree limits, the speed-up is the same image's; the
    # speed-up at each version's defaults is listed after it
    rows = [dict(row("big", 1_000_000, 2.0, 1.0, 3.0), limits_render_seconds=1.5),
            dict(row("small", 1_000, 2.9, 1.0, 6.0), limits_render_seconds=2.0)]
    lines = report.targets(rows, None).splitlines()
    [speed] = [line for line in lines if line.startswith("speed-up")]
    assert "Max Depth 8 and no Roulette: the same image): big 2.0x, small 3.0x (target >= 1.5x on every " \
           "scene): met" in speed, speed
    assert any(line.endswith("is more work): big 1.5x, small 2.1x") for line in lines), lines


def test_bench_numpy_limits_set_what_the_scene_leaves_at_the_default():
    """render_one.py --numpy-limits: Max Depth 8 where the scene keeps 64 (a scene's own depth stays), Roulette
    off always: the numpy tracer's ray tree, which had no Roulette and Max Depth 8 by default."""
    sys.path.insert(0, str(BENCH))
    import render_one
    default, shallow = types.SimpleNamespace(max_depth=64, roulette=0.01), types.SimpleNamespace(max_depth=0,
                                                                                                roulette=0.01)
    render_one.numpy_limits(default)
    render_one.numpy_limits(shallow)
    assert (default.max_depth, default.roulette) == (8, 0.0)
    assert (shallow.max_depth, shallow.roulette) == (0, 0.0)
