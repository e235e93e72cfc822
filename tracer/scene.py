"""The tracer's data model: the only contract between the Blender add-on and the renderer.

Every field is a contiguous numpy array (or a plain scalar), converted and shape-checked on
construction. Units and conventions are Blender's (see FACTS.md): metres, radiance in W/(sr m^2),
light strengths as Cycles reads a light's Power, cameras looking along local -Z with +Y up.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field

import numpy as np

FORMAT_VERSION = 2   # 2: material programs (Programs), mesh attributes for them, Materials.absorption

# Light types (Lights.kind)
POINT, SPOT, SUN, AREA = 0, 1, 2, 3
LIGHT_KINDS = {"POINT": POINT, "SPOT": SPOT, "SUN": SUN, "AREA": AREA}
# Area light shapes (Lights.shape)
RECTANGLE, ELLIPSE = 0, 1
# Which rays see a light with a size (Lights.visibility bits; as Cycles' light Ray Visibility), or the world
# (World.visibility, also VISIBLE_DIFFUSE: its light on diffuse surfaces)
VISIBLE_CAMERA, VISIBLE_GLOSSY, VISIBLE_TRANSMISSION, VISIBLE_DIFFUSE = 1, 2, 4, 8
VISIBLE_ALL = VISIBLE_CAMERA | VISIBLE_GLOSSY | VISIBLE_TRANSMISSION | VISIBLE_DIFFUSE
# Camera projections (Camera.projection)
PERSPECTIVE, ORTHOGRAPHIC = 0, 1
# Sensor fit (Camera.sensor_fit)
FIT_AUTO, FIT_HORIZONTAL, FIT_VERTICAL = 0, 1, 2
# Texture kinds (Textures.kind)
TEXTURE_IMAGE, TEXTURE_CHECKER = 0, 1
# Texture coordinates (Textures.coordinates)
COORDS_UV, COORDS_GENERATED = 0, 1
# Texture interpolation / extension
INTERP_LINEAR, INTERP_CLOSEST = 0, 1
EXTEND_REPEAT, EXTEND_EXTEND, EXTEND_CLIP = 0, 1, 2


class SceneError(ValueError):
    """Malformed scene data; the message names the field and what is wrong."""


def _array(name, value, dtype, shape):
    """Convert value to a C-contiguous array of dtype and check it against shape.

    shape uses None for a free dimension, e.g. (None, 3).
    """
    try:
        array = np.ascontiguousarray(value, dtype=dtype)
    except (TypeError, ValueError) as error:
        raise SceneError(f"{name}: cannot convert to {np.dtype(dtype).name}: {error}") from None
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        wanted = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise SceneError(f"{name}: expected shape {wanted}, got {array.shape}")
    return array


def _check_fields(obj, specs):
    """specs: {field: (dtype, shape)}; converts every listed field in place."""
    prefix = type(obj).__name__
    for name, (dtype, shape) in specs.items():
        setattr(obj, name, _array(f"{prefix}.{name}", getattr(obj, name), dtype, shape))


def _same_length(obj, names, length, what):
    for name in names:
        if len(getattr(obj, name)) != length:
            raise SceneError(f"{type(obj).__name__}.{name}: expected {length} rows (one per {what}), "
                             f"got {len(getattr(obj, name))}")


@dataclass
class Mesh:
    """All triangles of the scene, merged, in world space, and the per-corner attributes material programs
    read (tracer.programs); the add-on exports an attribute only when some program reads it."""
    vertices: np.ndarray            # (V, 3) float32, world-space positions
    triangles: np.ndarray           # (T, 3) int32, indices into vertices
    normals: np.ndarray             # (T, 3, 3) float32, per-corner unit shading normals
    material_index: np.ndarray      # (T,) int32, row in Materials
    uvs: np.ndarray = None          # (K, T, 3, 2) float32 per-corner UV maps (a (T, 3, 2) array is map 0), or
    #                                 (0, T, 3, 2) when no program reads one
    generated: np.ndarray = None    # (T, 3, 3) float32 per-corner Generated coords, or (0, 3, 3)
    uv_names: np.ndarray = None     # (K,) str, each UV map's Blender name; "" = the mesh's active render map
    tangents: np.ndarray = None     # (J, T, 3, 4) float32 per corner: world-space unit tangent of UV map
    #                                 tangent_uv[j] (MikkTSpace, as Cycles) and the bitangent sign (+-1)
    tangent_uv: np.ndarray = None   # (J,) int32, the UV map (index into uvs) each tangent set belongs to
    colors: np.ndarray = None       # (L, T, 3, 4) float32 per-corner attributes by name (colour attributes in
    #                                 scene-linear RGBA; other attributes as (x, y, z, 1))
    color_names: np.ndarray = None  # (L,) str, the attributes' Blender names; "" = the active render colour
    object_index: np.ndarray = None  # (T,) int32 row of object_matrix each triangle belongs to, or (0,)
    object_matrix: np.ndarray = None  # (O, 3, 4) float32 object-to-world (Object / Normal coordinates)

    def __post_init__(self):
        count = len(np.atleast_1d(np.asarray(self.material_index)))
        uvs = np.zeros((0, count, 3, 2), np.float32) if self.uvs is None else np.asarray(self.uvs, np.float32)
        if uvs.ndim == 3:               # one map, the active render one (or none when empty)
            uvs = uvs[None] if len(uvs) else np.zeros((0, count, 3, 2), np.float32)
        self.uvs = uvs
        if self.uv_names is None:
            self.uv_names = np.array([""] * len(self.uvs), dtype=str)
        if self.generated is None:
            self.generated = np.zeros((0, 3, 3), np.float32)
        if self.tangents is None:
            self.tangents = np.zeros((0, count, 3, 4), np.float32)
        if self.tangent_uv is None:
            self.tangent_uv = np.zeros(len(self.tangents), np.int32)
        if self.colors is None:
            self.colors = np.zeros((0, count, 3, 4), np.float32)
        if self.color_names is None:
            self.color_names = np.array([""] * len(self.colors), dtype=str)
        if self.object_index is None:
            self.object_index = np.zeros(0, np.int32)
        if self.object_matrix is None:
            self.object_matrix = np.zeros((0, 3, 4), np.float32)
        _check_fields(self, {
            "vertices": (np.float32, (None, 3)), "triangles": (np.int32, (None, 3)),
            "normals": (np.float32, (None, 3, 3)), "material_index": (np.int32, (None,)),
            "uvs": (np.float32, (None, count, 3, 2)), "generated": (np.float32, (None, 3, 3)),
            "tangents": (np.float32, (None, count, 3, 4)), "tangent_uv": (np.int32, (None,)),
            "colors": (np.float32, (None, count, 3, 4)), "object_index": (np.int32, (None,)),
            "object_matrix": (np.float32, (None, 3, 4)),
        })
        self.uv_names = np.asarray(self.uv_names, dtype=str).reshape(-1)
        self.color_names = np.asarray(self.color_names, dtype=str).reshape(-1)
        count = len(self.triangles)
        _same_length(self, ["normals", "material_index"], count, "triangle")
        for optional in ("generated", "object_index"):
            if len(getattr(self, optional)) not in (0, count):
                raise SceneError(f"Mesh.{optional}: expected 0 or {count} rows, got {len(getattr(self, optional))}")
        for names, values in (("uv_names", "uvs"), ("tangent_uv", "tangents"), ("color_names", "colors")):
            if len(getattr(self, names)) != len(getattr(self, values)):
                raise SceneError(f"Mesh.{names}: expected one entry per Mesh.{values} set ({len(getattr(self, values))}), "
                                 f"got {len(getattr(self, names))}")
        if len(self.tangent_uv) and (self.tangent_uv.min() < 0 or self.tangent_uv.max() >= len(self.uvs)):
            raise SceneError("Mesh.tangent_uv: refers to a UV map that does not exist")
        if len(self.object_index) and (self.object_index.min() < 0 or self.object_index.max() >= len(self.object_matrix)):
            raise SceneError("Mesh.object_index: refers to an object_matrix row that does not exist")
        if count and (self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices)):
            raise SceneError("Mesh.triangles: index out of range of Mesh.vertices")

    @property
    def triangle_count(self):
        return len(self.triangles)

    @classmethod
    def empty(cls):
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0))


@dataclass
class Materials:
    """One row per material. A hit's response is the sum of these lobes:

    emission + diffuse (Lambert) + highlight from lights (specular, roughness)
    + metal_weight x metal (Schlick reflection, F0 = metal_color per channel) + mirror (constant reflectance)
    + coat (dielectric Fresnel reflection at coat_ior; what it reflects is taken from the diffuse)
    + transmission (glass: exact or Schlick Fresnel split into reflection and refraction, tinted).
    alpha < 1 shades only alpha of the light with these lobes and lets transparent_color pass straight
    through (also to shadow rays); alpha is the coverage the film sees. absorption is the medium inside
    (Volume Absorption: Beer-Lambert coefficient per metre and channel).

    A material with a program (Programs.material_program >= 0) computes the channels its program writes per
    hit; its row then holds an estimate of their mean (what per-material set-up such as the emitters' power
    uses), never what a hit sees.
    """
    names: np.ndarray               # (M,) str, material names (for messages)
    diffuse_color: np.ndarray       # (M, 3) float32, Lambert albedo (weights folded in)
    specular_color: np.ndarray      # (M, 3) float32, tint of highlights from lights
    roughness: np.ndarray           # (M,) float32, Blender roughness (alpha = r^2) for highlights / glossy lobes
    metal_color: np.ndarray         # (M, 3) float32, metallic F0 per channel (Schlick): the base colour
    mirror_color: np.ndarray        # (M, 3) float32, plain mirror reflectance Ks (Glossy BSDF)
    coat_weight: np.ndarray         # (M,) float32, dielectric specular layer weight (Specular IOR Level x (1-metallic))
    coat_ior: np.ndarray            # (M,) float32, IOR of that layer
    transmission_weight: np.ndarray  # (M,) float32, Kt: weight of the glass lobe
    transmission_color: np.ndarray  # (M, 3) float32, tint of both glass lobes
    ior: np.ndarray                 # (M, 3) float32, glass IOR per colour channel (equal unless dispersive)
    emission: np.ndarray            # (M, 3) float32, emitted radiance
    alpha: np.ndarray               # (M,) float32, coverage; 1 = opaque
    metal_weight: np.ndarray = None  # (M,) float32, weight of the metal lobe (Principled Metallic); None = 0
    transparent_color: np.ndarray = None  # (M, 3) float32, light passing straight through; None = 1 - alpha
    glass_reflection: np.ndarray = None  # (M,) float32, 1 = Glass (Fresnel split), 0 = Refraction BSDF (no
    #                                       reflection: all light refracts); None = 1
    glass_reflection_color: np.ndarray = None  # (M, 3) float32, tint of the glass lobe's reflection: a Glass
    #                                       BSDF's colour (as its transmission), a Principled's Specular Tint
    #                                       (its transmission: the square root of Base Color); None =
    #                                       transmission_color
    absorption: np.ndarray = None   # (M, 3) float32, Beer-Lambert coefficient per metre inside; None = 0
    bump_correction: np.ndarray = None  # (M,) float32, 1 = Cycles' Bump Map Correction (Material > Settings >
    #                                     Surface) on, as by default; 0 = off: a Normal Map / Bump normal is used
    #                                     as it is (bsdf.bump_shadowing and valid_reflection_normal skipped); None = 1

    def __post_init__(self):
        count = len(np.atleast_1d(self.roughness))
        if self.metal_weight is None:
            self.metal_weight = np.zeros(count, np.float32)
        if self.transparent_color is None:
            self.transparent_color = np.repeat(1.0 - np.asarray(self.alpha, np.float32).reshape(-1, 1), 3, axis=1)
        if self.glass_reflection is None:
            self.glass_reflection = np.ones(count, np.float32)
        if self.glass_reflection_color is None:
            self.glass_reflection_color = np.array(self.transmission_color, np.float32, copy=True).reshape(-1, 3)
        if self.absorption is None:
            self.absorption = np.zeros((count, 3), np.float32)
        if self.bump_correction is None:
            self.bump_correction = np.ones(count, np.float32)
        _check_fields(self, {
            "diffuse_color": (np.float32, (None, 3)), "specular_color": (np.float32, (None, 3)),
            "roughness": (np.float32, (None,)), "metal_color": (np.float32, (None, 3)),
            "mirror_color": (np.float32, (None, 3)), "coat_weight": (np.float32, (None,)),
            "coat_ior": (np.float32, (None,)), "transmission_weight": (np.float32, (None,)),
            "transmission_color": (np.float32, (None, 3)), "ior": (np.float32, (None, 3)),
            "emission": (np.float32, (None, 3)), "alpha": (np.float32, (None,)),
            "metal_weight": (np.float32, (None,)), "transparent_color": (np.float32, (None, 3)),
            "glass_reflection": (np.float32, (None,)), "glass_reflection_color": (np.float32, (None, 3)),
            "absorption": (np.float32, (None, 3)),
            "bump_correction": (np.float32, (None,)),
        })
        self.names = np.asarray(self.names, dtype=str).reshape(-1)
        count = len(self.diffuse_color)
        _same_length(self, [f.name for f in dataclasses.fields(self)], count, "material")
        for name in ("diffuse_color", "metal_color", "mirror_color", "transmission_color", "emission",
                     "roughness", "coat_weight", "transmission_weight", "alpha", "specular_color", "metal_weight",
                     "transparent_color", "glass_reflection", "glass_reflection_color", "absorption",
                     "bump_correction"):
            values = getattr(self, name)
            if not np.all(np.isfinite(values)) or np.any(values < 0):
                raise SceneError(f"Materials.{name}: values must be finite and >= 0")
        if np.any(self.ior <= 0) or np.any(self.coat_ior <= 0) or not np.all(np.isfinite(self.ior)):
            raise SceneError("Materials.ior / coat_ior: must be finite and > 0")

    @property
    def count(self):
        return len(self.diffuse_color)

    @classmethod
    def make(cls, rows):
        """Build from material_row() dicts, or from dicts of material_row() keyword arguments."""
        rows = [row if "names" in row else material_row(**row) for row in rows]
        return cls(**{f.name: np.array([row[f.name] for row in rows]) if rows else _empty_material_field(f.name)
                      for f in dataclasses.fields(cls)})


def material_row(name="Material", diffuse_color=(0.8, 0.8, 0.8), specular_color=(0, 0, 0), roughness=0.5,
                 metal_color=(0, 0, 0), metal_weight=0.0, mirror_color=(0, 0, 0), coat_weight=0.0, coat_ior=1.5,
                 transmission_weight=0.0, transmission_color=(1, 1, 1), ior=1.5, emission=(0, 0, 0),
                 alpha=1.0, transparent_color=None, glass_reflection=1.0, absorption=(0, 0, 0),
                 bump_correction=1.0, glass_reflection_color=None):
    """One material row as a dict; the defaults are Blender's default grey diffuse.

    transparent_color defaults to (1 - alpha) grey: what Principled's Alpha lets through; glass_reflection_color
    to transmission_color (a Glass BSDF's one colour).
    """
    ior = np.broadcast_to(np.asarray(ior, np.float32), (3,)).copy()
    if transparent_color is None:
        transparent_color = np.full(3, 1.0 - float(alpha), np.float32)
    return dict(names=name, diffuse_color=diffuse_color, specular_color=specular_color, roughness=roughness,
                metal_color=metal_color, metal_weight=metal_weight, mirror_color=mirror_color,
                coat_weight=coat_weight, coat_ior=coat_ior,
                transmission_weight=transmission_weight, transmission_color=transmission_color, ior=ior,
                emission=emission, alpha=alpha, transparent_color=transparent_color,
                glass_reflection=glass_reflection, absorption=absorption, bump_correction=bump_correction,
                glass_reflection_color=transmission_color if glass_reflection_color is None else glass_reflection_color)


# Materials fields with one value per colour channel, (M, 3); the others are (M,).
MATERIAL_COLOR_FIELDS = frozenset({"diffuse_color", "specular_color", "metal_color", "mirror_color",
                                   "transmission_color", "ior", "emission", "transparent_color", "absorption",
                                   "glass_reflection_color"})


def _empty_material_field(name):
    if name == "names":
        return np.zeros(0, dtype=str)
    return np.zeros((0, 3) if name in MATERIAL_COLOR_FIELDS else (0,))


def dispersive_ior(ior, abbe):
    """Per-channel IOR (R, G, B) from the d-line IOR and an Abbe number (0 = no dispersion).

    Cauchy's two-term fit n(lambda) = A + B / lambda^2 through n_d at 587.6 nm with
    V = (n_d - 1) / (n_F - n_C), F = 486.1 nm, C = 656.3 nm; channels sampled at 600 / 550 / 450 nm.
    """
    ior = float(ior)
    if abbe <= 0:
        return np.full(3, ior, np.float32)
    d, f, c = 0.5876, 0.4861, 0.6563
    b = (ior - 1.0) / abbe / (1 / f**2 - 1 / c**2)
    a = ior - b / d**2
    wavelengths = np.array([0.600, 0.550, 0.450])
    return (a + b / wavelengths**2).astype(np.float32)


@dataclass
class Textures:
    """Image and procedural textures. Images are stored back to back in one flat texel array.

    Material programs (Programs) look images up by row with the coordinates they compute themselves (their
    OP_IMAGE); coordinates, mapping and the checker fields serve textures.sample_textures only.
    """
    kind: np.ndarray                # (X,) int32, TEXTURE_IMAGE or TEXTURE_CHECKER
    coordinates: np.ndarray         # (X,) int32, COORDS_UV or COORDS_GENERATED
    offset: np.ndarray              # (X,) int64, first texel of the image in texels (images only)
    width: np.ndarray               # (X,) int32
    height: np.ndarray              # (X,) int32
    interpolation: np.ndarray       # (X,) int32, INTERP_*
    extension: np.ndarray           # (X,) int32, EXTEND_*
    color1: np.ndarray              # (X, 3) float32, checker colours (images: unused)
    color2: np.ndarray              # (X, 3) float32
    scale: np.ndarray               # (X,) float32, checker scale
    mapping: np.ndarray             # (X, 3, 4) float32, affine map applied to coordinates (Mapping node)
    texels: np.ndarray              # (N, 4) float32 RGBA, rows bottom-up within each image; RGB scene-linear,
    #                                 or sRGB-encoded where srgb is 1; alpha always linear
    srgb: np.ndarray = None         # (X,) int32, 1 = the image's texels are sRGB-encoded and decoded after
    #                                 interpolation (as Cycles does for sRGB images); None = all 0

    def __post_init__(self):
        if self.srgb is None:
            self.srgb = np.zeros(len(np.atleast_1d(self.kind)), np.int32)
        _check_fields(self, {
            "kind": (np.int32, (None,)), "coordinates": (np.int32, (None,)), "offset": (np.int64, (None,)),
            "width": (np.int32, (None,)), "height": (np.int32, (None,)), "interpolation": (np.int32, (None,)),
            "extension": (np.int32, (None,)), "color1": (np.float32, (None, 3)), "color2": (np.float32, (None, 3)),
            "scale": (np.float32, (None,)), "mapping": (np.float32, (None, 3, 4)), "texels": (np.float32, (None, 4)),
            "srgb": (np.int32, (None,)),
        })
        count = len(self.kind)
        _same_length(self, ["coordinates", "offset", "width", "height", "interpolation", "extension",
                            "color1", "color2", "scale", "mapping", "srgb"], count, "texture")
        if np.any((self.srgb != 0) & (self.srgb != 1)):
            raise SceneError("Textures.srgb: values must be 0 or 1")
        images = self.kind == TEXTURE_IMAGE
        ends = self.offset[images] + self.width[images].astype(np.int64) * self.height[images]
        if np.any(self.width[images] < 1) or np.any(self.height[images] < 1) or (len(ends) and ends.max() > len(self.texels)):
            raise SceneError("Textures: an image's offset/width/height lies outside Textures.texels")

    @property
    def count(self):
        return len(self.kind)

    @classmethod
    def empty(cls):
        return cls.build([])

    @classmethod
    def build(cls, entries):
        """entries: list of dicts with kind and its parameters (see image_texture / checker_texture)."""
        texels, offset, rows = [], 0, []
        for entry in entries:
            entry = dict(entry)
            image = entry.pop("image", None)
            if entry["kind"] == TEXTURE_IMAGE:
                image = np.asarray(image, np.float32)
                if image.ndim == 2:
                    image = image[:, :, None]
                if image.shape[2] < 4:
                    channels = image.shape[2]
                    filled = np.ones(image.shape[:2] + (4,), np.float32)
                    filled[:, :, :3] = image[:, :, :3] if channels >= 3 else image[:, :, :1]
                    image = filled
                entry.update(offset=offset, height=image.shape[0], width=image.shape[1])
                texels.append(image.reshape(-1, 4))
                offset += image.shape[0] * image.shape[1]
            rows.append(entry)
        defaults = dict(coordinates=COORDS_UV, offset=0, width=0, height=0, interpolation=INTERP_LINEAR,
                        extension=EXTEND_REPEAT, color1=(0.8, 0.8, 0.8), color2=(0.2, 0.2, 0.2), scale=5.0,
                        mapping=np.eye(3, 4), srgb=0)
        columns = {}
        for name, default in defaults.items():
            columns[name] = np.array([row.get(name, default) for row in rows]) if rows else np.zeros(
                (0,) + np.shape(default))
        columns["kind"] = np.array([row["kind"] for row in rows], np.int32)
        texels = np.concatenate(texels) if texels else np.zeros((0, 4), np.float32)
        return cls(texels=texels, **columns)


def image_texture(image, coordinates=COORDS_UV, interpolation=INTERP_LINEAR, extension=EXTEND_REPEAT,
                  mapping=None, srgb=False):
    """image: (H, W, C) float, rows bottom-up (Blender's pixel order); scene-linear, or with srgb its
    colour channels sRGB-encoded (tracer.textures.encode_srgb), decoded after interpolation."""
    return dict(kind=TEXTURE_IMAGE, image=image, coordinates=coordinates, interpolation=interpolation,
                extension=extension, mapping=np.eye(3, 4) if mapping is None else mapping, srgb=int(bool(srgb)))


def checker_texture(color1, color2, scale=5.0, coordinates=COORDS_GENERATED, mapping=None):
    return dict(kind=TEXTURE_CHECKER, color1=color1, color2=color2, scale=scale, coordinates=coordinates,
                mapping=np.eye(3, 4) if mapping is None else mapping)


# -- material programs: the format (tracer.programs runs them, the add-on compiles them) ---------------
# An instruction is one int32 row: [opcode, channel mask, dst, a, b, c, d, param]. Registers hold 4 float32
# each (a scalar in .x, a vector or colour in .xyz, a texture's alpha in .w); operands a-d are registers or
# -1 (unused / the default the opcode names); param packs the opcode's options (see the OP_* notes).
OP, MASK, DST, A, B, C, D, PARAM = range(8)
INSTRUCTION_WIDTH = 8
(OP_CONST,          # dst = constants[param]
 OP_INPUT,          # dst = hit input INPUT_* (param & 0xff), at bump offset param >> 8 (a: filter width)
 OP_UV,             # dst = (u, v, 0, 0) of Mesh.uvs[param & 0xff] at bump offset param >> 8 (a: filter width)
 OP_ATTRIBUTE,      # dst = Mesh.colors[param & 0xff] at bump offset param >> 8 (a: filter width)
 OP_MATH,           # dst[i] = MATH_OPERATIONS[k](a[i], b[i], c[i]) for i < width; param = k | (width - 1) << 8
 #                    | clamp << 10 | a, b, c scalar (use .x for every i) << 11, 12, 13
 OP_VECTOR_MATH,    # dst.xyz / dst.w = VECTOR_MATH_OPERATIONS[param](a, b, c; d.x: scale or IOR)
 OP_MIX,            # dst = a (1 - t) + b t, t = c.x (or c per component with param bit 5); param = width
 #                    | clamp t << 4 | vector factor << 5
 OP_MIX_COLOR,      # dst.xyz = BLEND_TYPES[param & 0xff](t = a.x, b, c); clamp t << 8, clamp result << 9
 OP_RAMP,           # dst = ramps[param & 0xffffff](a.x), interpolated unless param >> 24 == 0 (Constant)
 OP_HSV,            # dst.xyz = Hue/Saturation/Value of colour a by b = (hue, saturation, value), factor c.x
 OP_COLOR_SPACE,    # dst.xyz = COLOR_SPACES[param](a.xyz)
 OP_COMBINE,        # dst = (a.x, b.x, c.x, d.x), -1 operands 0
 OP_COMPONENT,      # dst = a[param] in every component
 OP_MAP_RANGE,      # dst.x = Map Range of a.x from (b.x, b.y) to (b.z, b.w), steps c.x; param = MAP_RANGE_*
 #                    | clamp << 4 | the vector node's rules << 5
 OP_MAPPING,        # dst.xyz = Mapping MAPPING_* (param) of a by location b, rotation c (Euler XYZ), scale d
 OP_AFFINE,         # dst.xyz = M a + t, rows (M | t) = constants[k: k + 3], k = param & 0xffffff; normalised when
 #                    param >> 24
 OP_IMAGE,          # dst = Textures row (param & 0xffffff) looked up at (a.x, a.y): RGBA; param bit 24: colours
 #                    associated with alpha before interpolation (bit 26: in 8 bits), bit 25: divided by the
 #                    alpha after (Cycles' handling of colour images with alpha)
 OP_CHECKER,        # dst.xyz = Checker of colours b, c at a x d.x, dst.w its factor
 OP_FRESNEL,        # dst.x = Fresnel of IOR a.x about normal b (-1: the shading normal)
 OP_LAYER_WEIGHT,   # dst.x, dst.y = Layer Weight Fresnel, Facing of blend a.x about normal b (-1: shading)
 OP_NORMAL_MAP,     # dst.xyz = Normal Map of colour a, strength b.x; param = NORMAL_MAP_* | (tangent set + 1) << 4
 OP_BUMP,           # dst.xyz = Bump from heights a = (centre, dx, dy), b = (strength, distance, filter width),
 #                    normal c (-1: shading); param = invert
 OP_STORE,          # surface[column: column + width] = a; param = column | width << 8
 ) = range(23)
OPCODE_COUNT = 23
# OP_INPUT kinds; those up to INPUT_OBJECT may be taken at a bump offset
(INPUT_POSITION, INPUT_NORMAL, INPUT_GENERATED, INPUT_OBJECT, INPUT_TRUE_NORMAL, INPUT_INCOMING,
 INPUT_BACKFACING, INPUT_OBJECT_NORMAL, INPUT_REFLECTION) = range(9)
# bump offsets of OP_INPUT / OP_UV / OP_ATTRIBUTE: the shading point, or a filter width along dP/dx, dP/dy
BUMP_CENTER, BUMP_DX, BUMP_DY = range(3)
# Blender's Math node operations, then the VM's own (GAMMA: the Gamma node per component; SELECT: b where
# a > 0, else c; CLAMP_MINMAX / CLAMP_RANGE: the Clamp node's two types)
MATH_OPERATIONS = (
    "ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "POWER", "LOGARITHM", "SQRT", "INVERSE_SQRT",
    "ABSOLUTE", "EXPONENT", "MINIMUM", "MAXIMUM", "LESS_THAN", "GREATER_THAN", "SIGN", "COMPARE", "SMOOTH_MIN",
    "SMOOTH_MAX", "ROUND", "FLOOR", "CEIL", "TRUNC", "FRACT", "MODULO", "FLOORED_MODULO", "WRAP", "SNAP",
    "PINGPONG", "SINE", "COSINE", "TANGENT", "ARCSINE", "ARCCOSINE", "ARCTANGENT", "ARCTAN2", "SINH", "COSH",
    "TANH", "RADIANS", "DEGREES", "GAMMA", "SELECT", "CLAMP_MINMAX", "CLAMP_RANGE")
MATH = {name: index for index, name in enumerate(MATH_OPERATIONS)}
# Vector Math operations that are not per component (the others compile to OP_MATH of width 3)
VECTOR_MATH_OPERATIONS = ("CROSS_PRODUCT", "PROJECT", "REFLECT", "REFRACT", "FACEFORWARD", "DOT_PRODUCT",
                          "DISTANCE", "LENGTH", "NORMALIZE")
VECTOR_MATH = {name: index for index, name in enumerate(VECTOR_MATH_OPERATIONS)}
# The Mix node's colour blend types (and the legacy MixRGB's)
BLEND_TYPES = ("MIX", "DARKEN", "MULTIPLY", "BURN", "LIGHTEN", "SCREEN", "DODGE", "ADD", "OVERLAY", "SOFT_LIGHT",
               "LINEAR_LIGHT", "DIFFERENCE", "EXCLUSION", "SUBTRACT", "DIVIDE", "HUE", "SATURATION", "COLOR",
               "VALUE")
BLEND = {name: index for index, name in enumerate(BLEND_TYPES)}
COLOR_SPACES = ("RGB_TO_HSV", "RGB_TO_HSL", "HSV_TO_RGB", "HSL_TO_RGB")
MAP_RANGE_LINEAR, MAP_RANGE_STEPPED, MAP_RANGE_SMOOTHSTEP, MAP_RANGE_SMOOTHERSTEP = range(4)
MAPPING_POINT, MAPPING_TEXTURE, MAPPING_VECTOR, MAPPING_NORMAL = range(4)
NORMAL_MAP_TANGENT, NORMAL_MAP_OBJECT, NORMAL_MAP_WORLD, NORMAL_MAP_BLENDER_OBJECT, NORMAL_MAP_BLENDER_WORLD = range(5)
# Color Ramp tables: Blender's ramp evaluated at i / (RAMP_SIZE - 1), as Cycles bakes it
RAMP_SIZE = 257


@dataclass
class Programs:
    """Per-hit material programs (the idea of Cycles' SVM): each material is its Materials row (constants) or
    a program that overwrites the surface channels it computes (tracer.surface) for every hit.

    A program is a run of instructions (the format above); an instruction's channel mask (CHANNEL bits of
    tracer.surface) says which stored channels depend on it, so a caller that needs only some channels
    (a shadow ray's transparency) skips the rest.
    """
    material_program: np.ndarray = None  # (M,) int32, the program of each material, -1 = constants only
    start: np.ndarray = None        # (P,) int32, first instruction of each program
    count: np.ndarray = None        # (P,) int32, instructions in it
    channels: np.ndarray = None     # (P,) int32, CHANNEL bits of the channels it stores
    registers: np.ndarray = None    # (P,) int32, registers it uses
    instructions: np.ndarray = None  # (I, 8) int32
    constants: np.ndarray = None    # (K, 4) float32
    ramps: np.ndarray = None        # (Q, RAMP_SIZE, 4) float32 Color Ramp tables (RGBA)

    def __post_init__(self):
        defaults = {"material_program": (0,), "start": (0,), "count": (0,), "channels": (0,), "registers": (0,),
                    "instructions": (0, INSTRUCTION_WIDTH), "constants": (0, 4), "ramps": (0, RAMP_SIZE, 4)}
        for name, shape in defaults.items():
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(shape))
        _check_fields(self, {
            "material_program": (np.int32, (None,)), "start": (np.int32, (None,)), "count": (np.int32, (None,)),
            "channels": (np.int32, (None,)), "registers": (np.int32, (None,)),
            "instructions": (np.int32, (None, INSTRUCTION_WIDTH)), "constants": (np.float32, (None, 4)),
            "ramps": (np.float32, (None, RAMP_SIZE, 4)),
        })
        _same_length(self, ["start", "count", "channels", "registers"], len(self.start), "program")
        if not np.all(np.isfinite(self.constants)) or not np.all(np.isfinite(self.ramps)):
            raise SceneError("Programs.constants / ramps: values must be finite")
        if len(self.material_program) and (self.material_program.min() < -1
                                           or self.material_program.max() >= len(self.start)):
            raise SceneError("Programs.material_program: refers to a program that does not exist")
        ends = self.start.astype(np.int64) + self.count
        if np.any(self.start < 0) or np.any(self.count < 0) or (len(ends) and ends.max() > len(self.instructions)):
            raise SceneError("Programs.start / count: a program lies outside Programs.instructions")
        if np.any(self.registers < 0):
            raise SceneError("Programs.registers: must be >= 0")
        code = self.instructions
        if len(code) and (code[:, OP].min() < 0 or code[:, OP].max() >= OPCODE_COUNT):
            raise SceneError("Programs.instructions: unknown opcode")
        # every register an instruction names lies inside its program's register file
        limit = np.full(len(code), -1, np.int64)
        for program in range(len(self.start)):
            limit[self.start[program]:ends[program]] = self.registers[program]
        operands = code[:, DST:PARAM]
        bad = (operands < -1) | (operands >= limit[:, None])
        bad[:, 0] |= code[:, DST] < 0
        bad[code[:, OP] == OP_STORE, 0] = False     # a store names a surface column, not a register
        if np.any(bad[limit >= 0]):
            raise SceneError("Programs.instructions: a register operand is out of its program's range")
        from .surface import SURFACE_WIDTH
        param = code[:, PARAM]
        checks = ((OP_CONST, param, len(self.constants), "a constant"),
                  (OP_AFFINE, (param & 0xffffff) + 2, len(self.constants), "a constant"),
                  (OP_RAMP, param & 0xffffff, len(self.ramps), "a colour ramp"),
                  (OP_STORE, (param & 0xff) + (param >> 8) - 1, SURFACE_WIDTH, "a surface column"),
                  (OP_MATH, param & 0xff, len(MATH_OPERATIONS), "a math operation"),
                  (OP_VECTOR_MATH, param, len(VECTOR_MATH_OPERATIONS), "a vector math operation"),
                  (OP_MIX_COLOR, param & 0xff, len(BLEND_TYPES), "a blend type"),
                  (OP_COLOR_SPACE, param, len(COLOR_SPACES), "a colour space"),
                  (OP_INPUT, param & 0xff, INPUT_REFLECTION + 1, "an input"),
                  (OP_COMPONENT, param, 4, "a component"))
        for opcode, value, bound, what in checks:
            rows = code[:, OP] == opcode
            if np.any(rows) and (value[rows].min() < 0 or value[rows].max() >= bound):
                raise SceneError(f"Programs.instructions: opcode {opcode} refers to {what} that does not exist")

    def check_scene(self, mesh, materials, textures):
        """Errors for references into the rest of the scene: materials, textures, UV maps, attributes."""
        if len(self.material_program) not in (0, materials.count):
            raise SceneError(f"Programs.material_program: expected one row per material ({materials.count}), "
                             f"got {len(self.material_program)}")
        code, param = self.instructions, self.instructions[:, PARAM]
        images = code[:, OP] == OP_IMAGE
        rows = param[images] & 0xffffff
        if np.any(images) and (rows.max() >= textures.count or np.any(textures.kind[rows] != TEXTURE_IMAGE)):
            raise SceneError("Programs.instructions: an image lookup refers to a texture that is not an image")
        for opcode, available, what in ((OP_UV, len(mesh.uvs), "UV map"), (OP_ATTRIBUTE, len(mesh.colors), "attribute")):
            rows = code[:, OP] == opcode
            if np.any(rows) and (np.any(param[rows] & 0xff >= available)):
                raise SceneError(f"Programs.instructions: a program reads a {what} the mesh does not have")
        rows = code[:, OP] == OP_NORMAL_MAP
        if np.any(rows) and np.any((param[rows] >> 4) - 1 >= len(mesh.tangents)):
            raise SceneError("Programs.instructions: a normal map reads a tangent set the mesh does not have")


@dataclass
class Lights:
    """One row per light, in Cycles' units (FACTS.md)."""
    kind: np.ndarray                # (L,) int32, POINT / SPOT / SUN / AREA
    position: np.ndarray            # (L, 3) float32, world position
    direction: np.ndarray           # (L, 3) float32, unit emission axis (the light's local -Z)
    axis_u: np.ndarray              # (L, 3) float32, unit local +X (area size_x and spot frame)
    axis_v: np.ndarray              # (L, 3) float32, unit local +Y
    strength: np.ndarray            # (L, 3) float32, colour x power (W; sun: W/m^2)
    radius: np.ndarray              # (L,) float32, point/spot radius (m)
    spot_size: np.ndarray           # (L,) float32, full cone angle (radians)
    spot_blend: np.ndarray          # (L,) float32, 0..1
    angle: np.ndarray               # (L,) float32, sun angular diameter (radians)
    shape: np.ndarray               # (L,) int32, area RECTANGLE or ELLIPSE
    size_u: np.ndarray              # (L,) float32, area extent along axis_u, object scale applied (m)
    size_v: np.ndarray              # (L,) float32, area extent along axis_v
    spot_scale: np.ndarray = None   # (L, 2) float32, spot cone scale from the object's x/y scale
    visibility: np.ndarray = None   # (L,) int32, VISIBLE_* bits: which rays see a light with a size (Object >
    #                                 Visibility > Ray Visibility); None = glossy and transmission (Cycles' default)

    def __post_init__(self):
        if self.spot_scale is None:
            self.spot_scale = np.ones((len(np.atleast_1d(self.kind)), 2), np.float32)
        if self.visibility is None:
            self.visibility = np.full(len(np.atleast_1d(self.kind)), VISIBLE_GLOSSY | VISIBLE_TRANSMISSION, np.int32)
        _check_fields(self, {
            "kind": (np.int32, (None,)), "position": (np.float32, (None, 3)), "direction": (np.float32, (None, 3)),
            "axis_u": (np.float32, (None, 3)), "axis_v": (np.float32, (None, 3)), "strength": (np.float32, (None, 3)),
            "radius": (np.float32, (None,)), "spot_size": (np.float32, (None,)), "spot_blend": (np.float32, (None,)),
            "angle": (np.float32, (None,)), "shape": (np.int32, (None,)), "size_u": (np.float32, (None,)),
            "size_v": (np.float32, (None,)), "spot_scale": (np.float32, (None, 2)), "visibility": (np.int32, (None,)),
        })
        _same_length(self, [f.name for f in dataclasses.fields(self)], len(self.kind), "light")
        if np.any((self.kind < POINT) | (self.kind > AREA)):
            raise SceneError("Lights.kind: unknown light type")

    @property
    def count(self):
        return len(self.kind)

    @classmethod
    def make(cls, rows):
        rows = [light_row(**row) for row in rows]
        names = [f.name for f in dataclasses.fields(cls)]
        if not rows:
            shapes = {"position": (0, 3), "direction": (0, 3), "axis_u": (0, 3), "axis_v": (0, 3),
                      "strength": (0, 3), "spot_scale": (0, 2)}
            return cls(**{name: np.zeros(shapes.get(name, (0,))) for name in names})
        return cls(**{name: np.array([row[name] for row in rows]) for name in names})


def light_row(kind="POINT", position=(0, 0, 0), direction=(0, 0, -1), axis_u=(1, 0, 0), axis_v=(0, 1, 0),
              strength=(1000, 1000, 1000), radius=0.0, spot_size=np.pi / 4, spot_blend=0.15, angle=0.0,
              shape=RECTANGLE, size_u=1.0, size_v=1.0, spot_scale=(1.0, 1.0), visibility=None):
    kind = LIGHT_KINDS[kind] if isinstance(kind, str) else int(kind)
    strength = np.broadcast_to(np.asarray(strength, np.float32), (3,)).copy()
    if visibility is None:
        visibility = VISIBLE_GLOSSY | VISIBLE_TRANSMISSION
    return dict(kind=kind, position=position, direction=direction, axis_u=axis_u, axis_v=axis_v,
                strength=strength, radius=radius, spot_size=spot_size, spot_blend=spot_blend, angle=angle,
                shape=shape, size_u=size_u, size_v=size_v, spot_scale=spot_scale, visibility=visibility)


@dataclass
class Camera:
    """Blender's camera model. matrix is camera-to-world with the scale removed."""
    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))  # (4, 4) float64
    projection: int = PERSPECTIVE
    lens: float = 50.0              # mm (perspective)
    ortho_scale: float = 7.0        # m across the fitted dimension (orthographic)
    sensor_width: float = 36.0      # mm
    sensor_height: float = 24.0     # mm
    sensor_fit: int = FIT_AUTO
    shift_x: float = 0.0            # fraction of the fitted dimension
    shift_y: float = 0.0
    clip_start: float = 0.1
    clip_end: float = 1000.0
    width: int = 640                # pixels, resolution percentage applied
    height: int = 480
    pixel_aspect_x: float = 1.0
    pixel_aspect_y: float = 1.0
    aperture_radius: float = 0.0    # m, thin-lens depth of field; 0 = pinhole
    focus_distance: float = 10.0    # m along the view axis to the plane in focus

    def __post_init__(self):
        self.matrix = _array("Camera.matrix", self.matrix, np.float64, (4, 4))
        for name in ("lens", "ortho_scale", "sensor_width", "sensor_height", "shift_x", "shift_y", "clip_start",
                     "clip_end", "pixel_aspect_x", "pixel_aspect_y", "aperture_radius", "focus_distance"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise SceneError(f"Camera.{name}: must be finite")
            setattr(self, name, value)
        for name in ("projection", "sensor_fit", "width", "height"):
            setattr(self, name, int(getattr(self, name)))
        if self.width < 1 or self.height < 1:
            raise SceneError(f"Camera resolution must be at least 1 x 1, got {self.width} x {self.height}")
        if self.lens <= 0 or self.sensor_width <= 0 or self.sensor_height <= 0 or self.ortho_scale <= 0:
            raise SceneError("Camera.lens, sensor size and ortho_scale must be > 0")
        if self.aperture_radius < 0 or (self.aperture_radius > 0 and self.focus_distance <= 0):
            raise SceneError("Camera.aperture_radius must be >= 0, with a focus_distance > 0")
        if not np.all(np.isfinite(self.matrix)):
            raise SceneError("Camera.matrix: must be finite")


@dataclass
class World:
    """What rays that miss everything see, and the ambient light on diffuse surfaces."""
    color: np.ndarray = field(default_factory=lambda: np.array([0.05, 0.05, 0.05]))  # (3,) float32
    strength: float = 1.0
    image: np.ndarray = None        # (H, W, 3) float32 equirectangular, rows bottom-up, or (0, 0, 3) = none;
    #                                 scene-linear, or sRGB-encoded when image_srgb
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # (3, 3) float32, world-to-map rotation
    image_srgb: bool = False        # the image is sRGB-encoded and decoded after interpolation (as Cycles
    #                                 does for images in an sRGB colour space)
    map_resolution: int = 0         # the image's importance map: 0 = a cell per texel (Cycles' Automatic), N = at
    #                                 most N cells across (Cycles' Manual Map Resolution), each step x step texels
    visibility: int = VISIBLE_ALL   # VISIBLE_* bits, as Cycles' World > Ray Visibility: which rays see the world
    #                                 (camera, mirror / glossy, refraction) and whether it lights diffuse surfaces

    def __post_init__(self):
        if self.image is None:
            self.image = np.zeros((0, 0, 3), np.float32)
        self.color = _array("World.color", self.color, np.float32, (3,))
        self.image = _array("World.image", self.image, np.float32, (None, None, 3))
        self.rotation = _array("World.rotation", self.rotation, np.float32, (3, 3))
        self.strength = float(self.strength)
        self.image_srgb = bool(self.image_srgb)
        self.map_resolution = int(self.map_resolution)
        self.visibility = int(self.visibility)
        if self.visibility & ~VISIBLE_ALL:
            raise SceneError(f"World.visibility: {self.visibility} has bits other than VISIBLE_* ({VISIBLE_ALL})")
        if self.map_resolution < 0:
            raise SceneError(f"World.map_resolution: {self.map_resolution} (0 = the image's own, or a positive width)")
        if not np.all(np.isfinite(self.image)) or not np.isfinite(self.strength) or not np.all(np.isfinite(self.color)):
            raise SceneError("World: colour, strength and image must be finite")

    @property
    def has_image(self):
        return self.image.size > 0


@dataclass
class Settings:
    """Render settings; the add-on fills them from scene.whitted, the command line from flags."""
    samples: int = 4                # N: N x N stratified samples per pixel
    max_depth: int = 64             # reflection/refraction recursion limit (0 = no secondary rays); 64 converges
    #                                 in TIR-heavy glass (tests/tracer/test_depth.py)
    min_contribution: float = 0.001  # stop a ray once its throughput falls below this
    roulette: float = 0.01          # below this throughput a ray goes on by Russian roulette (0 = off)
    fresnel: str = "EXACT"          # EXACT (Cycles) or SCHLICK
    shadows: bool = True
    filter_width: float = 1.5       # Blackman-Harris width in pixels (Cycles default)
    threads: int = 0                # 0 = one per core
    tile_size: int = 128            # pixels per tile side, at most (integrator.tile_size_for)
    depth_pass: bool = False
    normal_pass: bool = False
    film_transparent: bool = False
    border: tuple = (0.0, 0.0, 1.0, 1.0)  # (min_x, min_y, max_x, max_y) fractions, as Blender's border
    light_samples: int = 3          # N: N x N shadow rays per camera sample to each light with a size (soft)
    env_samples: int = 16           # occluded world-light rays per diffuse hit and camera sample; 0 = classic
    #                                 unoccluded ambient term
    glossy_samples: int = 4         # rays over the GGX lobe of rough reflections / refractions; 0 = always sharp
    adaptive_threshold: float = 0.02  # refine pixels whose estimate is uncertain or that hold an edge (see
    #                                   integrator._needs_refining); 0 = off
    adaptive_samples: int = 8       # M: M x M extra samples in refined pixels, ceil(3M / 4)^2 in the pixels
    #                                 beside an edge (integrator._ring_samples)
    bump_shadowing: str = "MICROFACET"  # how a Normal Map / Bump normal's diffuse light fades at grazing light,
    #                                     as the exporting Blender's Cycles: MICROFACET (4.5 on), CUBIC (4.2-4.4)

    def __post_init__(self):
        self.samples, self.max_depth, self.threads, self.tile_size = (
            int(self.samples), int(self.max_depth), int(self.threads), int(self.tile_size))
        self.light_samples, self.env_samples, self.glossy_samples, self.adaptive_samples = (
            int(self.light_samples), int(self.env_samples), int(self.glossy_samples), int(self.adaptive_samples))
        self.adaptive_threshold = float(self.adaptive_threshold)
        if self.light_samples < 1:
            raise SceneError("Settings.light_samples must be >= 1")
        if min(self.env_samples, self.glossy_samples, self.adaptive_samples) < 0 or self.adaptive_threshold < 0:
            raise SceneError("Settings.env_samples, glossy_samples, adaptive_samples and adaptive_threshold must be >= 0")
        self.min_contribution, self.filter_width = float(self.min_contribution), float(self.filter_width)
        self.roulette = float(self.roulette)
        if not 0.0 <= self.roulette <= 1.0:
            raise SceneError(f"Settings.roulette must be in [0, 1], got {self.roulette}")
        self.fresnel = str(self.fresnel).upper()
        self.bump_shadowing = str(self.bump_shadowing).upper()
        if self.bump_shadowing not in ("MICROFACET", "CUBIC"):
            raise SceneError(f"Settings.bump_shadowing must be MICROFACET or CUBIC, got {self.bump_shadowing!r}")
        self.shadows, self.depth_pass, self.normal_pass, self.film_transparent = (
            bool(self.shadows), bool(self.depth_pass), bool(self.normal_pass), bool(self.film_transparent))
        self.border = tuple(float(v) for v in self.border)
        if self.samples < 1:
            raise SceneError("Settings.samples must be >= 1")
        if self.max_depth < 0:
            raise SceneError("Settings.max_depth must be >= 0")
        if self.fresnel not in ("EXACT", "SCHLICK"):
            raise SceneError(f"Settings.fresnel must be EXACT or SCHLICK, got {self.fresnel!r}")
        if self.tile_size < 1:
            raise SceneError("Settings.tile_size must be >= 1")
        if self.filter_width <= 0:
            raise SceneError("Settings.filter_width must be > 0")
        if len(self.border) != 4:
            raise SceneError("Settings.border must be (min_x, min_y, max_x, max_y)")


@dataclass
class Scene:
    mesh: Mesh
    materials: Materials
    camera: Camera
    lights: Lights = None
    world: World = field(default_factory=World)
    textures: Textures = None
    settings: Settings = field(default_factory=Settings)
    programs: Programs = None

    def __post_init__(self):
        if self.lights is None:
            self.lights = Lights.make([])
        if self.textures is None:
            self.textures = Textures.empty()
        if self.materials.count == 0:
            raise SceneError("Scene.materials: at least one material row is needed")
        if self.mesh.triangle_count and (self.mesh.material_index.min() < 0
                                         or self.mesh.material_index.max() >= self.materials.count):
            raise SceneError("Mesh.material_index: refers to a material row that does not exist")
        if self.programs is None:
            self.programs = Programs()
        self.programs.check_scene(self.mesh, self.materials, self.textures)

    # -- persistence: one .npz of plain arrays and a JSON header; never pickle ----------------------
    def save(self, path):
        arrays = {}
        header = {"format": "whitted-scene", "version": FORMAT_VERSION}
        for part in ("mesh", "materials", "textures", "lights", "world", "camera", "settings", "programs"):
            obj = getattr(self, part)
            scalars = {}
            for f in dataclasses.fields(obj):
                value = getattr(obj, f.name)
                if isinstance(value, np.ndarray):
                    arrays[f"{part}.{f.name}"] = value
                else:
                    scalars[f.name] = list(value) if isinstance(value, tuple) else value
            header[part] = scalars
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        with open(path, "wb") as stream:
            np.savez_compressed(stream, **arrays)

    @classmethod
    def load(cls, path):
        if not os.path.isfile(path):
            raise SceneError(f"{path}: no such file")
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {key: archive[key] for key in archive.files}
        except (OSError, ValueError) as error:
            raise SceneError(f"{path}: not a Whitted scene file ({error})") from None
        if "header" not in arrays:
            raise SceneError(f"{path}: not a Whitted scene file (no header)")
        try:
            header = json.loads(arrays.pop("header").tobytes().decode())
        except ValueError:
            raise SceneError(f"{path}: corrupt header") from None
        if header.get("format") != "whitted-scene" or header.get("version") != FORMAT_VERSION:
            raise SceneError(f"{path}: unsupported scene format {header.get('format')} v{header.get('version')}")
        types = {"mesh": Mesh, "materials": Materials, "textures": Textures, "lights": Lights, "world": World,
                 "camera": Camera, "settings": Settings, "programs": Programs}
        parts = {}
        for part, kind in types.items():
            kwargs = dict(header.get(part, {}))
            prefix = part + "."
            kwargs.update({key[len(prefix):]: value for key, value in arrays.items() if key.startswith(prefix)})
            names = {f.name for f in dataclasses.fields(kind)}
            unknown = set(kwargs) - names
            if unknown:
                raise SceneError(f"{path}: unknown {part} fields {sorted(unknown)}")
            try:
                parts[part] = kind(**kwargs)
            except TypeError as error:
                raise SceneError(f"{path}: {part}: {error}") from None
        return cls(**parts)
