"""Material programs: the per-hit node programs the add-on compiles from shader node trees (Cycles' SVM idea).

A material whose inputs come from textures, Math, Mix, Color Ramp, Normal Map, ... nodes has a program: a
flat run of instructions over registers (the format is tracer.scene's OP_* table; tracer.scene.Programs
holds the programs) that computes, for each hit, the surface channels (tracer.surface) that are not
constant and stores them over the material's constants. Constants are folded at export, so a plain
material has no program and costs nothing here.

The batch API the integrator calls (numpy arrays, one row per hit):

    tables = programs.tables(scene)        # once per render: a tuple of arrays, see tables()
    programs.evaluate(tables, material, triangle, weights, position, normal, geometric, wo, front,
                      footprint, surface, channels=ALL_CHANNELS)

material (n,) int32, triangle (n,) int32, weights (n, 3) float32 barycentrics (1 - u - v, u, v),
position (n, 3) float32, normal (n, 3) float32 the smooth shading normal facing the viewer, geometric
(n, 3) float32 the geometric normal facing the viewer, wo (n, 3) float32 unit towards the viewer, front
(n,) bool (the ray arrived on the front face), footprint (n,) float32 the world-space size of a pixel at
the hit (the step of Bump's finite differences), surface (n, SURFACE_WIDTH) float32 in/out: filled with
each hit's material constants (surface_table rows); evaluate overwrites the channels programs compute.
channels: CHANNEL_BIT bits of the channels wanted (instructions that feed none of them are skipped).
The `normal` channel comes out as a world-space unit normal (Normal Map / Bump; all zero where the
material has none): bending it so reflections stay above the surface is the integrator's business.

evaluate_kernel(tables, ...) is the same as a numba function, for compiled callers; fold() runs one
instruction on constants (the add-on folds constant subtrees with the very code that runs per hit).
"""
import math

import numpy as np
from numba import njit

from .scene import (A, B, BLEND, BUMP_CENTER, BUMP_DX, C, D, DST, EXTEND_CLIP, EXTEND_EXTEND, INPUT_BACKFACING,
                    INPUT_GENERATED, INPUT_INCOMING, INPUT_NORMAL, INPUT_OBJECT, INPUT_OBJECT_NORMAL,
                    INPUT_POSITION, INPUT_REFLECTION, INPUT_TRUE_NORMAL, INSTRUCTION_WIDTH, INTERP_CLOSEST,
                    MAP_RANGE_SMOOTHERSTEP, MAP_RANGE_SMOOTHSTEP, MAP_RANGE_STEPPED, MAPPING_NORMAL,
                    MAPPING_POINT, MAPPING_TEXTURE, MAPPING_VECTOR, MASK, MATH, NORMAL_MAP_BLENDER_OBJECT,
                    NORMAL_MAP_BLENDER_WORLD, NORMAL_MAP_OBJECT, NORMAL_MAP_TANGENT, OP, OP_AFFINE,
                    OP_ATTRIBUTE, OP_BUMP, OP_CHECKER, OP_COLOR_SPACE, OP_COMBINE, OP_COMPONENT, OP_CONST,
                    OP_FRESNEL, OP_HSV, OP_IMAGE, OP_INPUT, OP_LAYER_WEIGHT, OP_MAP_RANGE, OP_MAPPING,
                    OP_MATH, OP_MIX, OP_MIX_COLOR, OP_NORMAL_MAP, OP_RAMP, OP_STORE, OP_UV, OP_VECTOR_MATH,
                    PARAM, RAMP_SIZE, VECTOR_MATH, Programs)
from .surface import CHANNELS, COLUMN, SURFACE_WIDTH

CHANNEL_BIT = {name: 1 << index for index, (name, _) in enumerate(CHANNELS)}
ALL_CHANNELS = (1 << len(CHANNELS)) - 1
WIDTH = dict(CHANNELS)

# numba reads module-level ints as compile-time constants
_ADD, _SUBTRACT, _MULTIPLY, _DIVIDE, _MULTIPLY_ADD, _POWER, _LOGARITHM, _SQRT, _INVERSE_SQRT, _ABSOLUTE, \
    _EXPONENT, _MINIMUM, _MAXIMUM, _LESS_THAN, _GREATER_THAN, _SIGN, _COMPARE, _SMOOTH_MIN, _SMOOTH_MAX, _ROUND, \
    _FLOOR, _CEIL, _TRUNC, _FRACT, _MODULO, _FLOORED_MODULO, _WRAP, _SNAP, _PINGPONG, _SINE, _COSINE, _TANGENT, \
    _ARCSINE, _ARCCOSINE, _ARCTANGENT, _ARCTAN2, _SINH, _COSH, _TANH, _RADIANS, _DEGREES, _GAMMA, _SELECT, \
    _CLAMP_MINMAX, _CLAMP_RANGE = range(len(MATH))
_CROSS, _PROJECT, _REFLECT, _REFRACT, _FACEFORWARD, _DOT, _DISTANCE, _LENGTH, _NORMALIZE = range(len(VECTOR_MATH))
_MIX_BLEND, _DARKEN, _MIX_MULTIPLY, _BURN, _LIGHTEN, _SCREEN, _DODGE, _MIX_ADD, _OVERLAY, _SOFT_LIGHT, \
    _LINEAR_LIGHT, _DIFFERENCE, _EXCLUSION, _MIX_SUBTRACT, _MIX_DIVIDE, _HUE, _SATURATION, _COLOR, _VALUE = \
    range(len(BLEND))
_EPSILON = 1.1920928955078125e-07      # FLT_EPSILON, Math Compare's smallest tolerance


# -- scalar helpers: Cycles' formulas (kernel/svm/math_util.h, util/math_base.h, util/color.h) ----------

@njit(nogil=True, cache=True)
def _safe_divide(a, b):
    return a / b if b != 0.0 else 0.0


@njit(nogil=True, cache=True)
def _safe_power(a, b):
    if a < 0.0 and b != float(int(b)):
        return 0.0
    return a ** b


@njit(nogil=True, cache=True)
def _sign(a):
    return 0.0 if a == 0.0 else (-1.0 if a < 0.0 else 1.0)


@njit(nogil=True, cache=True)
def _fmod(a, b):
    """C's fmodf: the remainder takes the sign of a (numba's % follows Python's floor semantics)."""
    return np.fmod(a, b) if b != 0.0 else 0.0


@njit(nogil=True, cache=True)
def _wrap(value, high, low):
    extent = high - low
    return value - extent * math.floor((value - low) / extent) if extent != 0.0 else low


@njit(nogil=True, cache=True)
def _smooth_min(a, b, k):
    if k != 0.0:
        h = max(k - abs(a - b), 0.0) / k
        return min(a, b) - h * h * h * k * (1.0 / 6.0)
    return min(a, b)


@njit(nogil=True, cache=True)
def math_operation(kind, a, b, c):
    """One Math node operation (MATH_OPERATIONS[kind]) on scalars, as Cycles' svm_math."""
    if kind == _ADD:
        return a + b
    if kind == _SUBTRACT:
        return a - b
    if kind == _MULTIPLY:
        return a * b
    if kind == _DIVIDE:
        return _safe_divide(a, b)
    if kind == _MULTIPLY_ADD:
        return a * b + c
    if kind == _POWER:
        return _safe_power(a, b)
    if kind == _LOGARITHM:
        return _safe_divide(math.log(a), math.log(b)) if a > 0.0 and b > 0.0 else 0.0
    if kind == _SQRT:
        return math.sqrt(a) if a > 0.0 else 0.0
    if kind == _INVERSE_SQRT:
        return 1.0 / math.sqrt(a) if a > 0.0 else 0.0
    if kind == _ABSOLUTE:
        return abs(a)
    if kind == _EXPONENT:
        return math.exp(min(a, 88.0))
    if kind == _MINIMUM:
        return min(a, b)
    if kind == _MAXIMUM:
        return max(a, b)
    if kind == _LESS_THAN:
        return 1.0 if a < b else 0.0
    if kind == _GREATER_THAN:
        return 1.0 if a > b else 0.0
    if kind == _SIGN:
        return _sign(a)
    if kind == _COMPARE:
        return 1.0 if a == b or abs(a - b) <= max(c, _EPSILON) else 0.0
    if kind == _SMOOTH_MIN:
        return _smooth_min(a, b, c)
    if kind == _SMOOTH_MAX:
        return -_smooth_min(-a, -b, c)
    if kind == _ROUND:
        return math.floor(a + 0.5)
    if kind == _FLOOR:
        return math.floor(a)
    if kind == _CEIL:
        return math.ceil(a)
    if kind == _TRUNC:
        return math.floor(a) if a >= 0.0 else math.ceil(a)
    if kind == _FRACT:
        return a - math.floor(a)
    if kind == _MODULO:
        return _fmod(a, b)
    if kind == _FLOORED_MODULO:
        return a - math.floor(a / b) * b if b != 0.0 else 0.0
    if kind == _WRAP:
        return _wrap(a, b, c)
    if kind == _SNAP:
        return math.floor(_safe_divide(a, b)) * b
    if kind == _PINGPONG:
        if b == 0.0:
            return 0.0
        x = (a - b) / (b * 2.0)
        return abs((x - math.floor(x)) * b * 2.0 - b)
    if kind == _SINE:
        return math.sin(a)
    if kind == _COSINE:
        return math.cos(a)
    if kind == _TANGENT:
        return math.tan(a)
    if kind == _ARCSINE:
        return math.asin(min(max(a, -1.0), 1.0))
    if kind == _ARCCOSINE:
        return math.acos(min(max(a, -1.0), 1.0))
    if kind == _ARCTANGENT:
        return math.atan(a)
    if kind == _ARCTAN2:
        return math.atan2(a, b)
    if kind == _SINH:
        return math.sinh(min(max(a, -88.0), 88.0))
    if kind == _COSH:
        return math.cosh(min(max(a, -88.0), 88.0))
    if kind == _TANH:
        return math.tanh(a)
    if kind == _RADIANS:
        return a * (math.pi / 180.0)
    if kind == _DEGREES:
        return a * (180.0 / math.pi)
    if kind == _GAMMA:
        if b == 0.0:
            return 1.0
        return a ** b if a > 0.0 else a
    if kind == _SELECT:
        return b if a > 0.0 else c
    if kind == _CLAMP_MINMAX:
        return min(max(a, b), c)
    if kind == _CLAMP_RANGE:
        return min(max(a, c), b) if b > c else min(max(a, b), c)
    return 0.0


@njit(nogil=True, cache=True)
def _rgb_to_hsv(r, g, b):
    high = max(r, max(g, b))
    low = min(r, min(g, b))
    delta = high - low
    s = delta / high if high != 0.0 else 0.0
    h = 0.0
    if s != 0.0:
        cr, cg, cb = (high - r) / delta, (high - g) / delta, (high - b) / delta
        if r == high:
            h = cb - cg
        elif g == high:
            h = 2.0 + cr - cb
        else:
            h = 4.0 + cg - cr
        h /= 6.0
        if h < 0.0:
            h += 1.0
    return h, s, high


@njit(nogil=True, cache=True)
def _hsv_to_rgb(h, s, v):
    if s == 0.0:
        return v, v, v
    if h == 1.0:
        h = 0.0
    h *= 6.0
    i = math.floor(h)
    f = h - i
    p, q, t = v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f))
    if i == 0.0:
        return v, t, p
    if i == 1.0:
        return q, v, p
    if i == 2.0:
        return p, v, t
    if i == 3.0:
        return p, q, v
    if i == 4.0:
        return t, p, v
    return v, p, q


@njit(nogil=True, cache=True)
def _rgb_to_hsl(r, g, b):
    high = max(r, max(g, b))
    low = min(r, min(g, b))
    lightness = min(1.0, (high + low) / 2.0)
    if high == low:
        return 0.0, 0.0, lightness
    delta = high - low
    s = delta / (2.0 - high - low) if lightness > 0.5 else delta / (high + low)
    if high == r:
        h = (g - b) / delta + (6.0 if g < b else 0.0)
    elif high == g:
        h = (b - r) / delta + 2.0
    else:
        h = (r - g) / delta + 4.0
    return h / 6.0, s, lightness


@njit(nogil=True, cache=True)
def _hsl_to_rgb(h, s, lightness):
    nr = min(max(abs(h * 6.0 - 3.0) - 1.0, 0.0), 1.0)
    ng = min(max(2.0 - abs(h * 6.0 - 2.0), 0.0), 1.0)
    nb = min(max(2.0 - abs(h * 6.0 - 4.0), 0.0), 1.0)
    chroma = (1.0 - abs(2.0 * lightness - 1.0)) * s
    return (nr - 0.5) * chroma + lightness, (ng - 0.5) * chroma + lightness, (nb - 0.5) * chroma + lightness


@njit(nogil=True, cache=True)
def _color_space(mode, x, y, z):
    if mode == 0:
        return _rgb_to_hsv(x, y, z)
    if mode == 1:
        return _rgb_to_hsl(x, y, z)
    if mode == 2:
        return _hsv_to_rgb(x, y, z)
    return _hsl_to_rgb(x, y, z)


@njit(nogil=True, cache=True)
def _blend_channel(kind, t, a, b):
    """The per-channel colour blend types of Cycles' svm_mix (those that mix channels apart)."""
    u = 1.0 - t
    if kind == _MIX_BLEND:
        return u * a + t * b
    if kind == _MIX_ADD:
        return a + t * b
    if kind == _MIX_MULTIPLY:
        return a + t * (a * b - a)
    if kind == _SCREEN:
        return 1.0 - (u + t * (1.0 - b)) * (1.0 - a)
    if kind == _OVERLAY:
        if a < 0.5:
            return a * (u + 2.0 * t * b)
        return 1.0 - (u + 2.0 * t * (1.0 - b)) * (1.0 - a)
    if kind == _MIX_SUBTRACT:
        return a - t * b
    if kind == _MIX_DIVIDE:
        return u * a + t * a / b if b != 0.0 else a
    if kind == _DIFFERENCE:
        return a + t * (abs(a - b) - a)
    if kind == _EXCLUSION:
        return max(a + t * (b - 2.0 * a * b), 0.0)
    if kind == _DARKEN:
        return a + t * (min(a, b) - a)
    if kind == _LIGHTEN:
        return a + t * (max(a, b) - a)
    if kind == _DODGE:
        if a != 0.0:
            tmp = 1.0 - t * b
            if tmp <= 0.0:
                return 1.0
            return min(a / tmp, 1.0)
        return a
    if kind == _BURN:
        tmp = u + t * b
        if tmp <= 0.0:
            return 0.0
        return min(max(1.0 - (1.0 - a) / tmp, 0.0), 1.0)
    if kind == _SOFT_LIGHT:
        screen = 1.0 - (1.0 - b) * (1.0 - a)
        return u * a + t * ((1.0 - a) * b * a + a * screen)
    if kind == _LINEAR_LIGHT:
        return a + t * (2.0 * b - 1.0)
    return a


@njit(nogil=True, cache=True)
def _mix_color(kind, t, ar, ag, ab, br, bg, bb):
    """Cycles' svm_mix for blend type kind: (r, g, b)."""
    if kind == _HUE or kind == _SATURATION or kind == _COLOR or kind == _VALUE:
        h, s, v = _rgb_to_hsv(ar, ag, ab)
        h2, s2, v2 = _rgb_to_hsv(br, bg, bb)
        if kind == _VALUE:
            return _hsv_to_rgb(h, s, (1.0 - t) * v + t * v2)
        if kind == _SATURATION:
            if s == 0.0:
                return ar, ag, ab
            return _hsv_to_rgb(h, (1.0 - t) * s + t * s2, v)
        if s2 == 0.0:
            return ar, ag, ab
        r, g, b = _hsv_to_rgb(h2, s2 if kind == _COLOR else s, v)
        return ar + t * (r - ar), ag + t * (g - ag), ab + t * (b - ab)
    return _blend_channel(kind, t, ar, br), _blend_channel(kind, t, ag, bg), _blend_channel(kind, t, ab, bb)


@njit(nogil=True, cache=True)
def _smoothstep(low, high, x):
    if x < low:
        return 0.0
    if x >= high:
        return 1.0
    t = (x - low) / (high - low)
    return (3.0 - 2.0 * t) * (t * t)


@njit(nogil=True, cache=True)
def _map_range(value, from_min, from_max, to_min, to_max, steps, kind, clamp, vector_rules):
    """Cycles' Map Range: svm_node_map_range (float) or one component of svm_node_vector_map_range."""
    if vector_rules:
        factor = _safe_divide(value - from_min, from_max - from_min)
        if kind == MAP_RANGE_STEPPED:
            factor = math.floor(factor * (steps + 1.0)) / steps if steps > 0.0 else 0.0
        elif kind == MAP_RANGE_SMOOTHSTEP:
            factor = min(max(factor, 0.0), 1.0)
            factor = (3.0 - 2.0 * factor) * factor * factor
        elif kind == MAP_RANGE_SMOOTHERSTEP:
            factor = min(max(factor, 0.0), 1.0)
            factor = factor * factor * factor * (factor * (factor * 6.0 - 15.0) + 10.0)
        result = to_min + factor * (to_max - to_min)
        clamp = clamp and kind != MAP_RANGE_SMOOTHSTEP and kind != MAP_RANGE_SMOOTHERSTEP
    else:
        if from_max == from_min:
            return 0.0
        factor = value
        if kind == MAP_RANGE_SMOOTHSTEP:
            factor = 1.0 - _smoothstep(from_max, from_min, value) if from_min > from_max else \
                _smoothstep(from_min, from_max, value)
        elif kind == MAP_RANGE_SMOOTHERSTEP:
            low, high = (from_max, from_min) if from_min > from_max else (from_min, from_max)
            x = min(max(_safe_divide(value - low, high - low), 0.0), 1.0)
            x = x * x * x * (x * (x * 6.0 - 15.0) + 10.0)
            factor = 1.0 - x if from_min > from_max else x
        else:
            factor = (value - from_min) / (from_max - from_min)
            if kind == MAP_RANGE_STEPPED:
                factor = math.floor(factor * (steps + 1.0)) / steps if steps > 0.0 else 0.0
        result = to_min + factor * (to_max - to_min)
    if clamp:
        return min(max(result, to_max), to_min) if to_min > to_max else min(max(result, to_min), to_max)
    return result


@njit(nogil=True, cache=True)
def _fresnel_dielectric_cos(cos_i, eta):
    c = abs(cos_i)
    g = eta * eta - 1.0 + c * c
    if g > 0.0:
        g = math.sqrt(g)
        a = (g - c) / (g + c)
        b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
        return 0.5 * a * a * (1.0 + b * b)
    return 1.0


@njit(nogil=True, cache=True)
def _normalize(x, y, z):
    length = math.sqrt(x * x + y * y + z * z)
    if length > 0.0:
        return x / length, y / length, z / length
    return x, y, z


@njit(nogil=True, cache=True)
def _euler_rotate(rx, ry, rz, x, y, z, transposed):
    """Blender's Euler XYZ rotation matrix R = Rz Ry Rx applied to (x, y, z) (R^T with transposed)."""
    cx, cy, cz = math.cos(rx), math.cos(ry), math.cos(rz)
    sx, sy, sz = math.sin(rx), math.sin(ry), math.sin(rz)
    m00, m01, m02 = cy * cz, sy * sx * cz - cx * sz, sy * cx * cz + sx * sz
    m10, m11, m12 = cy * sz, sy * sx * sz + cx * cz, sy * cx * sz - sx * cz
    m20, m21, m22 = -sy, cy * sx, cy * cx
    if transposed:
        return m00 * x + m10 * y + m20 * z, m01 * x + m11 * y + m21 * z, m02 * x + m12 * y + m22 * z
    return m00 * x + m01 * y + m02 * z, m10 * x + m11 * y + m12 * z, m20 * x + m21 * y + m22 * z


# -- textures: exactly tracer/textures.py's lookups, one point at a time ---------------------------------

@njit(nogil=True, cache=True)
def _wrap_index(index, size, extension):
    if extension == EXTEND_EXTEND or extension == EXTEND_CLIP:
        return min(max(index, 0), size - 1)
    return index % size


@njit(nogil=True, cache=True)
def _decode_srgb(value):
    magnitude = np.float32(abs(value))
    if magnitude <= np.float32(0.04045):
        linear = magnitude / np.float32(12.92)
    else:
        linear = ((magnitude + np.float32(0.055)) / np.float32(1.055)) ** np.float32(2.4)
    return -linear if value < 0 else linear


@njit(nogil=True, cache=True)
def _texel(texels, index, channel, premultiply):
    """One stored texel channel; premultiply 1: its colour channels times its alpha, 2: so in 8 bits, as Cycles
    associates a byte image (the product of two bytes / 255, rounded down)."""
    value = texels[index, channel]
    if premultiply and channel < 3:
        value *= texels[index, 3]
        if premultiply == 2:
            value = np.float32(math.floor(value * np.float32(255) + np.float32(1e-3))) / np.float32(255)
    return value


@njit(nogil=True, cache=True)
def _image(texels, offset, width, height, interpolation, extension, srgb, s, t, premultiply, unpremultiply, out):
    """textures.sample_image at one point (s, t) (float64): RGBA into out (4,).

    premultiply / unpremultiply (Cycles' alpha association of colour images, off in textures.py): the texels'
    colours are taken times their alpha before interpolation (see _texel), and divided by the interpolated
    alpha after (where the node's Alpha output is used), before an sRGB image is decoded."""
    x = s * width
    y = t * height
    if interpolation == INTERP_CLOSEST:
        i = _wrap_index(np.int64(math.floor(x)), width, extension)
        j = _wrap_index(np.int64(math.floor(y)), height, extension)
        for channel in range(4):
            out[channel] = _texel(texels, offset + j * width + i, channel, premultiply)
    else:
        x -= 0.5
        y -= 0.5
        x0, y0 = math.floor(x), math.floor(y)
        i0 = _wrap_index(np.int64(x0), width, extension)
        i1 = _wrap_index(np.int64(x0) + 1, width, extension)
        j0 = _wrap_index(np.int64(y0), height, extension)
        j1 = _wrap_index(np.int64(y0) + 1, height, extension)
        fx, fy = np.float32(x - x0), np.float32(y - y0)
        gx, gy = np.float32(1) - fx, np.float32(1) - fy
        row0, row1 = offset + j0 * width, offset + j1 * width
        for channel in range(4):
            out[channel] = ((_texel(texels, row0 + i0, channel, premultiply) * gx
                             + _texel(texels, row0 + i1, channel, premultiply) * fx) * gy
                            + (_texel(texels, row1 + i0, channel, premultiply) * gx
                               + _texel(texels, row1 + i1, channel, premultiply) * fx) * fy)
    if extension == EXTEND_CLIP and (s < 0 or s > 1 or t < 0 or t > 1):
        for channel in range(4):
            out[channel] = 0.0
    if unpremultiply and out[3] != 0.0 and out[3] != 1.0:
        for channel in range(3):
            out[channel] /= out[3]
    if srgb:
        for channel in range(3):
            out[channel] = _decode_srgb(out[channel])


@njit(nogil=True, cache=True)
def _checker(x, y, z, scale):
    """1.0 where Blender's Checker Texture shows its first colour at (x, y, z) x scale (textures.checker)."""
    px = (np.float64(x) * scale + 0.000001) * 0.999999
    py = (np.float64(y) * scale + 0.000001) * 0.999999
    pz = (np.float64(z) * scale + 0.000001) * 0.999999
    xi, yi, zi = abs(np.int64(math.floor(px))) % 2, abs(np.int64(math.floor(py))) % 2, abs(np.int64(math.floor(pz))) % 2
    return 1.0 if (xi == yi) == (zi == 1) else 0.0


# -- the hit and its bump offsets ------------------------------------------------------------------

@njit(nogil=True, cache=True)
def _frame(nx, ny, nz):
    """Unit tangents (tx, ty) with tx x ty = n (Duff et al.), the directions of Bump's dP/dx, dP/dy."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx), (b, sign + ny * ny * a, -ny)


@njit(nogil=True, cache=True)
def _offset_weights(vertices, triangles, tri, w, dx, dy, dz):
    """Barycentric weights (3,) of the point moved by (dx, dy, dz) in the plane of triangle tri from weights w."""
    corner = triangles[tri]
    v0, v1, v2 = vertices[corner[0]], vertices[corner[1]], vertices[corner[2]]
    e1x, e1y, e1z = v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]
    e2x, e2y, e2z = v2[0] - v0[0], v2[1] - v0[1], v2[2] - v0[2]
    a11 = e1x * e1x + e1y * e1y + e1z * e1z
    a12 = e1x * e2x + e1y * e2y + e1z * e2z
    a22 = e2x * e2x + e2y * e2y + e2z * e2z
    b1 = e1x * dx + e1y * dy + e1z * dz
    b2 = e2x * dx + e2y * dy + e2z * dz
    det = a11 * a22 - a12 * a12
    out = np.empty(3, np.float32)
    if det <= 0.0:
        out[0], out[1], out[2] = w[0], w[1], w[2]
        return out
    du = (a22 * b1 - a12 * b2) / det
    dv = (a11 * b2 - a12 * b1) / det
    out[0], out[1], out[2] = w[0] - du - dv, w[1] + du, w[2] + dv
    return out


@njit(nogil=True, cache=True)
def _interpolate(values, tri, w, component):
    """Corner attribute values (T, 3, k) component at barycentric weights w of triangle tri."""
    return w[0] * values[tri, 0, component] + w[1] * values[tri, 1, component] + w[2] * values[tri, 2, component]


@njit(nogil=True, cache=True)
def _interpolate_set(values, index, tri, w, component):
    """_interpolate of attribute set `index` of values (S, T, 3, k), without a view of the set."""
    return (w[0] * values[index, tri, 0, component] + w[1] * values[index, tri, 1, component]
            + w[2] * values[index, tri, 2, component])


@njit(nogil=True, cache=True)
def _interpolate3(values, tri, w):
    """Components 0-2 of corner attribute values (T, 3, k) at barycentric weights w, float64."""
    x = w[0] * values[tri, 0, 0] + w[1] * values[tri, 1, 0] + w[2] * values[tri, 2, 0]
    y = w[0] * values[tri, 0, 1] + w[1] * values[tri, 1, 1] + w[2] * values[tri, 2, 1]
    z = w[0] * values[tri, 0, 2] + w[1] * values[tri, 1, 2] + w[2] * values[tri, 2, 2]
    return np.float64(x), np.float64(y), np.float64(z)


# -- the machine -------------------------------------------------------------------------------------

@njit(nogil=True, cache=True)
def _vector_math(kind, regs, a, b, c, d, dst):
    """Cycles' svm_vector_math for the operations that are not per component: dst.xyz vector, dst.w value."""
    ax, ay, az = np.float64(regs[a, 0]), np.float64(regs[a, 1]), np.float64(regs[a, 2])
    bx, by, bz = (np.float64(regs[b, 0]), np.float64(regs[b, 1]), np.float64(regs[b, 2])) if b >= 0 else (0.0, 0.0, 0.0)
    x = y = z = value = 0.0
    if kind == _CROSS:
        x, y, z = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    elif kind == _PROJECT:
        square = bx * bx + by * by + bz * bz
        scale = (ax * bx + ay * by + az * bz) / square if square != 0.0 else 0.0
        x, y, z = scale * bx, scale * by, scale * bz
    elif kind == _REFLECT or kind == _REFRACT:
        nx, ny, nz = _normalize(bx, by, bz)
        cos = nx * ax + ny * ay + nz * az
        if kind == _REFLECT:
            x, y, z = ax - 2.0 * nx * cos, ay - 2.0 * ny * cos, az - 2.0 * nz * cos
        else:
            eta = np.float64(regs[d, 0])
            k = 1.0 - eta * eta * (1.0 - cos * cos)
            if k >= 0.0:
                root = math.sqrt(k)
                x, y, z = eta * ax - (eta * cos + root) * nx, eta * ay - (eta * cos + root) * ny, \
                    eta * az - (eta * cos + root) * nz
    elif kind == _FACEFORWARD:
        reference = regs[c, 0] * bx + regs[c, 1] * by + regs[c, 2] * bz
        sign = 1.0 if reference < 0.0 else -1.0
        x, y, z = sign * ax, sign * ay, sign * az
    elif kind == _DOT:
        value = ax * bx + ay * by + az * bz
    elif kind == _DISTANCE:
        value = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)
    elif kind == _LENGTH:
        value = math.sqrt(ax * ax + ay * ay + az * az)
    elif kind == _NORMALIZE:
        x, y, z = _normalize(ax, ay, az)
    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, value


@njit(nogil=True, cache=True)
def _normal_map(param, regs, a, b, dst, normals, tangents, object_index, to_object, tri, weights, normal, front):
    """Cycles' svm_node_normal_map: the world-space normal of colour a at strength b.x."""
    space, tangent_set = param & 0xf, (param >> 4) - 1
    cx, cy, cz = 2.0 * (regs[a, 0] - 0.5), 2.0 * (regs[a, 1] - 0.5), 2.0 * (regs[a, 2] - 0.5)
    strength = np.float64(regs[b, 0])
    nx, ny, nz = normal[0], normal[1], normal[2]
    side = 1.0 if front else -1.0
    if space == NORMAL_MAP_TANGENT:
        if tangent_set < 0:
            regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = nx, ny, nz, 0.0
            return
        t = tangents[tangent_set]
        tx, ty, tz = _interpolate3(t, tri, weights)
        sign_channel = 3
        sign = np.float64(_interpolate(t, tri, weights, sign_channel))
        # the unnormalised interpolated corner normal, as stored (before it was turned to the viewer)
        mx, my, mz = _interpolate3(normals, tri, weights)
        cx, cy = cx * strength, cy * strength
        cz = 1.0 + (cz - 1.0) * min(max(strength, 0.0), 1.0)
        bx, by, bz = sign * (my * tz - mz * ty), sign * (mz * tx - mx * tz), sign * (mx * ty - my * tx)
        x, y, z = _normalize(cx * tx + cy * bx + cz * mx, cx * ty + cy * by + cz * my, cx * tz + cy * bz + cz * mz)
        x, y, z = x * side, y * side, z * side
    else:
        if space == NORMAL_MAP_BLENDER_OBJECT or space == NORMAL_MAP_BLENDER_WORLD:
            cy, cz = -cy, -cz
        x, y, z = cx, cy, cz
        if (space == NORMAL_MAP_OBJECT or space == NORMAL_MAP_BLENDER_OBJECT) and len(object_index):
            m = to_object[object_index[tri]]        # object_normal_transform: (world-to-object)^T n
            x, y, z = m[0, 0] * cx + m[1, 0] * cy + m[2, 0] * cz, m[0, 1] * cx + m[1, 1] * cy + m[2, 1] * cz, \
                m[0, 2] * cx + m[1, 2] * cy + m[2, 2] * cz
        x, y, z = _normalize(x, y, z)
        x, y, z = x * side, y * side, z * side
        if strength != 1.0:
            strength = max(strength, 0.0)
            x, y, z = _normalize(nx + (x - nx) * strength, ny + (y - ny) * strength, nz + (z - nz) * strength)
    if (x == 0.0 and y == 0.0 and z == 0.0) or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        x, y, z = nx, ny, nz
    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, 0.0


@njit(nogil=True, cache=True)
def _bump(param, regs, a, b, c, dst, normal, geometric, footprint):
    """Cycles' svm_node_set_bump: the normal tilted by the height differences a = (centre, dx, dy)."""
    nx, ny, nz = (np.float64(regs[c, 0]), np.float64(regs[c, 1]), np.float64(regs[c, 2])) if c >= 0 else \
        (np.float64(normal[0]), np.float64(normal[1]), np.float64(normal[2]))
    strength, distance, width = np.float64(regs[b, 0]), np.float64(regs[b, 1]), np.float64(regs[b, 2])
    if param:
        distance = -distance
    strength = max(strength, 0.0)
    step = max(footprint, 1e-8)
    tx, ty = _frame(geometric[0], geometric[1], geometric[2])
    dxx, dxy, dxz = tx[0] * step, tx[1] * step, tx[2] * step
    dyx, dyy, dyz = ty[0] * step, ty[1] * step, ty[2] * step
    # Rx = dPdy x N, Ry = N x dPdx, det = dPdx . Rx
    rxx, rxy, rxz = dyy * nz - dyz * ny, dyz * nx - dyx * nz, dyx * ny - dyy * nx
    ryx, ryy, ryz = ny * dxz - nz * dxy, nz * dxx - nx * dxz, nx * dxy - ny * dxx
    det = dxx * rxx + dxy * rxy + dxz * rxz
    hc, hx, hy = np.float64(regs[a, 0]), np.float64(regs[a, 1]), np.float64(regs[a, 2])
    gx = (hx - hc) * rxx + (hy - hc) * ryx
    gy = (hx - hc) * rxy + (hy - hc) * ryy
    gz = (hx - hc) * rxz + (hy - hc) * ryz
    sign = -1.0 if det < 0.0 else 1.0
    scale = width * abs(det)
    x, y, z = _normalize(scale * nx - distance * sign * gx, scale * ny - distance * sign * gy,
                         scale * nz - distance * sign * gz)
    if x == 0.0 and y == 0.0 and z == 0.0:
        x, y, z = nx, ny, nz
    else:
        x, y, z = _normalize(strength * x + (1.0 - strength) * nx, strength * y + (1.0 - strength) * ny,
                             strength * z + (1.0 - strength) * nz)
    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, 0.0


@njit(nogil=True, cache=True)
def evaluate_kernel(tables, material, triangle, weights, position, normal, geometric, wo, front, footprint, surface,
                    channels):
    """evaluate() as a numba function (see the module docstring); tables from tables(). The instruction switch
    is written out here, in the loop, so that a hit's instructions cost no function calls."""
    (material_program, start, count, registers, instructions, constants, ramps, texels, tex_offset, tex_width,
     tex_height, tex_interp, tex_ext, tex_srgb, vertices, triangles, normals, uvs, tangents, colors, generated,
     object_index, to_world, to_object) = tables
    regs = np.zeros((max(registers, 1), 4), np.float32)
    texel = np.zeros(4, np.float32)
    for i in range(len(material)):
        program = material_program[material[i]]
        if program < 0:
            continue
        tri = triangle[i]
        for instruction in range(start[program], start[program] + count[program]):
            if (instructions[instruction, MASK] & channels) == 0:
                continue
            op, dst, param = instructions[instruction, OP], instructions[instruction, DST], instructions[instruction, PARAM]
            a, b = instructions[instruction, A], instructions[instruction, B]
            c, d = instructions[instruction, C], instructions[instruction, D]
            if op == OP_CONST:
                for k in range(4):
                    regs[dst, k] = constants[param, k]
            elif op == OP_MATH:
                kind = param & 0xff
                for k in range(((param >> 8) & 3) + 1):
                    x = regs[a, 0 if param & 0x800 else k] if a >= 0 else 0.0
                    y = regs[b, 0 if param & 0x1000 else k] if b >= 0 else 0.0
                    z = regs[c, 0 if param & 0x2000 else k] if c >= 0 else 0.0
                    value = math_operation(kind, np.float64(x), np.float64(y), np.float64(z))
                    if param & 0x400:
                        value = min(max(value, 0.0), 1.0)
                    regs[dst, k] = value
            elif op == OP_INPUT or op == OP_UV or op == OP_ATTRIBUTE:
                kind, offset = param & 0xff, param >> 8
                w = weights[i]
                px, py, pz = position[i, 0], position[i, 1], position[i, 2]
                if offset != BUMP_CENTER:
                    filter_width = np.float64(regs[a, 0]) if a >= 0 else 1.0
                    tx, ty = _frame(geometric[i, 0], geometric[i, 1], geometric[i, 2])
                    step = filter_width * max(footprint[i], 1e-8)
                    along = tx if offset == BUMP_DX else ty
                    dx, dy, dz = along[0] * step, along[1] * step, along[2] * step
                    w = _offset_weights(vertices, triangles, tri, weights[i], dx, dy, dz)
                    px, py, pz = px + dx, py + dy, pz + dz
                if op == OP_UV:
                    for k in range(2):
                        regs[dst, k] = _interpolate_set(uvs, kind, tri, w, k)
                    regs[dst, 2] = regs[dst, 3] = 0.0
                elif op == OP_ATTRIBUTE:
                    for k in range(4):
                        regs[dst, k] = _interpolate_set(colors, kind, tri, w, k)
                elif kind == INPUT_POSITION:
                    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = px, py, pz, 0.0
                elif kind == INPUT_NORMAL:
                    if offset == BUMP_CENTER:
                        regs[dst, 0], regs[dst, 1], regs[dst, 2] = normal[i, 0], normal[i, 1], normal[i, 2]
                    else:       # the smooth normal at the offset point, on the viewer's side as at the hit
                        side = 1.0 if front[i] else -1.0
                        x, y, z = _interpolate3(normals, tri, w)
                        x, y, z = _normalize(x, y, z)
                        regs[dst, 0], regs[dst, 1], regs[dst, 2] = x * side, y * side, z * side
                    regs[dst, 3] = 0.0
                elif kind == INPUT_GENERATED:
                    for k in range(3):
                        regs[dst, k] = _interpolate(generated, tri, w, k) if len(generated) else 0.0
                    regs[dst, 3] = 0.0
                elif kind == INPUT_OBJECT:
                    if len(object_index):
                        m = to_object[object_index[tri]]
                        for k in range(3):
                            regs[dst, k] = m[k, 0] * px + m[k, 1] * py + m[k, 2] * pz + m[k, 3]
                    else:
                        regs[dst, 0], regs[dst, 1], regs[dst, 2] = px, py, pz
                    regs[dst, 3] = 0.0
                elif kind == INPUT_TRUE_NORMAL:
                    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = geometric[i, 0], geometric[i, 1], geometric[i, 2], 0.0
                elif kind == INPUT_INCOMING:
                    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = wo[i, 0], wo[i, 1], wo[i, 2], 0.0
                elif kind == INPUT_BACKFACING:
                    regs[dst, 0] = regs[dst, 1] = regs[dst, 2] = regs[dst, 3] = 0.0 if front[i] else 1.0
                elif kind == INPUT_OBJECT_NORMAL:
                    x, y, z = np.float64(normal[i, 0]), np.float64(normal[i, 1]), np.float64(normal[i, 2])
                    if len(object_index):       # Cycles' object_inverse_normal_transform: M^T n, normalised
                        m = to_world[object_index[tri]]
                        x, y, z = _normalize(m[0, 0] * x + m[1, 0] * y + m[2, 0] * z, m[0, 1] * x + m[1, 1] * y + m[2, 1] * z,
                                             m[0, 2] * x + m[1, 2] * y + m[2, 2] * z)
                    regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, 0.0
                elif kind == INPUT_REFLECTION:
                    cos = normal[i, 0] * wo[i, 0] + normal[i, 1] * wo[i, 1] + normal[i, 2] * wo[i, 2]
                    for k in range(3):
                        regs[dst, k] = 2.0 * cos * normal[i, k] - wo[i, k]
                    regs[dst, 3] = 0.0
            elif op == OP_IMAGE:
                row = param & 0xffffff
                _image(texels, tex_offset[row], tex_width[row], tex_height[row], tex_interp[row], tex_ext[row],
                       tex_srgb[row], np.float64(regs[a, 0]), np.float64(regs[a, 1]),
                       ((param >> 24) & 1) * (1 + ((param >> 26) & 1)), (param >> 25) & 1, texel)
                for k in range(4):
                    regs[dst, k] = texel[k]
            elif op == OP_CHECKER:
                first = _checker(regs[a, 0], regs[a, 1], regs[a, 2], np.float64(regs[d, 0]))
                for k in range(3):
                    regs[dst, k] = regs[b, k] if first == 1.0 else regs[c, k]
                regs[dst, 3] = first
            elif op == OP_COMBINE:
                x = regs[a, 0] if a >= 0 else 0.0
                y = regs[b, 0] if b >= 0 else 0.0
                z = regs[c, 0] if c >= 0 else 0.0
                v = regs[d, 0] if d >= 0 else 0.0
                regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, v
            elif op == OP_COMPONENT:
                value = regs[a, param]
                regs[dst, 0] = regs[dst, 1] = regs[dst, 2] = regs[dst, 3] = value
            elif op == OP_MIX:
                for k in range(param & 0xf):
                    factor = np.float64(regs[c, k if param & 0x20 else 0])
                    if param & 0x10:
                        factor = min(max(factor, 0.0), 1.0)
                    regs[dst, k] = regs[a, k] * (1.0 - factor) + regs[b, k] * factor
            elif op == OP_MIX_COLOR:
                factor = np.float64(regs[a, 0])
                if param & 0x100:
                    factor = min(max(factor, 0.0), 1.0)
                r, g, bl = _mix_color(param & 0xff, factor, np.float64(regs[b, 0]), np.float64(regs[b, 1]), np.float64(regs[b, 2]),
                                      np.float64(regs[c, 0]), np.float64(regs[c, 1]), np.float64(regs[c, 2]))
                if param & 0x200:
                    r, g, bl = min(max(r, 0.0), 1.0), min(max(g, 0.0), 1.0), min(max(bl, 0.0), 1.0)
                regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = r, g, bl, 0.0
            elif op == OP_RAMP:
                table = ramps[param & 0xffffff]
                f = min(max(np.float64(regs[a, 0]), 0.0), 1.0) * (RAMP_SIZE - 1)
                if f != f:
                    f = 0.0
                entry = min(max(int(f), 0), RAMP_SIZE - 1)
                between = f - entry
                for k in range(4):
                    value = table[entry, k]
                    if (param >> 24) != 0 and between > 0.0:
                        value = (1.0 - between) * value + between * table[entry + 1, k]
                    regs[dst, k] = value
            elif op == OP_HSV:
                fac = np.float64(regs[c, 0])
                r, g, bl = np.float64(regs[a, 0]), np.float64(regs[a, 1]), np.float64(regs[a, 2])
                h, s, v = _rgb_to_hsv(r, g, bl)
                x = h + regs[b, 0] + 0.5
                h = x - math.floor(x)
                s = min(max(s * regs[b, 1], 0.0), 1.0)
                v *= regs[b, 2]
                hr, hg, hb = _hsv_to_rgb(h, s, v)
                regs[dst, 0] = max(fac * hr + (1.0 - fac) * r, 0.0)
                regs[dst, 1] = max(fac * hg + (1.0 - fac) * g, 0.0)
                regs[dst, 2] = max(fac * hb + (1.0 - fac) * bl, 0.0)
                regs[dst, 3] = 0.0
            elif op == OP_COLOR_SPACE:
                x, y, z = _color_space(param, np.float64(regs[a, 0]), np.float64(regs[a, 1]), np.float64(regs[a, 2]))
                regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, 0.0
            elif op == OP_MAP_RANGE:
                regs[dst, 0] = _map_range(np.float64(regs[a, 0]), np.float64(regs[b, 0]), np.float64(regs[b, 1]),
                                    np.float64(regs[b, 2]), np.float64(regs[b, 3]), np.float64(regs[c, 0]) if c >= 0 else 4.0,
                                    param & 0xf, (param & 0x10) != 0, (param & 0x20) != 0)
                regs[dst, 1] = regs[dst, 2] = regs[dst, 3] = regs[dst, 0]
            elif op == OP_VECTOR_MATH:
                _vector_math(param, regs, a, b, c, d, dst)
            elif op == OP_MAPPING:
                x, y, z = np.float64(regs[a, 0]), np.float64(regs[a, 1]), np.float64(regs[a, 2])
                rx, ry, rz = np.float64(regs[c, 0]), np.float64(regs[c, 1]), np.float64(regs[c, 2])
                sx, sy, sz = np.float64(regs[d, 0]), np.float64(regs[d, 1]), np.float64(regs[d, 2])
                texture_type = param == MAPPING_TEXTURE
                if texture_type:
                    x, y, z = x - regs[b, 0], y - regs[b, 1], z - regs[b, 2]
                elif param == MAPPING_NORMAL:
                    x, y, z = _safe_divide(x, sx), _safe_divide(y, sy), _safe_divide(z, sz)
                else:
                    x, y, z = x * sx, y * sy, z * sz
                x, y, z = _euler_rotate(rx, ry, rz, x, y, z, texture_type)
                if texture_type:
                    x, y, z = _safe_divide(x, sx), _safe_divide(y, sy), _safe_divide(z, sz)
                elif param == MAPPING_NORMAL:
                    x, y, z = _normalize(x, y, z)
                elif param == MAPPING_POINT:
                    x, y, z = x + regs[b, 0], y + regs[b, 1], z + regs[b, 2]
                regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = x, y, z, 0.0
            elif op == OP_AFFINE:
                row = param & 0xffffff
                x, y, z = np.float64(regs[a, 0]), np.float64(regs[a, 1]), np.float64(regs[a, 2])
                rx = constants[row, 0] * x + constants[row, 1] * y + constants[row, 2] * z + constants[row, 3]
                ry = constants[row + 1, 0] * x + constants[row + 1, 1] * y + constants[row + 1, 2] * z + constants[row + 1, 3]
                rz = constants[row + 2, 0] * x + constants[row + 2, 1] * y + constants[row + 2, 2] * z + constants[row + 2, 3]
                if param >> 24:
                    rx, ry, rz = _normalize(rx, ry, rz)
                regs[dst, 0], regs[dst, 1], regs[dst, 2], regs[dst, 3] = rx, ry, rz, 0.0
            elif op == OP_FRESNEL or op == OP_LAYER_WEIGHT:
                nx, ny, nz = (regs[b, 0], regs[b, 1], regs[b, 2]) if b >= 0 else (normal[i, 0], normal[i, 1], normal[i, 2])
                cos = np.float64(wo[i, 0] * nx + wo[i, 1] * ny + wo[i, 2] * nz)
                if op == OP_FRESNEL:
                    eta = max(np.float64(regs[a, 0]), 1e-5)
                    regs[dst, 0] = _fresnel_dielectric_cos(cos, eta if front[i] else 1.0 / eta)
                    regs[dst, 1] = 0.0
                else:
                    blend = np.float64(regs[a, 0])
                    eta = max(1.0 - blend, 1e-5)
                    regs[dst, 0] = _fresnel_dielectric_cos(cos, 1.0 / eta if front[i] else eta)
                    facing = abs(cos)
                    if blend != 0.5:
                        blend = min(max(blend, 0.0), 1.0 - 1e-5)
                        facing = facing ** (2.0 * blend if blend < 0.5 else 0.5 / (1.0 - blend))
                    regs[dst, 1] = 1.0 - facing
                regs[dst, 2] = regs[dst, 3] = 0.0
            elif op == OP_NORMAL_MAP:
                _normal_map(param, regs, a, b, dst, normals, tangents, object_index, to_object, tri, weights[i], normal[i], front[i])
            elif op == OP_BUMP:
                _bump(param, regs, a, b, c, dst, normal[i], geometric[i], footprint[i])
            elif op == OP_STORE:
                column = param & 0xff
                for k in range(param >> 8):
                    surface[i, column + k] = regs[a, k]


def tables(scene):
    """The arrays evaluate() reads, built once per render: a tuple of (material_program, start, count,
    registers (int: the largest register file), instructions, constants, ramps, texels, texture offset, width,
    height, interpolation, extension, srgb, vertices, triangles, normals, uvs, tangents, colors, generated,
    object_index, object-to-world (O, 3, 4), world-to-object (O, 3, 4))."""
    programs, textures, mesh = scene.programs, scene.textures, scene.mesh
    material_program = programs.material_program if len(programs.material_program) else \
        np.full(scene.materials.count, -1, np.int32)
    to_world = mesh.object_matrix.astype(np.float32)
    to_object = np.zeros_like(to_world)
    for row, matrix in enumerate(to_world.astype(np.float64)):   # one per object, not per triangle
        inverse = np.linalg.inv(np.vstack([matrix, [0, 0, 0, 1]]))
        to_object[row] = inverse[:3]
    return (np.ascontiguousarray(material_program, np.int32), programs.start, programs.count,
            int(programs.registers.max(initial=0)), programs.instructions, programs.constants, programs.ramps,
            textures.texels, textures.offset.astype(np.int64), textures.width.astype(np.int64),
            textures.height.astype(np.int64), textures.interpolation, textures.extension, textures.srgb,
            mesh.vertices, mesh.triangles, mesh.normals, mesh.uvs, mesh.tangents, mesh.colors, mesh.generated,
            mesh.object_index, to_world, to_object)


def has_programs(tables):
    """Whether any material of the scene has a program."""
    return bool(len(tables[1]))


def program_channels(scene):
    """(M,) int32: the CHANNEL_BIT bits each material's program stores (0 without a program)."""
    programs = scene.programs
    bits = np.zeros(scene.materials.count, np.int32)
    if len(programs.material_program):
        has = programs.material_program >= 0
        bits[has] = programs.channels[programs.material_program[has]]
    return bits


def evaluate(tables, material, triangle, weights, position, normal, geometric, wo, front, footprint, surface,
             channels=ALL_CHANNELS):
    """Overwrite the channels of surface (n, SURFACE_WIDTH) that the hits' material programs compute (see the
    module docstring for the arguments). A scene without programs returns at once."""
    if not has_programs(tables) or not len(material):
        return surface
    evaluate_kernel(tables, np.ascontiguousarray(material, np.int32), np.ascontiguousarray(triangle, np.int32),
                    np.ascontiguousarray(weights, np.float32), np.ascontiguousarray(position, np.float32),
                    np.ascontiguousarray(normal, np.float32), np.ascontiguousarray(geometric, np.float32),
                    np.ascontiguousarray(wo, np.float32), np.ascontiguousarray(front, np.bool_),
                    np.ascontiguousarray(footprint, np.float32), surface, np.int64(channels))
    return surface


# -- building programs (the add-on's compiler and tests) ----------------------------------------------

class ProgramBuilder:
    """Collects the programs of a scene's materials into a tracer.scene.Programs.

        builder = ProgramBuilder(material_count)
        program = builder.program(material)         # a Program: emit instructions into it
        uv = program.emit(OP_UV, param=0)
        color = program.emit(OP_IMAGE, a=uv, param=texture_row)
        program.store(color, "diffuse_color")
        programs = builder.build()
    """

    def __init__(self, material_count):
        self.material_program = np.full(material_count, -1, np.int32)
        self.programs = []
        self.constants = []
        self.ramps = []

    def program(self, material):
        program = Program(self)
        self.material_program[material] = len(self.programs)
        self.programs.append(program)
        return program

    def constant(self, values):
        """Row of a (4,) constant (shorter values are padded with 0)."""
        row = np.zeros(4, np.float32)
        values = np.atleast_1d(np.asarray(values, np.float32))
        row[:len(values)] = values
        self.constants.append(row)
        return len(self.constants) - 1

    def ramp(self, table):
        """Row of a Color Ramp table (RAMP_SIZE, 4)."""
        self.ramps.append(np.asarray(table, np.float32).reshape(RAMP_SIZE, 4))
        return len(self.ramps) - 1

    def build(self):
        instructions, start, count, channels, registers = [], [], [], [], []
        for program in self.programs:
            start.append(len(instructions))
            count.append(len(program.instructions))
            instructions.extend(program.instructions)
            channels.append(program.channels)
            registers.append(program.registers)
        return Programs(
            material_program=self.material_program, start=np.array(start, np.int32), count=np.array(count, np.int32),
            channels=np.array(channels, np.int32), registers=np.array(registers, np.int32),
            instructions=np.array(instructions, np.int32).reshape(-1, INSTRUCTION_WIDTH),
            constants=np.array(self.constants, np.float32).reshape(-1, 4),
            ramps=np.array(self.ramps, np.float32).reshape(-1, RAMP_SIZE, 4))


class Program:
    """One material's instructions; emit() returns the register it writes (one register per instruction)."""

    def __init__(self, builder):
        self.builder = builder
        self.instructions = []
        self.registers = 0
        self.channels = 0

    def emit(self, op, a=-1, b=-1, c=-1, d=-1, param=0, mask=ALL_CHANNELS):
        dst = self.registers
        self.registers += 1
        self.instructions.append([op, mask, dst, a, b, c, d, param])
        return dst

    def const(self, values, mask=ALL_CHANNELS):
        return self.emit(OP_CONST, param=self.builder.constant(values), mask=mask)

    def store(self, register, channel, mask=None):
        """Store a register into a surface channel (by name)."""
        bit = CHANNEL_BIT[channel]
        self.instructions.append([OP_STORE, bit if mask is None else mask, -1, register, -1, -1, -1,
                                  COLUMN[channel] | WIDTH[channel] << 8])
        self.channels |= bit

    def set_masks(self, masks):
        """Replace the channel mask of every instruction (masks: one int per instruction)."""
        for instruction, mask in zip(self.instructions, masks):
            instruction[MASK] = mask


def math_param(operation, width=1, clamp=False, scalar_a=False, scalar_b=False, scalar_c=False):
    """OP_MATH's param for a MATH_OPERATIONS name."""
    return (MATH[operation] | (width - 1) << 8 | int(clamp) << 10 | int(scalar_a) << 11 | int(scalar_b) << 12
            | int(scalar_c) << 13)


def texture_programs(rows, textures, textured):
    """Programs for materials whose colours are their constants times one texture, looked up with the
    texture row's own coordinates and mapping (what Materials.texture and texture_mask were before
    programs): rows, the material_row dicts of the materials; textured = {material: (texture row,
    [channel names])}. Returns the Programs."""
    from .scene import COORDS_GENERATED, TEXTURE_CHECKER
    builder = ProgramBuilder(len(rows))
    for material, (texture, channels) in textured.items():
        program = builder.program(material)
        if textures.coordinates[texture] == COORDS_GENERATED:
            vector = program.emit(OP_INPUT, param=INPUT_GENERATED)
        else:
            vector = program.emit(OP_UV, param=0)
        mapping = textures.mapping[texture]
        if not np.array_equal(mapping, np.eye(3, 4)):
            first = [builder.constant(row) for row in mapping][0]
            vector = program.emit(OP_AFFINE, a=vector, param=first)
        if textures.kind[texture] == TEXTURE_CHECKER:
            color = program.emit(OP_CHECKER, a=vector, b=program.const(textures.color1[texture]),
                                 c=program.const(textures.color2[texture]), d=program.const(textures.scale[texture]))
        else:
            color = program.emit(OP_IMAGE, a=vector, param=texture)
        for channel in channels:
            constant = program.const(np.asarray(rows[material][channel], np.float32).reshape(-1)[:3])
            product = program.emit(OP_MATH, a=constant, b=color, param=math_param("MULTIPLY", 3))
            program.store(product, channel)
    return builder.build()


# -- constant folding ------------------------------------------------------------------------------

def fold(op, operands, param, constants=None, ramps=None):
    """The result (4,) float32 of one instruction on constant operands (up to four (4,) values or None): the
    add-on folds constant subtrees with this, so that a folded value is what the program would compute.
    Only opcodes that read nothing of the hit fold (not OP_INPUT, OP_UV, OP_ATTRIBUTE, OP_IMAGE, OP_FRESNEL,
    OP_LAYER_WEIGHT, OP_NORMAL_MAP, OP_BUMP). constants / ramps: what OP_AFFINE / OP_RAMP refer to."""
    constants = np.zeros((0, 4), np.float32) if constants is None else np.asarray(constants, np.float32).reshape(-1, 4)
    ramps = np.zeros((0, RAMP_SIZE, 4), np.float32) if ramps is None else np.asarray(ramps, np.float32)
    values = [np.zeros(4, np.float32) if value is None else np.resize(np.asarray(value, np.float32), 4)
              for value in operands]
    table = np.concatenate([constants, np.array(values, np.float32).reshape(-1, 4)])
    code = [[OP_CONST, ALL_CHANNELS, slot, -1, -1, -1, -1, len(constants) + slot] for slot in range(len(values))]
    slots = [slot if value is not None else -1 for slot, value in enumerate(operands)] + [-1] * (4 - len(operands))
    result = len(values)
    code.append([op, ALL_CHANNELS, result] + slots + [param])
    code.append([OP_STORE, ALL_CHANNELS, -1, result, -1, -1, -1, 0 | 4 << 8])
    code = np.array(code, np.int32)
    one = np.zeros(1, np.int32)
    empty = _fold_scene()
    tables_ = (one, one, np.array([len(code)], np.int32), result + 1, code, table, ramps) + empty
    surface = np.zeros((1, max(SURFACE_WIDTH, 4)), np.float32)
    hit = np.zeros((1, 3), np.float32)
    up = np.array([[0, 0, 1]], np.float32)
    evaluate_kernel(tables_, one, one, np.array([[1, 0, 0]], np.float32), hit, up, up, up, np.ones(1, np.bool_),
                    np.zeros(1, np.float32), surface, np.int64(ALL_CHANNELS))
    return surface[0, :4].copy()


_FOLD_SCENE = []


def _fold_scene():
    """The texture and mesh part of tables() for fold(): one degenerate triangle, nothing else."""
    if not _FOLD_SCENE:
        _FOLD_SCENE.append((
            np.zeros((1, 4), np.float32), np.zeros(1, np.int64), np.ones(1, np.int64), np.ones(1, np.int64),
            np.zeros(1, np.int32), np.zeros(1, np.int32), np.zeros(1, np.int32), np.zeros((3, 3), np.float32),
            np.array([[0, 1, 2]], np.int32), np.zeros((1, 3, 3), np.float32), np.zeros((0, 1, 3, 2), np.float32),
            np.zeros((0, 1, 3, 4), np.float32), np.zeros((0, 1, 3, 4), np.float32), np.zeros((0, 3, 3), np.float32),
            np.zeros(0, np.int32), np.zeros((0, 3, 4), np.float32), np.zeros((0, 3, 4), np.float32)))
    return _FOLD_SCENE[0]


def disassemble(programs_, program):
    """Program `program` of a Programs as text, one instruction a line (for people reading programs)."""
    from . import scene
    names = {value: name for name, value in vars(scene).items() if name.startswith("OP_")}
    channel_names = {bit: name for name, bit in CHANNEL_BIT.items()}
    lines = []
    first = int(programs_.start[program])
    for row in programs_.instructions[first:first + int(programs_.count[program])]:
        op, mask, dst, a, b, c, d, param = (int(value) for value in row)
        detail = ""
        if op == OP_MATH:
            detail = f"{scene.MATH_OPERATIONS[param & 0xff]} x{((param >> 8) & 3) + 1}"
        elif op == OP_CONST:
            detail = " ".join(f"{value:.4g}" for value in programs_.constants[param])
        elif op == OP_STORE:
            detail = next(name for name, column in COLUMN.items() if column == param & 0xff)
        operands = " ".join(f"r{value}" for value in (a, b, c, d) if value >= 0)
        target = "" if op == OP_STORE else f"r{dst} = "
        used = ",".join(name for bit, name in channel_names.items() if mask & bit)
        lines.append(f"{target}{names[op][3:]} {operands} [{param:#x}] {detail}  ; {used}")
    return "\n".join(lines)
