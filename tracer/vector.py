"""3-vectors as tuples of three floats inside kernels: the vocabulary of the per-ray code.

Kernels compute in float64 (numba's scalar float64 is as fast as float32 and needs no casts next to
Python literals) and store float32 arrays; load / store move a row between the two.
"""
import math

import numpy as np

from .jit import device


@device
def load(array, row):
    """Row `row` of an (n, 3) array as a float64 3-tuple."""
    return np.float64(array[row, 0]), np.float64(array[row, 1]), np.float64(array[row, 2])


@device
def store(array, row, v):
    array[row, 0], array[row, 1], array[row, 2] = v[0], v[1], v[2]


@device
def add(a, b):
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


@device
def sub(a, b):
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


@device
def mul(a, b):
    """Component-wise product (colours)."""
    return a[0] * b[0], a[1] * b[1], a[2] * b[2]


@device
def scale(a, s):
    return a[0] * s, a[1] * s, a[2] * s


@device
def madd(a, b, s):
    """a + b * s."""
    return a[0] + b[0] * s, a[1] + b[1] * s, a[2] + b[2] * s


@device
def neg(a):
    return -a[0], -a[1], -a[2]


@device
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@device
def cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


@device
def length(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@device
def normalize(a):
    """a / |a|; the zero vector stays zero."""
    size = length(a)
    if size > 0.0:
        return a[0] / size, a[1] / size, a[2] / size
    return a


@device
def max3(a):
    return max(a[0], max(a[1], a[2]))


@device
def mean3(a):
    return (a[0] + a[1] + a[2]) / 3.0


@device
def luminance(a):
    return 0.2126 * a[0] + 0.7152 * a[1] + 0.0722 * a[2]


@device
def frame(normal):
    """(tangent, bitangent) completing a unit normal to a right-handed orthonormal frame (Duff et al.)."""
    sign = 1.0 if normal[2] >= 0.0 else -1.0
    a = -1.0 / (sign + normal[2])
    b = normal[0] * normal[1] * a
    tangent = (1.0 + sign * normal[0] * normal[0] * a, sign * b, -sign * normal[0])
    bitangent = (b, sign + normal[1] * normal[1] * a, -normal[1])
    return tangent, bitangent


@device
def to_world(normal, x, y, z):
    """The direction with coordinates x, y, z in frame(normal) (tangent, bitangent, normal)."""
    tangent, bitangent = frame(normal)
    return (tangent[0] * x + bitangent[0] * y + normal[0] * z,
            tangent[1] * x + bitangent[1] * y + normal[1] * z,
            tangent[2] * x + bitangent[2] * y + normal[2] * z)


# Taylor coefficients of sin a / a and cos a in a^2, to a^9 and a^10 (error below 1e-9 for |a| <= pi / 4)
_SIN = (-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0)
_COS = (-1.0 / 2.0, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0)
_HALF_SQRT2 = math.sqrt(0.5)


@device
def turn(t):
    """(cos 2 pi t, sin 2 pi t) for t in [0, 1), by quadrant and polynomials (error below 1e-9): libm's sincos
    took 20 ns a call, a third of a world ray's shading. The polynomials multiply by their coefficients (a
    division by a constant stays a division: nine of them made this half of a world ray's shading), and the
    quadrant is chosen by selects, not branches (it is random from call to call)."""
    quarter = t * 4.0
    q = np.int64(quarter)
    a = (quarter - q - 0.5) * (math.pi / 2.0)       # in [-pi / 4, pi / 4): the angle from the quadrant's middle
    a2 = a * a
    s = a * (1.0 + a2 * (_SIN[0] + a2 * (_SIN[1] + a2 * (_SIN[2] + a2 * _SIN[3]))))
    c = 1.0 + a2 * (_COS[0] + a2 * (_COS[1] + a2 * (_COS[2] + a2 * (_COS[3] + a2 * _COS[4]))))
    # the middle of the quadrant is at pi / 4: rotate by it, then by the quadrant (odd ones turn a quarter,
    # the upper two a half)
    x, y = (c - s) * _HALF_SQRT2, (c + s) * _HALF_SQRT2
    odd = (q & 1) != 0
    u = -y if odd else x
    w = x if odd else y
    sign = np.float64(1 - (q & 2))
    return sign * u, sign * w


# atan(t) = t P(t^2) for |t| <= tan(pi / 8): a least-squares fit reweighted towards equal ripple (error 1.2e-10)
_ATAN = (0.9999999962704703, -0.33333271104744333, 0.1999702309292334, -0.14224160095734817, 0.10480591905154214,
         -0.058377818517570755)
_TAN_PI_8 = math.tan(math.pi / 8.0)


@device
def angle(y, x):
    """atan2(y, x) in [-pi, pi] by octant and a polynomial (error below 2e-10): libm's atan2 took 3.5 % of a
    render under an HDRI, two calls for every world direction mapped to the image."""
    ax, ay = abs(x), abs(y)
    big, small = max(ax, ay), min(ax, ay)
    if big == 0.0:
        return math.copysign(math.pi, y) if math.copysign(1.0, x) < 0.0 else math.copysign(0.0, y)
    a = small / big
    offset = 0.0
    if a > _TAN_PI_8:
        # atan(a) = pi / 4 + atan((a - 1) / (a + 1))
        a, offset = (a - 1.0) / (a + 1.0), math.pi / 4.0
    a2 = a * a
    c0, c1, c2, c3, c4, c5 = _ATAN
    r = offset + a * (c0 + a2 * (c1 + a2 * (c2 + a2 * (c3 + a2 * (c4 + a2 * c5)))))
    if ay > ax:
        r = math.pi / 2.0 - r
    if x < 0.0:
        r = math.pi - r
    return math.copysign(r, y)

