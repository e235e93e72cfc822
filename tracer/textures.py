"""Texture lookups: UV-mapped images (bilinear or closest), Checker, and the equirectangular world.

Images in an sRGB colour space are stored sRGB-encoded and decoded after interpolation, as Cycles does
(measured: a bilinear ramp between texels 1.8 and 0.18 follows decode(lerp(encode)), not the linear lerp).
"""
import math
from collections import namedtuple

import numpy as np

from . import vector
from .jit import device, kernel
from .scene import (COORDS_GENERATED, EXTEND_CLIP, EXTEND_EXTEND, INTERP_CLOSEST, TEXTURE_CHECKER, Textures,
                    World)


def encode_srgb(linear):
    """The sRGB transfer function, sign-symmetric and extended above 1 by the same power law.

    Returns float32 of linear's shape (computed in float64: it runs once per image, at export).
    """
    x = np.asarray(linear, np.float64)
    magnitude = np.abs(x)
    encoded = np.where(magnitude <= 0.0031308, magnitude * 12.92,
                       1.055 * np.power(magnitude, 1 / 2.4) - 0.055)
    return np.copysign(encoded, x).astype(np.float32)


def decode_srgb(encoded):
    """Inverse of encode_srgb: sRGB-encoded values (any shape, any sign) to scene-linear float32.

    In float32 (it runs on every lookup of an sRGB image): round trips agree to a few float32 ulps.
    """
    y = np.asarray(encoded, np.float32)
    magnitude = np.abs(y)
    linear = np.where(magnitude <= np.float32(0.04045), magnitude / np.float32(12.92),
                      np.power((magnitude + np.float32(0.055)) / np.float32(1.055), np.float32(2.4)))
    return np.copysign(linear, y).astype(np.float32, copy=False)


def linear_world_image(world):
    """The world image (H, W, 3) float32 in scene-linear values (decoded when stored sRGB-encoded)."""
    return decode_srgb(world.image) if world.image_srgb else world.image


# -- lookups inside kernels ---------------------------------------------------------------------------

TextureTable = namedtuple("TextureTable", "kind coordinates offset width height interpolation extension color1 "
                                          "color2 scale mapping texels srgb")
TextureTable.__doc__ = """tracer.Textures as the kernels take it: the same arrays (texels (N, 4) float32, the
rest per texture), C-contiguous, mapping (X, 3, 4) float32."""


def texture_table(textures):
    return TextureTable(*(np.ascontiguousarray(getattr(textures, name)) for name in TextureTable._fields))


# decode_srgb1's power law between 0.04045 and 1 by linear interpolation in a table of it at SRGB_STEPS + 1
# points (one more beyond, for the index at 1): the power costs a libm pow per channel (measured: a fifth of
# the shading kernel's time on a scene under an sRGB-encoded HDRI, where every world lookup decodes three), the
# table an add and a multiply. Its largest error, f'' h^2 / 8 with f'' <= 3.1: 1.5e-9 (float32's spacing
# at 0.04 is 3.7e-9).
SRGB_STEPS = 16384
_SRGB_TABLE = ((np.minimum(np.arange(SRGB_STEPS + 2, dtype=np.float64) / SRGB_STEPS, 1.0) + 0.055) / 1.055) ** 2.4


@device
def decode_srgb1(y):
    """decode_srgb of one value (float64)."""
    magnitude = abs(y)
    if magnitude <= 0.04045:
        linear = magnitude / 12.92
    elif magnitude <= 1.0:
        x = magnitude * SRGB_STEPS
        i = np.int64(x)
        low = _SRGB_TABLE[i]
        linear = low + (x - i) * (_SRGB_TABLE[i + 1] - low)
    else:
        linear = ((magnitude + 0.055) / 1.055) ** 2.4
    return linear if y >= 0.0 else -linear


@device
def _wrap1(index, size, extension):
    if extension == EXTEND_EXTEND or extension == EXTEND_CLIP:
        return min(max(index, 0), size - 1)
    index %= size
    return index + size if index < 0 else index


@device
def image_lookup(texels, offset, width, height, s, t, interpolation, extension, srgb):
    """One image stored at texels[offset:] looked up at coordinates s, t (0..1 spans the image).

    Rows are bottom-up, texel (i, j) is centred on ((i + 0.5) / width, (j + 0.5) / height). srgb: the
    texels' RGB are sRGB-encoded; they are decoded after interpolation (alpha is linear). Returns
    scene-linear (r, g, b, a); with EXTEND_CLIP, points outside [0, 1]^2 are transparent black.
    """
    if extension == EXTEND_CLIP and (s < 0.0 or s > 1.0 or t < 0.0 or t > 1.0):
        return 0.0, 0.0, 0.0, 0.0
    x, y = s * width, t * height
    if interpolation == INTERP_CLOSEST:
        i = _wrap1(np.int64(math.floor(x)), width, extension)
        j = _wrap1(np.int64(math.floor(y)), height, extension)
        texel = offset + j * width + i
        r, g, b, a = texels[texel, 0], texels[texel, 1], texels[texel, 2], texels[texel, 3]
    else:
        x -= 0.5
        y -= 0.5
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        i0 = _wrap1(np.int64(x0), width, extension)
        i1 = _wrap1(np.int64(x0) + 1, width, extension)
        row0 = offset + _wrap1(np.int64(y0), height, extension) * width
        row1 = offset + _wrap1(np.int64(y0) + 1, height, extension) * width
        w00, w01, w10, w11 = (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy
        r = w00 * texels[row0 + i0, 0] + w01 * texels[row0 + i1, 0] + w10 * texels[row1 + i0, 0] + w11 * texels[row1 + i1, 0]
        g = w00 * texels[row0 + i0, 1] + w01 * texels[row0 + i1, 1] + w10 * texels[row1 + i0, 1] + w11 * texels[row1 + i1, 1]
        b = w00 * texels[row0 + i0, 2] + w01 * texels[row0 + i1, 2] + w10 * texels[row1 + i0, 2] + w11 * texels[row1 + i1, 2]
        a = w00 * texels[row0 + i0, 3] + w01 * texels[row0 + i1, 3] + w10 * texels[row1 + i0, 3] + w11 * texels[row1 + i1, 3]
    if srgb:
        r, g, b = decode_srgb1(r), decode_srgb1(g), decode_srgb1(b)
    return np.float64(r), np.float64(g), np.float64(b), np.float64(a)


@device
def checker_lookup(p, scale, color1, color2):
    """Blender's Checker Texture at coordinates p (3-tuple): color1 (a row of an (X, 3) array) where the
    parities of floor(p * scale) on x, y, z agree as Cycles combines them, else color2. (r, g, b, 1)."""
    parity_x = abs(np.int64(math.floor((p[0] * scale + 0.000001) * 0.999999))) % 2
    parity_y = abs(np.int64(math.floor((p[1] * scale + 0.000001) * 0.999999))) % 2
    parity_z = abs(np.int64(math.floor((p[2] * scale + 0.000001) * 0.999999))) % 2
    # Cycles nudges unit coordinates to avoid flicker on integer boundaries; so does this
    color = color1 if (parity_x == parity_y) == (parity_z == 1) else color2
    return np.float64(color[0]), np.float64(color[1]), np.float64(color[2]), 1.0


@device
def texture_lookup(textures, index, uv, generated):
    """RGBA of texture `index` at a point with UV (2-tuple) and Generated (3-tuple) coordinates."""
    if textures.coordinates[index] == COORDS_GENERATED:
        p = generated
    else:
        p = (uv[0], uv[1], 0.0)
    m = textures.mapping[index]
    q = (m[0, 0] * p[0] + m[0, 1] * p[1] + m[0, 2] * p[2] + m[0, 3],
         m[1, 0] * p[0] + m[1, 1] * p[1] + m[1, 2] * p[2] + m[1, 3],
         m[2, 0] * p[0] + m[2, 1] * p[1] + m[2, 2] * p[2] + m[2, 3])
    if textures.kind[index] == TEXTURE_CHECKER:
        return checker_lookup(q, textures.scale[index], textures.color1[index], textures.color2[index])
    return image_lookup(textures.texels, textures.offset[index], textures.width[index], textures.height[index],
                        q[0], q[1], textures.interpolation[index], textures.extension[index],
                        textures.srgb[index] != 0)


@kernel
def _lookup_rows(textures, texture, uv, generated, out):
    for i in range(len(texture)):
        if texture[i] < 0:
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = 1.0, 1.0, 1.0, 1.0
        else:
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = texture_lookup(
                textures, texture[i], (np.float64(uv[i, 0]), np.float64(uv[i, 1])), vector.load(generated, i))


def sample_textures(textures, texture, uv, generated):
    """RGBA of texture rows `texture` (n,) int32 (-1 = none -> white) at the given coordinates.

    uv (n, 2) and generated (n, 3). Returns (n, 4) float32.
    """
    out = np.empty((len(texture), 4), np.float32)
    _lookup_rows(texture_table(textures), np.ascontiguousarray(texture, np.int32),
                 np.ascontiguousarray(uv, np.float32), np.ascontiguousarray(generated, np.float32), out)
    return out


def checker(coordinates, scale, color1, color2):
    """Blender's Checker Texture at coordinates (n, 3): (n, 4), Color1 where checker_lookup says so."""
    textures = Textures.build([dict(kind=TEXTURE_CHECKER, color1=color1, color2=color2, scale=scale,
                                    coordinates=COORDS_GENERATED)])
    coordinates = np.asarray(coordinates, np.float32)
    return sample_textures(textures, np.zeros(len(coordinates), np.int32), np.zeros((len(coordinates), 2)),
                           coordinates)


# -- the world ---------------------------------------------------------------------------------------------

WorldTable = namedtuple("WorldTable", "color image width height srgb strength rotation rotated row_cdf column_cdf "
                                      "row_guide column_guide texel_density sampled map_width map_height map_step "
                                      "visibility")
WorldTable.__doc__ = """What rays that miss everything see, as the kernels take it: color (3,) float32 x strength
for a plain world; image (H * W, 3) float32 as stored (sRGB-encoded when srgb), its width and height (0 = no
image), strength, rotation (3, 3) float32 world-to-map (rotated: not the identity); and the importance
sampling tables of EnvironmentSampler (sampled: they are filled in), with the guide tables of its CDFs
(cdf_guide), over its map of map_width x map_height cells of map_step x map_step texels; visibility: the
scene.VISIBLE_* bits of the rays that see it."""


@kernel
def _guide_rows(rows, guide):
    """cdf_guide over rows (n, G + 1) into guide (n, G + 1) int32: one walk along each row, its index moving
    on while the next value is <= k / G."""
    count = rows.shape[1] - 1
    for r in range(rows.shape[0]):
        i = 0
        for k in range(count + 1):
            x = k / count
            while i < count and rows[r, i + 1] <= x:
                i += 1
            guide[r, k] = i


def cdf_guide(cdf):
    """(..., G + 1) int32 for non-decreasing CDFs cdf (..., G + 1): entry k is the last index whose value is
    <= k / G (0 if none). The last entry <= x then lies between guide[floor(x G)] and guide[floor(x G) + 1],
    so a search for it starts there (Chen and Asau's guide table, _search_guided): a step or two instead of
    log2(G) mispredicted branches (measured: the world's two searches were the hottest lines of shade
    under an HDRI)."""
    cdf = np.ascontiguousarray(cdf, np.float64)
    count = cdf.shape[-1] - 1
    rows = cdf.reshape(-1, count + 1)
    guide = np.empty(rows.shape, np.int32)
    _guide_rows(rows, guide)
    return guide.reshape(cdf.shape)


def world_table(world, sampler=None):
    image = np.ascontiguousarray(world.image.reshape(-1, 3), np.float32)
    height, width = world.image.shape[:2] if world.has_image else (0, 0)
    rotation = np.ascontiguousarray(world.rotation, np.float32)
    if sampler is None:
        row_cdf, column_cdf, density = np.zeros(1), np.zeros((1, 1)), np.zeros(1, np.float32)
        row_guide, column_guide = np.zeros(1, np.int32), np.zeros((1, 1), np.int32)
        map_shape = (1, 1, 1)
    else:
        row_cdf, column_cdf, density = sampler.row_cdf, sampler.column_cdf, sampler.texel_density
        row_guide, column_guide = sampler.row_guide, sampler.column_guide
        map_shape = (sampler.map_width, sampler.map_height, sampler.step)
    return WorldTable(np.ascontiguousarray(world.color * np.float32(world.strength), np.float32), image, width,
                      height, bool(world.image_srgb), float(world.strength), rotation,
                      not np.array_equal(rotation, np.eye(3)), np.ascontiguousarray(row_cdf, np.float64),
                      np.ascontiguousarray(column_cdf, np.float64), np.ascontiguousarray(row_guide, np.int32),
                      np.ascontiguousarray(column_guide, np.int32), np.ascontiguousarray(density, np.float32),
                      sampler is not None, *map_shape, np.int64(world.visibility))


@device
def _rotate(world, d):
    if not world.rotated:
        return d
    r = world.rotation
    return (r[0, 0] * d[0] + r[0, 1] * d[1] + r[0, 2] * d[2], r[1, 0] * d[0] + r[1, 1] * d[1] + r[1, 2] * d[2],
            r[2, 0] * d[0] + r[2, 1] * d[1] + r[2, 2] * d[2])


@device
def equirectangular(d):
    """Blender's equirectangular mapping of a direction (3-tuple) to image coordinates (u, v) in [0, 1].

    u = 0.5 - atan2(d.y, d.x) / (2 pi): +X looks at the image's centre column, -Y at u = 0.75, as
    measured in Cycles (FACTS.md's atan2(d.y, -d.x) / (2 pi) + 0.5 is turned 180 degrees).
    v = atan2(d.z, hypot(d.x, d.y)) / pi + 0.5, image rows from the bottom.
    """
    u = 0.5 - vector.angle(d[1], d[0]) * (0.5 / math.pi)
    v = vector.angle(d[2], math.sqrt(d[0] * d[0] + d[1] * d[1])) / math.pi + 0.5
    return u, v


@device
def world_map_uv(world, d):
    """(u, v) of the world image seen along world direction d (the world's rotation applied)."""
    return equirectangular(_rotate(world, d))


@device
def world_radiance_uv(world, u, v):
    """Radiance (3-tuple) of the world image at (u, v): bilinear, wrapping around horizontally, the poles
    clamped; an sRGB-encoded image is decoded after the interpolation."""
    width, height = world.width, world.height
    x = u * width - 0.5
    y = min(max(v * height - 0.5, 0.0), height - 1.0)
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0
    i0 = np.int64(x0) % width
    i1 = (i0 + 1) % width
    row0 = np.int64(y0) * width
    row1 = min(np.int64(y0) + 1, height - 1) * width
    w00, w01, w10, w11 = (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy
    image = world.image
    r = w00 * image[row0 + i0, 0] + w01 * image[row0 + i1, 0] + w10 * image[row1 + i0, 0] + w11 * image[row1 + i1, 0]
    g = w00 * image[row0 + i0, 1] + w01 * image[row0 + i1, 1] + w10 * image[row1 + i0, 1] + w11 * image[row1 + i1, 1]
    b = w00 * image[row0 + i0, 2] + w01 * image[row0 + i1, 2] + w10 * image[row1 + i0, 2] + w11 * image[row1 + i1, 2]
    if world.srgb:
        r, g, b = decode_srgb1(r), decode_srgb1(g), decode_srgb1(b)
    return r * world.strength, g * world.strength, b * world.strength


@device
def world_radiance1(world, d):
    """Radiance (3-tuple) seen along world direction d by a ray that misses everything."""
    if world.width == 0:
        return np.float64(world.color[0]), np.float64(world.color[1]), np.float64(world.color[2])
    u, v = world_map_uv(world, d)
    return world_radiance_uv(world, u, v)


@device
def _search_right(cdf, start, stop, x):
    """searchsorted(cdf[start:stop], x, side="right") - 1 + start: the last entry <= x (start - 1 if none)."""
    low, high = start, stop
    while low < high:
        middle = (low + high) >> 1
        if cdf[middle] <= x:
            low = middle + 1
        else:
            high = middle
    return low - 1


@device
def _search_guided(cdf, guide, x):
    """_search_right over the whole of cdf (G + 1 values from 0 to 1), starting from its guide (cdf_guide)."""
    count = len(guide) - 1
    k = min(max(np.int64(x * count), 0), count - 1)
    start, stop = np.int64(guide[k]), np.int64(guide[k + 1]) + 1
    # x * G rounded across a bucket's edge, or a guide entry that is not <= x: the whole range (never wrong)
    if cdf[start] > x:
        start = 0
    if stop <= count and cdf[stop] <= x:
        stop = count + 1
    return _search_right(cdf, start, stop, x)


@device
def world_sample(world, s0, s1):
    """A direction drawn from the world image by its importance (EnvironmentSampler's tables) for uniform
    numbers s0, s1: (direction 3-tuple, u, v) with the image coordinates it was drawn at."""
    height, width, step = world.height, world.width, world.map_step
    row = min(max(_search_guided(world.row_cdf, world.row_guide, s0), 0), world.map_height - 1)
    column_cdf = world.column_cdf[row]
    column = min(max(_search_guided(column_cdf, world.column_guide[row], s1), 0), world.map_width - 1)
    # a uniform point inside the chosen cell (the leftover precision of the numbers): its step x step texels,
    # fewer in the last row and column
    low, high = column_cdf[column], column_cdf[column + 1]
    inside_u = min(max((s1 - low) / max(high - low, 1e-30), 0.0), 1.0)
    low, high = world.row_cdf[row], world.row_cdf[row + 1]
    inside_v = min(max((s0 - low) / max(high - low, 1e-30), 0.0), 1.0)
    first_u, first_v = column * step, row * step
    u = (first_u + inside_u * (min(first_u + step, width) - first_u)) / width
    v = (first_v + inside_v * (min(first_v + step, height) - first_v)) / height
    # azimuth (0.5 - u) turns, elevation (v - 0.5) half turns
    cos_phi, sin_phi = vector.turn((1.5 - u) % 1.0)
    cos_elevation, sin_elevation = vector.turn((v - 0.5) * 0.5 % 1.0)
    d = (cos_phi * cos_elevation, sin_phi * cos_elevation, sin_elevation)
    if world.rotated:
        r = world.rotation       # map to world: the transpose of the world-to-map rotation
        d = (r[0, 0] * d[0] + r[1, 0] * d[1] + r[2, 0] * d[2], r[0, 1] * d[0] + r[1, 1] * d[1] + r[2, 1] * d[2],
             r[0, 2] * d[0] + r[1, 2] * d[1] + r[2, 2] * d[2])
    return d, u, v


@device
def world_pdf(world, u, v):
    """Solid-angle density of world_sample for the direction at image coordinates (u, v)."""
    column = min(max(np.int64(u * world.width) // world.map_step, 0), world.map_width - 1)
    row = min(max(np.int64(v * world.height) // world.map_step, 0), world.map_height - 1)
    cos_elevation = vector.turn((v - 0.5) * 0.5 % 1.0)[0]
    return world.texel_density[row * world.map_width + column] / max(cos_elevation, 1e-8)


@kernel
def _world_rows(world, directions, uv, kind, out):
    for i in range(len(directions)):
        d = vector.load(directions, i)
        if kind == 0:
            u, v = world_map_uv(world, d)
            out[i, 0], out[i, 1] = u, v
        elif kind == 1:
            vector.store(out, i, world_radiance1(world, d))
        elif kind == 2:
            vector.store(out, i, world_radiance_uv(world, uv[i, 0], uv[i, 1]))
        else:
            out[i, 0] = world_pdf(world, uv[i, 0], uv[i, 1])


@kernel
def _world_sample_rows(world, samples, directions, uv):
    for i in range(len(samples)):
        d, uv[i, 0], uv[i, 1] = world_sample(world, np.float64(samples[i, 0]), np.float64(samples[i, 1]))
        vector.store(directions, i, d)


def _world_array(world, directions, uv, kind, columns, sampler=None):
    directions = np.ascontiguousarray(directions, np.float64).reshape(-1, 3)
    uv = np.zeros((len(directions), 2)) if uv is None else np.ascontiguousarray(np.stack(uv, axis=1), np.float64)
    out = np.empty((len(directions), columns))
    _world_rows(world_table(world, sampler), directions, uv, kind, out)
    return out


def world_uv(world, directions):
    """(u, v) float64 (n,) of the world image seen along world directions (n, 3)."""
    uv = _world_array(world, directions, None, 0, 2)
    return uv[:, 0], uv[:, 1]


def equirectangular_uv(directions):
    """world_uv without a rotation."""
    return world_uv(World(), directions)


def world_radiance(world, directions, uv=None):
    """Radiance (n, 3) float32 seen along world directions (n, 3) by rays that miss everything (uv: their
    world_uv, when known)."""
    if not world.has_image:
        return np.broadcast_to(world.color * np.float32(world.strength), (len(directions), 3)).astype(np.float32)
    return _world_array(world, directions, uv, 1 if uv is None else 2, 3).astype(np.float32)


@kernel
def _row_means(image, out):
    """out (H, 3) float64: each image row's mean texel (image (H, W, 3) float32), summed in float64."""
    height, width = image.shape[0], image.shape[1]
    for y in range(height):
        r = g = b = 0.0
        for x in range(width):
            r += image[y, x, 0]
            g += image[y, x, 1]
            b += image[y, x, 2]
        out[y, 0], out[y, 1], out[y, 2] = r / width, g / width, b / width


def world_average(world, linear_image=None):
    """Mean radiance of the world over the sphere (3,): the classic ambient term's light.

    linear_image: linear_world_image(world) when the caller has it already (it is decoded otherwise).
    """
    if not world.has_image:
        return (world.color * np.float32(world.strength)).astype(np.float32)
    image = np.ascontiguousarray(linear_world_image(world) if linear_image is None else linear_image, np.float32)
    height = image.shape[0]
    latitude = ((np.arange(height) + 0.5) / height - 0.5) * np.pi
    weights = np.cos(latitude)
    rows = np.empty((height, 3))
    _row_means(image, rows)
    return (np.sum(rows * weights[:, None], axis=0) / np.sum(weights) * world.strength).astype(np.float32)


@device
def _spread_row(image, y, rows, slot):
    """rows[slot] = image row y's luminance, each texel the largest of its own and its two neighbours'
    (wrapping around), at least 0; rows[3] is scratch."""
    width = image.shape[1]
    for x in range(width):
        rows[3, x] = max(np.float64(image[y, x, 0]) * 0.2126 + np.float64(image[y, x, 1]) * 0.7152
                         + np.float64(image[y, x, 2]) * 0.0722, 0.0)
    for x in range(width):
        rows[slot, x] = max(rows[3, x], max(rows[3, x - 1 if x > 0 else width - 1], rows[3, x + 1 if x + 1 < width else 0]))


@kernel
def _cell_weights(image, cos, step, rows, weight):
    """weight (map_height, map_width) float64: each cell's sum of its step x step texels' luminance x
    cos(elevation) (cos (H,): of each image row), the luminance the 3 x 3 maximum around each texel (bilinear
    lookups spread a bright texel into its neighbours: every direction the filtered image lights up gets a
    fair share of samples), wrapping around horizontally, no rows beyond the poles. rows: (4, W) scratch."""
    height, width = image.shape[0], image.shape[1]
    weight[:] = 0.0
    _spread_row(image, 0, rows, 0)
    for y in range(height):
        if y + 1 < height:
            _spread_row(image, y + 1, rows, (y + 1) % 3)
        own, above, below = y % 3, (y + 2) % 3, (y + 1) % 3
        for x in range(width):
            spread = rows[own, x]
            if y > 0:
                spread = max(spread, rows[above, x])
            if y + 1 < height:
                spread = max(spread, rows[below, x])
            weight[y // step, x // step] += spread * cos[y]


@kernel
def _map_rows(weight, total, texel_solid_angle, cell_rows, cell_columns, column_cdf, column_guide, density):
    """Per row of cells: the column CDF (a running sum, normalised by its last value), its guide (as
    cdf_guide) and each cell's density weight / total / its solid angle (before the cos(elevation)), the cell
    cell_rows[r] x cell_columns[c] texels."""
    rows, width = weight.shape
    for r in range(rows):
        running = 0.0
        column_cdf[r, 0] = 0.0
        for c in range(width):
            running += weight[r, c]
            column_cdf[r, c + 1] = running
        last = column_cdf[r, width]
        for c in range(width + 1):
            column_cdf[r, c] /= last
        for c in range(width):
            texels = np.float64(cell_rows[r] * cell_columns[c])
            density[r * width + c] = np.float32(weight[r, c] / total / texel_solid_angle / texels)
    _guide_rows(column_cdf, column_guide)


class EnvironmentSampler:
    """Importance sampling of an equirectangular world by texel luminance times solid angle.

    The luminance is that of the scene-linear texels; linear_image: linear_world_image(world) when the
    caller has it already (it is decoded otherwise). The map has a cell per texel (world.map_resolution 0:
    Cycles' Automatic world sampling, which sizes its map by the image), or for world.map_resolution N
    (Cycles' Manual, its Map Resolution) cells of step x step texels, step the least that makes the map at
    most N wide (the last row and column of cells may hold fewer): a cell is drawn by the sum of its texels'
    weights, a direction inside it uniformly in image coordinates.
    """

    def __init__(self, world, linear_image=None):
        image = linear_world_image(world) if linear_image is None else linear_image
        self.height, self.width = image.shape[:2]
        self.rotation = world.rotation.astype(np.float64)
        resolution = world.map_resolution if world.map_resolution > 0 else self.width
        self.step = -(-self.width // resolution)
        self.map_height, self.map_width = -(-self.height // self.step), -(-self.width // self.step)
        elevation = ((np.arange(self.height) + 0.5) / self.height - 0.5) * np.pi
        weight = np.empty((self.map_height, self.map_width))
        _cell_weights(np.ascontiguousarray(image, np.float32), np.cos(elevation), self.step, np.empty((4, self.width)),
                      weight)
        # a floor keeps every direction possible, so the estimate stays unbiased where the image is black
        weight += max(weight.mean(), 1e-12) * 1e-3
        total = weight.sum()
        rows = weight.sum(axis=1)
        self.row_cdf = np.concatenate([[0.0], np.cumsum(rows)]) / rows.sum()
        self.row_guide = cdf_guide(self.row_cdf)
        # world_pdf per cell before the cos(elevation) of the direction: probability / (its solid angle / cos)
        # (the texels a cell holds: step x step, fewer in the last row and column)
        cell_rows = np.diff(np.minimum(np.arange(self.map_height + 1) * self.step, self.height))
        cell_columns = np.diff(np.minimum(np.arange(self.map_width + 1) * self.step, self.width))
        self._texel_solid_angle = (2 * np.pi / self.width) * (np.pi / self.height)
        self._cell_rows, self._cell_columns = cell_rows, cell_columns
        self.column_cdf = np.empty((self.map_height, self.map_width + 1))
        self.column_guide = np.empty((self.map_height, self.map_width + 1), np.int32)
        self.texel_density = np.empty(self.map_height * self.map_width, np.float32)
        _map_rows(weight, total, self._texel_solid_angle, cell_rows, cell_columns, self.column_cdf, self.column_guide,
                  self.texel_density)
        self._world = world

    @property
    def texel_probability(self):
        """(map_height, map_width) float64: each cell's probability of being drawn (from texel_density)."""
        density = self.texel_density.reshape(self.map_height, self.map_width).astype(np.float64)
        return density * self._texel_solid_angle * (self._cell_rows[:, None] * self._cell_columns[None, :])

    def sample(self, samples, with_pdf=True):
        """Directions (n, 3) in world space and their solid-angle pdf (n,) for uniform samples (n, 2)."""
        directions, u, v = self.sample_uv(samples)
        return directions, self.pdf(directions, (u, v)) if with_pdf else None

    def sample_uv(self, samples):
        """world_sample on arrays: directions (n, 3) and the image coordinates u, v (n,) they were drawn at."""
        samples = np.ascontiguousarray(samples, np.float64)
        directions, uv = np.empty((len(samples), 3)), np.empty((len(samples), 2))
        _world_sample_rows(world_table(self._world, self), samples, directions, uv)
        return directions, uv[:, 0], uv[:, 1]

    def pdf(self, directions, uv=None):
        """Solid-angle density (n,) of sample() for world directions (n, 3); uv: their world_uv if known."""
        if uv is None:
            uv = world_uv(self._world, directions)
        return _world_array(self._world, directions, uv, 3, 1, self)[:, 0]
