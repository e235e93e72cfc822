"""Deterministic random numbers keyed by what they are for, not by the order they are drawn in.

Every camera sample gets a key from its pixel and sample index; each ray derives its children's keys
by hashing in a branch number. A random number is the hash of (ray key, purpose, index), so a pixel
renders the same whatever the tile size, thread count or border region around it.
"""
import numpy as np

# Purposes: one stream each, so no two uses of a ray's key coincide.
FILM_X, FILM_Y, LIGHT, WORLD, WORLD_IMAGE, GLOSSY, REFRACT, LENS, EMITTER, EMITTER_COSINE = range(1, 11)
# Branch numbers for child keys.
BRANCH_REFLECT, BRANCH_REFRACT, BRANCH_THROUGH, BRANCH_CHANNEL, BRANCH_GLOSSY = range(1, 6)
ADAPTIVE = 0x9E3779B9


def _mix(h):
    """The "lowbias32" finaliser: a bijective, well-mixed scramble of uint32 values (in place)."""
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h


def hash32(*values):
    """A well-mixed uint32 hash of integer arrays (broadcast together), one value per element."""
    with np.errstate(over="ignore"):
        h = np.full(np.broadcast(*values).shape, 0x811C9DC5, np.uint32)
        for value in values:
            h ^= np.asarray(value).astype(np.uint32)
            _mix(h)
    return h


def _draw(keys, purpose, index, dimension):
    """One mixing round over keys (already well mixed) offset by the other inputs: cheap and sufficient."""
    salt = np.uint32((purpose * 0x85EBCA6B ^ dimension * 0xC2B2AE35 ^ 0x27D4EB2F) & 0xFFFFFFFF)
    with np.errstate(over="ignore"):
        h = np.asarray(keys, np.uint32) ^ salt
        if not np.isscalar(index) or index:
            h = h + np.asarray(index, np.uint32) * np.uint32(0x9E3779B9)
        return _mix(h)


def to_unit(h):
    """uint32 hashes -> float64 uniform in [0, 1)."""
    return (h >> np.uint32(8)).astype(np.float64) * (1.0 / (1 << 24))


def uniform(keys, purpose, index=0, dimension=0):
    """Uniform numbers in [0, 1) (float64) for keys (n,) and the given purpose / index / dimension."""
    return to_unit(_draw(keys, purpose, index, dimension))


def child_keys(keys, branch, index=0):
    return hash32(keys, branch, index)


def grid_shape(cells):
    """(columns, rows) of the most nearly square grid with exactly `cells` cells."""
    rows = int(np.sqrt(cells))
    while cells % rows:
        rows -= 1
    return cells // rows, rows


def joint(groups, strata, count, per_sample, purpose, keys):
    """Points in [0, 1)^2 stratified jointly over the `count` camera samples of a pixel.

    groups (n,) uint32: one value shared by all samples of a pixel that took the same path; strata (n,)
    int: which of the pixel's `count` samples each row is; keys (n,) uint32: the samples' own keys, for
    the jitter. The square is cut into count x per_sample cells, and the pixel as a whole sees one point
    in every cell. With the samples on a grid of (Sc, Sr) and each one's points on (Pc, Pr), the grid has
    Pc Sc columns and Pr Sr rows, and sample (sx, sy) puts its point (kx, ky) into column kx Sc + sx, row
    ky Sr + sy: each sample's own points are spread over the whole square too (one per block of Sc x Sr
    cells), so a single sample is already a fair estimate (below Samples 4 the adaptive test compares
    single samples). Which sample gets which cells
    is rotated per pixel by whole columns and rows, so neighbouring pixels do not repeat the pattern. (A
    fractional, Cranley-Patterson shift wraps one column and one row of cells around the square's edges;
    on a light or a hemisphere, which do not wrap, their points then spread over the whole domain:
    measured, three to four times the noise of exact stratification.) Returns (n * per_sample, 2) float32,
    the points of one row adjacent, each coordinate stored contiguously (a transposed (2, m) array).
    """
    columns, rows, column_table, row_table = _joint_tables(count, per_sample)
    strata = np.asarray(strata, np.intp)
    # the rotation is the pixel's (one per group), the same for all its points: a row of the tables
    shift_u = (_draw(groups, purpose, 0, 2) % np.uint32(columns)).astype(np.intp)
    shift_v = (_draw(groups, purpose, 0, 3) % np.uint32(rows)).astype(np.intp)
    # planar: the two coordinates are each contiguous (callers read them as columns)
    points = np.empty((2, len(strata), per_sample), np.float32)
    np.take(column_table, shift_u * count + strata, axis=0, out=points[0], mode="clip")
    np.take(row_table, shift_v * count + strata, axis=0, out=points[1], mode="clip")
    # one hash per point jitters it inside its cell: its high and low 16 bits are the two coordinates
    jitter = _draw(np.asarray(keys, np.uint32)[:, None], purpose, np.arange(per_sample, dtype=np.uint32), 0)
    scale = 1.0 / (1 << 16)
    points[0] += np.multiply(jitter >> np.uint32(16), np.float32(scale / columns), dtype=np.float32)
    points[1] += np.multiply(np.bitwise_and(jitter, np.uint32(0xFFFF), out=jitter), np.float32(scale / rows),
                             dtype=np.float32)
    return points.reshape(2, -1).T


_JOINT_TABLES = {}


def _joint_tables(count, per_sample):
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
        tables = (columns, rows, column_table.reshape(-1, per_sample).astype(np.float32),
                  row_table.reshape(-1, per_sample).astype(np.float32))
        _JOINT_TABLES[key] = tables
    return tables
