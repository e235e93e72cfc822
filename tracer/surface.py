"""The surface record: what the shading reads of a hit's material, one float32 row per hit.

The kernels gather each hit's material row of Materials into one (n, SURFACE_WIDTH) float32 array with
these columns, and material programs (per-hit node programs, tracer.programs) overwrite the columns they
compute. One row per hit keeps a hit's material in one cache line or two instead of 15 scattered arrays.
"""
import numpy as np

# (name, width): the Materials fields in the order of their columns, then what only programs produce.
CHANNELS = (
    ("diffuse_color", 3), ("specular_color", 3), ("roughness", 1), ("metal_color", 3), ("metal_weight", 1),
    ("mirror_color", 3), ("coat_weight", 1), ("coat_ior", 1), ("transmission_weight", 1),
    ("transmission_color", 3), ("ior", 3), ("emission", 3), ("alpha", 1), ("transparent_color", 3),
    ("glass_reflection", 1), ("glass_reflection_color", 3),
    # a shading normal from a Normal Map / Bump node (world space, unit; all zero = the smooth normal)
    ("normal", 3),
    # Volume Absorption inside the material: Beer-Lambert coefficient per metre, per channel
    ("absorption", 3),
    # Cycles' Bump Map Correction: 1 on, 0 off (a per-material setting; no program writes it)
    ("bump_correction", 1),
)

COLUMN = {}
_start = 0
for _name, _width in CHANNELS:
    COLUMN[_name] = _start
    _start += _width
SURFACE_WIDTH = _start
del _start, _name, _width

# Named column offsets, for kernels (numba reads module-level ints as constants).
DIFFUSE, SPECULAR, ROUGHNESS, METAL, METAL_WEIGHT, MIRROR, COAT_WEIGHT, COAT_IOR, TRANSMISSION, \
    TRANSMISSION_COLOR, IOR, EMISSION, ALPHA, TRANSPARENT, GLASS_REFLECTION, GLASS_REFLECTION_COLOR, NORMAL, \
    ABSORPTION, BUMP_CORRECTION = \
    (COLUMN[name] for name, _ in CHANNELS)


def surface_table(materials):
    """(M, SURFACE_WIDTH) float32: every material's constant surface row (normal and absorption 0 where
    Materials has no such field)."""
    table = np.zeros((materials.count, SURFACE_WIDTH), np.float32)
    for name, width in CHANNELS:
        values = getattr(materials, name, None)
        if values is not None:
            table[:, COLUMN[name]:COLUMN[name] + width] = np.asarray(values, np.float32).reshape(len(table), width)
    return table
