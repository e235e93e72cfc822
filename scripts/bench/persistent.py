"""Persistent Data and the Rendered viewport, measured (issue 18): not a test, numbers to read.

    .venv/bin/python scripts/bench/persistent.py --zip dist/whitted-0.1.0-linux_x64.zip [--triangles 1000000]

Builds the classic scene with a glass sphere of --triangles triangles, animates the camera and the mirror
sphere over frames 1-10, and renders the ten frames (160 x 90, one sample: the export and BVH are what is
measured) with Persistent Data off and on, each in a fresh Blender process with the extension installed in
a throwaway user folder. Per frame it prints the export and BVH seconds and the process's memory. Then, in
the viewport's worker (viewport.ViewportRenderer, no window needed), the time from a view change to the coarse
image and from a change to the running pass's stop (the cancel latency).
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
INSTALL = """
import sys, bpy
result = bpy.ops.extensions.package_install_files(repo="user_default", filepath=sys.argv[1], enable_on_install=True)
if result != {"FINISHED"}:
    sys.exit(f"installing {sys.argv[1]} failed: {result}")
bpy.ops.wm.save_userpref()
"""

# Run in the fresh process: argv = persistent (0/1), triangles, record path.
ANIMATION = r"""
import json, pathlib, sys, time
sys.path.insert(0, %(here)r)
sys.path.insert(0, str(pathlib.Path(%(here)r).parent / "compare"))
import bpy, blender_env
blender_env.load_user_preferences(bpy)
import bench_scenes
persistent, triangles, record = bool(int(sys.argv[1])), int(sys.argv[2]), sys.argv[3]

def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0

scene = bench_scenes.glass_sphere(triangles)
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 160, 90, 100
scene.whitted.samples, scene.whitted.adaptive_threshold, scene.whitted.env_samples = 1, 0.0, 1
mirror, camera = bpy.data.objects["Mirror Sphere"], bpy.data.objects["Camera"]
for frame in (1, 10):
    scene.frame_set(frame)
    mirror.location.x += 0.0 if frame == 1 else 0.5
    mirror.keyframe_insert("location")
    camera.location.z += 0.0 if frame == 1 else 0.4
    camera.keyframe_insert("location")
scene.frame_start, scene.frame_end = 1, 10
scene.render.use_persistent_data = persistent
from bl_ext.user_default.whitted.addon import engine
rows = []
before = rss()
for frame in range(1, 11):
    scene.frame_set(frame)
    started = time.perf_counter()
    assert bpy.ops.render.render() == {"FINISHED"}
    stats = dict(engine.last_render_stats)
    bvh = stats["persistent_bvh_seconds"] if persistent else stats["embree_build_seconds"]
    rows.append(dict(frame=frame, export=stats["export_seconds"], bvh=bvh, total=time.perf_counter() - started,
                     changes=stats.get("persistent_changes"), rss=rss(),
                     context=(stats.get("persistent_counts") or {}).get("context_seconds")))
# what the engine keeps: frame 10 once more without Persistent Data (which drops what was kept), the freed
# heap handed back to the system (malloc_trim) so that RSS shows it
import ctypes, gc
def trimmed_rss():
    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    return rss()
kept = trimmed_rss()
scene.render.use_persistent_data = False
assert bpy.ops.render.render() == {"FINISHED"}
json.dump(dict(rows=rows, rss_before=before, rss_after_frames=kept, rss_after_release=trimmed_rss()),
          open(record, "w"))
"""

VIEWPORT = r"""
import json, pathlib, sys, time
sys.path.insert(0, %(here)r)
sys.path.insert(0, str(pathlib.Path(%(here)r).parent / "compare"))
import bpy, blender_env
blender_env.load_user_preferences(bpy)
import bench_scenes
import numpy as np
triangles, record = int(sys.argv[1]), sys.argv[2]
scene = bench_scenes.glass_sphere(triangles)
from bl_ext.user_default.whitted.addon import properties, sync, viewport
width, height = 800, 450
depsgraph = bpy.context.evaluated_depsgraph_get()
camera_object = bpy.data.objects["Camera"].evaluated_get(depsgraph)

def view(shift):
    projection = np.array(camera_object.calc_matrix_camera(depsgraph, x=width, y=height))
    view_matrix = np.array(camera_object.matrix_world.normalized().inverted())
    projection[0, 2] += shift   # an offset of the view: its camera changes, nothing is re-exported
    settings = properties.settings_from_scene(scene, bpy.context.view_layer)
    return viewport.View(viewport.view_camera(projection, view_matrix, width, height), (0, 0, width, height),
                         settings, 4)

renderer = viewport.ViewportRenderer()
started = time.perf_counter()
renderer.reset(*sync.SceneSync(print).full(depsgraph, with_camera=False))
renderer.set_view(view(0.0))
def wait(condition, timeout=600):
    deadline = time.perf_counter() + timeout
    while not condition():
        assert time.perf_counter() < deadline
        time.sleep(0.001)
wait(lambda: renderer.passes_done >= 1)
first = time.perf_counter() - started
coarse, cancels = [], []
for step in range(1, 9):
    time.sleep(0.3)      # in the middle of a full-resolution pass
    count = len(renderer.timings)
    version = renderer.version
    changed = time.perf_counter()
    renderer.set_view(view(0.01 * step))
    wait(lambda: any(kind == "coarse" for kind, _ in renderer.timings[count:]))
    coarse.append(time.perf_counter() - changed)
    cancels += [seconds for kind, seconds in renderer.timings[count:] if kind == "cancel"]
# edits: the mirror sphere moves (a move for the session, then a context rebuild)
from bl_ext.user_default.whitted.addon.sync import Change
key = ("object", "Mirror Sphere")
matrix = np.array(bpy.data.objects["Mirror Sphere"].matrix_world)
edits = []
for step in range(1, 5):
    time.sleep(0.3)
    count = len(renderer.timings)
    matrix[0, 3] += 0.05
    changed = time.perf_counter()
    renderer.push([Change("move", key, matrix.copy())])
    wait(lambda: any(kind == "coarse" for kind, _ in renderer.timings[count:]))
    edits.append(time.perf_counter() - changed)
    cancels += [seconds for kind, seconds in renderer.timings[count:] if kind == "cancel"]
wait(lambda: not renderer.busy)
idle_cpu = time.process_time(); time.sleep(1.0); idle_cpu = time.process_time() - idle_cpu
renderer.stop()
json.dump(dict(first_image=first, coarse=coarse, edits=edits, cancels=cancels, idle_cpu_seconds_per_second=idle_cpu,
               timings=renderer.timings[-12:]), open(record, "w"))
"""


def run(code, arguments, env):
    result = subprocess.run([sys.executable, "-c", code] + arguments, env=env, capture_output=True, text=True)
    if result.returncode:
        sys.exit(f"bench: failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True)
    parser.add_argument("--triangles", type=int, default=1_000_000)
    parser.add_argument("--json", default="out/bench_persistent.json")
    arguments = parser.parse_args()
    user = tempfile.mkdtemp(prefix="whitted-bench-user-")
    env = dict(os.environ, BLENDER_USER_RESOURCES=user, WHITTED_MEASURE_MEMORY="1")
    run(INSTALL, [str(pathlib.Path(arguments.zip).resolve())], env)
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        for persistent in (0, 1):
            record = os.path.join(folder, f"animation{persistent}.json")
            run(ANIMATION % dict(here=str(HERE)), [str(persistent), str(arguments.triangles), record], env)
            results["persistent" if persistent else "fresh"] = json.load(open(record))
        record = os.path.join(folder, "viewport.json")
        run(VIEWPORT % dict(here=str(HERE)), [str(arguments.triangles), record], env)
        results["viewport"] = json.load(open(record))
    pathlib.Path(arguments.json).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(arguments.json).write_text(json.dumps(results, indent=1))
    for name in ("fresh", "persistent"):
        rows = results[name]["rows"]
        first = rows[0]["export"] + rows[0]["bvh"]
        later = [row["export"] + row["bvh"] for row in rows[1:]]
        print(f"{name}: frame 1 export + BVH {first:.3f} s; frames 2-10 mean {sum(later) / len(later):.4f} s, "
              f"max {max(later):.4f} s = {100 * max(later) / first:.1f} % of frame 1")
        for row in rows:
            print(f"  frame {row['frame']:2d}: export {row['export']:.4f} s, BVH {row['bvh']:.4f} s, render call "
                  f"{row['total']:.3f} s, RSS {row['rss']:.0f} MB, changes {row['changes']}, context {row['context']}")
        print(f"  RSS before frame 1 {results[name]['rss_before']:.0f} MB, after frame 10 "
              f"{results[name]['rss_after_frames']:.0f} MB, after frame 10 again without Persistent Data "
              f"{results[name]['rss_after_release']:.0f} MB (malloc_trim before each)")
    view = results["viewport"]
    print(f"viewport: first full-resolution pass {view['first_image']:.2f} s after the first export")
    print("  view change to coarse image (ms): " + ", ".join(f"{s * 1000:.0f}" for s in view["coarse"]))
    print("  edit (a move) to coarse image (ms): " + ", ".join(f"{s * 1000:.0f}" for s in view["edits"]))
    print("  cancel latency (ms): " + ", ".join(f"{s * 1000:.0f}" for s in view["cancels"]))
    print(f"  CPU when done: {view['idle_cpu_seconds_per_second']:.3f} s per s")

if __name__ == "__main__":
    main()
