"""Shader node trees -> tracer material rows and textures.

A material's Surface is evaluated into premultiplied lobes (what each closure contributes, its mix
weight folded in), so Mix and Add Shader are plain linear combinations; the lobes are turned into one
tracer.Materials row at the end. Nodes we cannot read get one warning per material and a visible
fallback (the socket's default, the material's viewport colour, magenta for a missing image).
"""
from collections import namedtuple

import numpy as np

from .. import tracer
from ..tracer.textures import decode_srgb, encode_srgb
from . import compat

DEFAULT_GREY = (0.8, 0.8, 0.8)       # Blender's default surface when an object has no material
MISSING_IMAGE = (1.0, 0.0, 1.0)      # Blender's pink for images it cannot load
# Rec.709 luminance, Blender's default scene-linear coefficients.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
COLOR_LOBES = ("diffuse", "specular", "metal", "mirror", "emission")
MASK_OF_LOBE = {"diffuse": tracer.scene.TEX_DIFFUSE, "metal": tracer.scene.TEX_METAL,
                "transmission": tracer.scene.TEX_TRANSMISSION, "mirror": tracer.scene.TEX_MIRROR,
                "emission": tracer.scene.TEX_EMISSION}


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


def _default(socket, size=3):
    value = getattr(socket, "default_value", None)
    if value is None:
        return np.zeros(size) if size > 1 else 0.0
    if size == 1:
        return float(value)
    return np.array(tuple(value)[:size], np.float64)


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
    cx, cy, cz = np.cos(rotation)
    sx, sy, sz = np.sin(rotation)
    rot_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rot_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rot_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    rotate = rot_z @ rot_y @ rot_x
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


def _compose(outer, inner):
    """Affine (3, 4) maps: outer after inner."""
    result = np.zeros((3, 4))
    result[:, :3] = outer[:, :3] @ inner[:, :3]
    result[:, 3] = outer[:, :3] @ inner[:, 3] + outer[:, 3]
    return result


class TextureTable:
    """Texture entries for tracer.Textures.build, each image read once and each texture listed once."""

    INTERPOLATION = {"Closest": tracer.scene.INTERP_CLOSEST}        # Linear, Cubic, Smart -> bilinear
    EXTENSION = {"REPEAT": tracer.scene.EXTEND_REPEAT, "EXTEND": tracer.scene.EXTEND_EXTEND,
                 "CLIP": tracer.scene.EXTEND_CLIP}

    def __init__(self, report):
        self.report = report
        self.entries = []
        self._means = []
        self._index = {}
        self._images = {}

    def image_pixels(self, image, where):
        """read_image's (pixels, srgb), each image read once."""
        key = (image.as_pointer(), image.colorspace_settings.name) if image is not None else None
        if key not in self._images:
            self._images[key] = read_image(image, self.report, where)
        return self._images[key]

    def _add(self, key, entry, mean):
        if key not in self._index:
            self._index[key] = len(self.entries)
            self.entries.append(entry)
            self._means.append(np.asarray(mean, np.float64))
        return self._index[key]

    def image(self, node, coordinates, mapping, where):
        """Texture index of an Image Texture node, or -1 when its image cannot be read."""
        pixels, srgb = self.image_pixels(node.image, where)
        if pixels is None:
            return -1
        if node.extension == "MIRROR":
            self.report("WARNING", f"{where}: Mirror extension is not supported; using Repeat")
        if node.projection != "FLAT":
            self.report("WARNING", f"{where}: {node.projection} projection is not supported; using Flat")
        interpolation = self.INTERPOLATION.get(node.interpolation, tracer.scene.INTERP_LINEAR)
        extension = self.EXTENSION.get(node.extension, tracer.scene.EXTEND_REPEAT)
        key = ("image", node.image.as_pointer(), node.image.colorspace_settings.name, coordinates, interpolation,
               extension, mapping.tobytes())
        entry = tracer.image_texture(pixels, coordinates=coordinates, interpolation=interpolation,
                                     extension=extension, mapping=mapping, srgb=srgb)
        # the mean colour baked into other lobes is that of the scene-linear texels
        linear = decode_srgb(pixels[:, :, :3]) if srgb else pixels[:, :, :3]
        return self._add(key, entry, linear.reshape(-1, 3).astype(np.float64).mean(axis=0))

    def checker(self, color1, color2, scale, coordinates, mapping):
        key = ("checker", tuple(color1), tuple(color2), float(scale), coordinates, mapping.tobytes())
        entry = tracer.checker_texture(color1, color2, scale=scale, coordinates=coordinates, mapping=mapping)
        return self._add(key, entry, (np.asarray(color1) + np.asarray(color2)) / 2)

    def mean_color(self, index):
        return self._means[index]

    def textures(self):
        return tracer.Textures.build(self.entries)


# -- lobes -----------------------------------------------------------------------------------------

class Lobes:
    """The closures of a shader, premultiplied by their weights, so mixing is linear.

    Colour lobes (3,): diffuse, metal (weight x F0), mirror, emission; specular is coat x Specular Tint.
    Scalars: metal_weight, coat, transmission (refraction_only: the part of it from Refraction BSDFs),
    transparency (coverage lost to Transparent BSDFs / Alpha; transparent_color is the light they pass);
    *_sum fields are weight x value, divided out at the end.
    texture / mask: the one texture this shader uses and the TEX_* lobes it multiplies.
    """

    FIELDS = COLOR_LOBES + ("transmission_tint_sum", "ior_sum", "transparent_color", "metal_weight", "coat",
                            "coat_ior_sum", "transmission", "refraction_only", "transparency", "roughness_sum",
                            "roughness_weight")

    def __init__(self):
        for name in COLOR_LOBES + ("transmission_tint_sum", "ior_sum", "transparent_color"):
            setattr(self, name, np.zeros(3))
        for name in ("metal_weight", "coat", "coat_ior_sum", "transmission", "refraction_only", "transparency",
                     "roughness_sum", "roughness_weight"):
            setattr(self, name, 0.0)
        self.texture, self.mask = -1, 0

    def scaled(self, factor):
        result = Lobes()
        for name in self.FIELDS:
            setattr(result, name, getattr(self, name) * factor)
        result.texture, result.mask = self.texture, self.mask
        return result

    def lobe_value(self, lobe):
        return float(np.max(getattr(self, "transmission_tint_sum" if lobe == "transmission" else lobe)))


def combine(first, second, context):
    """first + second, reconciling their textures (a row has one texture)."""
    first, second = _reconcile(first, second, context), _reconcile(second, first, context)
    result = Lobes()
    for name in Lobes.FIELDS:
        setattr(result, name, getattr(first, name) + getattr(second, name))
    textured = first if first.texture >= 0 else second
    result.texture = textured.texture
    result.mask = first.mask | second.mask
    return result


def _reconcile(lobes, other, context):
    """lobes with its texture baked to the texture's mean colour where it cannot share one row's texture
    with other: a different texture, or the same lobe untextured in other."""
    if lobes.texture < 0:
        return lobes
    bake_all = other.texture >= 0 and other.texture != lobes.texture
    bake = [lobe for lobe, bit in MASK_OF_LOBE.items() if lobes.mask & bit and (
        bake_all or (not other.mask & bit and other.lobe_value(lobe) > 0))]
    if not bake:
        return lobes
    if bake_all and context is not None:
        context.unsupported("texture", "a second texture (one texture per material; its mean colour is used)")
    result = lobes.scaled(1.0)
    mean = context.textures.mean_color(lobes.texture) if context is not None else np.ones(3)
    for lobe in bake:
        if lobe == "transmission":
            result.transmission_tint_sum = result.transmission_tint_sum * mean
        else:
            setattr(result, lobe, getattr(result, lobe) * mean)
        result.mask &= ~MASK_OF_LOBE[lobe]
    if result.mask == 0:
        result.texture = -1
    return result


def row_from_lobes(name, lobes):
    """A tracer material_row dict from premultiplied lobes.

    The tracer lets (1 - alpha) pass straight through and shades the rest with the row's lobes, as
    Cycles mixes a Transparent BSDF with the surface: so the lobes are un-premultiplied by alpha.
    """
    alpha = float(np.clip(1.0 - lobes.transparency, 0.0, 1.0))
    opaque = 1.0 / alpha if alpha > 1e-6 else 0.0
    transmission, coat, metal = lobes.transmission, lobes.coat, lobes.metal_weight
    row = dict(
        name=name,
        diffuse_color=lobes.diffuse * opaque, mirror_color=lobes.mirror * opaque, emission=lobes.emission * opaque,
        # The tracer reflects coat_weight x Fresnel(coat_ior) x specular_color: the tint is per unit of coat.
        specular_color=lobes.specular / coat if coat > 0 else np.ones(3),
        metal_weight=metal * opaque, metal_color=lobes.metal / metal if metal > 0 else np.zeros(3),
        coat_weight=coat * opaque, coat_ior=lobes.coat_ior_sum / coat if coat > 0 else 1.5,
        transmission_weight=transmission * opaque,
        transmission_color=lobes.transmission_tint_sum / transmission if transmission > 0 else np.ones(3),
        ior=lobes.ior_sum / transmission if transmission > 0 else np.full(3, 1.5),
        glass_reflection=1.0 - lobes.refraction_only / transmission if transmission > 0 else 1.0,
        # what passes straight through is not shaded, so it is not divided by alpha
        transparent_color=lobes.transparent_color,
        roughness=lobes.roughness_sum / lobes.roughness_weight if lobes.roughness_weight > 0 else 0.5,
        alpha=alpha, texture=lobes.texture, texture_mask=lobes.mask if lobes.texture >= 0 else 0)
    for key, value in row.items():
        if isinstance(value, np.ndarray):
            row[key] = np.maximum(np.nan_to_num(value), 0.0)
    return row


# -- node evaluation -------------------------------------------------------------------------------

def ior_from_f0(f0):
    root = np.sqrt(np.clip(f0, 0.0, 0.9999))
    return (1 + root) / (1 - root)


def f0_from_ior(ior):
    return ((ior - 1) / (ior + 1)) ** 2


class _Context:
    """What one material's evaluation needs: the report, textures, warnings so far."""

    def __init__(self, material, textures, report):
        self.material = material
        self.textures = textures
        self.report = report
        self.warnings = {}

    def unsupported(self, key, description):
        self.warnings.setdefault(key, description)

    def where(self, node):
        return f"Material '{self.material.name}', node '{node.name}'"

    def viewport_color(self):
        return np.array(tuple(self.material.diffuse_color)[:3], np.float64)


def _node_label(node):
    return f"'{node.name}' ({node.bl_label})"


def _value(socket, stack, context):
    source = follow_link(socket, stack)
    if source.output is None:
        return _default(source.socket, 1)
    node = source.output.node
    if node.type == "VALUE":
        return float(source.output.default_value)
    context.unsupported(node.name, f"{_node_label(node)} on {socket.name} (using its value)")
    return _default(source.socket, 1)


def _coordinates(socket, stack, context, default):
    """(COORDS_*, (3, 4) mapping) of a texture's Vector input."""
    mapping = np.eye(3, 4)
    source = follow_link(socket, stack)
    while source.output is not None:
        node = source.output.node
        if node.type == "MAPPING":
            affine = mapping_matrix(node, context.report, context.where(node))
            if affine is not None:
                mapping = _compose(mapping, affine)
            source = follow_link(node.inputs["Vector"], source.stack)
            continue
        if node.type == "TEX_COORD" and source.output.name in ("UV", "Generated"):
            kind = tracer.scene.COORDS_UV if source.output.name == "UV" else tracer.scene.COORDS_GENERATED
            return kind, mapping
        if node.type == "UVMAP":
            return tracer.scene.COORDS_UV, mapping
        context.unsupported(node.name, f"{_node_label(node)} as texture coordinates (using the default)")
        break
    return default, mapping


def _color(socket, stack, context):
    """(rgb (3,), texture index or -1) of a colour input; with a texture the colour is white."""
    source = follow_link(socket, stack)
    if source.output is None:
        return _default(source.socket), -1
    node, output = source.output.node, source.output
    if node.type == "RGB":
        return np.array(tuple(output.default_value)[:3], np.float64), -1
    if node.type == "TEX_IMAGE" and output.name == "Color":
        coordinates, mapping = _coordinates(node.inputs["Vector"], source.stack, context, tracer.scene.COORDS_UV)
        index = context.textures.image(node, coordinates, mapping, context.where(node))
        if index < 0:
            return np.array(MISSING_IMAGE), -1
        return np.ones(3), index
    if node.type == "TEX_CHECKER" and output.name == "Color":
        colors = []
        for name in ("Color1", "Color2"):
            inner = follow_link(node.inputs[name], source.stack)
            if inner.output is not None:
                context.unsupported(inner.output.node.name,
                                    f"{_node_label(inner.output.node)} on a Checker colour (using its value)")
            colors.append(_default(inner.socket))
        scale = _value(node.inputs["Scale"], source.stack, context)
        coordinates, mapping = _coordinates(node.inputs["Vector"], source.stack, context,
                                            tracer.scene.COORDS_GENERATED)
        return np.ones(3), context.textures.checker(colors[0], colors[1], scale, coordinates, mapping)
    context.unsupported(node.name, f"{_node_label(node)} on {socket.name} (using its default colour)")
    return _default(source.socket), -1


def _colored(lobes, lobe, color, texture):
    """Set a colour lobe (premultiplied weight already in color) and note its texture."""
    if lobe == "transmission":
        lobes.transmission_tint_sum = lobes.transmission_tint_sum + color
    else:
        setattr(lobes, lobe, getattr(lobes, lobe) + color)
    if texture >= 0:
        lobes.texture = texture
        lobes.mask |= MASK_OF_LOBE[lobe]


def _principled(node, stack, context):
    inputs = node.inputs
    base, texture = _color(inputs["Base Color"], stack, context)
    metallic = float(np.clip(_value(inputs["Metallic"], stack, context), 0, 1))
    roughness = float(np.clip(_value(inputs["Roughness"], stack, context), 0, 1))
    ior = max(_value(inputs["IOR"], stack, context), 1e-3)
    transmission = float(np.clip(_value(inputs["Transmission Weight"], stack, context), 0, 1))
    level = max(_value(inputs["Specular IOR Level"], stack, context), 0.0)
    tint, _ = _color(inputs["Specular Tint"], stack, context)
    emission_color, emission_texture = _color(inputs["Emission Color"], stack, context)
    emission_strength = _value(inputs["Emission Strength"], stack, context)
    alpha = float(np.clip(_value(inputs["Alpha"], stack, context), 0, 1))
    for name in ("Subsurface Weight", "Coat Weight", "Sheen Weight", "Thin Film Thickness"):
        socket = inputs.get(name)
        if socket is not None and (socket.is_linked or float(socket.default_value) > 0):
            context.unsupported(f"{node.name}:{name}", f"{_node_label(node)} {name} (ignored)")
    normal = inputs.get("Normal")
    if normal is not None and follow_link(normal, stack).output is not None:
        context.unsupported(f"{node.name}:Normal", f"{_node_label(node)} Normal input (ignored)")

    lobes = Lobes()
    dielectric = (1 - metallic) * (1 - transmission)
    _colored(lobes, "metal", metallic * base, texture if metallic > 0 else -1)
    lobes.metal_weight = metallic
    lobes.transmission = (1 - metallic) * transmission
    _colored(lobes, "transmission", lobes.transmission * base, texture if lobes.transmission > 0 else -1)
    lobes.ior_sum = lobes.transmission * tracer.dispersive_ior(ior, abbe_number(context.material))
    _colored(lobes, "diffuse", dielectric * base, texture if dielectric > 0 else -1)
    # Specular IOR Level scales the layer's normal-incidence reflectance (0.5 = the IOR's own Fresnel):
    # Cycles turns it into an adjusted IOR, so the Fresnel curve keeps its shape.
    if level > 0 and dielectric > 0:
        lobes.coat = dielectric
        lobes.coat_ior_sum = dielectric * float(ior_from_f0(f0_from_ior(ior) * 2 * level))
        lobes.specular = dielectric * tint
    emission = emission_color * emission_strength
    _colored(lobes, "emission", emission, emission_texture if emission_strength > 0 else -1)
    if emission_texture >= 0 and emission_strength > 0 and texture >= 0 and emission_texture != texture:
        lobes = _reconcile(lobes, _only_texture(texture), context)
    lobes.roughness_sum, lobes.roughness_weight = roughness, 1.0
    if alpha < 1:
        lobes = lobes.scaled(alpha)
        lobes.transparency = 1 - alpha
        lobes.transparent_color = np.full(3, 1 - alpha)
    return lobes


def _only_texture(texture):
    marker = Lobes()
    marker.texture = texture
    return marker


def _glass(node, stack, context):
    color, texture = _color(node.inputs["Color"], stack, context)
    lobes = Lobes()
    lobes.transmission = 1.0
    # Cycles' Refraction BSDF has no Fresnel reflection: all of its light refracts.
    lobes.refraction_only = 1.0 if node.type == "BSDF_REFRACTION" else 0.0
    _colored(lobes, "transmission", color, texture)
    ior = max(_value(node.inputs["IOR"], stack, context), 1e-3)
    lobes.ior_sum = tracer.dispersive_ior(ior, abbe_number(context.material)).astype(np.float64)
    lobes.roughness_sum, lobes.roughness_weight = _value(node.inputs["Roughness"], stack, context), 1.0
    return lobes


def _simple(node, stack, context, lobe, with_roughness=True):
    color, texture = _color(node.inputs["Color"], stack, context)
    lobes = Lobes()
    _colored(lobes, lobe, color, texture)
    if with_roughness and "Roughness" in node.inputs:
        lobes.roughness_sum, lobes.roughness_weight = _value(node.inputs["Roughness"], stack, context), 1.0
    return lobes


def _emission(node, stack, context):
    color, texture = _color(node.inputs["Color"], stack, context)
    strength = _value(node.inputs["Strength"], stack, context)
    lobes = Lobes()
    _colored(lobes, "emission", color * strength, texture)
    return lobes


def _transparent(node, stack, context):
    # The colour is what passes straight through (and through shadows); coverage is 1 - its mean, as
    # Cycles computes a pixel's alpha from the transparent closures' average weight.
    color, texture = _color(node.inputs["Color"], stack, context)
    if texture >= 0:
        color = color * context.textures.mean_color(texture)
        context.unsupported(f"{node.name}:Color", f"{_node_label(node)} with a texture (its mean colour is used)")
    lobes = Lobes()
    lobes.transparent_color = np.clip(np.asarray(color, np.float64), 0, None)
    lobes.transparency = float(np.clip(np.mean(color), 0, 1))
    return lobes


def _shader_inputs(node):
    return [socket for socket in node.inputs if socket.type == "SHADER"]


def evaluate_shader(socket, stack, context, depth=0):
    """Lobes of whatever feeds the shader input `socket`."""
    source = follow_link(socket, stack)
    if source.output is None:
        return Lobes()  # nothing connected: Cycles renders black
    node, stack = source.output.node, source.stack
    kind = node.type
    if depth > 64:
        context.unsupported(node.name, f"{_node_label(node)}: shader tree too deep")
        return Lobes()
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
        factor = float(np.clip(_value(node.inputs["Fac"], stack, context), 0, 1))
        first, second = _shader_inputs(node)[:2]
        return combine(evaluate_shader(first, stack, context, depth + 1).scaled(1 - factor),
                       evaluate_shader(second, stack, context, depth + 1).scaled(factor), context)
    if kind == "ADD_SHADER":
        first, second = _shader_inputs(node)[:2]
        return combine(evaluate_shader(first, stack, context, depth + 1),
                       evaluate_shader(second, stack, context, depth + 1), context)
    context.unsupported(node.name, f"{_node_label(node)} (using the material's viewport colour)")
    lobes = Lobes()
    lobes.diffuse = context.viewport_color()
    return lobes


def material_row_from_blender(material, report, textures=None):
    """(row dict of tracer.material_row keywords, texture entries) of a bpy Material (None = default grey).

    textures: a TextureTable shared between materials; row['texture'] indexes its entries.
    One warning per material lists every node it could not read.
    """
    textures = TextureTable(report) if textures is None else textures
    if material is None:
        return dict(name="Default", diffuse_color=DEFAULT_GREY), textures.entries
    context = _Context(material, textures, report)
    if not compat.uses_nodes(material):
        lobes = Lobes()
        lobes.diffuse = context.viewport_color()
        lobes.roughness_sum, lobes.roughness_weight = float(material.roughness), 1.0
    else:
        output = compat.active_output(material.node_tree, "OUTPUT_MATERIAL")
        lobes = Lobes() if output is None else evaluate_shader(output.inputs["Surface"], (), context)
    if context.warnings:
        report("WARNING", f"Material '{material.name}': unsupported " + "; ".join(context.warnings.values()))
    return row_from_lobes(material.name, lobes), textures.entries


class MaterialTable:
    """Global material rows, one per Blender material (by original data-block), plus their textures."""

    def __init__(self, report):
        self.report = report
        self.rows = []
        self._index = {}
        self.texture_table = TextureTable(report)

    def row_index(self, material):
        key = None if material is None else material.original.as_pointer()
        index = self._index.get(key)
        if index is None:
            try:
                row, _ = material_row_from_blender(material, self.report, self.texture_table)
            except Exception as error:  # a broken node tree must not stop the render; say which
                self.report("WARNING", f"Material '{material.name}': cannot read it ({error}); using grey")
                row = dict(name=material.name, diffuse_color=DEFAULT_GREY)
            index = self._index[key] = len(self.rows)
            self.rows.append(row)
        return index

    def materials(self):
        rows = self.rows or [dict(name="Default", diffuse_color=DEFAULT_GREY)]
        return tracer.Materials.make(rows)

    def textures(self):
        return self.texture_table.textures()
