"""Command line: python -m tracer render scene.npz -o out.exr [--samples N ...]"""
import argparse
import dataclasses
import sys
import time

from .scene import Scene, SceneError, Settings


def _progress_bar(stream):
    started = time.perf_counter()

    def show(fraction):
        width = 30
        filled = int(round(fraction * width))
        elapsed = time.perf_counter() - started
        stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {fraction * 100:5.1f}%  {elapsed:6.1f}s")
        if fraction >= 1:
            stream.write("\n")
        stream.flush()

    return show


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m tracer", description="Whitted ray tracer (numpy + Embree).")
    commands = parser.add_subparsers(dest="command", required=True)
    render = commands.add_parser("render", help="render a scene saved with Scene.save or Blender's Whitted export")
    render.add_argument("scene", help="scene file (.npz)")
    render.add_argument("-o", "--output", required=True, help="output image: .exr (linear float) or .png (sRGB)")
    defaults = Settings()
    render.add_argument("--samples", type=int, help=f"N: N x N samples per pixel (scene's, default {defaults.samples})")
    render.add_argument("--max-depth", type=int, help=f"reflection/refraction depth (default {defaults.max_depth})")
    render.add_argument("--min-contribution", type=float,
                        help=f"drop rays whose throughput is below this (default {defaults.min_contribution})")
    render.add_argument("--fresnel", choices=["EXACT", "SCHLICK"], type=str.upper, help="Fresnel model")
    render.add_argument("--shadows", choices=["on", "off"], help="trace shadow rays")
    render.add_argument("--filter-width", type=float, help="Blackman-Harris filter width in pixels (default 1.5)")
    render.add_argument("--threads", type=int, help="worker threads (0 = one per core)")
    render.add_argument("--tile-size", type=int,
                        help="largest tile side in pixels (smaller on frames too small for 8 tiles per thread, "
                             "down to 64)")
    render.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    from . import imageio
    from .integrator import render
    from .warmup import kernels_ready, warm_up

    try:
        scene = Scene.load(args.scene)
        overrides = {"samples": args.samples, "max_depth": args.max_depth, "min_contribution": args.min_contribution,
                     "fresnel": args.fresnel, "filter_width": args.filter_width, "threads": args.threads,
                     "tile_size": args.tile_size,
                     "shadows": None if args.shadows is None else args.shadows == "on"}
        settings = dataclasses.replace(scene.settings, **{k: v for k, v in overrides.items() if v is not None})
        if not args.output.lower().endswith((".exr", ".png")):
            raise SceneError(f"{args.output}: unsupported output type (use .exr or .png)")
        progress = None if args.quiet else _progress_bar(sys.stderr)
        if not kernels_ready():
            if not args.quiet:
                print("compiling the kernels, once (they are cached for the next renders) ...", file=sys.stderr)
            warm_up()
        result = render(scene, settings, progress=progress)
        imageio.write_image(args.output, result.combined)
    except (SceneError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    stats = result.stats
    if not args.quiet:
        print(f"{args.output}: {scene.camera.width} x {scene.camera.height}, {stats['rays']:,} rays in "
              f"{stats['render_seconds']:.2f} s", file=sys.stderr)
    if stats["dropped_triangles"]:
        print(f"warning: {stats['dropped_triangles']} degenerate or non-finite triangles were dropped", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
