"""Texture lookups: UV-mapped images (bilinear or closest), Checker, and the equirectangular world.

Images in an sRGB colour space are stored sRGB-encoded and decoded after interpolation, as Cycles does
(measured: a bilinear ramp between texels 1.8 and 0.18 follows decode(lerp(encode)), not the linear lerp).
"""
import numpy as np

from .scene import (COORDS_GENERATED, EXTEND_CLIP, EXTEND_EXTEND, INTERP_CLOSEST, TEXTURE_CHECKER)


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


def _wrap(index, size, extension):
    if extension == EXTEND_EXTEND or extension == EXTEND_CLIP:
        return np.clip(index, 0, size - 1)
    return np.mod(index, size)


def _bilinear(texels, row0, row1, i0, i1, fx, fy):
    """Texels (N, c) blended between columns i0, i1 of the rows starting at row0, row1 with weights fx, fy
    (n,): four row gathers (np.take: fast for rows), then the blend one channel at a time. (n, c) float32."""
    t00, t01 = np.take(texels, row0 + i0, axis=0), np.take(texels, row0 + i1, axis=0)
    t10, t11 = np.take(texels, row1 + i0, axis=0), np.take(texels, row1 + i1, axis=0)
    fx, fy = np.asarray(fx, np.float32), np.asarray(fy, np.float32)
    gx, gy = 1 - fx, 1 - fy
    color = np.empty((len(fx), texels.shape[1]), np.float32)
    for c in range(texels.shape[1]):
        color[:, c] = (t00[:, c] * gx + t01[:, c] * fx) * gy + (t10[:, c] * gx + t11[:, c] * fx) * fy
    return color


def sample_image(texels, offset, width, height, s, t, interpolation, extension, srgb=False):
    """Look up one image stored at texels[offset:] at coordinates s, t (n,) (0..1 spans the image).

    Rows are bottom-up, texel (i, j) is centred on ((i + 0.5) / width, (j + 0.5) / height).
    srgb: the texels' RGB are sRGB-encoded; they are decoded after interpolation (alpha is linear).
    Returns (n, 4) float32 scene-linear RGBA; with EXTEND_CLIP, points outside [0, 1]^2 are transparent black.
    """
    x = s * width
    y = t * height
    if interpolation == INTERP_CLOSEST:
        i = _wrap(np.floor(x).astype(np.int64), width, extension)
        j = _wrap(np.floor(y).astype(np.int64), height, extension)
        color = texels[offset + j * width + i]
    else:
        x = x - 0.5
        y = y - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        i0 = _wrap(x0.astype(np.int64), width, extension)
        i1 = _wrap(x0.astype(np.int64) + 1, width, extension)
        j0 = _wrap(y0.astype(np.int64), height, extension)
        j1 = _wrap(y0.astype(np.int64) + 1, height, extension)
        color = _bilinear(texels, offset + j0 * width, offset + j1 * width, i0, i1, x - x0, y - y0)
    if extension == EXTEND_CLIP:
        outside = (s < 0) | (s > 1) | (t < 0) | (t > 1)
        color = np.where(outside[:, None], 0.0, color)
    color = color.astype(np.float32)
    if srgb:
        color[:, :3] = decode_srgb(color[:, :3])
    return color


def checker(coordinates, scale, color1, color2):
    """Blender's Checker Texture: color1 where the parities of floor(p * scale) on x, y, z agree as
    Cycles combines them, else color2. coordinates (n, 3). Returns (n, 4) with alpha 1."""
    # Cycles nudges unit coordinates to avoid flicker on integer boundaries; do the same.
    p = (coordinates * scale + 0.000001) * 0.999999
    parity = np.abs(np.floor(p).astype(np.int64)) % 2
    first = (parity[:, 0] == parity[:, 1]) == (parity[:, 2] == 1)
    color = np.where(first[:, None], np.asarray(color1, np.float32), np.asarray(color2, np.float32))
    return np.concatenate([color, np.ones((len(color), 1), np.float32)], axis=1)


def sample_textures(textures, texture, uv, generated):
    """RGBA of texture rows `texture` (n,) int32 (-1 = none -> white) at the given coordinates.

    uv (n, 2) and generated (n, 3) float32. Returns (n, 4) float32.
    """
    result = np.ones((len(texture), 4), np.float32)
    for index in np.unique(texture[texture >= 0]):
        rows = np.flatnonzero(texture == index)
        if textures.coordinates[index] == COORDS_GENERATED:
            coords = generated[rows].astype(np.float64)
        else:
            coords = np.concatenate([uv[rows], np.zeros((len(rows), 1), uv.dtype)], axis=1).astype(np.float64)
        mapping = textures.mapping[index].astype(np.float64)
        coords = coords @ mapping[:, :3].T + mapping[:, 3]
        if textures.kind[index] == TEXTURE_CHECKER:
            result[rows] = checker(coords, textures.scale[index], textures.color1[index], textures.color2[index])
        else:
            result[rows] = sample_image(textures.texels, int(textures.offset[index]), int(textures.width[index]),
                                        int(textures.height[index]), coords[:, 0], coords[:, 1],
                                        textures.interpolation[index], textures.extension[index],
                                        srgb=bool(textures.srgb[index]))
    return result


def equirectangular_uv(directions):
    """Blender's equirectangular mapping of world directions (n, 3) to image coordinates (u, v) in [0, 1].

    u = 0.5 - atan2(d.y, d.x) / (2 pi): +X looks at the image's centre column, -Y at u = 0.75, as
    measured in Cycles (FACTS.md's atan2(d.y, -d.x) / (2 pi) + 0.5 is turned 180 degrees).
    v = atan2(d.z, hypot(d.x, d.y)) / pi + 0.5, image rows from the bottom.
    In float32 (numpy's float32 arctan2 and sqrt are SIMD, float64 hypot 15 ns a value): u and v
    come back float32, within 1e-7 of float64's: under 1e-3 of a texel of an 8K image.
    """
    d = np.asarray(directions, np.float32)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    u = np.float32(0.5) - np.arctan2(y, x) * np.float32(0.5 / np.pi)
    v = np.arctan2(z, np.sqrt(x * x + y * y)) * np.float32(1 / np.pi) + np.float32(0.5)
    return u, v


def world_uv(world, directions):
    """(u, v) of the world image seen along world directions (n, 3): world_radiance's and
    EnvironmentSampler.pdf's lookups, for callers that need both."""
    return equirectangular_uv(_rotated(directions, world.rotation))


def _rotated(directions, rotation):
    """directions (n, 3) @ rotation.T in float32; the identity (no Mapping node) costs nothing."""
    if np.array_equal(rotation, np.eye(3)):
        return directions
    return np.asarray(directions, np.float32) @ np.asarray(rotation, np.float32).T


def world_radiance(world, directions, uv=None):
    """Radiance (n, 3) float32 seen along world directions (n, 3) by rays that miss everything.

    uv: world_uv(world, directions) when the caller has it. An sRGB-encoded world image
    (world.image_srgb) is decoded after the bilinear interpolation.
    """
    if not world.has_image:
        return np.broadcast_to(world.color * np.float32(world.strength), (len(directions), 3)).astype(np.float32)
    u, v = world_uv(world, directions) if uv is None else uv
    height, width = world.image.shape[:2]
    # Wrap around horizontally; the poles clamp.
    x = np.asarray(u, np.float32) * np.float32(width) - np.float32(0.5)
    y = np.clip(np.asarray(v, np.float32) * np.float32(height) - np.float32(0.5), 0, height - 1)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    # u in [0, 1] (give or take rounding): x0 in [-1, width], wrapped without an integer modulo
    i0 = x0.astype(np.intp)
    i0 += width * (i0 < 0)
    i0 -= width * (i0 >= width)
    i1 = i0 + 1
    i1 -= width * (i1 >= width)
    row0 = y0.astype(np.intp)
    row1 = np.minimum(row0 + 1, height - 1)
    row0 *= width
    row1 *= width
    color = _bilinear(world.image.reshape(-1, 3), row0, row1, i0, i1, fx, fy)
    if world.image_srgb:
        color = decode_srgb(color)
    color *= np.float32(world.strength)
    return color


def world_average(world, linear_image=None):
    """Mean radiance of the world over the sphere (3,): the classic ambient term's light.

    linear_image: linear_world_image(world) when the caller has it already (it is decoded otherwise).
    """
    if not world.has_image:
        return (world.color * np.float32(world.strength)).astype(np.float32)
    image = linear_world_image(world) if linear_image is None else linear_image
    height = image.shape[0]
    latitude = ((np.arange(height) + 0.5) / height - 0.5) * np.pi
    weights = np.cos(latitude)
    rows = image.astype(np.float64).mean(axis=1)
    return (np.sum(rows * weights[:, None], axis=0) / np.sum(weights) * world.strength).astype(np.float32)


def equirectangular_direction(u, v):
    """Inverse of equirectangular_uv: unit world directions (n, 3) for image coordinates u, v (n,)."""
    phi = (np.float32(0.5) - np.asarray(u, np.float32)) * np.float32(2 * np.pi)
    elevation = (np.asarray(v, np.float32) - np.float32(0.5)) * np.float32(np.pi)
    cos_elevation = np.cos(elevation)
    directions = np.empty((len(phi), 3), np.float32)     # float32 trigonometry: SIMD, float64's is not
    np.multiply(np.cos(phi), cos_elevation, out=directions[:, 0])
    np.multiply(np.sin(phi), cos_elevation, out=directions[:, 1])
    np.sin(elevation, out=directions[:, 2])
    return directions


class InverseCdf:
    """searchsorted(cdf, x, side="right") - 1 for a non-decreasing cdf over [low, high), by a guide table.

    numpy's searchsorted runs a binary search per key: 50-130 ns each on tables of 257 to 131 k entries.
    The guide holds, for `bins` equal cells of [low, high), the answers at both ends of each cell (widened
    by a little against rounding), so a key's answer is known to lie between two of them; where they are
    one apart (most cells, with bins a few times the table's length), one more comparison settles it, and
    the keys of the few wider cells fall back to searchsorted. Exactly searchsorted's results.
    """

    def __init__(self, cdf, low=0.0, high=1.0, bins=None):
        self.cdf = np.asarray(cdf, np.float64)
        self.low, self.bins = float(low), int(bins or 4 * len(self.cdf))
        self.scale = self.bins / (float(high) - self.low)
        edges = self.low + np.arange(self.bins + 1) / self.scale
        margin = 1e-9 * max(1.0, abs(float(high)), abs(self.low))
        self.first = (np.searchsorted(self.cdf, edges[:-1] - margin, side="right") - 1).astype(np.int32)
        self.last = (np.searchsorted(self.cdf, edges[1:] + margin, side="right") - 1).astype(np.int32)
        self.top = len(self.cdf) - 1

    def __call__(self, x):
        x = np.asarray(x, np.float64)
        cell = np.clip(((x - self.low) * self.scale).astype(np.intp), 0, self.bins - 1)
        first = np.take(self.first, cell)
        last = np.take(self.last, cell)
        index = np.maximum(first, 0)
        index += np.take(self.cdf, np.minimum(index + 1, self.top)) <= x
        wide = np.flatnonzero(last - first > 1)
        if len(wide):
            index[wide] = np.searchsorted(self.cdf, x[wide], side="right") - 1
        # below the table (first < 0 with cdf[0] > x) searchsorted says -1 too
        return np.where(np.take(self.cdf, index) <= x, index, -1) if first.min(initial=0) < 0 else index


class EnvironmentSampler:
    """Importance sampling of an equirectangular world by texel luminance times solid angle.

    The luminance is that of the scene-linear texels; linear_image: linear_world_image(world) when the
    caller has it already (it is decoded otherwise).
    """

    def __init__(self, world, linear_image=None):
        image = (linear_world_image(world) if linear_image is None else linear_image).astype(np.float64)
        self.height, self.width = image.shape[:2]
        self.rotation = world.rotation.astype(np.float64)
        luminance = np.maximum(image[..., 0] * 0.2126 + image[..., 1] * 0.7152 + image[..., 2] * 0.0722, 0)
        # Bilinear lookups spread a bright texel into its neighbours: sample by the 3 x 3 maximum so that
        # every direction the filtered image lights up gets a fair share of samples.
        spread = np.maximum(luminance, np.maximum(np.roll(luminance, 1, axis=1), np.roll(luminance, -1, axis=1)))
        luminance = spread.copy()
        luminance[1:] = np.maximum(luminance[1:], spread[:-1])
        luminance[:-1] = np.maximum(luminance[:-1], spread[1:])
        elevation = ((np.arange(self.height) + 0.5) / self.height - 0.5) * np.pi
        weight = luminance * np.cos(elevation)[:, None]
        # a floor keeps every direction possible, so the estimate stays unbiased where the image is black
        weight += max(weight.mean(), 1e-12) * 1e-3
        rows = weight.sum(axis=1)
        self.row_cdf = np.concatenate([[0.0], np.cumsum(rows)]) / rows.sum()
        self.column_cdf = np.concatenate([np.zeros((self.height, 1)), np.cumsum(weight, axis=1)], axis=1)
        self.column_cdf /= self.column_cdf[:, -1:]
        self.flat_column_cdf = (self.column_cdf + np.arange(self.height)[:, None]).ravel()
        self.texel_probability = weight / weight.sum()
        # pdf() per texel before the cos(elevation) of the direction: probability / (its solid angle / cos)
        self._texel_density = (self.texel_probability / ((2 * np.pi / self.width) * (np.pi / self.height))
                               ).astype(np.float32).ravel()
        self._rows = InverseCdf(self.row_cdf)
        self._columns = InverseCdf(self.flat_column_cdf, 0.0, float(self.height))

    def sample(self, samples, with_pdf=True):
        """Directions (n, 3) float32 in world space and their solid-angle pdf (n,) for uniform samples (n, 2)
        (None without with_pdf, for callers that evaluate pdf() on a larger set anyway)."""
        directions, u, v = self.sample_uv(samples)
        return directions, self.pdf(directions, (u, v)) if with_pdf else None

    def sample_uv(self, samples):
        """sample()'s directions (n, 3) float32 and the image coordinates u, v (n,) float32 they were drawn
        at, for world_radiance and pdf (their world_uv, without mapping the directions back)."""
        row = np.clip(self._rows(samples[:, 0]), 0, self.height - 1)
        # invert the chosen row's CDF with one search in all rows' CDFs laid end to end, row r shifted
        # into [r, r + 1] (built once): O(n log texels), not an (n, width) copy of the rows
        column = self._columns(row + samples[:, 1]) - row * (self.width + 1)
        column = np.clip(column, 0, self.width - 1)
        # a uniform point inside the chosen texel (reuse the leftover precision of the samples)
        low = self.column_cdf[row, column]
        high = self.column_cdf[row, column + 1]
        inside_u = np.clip((samples[:, 1] - low) / np.maximum(high - low, 1e-30), 0, 1)
        low_r, high_r = self.row_cdf[row], self.row_cdf[row + 1]
        inside_v = np.clip((samples[:, 0] - low_r) / np.maximum(high_r - low_r, 1e-30), 0, 1)
        u = ((column + inside_u) / self.width).astype(np.float32)
        v = ((row + inside_v) / self.height).astype(np.float32)
        directions = equirectangular_direction(u, v)
        if not np.array_equal(self.rotation, np.eye(3)):
            directions = directions @ self.rotation.astype(np.float32)
        return directions, u, v

    def pdf(self, directions, uv=None):
        """Solid-angle density (n,) of sample() for world directions (n, 3); uv: their world_uv if known."""
        u, v = equirectangular_uv(_rotated(directions, self.rotation)) if uv is None else uv
        u, v = np.asarray(u, np.float32), np.asarray(v, np.float32)
        column = np.clip((u * np.float32(self.width)).astype(np.intp), 0, self.width - 1)
        texel = np.clip((v * np.float32(self.height)).astype(np.intp), 0, self.height - 1)
        texel *= self.width
        texel += column
        cos_elevation = np.cos((v - np.float32(0.5)) * np.float32(np.pi))
        return np.take(self._texel_density, texel) / np.maximum(cos_elevation, np.float32(1e-8))
