"""Shader node trees -> tracer material rows, textures and material programs.

A material's Surface is evaluated into premultiplied lobes (what each closure contributes, its mix
weight folded in), so Mix and Add Shader are plain linear combinations; every lobe is an expression of
the node graph (addon.nodes), so a textured input or mix factor stays per hit and the rest folds to
constants. Each surface channel (tracer.surface) ends as a constant of the material's tracer.Materials
row or as part of its program. Nodes we cannot read get one warning per material and a visible
fallback (the socket's own value, the material's viewport colour, magenta for a missing image).
"""
from collections import namedtuple

import numpy as np

from .. import tracer
from ..tracer import programs
from ..tracer.surface import CHANNELS
from ..tracer.textures import decode_srgb, encode_srgb
from . import compat, nodes

DEFAULT_GREY = (0.8, 0.8, 0.8)       # Blender's default surface when an object has no material
MISSING_IMAGE = (1.0, 0.0, 1.0)      # Blender's pink for images it cannot load


def abbe_number(material):
    """material.whitted.abbe_number when the add-on's properties are registered, else 0 (no dispersion)."""
    return float(getattr(getattr(material, "whitted", None), "abbe_number", 0.0) or 0.0)


# -- following links -------------------------------------------------------------------------------

Source = namedtuple("Source", "output stack socket")
Source.__doc__ = """Where an input's value comes from: output socket (None when nothing is linked), the
stack of group nodes it lies inside, and the input socket whose default_value applies when unlinked."""


def follow_link(socket, stack=()):
    """The output socket feeding input `socket`, through reroutes, muted nodes and node groups.

    Returns Source(output, stack, socket). stack is the tuple of group nodes entered so far.
    """
    for _ in range(1000):  # guards against cycles through broken groups
        links = [link for link in socket.links if link.is_valid and not link.is_muted] if socket.is_linked else []
        if not links:
            return Source(None, stack, socket)
        output = links[0].from_socket
        node = output.node
        if node.type == "REROUTE":
            socket = node.inputs[0]
            continue
        if node.mute:
            passthrough = [link.from_socket for link in node.internal_links if link.to_socket == output]
            if not passthrough:
                return Source(None, stack, socket)
            socket = passthrough[0]
            continue
        if node.type == "GROUP":
            tree = node.node_tree
            group_output = None if tree is None else next(
                (n for n in tree.nodes if n.type == "GROUP_OUTPUT" and getattr(n, "is_active_output", True)), None)
            inner = None if group_output is None else next(
                (s for s in group_output.inputs if s.identifier == output.identifier), None)
            if inner is None:
                return Source(None, stack, socket)
            stack, socket = stack + (node,), inner
            continue
        if node.type == "GROUP_INPUT":
            if not stack:
                return Source(None, stack, socket)
            group_node = stack[-1]
            outer = next((s for s in group_node.inputs if s.identifier == output.identifier), None)
            if outer is None:
                return Source(None, stack, socket)
            stack, socket = stack[:-1], outer
            continue
        return Source(output, stack, socket)
    return Source(None, stack, socket)


# -- images ----------------------------------------------------------------------------------------

def read_image(image, report, where):
    """Pixels of a bpy Image as (H, W, 4) float32 RGBA, rows bottom-up, and whether their RGB is sRGB-encoded.

    Returns (pixels, srgb); pixels is None on failure. Cycles interpolates an image in an sRGB colour space
    in its encoded values and decodes after (measured), so those come back encoded with srgb True: byte
    images as stored, float images (whose image.pixels Blender hands over scene-linear) encoded here. The
    tracer decodes them after interpolation. Data and linear images come back as they are, srgb False.
    """
    if image is None:
        report("WARNING", f"{where}: no image selected; using magenta")
        return None, False
    width, height = image.size[:]
    channels = image.channels
    if width == 0 or height == 0 or not image.has_data and len(image.pixels) == 0:
        report("WARNING", f"{where}: image '{image.name}' could not be loaded "
                          f"({image.filepath or 'no file'}); using magenta")
        return None, False
    flat = np.empty(width * height * channels, np.float32)
    image.pixels.foreach_get(flat)
    pixels = flat.reshape(height, width, channels)
    if channels < 3:
        gray = pixels[:, :, :1]
        alpha = pixels[:, :, 1:2] if channels == 2 else np.ones_like(gray)
        pixels = np.concatenate([gray, gray, gray, alpha], axis=2)
    elif channels == 3:
        pixels = np.concatenate([pixels, np.ones((height, width, 1), np.float32)], axis=2)
    else:
        pixels = pixels[:, :, :4]
    settings = image.colorspace_settings
    space = settings.name
    if settings.is_data or "Linear" in space or space in ("Non-Color", "Raw"):
        srgb = False
    elif "sRGB" in space:
        srgb = True
    elif image.is_float:
        srgb = False        # Blender converts float pixels to scene-linear whatever the file's space
    else:
        report("WARNING", f"{where}: image '{image.name}' colour space '{space}' is not supported; "
                          "decoding it as sRGB")
        srgb = True
    if srgb and image.is_float:
        pixels[:, :, :3] = encode_srgb(pixels[:, :, :3])
    return np.ascontiguousarray(pixels), srgb


def mapping_matrix(node, report, where):
    """A Mapping node as a (3, 4) affine map of texture coordinates (Blender's Euler XYZ rotation)."""
    def value(name):
        socket = node.inputs.get(name)
        if socket is None:
            return None
        if socket.is_linked:
            report("WARNING", f"{where}: Mapping '{node.name}' input {name} is linked; using its value")
        return np.array(tuple(socket.default_value), np.float64)
    location, rotation, scale = value("Location"), value("Rotation"), value("Scale")
    rotation = np.zeros(3) if rotation is None else rotation
    scale = np.ones(3) if scale is None else scale
    location = np.zeros(3) if location is None else location
    rotate = nodes.euler_xyz(rotation)
    kind = node.vector_type
    affine = np.zeros((3, 4))
    if kind == "POINT":
        affine[:, :3], affine[:, 3] = rotate @ np.diag(scale), location
    elif kind == "TEXTURE":
        inverse = np.linalg.inv(rotate @ np.diag(np.where(np.abs(scale) > 1e-12, scale, 1e-12)))
        affine[:, :3], affine[:, 3] = inverse, -inverse @ location
    elif kind == "VECTOR":
        affine[:, :3] = rotate @ np.diag(scale)
    else:
        report("WARNING", f"{where}: Mapping '{node.name}' type {kind} is not supported; ignoring it")
        return None
    return affine


class TextureTable:
    """Texture entries for tracer.Textures.build, each image read once and each lookup listed once."""

    INTERPOLATION = {"Closest": tracer.scene.INTERP_CLOSEST}        # Linear, Cubic, Smart -> bilinear
    EXTENSION = {"REPEAT": tracer.scene.EXTEND_REPEAT, "EXTEND": tracer.scene.EXTEND_EXTEND,
                 "CLIP": tracer.scene.EXTEND_CLIP}

    def __init__(self, report):
        self.report = report
        self.entries = []
        self._means, self._bounds, self._alpha = [], [], []
        self._index = {}
        self._images = {}

    def image_pixels(self, image, where):
        """read_image's (pixels, srgb), each image read once."""
        key = (image.as_pointer(), image.colorspace_settings.name) if image is not None else None
        if key not in self._images:
            self._images[key] = read_image(image, self.report, where)
        return self._images[key]

    def image_row(self, node, where):
        """(row, mean RGBA (4,)) of an Image Texture node's image lookup, row -1 when its image cannot be read.
        The row's coordinates and mapping stay unused: programs compute the coordinates themselves."""
        pixels, srgb = self.image_pixels(node.image, where)
        if pixels is None:
            return -1, np.array([1.0, 0.0, 1.0, 1.0])
        if node.extension == "MIRROR":
            self.report("WARNING", f"{where}: Mirror extension is not supported; using Repeat")
        if node.projection != "FLAT":
            self.report("WARNING", f"{where}: {node.projection} projection is not supported; using Flat")
        interpolation = self.INTERPOLATION.get(node.interpolation, tracer.scene.INTERP_LINEAR)
        extension = self.EXTENSION.get(node.extension, tracer.scene.EXTEND_REPEAT)
        key = ("image", node.image.as_pointer(), node.image.colorspace_settings.name, interpolation, extension)
        if key not in self._index:
            self._index[key] = len(self.entries)
            self.entries.append(tracer.image_texture(pixels, interpolation=interpolation, extension=extension,
                                                     srgb=srgb))
            # estimates of programmed channels take the mean of the scene-linear texels
            linear = np.array(pixels, np.float64).reshape(-1, 4)
            if srgb:
                linear[:, :3] = decode_srgb(linear[:, :3])
            self._means.append(linear.mean(axis=0))
            self._bounds.append((float(linear.min()), float(linear.max())))
            self._alpha.append(bool(linear[:, 3].min() < 1.0))
        row = self._index[key]
        return row, self._means[row]

    def mean_color(self, row):
        """Mean RGBA (4,) of texture row's scene-linear texels."""
        return self._means[row]

    def has_alpha(self, row):
        """Whether texture row has texels with alpha below 1."""
        return self._alpha[row]

    def bounds(self, row):
        """(low, high) of texture row's scene-linear texels (what clamps on its values may drop)."""
        return self._bounds[row]

    def textures(self):
        return tracer.Textures.build(self.entries)


# -- lobes -----------------------------------------------------------------------------------------

class Lobes:
    """The closures of a shader, premultiplied by their weights, so mixing is linear; every field an Expr
    (addon.nodes), so a textured Mix Shader factor makes a per-hit combination and constants fold.

    Colour lobes (3 wide): diffuse, metal (weight x F0), mirror, emission; specular is coat x Specular Tint.
    glass_reflection_sum: the glass reflection's tint x the weight that reflects (a Glass BSDF's colour, a
    Principled's Specular Tint; transmission_tint_sum is the refraction's: Principled's is sqrt(Base Color)).
    Scalars: metal_weight, coat, transmission (refraction_only: the part of it from Refraction BSDFs),
    transparency (coverage lost to Transparent BSDFs / Alpha; transparent_color is the light they pass);
    *_sum fields are weight x value, divided out at the end. weight: the closures' total weight;
    normal_sum: weight x the closures' normals, None while none has a Normal input linked.
    """

    COLOR_FIELDS = ("diffuse", "specular", "metal", "mirror", "emission", "transmission_tint_sum", "ior_sum",
                    "transparent_color", "glass_reflection_sum")
    SCALAR_FIELDS = ("metal_weight", "coat", "coat_ior_sum", "transmission", "refraction_only", "transparency",
                     "roughness_sum", "roughness_weight", "weight")

    def __init__(self, graph):
        self.graph = graph
        for name in self.COLOR_FIELDS:
            setattr(self, name, graph.const(0.0, 3))
        for name in self.SCALAR_FIELDS:
            setattr(self, name, graph.const(0.0))
        self.weight = graph.const(1.0)
        self.normal_sum = None

    def scaled(self, factor):
        g = self.graph
        result = Lobes(g)
        for name in self.COLOR_FIELDS + self.SCALAR_FIELDS:
            setattr(result, name, g.mul(getattr(self, name), factor))
        result.normal_sum = None if self.normal_sum is None else g.mul(self.normal_sum, factor)
        return result

    def normal_total(self, shading_normal):
        """weight x normal of these closures, the unlinked ones at the shading normal."""
        if self.normal_sum is not None:
            return self.normal_sum
        return self.graph.mul(shading_normal(), self.weight)


def combine(first, second, shading_normal):
    """first + second (shading_normal(): the Expr of the hit's own normal, for closures without one)."""
    g = first.graph
    result = Lobes(g)
    for name in Lobes.COLOR_FIELDS + Lobes.SCALAR_FIELDS:
        setattr(result, name, g.add(getattr(first, name), getattr(second, name)))
    if first.normal_sum is not None or second.normal_sum is not None:
        result.normal_sum = g.add(first.normal_total(shading_normal), second.normal_total(shading_normal))
    return result


def channels_from_lobes(lobes):
    """{surface channel: Expr} of a material from premultiplied lobes (tracer.Materials' meaning).

    The tracer lets (1 - alpha) pass straight through and shades the rest with the row's lobes, as
    Cycles mixes a Transparent BSDF with the surface: so the lobes are un-premultiplied by alpha.
    """
    g = lobes.graph
    alpha = g.clamp01(g.sub(g.const(1.0), lobes.transparency))
    opaque = g.select(g.sub(alpha, g.const(1e-6)), g.div(g.const(1.0), alpha), g.const(0.0))
    transmission, coat, metal = lobes.transmission, lobes.coat, lobes.metal_weight

    def per_unit(total, weight, default):
        # a lobe's colour per unit of its weight: only read where the weight is > 0
        if weight.constant and weight.value[0] <= 0:
            return default
        return g.ratio(total, weight)
    channels = dict(
        diffuse_color=g.mul(lobes.diffuse, opaque), mirror_color=g.mul(lobes.mirror, opaque),
        emission=g.mul(lobes.emission, opaque),
        # The tracer reflects coat_weight x Fresnel(coat_ior) x specular_color: the tint is per unit of coat.
        specular_color=per_unit(lobes.specular, coat, g.const(1.0, 3)),
        metal_weight=g.mul(metal, opaque), metal_color=per_unit(lobes.metal, metal, g.const(0.0, 3)),
        coat_weight=g.mul(coat, opaque), coat_ior=per_unit(lobes.coat_ior_sum, coat, g.const(1.5)),
        transmission_weight=g.mul(transmission, opaque),
        transmission_color=per_unit(lobes.transmission_tint_sum, transmission, g.const(1.0, 3)),
        ior=per_unit(lobes.ior_sum, transmission, g.const(1.5, 3)),
        glass_reflection=g.sub(g.const(1.0), per_unit(lobes.refraction_only, transmission, g.const(0.0))),
        glass_reflection_color=per_unit(lobes.glass_reflection_sum, g.sub(transmission, lobes.refraction_only),
                                        g.const(1.0, 3)),
        # what passes straight through is not shaded, so it is not divided by alpha
        transparent_color=lobes.transparent_color,
        roughness=per_unit(lobes.roughness_sum, lobes.roughness_weight, g.const(0.5)),
        alpha=alpha)
    for name, value in channels.items():
        channels[name] = g.nonnegative(value)
    if lobes.normal_sum is not None:
        channels["normal"] = g.normalize(lobes.normal_sum)
    return channels


# -- node evaluation -------------------------------------------------------------------------------

class _Context:
    """What one material's compilation needs: the report, textures, warnings so far, its graph."""

    def __init__(self, material, textures, report):
        self.material = material
        self.textures = textures
        self.report = report
        self.warnings = {}
        self.graph = nodes.Graph()
        self.graph.texture_bounds = textures.bounds
        self.nodes = nodes.NodeCompiler(self, follow_link)

    def unsupported(self, key, description):
        self.warnings.setdefault(key, description)

    def where(self, node):
        return f"Material '{self.material.name}', node '{node.name}'"

    def viewport_color(self):
        return np.array(tuple(self.material.diffuse_color)[:3], np.float64)

    def shading_normal(self):
        return self.nodes.hit_input(tracer.scene.INPUT_NORMAL)


def _node_label(node):
    return f"'{node.name}' ({node.bl_label})"


def _normal_input(lobes, node, stack, context):
    """A BSDF's Normal input, when linked, becomes its lobes' normal."""
    socket = node.inputs.get("Normal")
    if context.nodes.linked(socket, stack):
        lobes.normal_sum = context.nodes.vector(socket, stack)


def _principled(node, stack, context):
    g, n = context.graph, context.nodes
    inputs = node.inputs
    base = n.color(inputs["Base Color"], stack)
    metallic = g.clamp01(n.float(inputs["Metallic"], stack))
    roughness = g.clamp01(n.float(inputs["Roughness"], stack))
    ior = g.maximum(n.float(inputs["IOR"], stack), g.const(1e-3))
    transmission = g.clamp01(n.float(inputs["Transmission Weight"], stack))
    level = g.maximum(n.float(inputs["Specular IOR Level"], stack), g.const(0.0))
    tint = n.color(inputs["Specular Tint"], stack)
    emission = g.mul(n.color(inputs["Emission Color"], stack), n.float(inputs["Emission Strength"], stack))
    alpha = g.clamp01(n.float(inputs["Alpha"], stack))
    for name in ("Subsurface Weight", "Coat Weight", "Sheen Weight", "Thin Film Thickness"):
        socket = inputs.get(name)
        if socket is not None and (socket.is_linked or float(socket.default_value) > 0):
            context.unsupported(f"{node.name}:{name}", f"{_node_label(node)} {name} (ignored)")

    lobes = Lobes(g)
    one = g.const(1.0)
    dielectric = g.mul(g.sub(one, metallic), g.sub(one, transmission))
    lobes.metal, lobes.metal_weight = g.mul(metallic, base), metallic
    lobes.transmission = g.mul(g.sub(one, metallic), transmission)
    # Cycles tints a Principled's refraction by the square root of the (clamped) Base Color, so that light
    # through a closed object (in and out) takes the colour once, and its reflection by Specular Tint alone
    lobes.transmission_tint_sum = g.mul(lobes.transmission, g.math("SQRT", g.clamp01(base)))
    lobes.glass_reflection_sum = g.mul(lobes.transmission, tint)
    abbe = abbe_number(context.material)
    if ior.constant:
        lobes.ior_sum = g.mul(lobes.transmission, g.const(tracer.dispersive_ior(float(ior.value[0]), abbe), 3))
    else:
        lobes.ior_sum = g.mul(lobes.transmission, g.splat(ior))
    lobes.diffuse = g.mul(dielectric, base)
    # Specular IOR Level scales the layer's normal-incidence reflectance (0.5 = the IOR's own Fresnel):
    # Cycles turns it into an adjusted IOR, so the Fresnel curve keeps its shape.
    if not level.is_value(0):
        coat = g.select(level, dielectric, g.const(0.0))
        f0 = g.mul(g.mul(g.math("POWER", g.div(g.sub(ior, one), g.add(ior, one)), g.const(2.0)), level),
                   g.const(2.0))
        root = g.math("SQRT", g.math("CLAMP_MINMAX", f0, g.const(0.0), g.const(0.9999)))
        lobes.coat = coat
        lobes.coat_ior_sum = g.mul(coat, g.div(g.add(one, root), g.sub(one, root)))
        lobes.specular = g.mul(coat, tint)
    lobes.emission = emission
    lobes.roughness_sum, lobes.roughness_weight = roughness, one
    _normal_input(lobes, node, stack, context)
    if not alpha.is_value(1):
        lobes = lobes.scaled(alpha)
        lobes.transparency = g.sub(one, alpha)
        lobes.transparent_color = g.splat(g.sub(one, alpha))
    return lobes


def _glass(node, stack, context):
    g, n = context.graph, context.nodes
    lobes = Lobes(g)
    lobes.transmission = g.const(1.0)
    # Cycles' Refraction BSDF has no Fresnel reflection: all of its light refracts.
    lobes.refraction_only = g.const(1.0 if node.type == "BSDF_REFRACTION" else 0.0)
    lobes.transmission_tint_sum = n.color(node.inputs["Color"], stack)
    # the Glass BSDF's colour tints its reflection too (a Refraction BSDF reflects nothing)
    lobes.glass_reflection_sum = g.mul(lobes.transmission_tint_sum, g.sub(g.const(1.0), lobes.refraction_only))
    ior = g.maximum(n.float(node.inputs["IOR"], stack), g.const(1e-3))
    if ior.constant:
        lobes.ior_sum = g.const(tracer.dispersive_ior(float(ior.value[0]), abbe_number(context.material)), 3)
    else:
        lobes.ior_sum = g.splat(ior)
    lobes.roughness_sum, lobes.roughness_weight = n.float(node.inputs["Roughness"], stack), g.const(1.0)
    _normal_input(lobes, node, stack, context)
    return lobes


def _simple(node, stack, context, lobe, with_roughness=True):
    g, n = context.graph, context.nodes
    lobes = Lobes(g)
    setattr(lobes, lobe, n.color(node.inputs["Color"], stack))
    if with_roughness and "Roughness" in node.inputs:
        lobes.roughness_sum, lobes.roughness_weight = n.float(node.inputs["Roughness"], stack), g.const(1.0)
    _normal_input(lobes, node, stack, context)
    return lobes


def _emission(node, stack, context):
    g, n = context.graph, context.nodes
    lobes = Lobes(g)
    lobes.emission = g.mul(n.color(node.inputs["Color"], stack), n.float(node.inputs["Strength"], stack))
    return lobes


def _transparent(node, stack, context):
    # The colour is what passes straight through (and through shadows); coverage is 1 - its mean, as
    # Cycles computes a pixel's alpha from the transparent closures' average weight.
    g, n = context.graph, context.nodes
    color = g.maximum(n.color(node.inputs["Color"], stack), g.const(0.0, 3))
    lobes = Lobes(g)
    lobes.transparent_color = color
    lobes.transparency = g.clamp01(g.dot(color, g.const((1 / 3, 1 / 3, 1 / 3))))
    return lobes


def _shader_inputs(node):
    return [socket for socket in node.inputs if socket.type == "SHADER"]


def evaluate_shader(socket, stack, context, depth=0):
    """Lobes of whatever feeds the shader input `socket`."""
    g = context.graph
    source = follow_link(socket, stack)
    if source.output is None:
        return Lobes(g)  # nothing connected: Cycles renders black
    node, stack = source.output.node, source.stack
    kind = node.type
    if depth > 64:
        context.unsupported(node.name, f"{_node_label(node)}: shader tree too deep")
        return Lobes(g)
    if kind == "BSDF_PRINCIPLED":
        return _principled(node, stack, context)
    if kind in ("BSDF_GLASS", "BSDF_REFRACTION"):
        return _glass(node, stack, context)
    if kind in ("BSDF_GLOSSY", "BSDF_ANISOTROPIC"):
        return _simple(node, stack, context, "mirror")
    if kind == "BSDF_DIFFUSE":
        return _simple(node, stack, context, "diffuse", with_roughness=False)
    if kind == "EMISSION":
        return _emission(node, stack, context)
    if kind == "BSDF_TRANSPARENT":
        return _transparent(node, stack, context)
    if kind == "MIX_SHADER":
        factor = g.clamp01(context.nodes.float(node.inputs["Fac"], stack))
        first, second = _shader_inputs(node)[:2]
        return combine(evaluate_shader(first, stack, context, depth + 1).scaled(g.sub(g.const(1.0), factor)),
                       evaluate_shader(second, stack, context, depth + 1).scaled(factor), context.shading_normal)
    if kind == "ADD_SHADER":
        first, second = _shader_inputs(node)[:2]
        return combine(evaluate_shader(first, stack, context, depth + 1),
                       evaluate_shader(second, stack, context, depth + 1), context.shading_normal)
    context.unsupported(node.name, f"{_node_label(node)} (using the material's viewport colour)")
    lobes = Lobes(g)
    lobes.diffuse = g.const(context.viewport_color(), 3)
    return lobes


def evaluate_volume(socket, stack, context, depth=0):
    """The absorption coefficient (3 wide Expr, per metre) of what feeds the Volume output: Cycles'
    (1 - Color) x Density of Volume Absorption; Principled Volume's absorption part."""
    g, n = context.graph, context.nodes
    source = follow_link(socket, stack)
    if source.output is None or depth > 64:
        return g.const(0.0, 3)
    node, stack = source.output.node, source.stack
    one = g.const(1.0, 3)
    if node.type == "VOLUME_ABSORPTION":
        density = g.maximum(n.float(node.inputs["Density"], stack), g.const(0.0))
        return g.maximum(g.mul(g.sub(one, n.color(node.inputs["Color"], stack)), density), g.const(0.0, 3))
    if node.type == "PRINCIPLED_VOLUME":
        density = g.maximum(n.float(node.inputs["Density"], stack), g.const(0.0))
        color = n.color(node.inputs["Color"], stack)
        absorption = g.mul(g.maximum(g.sub(one, color), g.const(0.0, 3)),
                           g.maximum(g.sub(one, n.color(node.inputs["Absorption Color"], stack)), g.const(0.0, 3)))
        scattering = g.mul(color, density)
        emission = n.float(node.inputs["Emission Strength"], stack)
        if not scattering.is_value(0) or not emission.is_value(0):
            context.unsupported(f"{node.name}:scattering", f"{_node_label(node)} scattering and emission "
                                                           "(only its absorption is used)")
        return g.mul(absorption, density)
    if node.type in ("MIX_SHADER", "ADD_SHADER"):
        first, second = _shader_inputs(node)[:2]
        a, b = evaluate_volume(first, stack, context, depth + 1), evaluate_volume(second, stack, context, depth + 1)
        if node.type == "ADD_SHADER":
            return g.add(a, b)
        factor = g.clamp01(n.float(node.inputs["Fac"], stack))
        return g.add(g.mul(a, g.sub(g.const(1.0), factor)), g.mul(b, factor))
    context.unsupported(node.name, f"{_node_label(node)} on the Volume output (ignored)")
    return g.const(0.0, 3)


class CompiledMaterial:
    """A material's row (tracer.material_row keywords: constants, and estimates where channels vary per
    hit), its non-constant channels {name: Expr} and the mesh attributes they read."""

    def __init__(self, row, channels, reads):
        self.row, self.channels, self.reads = row, channels, reads


def compile_material(material, report, textures):
    """CompiledMaterial of a bpy Material (None = default grey). textures: the TextureTable shared between
    materials. One warning per material lists every node it could not read."""
    if material is None:
        return CompiledMaterial(dict(name="Default", diffuse_color=DEFAULT_GREY), {}, set())
    context = _Context(material, textures, report)
    g = context.graph
    absorption = g.const(0.0, 3)
    if not compat.uses_nodes(material):
        lobes = Lobes(g)
        lobes.diffuse = g.const(context.viewport_color(), 3)
        lobes.roughness_sum, lobes.roughness_weight = g.const(float(material.roughness)), g.const(1.0)
    else:
        output = compat.active_output(material.node_tree, "OUTPUT_MATERIAL")
        lobes = Lobes(g) if output is None else evaluate_shader(output.inputs["Surface"], (), context)
        volume = None if output is None else output.inputs.get("Volume")
        if volume is not None:
            absorption = evaluate_volume(volume, (), context)
    channels = channels_from_lobes(lobes)
    channels["absorption"] = absorption
    if "normal" in channels and _is_shading_normal(channels["normal"]):
        del channels["normal"]          # e.g. a Bump of a constant height: nothing to compute
    if context.warnings:
        report("WARNING", f"Material '{material.name}': unsupported " + "; ".join(context.warnings.values()))
    row, varying = {"name": material.name}, {}
    memo = {}
    for name, value in channels.items():
        width = dict(CHANNELS)[name]
        if value.constant:
            values = value.value[:width].astype(np.float64)
        else:
            varying[name] = value if value.width >= width else g.splat(value, width)
            values = nodes.estimate(value, textures.mean_color, memo)[:width].astype(np.float64)
        if name != "normal":
            row[name] = values if width > 1 else float(values[0])
    for key in ("diffuse_color", "specular_color", "metal_color", "mirror_color", "transmission_color", "ior",
                "emission", "transparent_color", "absorption", "glass_reflection_color"):
        row[key] = np.maximum(np.nan_to_num(np.asarray(row[key], np.float64)), 0.0)
    for key in ("roughness", "metal_weight", "coat_weight", "transmission_weight", "alpha", "glass_reflection"):
        row[key] = max(float(np.nan_to_num(row[key])), 0.0)
    row["ior"] = np.maximum(row["ior"], 1e-3)
    row["coat_ior"] = max(float(np.nan_to_num(row["coat_ior"])), 1e-3)
    # Material > Settings > Surface > Bump Map Correction (Cycles' own setting, on by default)
    row["bump_correction"] = 1.0 if getattr(getattr(material, "cycles", None), "use_bump_map_correction", True) else 0.0
    reads = set()
    if varying:
        reads = _live_reads(varying.values())
    return CompiledMaterial(row, varying, reads)


def _is_shading_normal(expr):
    """Whether expr is the hit's own shading normal (normalised or not)."""
    if expr.op == tracer.scene.OP_VECTOR_MATH and expr.args[0] is not None and all(a is None for a in expr.args[1:]):
        expr = expr.args[0]
    return expr.op == tracer.scene.OP_INPUT and expr.param == tracer.scene.INPUT_NORMAL


def _live_reads(roots):
    """The mesh attributes the nodes reachable from roots read."""
    reads, stack, seen = set(), list(roots), set()
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if node.data is not None and node.data[0] in ("uv", "attribute"):
            reads.add(node.data)
        elif node.data is not None and node.data[0] == "tangent":
            reads.update({node.data, ("uv", node.data[1])})
        if node.op == tracer.scene.OP_INPUT:
            kind = node.param & 0xff
            if kind == tracer.scene.INPUT_GENERATED:
                reads.add(("generated",))
            elif kind in (tracer.scene.INPUT_OBJECT, tracer.scene.INPUT_OBJECT_NORMAL):
                reads.add(("object",))
        if node.op == tracer.scene.OP_NORMAL_MAP and (node.param & 0xf) in (
                tracer.scene.NORMAL_MAP_OBJECT, tracer.scene.NORMAL_MAP_BLENDER_OBJECT):
            reads.add(("object",))
        stack.extend(arg for arg in node.args if arg is not None)
    return reads


def material_row_from_blender(material, report, textures=None):
    """(row dict of tracer.material_row keywords, texture entries) of a bpy Material (None = default grey);
    the row's programmed channels hold estimates (see compile_material for the programs)."""
    textures = TextureTable(report) if textures is None else textures
    return compile_material(material, report, textures).row, textures.entries


class MaterialTable:
    """Global material rows, one per Blender material (by original data-block), their textures, their
    programs and the mesh attributes those read (in the order of the Mesh arrays that hold them)."""

    def __init__(self, report):
        self.report = report
        self.rows = []
        self.compiled = []
        self._index = {}
        self.texture_table = TextureTable(report)
        self.uv_names, self.attribute_names, self.tangent_names = [], [], []

    def row_index(self, material):
        key = None if material is None else material.original.as_pointer()
        index = self._index.get(key)
        if index is None:
            try:
                compiled = compile_material(material, self.report, self.texture_table)
            except Exception as error:  # a broken node tree must not stop the render; say which
                self.report("WARNING", f"Material '{material.name}': cannot read it ({error}); using grey")
                compiled = CompiledMaterial(dict(name=material.name, diffuse_color=DEFAULT_GREY), {}, set())
            index = self._index[key] = len(self.rows)
            self.rows.append(compiled.row)
            self.compiled.append(compiled)
            for read in sorted(compiled.reads, key=str):
                self._register(read)
        return index

    def _register(self, read):
        kind = read[0]
        names = {"uv": self.uv_names, "attribute": self.attribute_names, "tangent": self.tangent_names}.get(kind)
        if names is not None and read[1] not in names:
            names.append(read[1])

    def require(self, read):
        """Have every material read this attribute (the export's forced coordinates)."""
        for compiled in self.compiled:
            compiled.reads.add(read)
        self._register(read)

    def reads(self, row):
        """The attributes material row `row` reads."""
        return self.compiled[row].reads

    def index_of(self, kind, name):
        if kind == "texture":
            return int(name)
        names = {"uv": self.uv_names, "attribute": self.attribute_names, "tangent": self.tangent_names}[kind]
        return names.index(name)

    def materials(self):
        rows = self.rows or [dict(name="Default", diffuse_color=DEFAULT_GREY)]
        return tracer.Materials.make(rows)

    def textures(self):
        return self.texture_table.textures()

    def programs(self):
        """tracer.scene.Programs of every material whose channels vary per hit."""
        builder = programs.ProgramBuilder(max(len(self.rows), 1))
        for index, compiled in enumerate(self.compiled):
            if compiled.channels:
                nodes.emit_program(builder, index, compiled.channels, self.index_of)
        return builder.build()
