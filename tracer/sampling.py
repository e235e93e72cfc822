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


def stratified(keys, per_axis, purpose):
    """per_axis^2 stratified points in [0, 1)^2 for each key: (n * per_axis^2, 2) float32, strata adjacent."""
    count = per_axis * per_axis
    repeated = np.repeat(keys, count)
    stratum = np.tile(np.arange(count, dtype=np.uint32), len(keys))
    u = (stratum % per_axis + uniform(repeated, purpose, stratum, 0)) / per_axis
    v = (stratum // per_axis + uniform(repeated, purpose, stratum, 1)) / per_axis
    return np.stack([u, v], axis=1).astype(np.float32)


def jittered(keys, samples, purpose):
    """`samples` points per key: a square grid of strata when samples is a square, else 1D strata."""
    per_axis = int(round(np.sqrt(samples)))
    if per_axis * per_axis == samples:
        return stratified(keys, per_axis, purpose)
    repeated = np.repeat(keys, samples)
    stratum = np.tile(np.arange(samples, dtype=np.uint32), len(keys))
    u = (stratum + uniform(repeated, purpose, stratum, 0)) / samples
    return np.stack([u, uniform(repeated, purpose, stratum, 1)], axis=1).astype(np.float32)


def child_keys(keys, branch, index=0):
    return hash32(keys, branch, index)
