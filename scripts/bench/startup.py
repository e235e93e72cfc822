"""The kernels' start-up, as a user meets it: one fresh Blender process renders the demo scene at 160 x 90
(Samples 1) and prints a JSON line: its first render's wall time (bpy.ops.render.render), of it the time the
engine spent compiling (or loading) the kernels, and the whole process from its start.

    BLENDER_USER_RESOURCES=<folder with the extension installed> .venv/bin/python scripts/bench/startup.py

Run twice by scripts/bench/run.py in a fresh install: the first run finds an empty kernel cache (compile +
render: the cold start), the second the cache the first left (the warm start).
"""
import json
import pathlib
import sys
import time

STARTED = time.perf_counter()
ENGINE_MODULE = "bl_ext.user_default.whitted.addon.engine"


def main():
    import bpy
    import importlib
    scripts = pathlib.Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(scripts))
    sys.path.insert(0, str(scripts / "compare"))
    import blender_env
    import demo_scene

    blender_env.load_user_preferences(bpy)
    engine = importlib.import_module(ENGINE_MODULE)
    scene = demo_scene.build(width=160, height=90, samples=1)
    began = time.perf_counter()
    if bpy.ops.render.render(write_still=False) != {"FINISHED"}:
        sys.exit("startup: the render failed")
    render_seconds = time.perf_counter() - began
    stats = engine.last_render_stats
    print(json.dumps({"render_seconds": render_seconds, "compile_seconds": stats.get("compile_seconds", 0.0),
                      "tracer_seconds": stats.get("render_seconds"), "process_seconds": time.perf_counter() - STARTED}))


if __name__ == "__main__":
    main()
