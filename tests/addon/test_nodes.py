"""Compiled node programs against Blender's own evaluation of the same nodes.

Each case wires a node set-up into an Emission shader (its output plus a constant offset, as Cycles clamps
negative emission) on a plane or a sphere that a camera sees, renders it with Cycles at 1 sample (Cycles'
first sample is the pixel centre), and evaluates the program the export compiles for the same material at
the same pixel centres (tracer.programs.evaluate on the exported scene, hits from the tracer's own camera
rays). Errors are absolute plus relative to the value; where a node is discontinuous (floor, a checker's
edge, a constant ramp step) a small share of the pixels may fall on the other side of the step. Every
case's numbers go to out/test-artifacts/node_errors.json; images of failing cases to out/test-artifacts/.
"""
import importlib
import json
import math
import pathlib
import sys

import bpy
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "out" / "test-artifacts"
sys.path.insert(0, str(REPO / "scripts" / "compare"))
import engines  # noqa: E402
import blender_versions  # noqa: E402

OFFSET = 200.0          # added to every baked value: Cycles clamps negative emission to 0
SHIFT = 0.003           # pixels: how far from the centre Whitted also evaluates (Cycles' sample is 0.001 off)
RESULTS = {}


@pytest.fixture(scope="module", autouse=True)
def write_results():
    yield
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / "node_errors.json"
    previous = json.loads(path.read_text()) if path.is_file() else {}
    previous.update(RESULTS)
    path.write_text(json.dumps(previous, indent=1, sort_keys=True))


class Bake:
    """Renders a node set-up with Cycles and evaluates its compiled program at the same pixel centres."""

    def __init__(self, whitted, folder):
        self.whitted = whitted
        self.export = importlib.import_module(whitted.__name__ + ".addon.export")
        self.tracer = importlib.import_module(whitted.__name__ + ".tracer")
        self.programs = importlib.import_module(whitted.__name__ + ".tracer.programs")
        self.camera_module = importlib.import_module(whitted.__name__ + ".tracer.camera")
        self.accel = importlib.import_module(whitted.__name__ + ".tracer.accel")
        self.folder = folder
        self.count = 0

    def scene(self, shape="plane", perspective=False, resolution=24):
        """An empty file with one object (plane 2 x 2 or sphere of radius 1) and its material; returns
        (object, material, tree)."""
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        if shape == "plane":
            bpy.ops.mesh.primitive_plane_add(size=2)
        else:
            bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=1)
            bpy.ops.object.shade_smooth()
        obj = bpy.context.object
        material = bpy.data.materials.new("Baked")
        if bpy.app.version < (5, 0, 0):
            material.use_nodes = True
        tree = material.node_tree
        for node in list(tree.nodes):
            if node.type != "OUTPUT_MATERIAL":
                tree.nodes.remove(node)
        obj.data.materials.append(material)
        camera = bpy.data.cameras.new("Camera")
        if perspective:
            camera.lens, camera.sensor_width = 50.0, 36.0
        else:
            camera.type, camera.ortho_scale = "ORTHO", 2.0
        camera_object = bpy.data.objects.new("Camera", camera)
        camera_object.location = (0, 0, 5.2 if perspective else 3)
        scene.collection.objects.link(camera_object)
        scene.camera = camera_object
        scene.render.resolution_x = scene.render.resolution_y = resolution
        scene.render.resolution_percentage = 100
        scene.world = bpy.data.worlds.new("Black")
        scene.world.color = (0, 0, 0)
        return obj, material, tree

    def run(self, name, tree, socket, kind="color"):
        """(cycles, whitted, mask) (h, w, 3) of the value at socket (an output), mask where both see the object."""
        scene = bpy.context.scene
        offset = tree.nodes.new("ShaderNodeVectorMath")
        offset.operation = "ADD"
        offset.inputs[1].default_value = (OFFSET,) * 3
        tree.links.new(socket, offset.inputs[0])
        emission = tree.nodes.new("ShaderNodeEmission")
        emission.inputs["Strength"].default_value = 1.0
        tree.links.new(offset.outputs["Vector"], emission.inputs["Color"])
        tree.links.new(emission.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
        engines.use_cycles(scene, 1)
        self.count += 1
        path = self.folder / f"{self.count}.exr"
        engines.render_exr(bpy, scene, path)
        cycles = engines.read_exr(path) - OFFSET
        reports = []
        exported = self.export.export_scene(bpy.context.evaluated_depsgraph_get(),
                                            lambda level, message: reports.append(message))
        # Cycles' first sample sits within a thousandth of a pixel of the centre (measured: 0.0005-0.001 px),
        # so Whitted's value is taken at the centre and at four points 0.003 px off it
        shifts = ((0, 0), (SHIFT, SHIFT), (SHIFT, -SHIFT), (-SHIFT, SHIFT), (-SHIFT, -SHIFT))
        results = [self.evaluate(exported, shift) for shift in shifts]
        whitted = np.stack([image for image, _ in results]) - OFFSET
        return cycles, whitted, results[0][1], reports

    def run_shader(self, tree, shader):
        """run() for a shader output linked to the Material Output itself (emission that is never negative)."""
        tree.links.new(shader, tree.nodes["Material Output"].inputs["Surface"])
        engines.use_cycles(bpy.context.scene, 1)
        self.count += 1
        path = self.folder / f"{self.count}.exr"
        engines.render_exr(bpy, bpy.context.scene, path)
        reports = []
        exported = self.export.export_scene(bpy.context.evaluated_depsgraph_get(),
                                            lambda level, message: reports.append(message))
        shifts = ((0, 0), (SHIFT, SHIFT), (SHIFT, -SHIFT), (-SHIFT, SHIFT), (-SHIFT, -SHIFT))
        results = [self.evaluate(exported, shift) for shift in shifts]
        return engines.read_exr(path), np.stack([image for image, _ in results]), results[0][1], reports

    def evaluate(self, scene, shift=(0, 0)):
        """The emission channel of the exported scene's programs (or rows) at the pixel centres moved by shift
        (pixels), top row first."""
        camera = scene.camera
        height, width = camera.height, camera.width
        py, px = np.mgrid[height - 1:-1:-1, 0:width]
        origins, directions, tmax, _ = self.camera_module.primary_rays(camera, px.ravel() + 0.5 + shift[0],
                                                                       py.ravel() + 0.5 + shift[1])
        accel = self.accel.Accelerator(scene.mesh)
        triangle, t, u, v, raw = accel.intersect(origins.astype(np.float32), directions.astype(np.float32),
                                                 tmax.astype(np.float32))
        hit = triangle >= 0
        triangle, t, u, v, raw = triangle[hit], t[hit], u[hit], v[hit], raw[hit]
        directions = directions[hit].astype(np.float32)
        position = (origins[hit] + directions * t[:, None]).astype(np.float32)
        geometric = raw / np.linalg.norm(raw, axis=1, keepdims=True)
        front = np.einsum("nd,nd->n", directions, geometric) < 0
        side = np.where(front, 1.0, -1.0)[:, None].astype(np.float32)
        weights = np.stack([1 - u - v, u, v], axis=1).astype(np.float32)
        corners = scene.mesh.normals[triangle]
        normal = np.einsum("nc,ncd->nd", weights, corners)
        normal = (normal / np.linalg.norm(normal, axis=1, keepdims=True) * side).astype(np.float32)
        material = scene.mesh.material_index[triangle]
        surface = self.tracer.surface.surface_table(scene.materials)[material]
        footprint = np.full(len(material), 2.0 / width, np.float32)      # the camera's pixel at the object
        if camera.projection == self.tracer.scene.PERSPECTIVE:
            footprint = (t * camera.sensor_width / camera.lens / width).astype(np.float32)
        self.programs.evaluate(self.programs.tables(scene), material, triangle, weights, position, normal,
                               (geometric * side).astype(np.float32), -directions, front, footprint, surface)
        column = self.tracer.surface.COLUMN["emission"]
        image = np.zeros((height * width, 3), np.float32)
        image[hit] = surface[:, column:column + 3]
        return image.reshape(height, width, 3), hit.reshape(height, width)


@pytest.fixture(scope="module")
def bake(whitted, tmp_path_factory):
    return Bake(whitted, tmp_path_factory.mktemp("bake"))


def check(name, cycles, whitted, hit, absolute=2e-4, relative=2e-4, outliers=0.0, mask=None):
    """Assert that Cycles' value lies within absolute + relative |value| of the range of Whitted's values at
    and around each pixel centre (whitted (5, h, w, 3), see Bake.run) on all but `outliers` of the hit
    pixels (mask: more pixels to leave out, e.g. values Cycles cannot show); record the numbers."""
    inner = hit.copy()
    inner[0, :] = inner[-1, :] = inner[:, 0] = inner[:, -1] = False    # the object's edge may fall either way
    if mask is not None:
        inner &= mask
    reference = cycles[inner]
    low, high, centre = whitted.min(axis=0)[inner], whitted.max(axis=0)[inner], whitted[0][inner]
    error = np.maximum(np.maximum(low - reference, reference - high), 0.0)     # distance to Whitted's range
    allowed = absolute + relative * np.abs(reference)
    bad = np.any(error > allowed, axis=1)
    RESULTS[name] = {"max_error": float(error.max()),
                     "max_relative_error": float((error / np.maximum(np.abs(reference), 1.0)).max()),
                     "max_error_at_centre": float(np.abs(centre - reference).max()),
                     "median_error_at_centre": float(np.median(np.abs(centre - reference))),
                     "pixels": int(inner.sum()), "outside_tolerance": float(bad.mean())}
    if bad.mean() > outliers:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        np.save(ARTIFACTS / f"nodes-{name}-cycles.npy", cycles)
        np.save(ARTIFACTS / f"nodes-{name}-whitted.npy", whitted[0])
        worst = np.argmax(error.max(axis=1))
        pytest.fail(f"{name}: {bad.mean():.2%} of {inner.sum()} pixels beyond {absolute} + {relative} x value "
                    f"(max error {error.max():.3g}; worst pixel Cycles {reference[worst]}, Whitted "
                    f"{low[worst]}..{high[worst]})")


# -- building blocks -----------------------------------------------------------------------------------

def new(tree, kind, **properties):
    node = tree.nodes.new(kind)
    for key, value in properties.items():
        setattr(node, key, value)
    return node


def uv_parts(tree):
    """(u, v) float outputs of the UV coordinates (0..1 over the plane)."""
    coordinates = new(tree, "ShaderNodeTexCoord")
    separate = new(tree, "ShaderNodeSeparateXYZ")
    tree.links.new(coordinates.outputs["UV"], separate.inputs[0])
    return separate.outputs["X"], separate.outputs["Y"]


def affine(tree, value, scale, offset):
    """value x scale + offset (a Math node)."""
    node = new(tree, "ShaderNodeMath", operation="MULTIPLY_ADD")
    tree.links.new(value, node.inputs[0])
    node.inputs[1].default_value, node.inputs[2].default_value = scale, offset
    return node.outputs[0]


def combine(tree, x, y, z, kind="ShaderNodeCombineXYZ"):
    node = new(tree, kind)
    for socket, value in zip(node.inputs, (x, y, z)):
        if isinstance(value, (int, float)):
            socket.default_value = value
        else:
            tree.links.new(value, socket)
    return node.outputs[0]


def varying_inputs(tree):
    """Three float sockets over the plane: a = 4u - 2, b = 3v - 1.5, c = u - v + 0.2."""
    u, v = uv_parts(tree)
    a, b = affine(tree, u, 4.0, -2.0), affine(tree, v, 3.0, -1.5)
    difference = new(tree, "ShaderNodeMath", operation="SUBTRACT")
    tree.links.new(u, difference.inputs[0])
    tree.links.new(v, difference.inputs[1])
    return a, b, affine(tree, difference.outputs[0], 1.0, 0.2), u, v


# a mod b and snap(a, b): sawtooths in a whose period is b
SAWTOOTH_MATH = {"MODULO", "FLOORED_MODULO", "SNAP"}
DISCONTINUOUS_MATH = {"LESS_THAN", "GREATER_THAN", "COMPARE", "ROUND", "FLOOR", "CEIL", "TRUNC", "FRACT", "MODULO",
                      "FLOORED_MODULO", "WRAP", "SNAP", "SIGN"}


@pytest.mark.parametrize("operation", [
    "ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "POWER", "LOGARITHM", "SQRT", "INVERSE_SQRT", "ABSOLUTE",
    "EXPONENT", "MINIMUM", "MAXIMUM", "LESS_THAN", "GREATER_THAN", "SIGN", "COMPARE", "SMOOTH_MIN", "SMOOTH_MAX",
    "ROUND", "FLOOR", "CEIL", "TRUNC", "FRACT", "MODULO", "FLOORED_MODULO", "WRAP", "SNAP", "PINGPONG", "SINE",
    "COSINE", "TANGENT", "ARCSINE", "ARCCOSINE", "ARCTANGENT", "ARCTAN2", "SINH", "COSH", "TANH", "RADIANS",
    "DEGREES"])
@pytest.mark.parametrize("clamp", [False, True])
def test_math(bake, operation, clamp):
    _, _, tree = bake.scene()
    a, b, c, _, _ = varying_inputs(tree)
    node = new(tree, "ShaderNodeMath", operation=operation, use_clamp=clamp)
    for socket, value in zip(node.inputs, (a, b, c)):
        tree.links.new(value, socket)
    cycles, whitted, hit, reports = bake.run(f"math-{operation}{'-clamp' if clamp else ''}", tree, node.outputs[0])
    assert reports == []
    mask = np.all(np.abs(whitted[0]) < 0.9 * OFFSET, axis=2)
    if operation in SAWTOOTH_MATH:
        # Where the period b is below a's change across a pixel (4 / width), a mod b is a sawtooth finer than
        # the pixels: its value at Cycles' sample (measured 0.001 px off the centre on Blender 5.0, further on
        # 4.2) is not Whitted's at the centre. Those pixels (the rows where b = 3v - 1.5 crosses 0) are left out.
        _, divisor, _, _ = bake.run("math-divisor", tree, b)
        mask &= np.all(np.abs(divisor).min(axis=0) > 4.0 / hit.shape[1], axis=2)
    check(f"math-{operation}{'-clamp' if clamp else ''}", cycles, whitted, hit, absolute=3e-4, relative=3e-4,
          outliers=0.05 if operation in DISCONTINUOUS_MATH else 0.0, mask=mask)


VECTOR_OPERATIONS = ["ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "CROSS_PRODUCT", "PROJECT", "REFLECT",
                     "REFRACT", "FACEFORWARD", "DOT_PRODUCT", "DISTANCE", "LENGTH", "SCALE", "NORMALIZE", "ABSOLUTE",
                     "POWER", "SIGN", "MINIMUM", "MAXIMUM", "FLOOR", "CEIL", "FRACTION", "MODULO", "WRAP", "SNAP",
                     "SINE", "COSINE", "TANGENT"]


@pytest.mark.parametrize("operation", VECTOR_OPERATIONS)
def test_vector_math(bake, operation):
    if operation in ("POWER", "SIGN") and not blender_versions.VECTOR_MATH_POWER_SIGN:
        pytest.skip(f"Vector Math {operation} is not in Blender 4.2")
    _, _, tree = bake.scene()
    a, b, c, u, v = varying_inputs(tree)
    node = new(tree, "ShaderNodeVectorMath", operation=operation)
    tree.links.new(combine(tree, a, b, 0.5), node.inputs[0])
    tree.links.new(combine(tree, v, 0.7, c), node.inputs[1])
    node.inputs[2].default_value = (0.2, -0.4, 0.9)
    node.inputs[3].default_value = 1.7 if operation != "REFRACT" else 0.67      # Scale (REFRACT: its IOR)
    output = node.outputs["Value" if operation in ("DOT_PRODUCT", "DISTANCE", "LENGTH") else "Vector"]
    cycles, whitted, hit, reports = bake.run(f"vector_math-{operation}", tree, output)
    assert reports == []
    discontinuous = operation in ("SIGN", "FLOOR", "CEIL", "FRACTION", "MODULO", "WRAP", "SNAP", "FACEFORWARD",
                                  "REFRACT")
    check(f"vector_math-{operation}", cycles, whitted, hit, absolute=3e-4, relative=3e-4,
          outliers=0.08 if discontinuous else 0.0, mask=np.all(np.abs(whitted[0]) < 0.9 * OFFSET, axis=2))


BLENDS = ["MIX", "DARKEN", "MULTIPLY", "BURN", "LIGHTEN", "SCREEN", "DODGE", "ADD", "OVERLAY", "SOFT_LIGHT",
          "LINEAR_LIGHT", "DIFFERENCE", "EXCLUSION", "SUBTRACT", "DIVIDE", "HUE", "SATURATION", "COLOR", "VALUE"]


def two_colours(tree):
    a, b, c, u, v = varying_inputs(tree)
    first = combine(tree, u, v, 0.3, "ShaderNodeCombineColor")
    second = combine(tree, affine(tree, v, 1.2, 0.0), 0.6, affine(tree, u, -1.0, 1.0), "ShaderNodeCombineColor")
    return first, second, affine(tree, u, 1.4, -0.2), a, b


@pytest.mark.parametrize("blend", BLENDS)
@pytest.mark.parametrize("clamps", [(True, False), (False, True)])
def test_mix_colour(bake, blend, clamps):
    _, _, tree = bake.scene()
    first, second, factor, _, _ = two_colours(tree)
    node = new(tree, "ShaderNodeMix", data_type="RGBA", blend_type=blend, clamp_factor=clamps[0],
               clamp_result=clamps[1])
    inputs = {socket.identifier: socket for socket in node.inputs}
    tree.links.new(factor, inputs["Factor_Float"])
    tree.links.new(first, inputs["A_Color"])
    tree.links.new(second, inputs["B_Color"])
    result = next(socket for socket in node.outputs if socket.identifier == "Result_Color")
    name = f"mix-{blend}-{'clamp_factor' if clamps[0] else 'clamp_result'}"
    cycles, whitted, hit, reports = bake.run(name, tree, result)
    assert reports == []
    check(name, cycles, whitted, hit, outliers=0.02 if blend in ("HUE", "COLOR", "SATURATION", "DODGE", "BURN") else 0)


@pytest.mark.parametrize("kind", ["FLOAT", "FLOAT_CLAMP", "VECTOR", "VECTOR_NON_UNIFORM"])
def test_mix_float_and_vector(bake, kind):
    _, _, tree = bake.scene()
    first, second, factor, a, b = two_colours(tree)
    node = new(tree, "ShaderNodeMix", data_type="FLOAT" if kind.startswith("FLOAT") else "VECTOR",
               clamp_factor=kind == "FLOAT_CLAMP")
    inputs = {socket.identifier: socket for socket in node.inputs}
    if kind.startswith("FLOAT"):
        tree.links.new(factor, inputs["Factor_Float"])
        tree.links.new(a, inputs["A_Float"])
        tree.links.new(b, inputs["B_Float"])
        result = "Result_Float"
    else:
        if kind == "VECTOR_NON_UNIFORM":
            node.factor_mode = "NON_UNIFORM"
            tree.links.new(second, inputs["Factor_Vector"])
        else:
            tree.links.new(factor, inputs["Factor_Float"])
        tree.links.new(first, inputs["A_Vector"])
        tree.links.new(combine(tree, a, b, 0.1), inputs["B_Vector"])
        result = "Result_Vector"
    cycles, whitted, hit, reports = bake.run(f"mix-{kind}", tree,
                                             next(s for s in node.outputs if s.identifier == result))
    assert reports == []
    check(f"mix-{kind}", cycles, whitted, hit)


@pytest.mark.parametrize("blend", ["MIX", "MULTIPLY", "OVERLAY", "HUE", "DODGE", "LINEAR_LIGHT"])
def test_legacy_mix_rgb(bake, blend):
    if not hasattr(bpy.types, "ShaderNodeMixRGB"):
        pytest.skip("no MixRGB in this Blender")
    _, _, tree = bake.scene()
    first, second, factor, _, _ = two_colours(tree)
    node = new(tree, "ShaderNodeMixRGB", blend_type=blend, use_clamp=blend == "LINEAR_LIGHT")
    tree.links.new(factor, node.inputs["Fac"])
    tree.links.new(first, node.inputs["Color1"])
    tree.links.new(second, node.inputs["Color2"])
    cycles, whitted, hit, reports = bake.run(f"mix_rgb-{blend}", tree, node.outputs[0])
    assert reports == []
    check(f"mix_rgb-{blend}", cycles, whitted, hit, outliers=0.02 if blend in ("HUE", "DODGE") else 0)


@pytest.mark.parametrize("interpolation", ["CONSTANT", "LINEAR", "EASE", "B_SPLINE", "CARDINAL", "HSV"])
@pytest.mark.parametrize("output", ["Color", "Alpha"])
def test_color_ramp(bake, interpolation, output):
    _, _, tree = bake.scene()
    u, _ = uv_parts(tree)
    node = new(tree, "ShaderNodeValToRGB")
    ramp = node.color_ramp
    if interpolation == "HSV":
        ramp.color_mode, ramp.hue_interpolation = "HSV", "FAR"
    else:
        ramp.interpolation = interpolation
    ramp.elements[0].position, ramp.elements[0].color = 0.1, (1, 0, 0, 1)
    ramp.elements[1].position, ramp.elements[1].color = 0.8, (0, 0, 1, 0.2)
    middle = ramp.elements.new(0.45)
    middle.color = (0.1, 0.9, 0.2, 0.6)
    tree.links.new(affine(tree, u, 1.2, -0.1), node.inputs["Fac"])
    name = f"color_ramp-{interpolation}-{output}"
    cycles, whitted, hit, reports = bake.run(name, tree, node.outputs[output])
    assert reports == []
    check(name, cycles, whitted, hit, outliers=0.03 if interpolation == "CONSTANT" else 0)


@pytest.mark.parametrize("mode", ["RGB", "HSV", "HSL"])
@pytest.mark.parametrize("direction", ["separate", "combine"])
def test_separate_and_combine_colour(bake, mode, direction):
    _, _, tree = bake.scene()
    first, second, factor, a, b = two_colours(tree)
    if direction == "separate":
        node = new(tree, "ShaderNodeSeparateColor", mode=mode)
        tree.links.new(second, node.inputs[0])
        output = combine(tree, node.outputs[0], node.outputs[1], node.outputs[2])
    else:
        u, v = uv_parts(tree)
        node = new(tree, "ShaderNodeCombineColor", mode=mode)
        for socket, value in zip(node.inputs, (u, v, factor)):
            tree.links.new(value, socket)
        output = node.outputs[0]
    name = f"{direction}_color-{mode}"
    cycles, whitted, hit, reports = bake.run(name, tree, output)
    assert reports == []
    check(name, cycles, whitted, hit, outliers=0.02 if mode != "RGB" and direction == "separate" else 0)


@pytest.mark.parametrize("case", ["invert", "gamma", "gamma_linked", "bright_contrast", "hue_saturation", "rgb_to_bw",
                                  "clamp_minmax", "clamp_range", "separate_xyz"])
def test_colour_and_value_nodes(bake, case):
    _, _, tree = bake.scene()
    first, second, factor, a, b = two_colours(tree)
    links = tree.links.new
    if case == "invert":
        node = new(tree, "ShaderNodeInvert")
        links(factor, node.inputs["Fac"])
        links(second, node.inputs["Color"])
    elif case.startswith("gamma"):
        node = new(tree, "ShaderNodeGamma")
        links(second, node.inputs["Color"])
        if case == "gamma_linked":
            links(factor, node.inputs["Gamma"])
        else:
            node.inputs["Gamma"].default_value = 2.2
    elif case == "bright_contrast":
        node = new(tree, "ShaderNodeBrightContrast")
        links(second, node.inputs["Color"])
        node.inputs["Bright"].default_value = 0.1
        links(factor, node.inputs["Contrast"])
    elif case == "hue_saturation":
        node = new(tree, "ShaderNodeHueSaturation")
        links(second, node.inputs["Color"])
        links(factor, node.inputs["Hue"])
        links(affine(tree, factor, 1.5, 0.2), node.inputs["Saturation"])
        node.inputs["Value"].default_value, node.inputs["Fac"].default_value = 0.8, 0.9
    elif case == "rgb_to_bw":
        node = new(tree, "ShaderNodeRGBToBW")
        links(second, node.inputs["Color"])
    elif case.startswith("clamp"):
        node = new(tree, "ShaderNodeClamp", clamp_type="RANGE" if case == "clamp_range" else "MINMAX")
        links(a, node.inputs["Value"])
        node.inputs["Min"].default_value = -0.5
        links(b, node.inputs["Max"])
    else:
        node = new(tree, "ShaderNodeSeparateXYZ")
        links(combine(tree, a, b, factor), node.inputs[0])
    output = combine(tree, node.outputs["Z"], node.outputs["X"], node.outputs["Y"]) if case == "separate_xyz" \
        else node.outputs[0]
    cycles, whitted, hit, reports = bake.run(case, tree, output)
    assert reports == []
    check(case, cycles, whitted, hit, outliers=0.02 if case == "hue_saturation" else 0)


@pytest.mark.parametrize("interpolation", ["LINEAR", "STEPPED", "SMOOTHSTEP", "SMOOTHERSTEP"])
@pytest.mark.parametrize("data_type", ["FLOAT", "FLOAT_VECTOR"])
@pytest.mark.parametrize("clamp", [True, False])
@pytest.mark.parametrize("reversed_range", [False, True])
def test_map_range(bake, interpolation, data_type, clamp, reversed_range):
    _, _, tree = bake.scene()
    first, second, factor, a, b = two_colours(tree)
    node = new(tree, "ShaderNodeMapRange", interpolation_type=interpolation, data_type=data_type, clamp=clamp)
    inputs = {socket.identifier: socket for socket in node.inputs}
    low, high = (0.8, 0.2) if reversed_range else (0.2, 0.8)
    if data_type == "FLOAT":
        tree.links.new(factor, inputs["Value"])
        inputs["From Min"].default_value, inputs["From Max"].default_value = low, high
        inputs["To Min"].default_value, inputs["To Max"].default_value = 1.0, -1.0
        tree.links.new(affine(tree, factor, 2.0, 2.5), inputs["Steps"])
        output = node.outputs["Result"]
    else:
        tree.links.new(combine(tree, factor, a, b), inputs["Vector"])
        inputs["From_Min_FLOAT3"].default_value = (low, -1.0, 0.0)
        inputs["From_Max_FLOAT3"].default_value = (high, 1.0, 0.0)      # z: an empty range
        inputs["To_Min_FLOAT3"].default_value, inputs["To_Max_FLOAT3"].default_value = (1, 0, 0), (-1, 2, 1)
        inputs["Steps_FLOAT3"].default_value = (4, 3, 2)
        output = node.outputs["Vector"]
    name = f"map_range-{data_type}-{interpolation}-{'clamp' if clamp else 'free'}{'-reversed' if reversed_range else ''}"
    cycles, whitted, hit, reports = bake.run(name, tree, output)
    assert reports == []
    check(name, cycles, whitted, hit, outliers=0.03 if interpolation == "STEPPED" else 0)


@pytest.mark.parametrize("output", ["UV", "Generated", "Object", "Normal", "Reflection", "Object_from_empty"])
def test_texture_coordinates(bake, output):
    obj, _, tree = bake.scene("sphere", perspective=True)
    obj.location, obj.rotation_euler, obj.scale = (0.1, -0.2, 0.0), (0.3, 0.2, 0.5), (0.9, 1.1, 1.0)
    node = new(tree, "ShaderNodeTexCoord")
    if output == "Object_from_empty":
        empty = bpy.data.objects.new("Frame", None)
        empty.location, empty.rotation_euler, empty.scale = (0.5, 0, 0.2), (0, 0.4, 1.0), (2, 1, 0.5)
        bpy.context.scene.collection.objects.link(empty)
        node.object = empty
    cycles, whitted, hit, reports = bake.run(f"texture_coordinate-{output}", tree,
                                             node.outputs["Object" if output == "Object_from_empty" else output])
    assert reports == []
    check(f"texture_coordinate-{output}", cycles, whitted, hit, absolute=2e-3, relative=1e-3)


@pytest.mark.parametrize("output", ["Position", "Normal", "True Normal", "Incoming", "Backfacing"])
def test_geometry(bake, output):
    obj, _, tree = bake.scene("sphere", perspective=True)
    node = new(tree, "ShaderNodeNewGeometry")
    cycles, whitted, hit, reports = bake.run(f"geometry-{output}", tree, node.outputs[output])
    assert reports == []
    check(f"geometry-{output}", cycles, whitted, hit, absolute=2e-3, relative=1e-3)


@pytest.mark.parametrize("vector_type", ["POINT", "TEXTURE", "VECTOR", "NORMAL"])
@pytest.mark.parametrize("linked", [False, True])
def test_mapping(bake, vector_type, linked):
    _, _, tree = bake.scene()
    first, second, factor, a, b = two_colours(tree)
    node = new(tree, "ShaderNodeMapping", vector_type=vector_type)
    coordinates = new(tree, "ShaderNodeTexCoord")
    tree.links.new(coordinates.outputs["UV"], node.inputs["Vector"])
    if "Location" in node.inputs:
        node.inputs["Location"].default_value = (0.3, -0.2, 0.1)
    node.inputs["Rotation"].default_value = (0.2, -0.5, 0.9)
    node.inputs["Scale"].default_value = (1.5, 0.7, 2.0)
    if linked:
        tree.links.new(combine(tree, factor, 0.3, b), node.inputs["Rotation"])
    name = f"mapping-{vector_type}-{'linked' if linked else 'constant'}"
    cycles, whitted, hit, reports = bake.run(name, tree, node.outputs[0])
    assert reports == []
    check(name, cycles, whitted, hit, absolute=3e-4, relative=3e-4)


def test_uv_map_node_reads_another_uv_map(bake):
    obj, _, tree = bake.scene()
    layer = obj.data.uv_layers.new(name="Rotated")
    uvs = np.empty(len(obj.data.loops) * 2, np.float32)
    obj.data.uv_layers[0].data.foreach_get("uv", uvs)
    uvs = uvs.reshape(-1, 2)[:, ::-1] * np.float32(2.0) - np.float32(0.25)
    layer.data.foreach_set("uv", uvs.ravel())
    node = new(tree, "ShaderNodeUVMap", uv_map="Rotated")
    cycles, whitted, hit, reports = bake.run("uv_map", tree, node.outputs[0])
    assert reports == []
    check("uv_map", cycles, whitted, hit)


@pytest.mark.parametrize("case", ["color_attribute_byte_corner", "color_attribute_float_point", "attribute_fac",
                                  "attribute_alpha", "default_color_attribute"])
def test_colour_attributes(bake, case):
    obj, _, tree = bake.scene("sphere")
    mesh = obj.data
    rng = np.random.default_rng(3)
    if case == "color_attribute_float_point":
        attribute = mesh.color_attributes.new("Paint", "FLOAT_COLOR", "POINT")
    else:
        attribute = mesh.color_attributes.new("Paint", "BYTE_COLOR", "CORNER")
    values = rng.random((len(attribute.data), 4)).astype(np.float32)
    attribute.data.foreach_set("color", values.ravel())
    if case == "default_color_attribute":
        mesh.color_attributes.render_color_index = mesh.color_attributes.find("Paint")
        node = new(tree, "ShaderNodeVertexColor")
        output = node.outputs["Color"]
    elif case.startswith("color_attribute"):
        node = new(tree, "ShaderNodeVertexColor", layer_name="Paint")
        output = node.outputs["Color"]
    else:
        node = new(tree, "ShaderNodeAttribute", attribute_name="Paint")
        output = node.outputs["Fac" if case == "attribute_fac" else "Alpha"]
    cycles, whitted, hit, reports = bake.run(case, tree, output)
    assert reports == []
    # a corner attribute jumps across the triangles' edges, which a pixel may straddle
    check(case, cycles, whitted, hit, absolute=1e-3, relative=1e-3, outliers=0.03)


def random_image(name, size=8, float_buffer=False, space="sRGB", seed=5):
    image = bpy.data.images.new(name, size, size, alpha=True, float_buffer=float_buffer)
    image.colorspace_settings.name = space
    pixels = np.random.default_rng(seed).random((size, size, 4)).astype(np.float32)
    if not float_buffer:
        pixels = np.round(pixels * 255) / 255
    image.pixels.foreach_set(pixels.ravel())
    image.pack()
    return image


def clip_border(resolution, scale, location, texels):
    """(h, w) bool: pixel centres of the plane not within half a texel of a Clip image's edge. There
    Cycles blends with transparent black outside, textures.py (which programs follow) extends the edge."""
    v, u = np.mgrid[0:resolution, 0:resolution]
    s = ((u + 0.5) / resolution) * scale[0] + location[0]
    t = (1 - (v + 0.5) / resolution) * scale[1] + location[1]
    margin = 0.5 / texels
    return ((np.minimum(np.abs(s), np.abs(s - 1)) > margin) & (np.minimum(np.abs(t), np.abs(t - 1)) > margin))


@pytest.mark.parametrize("interpolation", ["Linear", "Closest"])
@pytest.mark.parametrize("extension", ["REPEAT", "EXTEND", "CLIP"])
@pytest.mark.parametrize("space", ["sRGB", "Non-Color"])
@pytest.mark.parametrize("alpha", ["alpha_unused", "alpha_used"])
def test_image_texture(bake, interpolation, extension, space, alpha):
    _, _, tree = bake.scene()
    node = new(tree, "ShaderNodeTexImage", interpolation=interpolation, extension=extension)
    node.image = random_image("Random", space=space)
    mapping = new(tree, "ShaderNodeMapping")
    mapping.inputs["Location"].default_value = (-0.3, -0.2, 0)
    mapping.inputs["Scale"].default_value = (1.6, 1.5, 1)
    coordinates = new(tree, "ShaderNodeTexCoord")
    tree.links.new(coordinates.outputs["UV"], mapping.inputs["Vector"])
    tree.links.new(mapping.outputs[0], node.inputs["Vector"])
    output = node.outputs["Color"]
    if alpha == "alpha_used":           # the colour's red, the alpha and the blue, all three used
        separate = new(tree, "ShaderNodeSeparateColor")
        tree.links.new(node.outputs["Color"], separate.inputs[0])
        output = combine(tree, separate.outputs[0], node.outputs["Alpha"], separate.outputs[2])
    name = f"image-{interpolation}-{extension}-{space}-{alpha}"
    cycles, whitted, hit, reports = bake.run(name, tree, output)
    assert reports == []
    mask = clip_border(24, (1.6, 1.5), (-0.3, -0.2), 8) if extension == "CLIP" else None
    # Cycles keeps the premultiplied colours of byte images in 8 bits: a 255th of the encoded value
    check(name, cycles, whitted, hit, absolute=3e-3, relative=1e-3, mask=mask)


def test_checker_with_linked_colours(bake):
    _, _, tree = bake.scene()
    first, second, factor, a, b = two_colours(tree)
    node = new(tree, "ShaderNodeTexChecker")
    tree.links.new(first, node.inputs["Color1"])
    tree.links.new(second, node.inputs["Color2"])
    tree.links.new(affine(tree, factor, 2.0, 3.0), node.inputs["Scale"])
    cycles, whitted, hit, reports = bake.run("checker", tree, node.outputs["Color"])
    assert reports == []
    check("checker", cycles, whitted, hit, outliers=0.04)


@pytest.mark.parametrize("case", ["fresnel", "fresnel_linked_ior", "layer_weight_fresnel", "layer_weight_facing",
                                  "layer_weight_facing_low_blend"])
def test_fresnel_and_layer_weight(bake, case):
    obj, _, tree = bake.scene("sphere", perspective=True)
    if case.startswith("fresnel"):
        node = new(tree, "ShaderNodeFresnel")
        if case == "fresnel_linked_ior":
            coordinates = new(tree, "ShaderNodeTexCoord")
            separate = new(tree, "ShaderNodeSeparateXYZ")
            tree.links.new(coordinates.outputs["Generated"], separate.inputs[0])
            tree.links.new(affine(tree, separate.outputs["X"], 1.0, 1.1), node.inputs["IOR"])
        else:
            node.inputs["IOR"].default_value = 1.45
        output = node.outputs[0]
    else:
        node = new(tree, "ShaderNodeLayerWeight")
        node.inputs["Blend"].default_value = 0.2 if case.endswith("low_blend") else 0.7
        output = node.outputs["Fresnel" if case == "layer_weight_fresnel" else "Facing"]
    cycles, whitted, hit, reports = bake.run(case, tree, output)
    assert reports == []
    check(case, cycles, whitted, hit, absolute=2e-3, relative=1e-3)


def normal_map_image(size=32):
    """A tangent-space normal map of smooth bumps (Non-Color), rows bottom-up."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    nx = 0.5 * np.sin(2 * np.pi * 2 * x) * np.cos(2 * np.pi * y)
    ny = 0.4 * np.cos(2 * np.pi * 3 * y)
    normal = np.stack([nx, ny, np.ones_like(nx)], axis=2)
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    pixels = np.concatenate([normal * 0.5 + 0.5, np.ones((size, size, 1))], axis=2).astype(np.float32)
    image = bpy.data.images.new("Normals", size, size, alpha=True, float_buffer=True)
    image.colorspace_settings.name = "Non-Color"
    image.pixels.foreach_set(pixels.ravel())
    image.pack()
    return image


@pytest.mark.parametrize("space", ["TANGENT", "OBJECT", "WORLD", "BLENDER_OBJECT"])
@pytest.mark.parametrize("strength", [1.0, 0.5, 2.0])
def test_normal_map(bake, space, strength):
    obj, _, tree = bake.scene("sphere", perspective=True)
    obj.rotation_euler, obj.scale = (0.4, 0.1, 0.7), (1.0, 1.0, 1.0)
    texture = new(tree, "ShaderNodeTexImage")
    texture.image = normal_map_image()
    node = new(tree, "ShaderNodeNormalMap", space=space)
    node.inputs["Strength"].default_value = strength
    tree.links.new(texture.outputs["Color"], node.inputs["Color"])
    name = f"normal_map-{space}-{strength}"
    cycles, whitted, hit, reports = bake.run(name, tree, node.outputs["Normal"])
    assert reports == []
    # MikkTSpace tangents from Blender (calc_tangents) and Cycles' own agree but for rounding; the sphere's
    # poles and seam, where tangents turn fastest, may differ more
    check(name, cycles, whitted, hit, absolute=5e-3, relative=0, outliers=0.02)


@pytest.mark.parametrize("case", ["plain", "strength_half", "inverted", "with_normal_map"])
def test_bump(bake, case):
    obj, _, tree = bake.scene("sphere", perspective=True, resolution=32)
    texture = new(tree, "ShaderNodeTexImage")
    texture.image = random_image("Heights", size=16, float_buffer=True, space="Non-Color")
    node = new(tree, "ShaderNodeBump", invert=case == "inverted")
    node.inputs["Distance"].default_value = 0.02
    node.inputs["Strength"].default_value = 0.5 if case == "strength_half" else 1.0
    tree.links.new(texture.outputs["Color"], node.inputs["Height"])
    if case == "with_normal_map":
        normals = new(tree, "ShaderNodeTexImage")
        normals.image = normal_map_image()
        normal_map = new(tree, "ShaderNodeNormalMap")
        tree.links.new(normals.outputs["Color"], normal_map.inputs["Color"])
        tree.links.new(normal_map.outputs["Normal"], node.inputs["Normal"])
    cycles, whitted, hit, reports = bake.run(f"bump-{case}", tree, node.outputs["Normal"])
    assert reports == []
    # Cycles offsets along the pixel's ray differentials, Whitted along a tangent frame of the same size: the
    # same gradient of the bilinear height, but for where a finite difference crosses a texel's edge. Blender
    # 4.2's Bump steps a whole pixel (4.3+: a tenth, its Filter Width), crossing texel edges about 4x as often.
    outliers = 0.05 if blender_versions.BUMP_FILTER_WIDTH else 0.25
    check(f"bump-{case}", cycles, whitted, hit, absolute=2e-2, relative=0, outliers=outliers)


@pytest.mark.parametrize("case", ["mix_shader", "add_shader", "principled_emission"])
def test_shaders_combined_per_hit(bake, case):
    # a Mix Shader whose factor comes from nodes mixes its shaders per hit; the lobes are expressions, so
    # the mixed emission is the program's; a Principled's emission from a texture likewise (its black base
    # and no specular layer in a black world add nothing)
    _, _, tree = bake.scene()
    first, second, factor, _, _ = two_colours(tree)
    if case == "principled_emission":
        shader = new(tree, "ShaderNodeBsdfPrincipled")
        shader.inputs["Base Color"].default_value = (0, 0, 0, 1)
        shader.inputs["Specular IOR Level"].default_value = 0.0
        tree.links.new(first, shader.inputs["Emission Color"])
        tree.links.new(affine(tree, factor, 2.0, 0.5), shader.inputs["Emission Strength"])
    else:
        red, blue = new(tree, "ShaderNodeEmission"), new(tree, "ShaderNodeEmission")
        tree.links.new(first, red.inputs["Color"])
        tree.links.new(second, blue.inputs["Color"])
        blue.inputs["Strength"].default_value = 1.5
        shader = new(tree, "ShaderNodeMixShader" if case == "mix_shader" else "ShaderNodeAddShader")
        if case == "mix_shader":
            tree.links.new(factor, shader.inputs["Fac"])
        tree.links.new(red.outputs[0], shader.inputs[-2])
        tree.links.new(blue.outputs[0], shader.inputs[-1])
    cycles, whitted, hit, reports = bake.run_shader(tree, shader.outputs[0])
    assert reports == []
    check(case, cycles, whitted, hit, absolute=3e-4, relative=3e-4)
