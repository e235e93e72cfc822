"""make demo: install the built extension into a throwaway Blender user folder, build the demo scene,
render out/demo.png through Blender with WHITTED, and out/demo_depth_strip.png (max depth 0, 1, 2, 8).

    .venv/bin/python scripts/demo.py --zip dist/whitted-0.1.0-linux_x64.zip --out out
"""
import argparse
import os
import pathlib
import shutil
import sys
import tempfile
import time

STRIP_DEPTHS = (0, 1, 2, 8)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True, help="the linux-x64 extension zip (make extension)")
    parser.add_argument("--out", default="out", help="output folder")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--samples", type=int, default=3, help="N: N x N samples per pixel (the default, 3)")
    arguments = parser.parse_args()
    out = pathlib.Path(arguments.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    package = pathlib.Path(arguments.zip).resolve()

    # Blender reads its user folder when bpy is imported: point it at a throwaway one first, so the demo
    # never touches the user's own Blender setup.
    user_folder = tempfile.mkdtemp(prefix="whitted-demo-user-")
    os.environ["BLENDER_USER_RESOURCES"] = user_folder
    try:
        import bpy
        result = bpy.ops.extensions.package_install_files(repo="user_default", filepath=str(package),
                                                          enable_on_install=True)
        if result != {"FINISHED"}:
            sys.exit(f"demo: installing {package} failed: {result}")
        sys.path.insert(0, str(pathlib.Path(__file__).parent))
        import demo_scene

        scene = demo_scene.build(arguments.width, arguments.height, arguments.samples)
        bpy.ops.wm.save_as_mainfile(filepath=str(out / "demo.blend"))
        render_still(bpy, scene, out / "demo.png")

        frames = []
        for depth in STRIP_DEPTHS:
            scene.whitted.max_depth = depth
            frames.append(render_still(bpy, scene, out / f"demo_depth_{depth}.png"))
        write_strip(frames, [f"max depth {depth}" for depth in STRIP_DEPTHS], out / "demo_depth_strip.png")
        for frame in frames:
            frame.unlink()
    finally:
        shutil.rmtree(user_folder, ignore_errors=True)


def render_still(bpy, scene, path):
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    print(f"demo: {path.name} ({scene.render.resolution_x} x {scene.render.resolution_y}, "
          f"max depth {scene.whitted.max_depth}) in {time.perf_counter() - started:.1f} s")
    return path


def write_strip(paths, labels, target):
    """The images side by side, each with its label in a band above it."""
    from PIL import Image

    from strip import labelled_strip
    labelled_strip([Image.open(path) for path in paths], labels, target)
    print(f"demo: {target}")


if __name__ == "__main__":
    main()
