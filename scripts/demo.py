"""make demo: install the built extension into a throwaway Blender user folder, build the demo scene,
render out/demo.png through Blender with WHITTED, and out/demo_depth_strip.png (max depth 0, 1, 2, 8).

    .venv/bin/python scripts/demo.py --zip dist/whitted-0.1.0-linux_x64.zip --out out
"""
import argparse
import pathlib
import sys
import time

STRIP_DEPTHS = (0, 1, 2, 8)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True, help="the linux-x64 extension zip (make extension)")
    parser.add_argument("--out", default="out", help="output folder")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--samples", type=int, help="N: N x N samples per pixel (default: the add-on's Samples)")
    arguments = parser.parse_args()
    out = pathlib.Path(arguments.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    package = pathlib.Path(arguments.zip).resolve()

    # The extension goes into a throwaway Blender user folder (removed afterwards), so the demo never
    # touches the user's own Blender setup; scripts/compare/blender_env.py does that for every script.
    scripts = pathlib.Path(__file__).resolve().parent
    sys.path[:0] = [str(scripts), str(scripts / "compare")]
    import blender_env

    with blender_env.installed(package) as bpy:
        import demo_scene  # imports bpy: only once blender_env has pointed Blender at the throwaway folder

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
