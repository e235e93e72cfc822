"""Command line: python -m tracer render scene.npz -o out.exr [--samples N ...]
              python -m tracer trace-pixel scene.npz X Y [--sample K] [--json tree.json]"""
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
    _add_tree_settings(render)
    render.add_argument("--filter-width", type=float, help="Blackman-Harris filter width in pixels (default 1.5)")
    render.add_argument("--threads", type=int, help="worker threads (0 = one per core)")
    render.add_argument("--tile-size", type=int,
                        help="largest tile side in pixels (smaller on frames too small for 8 tiles per thread, "
                             "down to 64)")
    render.add_argument("--quiet", action="store_true", help="no progress bar")
    trace = commands.add_parser("trace-pixel", help="print the ray tree of one camera sample of a pixel "
                                                    "(docs/ray-tree.md)")
    trace.add_argument("scene", help="scene file (.npz)")
    trace.add_argument("x", type=int, help="pixel column, from the left")
    trace.add_argument("y", type=int, help="pixel row, from the top (as an image viewer counts)")
    trace.add_argument("--sample", type=int, help="which of the pixel's Samples x Samples stratified camera samples "
                                                  "(default: a ray through the pixel's centre)")
    trace.add_argument("--json", help="also write the tree as JSON to this file")
    trace.add_argument("--every-shadow-ray", action="store_true",
                       help="one line per shadow ray (default: a hit's rays to one light on one line)")
    trace.add_argument("--table", action="store_true", help="also print a table with one row per ray")
    _add_tree_settings(trace)
    return parser


def _add_tree_settings(parser):
    """The overrides of the scene's settings both commands take."""
    defaults = Settings()
    parser.add_argument("--samples", type=int, help=f"N: N x N samples per pixel (scene's, default {defaults.samples})")
    parser.add_argument("--max-depth", type=int, help=f"reflection/refraction depth (default {defaults.max_depth})")
    parser.add_argument("--min-contribution", type=float,
                        help=f"drop rays whose throughput is below this (default {defaults.min_contribution})")
    parser.add_argument("--roulette", type=float,
                        help="below this throughput a ray goes on with probability throughput / this, carrying "
                             f"this (Russian roulette; 0 = off; default {defaults.roulette})")
    parser.add_argument("--fresnel", choices=["EXACT", "SCHLICK"], type=str.upper, help="Fresnel model")
    parser.add_argument("--shadows", choices=["on", "off"], help="trace shadow rays")


def _settings(scene, args):
    """The scene's settings with the command line's overrides."""
    overrides = {"samples": args.samples, "max_depth": args.max_depth, "min_contribution": args.min_contribution,
                 "roulette": args.roulette,
                 "fresnel": args.fresnel, "filter_width": getattr(args, "filter_width", None),
                 "threads": getattr(args, "threads", None), "tile_size": getattr(args, "tile_size", None),
                 "shadows": None if args.shadows is None else args.shadows == "on"}
    return dataclasses.replace(scene.settings, **{k: v for k, v in overrides.items() if v is not None})


def trace_pixel(args):
    from .raytree import PixelTracer
    from .warmup import kernels_ready, warm_up

    try:
        scene = Scene.load(args.scene)
        if not kernels_ready():
            print("compiling the kernels, once (they are cached for the next runs) ...", file=sys.stderr)
            warm_up()
        tree = PixelTracer(scene, _settings(scene, args)).trace(args.x, args.y, args.sample)
        if args.json:
            with open(args.json, "w") as stream:
                stream.write(tree.to_json())
    except (SceneError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    sys.stdout.write(tree.text(every_shadow_ray=args.every_shadow_ray))
    if args.table:
        sys.stdout.write("\n" + tree.table())
    return 0


def main(argv=None):
    args = build_parser().parse_args(argv)
    if args.command == "trace-pixel":
        return trace_pixel(args)
    from . import imageio
    from .integrator import render
    from .warmup import kernels_ready, warm_up

    try:
        scene = Scene.load(args.scene)
        settings = _settings(scene, args)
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
