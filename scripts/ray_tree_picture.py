"""docs/images/ray-tree.png: one pixel's ray tree over the demo scene, as Inspect Pixel draws it in Blender.

    .venv/bin/python scripts/ray_tree_picture.py --zip dist/whitted-0.1.0-linux_x64.zip

Builds the demo scene (scripts/demo_scene.py) in the bpy module, the built extension installed in a throwaway
user folder; renders it with Whitted; runs bpy.ops.whitted.trace_pixel on a pixel of the glass sphere; and
renders the scene with the tree's curves from a second camera above the first with Workbench (flat colours
keep the kinds of ray apart; the glass is drawn see-through, so that the rays inside it show). The picture is
a panel (the render with the pixel circled, the legend, the tree's key numbers) beside that view. Written to
--data (out/) as well: the tree as text (ray-tree.txt, what the operator puts in its text block), as JSON
(ray-tree.json) and the scene as exported before the curves existed (ray-tree-demo.npz), with which

    .venv/bin/python -m tracer trace-pixel out/ray-tree-demo.npz X Y

prints the same tree. The pixel is found, not fixed (see find_pixel); --pixel X Y picks one instead.
"""
import argparse
import importlib
import pathlib
import sys
import tempfile

WIDTH, HEIGHT = 480, 270            # the render whose pixel is traced
PANEL, VIEW_WIDTH, VIEW_HEIGHT = 320, 480, 450   # the picture: a panel of text, then the view of the tree
BACKGROUND = (22, 24, 30)
EXTENSION = "bl_ext.user_default.whitted"
# the picture's camera: high above the glass sphere, right of the render's: the trapped ray's loop face-on
VIEW_LOCATION, VIEW_TARGET, VIEW_LENS = (3.0, -4.5, 9.5), (-0.75, -0.35, 0.6), 75.0


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True, help="the linux-x64 extension zip (make extension)")
    parser.add_argument("--out", default="docs/images/ray-tree.png")
    parser.add_argument("--data", default="out", help="folder for ray-tree.txt, ray-tree.json, ray-tree-demo.npz")
    parser.add_argument("--samples", type=int, default=3, help="N: N x N samples per pixel of the render")
    parser.add_argument("--max-depth", type=int, default=8,
                        help="the scene's Max Depth (default 8, below the add-on's 64: the picture shows where "
                             "the tree is cut)")
    parser.add_argument("--pixel", type=int, nargs=2, metavar=("X", "Y"),
                        help="the pixel to trace, from the top left (default: found on the glass sphere)")
    arguments = parser.parse_args()
    scripts = pathlib.Path(__file__).resolve().parent
    sys.path[:0] = [str(scripts), str(scripts / "compare")]
    import blender_env

    data = pathlib.Path(arguments.data)
    data.mkdir(parents=True, exist_ok=True)
    with blender_env.installed(pathlib.Path(arguments.zip).resolve()) as bpy:
        import demo_scene

        scene = demo_scene.build(WIDTH, HEIGHT, arguments.samples, arguments.max_depth)
        bpy.context.view_layer.update()
        # exported before any curve exists: the scene the tree was traced in, for the command line
        assert bpy.ops.whitted.export_scene(filepath=str((data / "ray-tree-demo.npz").resolve())) == {"FINISHED"}
        tracer = pixel_tracer(bpy, scene)
        if arguments.pixel:
            x, y = arguments.pixel
        else:
            x, y = find_pixel(bpy, scene, tracer)
        tree = tracer.trace(x, y)
        # the objects and the lamp named as the operator names them (ray casts in Blender: before the curves)
        inspect = importlib.import_module(EXTENSION + ".addon.inspect")
        depsgraph = bpy.context.evaluated_depsgraph_get()
        inspect._name_objects(tree, scene, depsgraph)
        tree.light_names.update(enumerate(inspect._light_names(depsgraph)))
        (data / "ray-tree.json").write_text(tree.to_json())

        with tempfile.TemporaryDirectory(prefix="whitted-ray-tree-") as folder:
            render = render_still(bpy, scene, pathlib.Path(folder) / "render.png")
            assert bpy.ops.whitted.trace_pixel(x=x, y=y, show_in_render=True, thickness=2.2) == {"FINISHED"}
            text = bpy.data.texts[inspect.TEXT].as_string()
            (data / "ray-tree.txt").write_text(text)
            print(text.split("\n\n")[0])
            view = tree_view(bpy, scene)
            picture = render_still(bpy, scene, pathlib.Path(folder) / "tree.png")
            compose(bpy, scene, view, tree, inspect.KIND_COLORS, picture, render, (x, y), pathlib.Path(arguments.out))


def pixel_tracer(bpy, scene):
    """A tracer.raytree.PixelTracer over the scene as the Whitted export sees it (the operator's own tree)."""
    export = importlib.import_module(EXTENSION + ".addon.export")
    properties = importlib.import_module(EXTENSION + ".addon.properties")
    raytree = importlib.import_module(EXTENSION + ".tracer.raytree")
    tracer_scene = export.export_scene(bpy.context.evaluated_depsgraph_get(), lambda level, message: None)
    return raytree.PixelTracer(tracer_scene, properties.settings_from_scene(scene, bpy.context.view_layer))


def find_pixel(bpy, scene, tracer):
    """The glass pixel whose tree shows the most: the most total internal reflections first, then a reflection
    that meets something, then the most rays that hit something. Every pixel of the glass sphere's box is
    traced (about a millisecond each)."""
    import mathutils
    from bpy_extras.object_utils import world_to_camera_view

    glass = bpy.data.objects["Glass Sphere"]
    corners = [world_to_camera_view(scene, scene.camera, glass.matrix_world @ mathutils.Vector(corner))
               for corner in glass.bound_box]
    xs = [int(u * WIDTH) for u, _, _ in corners]
    ys = [HEIGHT - 1 - int(v * HEIGHT) for _, v, _ in corners]
    best, best_key = None, None
    for y in range(max(min(ys), 0), min(max(ys), HEIGHT - 1) + 1):
        for x in range(max(min(xs), 0), min(max(xs), WIDTH - 1) + 1):
            tree = tracer.trace(x, y)
            if tree.root["material"] != "Glass":
                continue
            reflections = [child for child in tree.children(tree.root) if child["kind"] == "reflection"]
            key = (sum(1 for node in tree.nodes if node["cut"] == "total internal reflection"),
                   bool(reflections) and reflections[0]["hit"] is not None,
                   sum(1 for node in tree.nodes if node["kind"] in ("reflection", "refraction", "glossy")
                       and node["hit"] is not None))
            if best_key is None or key > best_key:
                best, best_key = (x, y), key
    if best is None:
        raise RuntimeError("no pixel of the render sees the glass sphere")
    print(f"pixel {best}: {best_key[0]} total internal reflections, {best_key[2]} rays that hit something")
    return best


def tree_view(bpy, scene, location=VIEW_LOCATION, target=VIEW_TARGET, lens=VIEW_LENS):
    """Switch the scene to the picture's look: Workbench from a second camera, the glass see-through, the floor
    a checkerboard of faces (Workbench draws no procedural texture). Returns the view's camera."""
    import bmesh
    import mathutils

    data = bpy.data.cameras.new("Ray Tree View")
    data.lens = lens
    view = bpy.data.objects.new("Ray Tree View", data)
    scene.collection.objects.link(view)
    view.location = location
    view.rotation_euler = (mathutils.Vector(target) - view.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = view

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = VIEW_WIDTH, VIEW_HEIGHT
    scene.display.render_aa = "16"
    shading = scene.display.shading
    shading.light, shading.color_type = "STUDIO", "MATERIAL"
    shading.show_shadows = shading.show_cavity = False
    shading.show_specular_highlight = True
    scene.view_settings.view_transform = "Standard"
    scene.world.color = (0.025, 0.028, 0.035)

    bpy.data.materials["Glass"].diffuse_color = (0.75, 0.85, 1.0, 0.16)
    bpy.data.materials["Mirror"].diffuse_color = (0.55, 0.55, 0.58, 1.0)
    floor = bpy.data.objects["Checkerboard"]
    dark = bpy.data.materials.new("Checker Dark")
    dark.diffuse_color = (0.07, 0.07, 0.075, 1.0)
    bpy.data.materials["Checker"].diffuse_color = (0.17, 0.17, 0.18, 1.0)
    floor.data.materials.append(dark)
    mesh = bmesh.new()
    mesh.from_mesh(floor.data)
    bmesh.ops.subdivide_edges(mesh, edges=mesh.edges[:], cuts=7, use_grid_fill=True)
    for face in mesh.faces:
        centre = face.calc_center_median()
        face.material_index = (int((centre.x + 6.0) // 1.5) + int((centre.y + 6.0) // 1.5)) % 2
    mesh.to_mesh(floor.data)
    mesh.free()

    return view


def compose(bpy, scene, view, tree, kind_colors, picture, render, pixel, out):
    """The picture: a panel with the render (the pixel circled), the legend and the tree's key numbers, beside
    the view of the tree with a few labels; kind_colors: the operator's colour (linear RGB) per kind of ray."""
    import mathutils
    import numpy as np
    from bpy_extras.object_utils import world_to_camera_view
    from PIL import Image, ImageDraw, ImageFont

    def at(point):
        u, v, _ = world_to_camera_view(scene, view, mathutils.Vector(tuple(point)))
        return PANEL + u * VIEW_WIDTH, (1.0 - v) * VIEW_HEIGHT

    def font(size):
        try:
            return ImageFont.load_default(size=size)
        except TypeError:       # Pillow < 10.1 has one fixed-size default font
            return ImageFont.load_default()

    image = Image.new("RGB", (PANEL + VIEW_WIDTH, VIEW_HEIGHT), BACKGROUND)
    image.paste(Image.open(picture).convert("RGB"), (PANEL, 0))
    draw = ImageDraw.Draw(image)
    small, label = font(13), font(14)
    bright, dim = (235, 235, 235), (185, 185, 190)

    margin = 10
    inset = Image.open(render).convert("RGB")
    scale = (PANEL - 2 * margin) / inset.width
    inset = inset.resize((PANEL - 2 * margin, round(inset.height * scale)), Image.Resampling.LANCZOS)
    top = margin
    image.paste(inset, (margin, top))
    x, y = margin + (pixel[0] + 0.5) * scale, top + (pixel[1] + 0.5) * scale
    draw.ellipse((x - 7, y - 7, x + 7, y + 7), outline=(255, 40, 40), width=2)
    top += inset.height + 4
    draw.text((margin, top), f"the render; pixel ({pixel[0]}, {pixel[1]}) circled", font=small, fill=dim)
    top += 24

    # the operator's colours, as the view's Standard transform shows them (sRGB-encoded)
    kinds = [node["kind"] for node in tree.nodes]
    legend = [(name, kind) for name, kind in [("camera ray", "camera"), ("reflection", "reflection"),
                                              ("refraction", "refraction"), ("glossy (sampled) ray", "glossy"),
                                              ("shadow ray to the lamp", "shadow")] if kind in kinds]
    for row, (name, kind) in enumerate(legend):
        color = tuple(round(255 * srgb(c)) for c in kind_colors[kind])
        draw.line((margin, top + row * 20 + 8, margin + 30, top + row * 20 + 8), fill=color, width=5)
        draw.text((margin + 40, top + row * 20), name, font=label, fill=bright)
    top += len(legend) * 20 + 4
    draw.text((margin, top), "thickness: the ray's share of the pixel", font=small, fill=dim)
    top += 26

    root = tree.root
    lines = [f"camera ray meets {root['material']} at cos {root['cos_theta']:.3f}"]
    if isinstance(root["fresnel"], float):      # one number unless the IOR differs per channel
        lines.append(f"Fresnel F = {root['fresnel']:.3f}: {root['fresnel']:.3f} reflects, {1 - root['fresnel']:.3f} "
                     "refracts")
    caught = [node for node in tree.nodes if node["cut"] == "total internal reflection"]
    if caught:
        lines.append(f"inside: cos {caught[0]['cos_theta']:.3f}, past the critical angle")
        critical = np.sqrt(1 - np.max(caught[0]["eta"]) ** 2)
        lines.append(f"(cos {critical:.3f}): {len(caught)} total internal reflection"
                     f"{'s' if len(caught) > 1 else ''}")
    dropped = [ray for node in tree.nodes for ray in node["cut_rays"] if ray["reason"] == "max depth"]
    if dropped:
        lost = np.max(np.sum([ray["throughput"] for ray in dropped], axis=0))
        lines.append(f"Max Depth {tree.settings.max_depth} cuts rays carrying {lost:.1%} of it")
    lines.append(f"pixel = the sum over {len(tree.nodes)} rays: {' '.join(f'{c:.3f}' for c in tree.value)}")
    for index, line in enumerate(lines):
        draw.text((margin, top + index * 18), line, font=small, fill=bright if index < 2 else dim)

    # in the view: where the camera ray comes from, where the shadow ray goes, the first split, the trapped ray
    def note(point, text, dx=0, dy=0):
        x, y = clamp(point, PANEL + 4, PANEL + VIEW_WIDTH - 8 * len(text) - 4, 4, VIEW_HEIGHT - 20)
        draw.text((x + dx, y + dy), text, font=label, fill=bright, stroke_width=3, stroke_fill=BACKGROUND)

    def leaving(node):
        """The last point of node's ray inside the view (its length as drawn, or the frame's edge)."""
        origin, direction = np.asarray(node["origin"]), np.asarray(node["direction"])
        end = node["distance"] if node["distance"] is not None else 50.0
        inside = origin
        for t in np.linspace(0.0, end, 200):
            x, y = at(origin + t * direction)
            if not (PANEL <= x < PANEL + VIEW_WIDTH and 0 <= y < VIEW_HEIGHT):
                break
            inside = origin + t * direction
        return at(inside)

    direction = np.asarray(root["direction"])
    note(at(np.asarray(root["hit"]) - 2.2 * direction), "from the camera", 10, 0)
    if isinstance(root["fresnel"], float):
        note(at(root["hit"]), f"F {root['fresnel']:.3f}", 12, 4)
    shadows = [node for node in tree.nodes if node["kind"] == "shadow"]
    if shadows:
        note(leaving(shadows[0]), "to the lamp", -95, -24)
    if caught:
        points = np.array([at(node["hit"]) for node in caught])
        note(points[np.argmin(points[:, 0])], f"{len(caught)} total internal reflections", -40, -40)

    out.parent.mkdir(parents=True, exist_ok=True)
    # 256 colours: a tenth of the bytes, and the rays' few colours stay exact
    image.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(out, optimize=True)
    print(f"ray tree picture: {out} ({out.stat().st_size // 1024} KB), pixel {pixel}")


def clamp(point, x0, x1, y0, y1):
    return min(max(point[0], x0), x1), min(max(point[1], y0), y1)


def srgb(linear):
    return 12.92 * linear if linear <= 0.0031308 else 1.055 * linear ** (1 / 2.4) - 0.055


def render_still(bpy, scene, path):
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return path


if __name__ == "__main__":
    main()
