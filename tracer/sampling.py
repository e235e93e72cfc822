"""Deterministic random numbers keyed by what they are for, not by the order they are drawn in.

Every camera sample gets a key from its pixel and sample index; each ray derives its children's keys
by hashing in a branch number. A random number is the hash of (ray key, purpose, index), so a pixel
renders the same whatever the tile size, thread count or border region around it.

The scalar functions (mix, hash3, draw, uniform, joint_point) are what the kernels call; hash32 and joint
apply them to whole arrays, for set-up and tests. Hashes are computed in uint64 and masked to 32 bits:
numba, like numpy, would turn uint32 arithmetic with a Python int into int64 or float64.
"""
import numpy as np

from .jit import device, kernel

# Purposes: one stream each, so no two uses of a ray's key coincide.
FILM_X, FILM_Y, LIGHT, WORLD, WORLD_IMAGE, GLOSSY, REFRACT, LENS, EMITTER, EMITTER_COSINE, ROULETTE = range(1, 12)
# Branch numbers for child keys.
BRANCH_REFLECT, BRANCH_REFRACT, BRANCH_THROUGH, BRANCH_CHANNEL, BRANCH_GLOSSY = range(1, 6)
ADAPTIVE = 0x9E3779B9

_LOW32 = np.uint64(0xFFFFFFFF)
_M1, _M2 = np.uint64(0x7FEB352D), np.uint64(0x846CA68B)
_OFFSET_BASIS = np.uint64(0x811C9DC5)
_GOLDEN = np.uint64(0x9E3779B9)
_PURPOSE, _DIMENSION, _SALT = np.uint64(0x85EBCA6B), np.uint64(0xC2B2AE35), np.uint64(0x27D4EB2F)
_UNIT = 1.0 / (1 << 24)


@device
def mix(h):
    """The "lowbias32" finaliser: a bijective, well-mixed scramble of a 32-bit value (held in uint64)."""
    h = np.uint64(h) & _LOW32
    h ^= h >> np.uint64(16)
    h = (h * _M1) & _LOW32
    h ^= h >> np.uint64(15)
    h = (h * _M2) & _LOW32
    h ^= h >> np.uint64(16)
    return h


@device
def hash3(a, b, c):
    """A well-mixed 32-bit hash of three integers (each taken modulo 2^32), as uint64."""
    h = mix(_OFFSET_BASIS ^ (np.uint64(a) & _LOW32))
    h = mix(h ^ (np.uint64(b) & _LOW32))
    return mix(h ^ (np.uint64(c) & _LOW32))


@device
def draw(key, purpose, index, dimension):
    """One mixing round over a (well-mixed) key offset by the other inputs: cheap and sufficient. uint64."""
    salt = ((np.uint64(purpose) * _PURPOSE) ^ (np.uint64(dimension) * _DIMENSION) ^ _SALT) & _LOW32
    h = (np.uint64(key) ^ salt) + np.uint64(index) * _GOLDEN
    return mix(h)


@device
def to_unit(h):
    """A 32-bit hash -> float64 uniform in [0, 1)."""
    return np.float64(h >> np.uint64(8)) * _UNIT


@device
def uniform(key, purpose, index, dimension):
    """A uniform number in [0, 1) (float64) for a key and the given purpose / index / dimension."""
    return to_unit(draw(key, purpose, index, dimension))


@device
def permute(index, count, seed):
    """Element `index` of a permutation of 0 .. count - 1 drawn by `seed` (a 32-bit hash): a bijection on the
    smallest power-of-two range holding count (xor, odd multiplications, xor-shifts, all invertible modulo
    2^bits), applied again while the value falls outside the range, which ends back inside it (cycle
    walking). int64."""
    count = np.int64(count)
    if count <= 1:
        return np.int64(0)
    bits = np.int64(1)
    while (np.int64(1) << bits) < count:
        bits += 1
    mask = np.uint64((1 << bits) - 1)
    seed = np.uint64(seed)
    odd1, odd2 = (seed >> np.uint64(8)) | np.uint64(1), (seed >> np.uint64(20)) | np.uint64(1)
    shift = np.uint64(max(bits // 2, 1))
    value = np.uint64(index)
    while True:
        value = (value ^ seed) & mask
        value = (value * odd1) & mask
        value ^= value >> shift
        value = (value * odd2) & mask
        value ^= value >> shift
        value = (value + (seed >> np.uint64(12))) & mask
        if value < np.uint64(count):
            return np.int64(value)


@device
def child_key(key, branch, index):
    """The key of child `index` along `branch` of a ray with `key` (uint32)."""
    return np.uint32(hash3(key, branch, index))


@device
def joint_rows(group, stratum, purpose, columns, rows, count):
    """The rows of joint_tables' column and row tables that a sample with `stratum` (of `count`) in the
    pixel with key `group` reads: the pixel's rotation of the grid (whole columns and rows) for `purpose`."""
    shift_u = np.int64(draw(group, purpose, np.int64(0), np.int64(2)) % np.uint64(columns))
    shift_v = np.int64(draw(group, purpose, np.int64(0), np.int64(3)) % np.uint64(rows))
    return shift_u * count + stratum, shift_v * count + stratum


@device
def joint_point_at(column_row, row_row, purpose, key, k, columns, rows, column_table, row_table):
    """Point k of joint() for a sample whose table rows joint_rows gave: (u, v) float32."""
    jitter = draw(key, purpose, np.int64(k), np.int64(0))
    u = column_table[column_row, k] + np.float32(jitter >> np.uint64(16)) * np.float32(1.0 / 65536.0 / columns)
    v = row_table[row_row, k] + np.float32(jitter & np.uint64(0xFFFF)) * np.float32(1.0 / 65536.0 / rows)
    return u, v


@device
def joint_point(group, stratum, purpose, key, k, columns, rows, column_table, row_table, count):
    """Point k (of per_sample) of joint(): (u, v) float32 of the sample with `stratum` (of `count`) in the
    pixel with key `group`; column_table, row_table, columns, rows from joint_tables(count, per_sample)."""
    column_row, row_row = joint_rows(group, stratum, purpose, columns, rows, count)
    return joint_point_at(column_row, row_row, purpose, key, k, columns, rows, column_table, row_table)


def grid_shape(cells):
    """(columns, rows) of the most nearly square grid with exactly `cells` cells."""
    rows = int(np.sqrt(cells))
    while cells % rows:
        rows -= 1
    return cells // rows, rows


_JOINT_TABLES = {}


def joint_tables(count, per_sample):
    """(columns, rows, column table, row table) of joint()'s grid for `count` samples of `per_sample` points:
    row shift * count + s of the column table (columns * count, per_sample) float32 holds the left edges
    ((column + shift) % columns) / columns of sample s's cells rotated by `shift` columns; likewise rows."""
    key = (count, per_sample)
    tables = _JOINT_TABLES.get(key)
    if tables is None:
        sample_columns, sample_rows = grid_shape(count)
        point_columns, point_rows = grid_shape(per_sample)
        columns, rows = point_columns * sample_columns, point_rows * sample_rows
        # the grid cell of sample s's k-th point, as (column, row) tables of (count, per_sample)
        s, k = np.arange(count)[:, None], np.arange(per_sample)[None, :]
        cell_column = (k % point_columns) * sample_columns + s % sample_columns
        cell_row = (k // point_columns) * sample_rows + s // sample_columns
        column_table = ((cell_column[None] + np.arange(columns)[:, None, None]) % columns) / columns
        row_table = ((cell_row[None] + np.arange(rows)[:, None, None]) % rows) / rows
        tables = (columns, rows, np.ascontiguousarray(column_table.reshape(-1, per_sample), np.float32),
                  np.ascontiguousarray(row_table.reshape(-1, per_sample), np.float32))
        _JOINT_TABLES[key] = tables
    return tables


# -- whole arrays, for set-up and tests ------------------------------------------------------------------

@kernel
def _hash_rows(a, b, c, out):
    for i in range(len(out)):
        out[i] = np.uint32(hash3(a[i], b[i], c[i]))


def hash32(a, b, c=0):
    """hash3 of integer arrays (broadcast together): (n,) uint32."""
    a, b, c = (np.array(x, np.int64).ravel() for x in np.broadcast_arrays(a, b, c))
    out = np.empty(len(a), np.uint32)
    _hash_rows(a, b, c, out)
    return out


@kernel
def _joint_rows(groups, strata, purpose, keys, columns, rows, column_table, row_table, count, out):
    per_sample = column_table.shape[1]
    for i in range(len(groups)):
        for k in range(per_sample):
            out[i * per_sample + k, 0], out[i * per_sample + k, 1] = joint_point(
                groups[i], strata[i], purpose, keys[i], k, columns, rows, column_table, row_table, count)


def joint(groups, strata, count, per_sample, purpose, keys):
    """Points in [0, 1)^2 stratified jointly over the `count` camera samples of a pixel.

    groups (n,) uint32: one value shared by all samples of a pixel that took the same path; strata (n,)
    int: which of the pixel's `count` samples each row is; keys (n,) uint32: the samples' own keys, for
    the jitter. The square is cut into count x per_sample cells, and the pixel as a whole sees one point
    in every cell. With the samples on a grid of (Sc, Sr) and each one's points on (Pc, Pr), the grid has
    Pc Sc columns and Pr Sr rows, and sample (sx, sy) puts its point (kx, ky) into column kx Sc + sx, row
    ky Sr + sy: each sample's own points are spread over the whole square too (one per block of Sc x Sr
    cells), so a single sample is already a fair estimate (below Samples 4 the adaptive test compares
    single samples). Which sample gets which cells is rotated per pixel by whole columns and rows, so
    neighbouring pixels do not repeat the pattern. (A fractional, Cranley-Patterson shift wraps one column
    and one row of cells around the square's edges; on a light or a hemisphere, which do not wrap, their
    points then spread over the whole domain: measured, three to four times the noise of exact
    stratification.) Returns (n * per_sample, 2) float32, the points of one row adjacent.
    """
    columns, rows, column_table, row_table = joint_tables(count, per_sample)
    groups = np.ascontiguousarray(groups, np.uint32)
    out = np.empty((len(groups) * per_sample, 2), np.float32)
    _joint_rows(groups, np.ascontiguousarray(strata, np.int64), purpose, np.ascontiguousarray(keys, np.uint32),
                columns, rows, column_table, row_table, count, out)
    return out
