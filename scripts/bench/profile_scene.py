"""Where the tracer's time goes on one benchmark scene: export it with Blender (the whitted.export_scene
operator, as File > Export does), then run tracer.render under cProfile in this plain Python process.

    .venv/bin/python scripts/bench/profile_scene.py glass_sphere_1m --zip dist/whitted-0.1.0-linux_x64.zip

cProfile only sees the thread that enables it, and the tracer renders tiles on a thread pool, so every
tile runs under its own profiler here and the statistics are merged at the end.
"""
import argparse
import cProfile
import os
import pathlib
import pstats
import shutil
import subprocess
import sys
import tempfile
import threading
import time

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]

EXPORT = """
import sys, bpy
sys.path.insert(0, {here!r})
result = bpy.ops.extensions.package_install_files(repo="user_default", filepath={zip!r}, enable_on_install=True)
assert result == {{"FINISHED"}}, result
import bench_scenes
bench_scenes.build({scene!r})
result = bpy.ops.whitted.export_scene(filepath={npz!r})
assert result == {{"FINISHED"}}, result
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene")
    parser.add_argument("--zip", required=True)
    parser.add_argument("--npz", help="use (or keep) the exported scene here")
    parser.add_argument("--top", type=int, default=30)
    parser.add_argument("--stats", help="write the merged pstats here")
    parser.add_argument("--lines", action="store_true",
                        help="sample the tracer's source lines every millisecond instead of cProfile")
    arguments = parser.parse_args()

    npz = pathlib.Path(arguments.npz or tempfile.gettempdir() + f"/whitted-{arguments.scene}.npz").resolve()
    if not npz.is_file():
        user_folder = tempfile.mkdtemp(prefix="whitted-profile-user-")
        try:
            code = EXPORT.format(here=str(HERE), zip=str(pathlib.Path(arguments.zip).resolve()),
                                 scene=arguments.scene, npz=str(npz))
            subprocess.run([sys.executable, "-c", code], check=True, cwd=tempfile.gettempdir(),
                           env=dict(os.environ, BLENDER_USER_RESOURCES=user_folder))
        finally:
            shutil.rmtree(user_folder, ignore_errors=True)

    sys.path.insert(0, str(REPO))
    import tracer
    from tracer import integrator

    scene = tracer.Scene.load(str(npz))
    profiles, lock = [], threading.Lock()
    def profiled(step):
        def run(*args, **kwargs):
            profile = cProfile.Profile()
            try:
                return profile.runcall(step, *args, **kwargs)
            finally:
                with lock:
                    profiles.append(profile)
        return run

    if arguments.lines:
        sampler = LineSampler(REPO / "tracer")
        sampler.start()
    else:
        # a tile's two steps (its camera samples, its adaptive supersampling), each under its own profiler
        integrator._render_tile = profiled(integrator._render_tile)
        integrator._adaptive_pass = profiled(integrator._adaptive_pass)
    started = time.perf_counter()
    result = tracer.render(scene)
    wall = time.perf_counter() - started
    if arguments.lines:
        sampler.stop()
        sampler.report(arguments.top)
        return
    stats = result.stats
    print(f"{arguments.scene}: {scene.mesh.triangle_count:,} triangles, {scene.camera.width}x{scene.camera.height}, "
          f"{stats['rays']:,} rays; render {stats['render_seconds']:.2f} s (wall {wall:.2f} s under cProfile), "
          f"embree {stats['embree_seconds']:.2f} s (BVH build {stats['embree_build_seconds']:.2f} s, queries "
          f"{stats['embree_thread_seconds']:.2f} thread-s, "
          f"{stats['threads']} threads)")
    merged = pstats.Stats(profiles[0])
    for profile in profiles[1:]:
        merged.add(profile)
    if arguments.stats:
        merged.dump_stats(arguments.stats)
    print("\nthread-seconds by own time (tottime), all tiles:")
    merged.sort_stats("tottime").print_stats(arguments.top)
    print("\nby cumulative time:")
    merged.sort_stats("cumulative").print_stats(arguments.top)


class LineSampler(threading.Thread):
    """Every `interval` seconds, the innermost frame inside `folder` of every other thread: a statistical
    line profile (a line inside an embreex call counts as that call's line)."""

    def __init__(self, folder, interval=0.001):
        super().__init__(daemon=True)
        self.folder, self.interval = str(folder), interval
        self.caller = threading.get_ident()   # the thread that waits for the tiles: not work
        self.counts, self.samples, self.running = {}, 0, True

    def run(self):
        me = threading.get_ident()
        while self.running:
            for thread, frame in sys._current_frames().items():
                if thread in (me, self.caller):
                    continue
                while frame is not None and not frame.f_code.co_filename.startswith(self.folder):
                    frame = frame.f_back
                if frame is not None:
                    key = (pathlib.Path(frame.f_code.co_filename).name, frame.f_lineno, frame.f_code.co_name)
                    self.counts[key] = self.counts.get(key, 0) + 1
                    self.samples += 1
            time.sleep(self.interval)

    def stop(self):
        self.running = False
        self.join()

    def report(self, top):
        import linecache
        functions = {}
        for (name, _line, function), count in self.counts.items():
            functions[(name, function)] = functions.get((name, function), 0) + count
        print(f"\n{self.samples} samples of the tile threads; share by function (own lines only):")
        for (name, function), count in sorted(functions.items(), key=lambda item: -item[1])[:top // 2]:
            print(f"{100 * count / max(self.samples, 1):5.1f}%  {name} {function}")
        print("\nshare by line, file:line function: source")
        for (name, line, function), count in sorted(self.counts.items(), key=lambda item: -item[1])[:top]:
            source = linecache.getline(str(REPO / "tracer" / name), line).strip()
            print(f"{100 * count / max(self.samples, 1):5.1f}%  {name}:{line} {function}: {source[:90]}")


if __name__ == "__main__":
    main()
