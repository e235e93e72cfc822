"""The wavefront Whitted integrator: tiles of camera rays, traced bounce by bounce as numpy batches.

For each tile: generate camera rays -> intersect -> escaped rays take the world -> shade the hits
(emission, world light, shadow rays to every light and to emissive triangles) -> spawn reflection /
refraction / pass-through rays -> repeat until max_depth or the throughput is below min_contribution;
then refine the pixels whose samples disagree (adaptive supersampling). Tiles run on a thread pool
(embreex and most numpy kernels release the GIL); random numbers are hashes of per-sample keys
(sampling.py), so the image is the same bits whatever the thread count, tile size or render region.
"""
from __future__ import annotations

import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np

from . import optics, programs, sampling
from .optics import scale_rows
from .accel import Accelerator
from .camera import film_samples, pixel_samples, primary_rays
from .lights import illuminate, is_soft, orthonormal_basis
from .scene import PERSPECTIVE, SceneError, Settings
from .surface import COLUMN, surface_table
from .textures import EnvironmentSampler, linear_world_image, world_average, world_radiance, world_uv

# Alpha pass-through does not count towards max_depth (as Cycles counts transparent bounces apart);
# this many extra layers are followed at most.
TRANSPARENT_LAYERS = 16
# Cycles treats a lobe as a perfect mirror / refractor below this alpha^2 (alpha = roughness^2).
SHARP_ALPHA2 = 5e-7
BACKGROUND_DEPTH = 1e10
# Columns of _Context.lobe_tables.
LOBE_LAYER, LOBE_ENERGY, LOBE_EDGE = range(3)
# Roughnesses 0..1 tabulated for materials whose program computes the roughness (per hit, interpolated).
ROUGHNESS_LEVELS = 17


# The Materials fields the shading reads.
_MATERIAL_COLUMNS = ("diffuse_color", "specular_color", "roughness", "metal_color", "metal_weight", "mirror_color",
                     "coat_weight", "coat_ior", "transmission_weight", "transmission_color", "ior", "emission",
                     "alpha", "transparent_color", "glass_reflection")
# ... and those the GGX highlight needs again per light sample.
_HIGHLIGHT_FIELDS = ("ior", "transmission_weight", "glass_reflection", "transmission_color", "coat_weight", "coat_ior",
                     "specular_color", "metal_color", "metal_weight", "mirror_color", "alpha")


class RenderCancelled(Exception):
    """Raised inside worker threads when the caller asked to stop."""


@dataclass
class TileResult:
    x: int                          # offset of the tile inside the region (pixels)
    y: int
    combined: np.ndarray            # (h, w, 4) float32
    depth: np.ndarray = None        # (h, w) float32
    normal: np.ndarray = None       # (h, w, 3) float32
    counts: dict = field(default_factory=dict)


@dataclass
class RenderResult:
    combined: np.ndarray            # (H, W, 4) float32 scene-linear RGBA of the region, rows bottom-up
    depth: np.ndarray               # (H, W) float32 camera Z depth, or None
    normal: np.ndarray              # (H, W, 3) float32 world-space normals, or None
    region: tuple                   # (x0, y0, x1, y1) in pixels of the full frame
    cancelled: bool
    stats: dict


class _Rays:
    """A batch of rays, structure of arrays."""
    __slots__ = ("origin", "direction", "tmax", "throughput", "pixel", "depth", "camera", "cover", "key", "group",
                 "stratum", "escape", "sampled")
    # what the optional (None-able) fields mean when left out
    _DEFAULTS = {"escape": lambda rays: rays.throughput, "sampled": lambda rays: np.zeros(len(rays), np.float32)}

    def __init__(self, origin, direction, tmax, throughput, pixel, depth, camera, cover, key, group, stratum,
                 escape=None, sampled=None):
        self.origin = origin            # (n, 3) float32
        self.direction = direction      # (n, 3) float32 unit
        self.tmax = tmax                # (n,) float32
        self.throughput = throughput    # (n, 3) float32
        # (n, 3) float32 or None (= throughput): the weight of the light the ray itself finds, the world
        # where it escapes and the emission of the surface it hits; it differs from throughput on glossy rays
        # of diffuse surfaces, whose light from other surfaces Cycles cuts (_closure_cut)
        self.escape = escape
        # (n,) float32 or None (= 0): for glossy rays, their count per hit x the pdf they were drawn with,
        # for the multiple importance sampling of the emitters they hit (_emission_weight)
        self.sampled = sampled
        self.pixel = pixel              # (n,) int32 pixel inside the tile
        self.depth = depth              # (n,) int32 specular bounces so far
        self.camera = camera            # (n,) bool: reached straight from the camera (alpha pass-through only)
        self.cover = cover              # (n,) float32 share of the camera sample's coverage carried
        self.key = key                  # (n,) uint32 random key of the ray (see sampling.py)
        self.group = group              # (n,) uint32 key shared by the pixel's samples on the same path
        self.stratum = stratum          # (n,) int32 which of the pixel's camera samples the ray serves

    def children(self, index, branch, branch_index=0):
        """Keys, group keys and strata for children of rows `index` along `branch`."""
        return (sampling.child_keys(self.key[index], branch, branch_index),
                sampling.child_keys(self.group[index], branch, branch_index), self.stratum[index])

    def __len__(self):
        return len(self.pixel)

    @property
    def direct(self):
        """The weight of the light the ray itself finds (escape, or throughput where that is the same)."""
        return self.throughput if self.escape is None else self.escape

    def take(self, index):
        # np.take gathers rows of (n, 3) arrays several times faster than fancy indexing (numpy 1.26)
        return _Rays(*(None if getattr(self, name) is None else np.take(getattr(self, name), index, axis=0)
                       for name in self.__slots__))

    @staticmethod
    def concatenate(batches):
        batches = [b for b in batches if len(b)]
        if not batches:
            return None
        parts = {name: [getattr(b, name) for b in batches] for name in _Rays.__slots__}
        # an optional field stays None where every batch leaves it out, else each batch's default fills in
        for name, default in _Rays._DEFAULTS.items():
            if all(value is None for value in parts[name]):
                parts[name] = None
            else:
                parts[name] = [default(b) if value is None else value for b, value in zip(batches, parts[name])]
        return _Rays(*(None if value is None else np.concatenate(value) for value in parts.values()))


class _Emitters:
    """The triangles of emissive materials as lights (Cycles samples emissive meshes as lights): their rows
    in the mesh and materials, corners, edges, unit normals, areas, emitted radiance (x alpha), and the
    cumulative distribution by power (area x luminance of the materials' radiance) the samples pick them
    by. Per material (M,): the radiance it emits (material_radiance, (M, 3)), the area density a point is
    drawn with, luminance / total power (0 where nothing emits), and whether a material program computes
    its emission (programmed, (M,) bool: then the radiance is that program's where a point is drawn, and
    the power is the export's estimate of its mean)."""

    def __init__(self, triangle, material, corners, materials):
        self.triangle, self.material = triangle, material
        self.origin = corners[:, 0]
        self.edge_u, self.edge_v = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        cross = np.cross(self.edge_u.astype(np.float64), self.edge_v.astype(np.float64))
        double_area = np.linalg.norm(cross, axis=1)
        self.normal = (cross / np.maximum(double_area, 1e-30)[:, None]).astype(np.float32)
        self.area = (0.5 * double_area).astype(np.float32)
        self.material_radiance = _Emitters.radiance_of(materials)     # (M, 3)
        luminance = np.maximum(_luminance(self.material_radiance), 0.0)
        self.radiance = self.material_radiance[material]
        power = self.area * luminance[material]
        self.cdf = np.cumsum(power, dtype=np.float64)
        self.cdf /= self.cdf[-1]
        self.area_pdf = (luminance / power.sum()).astype(np.float32)
        self.programmed = np.zeros(materials.count, bool)

    @staticmethod
    def radiance_of(materials):
        """(M, 3) float32 radiance each material emits (its emission x alpha)."""
        return (materials.emission * materials.alpha[:, None]).astype(np.float32)

    @classmethod
    def of(cls, scene):
        """The scene's emitting triangles, or None when none emits (or all have zero area)."""
        materials, mesh = scene.materials, scene.mesh
        emitting = np.flatnonzero(_luminance(cls.radiance_of(materials)) > 0)
        triangles = np.flatnonzero(np.isin(mesh.material_index, emitting))
        corners = mesh.vertices[mesh.triangles[triangles]].astype(np.float32)
        area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
        keep = np.isfinite(area) & (area > 0)
        if not np.any(keep):
            return None
        emitters = cls(triangles[keep], mesh.material_index[triangles[keep]], corners[keep], materials)
        emitters.programmed = (programs.program_channels(scene) & _EMISSION_CHANNELS) != 0
        return emitters


class _Context:
    """Everything tiles share, computed once per render."""

    def __init__(self, scene, settings):
        self.scene = scene
        self.settings = settings
        self.accel = Accelerator(scene.mesh)
        self.probe, self.probe_ids = None, None
        mesh = scene.mesh
        finite = mesh.vertices[np.all(np.isfinite(mesh.vertices), axis=1)]
        points = np.concatenate([finite.astype(np.float64), scene.camera.matrix[None, :3, 3]])
        diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if len(points) > 1 else 1.0
        # Secondary rays start this far off their surface: a fixed share of the scene's size, plus a
        # share of the hit point's magnitude for float32 rounding far from the origin. Both scale with
        # the scene, so the same scene at 1e-3 or 1e3 renders alike.
        self.offset_scene = np.float32(max(diagonal, 1e-30) * 2e-5)
        self.offset_relative = np.float32(4e-6)
        self.curved_triangles = _curved_triangles(mesh, 0.05 * self.offset_scene)
        # an sRGB-encoded world image is decoded once for its mean and its importance sampling
        world_image = linear_world_image(scene.world) if scene.world.has_image else None
        self.ambient = world_average(scene.world, world_image)
        self.materials = scene.materials
        self.programs = programs.tables(scene)
        self.program_channels = programs.program_channels(scene)
        self.surface_table = surface_table(scene.materials)
        self.footprint = _pixel_footprint(scene.camera)
        self.lights = scene.lights
        self.schlick = settings.fresnel == "SCHLICK"
        self.camera_position = scene.camera.matrix[:3, 3].astype(np.float32)
        self.cancel_event = threading.Event()
        # a material program may compute what its constants do not have (the flags must not miss it)
        self.has_emission = bool(np.any(scene.materials.emission > 0)
                                 or np.any(self.program_channels & _EMISSION_CHANNELS))
        self.emitters = _Emitters.of(scene) if self.has_emission else None
        self.has_alpha = bool(np.any(scene.materials.transparent_color > 0)
                              or np.any(self.program_channels & programs.CHANNEL_BIT["transparent_color"]))
        self.env_sampling = settings.env_samples > 0 and bool(np.any(self.ambient > 0))
        self.environment_sampler = EnvironmentSampler(scene.world, world_image) \
            if self.env_sampling and scene.world.has_image else None
        # The fields the shading reads, float32 and contiguous, each gathered per hit into its own
        # contiguous array (one (n, columns) gather left every field a strided view, slow to work on).
        m = scene.materials
        self.material_columns = {name: np.ascontiguousarray(getattr(m, name), np.float32) for name in _MATERIAL_COLUMNS}
        self._lobe_tables(m)
        self._build_probe(mesh, m)

    def _lobe_tables(self, materials):
        """Per material with a rough dielectric layer or metal lobe, on one cos_o grid (K,): lobe_tables
        (M, K, 3) holds the layer's directional albedo with its Fresnel (what it takes from the diffuse base,
        Cycles' Principled layering), E(cos_o) of the GGX lobe with F = 1, and Schlick's edge term E5 (a
        metal's albedo is F0 E + (1 - F0) E5); with the average E_avg (M,) and the layer's average Fresnel
        F_avg x Specular Tint (M, 3), what multiscatter_factor needs to put back the light single scattering
        loses (Cycles' Principled uses multiscatter GGX). Rows of other materials are unused.
        A material whose program computes its roughness gets rows at ROUGHNESS_LEVELS roughnesses after the
        M first (lobe_levels (M,): its first such row, -1 for the others), interpolated per hit
        (_rough_lobes); its layer IOR and tint are the row's (the export's estimates where they vary)."""
        bits = programs.CHANNEL_BIT
        varying = (self.program_channels & bits["roughness"]) != 0
        coated = (materials.coat_weight > 0) | ((self.program_channels & bits["coat_weight"]) != 0)
        lobed = coated | (materials.metal_weight > 0) | ((self.program_channels & bits["metal_weight"]) != 0)
        alpha = materials.roughness.astype(np.float32) ** 2
        rows = np.flatnonzero(lobed & ~varying & (alpha * alpha > SHARP_ALPHA2))
        levels = np.flatnonzero(lobed & varying)
        count = materials.count + ROUGHNESS_LEVELS * len(levels)
        self.lobe_levels = np.full(materials.count, -1, np.int32)
        self.lobe_levels[levels] = materials.count + ROUGHNESS_LEVELS * np.arange(len(levels))
        self.lobe_grid = grid = optics.ggx_dielectric_albedo_grid()
        self.lobe_tables = np.zeros((count, len(grid), 3), np.float32)
        self.lobe_tables[:, :, LOBE_ENERGY] = 1.0
        self.energy_average = np.ones(count, np.float32)
        self.coat_average_fresnel = np.zeros((count, 3), np.float32)
        # one per material (and level), not per ray; the tables are cached by alpha and IOR
        jobs = [(row, row, alpha[row]) for row in rows]
        jobs += [(material, self.lobe_levels[material] + level, np.float32(roughness) ** 2)
                 for material in levels for level, roughness in enumerate(np.linspace(0, 1, ROUGHNESS_LEVELS))]
        for material, row, a in jobs:
            a = max(float(a), 1e-4)
            self.lobe_tables[row, :, LOBE_ENERGY] = optics.ggx_albedo(grid, a)
            self.lobe_tables[row, :, LOBE_EDGE] = optics.ggx_schlick_edge_albedo(grid, a)
            self.energy_average[row] = optics.ggx_average_albedo(a)
            if coated[material]:
                self.lobe_tables[row, :, LOBE_LAYER] = optics.ggx_dielectric_albedo(
                    grid, a, materials.coat_ior[material], self.schlick)
                fresnel = optics.fresnel_dielectric_average(float(materials.coat_ior[material]), self.schlick)
                self.coat_average_fresnel[row] = np.clip(fresnel * materials.specular_color[material], 0.0, 1.0)
        self.rough_lobes = bool(len(rows) or len(levels))

    def _build_probe(self, mesh, materials):
        """An Embree scene of the opaque triangles that come within a few ray offsets of a glass triangle,
        for _prefer_opaque: a second, small BVH, as Embree cannot leave one face out of a query."""
        if not mesh.triangle_count:
            return
        self.transmissive = (materials.transmission_weight > 0) | (
            (self.program_channels & programs.CHANNEL_BIT["transmission_weight"]) != 0)
        transmissive = self.transmissive[mesh.material_index]
        if not transmissive.any() or transmissive.all():
            return
        glass, opaque = np.flatnonzero(transmissive), np.flatnonzero(~transmissive)
        glass_union = _vertex_bounds(mesh, glass)
        margin = np.float32(4 * (self.offset_scene + self.offset_relative * float(np.abs(glass_union).max())))
        # Only triangles near the other side's common bounds need their own bounds (per-vertex outcodes cut
        # the rest): a million-triangle glass on a small floor keeps the few glass triangles at the floor.
        opaque = opaque[_not_outside(mesh, opaque, glass_union[0] - margin, glass_union[1] + margin)]
        self.probe_ids = np.zeros(0, np.int32)
        if len(opaque):
            opaque_low, opaque_high = _triangle_bounds(mesh, opaque)
            glass = glass[_not_outside(mesh, glass, opaque_low.min(axis=0) - margin, opaque_high.max(axis=0) + margin)]
            glass_low, glass_high = _triangle_bounds(mesh, glass)
            near = _boxes_touching((opaque_low, opaque_high), (glass_low - margin, glass_high + margin))
            self.probe_ids = opaque[near].astype(np.int32)
        if len(self.probe_ids):
            self.probe = Accelerator(_TriangleSet(mesh.vertices, mesh.triangles[self.probe_ids]))

    def check_cancel(self):
        if self.cancel_event.is_set():
            raise RenderCancelled()


def _vertex_bounds(mesh, rows):
    """(2, 3) float32: the common bounds (low, high) of triangles `rows` of mesh, from the vertices they use."""
    used = np.zeros(len(mesh.vertices), bool)
    used[mesh.triangles[rows].ravel()] = True
    points = mesh.vertices[used]
    return np.stack([points.min(axis=0), points.max(axis=0)])


def _not_outside(mesh, rows, low, high):
    """(len(rows),) bool: triangles `rows` not wholly on the far side of one face of the box (low, high),
    by Cohen-Sutherland outcodes of the vertices (a triangle whose three corners share an outside bit
    cannot touch the box; the others might)."""
    vertices = mesh.vertices
    code = np.zeros(len(vertices), np.uint8)
    for axis in range(3):
        code |= (vertices[:, axis] < low[axis]).astype(np.uint8) << np.uint8(2 * axis)
        code |= (vertices[:, axis] > high[axis]).astype(np.uint8) << np.uint8(2 * axis + 1)
    corners = mesh.triangles[rows]
    return (np.take(code, corners[:, 0]) & np.take(code, corners[:, 1]) & np.take(code, corners[:, 2])) == 0


def _triangle_bounds(mesh, rows, chunk=1 << 18):
    """Axis-aligned bounds (low (n, 3), high (n, 3)) of triangles `rows` of mesh."""
    low, high = np.empty((len(rows), 3), np.float32), np.empty((len(rows), 3), np.float32)
    for start in range(0, len(rows), chunk):
        corners = mesh.vertices[mesh.triangles[rows[start:start + chunk]]]
        low[start:start + chunk], high[start:start + chunk] = corners.min(axis=1), corners.max(axis=1)
    return low, high


def _boxes_touching(boxes, targets, max_big=256):
    """(n,) bool: which of boxes (low, high) (n, 3) overlap at least one of targets (low, high) (m, 3).

    Conservative and vectorised. Each side is first cut down to what overlaps the other's common bounds
    (a million-triangle glass standing on a two-triangle floor leaves only the glass triangles near the
    floor: the grid of the full sets took 1.4 s and 270 MB there); then targets and boxes no wider than
    two cells of a grid sized by the targets are matched through the cells they cover (8 per box at
    most), wider ones against every box (up to max_big of them) or, beyond that and for wide boxes,
    against the targets' common bounds.
    """
    low, high = boxes
    target_low, target_high = targets
    near = np.zeros(len(low), bool)
    if not len(low) or not len(target_low):
        return near
    candidates = np.flatnonzero(np.all((low <= target_high.max(axis=0)) & (high >= target_low.min(axis=0)), axis=1))
    if not len(candidates):
        return near
    candidate_low, candidate_high = low[candidates].min(axis=0), high[candidates].max(axis=0)
    kept = np.flatnonzero(np.all((target_low <= candidate_high) & (target_high >= candidate_low), axis=1))
    if len(kept):
        near[candidates] = _boxes_touching_grid((low[candidates], high[candidates]),
                                                (target_low[kept], target_high[kept]), max_big)
    return near


def _boxes_touching_grid(boxes, targets, max_big):
    """_boxes_touching after the cut: the grid match."""
    low, high = boxes
    target_low, target_high = targets
    union_low, union_high = target_low.min(axis=0), target_high.max(axis=0)
    in_union = np.all((low <= union_high) & (high >= union_low), axis=1)
    size = float(np.median((target_high - target_low).max(axis=1)))
    cell = max(2.0 * size, float((union_high - union_low).max()) / 2 ** 20, 1e-30)

    def cells(lo, hi):
        first = np.floor((lo - union_low) / cell).astype(np.int64)
        last = np.floor((hi - union_low) / cell).astype(np.int64)
        return first, last, np.all(last - first <= 1, axis=1)

    def keys(first, last):
        """The up to 8 cells (as int64 keys) of boxes spanning at most 2 cells per axis: (8, n)."""
        ends = (first, last)
        out = []
        for corner in range(8):
            ix, iy, iz = (np.clip(ends[(corner >> axis) & 1][:, axis], -1, (1 << 21) - 2) + 1 for axis in range(3))
            out.append(ix | (iy << 21) | (iz << 42))
        return np.stack(out)

    t_first, t_last, t_small = cells(target_low, target_high)
    near = np.zeros(len(low), bool)
    big_targets = np.flatnonzero(~t_small)
    if len(big_targets) > max_big:
        return in_union
    for target in big_targets:
        near |= np.all((low <= target_high[target]) & (high >= target_low[target]), axis=1)
    b_first, b_last, b_small = cells(low, high)
    target_keys = np.unique(keys(t_first[t_small], t_last[t_small]))
    small = np.flatnonzero(b_small & in_union)
    near[small] |= np.isin(keys(b_first[small], b_last[small]), target_keys).any(axis=0)
    near[~b_small & in_union] = True
    return near


class _TriangleSet:
    """The part of a Mesh an Accelerator reads."""

    def __init__(self, vertices, triangles):
        self.vertices, self.triangles = vertices, triangles


def _prefer_opaque(ctx, rays, triangle, t, u, v, raw_normal):
    """Where a ray hits glass with an opaque surface coincident with it (a glass standing on a table), the
    opaque surface is the hit (in place, on intersect's results).

    Embree picks either of two coincident faces; a ray inside the glass that got the glass's bottom face
    would refract out past the table (or reflect) and see what lies under it. Cycles shows the table
    there: its ray leaves the glass onto the table at t ~ 0. So glass hits are probed in the opaque
    triangles near glass (_Context.probe) over a few ray offsets around the hit, never behind the origin.
    """
    rows = np.flatnonzero(triangle >= 0)
    rows = rows[ctx.transmissive[np.take(ctx.scene.mesh.material_index, np.take(triangle, rows))]]
    if not len(rows):
        return
    direction, origin = np.take(rays.direction, rows, axis=0), np.take(rays.origin, rows, axis=0)
    distance = t[rows]
    point = origin + scale_rows(direction, distance)
    offset = ctx.offset_scene + ctx.offset_relative * _max3(np.abs(point))
    cos = np.abs(optics.dot(direction, optics.normalize(np.take(raw_normal, rows, axis=0))))
    reach = 2 * offset / np.maximum(cos, np.float32(0.05))
    first = np.maximum(distance - reach, 0)
    start = origin + scale_rows(direction, first)
    found, found_t, found_u, found_v, found_normal = ctx.probe.intersect(start, direction,
                                                                         (distance + reach - first).astype(np.float32))
    hit = np.flatnonzero(found >= 0)
    rows = rows[hit]
    triangle[rows] = ctx.probe_ids[found[hit]]
    t[rows] = first[hit] + found_t[hit]
    u[rows], v[rows], raw_normal[rows] = found_u[hit], found_v[hit], found_normal[hit]


def _curved_triangles(mesh, tolerance, chunk=1 << 18):
    """(T,) bool: triangles whose smooth surface may lie more than `tolerance` off the facet.

    With b = max over corners i != j of |(V_j - V_i).N_i|, the patch of _Hits.smooth_offset is at most
    2 b off the facet (the tangent-plane envelope bounds it by 2 b, the quadratic term by b / 6), so
    where 2 b <= tolerance the offset cannot matter: flat faces (b = 0) and the facets of dense meshes,
    whose shadow rays then skip the patch entirely. Non-finite bounds count as curved.
    """
    curved = np.empty(len(mesh.triangles), bool)
    for start in range(0, len(mesh.triangles), chunk):
        corners = mesh.vertices[mesh.triangles[start:start + chunk]]
        normals = mesh.normals[start:start + chunk]
        bound = np.zeros(len(corners), np.float32)
        # dropped triangles (non-finite corners) give NaN bounds here, by design: no warning for them
        with np.errstate(invalid="ignore", over="ignore"):
            for i in range(3):
                for j in range(3):
                    if i != j:
                        bound = np.maximum(bound, np.abs(optics.dot(corners[:, j] - corners[:, i], normals[:, i])))
        curved[start:start + chunk] = ~(2 * bound <= tolerance)
    return curved


class _Film:
    """The light reaching a batch of camera samples: color (n, 3) float64.

    Contributions (sample index, rgb) are collected while a bounce is shaded and summed into color in one
    pass per channel (flush), repeated samples adding up; one np.bincount over the whole film per
    contribution would cost more than the contributions themselves on the deep, small bounces.
    """

    def __init__(self, count):
        self.color = np.zeros((count, 3), np.float64)
        self._samples, self._values = [], []

    def add(self, sample, values):
        if len(sample):
            self._samples.append(sample)
            self._values.append(values)

    def flush(self):
        if not self._samples:
            return
        sample = np.concatenate(self._samples)
        values = np.concatenate(self._values)
        self._samples, self._values = [], []
        for channel in range(3):
            self.color[:, channel] += np.bincount(sample, weights=values[:, channel], minlength=len(self.color))


def _dielectric_fresnel(ctx, cos_theta, eta):
    if ctx.schlick:
        return optics.fresnel_dielectric_schlick(cos_theta, eta)
    return optics.fresnel_dielectric(cos_theta, eta)


def _ggx_distribution(cos_n_h, a2):
    """GGX (Trowbridge-Reitz) D(h) at cos(n, h) (n,), a2 = alpha^2."""
    denominator = cos_n_h * cos_n_h * (a2 - 1.0) + 1.0
    return a2 / (np.pi * denominator * denominator)


def _drawn_pdf(cos_n_h, cos_o_h, a2):
    """Solid-angle pdf of a glossy ray's direction, drawn by D(h) cos(n, h) (_sample_ggx_normal) and
    reflected: D cos(n, h) / (4 |wo.h|)."""
    return _ggx_distribution(cos_n_h, a2) * cos_n_h / (4.0 * cos_o_h)


def _ggx(cos_n_h, cos_n_i, cos_n_o, alpha):
    """GGX (Trowbridge-Reitz) D * G2 / (4 cos_i cos_o) with the height-correlated Smith G2 (Cycles'); all (n,)."""
    a2 = alpha * alpha
    shadowing = optics.ggx_masking_shadowing(cos_n_i, cos_n_o, a2)
    return _ggx_distribution(cos_n_h, a2) * shadowing / (4.0 * cos_n_i * cos_n_o)


def _lift_above(direction, normal, minimum=0.01):
    """Bend unit directions (n, 3) that lie below or on the plane of normal back above it."""
    below = optics.dot(direction, normal)
    bad = below < minimum
    if np.any(bad):
        fixed = direction[bad] + (minimum - below[bad])[:, None] * normal[bad]
        direction = direction.copy()
        direction[bad] = optics.normalize(fixed)
    return direction


# -- material programs (tracer.programs): the numpy integrator's only calls into them --------------------

_EMISSION_CHANNELS = programs.CHANNEL_BIT["emission"] | programs.CHANNEL_BIT["alpha"]


def _pixel_footprint(camera):
    """(base, spread): a pixel's world-space size at a point is about base + spread x its distance from the
    camera (the fitted sensor over the larger image side; orthographic cameras: base alone). Material
    programs take it as the step of Bump's finite differences, where Cycles takes the ray differentials."""
    pixels = float(max(camera.width, camera.height))
    if camera.projection == PERSPECTIVE:
        return np.float32(0.0), np.float32(camera.sensor_width / camera.lens / pixels)
    return np.float32(camera.ortho_scale / pixels), np.float32(0.0)


def _run_programs(ctx, hits, f):
    """Run the material programs of the hits whose material has one: the channels they compute overwrite
    the per-hit fields f ({name: (n,) or (n, 3)} gathered from the Materials rows), and a normal they
    compute (Normal Map, Bump) becomes the hits' shading normal (smooth_normal as it is, as Cycles' diffuse
    closures take it; shading bent so that the mirror direction stays above the surface, Cycles'
    ensure_valid_specular_reflection)."""
    rows = np.flatnonzero(ctx.program_channels[hits.material] != 0)
    if not len(rows):
        return
    material = _gather(hits.material, rows)
    position = _gather(hits.position, rows)
    to_camera = position - ctx.camera_position
    footprint = ctx.footprint[0] + ctx.footprint[1] * np.sqrt(optics.dot(to_camera, to_camera))
    surface = np.take(ctx.surface_table, material, axis=0)
    geometric, wo = _gather(hits.geometric, rows), _gather(hits.wo, rows)
    programs.evaluate(ctx.programs, material, _gather(hits.triangle, rows), _gather(hits.weights, rows), position,
                      _gather(hits.smooth_normal, rows), geometric, wo, _gather(hits.front, rows),
                      footprint.astype(np.float32), surface)
    written = int(np.bitwise_or.reduce(ctx.program_channels[np.unique(material)]))
    for name, values in f.items():
        if written & programs.CHANNEL_BIT[name]:
            column = COLUMN[name]
            values[rows] = surface[:, column] if values.ndim == 1 else surface[:, column:column + values.shape[1]]
    if written & programs.CHANNEL_BIT["normal"]:
        normal = surface[:, COLUMN["normal"]:COLUMN["normal"] + 3]
        mapped = np.flatnonzero(np.any(normal != 0, axis=1))
        if len(mapped):
            at, normal = _gather(rows, mapped), _gather(normal, mapped)
            if hits.smooth_normal is hits.shading:
                hits.smooth_normal = hits.shading.copy()
            hits.smooth_normal[at] = normal
            hits.shading[at] = _valid_reflection_normal(_gather(geometric, mapped), _gather(wo, mapped), normal)
            hits.cos_o[at] = np.clip(optics.dot(_gather(hits.wo, at), _gather(hits.shading, at)), 0.0, 1.0)


def _valid_reflection_normal(geometric, wo, normal):
    """Cycles' ensure_valid_specular_reflection: unit normals (n, 3) raised towards the geometric normal just
    enough that the mirror direction of wo lies above the surface (at least min(0.9 cos, 0.01) above it)."""
    cos_i = optics.dot(wo, normal)
    reflected = 2.0 * cos_i[:, None] * normal - wo
    cos_g = optics.dot(wo, geometric)
    threshold = np.minimum(0.9 * cos_g, 0.01)
    bad = np.flatnonzero(optics.dot(geometric, reflected) < threshold)
    if not len(bad):
        return normal
    n, ng, i, t, iz = normal[bad], geometric[bad], wo[bad], threshold[bad], cos_g[bad]
    x = n - optics.dot(n, ng)[:, None] * ng
    length = np.sqrt(optics.dot(x, x))
    x = np.where(length[:, None] > 0, x / np.maximum(length, 1e-30)[:, None], n)
    ix = optics.dot(i, x)
    a = ix * ix + iz * iz
    b = 2.0 * (a + iz * t)
    c = (t + iz) ** 2
    root = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
    nz2 = np.where(ix < 0, 0.25 * (b + root), 0.25 * (b - root)) / np.maximum(a, 1e-30)
    fixed = normal.copy()
    fixed[bad] = (np.sqrt(np.maximum(1.0 - nz2, 0.0))[:, None] * x + np.sqrt(np.maximum(nz2, 0.0))[:, None] * ng)
    return fixed.astype(np.float32)


def _program_surface(ctx, triangle, weights, wo, channels):
    """Surface rows (m, SURFACE_WIDTH) at points of triangles (m,) with barycentric weights (m, 3), seen from
    unit directions wo (m, 3) (an emitter's drawn points, a shadow ray's occluders): their materials'
    constants, with the given channels of material programs computed there."""
    mesh = ctx.scene.mesh
    material = np.take(mesh.material_index, triangle)
    surface = np.take(ctx.surface_table, material, axis=0)
    corners = np.take(mesh.vertices, np.take(mesh.triangles, triangle, axis=0), axis=0)
    position = np.einsum("nc,ncd->nd", weights, corners).astype(np.float32)
    geometric = optics.normalize(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
    front = optics.dot(wo, geometric) > 0
    side = np.where(front, np.float32(1), np.float32(-1))
    geometric = scale_rows(geometric, side)
    normal = scale_rows(optics.normalize(np.nan_to_num(_interpolate(mesh.normals, triangle, weights))), side)
    programs.evaluate(ctx.programs, material, triangle, weights, position, normal, geometric, wo, front,
                      np.zeros(len(triangle), np.float32), surface, channels)
    return surface


def _emitted(ctx, triangle, weights, wo):
    """(m, 3) radiance emitted (emission x alpha) at points of triangles with material programs."""
    surface = _program_surface(ctx, triangle, weights, wo, _EMISSION_CHANNELS)
    emission = COLUMN["emission"]
    return surface[:, emission:emission + 3] * surface[:, COLUMN["alpha"], None]


def _interpolate(corner_values, triangle, weights):
    """Per-corner attributes (T, 3, k) blended at hits on `triangle` (n,) with barycentric weights (n, 3)."""
    corners = np.take(corner_values, triangle, axis=0)
    out = np.empty((len(triangle), corners.shape[2]), np.float32)
    for d in range(corners.shape[2]):
        out[:, d] = weights[:, 0] * corners[:, 0, d] + weights[:, 1] * corners[:, 1, d] + weights[:, 2] * corners[:, 2, d]
    return out


def _shadowed(light, visible):
    """light (n, 3) times what gets through, visible (n, 1) or (n, 3) (see _transmittance)."""
    return scale_rows(light, visible[:, 0]) if visible.shape[1] == 1 else light * visible


def _times3(values, rgb):
    """values (n, 3) times one colour (3,): per column, faster than numpy 1.26's broadcast."""
    out = np.empty(values.shape, np.result_type(values, rgb))
    for d in range(3):
        np.multiply(values[:, d], rgb[d], out=out[:, d])
    return out


def _max3(values):
    """Row-wise maximum of an (n, 3) array; much faster than values.max(axis=1) for three columns."""
    return np.maximum(np.maximum(values[:, 0], values[:, 1]), values[:, 2])


def _sample_ggx_normal(normal, alpha, samples):
    """Microfacet normals (n, 3) drawn with density D(h) cos(theta_h) around unit normals (n, 3)."""
    tan2 = alpha * alpha * samples[:, 0] / np.maximum(1.0 - samples[:, 0], 1e-7)
    cos_theta = 1.0 / np.sqrt(1.0 + tan2)
    sin_theta = np.sqrt(np.maximum(1.0 - cos_theta * cos_theta, 0.0))
    phi = 2.0 * np.pi * samples[:, 1]
    return _to_world(normal, sin_theta * np.cos(phi), sin_theta * np.sin(phi), cos_theta)


def _cosine_directions(normal, samples, repeat=1):
    """Cosine-distributed unit directions (n * repeat, 3) about unit normals (n, 3); `repeat`
    consecutive samples (n * repeat, 2) per normal."""
    u, v = samples[:, 0], samples[:, 1]
    local = np.empty((len(u), 3), np.float32)
    radius = np.sqrt(u)
    phi = np.multiply(v, np.float32(2.0 * np.pi), dtype=np.float32)
    np.multiply(radius, np.cos(phi), out=local[:, 0])
    np.multiply(radius, np.sin(phi, out=phi), out=local[:, 1])
    np.sqrt(np.maximum(np.subtract(np.float32(1), u, out=radius), 0.0, out=radius), out=local[:, 2])
    return _local_to_world(normal, local, repeat)


def _to_world(normal, x, y, z, repeat=1):
    """Directions (n * repeat, 3) float32 with coordinates x, y, z (n * repeat,) in the frame of unit
    normals (n, 3) (lights.orthonormal_basis's tangent, bitangent, normal), `repeat` per normal."""
    local = np.empty((len(normal) * repeat, 3), np.float32)
    local[:, 0], local[:, 1], local[:, 2] = x, y, z
    return _local_to_world(normal, local, repeat)


def _local_to_world(normal, local, repeat=1):
    """_to_world of local coordinates (n * repeat, 3) float32: one batched (repeat, 3) x (3, 3) product per
    normal (numpy's matmul over a stack of small matrices: twice as fast as per-column arithmetic)."""
    nx, ny, nz = (normal[:, d].astype(np.float32) for d in range(3))
    sign = np.where(nz >= 0, np.float32(1), np.float32(-1))
    a = np.float32(-1) / (sign + nz)
    b = nx * ny * a
    frame = np.empty((len(normal), 3, 3), np.float32)      # rows: tangent, bitangent, normal
    frame[:, 0, 0], frame[:, 0, 1], frame[:, 0, 2] = 1 + sign * nx * nx * a, sign * b, -sign * nx
    frame[:, 1, 0], frame[:, 1, 1], frame[:, 1, 2] = b, sign + ny * ny * a, -ny
    frame[:, 2, 0], frame[:, 2, 1], frame[:, 2, 2] = nx, ny, nz
    return np.matmul(local.reshape(len(normal), repeat, 3), frame).reshape(-1, 3)


def _gather(values, index):
    """values[index] for an integer index array (np.take: rows of (n, 3) arrays gather at 1.5 ns each,
    numpy 1.26's fancy indexing takes 8-9 ns); boolean masks keep ordinary indexing."""
    if index.dtype == np.bool_:
        return values[index]
    return np.take(values, index, axis=0)


class _Hits:
    """Shading state of a batch of hits, structure of arrays (all rows of the batch)."""

    def __init__(self, ctx, rays, triangle, t, u, v, raw_normal):
        mesh = ctx.scene.mesh
        self.rays = rays
        self.position = rays.origin + scale_rows(rays.direction, t)
        self.wo = -rays.direction
        # Face the geometric normal towards the incoming ray; its side says entering or leaving.
        geometric = optics.normalize(raw_normal)
        self.front = optics.dot(rays.direction, geometric) < 0
        side = np.where(self.front, np.float32(1), np.float32(-1))
        self.geometric = scale_rows(geometric, side)
        # Smooth shading: corner normals blended with Embree's barycentrics (coordinate by coordinate).
        self.weights = np.stack([1.0 - u - v, u, v], axis=1)
        shading = _interpolate(mesh.normals, triangle, self.weights)
        shading = scale_rows(optics.normalize(np.nan_to_num(shading, copy=False)), side)
        cos_o = optics.dot(self.wo, shading)
        # Diffuse light, world light and shadow offsets take the interpolated normal as it is, as Cycles'
        # diffuse closures do, also where it turns away from the viewer (silhouettes of smooth low-poly
        # meshes); only a missing one is replaced.
        self.smooth_normal = shading
        # A shading normal turned away from the viewer (or missing) would send specular rays into the surface.
        unusable = np.flatnonzero(cos_o <= 1e-6)
        if len(unusable):
            self.smooth_normal = shading.copy()
            missing = unusable[optics.dot(_gather(shading, unusable), _gather(shading, unusable)) == 0]
            self.smooth_normal[missing] = _gather(self.geometric, missing)
            shading[unusable] = _gather(self.geometric, unusable)
            cos_o[unusable] = optics.dot(_gather(self.wo, unusable), _gather(self.geometric, unusable))
        self.shading = shading
        self.cos_o = np.clip(cos_o, 0.0, 1.0)
        self.triangle = triangle
        self.material = mesh.material_index[triangle]
        self.offset = ctx.offset_scene + ctx.offset_relative * _max3(np.abs(self.position))
        self.lifted = self.position + scale_rows(self.geometric, self.offset)
        self._below = None
        self._smooth_offset = None
        self._curved = None
        self._mesh = mesh
        self._curved_triangles = ctx.curved_triangles

    @property
    def smooth_offset(self):
        """(n, 3): from the hit point to the smooth surface the corner normals describe (zero on hits
        whose triangle is not curved, see _curved_triangles).

        A flat facet of a smooth-shaded mesh lies inside the surface it stands for, so shadow rays just
        above the shading horizon would hit the facet itself (the shadow terminator). The height of a
        quadratic patch with the corners' normals is sum over edges w_i w_j (V_j - V_i).(N_j - N_i) / 2
        (exact for a circle's chord to second order); as in Cycles it is kept no lower than half of that
        and no higher than the corners' tangent planes allow, along the interpolated normal.
        """
        if self._smooth_offset is None:
            self._smooth_offset = np.zeros((len(self.triangle), 3), np.float32)
            rows = np.flatnonzero(self.curved)
            if len(rows):
                self._smooth_offset[rows] = self._patch_offset(rows)
        return self._smooth_offset

    def _patch_offset(self, rows):
        """smooth_offset of hits `rows`."""
        triangle = _gather(self.triangle, rows)
        corners = self._mesh.vertices[self._mesh.triangles[triangle]]
        side = np.where(_gather(self.front, rows), np.float32(1), np.float32(-1))[:, None, None]
        normals = self._mesh.normals[triangle] * side
        w = _gather(self.weights, rows)
        position = _gather(self.position, rows)
        height = np.zeros(len(w), np.float32)
        for i, j in ((0, 1), (1, 2), (2, 0)):
            height += w[:, i] * w[:, j] * 0.5 * optics.dot(corners[:, j] - corners[:, i], normals[:, j] - normals[:, i])
        # the tangent plane of each corner bounds how far above the facet the surface can be
        envelope = np.full(len(w), np.inf, np.float32)
        for i in range(3):
            others = [j for j in range(3) if j != i]
            reach = np.maximum(np.maximum(optics.dot(corners[:, others[0]] - corners[:, i], normals[:, i]),
                                          optics.dot(corners[:, others[1]] - corners[:, i], normals[:, i])), 0)
            envelope = np.minimum(envelope, np.maximum(optics.dot(corners[:, i] - position, normals[:, i])
                                                       + reach, 0))
        height = np.maximum(envelope, 0.5 * height)
        normal = np.einsum("nc,ncd->nd", w, normals)
        consistent = (optics.dot(normal, _gather(self.geometric, rows)) > 0) & np.isfinite(height)
        return normal * np.where(consistent, height, 0)[:, None]

    def shadow_origins(self, rows, directions, cutoff=0.1):
        """Origins of shadow / world rays from hits `rows` towards unit directions (m, 3).

        Near the terminator (the facet or the shading normal barely facing the light) the origin moves
        onto the smooth surface, fully once both cosines are below the cutoff (Cycles' shadow terminator
        geometry offset, 0.1 by default); elsewhere it is the usual lifted point.
        """
        origins = np.take(self.lifted, rows, axis=0)
        # flat faces, and facets of dense meshes whose smooth surface is within the offset anyway, have
        # nothing to offset: most rays stop here
        curved = np.flatnonzero(_gather(self.curved, rows))
        if not len(curved):
            return origins
        at, toward = _gather(rows, curved), _gather(directions, curved)
        cos_geometric = optics.dot(_gather(self.geometric, at), toward)
        cos_shading = optics.dot(_gather(self.smooth_normal, at), toward)
        amount = np.where(cos_shading < cutoff, np.clip(2.0 - (cos_geometric + cos_shading) / cutoff, 0, 1),
                          np.clip(1.0 - cos_geometric / cutoff, 0, 1)).astype(np.float32)
        near = np.flatnonzero(amount > 0)
        if len(near):
            moved = _gather(curved, near)
            origins[moved] += _gather(self.smooth_offset, _gather(at, near)) * amount[near, None]
        return origins

    @property
    def curved(self):
        """(n,) bool: hits on triangles whose smooth surface may lie off the facet (see _curved_triangles)."""
        if self._curved is None:
            self._curved = self._curved_triangles[self.triangle]
        return self._curved

    @property
    def below(self):
        """Hit points pushed through the surface, for rays that continue on the far side."""
        if self._below is None:
            self._below = self.position - scale_rows(self.geometric, self.offset)
        return self._below


def _shade(ctx, rays, triangle, t, u, v, raw_normal, color, counts, budget):
    """Shade a batch of hits; add their light to color (n_samples, 3) and return the rays they spawn.

    Returns (spawned rays or None, the _Hits, alpha (n,): the coverage each hit gives its camera sample).
    """
    settings = ctx.settings
    hits = _Hits(ctx, rays, triangle, t, u, v, raw_normal)
    n = len(rays)
    throughput = rays.throughput
    cos_o, front = hits.cos_o, hits.front

    material = hits.material
    f = {name: np.take(column, material, axis=0) for name, column in ctx.material_columns.items()}
    if programs.has_programs(ctx.programs):
        _run_programs(ctx, hits, f)
    diffuse, specular_tint, metal, mirror = f["diffuse_color"], f["specular_color"], f["metal_color"], f["mirror_color"]
    tint, ior, emission = f["transmission_color"], f["ior"], f["emission"]
    roughness, metal_weight, coat_weight, coat_ior = f["roughness"], f["metal_weight"], f["coat_weight"], f["coat_ior"]
    transmission, alpha = f["transmission_weight"], f["alpha"]
    transparent, glass_reflection = f["transparent_color"], f["glass_reflection"]

    # Reflectance of every specular lobe together: they all share the one mirror direction.
    reflectance = mirror.copy()
    glossy_alpha = roughness * roughness
    rough = glossy_alpha * glossy_alpha > SHARP_ALPHA2
    layer_albedo, coat_boost, metal_boost, metal_albedo = _rough_lobes(ctx, rough, coat_weight, metal_weight,
                                                                       metal, material, cos_o, roughness)
    if coat_boost is not None:
        f["coat_boost"], f["metal_boost"] = coat_boost, metal_boost
    coat = np.zeros(n, np.float32)
    coated = np.flatnonzero(coat_weight > 0)
    if len(coated):
        coat[coated] = _gather(coat_weight, coated) * _dielectric_fresnel(ctx, _gather(cos_o, coated),
                                                                          _gather(coat_ior, coated))
        if layer_albedo is not None:
            # A rough layer reflects its lobe's albedo, less than F(cos_o) at grazing angles; the diffuse
            # base below gets the rest (Cycles' Principled layering).
            rough_coated = coated[_gather(rough, coated)]
            coat[rough_coated] = _gather(coat_weight, rough_coated) * _gather(layer_albedo, rough_coated)
        coat_reflectance = coat[coated, None] * _gather(specular_tint, coated)
        if coat_boost is not None:
            coat_reflectance *= _gather(coat_boost, coated)
        reflectance[coated] += coat_reflectance
    # what the dielectric layer takes from the base: its albedo, multiple scattering included
    layer = coat if coat_boost is None else coat * _max3(coat_boost)
    metallic = np.flatnonzero(metal_weight > 0)
    if len(metallic):
        # sharp: Schlick's F(cos_o); rough: the lobe's albedo (as the layer's), multiple scattering included
        metal_fresnel = optics.fresnel_schlick(_gather(cos_o, metallic), _gather(metal, metallic))
        if metal_albedo is not None:
            metal_fresnel = np.where(rough[metallic, None],
                                     _gather(metal_albedo, metallic) * _gather(metal_boost, metallic),
                                     metal_fresnel)
        reflectance[metallic] += metal_fresnel * metal_weight[metallic, None]
    glass = np.flatnonzero(transmission > 0)
    if len(glass):
        # Entering or leaving is the side of the face the ray arrives on; eta inverts on the way out.
        eta = np.where(front[glass, None], _gather(ior, glass), 1.0 / _gather(ior, glass))
        glass_fresnel = np.empty((len(glass), 3), np.float32)
        glass_fresnel[:] = _dielectric_fresnel(ctx, _gather(cos_o, glass), eta[:, 0])[:, None]
        dispersive = np.flatnonzero((eta[:, 1] != eta[:, 0]) | (eta[:, 2] != eta[:, 0]))
        for channel in (1, 2) if len(dispersive) else ():
            glass_fresnel[dispersive, channel] = _dielectric_fresnel(ctx, cos_o[_gather(glass, dispersive)],
                                                                     eta[dispersive, channel])
        glass_tint = transmission[glass, None] * _gather(tint, glass)
        # The Refraction BSDF has no reflection lobe and refracts everything (glass_reflection 0).
        glass_fresnel *= glass_reflection[glass, None]
        reflectance[glass] += glass_tint * glass_fresnel
    # alpha < 1 lets the rest through; every lobe keeps only alpha of the light.
    reflectance = scale_rows(reflectance, alpha)
    # The dielectric layer reflects what the diffuse base then does not get.
    diffuse = scale_rows(diffuse, alpha * np.maximum(1.0 - layer, 0.0))

    if not ctx.env_sampling:
        color.add(rays.pixel, diffuse * ctx.ambient * throughput)
    if ctx.has_emission:
        seen = alpha[:, None] * emission * rays.direct
        if rays.sampled is not None and ctx.emitters is not None:
            seen = scale_rows(seen, _emission_weight(ctx, hits, budget))
        color.add(rays.pixel, seen)

    _direct_light(ctx, hits, diffuse, reflectance, rough & (_max3(reflectance) > 0), glossy_alpha, f, color,
                  counts, budget)
    if ctx.emitters is not None:
        _emitter_light(ctx, hits, diffuse, rough & (_max3(reflectance) > 0), glossy_alpha, f, color, counts,
                       budget)
    if ctx.env_sampling:
        _world_light(ctx, hits, diffuse, color, counts, budget)

    # Secondary rays.
    spawned = []
    minimum = settings.min_contribution
    deeper = rays.depth < settings.max_depth
    reflect_throughput = throughput * reflectance
    reflecting = deeper & (_max3(reflect_throughput) >= minimum)
    glossy = reflecting & rough if settings.glossy_samples else np.zeros(n, bool)
    keep = np.flatnonzero(reflecting & ~glossy)
    if len(keep):
        direction_r = _lift_above(optics.reflect(_gather(hits.wo, keep), _gather(hits.shading, keep)),
                                  _gather(hits.geometric, keep))
        spawned.append(_spawn(rays, keep, _gather(hits.lifted, keep), direction_r, _gather(reflect_throughput, keep),
                              _gather(rays.depth, keep) + 1,
                              rays.children(keep, sampling.BRANCH_REFLECT)))
    if np.any(glossy):
        # the layer's part apart: its Fresnel is taken per microfacet normal, the other lobes' at cos_o
        coat_color = throughput * (alpha * coat_weight)[:, None] * specular_tint
        metal_part = metal_color = None
        if coat_boost is not None:
            coat_color *= coat_boost
            # a rough metal's part likewise: its albedo replaced by Schlick's F(wo.h) per ray
            metal_color = throughput * (alpha * metal_weight)[:, None] * metal_boost
            metal_part = np.where(rough[:, None], metal_color * metal_albedo, 0.0)
        spawned.append(_glossy_rays(ctx, hits, np.flatnonzero(glossy), reflect_throughput, glossy_alpha,
                                    budget, coat_color * (coat / np.maximum(coat_weight, 1e-30))[:, None],
                                    coat_color, coat_ior, metal_part, metal_color, metal,
                                    diffuse=diffuse, reflectance=reflectance))
    if len(glass):
        refract_weight = _gather(throughput, glass) * (alpha[glass, None] * glass_tint) * (1.0 - glass_fresnel)
        candidates = _gather(deeper, glass) & (_max3(refract_weight) >= minimum)
        dispersive_row = np.zeros(len(glass), bool)
        dispersive_row[dispersive] = True
        # Where the IOR differs per channel, each channel refracts on its own ray.
        groups = [(np.flatnonzero(candidates & ~dispersive_row), None)]
        if len(dispersive):
            groups += [(np.flatnonzero(candidates & dispersive_row), channel) for channel in range(3)]
        for local, channel in groups:
            if not len(local):
                continue
            weight = _gather(refract_weight, local)
            if channel is not None:
                single = np.zeros_like(weight)
                single[:, channel] = weight[:, channel]
                weight = single
            index = _gather(glass, local)
            normal = _gather(hits.shading, index)
            rough_glass = _gather(rough, index) & (settings.glossy_samples > 0)
            if np.any(rough_glass):
                # Rough glass: refract about a microfacet normal drawn from the GGX lobe.
                local_rough = np.flatnonzero(rough_glass)
                normal = normal.copy()
                at = _gather(index, local_rough)
                keys = _gather(rays.key, at)
                uv = np.stack([sampling.uniform(keys, sampling.REFRACT, 0, d) for d in (0, 1)], axis=1)
                normal[local_rough] = _sample_ggx_normal(_gather(normal, local_rough), _gather(glossy_alpha, at), uv)
                flipped = optics.dot(_gather(hits.wo, index), normal) <= 0
                normal[flipped] = hits.shading[_gather(index, flipped)]
            direction_t, _, total_internal = optics.refract(_gather(hits.wo, index), normal, eta[local, channel or 0])
            ok = np.flatnonzero(~total_internal & (_max3(weight) >= minimum))
            index, weight, direction_t = _gather(index, ok), _gather(weight, ok), _gather(direction_t, ok)
            if not len(index):
                continue
            direction_t = _lift_above(direction_t, -_gather(hits.geometric, index))
            branch = sampling.BRANCH_REFRACT if channel is None else sampling.BRANCH_CHANNEL
            spawned.append(_spawn(rays, index, _gather(hits.below, index), direction_t, weight,
                                  _gather(rays.depth, index) + 1,
                                  rays.children(index, branch, channel or 0)))
    through = np.flatnonzero(_max3(transparent) > 0)
    if len(through):
        weight = _gather(throughput, through) * _gather(transparent, through)
        ok = _max3(weight) >= minimum
        through, weight = _gather(through, ok), _gather(weight, ok)
        escape = None if rays.escape is None else _gather(rays.escape, through) * _gather(transparent, through)
        # a glossy ray keeps its pdf through alpha (the emitter it then finds is weighed by the distance
        # from the alpha surface on: a little more than its share, not all of it)
        sampled = None if rays.sampled is None else _gather(rays.sampled, through)
        spawned.append(_Rays(_gather(hits.below, through), _gather(rays.direction, through),
                             np.full(len(through), np.inf, np.float32), weight, _gather(rays.pixel, through),
                             _gather(rays.depth, through), _gather(rays.camera, through),
                             _gather(rays.cover, through) * (1.0 - _gather(alpha, through)),
                             *rays.children(through, sampling.BRANCH_THROUGH), escape, sampled))
    return _Rays.concatenate(spawned), hits, alpha


def _spawn(rays, index, origin, direction, throughput, depth, children, escape=None, sampled=None):
    """New secondary rays (not camera rays) for rows `index` of a batch; children: rays.children(...)."""
    count = len(index)
    return _Rays(origin, direction.astype(np.float32), np.full(count, np.inf, np.float32),
                 throughput.astype(np.float32), _gather(rays.pixel, index), depth, np.zeros(count, bool),
                 np.zeros(count, np.float32), *children, None if escape is None else escape.astype(np.float32),
                 sampled)


def _per_material_table(grid, tables, materials, cos):
    """Each row's material table (tables (M, K, C) on grid (K,)) at cos (m,), interpolated linearly (as
    np.interp), for many materials at once: (m, C)."""
    cos = np.clip(cos, grid[0], 1.0)
    cell = np.minimum(np.searchsorted(grid, cos, side="right") - 1, len(grid) - 2)
    fraction = ((cos - grid[cell]) / (grid[cell + 1] - grid[cell])).astype(np.float32)
    table = tables.reshape(-1, tables.shape[2])
    first = materials * len(grid) + cell
    return (scale_rows(np.take(table, first, axis=0), 1 - fraction)
            + scale_rows(np.take(table, first + 1, axis=0), fraction))


def _rough_lobes(ctx, rough, coat_weight, metal_weight, metal, material, cos_o, roughness):
    """What the rough dielectric layer and metal lobes of hits need, from _Context.lobe_tables at cos_o (and
    at their roughness (n,), for materials whose program computes it):
    the layer's directional albedo (n,) (0 off rough layers); the (coat, metal) factors (n, 3) by which
    multiple scattering between microfacets brightens them (Cycles' multiscatter GGX,
    optics.multiscatter_factor), 1 on sharp lobes; and the rough metals' single-scattering albedo (n, 3)
    (0 elsewhere). (None, None, None, None) when no material has such a lobe."""
    if not ctx.rough_lobes:
        return None, None, None, None
    rows = np.flatnonzero(rough & ((coat_weight > 0) | (metal_weight > 0)))
    n = len(cos_o)
    layer_albedo = np.zeros(n, np.float32)
    coat_boost = np.ones((n, 3), np.float32)
    metal_boost = np.ones((n, 3), np.float32)
    metal_albedo = np.zeros((n, 3), np.float32)
    if len(rows):
        which = np.take(material, rows)
        tables = _per_material_table(ctx.lobe_grid, ctx.lobe_tables, which, _gather(cos_o, rows))
        average = np.take(ctx.energy_average, which)
        average_fresnel = np.take(ctx.coat_average_fresnel, which, axis=0)
        first = np.take(ctx.lobe_levels, which)
        levelled = np.flatnonzero(first >= 0)
        if len(levelled):
            # per-hit roughness: between the two tabulated roughnesses around it
            position = np.clip(_gather(roughness, _gather(rows, levelled)), 0, 1) * (ROUGHNESS_LEVELS - 1)
            low = np.minimum(position.astype(np.int32), ROUGHNESS_LEVELS - 2)
            fraction = (position - low).astype(np.float32)
            at = _gather(cos_o, _gather(rows, levelled))
            below, above = (_gather(first, levelled) + low, _gather(first, levelled) + low + 1)
            tables[levelled] = (_per_material_table(ctx.lobe_grid, ctx.lobe_tables, below, at) * (1 - fraction)[:, None]
                                + _per_material_table(ctx.lobe_grid, ctx.lobe_tables, above, at) * fraction[:, None])
            average[levelled] = (np.take(ctx.energy_average, below) * (1 - fraction)
                                 + np.take(ctx.energy_average, above) * fraction)
            average_fresnel[levelled] = np.take(ctx.coat_average_fresnel, below, axis=0)
        energy, edge = tables[:, LOBE_ENERGY], tables[:, LOBE_EDGE]
        layer_albedo[rows] = tables[:, LOBE_LAYER]
        coat_boost[rows] = optics.multiscatter_factor(energy, average, average_fresnel)
        # Schlick's F averaged over the hemisphere: F0 + (1 - F0) / 21
        f0 = np.clip(np.take(metal, rows, axis=0), 0.0, 1.0)
        metal_boost[rows] = optics.multiscatter_factor(energy, average, f0 + (1.0 - f0) / 21.0)
        metal_albedo[rows] = scale_rows(f0, energy) + scale_rows(1.0 - f0, edge)
    return layer_albedo, coat_boost, metal_boost, metal_albedo


def _glossy_rays(ctx, hits, index, reflect_throughput, glossy_alpha, budget, coat_part, coat_color, coat_ior,
                 metal_part=None, metal_color=None, metal_f0=None, diffuse=None, reflectance=None):
    """Distributed reflection over the GGX lobe: budget.glossy_samples rays at camera hits, one deeper down,
    their microfacet normals stratified jointly over the pixel's camera samples (sampling.joint).

    reflect_throughput (n, 3) holds every lobe at its reflectance towards the viewer; of it, coat_part is
    the dielectric layer's (coat_color x its albedo), which each ray replaces by coat_color x F(wo.h), and
    metal_part (if given) a rough metal's (metal_color x its albedo), replaced by metal_color x Schlick's
    F(wo.h) with F0 metal_f0. diffuse, reflectance (n, 3): the hits' diffuse albedo and specular
    reflectance, for the light Cycles' closure selection lets through these rays (_closure_cut).
    """
    rays = hits.rays
    samples = budget.glossy_samples
    # camera hits first, then the deeper ones: sampling.joint hands out each row's points adjacent
    camera_hit = _gather(rays.depth, index) == 0
    index = np.concatenate([index[camera_hit], index[~camera_hit]])
    primary = int(np.count_nonzero(camera_hit))
    count = np.where(np.arange(len(index)) < primary, samples, 1)
    rows = np.repeat(index, count)
    share = np.repeat(1.0 / count, count).astype(np.float32)
    a = _gather(glossy_alpha, rows)
    # the k-th glossy child of each ray gets its own key
    first = np.repeat(np.cumsum(count) - count, count)
    children = rays.children(rows, sampling.BRANCH_GLOSSY, np.arange(len(rows)) - first)
    uv = np.empty((len(rows), 2), np.float32)
    for part, per_sample, offset in ((index[:primary], samples, 0), (index[primary:], 1, primary * samples)):
        if len(part):
            uv[offset:offset + len(part) * per_sample] = sampling.joint(
                rays.group[part], rays.stratum[part], budget.strata, per_sample, sampling.GLOSSY, rays.key[part])
    shading = _gather(hits.shading, rows)
    normal = _sample_ggx_normal(shading, a, uv)
    wo = _gather(hits.wo, rows)
    direction = optics.reflect(wo, normal)
    cos_i = optics.dot(direction, shading)
    cos_oh = np.abs(optics.dot(wo, normal))
    cos_h = np.maximum(optics.dot(normal, shading), 1e-6)
    cos_o = np.maximum(_gather(hits.cos_o, rows), 1e-6)
    a2 = a * a
    valid = (cos_i > 0) & (optics.dot(direction, _gather(hits.geometric, rows)) > 0)
    # Sampling D(h) cos(h) makes f cos / pdf = F G2 (wo.h) / (cos_o cos_h).
    weight = optics.ggx_masking_shadowing(np.maximum(cos_i, 1e-6), cos_o, a2) * cos_oh / (cos_o * cos_h) * share
    keep = np.flatnonzero(valid)
    rows, weight, cos_oh = _gather(rows, keep), _gather(weight, keep), _gather(cos_oh, keep)
    cos_i, cos_h, cos_o, a2, share = (_gather(values, keep) for values in (cos_i, cos_h, cos_o, a2, share))
    fresnel = _dielectric_fresnel(ctx, cos_oh, _gather(coat_ior, rows))[:, None]
    lobes = _gather(reflect_throughput, rows) - _gather(coat_part, rows) + _gather(coat_color, rows) * fresnel
    if metal_part is not None:
        lobes += (_gather(metal_color, rows) * optics.fresnel_schlick(cos_oh, np.take(metal_f0, rows, axis=0))
                  - _gather(metal_part, rows))
    throughput = lobes * weight[:, None]
    escape = sampled = None
    if diffuse is not None or ctx.emitters is not None:
        drawn = _drawn_pdf(cos_h, np.maximum(cos_oh, 1e-6), a2)
    if diffuse is not None:
        cut = _closure_cut(_gather(diffuse, rows), _gather(reflectance, rows), _gather(rays.throughput, rows),
                           np.maximum(cos_i, 1e-6), cos_h, cos_o, drawn, a2, share)
        if cut is not None:
            factor, bleed, cut_rows = cut
            escape = throughput.copy()
            throughput[cut_rows] = throughput[cut_rows] * factor[:, None] + bleed
    if ctx.emitters is not None:
        # count per hit x the pdf the direction was drawn with, for _emission_weight
        sampled = (drawn / share).astype(np.float32)
    return _spawn(rays, rows, _gather(hits.lifted, rows), _gather(direction, keep), throughput,
                  _gather(rays.depth, rows) + 1,
                  tuple(_gather(child, keep) for child in children), escape, sampled)


def _closure_cut(diffuse, reflectance, throughput, cos_i, cos_h, cos_o, drawn, a2, share):
    """What Cycles' one-closure-per-bounce sampling with Diffuse Bounces 0 leaves of the light that glossy
    rays of diffuse-and-glossy surfaces (a Principled base under a rough specular layer) bring from other
    surfaces. At such a hit Cycles picks the glossy closure with probability p_g (its share of the closures'
    albedo) or the diffuse one, draws the bounce from the picked closure and weighs it by both BSDFs over
    p_g pdf_g + p_d pdf_d; the diffuse-picked paths then stop at the bounce limit. In expectation the glossy
    rays' light from surfaces comes in weighted by p_g pdf_g / (p_g pdf_g + p_d pdf_d), and the diffuse BSDF
    adds f_d cos w_g along them (the floor next to an object takes its colour), w_g = p_g pdf_g / (p_g pdf_g
    + p_d pdf_d) with Cycles' pdfs (pdf_g of its visible-normal sampling). Whitted's glossy rays are drawn
    by D(h) cos(h) instead, so that part is divided by that pdf. The world and emitters the rays reach
    directly are Cycles' direct light, uncut (_Rays.escape).

    Rows (m,) of the glossy rays with their hit's diffuse albedo (m, 3) and specular reflectance (m, 3)
    (both already x alpha), the hit's throughput (m, 3), and the ray's cos_i, cos_h, cos_o, the pdf it was
    drawn with (_drawn_pdf), alpha^2 and share (1 / rays per hit). Returns (w_g (k,), the diffuse part
    (k, 3), rows (k,)) for the rays of surfaces with both closures, or None when there are none.
    """
    albedo_d, albedo_g = diffuse.mean(axis=1), reflectance.mean(axis=1)
    rows = np.flatnonzero((albedo_d > 0) & (albedo_g > 0))
    if not len(rows):
        return None
    glossy = _gather(albedo_g, rows)
    p_g = glossy / (glossy + _gather(albedo_d, rows))
    a2, cos_h, cos_o, cos_i, pdf_drawn = (_gather(values, rows) for values in (a2, cos_h, cos_o, cos_i, drawn))
    # Cycles' visible-normal pdf of the reflected direction, D(h) G1(wo) / (4 cos_o)
    pdf_g = _ggx_distribution(cos_h, a2) / (1.0 + optics.ggx_lambda(cos_o, a2)) / (4.0 * cos_o)
    pdf_d = cos_i / np.pi
    factor = p_g * pdf_g / np.maximum(p_g * pdf_g + (1.0 - p_g) * pdf_d, 1e-30)
    bleed = _gather(diffuse, rows) * _gather(throughput, rows) * (pdf_d * factor / np.maximum(pdf_drawn, 1e-30)
                                                * _gather(share, rows)).astype(np.float32)[:, None]
    return factor.astype(np.float32), bleed.astype(np.float32), rows


def _transmittance(ctx, origins, directions, distances):
    """Light passing between origins and origin + distance * direction: (n, 1) float32, or (n, 3) when
    the scene has transparent materials.

    Every surface blocks except materials that let light through (Transparent BSDF, Principled Alpha),
    which pass their transparent colour (Cycles' transparent shadows); glass blocks, as Cycles' direct
    light does with caustics off.
    """
    if not ctx.has_alpha:
        return (~ctx.accel.occluded(origins, directions, distances)).astype(np.float32)[:, None]
    transmittance = np.ones((len(origins), 3), np.float32)
    active = np.arange(len(origins))
    origins = origins.copy()
    remaining = distances.astype(np.float32).copy()
    for _ in range(TRANSPARENT_LAYERS):
        if not len(active):
            break
        triangle, t, u, v, _ = ctx.accel.intersect(origins[active], directions[active], remaining[active])
        hit = triangle >= 0
        active = active[hit]
        triangle = triangle[hit]
        passed = ctx.materials.transparent_color[ctx.scene.mesh.material_index[triangle]]
        programmed = np.flatnonzero(ctx.program_channels[ctx.scene.mesh.material_index[triangle]]
                                    & programs.CHANNEL_BIT["transparent_color"])
        if len(programmed):
            # the transparency a material program computes where the shadow ray crosses
            weights = np.stack([1.0 - u[hit] - v[hit], u[hit], v[hit]], axis=1).astype(np.float32)[programmed]
            column = COLUMN["transparent_color"]
            passed[programmed] = _program_surface(ctx, triangle[programmed], weights,
                                                  -directions[active[programmed]],
                                                  programs.CHANNEL_BIT["transparent_color"])[:, column:column + 3]
        transmittance[active] *= passed
        step = t[hit] + ctx.offset_scene * 2
        origins[active] += directions[active] * step[:, None]
        remaining[active] -= step
        active = active[(_max3(transmittance[active]) > 0) & (remaining[active] > 0)]
    transmittance[active] = 0.0
    return transmittance


def _direct_light(ctx, hits, diffuse, reflectance, rough, glossy_alpha, fields, color, counts, budget):
    """Lambert and GGX highlight from every light, behind shadow rays (N x N of them for soft lights)."""
    lights = ctx.lights
    if not lights.count:
        return
    rays = hits.rays
    responsive = np.flatnonzero(rough | (_max3(diffuse) > 0))
    if not len(responsive):
        return
    per_axis = budget.light_samples
    origins, directions, distances, contributions, pixels = [], [], [], [], []
    for light in range(lights.count):
        if is_soft(lights, light) and per_axis * per_axis * budget.strata > 1:
            repeat = per_axis * per_axis
            samples = sampling.joint(_gather(rays.group, responsive), _gather(rays.stratum, responsive),
                                     budget.strata, repeat, sampling.LIGHT + 16 * light,
                                     _gather(rays.key, responsive))
            rows = np.repeat(responsive, repeat)
        else:
            repeat, samples, rows = 1, None, responsive
        share = np.float32(1.0 / repeat)
        to_light, distance, irradiance = illuminate(lights, light, _gather(hits.position, responsive), samples, repeat)
        cos_s = optics.dot(_gather(hits.smooth_normal, rows), to_light)
        # Like Cycles, only the shading normal decides what faces the light; the shadow ray (from the smooth
        # surface) decides what reaches it.
        lit = np.flatnonzero((cos_s > 0) & (_max3(irradiance) > 0))
        if not len(lit):
            continue
        rows, to_light, cos_s = _gather(rows, lit), _gather(to_light, lit), _gather(cos_s, lit)
        response = _gather(diffuse, rows) * np.float32(1 / np.pi)
        glossy = np.flatnonzero(_gather(rough, rows))
        if len(glossy):
            response[glossy] += _highlight(ctx, hits, _gather(rows, glossy), _gather(to_light, glossy),
                                           _gather(cos_s, glossy), glossy_alpha, fields)
        contribution = scale_rows(np.take(rays.throughput, rows, axis=0) * response * _gather(irradiance, lit),
                                  cos_s * share)
        if not ctx.settings.shadows:
            color.add(_gather(rays.pixel, rows), contribution)
            continue
        origins.append(hits.shadow_origins(rows, to_light))
        directions.append(to_light)
        distance = _gather(distance, lit)
        reach = distance * (1 - 1e-4) - _gather(hits.offset, rows)
        distances.append(np.where(np.isfinite(distance), reach, 1e30).astype(np.float32))
        contributions.append(contribution)
        pixels.append(_gather(rays.pixel, rows))
    if origins:
        ctx.check_cancel()
        origins = np.concatenate(origins)
        visible = _transmittance(ctx, origins, np.concatenate(directions), np.concatenate(distances))
        counts["shadow_rays"] += len(origins)
        lit = np.flatnonzero(_max3(visible) > 0 if visible.shape[1] == 3 else visible[:, 0] > 0)
        color.add(np.concatenate(pixels)[lit], _shadowed(np.take(np.concatenate(contributions), lit, axis=0),
                                                         np.take(visible, lit, axis=0)))


def _glossy_count(budget, depth):
    """Glossy rays per hit at these depths (n,): budget.glossy_samples at camera hits, one deeper down."""
    return np.where(depth == 0, budget.glossy_samples, min(budget.glossy_samples, 1)).astype(np.float32)


def _emission_weight(ctx, hits, budget):
    """(n,) multiple importance sampling weights of the emission that glossy rays find: the balance
    heuristic n_g pdf_g / (n_g pdf_g + n_l pdf_l) against the emitter shadow rays of the hit they left
    (_emitter_light, n_l = Light Samples^2 drawing with pdf_l = area pdf x t^2 / cos_l); 1 for other rays."""
    rays = hits.rays
    weight = np.ones(len(rays), np.float32)
    glossy = np.flatnonzero(rays.sampled > 0)
    area_pdf = np.take(ctx.emitters.area_pdf, _gather(hits.material, glossy))
    glossy, area_pdf = glossy[area_pdf > 0], area_pdf[area_pdf > 0]
    if not len(glossy):
        return weight
    to_hit = np.take(hits.position, glossy, axis=0) - np.take(rays.origin, glossy, axis=0)
    cos_l = np.abs(optics.dot(np.take(rays.direction, glossy, axis=0), np.take(hits.geometric, glossy, axis=0)))
    light_pdf = area_pdf * optics.dot(to_hit, to_hit) / np.maximum(cos_l, 1e-6)
    sampled = _gather(rays.sampled, glossy)
    weight[glossy] = sampled / (sampled + budget.light_samples * budget.light_samples * light_pdf)
    return weight


def _emitter_light(ctx, hits, diffuse, rough, glossy_alpha, fields, color, counts, budget):
    """Light from emissive triangles (both sides emit), behind shadow rays: N x N points per hit and camera
    sample (Light Samples), jointly stratified over the pixel, the triangle picked by power and the point
    uniformly on it. Diffuse surfaces take it all; rough lobes, whose glossy rays see emitters too, take it
    by multiple importance sampling with those rays (balance heuristic; _emission_weight is the other
    half), so that a small bright emitter is not left to the few glossy rays."""
    emitters, rays = ctx.emitters, hits.rays
    sampled_glossy = ctx.settings.glossy_samples > 0
    receiving = np.flatnonzero((_max3(diffuse) > 0) | (rough & sampled_glossy))
    if not len(receiving):
        return
    # The diffuse lobe's other half: cosine-distributed rays that find emitters (not behind alpha surfaces,
    # where shadow rays alone serve), so that a large or close emitter is not left to points drawn by area.
    cosine_rays = not ctx.has_alpha and ctx.settings.shadows
    if cosine_rays:
        _emitter_cosine_light(ctx, hits, diffuse, color, counts, budget)
    per_hit = budget.light_samples * budget.light_samples
    uv = sampling.joint(_gather(rays.group, receiving), _gather(rays.stratum, receiving), budget.strata, per_hit,
                        sampling.EMITTER, _gather(rays.key, receiving))
    rows = np.repeat(receiving, per_hit)
    # the first coordinate picks the triangle by power and, rescaled inside its interval, places the point
    u = uv[:, 0].astype(np.float64)
    chosen = np.minimum(np.searchsorted(emitters.cdf, u, side="right"), len(emitters.cdf) - 1)
    low = np.where(chosen > 0, emitters.cdf[np.maximum(chosen - 1, 0)], 0.0)
    within = np.clip((u - low) / np.maximum(_gather(emitters.cdf, chosen) - low, 1e-300), 0.0, 1.0).astype(np.float32)
    root = np.sqrt(within)
    point = (np.take(emitters.origin, chosen, axis=0) + scale_rows(np.take(emitters.edge_u, chosen, axis=0),
                                                                    root * (1.0 - uv[:, 1]))
             + scale_rows(np.take(emitters.edge_v, chosen, axis=0), root * uv[:, 1]))
    to_point = point - np.take(hits.position, rows, axis=0)
    distance = np.sqrt(optics.dot(to_point, to_point))
    direction = scale_rows(to_point, 1.0 / np.maximum(distance, 1e-30))
    cos_s = optics.dot(np.take(hits.smooth_normal, rows, axis=0), direction)
    cos_l = np.abs(optics.dot(np.take(emitters.normal, chosen, axis=0), direction))
    lit = np.flatnonzero((cos_s > 0) & (cos_l > 1e-6) & (distance > 0))
    if not len(lit):
        return
    rows, chosen, direction, distance, cos_s, cos_l = (_gather(a, lit) for a in (rows, chosen, direction, distance,
                                                                                 cos_s, cos_l))
    material = np.take(emitters.material, chosen)
    area_pdf = np.take(emitters.area_pdf, material)
    # radiance x cos_s cos_l / (distance^2 pdf_area), shared by the points; pdf_l, the same in solid angle
    weight = (cos_s * cos_l / area_pdf / np.maximum(distance * distance, 1e-30) / per_hit).astype(np.float32)
    light_pdf = area_pdf * distance * distance / np.maximum(cos_l, 1e-6)
    response = np.take(diffuse, rows, axis=0) * np.float32(1 / np.pi)
    if cosine_rays:
        # balance heuristic against the cosine rays (as many per hit): pdf_l / (pdf_l + cos_s / pi)
        response = scale_rows(response, (light_pdf / (light_pdf + cos_s / np.pi)).astype(np.float32))
    glossy = np.flatnonzero(_gather(rough, rows) & sampled_glossy)
    if len(glossy):
        # the rough lobes' share, weighed against the glossy rays that could have found the same point
        at = _gather(rows, glossy)
        half = optics.normalize(np.take(hits.wo, at, axis=0) + _gather(direction, glossy))
        cos_h = np.clip(optics.dot(np.take(hits.shading, at, axis=0), half), 1e-6, 1.0)
        cos_oh = np.maximum(np.abs(optics.dot(np.take(hits.wo, at, axis=0), half)), 1e-6)
        a2 = np.square(np.take(glossy_alpha, at))
        glossy_pdf = _glossy_count(budget, rays.depth[at]) * _drawn_pdf(cos_h, cos_oh, a2)
        shadow_pdf = per_hit * _gather(light_pdf, glossy)
        share = (shadow_pdf / (shadow_pdf + glossy_pdf)).astype(np.float32)
        highlight = _highlight(ctx, hits, at, _gather(direction, glossy), _gather(cos_s, glossy), glossy_alpha, fields)
        response[glossy] += scale_rows(highlight, share)
    radiance = np.take(emitters.radiance, chosen, axis=0)
    programmed = np.flatnonzero(np.take(emitters.programmed, material))
    if len(programmed):
        # the emission its program computes at the drawn point, by its barycentric weights
        s, t = _gather(root, lit)[programmed], uv[lit, 1][programmed]
        weights = np.stack([1.0 - s, s * (1.0 - t), s * t], axis=1).astype(np.float32)
        radiance[programmed] = _emitted(ctx, np.take(emitters.triangle, chosen[programmed]), weights,
                                        -_gather(direction, programmed))
    contribution = scale_rows(np.take(rays.throughput, rows, axis=0) * response * radiance, weight)
    if not ctx.settings.shadows:
        color.add(_gather(rays.pixel, rows), contribution)
        return
    ctx.check_cancel()
    # the shadow ray stops short of the emitter's own surface
    reach = (distance * (1 - 1e-4) - 2 * _gather(hits.offset, rows)).astype(np.float32)
    visible = _transmittance(ctx, hits.shadow_origins(rows, direction), direction, reach)
    counts["shadow_rays"] += len(rows)
    color.add(_gather(rays.pixel, rows), _shadowed(contribution, visible))


def _emitter_cosine_light(ctx, hits, diffuse, color, counts, budget):
    """The cosine-sampled half of the diffuse lobe's light from emitters: Light Samples^2 rays per diffuse
    hit and camera sample (jointly stratified), traced to their closest hit; where that emits, its
    emission (its material program evaluated there) x albedo, weighed by the balance heuristic cos / pi /
    (cos / pi + pdf_l) against _emitter_light's shadow rays (pdf_l = area pdf x t^2 / cos_l)."""
    emitters, rays = ctx.emitters, hits.rays
    receiving = np.flatnonzero(_max3(diffuse) > 0)
    if not len(receiving):
        return
    per_hit = budget.light_samples * budget.light_samples
    uv = sampling.joint(_gather(rays.group, receiving), _gather(rays.stratum, receiving), budget.strata, per_hit,
                        sampling.EMITTER_COSINE, _gather(rays.key, receiving))
    directions = _cosine_directions(_gather(hits.smooth_normal, receiving), uv, per_hit)
    rows = np.repeat(receiving, per_hit)
    ctx.check_cancel()
    triangle, t, u, v, raw_normal = ctx.accel.intersect(hits.shadow_origins(rows, directions), directions,
                                                        np.full(len(rows), np.inf, np.float32))
    counts["shadow_rays"] += len(rows)
    material = np.take(ctx.scene.mesh.material_index, np.maximum(triangle, 0))
    area_pdf = np.where(triangle >= 0, np.take(emitters.area_pdf, material), 0.0)
    found = np.flatnonzero(area_pdf > 0)
    if not len(found):
        return
    rows, directions, t, triangle, material = rows[found], directions[found], t[found], triangle[found], material[found]
    cos_l = np.abs(optics.dot(directions, optics.normalize(raw_normal[found])))
    cos_s = np.maximum(optics.dot(np.take(hits.smooth_normal, rows, axis=0), directions), 0.0)
    light_pdf = area_pdf[found] * t * t / np.maximum(cos_l, 1e-6)
    weight = (cos_s / np.pi / np.maximum(cos_s / np.pi + light_pdf, 1e-30) / per_hit).astype(np.float32)
    radiance = np.take(emitters.material_radiance, material, axis=0)
    programmed = np.flatnonzero(np.take(emitters.programmed, material))
    if len(programmed):
        hit_u, hit_v = u[found][programmed], v[found][programmed]
        weights = np.stack([1.0 - hit_u - hit_v, hit_u, hit_v], axis=1).astype(np.float32)
        radiance[programmed] = _emitted(ctx, triangle[programmed], weights, -directions[programmed])
    light = scale_rows(np.take(rays.throughput, rows, axis=0) * np.take(diffuse, rows, axis=0) * radiance, weight)
    color.add(_gather(rays.pixel, rows), light)


def _highlight(ctx, hits, rows, direction, cos_s, glossy_alpha, fields):
    """GGX highlight (m, 3) of the rough specular lobes at hits `rows` towards light directions (m, 3)."""
    wo = _gather(hits.wo, rows)
    normal = _gather(hits.shading, rows)
    half = optics.normalize(direction + wo)
    cos_h = np.clip(optics.dot(normal, half), 0.0, 1.0)
    cos_lh = np.clip(optics.dot(direction, half), 0.0, 1.0)
    f = {name: np.take(fields[name], rows, axis=0) for name in _HIGHLIGHT_FIELDS}
    ior = f["ior"][:, 0]
    eta = np.where(_gather(hits.front, rows), ior, 1.0 / ior)
    fresnel = scale_rows(f["specular_color"], f["coat_weight"] * _dielectric_fresnel(ctx, cos_lh, f["coat_ior"]))
    metal = scale_rows(optics.fresnel_schlick(cos_lh, f["metal_color"]), f["metal_weight"])
    if "coat_boost" in fields:      # multiple scattering put back (_rough_lobes)
        fresnel *= np.take(fields["coat_boost"], rows, axis=0)
        metal *= np.take(fields["metal_boost"], rows, axis=0)
    fresnel += metal
    fresnel += f["mirror_color"]
    fresnel += scale_rows(f["transmission_color"], f["transmission_weight"] * f["glass_reflection"]
                          * _dielectric_fresnel(ctx, cos_lh, eta))
    lobe = _ggx(cos_h, np.maximum(cos_s, 1e-6), np.maximum(_gather(hits.cos_o, rows), 1e-6),
                np.maximum(_gather(glossy_alpha, rows), 1e-4))
    return scale_rows(fresnel, f["alpha"] * lobe)


def _world_light(ctx, hits, diffuse, color, counts, budget):
    """World light on diffuse surfaces, occluded as in Cycles.

    World Samples rays per hit seen directly by the camera, a quarter of them (at least one, two for an
    HDRI: _fewest_world_samples) per hit reached through mirrors and glass, as glossy rays go from Glossy
    Samples to one there: those hits are many per camera sample, each a share of its pixel, and the pixel's
    samples together stratify them.
    """
    rays = hits.rays
    receiving = np.flatnonzero(_max3(diffuse) > 0)
    deep_samples = _deep_world_samples(budget.env_samples, ctx.environment_sampler is not None)
    deep = _gather(rays.depth, receiving) > 0
    if deep_samples == budget.env_samples or not deep.any():
        _world_light_rows(ctx, hits, diffuse, color, counts, budget, receiving, budget.env_samples)
        return
    _world_light_rows(ctx, hits, diffuse, color, counts, budget, receiving[~deep], budget.env_samples)
    _world_light_rows(ctx, hits, diffuse, color, counts, budget, receiving[deep], deep_samples)


def _deep_world_samples(samples, image):
    """World rays per diffuse hit below a specular bounce, for World Samples `samples` at camera hits."""
    return max(samples // 4, _fewest_world_samples(samples, image))


def _fewest_world_samples(samples, image):
    """The fewest world rays a hit takes, at most World Samples `samples`: one, or for an HDRI (image) two,
    one per sampling technique, so that its sun is still found."""
    return min(samples, 2 if image else 1)


def _world_light_rows(ctx, hits, diffuse, color, counts, budget, receiving, samples):
    """World light of hits `receiving`, `samples` rays each: cosine-distributed, and for an HDRI half of
    them drawn by the image's luminance, combined with the balance heuristic: each ray adds
    f L cos / sum_k n_k p_k."""
    rays = hits.rays
    if not len(receiving):
        return
    sampler = ctx.environment_sampler
    by_image = samples // 2 if sampler is not None else 0
    by_cosine = samples - by_image
    rows = np.repeat(receiving, samples)
    keys, groups, strata = (_gather(values, receiving) for values in (rays.key, rays.group, rays.stratum))
    # each technique stratifies its own set of samples over the whole unit square, jointly for the pixel
    uv = sampling.joint(groups, strata, budget.strata, by_cosine, sampling.WORLD, keys)
    cosine = _cosine_directions(_gather(hits.smooth_normal, receiving), uv, by_cosine)
    if sampler is None:
        # A uniform world with cosine sampling: every ray carries albedo x L / samples, so only the
        # fraction of rays that get through is needed per hit.
        cosine_rows = np.repeat(receiving, by_cosine)
        ctx.check_cancel()
        visible = _transmittance(ctx, hits.shadow_origins(cosine_rows, cosine), cosine,
                                 np.full(len(cosine_rows), 1e30, np.float32))
        counts["shadow_rays"] += len(cosine_rows)
        through = visible.reshape(len(receiving), by_cosine, -1).mean(axis=1)
        light = _shadowed(_times3(np.take(rays.throughput, receiving, axis=0) * np.take(diffuse, receiving, axis=0),
                                  ctx.ambient), through)
        color.add(_gather(rays.pixel, receiving), light)
        return
    directions = np.empty((len(receiving), samples, 3), np.float32)
    directions[:, :by_cosine] = cosine.reshape(-1, by_cosine, 3)
    # the image coordinates of every direction, for pdf and radiance: mapped for the cosine rays, known
    # for those drawn from the image
    image_u, image_v = np.empty((2, len(receiving), samples), np.float32)
    mapped_u, mapped_v = world_uv(ctx.scene.world, cosine)
    image_u[:, :by_cosine], image_v[:, :by_cosine] = mapped_u.reshape(-1, by_cosine), mapped_v.reshape(-1, by_cosine)
    if by_image:
        uv = sampling.joint(groups, strata, budget.strata, by_image, sampling.WORLD_IMAGE, keys)
        drawn, drawn_u, drawn_v = sampler.sample_uv(uv)
        directions[:, by_cosine:] = drawn.reshape(-1, by_image, 3)
        image_u[:, by_cosine:], image_v[:, by_cosine:] = drawn_u.reshape(-1, by_image), drawn_v.reshape(-1, by_image)
    directions = directions.reshape(-1, 3)
    cos = optics.dot(directions, _gather(hits.smooth_normal, rows))
    above = np.flatnonzero(cos > 0)
    rows, directions, cos = _gather(rows, above), np.take(directions, above, axis=0), _gather(cos, above)
    if not len(rows):
        return
    lookup = np.take(image_u, above), np.take(image_v, above)
    density = by_cosine * cos / np.pi
    if by_image:
        density = density + by_image * sampler.pdf(directions, lookup)
    weight = (cos / np.pi / density).astype(np.float32)
    light = scale_rows(world_radiance(ctx.scene.world, directions, lookup)
                       * (np.take(rays.throughput, rows, axis=0) * np.take(diffuse, rows, axis=0)), weight)
    keep = np.flatnonzero(_max3(light) > 0)
    rows, directions, light = _gather(rows, keep), np.take(directions, keep, axis=0), np.take(light, keep, axis=0)
    ctx.check_cancel()
    visible = _transmittance(ctx, hits.shadow_origins(rows, directions), directions,
                             np.full(len(rows), 1e30, np.float32))
    counts["shadow_rays"] += len(rows)
    color.add(_gather(rays.pixel, rows), _shadowed(light, visible))


class _Budget:
    """Per camera sample: N x N light samples, world rays and glossy rays at the first hit; strata: how
    many camera samples of a pixel share the joint stratification of those."""

    def __init__(self, light_samples, env_samples, glossy_samples, strata):
        self.light_samples, self.env_samples, self.glossy_samples = light_samples, env_samples, glossy_samples
        self.strata = strata


def _trace(ctx, px, py, keys, groups, counts, passes, budget):
    """Trace camera samples at film positions px, py (n,) to completion.

    Returns per-sample color (n, 3) float64, coverage (n,), and, when passes, depth (n,) and the
    primary shading normal (n, 3).
    """
    settings = ctx.settings
    scene = ctx.scene
    count = len(px)
    lens = None
    if scene.camera.aperture_radius > 0:
        lens = np.stack([sampling.uniform(keys, sampling.LENS, 0, d) for d in (0, 1)], axis=1)
    origins, directions, tmax, forward = primary_rays(scene.camera, px, py, lens)
    rays = _Rays(origins.astype(np.float32), directions.astype(np.float32), tmax.astype(np.float32),
                 np.ones((count, 3), np.float32), np.arange(count, dtype=np.int32), np.zeros(count, np.int32),
                 np.ones(count, bool), np.ones(count, np.float32), keys, groups,
                 np.arange(count, dtype=np.int32) % budget.strata)
    color = _Film(count)
    coverage = np.zeros(count, np.float64)
    depth = np.full(count, BACKGROUND_DEPTH, np.float64) if passes else None
    normal = np.zeros((count, 3), np.float32) if passes else None
    counts["primary_rays"] += count
    forward = forward.astype(np.float32)
    for iteration in range(settings.max_depth + 1 + TRANSPARENT_LAYERS):
        if rays is None or not len(rays):
            break
        ctx.check_cancel()
        if iteration:
            counts["secondary_rays"] += len(rays)
        triangle, t, u, v, raw_normal = ctx.accel.intersect(rays.origin, rays.direction, rays.tmax)
        if ctx.probe is not None:
            _prefer_opaque(ctx, rays, triangle, t, u, v, raw_normal)
        missed = triangle < 0
        escaped = np.flatnonzero(missed)
        if len(escaped):
            light = world_radiance(scene.world, rays.direction[escaped]) * rays.direct[escaped]
            camera = rays.camera[escaped]
            if settings.film_transparent:
                light[camera] = 0
            else:
                coverage[rays.pixel[escaped[camera]]] += rays.cover[escaped[camera]]
            color.add(rays.pixel[escaped], light)
        hit = np.flatnonzero(~missed)
        if not len(hit):
            break
        hit_rays = rays if len(hit) == len(rays) else rays.take(hit)
        rays, hits, alpha = _shade(ctx, hit_rays, triangle[hit], t[hit], u[hit], v[hit], raw_normal[hit], color,
                                   counts, budget)
        camera = np.flatnonzero(hit_rays.camera)
        # every camera-path ray hits a different sample, so plain indexing accumulates correctly
        coverage[hit_rays.pixel[camera]] += hit_rays.cover[camera] * alpha[camera]
        if iteration == 0 and passes:
            depth[hit_rays.pixel] = (hits.position - ctx.camera_position) @ forward
            normal[hit_rays.pixel] = hits.shading
        color.flush()
    color.flush()
    return color.color, coverage, depth, normal


def _luminance(rgb):
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


def _needs_refining(sample_color, samples, threshold):
    """(pixels,) bool: which pixels adaptive supersampling refines, from their samples' colours
    (pixels, samples^2, 3) on the samples x samples film grid, in tone-mapped luminance L / (1 + L).

    A pixel is refined where its estimate is uncertain: the two halves of its samples (a checkerboard of the
    film grid, each half spread over the whole pixel and, by the joint strata, over every light and lobe)
    differ by more than threshold / 4 (their half-difference above threshold / 8), or where two of its
    samples differ by more than 5 x threshold, an edge however well the halves agree. Comparing single
    samples alone (the test before) fired on 63-66 % of the pixels of the noisy compare scenes, because one
    sample of jointly stratified light sees only its share of the light; the halves measure the error of the
    mean itself (measured: HDRI monkey 0.0145 -> 0.0141 FLIP with 29 % refined instead of 65 %, 28 % faster).
    With fewer than 4 x 4 samples the single-sample test stays.
    """
    luminance = _luminance(sample_color)
    mapped = luminance / (1.0 + luminance)
    contrast = mapped.max(axis=1) - mapped.min(axis=1)
    if mapped.shape[1] < 16:
        # Halves of fewer than 8 samples estimate the error too poorly (at Samples 2 they refined more
        # than single samples did): below Samples 4, any two samples more than threshold apart.
        return contrast > threshold
    edge = contrast > 5.0 * threshold
    cell = np.arange(mapped.shape[1])
    half = (cell % samples + cell // samples) % 2 == 0
    error = 0.5 * np.abs(mapped[:, half].mean(axis=1) - mapped[:, ~half].mean(axis=1))
    return edge | (error > threshold / 8.0)


# What a render counts: rays by kind, and where the tiles' time went (thread-seconds: each tile runs on one
# thread) between the camera samples' pass and adaptive supersampling's, each with its time in Embree.
_COUNTS = ("primary_rays", "shadow_rays", "secondary_rays", "refined_pixels", "adaptive_rays",
           "adaptive_primary_rays", "base_thread_seconds", "base_embree_thread_seconds",
           "adaptive_thread_seconds", "adaptive_embree_thread_seconds")


def _new_counts():
    return dict.fromkeys(_COUNTS, 0)


def _embree_thread_seconds(ctx):
    return ctx.accel.thread_seconds() + (ctx.probe.thread_seconds() if ctx.probe is not None else 0.0)


def _ray_total(counts):
    return counts["primary_rays"] + counts["shadow_rays"] + counts["secondary_rays"]


def _render_tile(ctx, x0, y0, width, height, region):
    """Trace one tile of the frame; x0, y0 in full-frame pixels. Returns a TileResult."""
    settings = ctx.settings
    passes = settings.depth_pass or settings.normal_pass
    spp = settings.samples * settings.samples
    pixels = width * height
    counts = _new_counts()
    frame_width = ctx.scene.camera.width
    px, py, _, keys, groups = pixel_samples(x0, y0, width, height, settings.samples, settings.filter_width,
                                            frame_width)
    budget = _Budget(settings.light_samples, settings.env_samples, settings.glossy_samples, spp)
    started, embree = time.perf_counter(), _embree_thread_seconds(ctx)
    color, coverage, depth, normal = _trace(ctx, px, py, keys, groups, counts, passes, budget)
    counts["base_thread_seconds"] += time.perf_counter() - started
    counts["base_embree_thread_seconds"] += _embree_thread_seconds(ctx) - embree
    sample_color = color.reshape(pixels, spp, 3)
    total = sample_color.sum(axis=1)
    total_coverage = coverage.reshape(pixels, spp).sum(axis=1)
    weight = np.full(pixels, spp, np.float64)

    extra = settings.adaptive_samples * settings.adaptive_samples
    if settings.adaptive_threshold > 0 and extra > 0:
        # Whitted's adaptive supersampling: where a pixel's samples disagree (edges, refractions, shadow
        # boundaries; the filter spreads them over 3 pixels, so they see the neighbours too), trace
        # adaptive_samples^2 more. Judged on tone-mapped luminance, within the pixel only, so that the
        # choice does not depend on where the tile ends.
        refine = np.flatnonzero(_needs_refining(sample_color, settings.samples, settings.adaptive_threshold))
        counts["refined_pixels"] += len(refine)
        # The extra camera rays already spread light, world and glossy sampling over the pixel: each
        # carries one sample of each, keeping the rays per pixel in proportion.
        world = _fewest_world_samples(settings.env_samples, ctx.environment_sampler is not None)
        refined = _Budget(1, world, min(settings.glossy_samples, 1), extra)
        # In batches of at most ADAPTIVE_BATCH camera rays, so that a large tile's refined pixels do not
        # hold all their ray trees at once (samples are keyed by pixel: batching changes nothing else).
        per_batch = max(1, ADAPTIVE_BATCH // extra)
        for first in range(0, len(refine), per_batch):
            batch = refine[first:first + per_batch]
            ctx.check_cancel()
            rx, ry, _, keys, groups = film_samples(x0 + batch % width, y0 + batch // width,
                                                   settings.adaptive_samples, settings.filter_width, frame_width,
                                                   sampling.ADAPTIVE)
            started, embree, rays = time.perf_counter(), _embree_thread_seconds(ctx), _ray_total(counts)
            color2, coverage2, _, _ = _trace(ctx, rx, ry, keys, groups, counts, False, refined)
            counts["adaptive_thread_seconds"] += time.perf_counter() - started
            counts["adaptive_embree_thread_seconds"] += _embree_thread_seconds(ctx) - embree
            counts["adaptive_rays"] += _ray_total(counts) - rays
            counts["adaptive_primary_rays"] += len(rx)
            total[batch] += color2.reshape(len(batch), extra, 3).sum(axis=1)
            total_coverage[batch] += coverage2.reshape(len(batch), extra).sum(axis=1)
            weight[batch] += extra

    combined = np.empty((height, width, 4), np.float32)
    combined[:, :, :3] = (total / weight[:, None]).reshape(height, width, 3)
    combined[:, :, 3] = (total_coverage / weight).reshape(height, width)
    result = TileResult(x0 - region[0], y0 - region[1], combined, counts=counts)
    if settings.depth_pass:
        result.depth = depth.reshape(pixels, spp).min(axis=1).reshape(height, width).astype(np.float32)
    if settings.normal_pass:
        result.normal = optics.normalize(normal.reshape(pixels, spp, 3).sum(axis=1)).reshape(height, width, 3)
    return result


# Adaptive supersampling's camera rays per batch: a 64 x 64 tile's worst case at 8 x 8 extra samples.
ADAPTIVE_BATCH = 64 * 64 * 64
# A frame gets at least this many tiles per thread (smaller tiles, down to 64 px, where Tile Size would
# give fewer): with fewer, the last tiles leave threads idle.
TILES_PER_THREAD = 8


def _thread_count(settings):
    """The worker threads a render uses: settings.threads, or one per CPU core for 0."""
    return settings.threads if settings.threads > 0 else (os.cpu_count() or 1)


def tile_size_for(settings, region):
    """The tile side render() uses for region (x0, y0, x1, y1): settings.tile_size, halved while the region
    would have fewer than TILES_PER_THREAD tiles per thread, but not below 64 (a Tile Size of 64 or less is
    used as it is).

    Larger tiles mean larger numpy batches, fewer numpy calls per ray (measured, two threads: the 1 M
    sphere at 960 x 540 17 % faster at 128 than at 64 at Samples 2, 12-14 % at Samples 4); small frames keep
    enough tiles to balance the threads (make compare's 480 x 270 ones were 10-30 % slower in 12 tiles of 128).
    """
    x0, y0, x1, y1 = region
    threads = _thread_count(settings)
    size = settings.tile_size
    while size > 64:
        tiles = -(-(x1 - x0) // size) * -(-(y1 - y0) // size)
        if tiles >= TILES_PER_THREAD * threads:
            break
        size = max(64, size // 2)
    return size


def tiles_of(region, tile_size):
    """Tiles (x0, y0, w, h) covering region (x0, y0, x1, y1), bottom row first."""
    x0, y0, x1, y1 = region
    return [(x, y, min(tile_size, x1 - x), min(tile_size, y1 - y))
            for y in range(y0, y1, tile_size) for x in range(x0, x1, tile_size)]


def render(scene, settings: Settings = None, progress=None, cancel=None, on_tile=None, region=None,
           keep_image=True):
    """Render scene; see the module docstring.

    settings: overrides scene.settings. progress(fraction): called after each tile. cancel() -> bool:
    polled between tiles and while tiles run; True stops promptly and returns what was rendered with
    cancelled=True. on_tile(x, y, tile): each finished tile (offset inside the region), in the calling
    thread. region: (x0, y0, x1, y1) pixels of the full frame, bottom-up, exclusive ends; default whole.
    keep_image: False hands the pixels to on_tile only (the result's images are None), so that memory
    stays bounded by the tiles in flight: a caller that stores tiles itself (Blender) needs no second frame.
    """
    settings = settings or scene.settings
    started = time.perf_counter()
    camera = scene.camera
    if region is None:
        region = (0, 0, camera.width, camera.height)
    region = tuple(int(r) for r in region)
    x0, y0, x1, y1 = region
    if not (0 <= x0 < x1 <= camera.width and 0 <= y0 < y1 <= camera.height):
        raise SceneError(f"render region {region} lies outside the {camera.width} x {camera.height} frame")
    ctx = _Context(scene, settings)
    width, height = x1 - x0, y1 - y0
    if not keep_image and on_tile is None:
        raise ValueError("render(keep_image=False) needs an on_tile callback to hand the pixels to")
    combined = np.zeros((height, width, 4), np.float32) if keep_image else None
    depth = np.full((height, width), BACKGROUND_DEPTH, np.float32) if settings.depth_pass and keep_image else None
    normal = np.zeros((height, width, 3), np.float32) if settings.normal_pass and keep_image else None
    tiles = tiles_of(region, tile_size_for(settings, region))
    counts = _new_counts()
    threads = _thread_count(settings)
    cancelled = False
    done = 0

    def finish(tile):
        nonlocal done
        h, w = tile.combined.shape[:2]
        if combined is not None:
            combined[tile.y:tile.y + h, tile.x:tile.x + w] = tile.combined
        if depth is not None:
            depth[tile.y:tile.y + h, tile.x:tile.x + w] = tile.depth
        if normal is not None:
            normal[tile.y:tile.y + h, tile.x:tile.x + w] = tile.normal
        for key, value in tile.counts.items():
            counts[key] += value
        done += 1
        if on_tile is not None:
            on_tile(tile.x, tile.y, tile)
        if progress is not None:
            progress(done / len(tiles))

    pending = iter(tiles)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        running = set()
        while True:
            while not cancelled and len(running) < 2 * threads:
                tile = next(pending, None)
                if tile is None:
                    break
                running.add(pool.submit(_render_tile, ctx, *tile, region))
            if not running:
                break
            finished, running = wait(running, timeout=0.1, return_when=FIRST_COMPLETED)
            for future in finished:
                try:
                    finish(future.result())
                except RenderCancelled:
                    pass
            if not cancelled and cancel is not None and cancel():
                cancelled = True
                ctx.cancel_event.set()
    stats = dict(counts)
    stats["rays"] = _ray_total(counts)
    stats["render_seconds"] = time.perf_counter() - started
    # Wall time inside embreex: building the BVH, plus the queries' thread-seconds spread over the
    # threads that ran them.
    accels = [ctx.accel] + ([ctx.probe] if ctx.probe is not None else [])
    build, queries = sum(a.build_seconds for a in accels), sum(a.seconds for a in accels)
    stats["embree_seconds"] = build + queries / min(threads, max(len(tiles), 1))
    stats["embree_thread_seconds"] = queries
    stats["embree_build_seconds"] = build
    stats["dropped_triangles"] = ctx.accel.dropped
    stats["tiles"] = done
    stats["threads"] = threads
    return RenderResult(combined, depth, normal, region, cancelled, stats)
