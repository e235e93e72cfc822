"""Where the tracer's time goes on one benchmark scene: export it with Blender (the whitted.export_scene
operator, as File > Export does), then run tracer.render under cProfile in this plain Python process.

    .venv/bin/python scripts/bench/profile_scene.py glass_sphere_1m --zip dist/whitted-0.1.0-linux_x64.zip

With --depths it counts instead of profiling: each pass's hits, and the shadow rays and rays they send, by
the hits' specular depth (how deep the ray trees go, and where their rays are).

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
    parser.add_argument("--depths", action="store_true",
                        help="count hits, shadow rays and the rays sent on by pass and specular depth instead")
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

    if arguments.depths:
        counter = DepthCounter(integrator)
    elif arguments.lines:
        sampler = LineSampler(REPO / "tracer")
        sampler.start()
    else:
        # a tile's two steps (its camera samples, its adaptive supersampling), each under its own profiler
        integrator._render_tile = profiled(integrator._render_tile)
        integrator._adaptive_pass = profiled(integrator._adaptive_pass)
    started = time.perf_counter()
    result = tracer.render(scene)
    wall = time.perf_counter() - started
    if arguments.depths:
        counter.report(result.stats)
        return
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


class DepthCounter:
    """Wraps the shading kernel as the integrator calls it (one chunk of hits at a time, all of one bounce)
    and a tile's two passes, to count per pass and specular depth (RayQueue.depth: the mirror and glass
    bounces above the hit) the hits, the shadow rays and emitter probes they add and the rays they send on.
    A chunk counts at its first hit's depth: exact but where rays through alpha surfaces (which keep their
    depth) share a bounce with rays that reflected."""

    DEPTHS = (1, 2, 4, 8, 16, 32, 64)

    def __init__(self, integrator):
        from tracer import shading
        self.counts, self.lock, self.local = {}, threading.Lock(), threading.local()
        shade = shading.shade

        def counted(*args):
            rays, rows, count, cursor = args[3], args[4], args[7], args[-1]
            spawned = int(cursor[2])
            shade(*args)
            key = (getattr(self.local, "name", "?"), int(rays.depth[rows[0]]))
            with self.lock:
                row = self.counts.setdefault(key, [0, 0, 0])
                row[0] += count
                row[1] += int(cursor[0]) + int(cursor[1])
                row[2] += int(cursor[2]) - spawned
        shading.shade = counted
        for name, attribute in (("first pass", "_render_tile"), ("adaptive pass", "_adaptive_pass")):
            setattr(integrator, attribute, self._named(name, getattr(integrator, attribute)))

    def _named(self, name, step):
        def run(*args, **kwargs):
            self.local.name = name
            return step(*args, **kwargs)
        return run

    def report(self, stats):
        print(f"{stats['rays']:,} rays ({stats['primary_rays']:,} camera, {stats['secondary_rays']:,} "
              f"secondary, {stats['shadow_rays']:,} shadow), {stats['refined_pixels']:,} pixels refined")
        for name in ("first pass", "adaptive pass"):
            rows = {depth: row for (kind, depth), row in self.counts.items() if kind == name}
            if not rows:
                continue
            hits = sum(row[0] for row in rows.values())
            total = sum(row[0] + row[1] for row in rows.values())
            print(f"\n{name}: {hits:,} hits, {total - hits:,} shadow rays; the share at specular depth >= d")
            print("  of the hits:              " + "  ".join(
                f">={d}: {sum(r[0] for k, r in rows.items() if k >= d) / hits:5.1%}" for d in self.DEPTHS))
            print("  of hits and shadow rays:  " + "  ".join(
                f">={d}: {sum(r[0] + r[1] for k, r in rows.items() if k >= d) / total:5.1%}" for d in self.DEPTHS))
            print("  depth        hits  shadow rays   rays sent")
            # depths 0-7 one by one, then doubling bands 8-15, 16-31, ... and whatever lies beyond the last
            bands = [(d, d) for d in range(8)] + [(lo, 2 * lo - 1) for lo in self.DEPTHS if lo >= 8]
            for lo, hi in bands + [(2 * self.DEPTHS[-1], max(max(rows), 2 * self.DEPTHS[-1]))]:
                band = [row for depth, row in rows.items() if lo <= depth <= hi]
                if band:
                    hits, shadows, sent = (sum(column) for column in zip(*band))
                    label = str(lo) if lo == hi else f"{lo}-{hi}"
                    print(f"  {label:>7} {hits:11,} {shadows:12,} {sent:11,}")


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
