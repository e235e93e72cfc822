"""The README's two pictures: docs/images/demo.png (make demo's render) and docs/images/compare-strip.png
(Whitted | Cycles | FLIP of the demo scene, by the add-on's own Compare with Cycles operator).

    make demo
    .venv/bin/python scripts/readme_pictures.py --zip dist/whitted-0.1.0-linux_x64.zip

It reads out/demo.png and out/demo.blend (make demo writes them), installs the zip into a throwaway Blender
user folder (scripts/compare/blender_env.py), opens the demo scene, runs bpy.ops.whitted.compare_with_cycles()
at a small size into out/readme/ and labels its three PNGs. Each committed PNG is kept under --max-kb,
downscaled if it must be. A few minutes: the first Whitted render compiles the kernels, Cycles renders 256
samples.
"""
import argparse
import io
import json
import pathlib
import sys

SCRIPTS = pathlib.Path(__file__).resolve().parent
REPO = SCRIPTS.parent


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True, help="the linux-x64 extension zip (make extension)")
    parser.add_argument("--demo", default="out", help="the folder make demo wrote demo.png and demo.blend to")
    parser.add_argument("--out", default="out/readme", help="the comparison's output folder")
    parser.add_argument("--images", default=str(REPO / "docs" / "images"), help="where the committed PNGs go")
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=270)
    parser.add_argument("--samples", type=int, default=256, help="Cycles samples per pixel")
    parser.add_argument("--max-kb", type=int, default=300, help="largest size of each committed PNG")
    arguments = parser.parse_args()
    demo = pathlib.Path(arguments.demo).resolve()
    out = pathlib.Path(arguments.out).resolve()
    images = pathlib.Path(arguments.images).resolve()
    images.mkdir(parents=True, exist_ok=True)
    for needed in (demo / "demo.png", demo / "demo.blend"):
        if not needed.is_file():
            sys.exit(f"{needed} is missing: run make demo first")

    from PIL import Image
    save_small(Image.open(demo / "demo.png"), images / "demo.png", arguments.max_kb)

    sys.path[:0] = [str(SCRIPTS), str(SCRIPTS / "compare")]
    import blender_env
    from strip import labelled_strip

    with blender_env.installed(arguments.zip) as bpy:
        bpy.ops.wm.open_mainfile(filepath=str(demo / "demo.blend"))
        scene = bpy.context.scene
        scene.render.resolution_x, scene.render.resolution_y = arguments.width, arguments.height
        scene.render.resolution_percentage = 100
        result = bpy.ops.whitted.compare_with_cycles(samples=arguments.samples, output_folder=str(out))
        if result != {"FINISHED"}:
            sys.exit(f"Compare with Cycles: {result}")
        numbers = json.loads(scene.whitted.comparison.json)
    if not numbers["flip_available"]:
        sys.exit(f"no FLIP: {numbers['message']}")
    files = numbers["files"]
    panels = [Image.open(out / files[label]) for label in ("Whitted", f"Cycles {arguments.samples}", "FLIP")]
    labels = [f"Whitted ({numbers['whitted_settings']['samples']}x{numbers['whitted_settings']['samples']} samples)",
              f"Cycles {arguments.samples} samples", f"FLIP {numbers['flip']:.4f}"]
    strip = labelled_strip(panels, labels, out / "labelled_strip.png")
    save_small(strip, images / "compare-strip.png", arguments.max_kb)
    print(f"readme_pictures: FLIP {numbers['flip']:.4f}, PSNR {numbers['psnr']:.2f} dB, brightness "
          f"{numbers['brightness_ratio']:.3f}, Whitted {numbers['whitted_seconds']:.1f} s (compiling "
          f"{numbers['whitted_compile_seconds']:.1f} s of it), Cycles {numbers['cycles_seconds']:.1f} s")


def save_small(image, path, max_kb):
    """Save image as an optimised PNG, downscaled by steps of 0.8 until it is at most max_kb kilobytes."""
    from PIL import Image
    image = image.convert("RGB")
    while True:
        buffer = io.BytesIO()
        image.save(buffer, "PNG", optimize=True)
        if buffer.tell() <= max_kb * 1024 or image.width < 64:
            break
        image = image.resize((round(image.width * 0.8), round(image.height * 0.8)), Image.LANCZOS)
    path.write_bytes(buffer.getvalue())
    print(f"readme_pictures: {path} ({image.width} x {image.height}, {buffer.tell() // 1024} KB)")


if __name__ == "__main__":
    main()
