"""Deterministic random numbers keyed by what they are for, not by the order they are drawn in.

Every camera sample gets a key from its pixel and sample index; each ray derives its children's keys
by hashing in a branch number. A random number is the hash of (ray key, purpose, index), so a pixel
renders the same whatever the tile size, thread count or border region around it.
"""
import numpy as np

# Purposes: one stream each, so no two uses of a ray's key coincide.
FILM_X, FILM_Y, LIGHT, WORLD, WORLD_IMAGE, GLOSSY, REFRACT, LENS = range(1, 9)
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
    the jitter. Sample s takes cells s, s + count, ... of a grid of count * per_sample cells, so the
    pixel as a whole sees one point in every cell; the grid is shifted per pixel (Cranley-Patterson)
    so neighbouring pixels do not repeat its pattern. Returns (n * per_sample, 2) float32, the points
    of one row adjacent.
    """
    columns, rows = grid_shape(count * per_sample)
    k = np.tile(np.arange(per_sample, dtype=np.int64), len(keys))
    cell = k * count + np.repeat(np.asarray(strata, np.int64), per_sample)
    repeated_keys = np.repeat(keys, per_sample)
    # the shift is the pixel's (one per group): drawn once per row, then repeated
    shift_u = np.repeat(uniform(groups, purpose, 0, 2), per_sample)
    shift_v = np.repeat(uniform(groups, purpose, 0, 3), per_sample)
    u = (cell % columns + uniform(repeated_keys, purpose, k, 0)) / columns + shift_u
    v = (cell // columns + uniform(repeated_keys, purpose, k, 1)) / rows + shift_v
    return np.stack([u % 1.0, v % 1.0], axis=1).astype(np.float32)
