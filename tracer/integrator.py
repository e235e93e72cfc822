"""The wavefront Whitted integrator: tiles of camera rays, traced bounce by bounce through work queues.

For each tile: generate camera rays -> intersect -> escaped rays take the world -> shade the hits (their
emission and, as shadow rays, their light from every lamp, from emissive triangles and from the world)
-> test the shadow rays -> spawn reflection / refraction / pass-through rays -> repeat until Max Depth or
the throughput is below Min Contribution; then refine the pixels whose samples disagree and those beside
an edge (adaptive supersampling, once the tiles around have their first samples). pbrt-v4's wavefront
loop is the model: every stage between Embree's queries is a compiled kernel over a queue (camera.py,
hits.py, bsdf.py, shading.py), Embree (accel.py) the traversal.
Tiles run on a thread pool (kernels and embreex release the GIL); random numbers are hashes of per-sample
keys (sampling.py), so the image is the same bits whatever the thread count, tile size or render region.
"""
from __future__ import annotations

import copy
import dataclasses
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np

from . import bsdf, optics, programs, queues, sampling, shading
from .accel import Accelerator
from .camera import camera_rays, camera_table
from .coincident import opaque_near_glass, prefer_opaque
from .hits import Geometry, curved_triangles, hit_batch, hit_points, triangle_offsets
from .lights import EmitterTable, light_table
from .scene import PERSPECTIVE, VISIBLE_DIFFUSE, SceneError, Settings
from .surface import COLUMN, SURFACE_WIDTH, surface_table
from .textures import EnvironmentSampler, linear_world_image, world_average, world_table

# Alpha pass-through does not count towards max_depth (as Cycles counts transparent bounces apart);
# this many extra layers are followed at most.
TRANSPARENT_LAYERS = 16
BACKGROUND_DEPTH = 1e10
# Hits shaded per kernel call: bounds the shadow-ray queue (a hit adds up to a few dozen shadow rays).
HIT_CHUNK = 16384
# The estimators' switches of shading.Params, for tests that compare one technique against another.
TECHNIQUES = dict(emission_mis=shading.MIS_BALANCE, closure_cut=True, escape_uncut=True, emitter_light=True)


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


def _luminance(rgb):
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


def _emitters(scene, channels):
    """The scene's emitting triangles (EmitterTable) and per material their radiance (M, 3) and area pdf
    (M,) (luminance / total power; 0 where nothing emits), or None for the table when nothing emits (or
    every emitting triangle has zero area). channels (M,): the program channels of each material; for a
    programmed emission the constant radiance is the export's estimate of its mean (its power)."""
    materials, mesh = scene.materials, scene.mesh
    radiance = (materials.emission * materials.alpha[:, None]).astype(np.float32)
    luminance = np.maximum(_luminance(radiance), 0.0)
    # a program may compute an emission its constants do not have: it emits, with the power of its estimate
    luminance = np.where((channels & shading.EMISSION_BITS) != 0, np.maximum(luminance, 1e-6), luminance)
    area_pdf = np.zeros(materials.count, np.float32)
    triangles = np.flatnonzero(np.isin(mesh.material_index, np.flatnonzero(luminance > 0)))
    corners = mesh.vertices[mesh.triangles[triangles]].astype(np.float32)
    cross = np.cross((corners[:, 1] - corners[:, 0]).astype(np.float64), (corners[:, 2] - corners[:, 0]))
    double_area = np.linalg.norm(cross, axis=1)
    keep = np.isfinite(double_area) & (double_area > 0)
    if not np.any(keep):
        return None, radiance, area_pdf
    triangles, corners, cross, double_area = triangles[keep], corners[keep], cross[keep], double_area[keep]
    material = mesh.material_index[triangles]
    power = 0.5 * double_area * luminance[material]
    cdf = np.cumsum(power, dtype=np.float64)
    cdf /= cdf[-1]
    area_pdf = (luminance / power.sum()).astype(np.float32)
    table = EmitterTable(triangles.astype(np.int32), material.astype(np.int32), np.ascontiguousarray(corners[:, 0]),
                         np.ascontiguousarray(corners[:, 1] - corners[:, 0]),
                         np.ascontiguousarray(corners[:, 2] - corners[:, 0]),
                         (cross / double_area[:, None]).astype(np.float32), radiance[material], cdf)
    return table, radiance, area_pdf


def _no_emitters():
    empty3 = np.zeros((0, 3), np.float32)
    return EmitterTable(np.zeros(0, np.int32), np.zeros(0, np.int32), empty3, empty3, empty3, empty3, empty3,
                        np.zeros(0, np.float64))


def _lobe_tables(materials, schlick, channels):
    """Per material with a rough dielectric layer or metal lobe, on one cos_o grid (K,): (grid, tables
    (M + ..., K, 3): the layer's directional albedo with its Fresnel (what it takes from the diffuse base,
    Cycles' Principled layering), E(cos_o) of the GGX lobe with F = 1, and Schlick's edge term E5 (a
    metal's albedo is F0 E + (1 - F0) E5); levels (M,); E_avg; the layer's F_avg x Specular Tint; whether
    any material has such a lobe), what optics.multiscatter needs to put back the light single scattering
    loses (Cycles' Principled uses multiscatter GGX). Rows of other materials are unused. A material whose
    program (channels (M,), its program's channel bits) computes its roughness gets ROUGHNESS_LEVELS rows
    after the first M at roughnesses 0..1 (levels[m]: the first of them, -1 for the others), interpolated per
    hit (bsdf.closure); its layer IOR and tint are the row's (the export's estimates where they vary)."""
    bits = programs.CHANNEL_BIT
    varying = (channels & bits["roughness"]) != 0
    coated = (materials.coat_weight > 0) | ((channels & bits["coat_weight"]) != 0)
    glass = (materials.transmission_weight > 0) | ((channels & bits["transmission_weight"]) != 0)
    lobed = coated | glass | (materials.metal_weight > 0) | ((channels & bits["metal_weight"]) != 0)
    alpha = materials.roughness.astype(np.float32) ** 2
    rows = np.flatnonzero(lobed & ~varying & (alpha * alpha > bsdf.SHARP_ALPHA2))
    with_levels = np.flatnonzero(lobed & varying)
    count = materials.count + bsdf.ROUGHNESS_LEVELS * len(with_levels)
    levels = np.full(materials.count, -1, np.int32)
    levels[with_levels] = materials.count + bsdf.ROUGHNESS_LEVELS * np.arange(len(with_levels))
    grid = optics.ggx_dielectric_albedo_grid()
    tables = np.zeros((count, len(grid), bsdf.LOBE_COLUMNS), np.float32)
    tables[:, :, bsdf.LOBE_ENERGY] = 1.0
    tables[:, :, bsdf.LOBE_GLASS_FRONT] = tables[:, :, bsdf.LOBE_GLASS_BACK] = 1.0
    average = np.ones(count, np.float32)
    coat_average_fresnel = np.zeros((count, 3), np.float32)
    # one per material (and level), not per ray; the tables are cached by alpha and IOR
    jobs = [(row, row, alpha[row]) for row in rows]
    jobs += [(material, levels[material] + level, np.float32(roughness) ** 2)
             for material in with_levels for level, roughness in enumerate(np.linspace(0, 1, bsdf.ROUGHNESS_LEVELS))]
    for material, row, a in jobs:
        a = max(float(a), 1e-4)
        tables[row, :, bsdf.LOBE_ENERGY] = optics.ggx_albedo(grid, a)
        tables[row, :, bsdf.LOBE_EDGE] = optics.ggx_schlick_edge_albedo(grid, a)
        average[row] = optics.ggx_average_albedo(a)
        if coated[material]:
            tables[row, :, bsdf.LOBE_LAYER] = optics.ggx_dielectric_albedo(grid, a, materials.coat_ior[material],
                                                                          schlick)
            fresnel = optics.fresnel_dielectric_average(float(materials.coat_ior[material]), schlick)
            coat_average_fresnel[row] = np.clip(fresnel * materials.specular_color[material], 0.0, 1.0)
        if glass[material]:
            # rough glass: its albedo from either side (Cycles scales its lobes by 1 / E)
            ior = float(materials.ior[material, 0])
            tables[row, :, bsdf.LOBE_GLASS_FRONT] = optics.ggx_glass_albedo(grid, a, ior, schlick)
            tables[row, :, bsdf.LOBE_GLASS_BACK] = optics.ggx_glass_albedo(grid, a, 1.0 / ior, schlick)
    return grid.astype(np.float64), tables, levels, average, coat_average_fresnel, bool(len(rows) or len(with_levels))


def _pixel_footprint(camera):
    """(base, spread): a pixel's world-space size at a point is about base + spread x its distance from the
    camera (the fitted sensor over the larger image side; orthographic cameras: base alone). Material
    programs take it as the step of Bump's finite differences, where Cycles takes the ray differentials."""
    pixels = float(max(camera.width, camera.height))
    if camera.projection == PERSPECTIVE:
        return 0.0, camera.sensor_width / camera.lens / pixels
    return camera.ortho_scale / pixels, 0.0


class _Context:
    """Everything tiles share, computed once per render."""

    def __init__(self, scene, settings, accel=None):
        self.scene = scene
        self.settings = settings
        # accel: an Accelerator (or one with its interface) already built over scene.mesh (tracer.session)
        self.accel = Accelerator(scene.mesh) if accel is None else accel
        self.salt = 0
        mesh, materials = scene.mesh, scene.materials
        finite = mesh.vertices[np.all(np.isfinite(mesh.vertices), axis=1)]
        points = np.concatenate([finite.astype(np.float64), scene.camera.matrix[None, :3, 3]])
        diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if len(points) > 1 else 1.0
        # Secondary rays start off their surface by a share of the triangle's size (OFFSET_SHARE:
        # hits.triangle_offsets) plus a share of the hit point's magnitude for float32 rounding far from the
        # origin. Both scale with the scene, so the same scene at 1e-3 or 1e3 renders alike. The same share of
        # the scene's size (offset_scene) is left only as the step of transparent shadows past a surface.
        self.offset_scene = float(np.float32(max(diagonal, 1e-30) * OFFSET_SHARE))
        self.offset_relative = 4e-6
        self.cancel_event = threading.Event()
        schlick = settings.fresnel == "SCHLICK"
        # an sRGB-encoded world image is decoded once for its mean and its importance sampling
        # a world its Ray Visibility hides from diffuse rays lights no diffuse surface (as in Cycles)
        lights_diffuse = bool(scene.world.visibility & VISIBLE_DIFFUSE)
        world_image = linear_world_image(scene.world) if scene.world.has_image and lights_diffuse else None
        ambient = world_average(scene.world, world_image) if lights_diffuse else np.zeros(3, np.float32)
        env_sampling = settings.env_samples > 0 and bool(np.any(ambient > 0))
        sampler = EnvironmentSampler(scene.world, world_image) if env_sampling and scene.world.has_image else None
        self.image_world = sampler is not None
        # the material programs, and per material the channels its program computes (what its constants do not
        # show: the flags below must count them)
        self.programs = programs.tables(scene)
        self.has_programs = programs.has_programs(self.programs)
        channels = programs.program_channels(scene)
        self.program_channels = channels
        bits = programs.CHANNEL_BIT
        has_emission = bool(np.any(materials.emission > 0) or np.any(channels & shading.EMISSION_BITS))
        emitters, radiance, area_pdf = _emitters(scene, channels) if has_emission else (None, None, None)
        if radiance is None:
            radiance, area_pdf = np.zeros((materials.count, 3), np.float32), np.zeros(materials.count, np.float32)
        grid, tables, levels, average, coat_average_fresnel, rough_lobes = _lobe_tables(materials, schlick, channels)
        self.surface_table = surface_table(materials)
        material_table = bsdf.MaterialTable(self.surface_table, grid, tables, levels, average, coat_average_fresnel,
                                            area_pdf, radiance, np.ascontiguousarray(channels, np.int32))
        # a smooth triangle's shadow rays start on its smooth surface (the terminator patch) where that can
        # lie more than a 20th of their offset off the facet
        offsets, least_offsets = triangle_offsets(mesh, OFFSET_SHARE, self.offset_relative)
        geometry = Geometry(mesh.vertices, mesh.triangles, mesh.normals, mesh.material_index,
                            curved_triangles(mesh, 0.05 * least_offsets), offsets)
        self.tables = shading.SceneTables(geometry, material_table, light_table(scene.lights),
                                          emitters or _no_emitters(), world_table(scene.world, sampler))
        has_alpha = bool(np.any(materials.transparent_color > 0) or np.any(channels & bits["transparent_color"]))
        self.has_alpha = has_alpha
        self.footprint = _pixel_footprint(scene.camera)
        self.params = shading.Params(
            self.offset_scene, self.offset_relative, schlick, settings.shadows, env_sampling,
            tuple(float(c) for c in ambient), has_emission, emitters is not None, has_alpha,
            rough_lobes, not has_alpha and settings.shadows, settings.min_contribution, settings.max_depth,
            settings.light_samples, settings.glossy_samples, settings.env_samples,
            _deep_world_samples(settings.env_samples, self.image_world), self.image_world, settings.samples ** 2,
            settings.bump_shadowing == "CUBIC", roulette=settings.roulette, **TECHNIQUES)
        lights = self.tables.lights
        # some ray can see a light with a size (Cycles' lights are seen by glossy and transmission rays)
        self.lamps_visible = bool(np.any(lights.soft & (lights.visibility != 0)))
        self.camera = camera_table(scene.camera, settings.filter_width)
        self.camera_position = tuple(float(c) for c in scene.camera.matrix[:3, 3])
        self.forward = tuple(float(c) for c in -scene.camera.matrix[:3, 2])
        transmissive = (materials.transmission_weight > 0) | ((channels & bits["transmission_weight"]) != 0)
        self.spawn_bound = _spawn_bound(materials, settings.glossy_samples, channels)
        self.probe_ids, self.probe, self.probed = opaque_near_glass(mesh, transmissive, offsets, self.offset_relative)
        self._workspaces = threading.local()

    def with_camera(self, camera):
        """A context sharing everything with this one but the camera (an interactive view that moves): the
        ray offsets keep the scene size they were computed with, camera position included."""
        ctx = copy.copy(self)
        ctx.scene = dataclasses.replace(self.scene, camera=camera)
        ctx.camera = camera_table(camera, self.settings.filter_width)
        ctx.camera_position = tuple(float(c) for c in camera.matrix[:3, 3])
        ctx.forward = tuple(float(c) for c in -camera.matrix[:3, 2])
        ctx.cancel_event = threading.Event()
        return ctx

    def workspace(self):
        """The calling thread's _Workspace."""
        workspace = getattr(self._workspaces, "workspace", None)
        if workspace is None:
            workspace = self._workspaces.workspace = _Workspace()
        return workspace

    def pass_params(self, light_samples, env_samples, glossy_samples, strata):
        """The Params and Strata of a pass with this budget per camera sample and `strata` camera samples
        per pixel stratified jointly."""
        deep = _deep_world_samples(env_samples, self.image_world)
        params = self.params._replace(light_samples=light_samples, env_samples=env_samples, deep_env_samples=deep,
                                      glossy_samples=glossy_samples, strata=strata)

        def table(per_sample):
            return sampling.joint_tables(strata, max(per_sample, 1))

        def world(samples):
            by_image = samples // 2 if self.image_world else 0
            return table(samples - by_image), table(by_image)

        world_cosine, world_image = world(env_samples)
        deep_cosine, deep_image = world(deep)
        strata_tables = shading.Strata(table(light_samples * light_samples), table(1), world_cosine, deep_cosine, world_image,
                                       deep_image, table(glossy_samples), table(1))
        return params, strata_tables

    def shadow_bound(self, params):
        """The most shadow rays one hit adds in a pass with these params."""
        per_light = params.light_samples ** 2
        soft = self.tables.lights.soft
        lamps = int(np.sum(np.where(soft & (per_light * params.strata > 1), per_light, 1)))
        emitters = per_light if params.has_emitters else 0
        world = max(params.env_samples, params.deep_env_samples) if params.env_sampling else 0
        return lamps + emitters + world

    def check_cancel(self):
        if self.cancel_event.is_set():
            raise RenderCancelled()


def _spawn_bound(materials, glossy_samples, channels):
    """(M,) int64: the most rays a hit on each material sends on: its reflection (Glossy Samples of them
    where rough), a refraction per colour channel where dispersive, one through alpha. A material with a
    program gets the most any hit can (its channels vary from hit to hit)."""
    rays = max(glossy_samples, 1)
    reflects = ((materials.mirror_color.max(axis=1) > 0) | (materials.coat_weight > 0) | (materials.metal_weight > 0)
                | (materials.transmission_weight * materials.glass_reflection > 0))
    dispersive = (materials.ior != materials.ior[:, :1]).any(axis=1)
    # rough glass refracts about each of its reflection rays' microfacets
    rough = (materials.roughness.astype(np.float32) ** 4 > bsdf.SHARP_ALPHA2) | (channels != 0)
    refracts = np.where(materials.transmission_weight > 0, np.where(dispersive, 3, 1) * np.where(rough, rays, 1), 0)
    bound = reflects * rays + refracts + (materials.transparent_color.max(axis=1) > 0)
    return np.where(channels != 0, rays + 3 * rays + 1, bound).astype(np.int64)


def _deep_world_samples(samples, image):
    """World rays per diffuse hit below a specular bounce, for World Samples `samples` at camera hits: a
    quarter of them (at least one, two for an HDRI: _fewest_world_samples), as glossy rays go from Glossy
    Samples to one there: those hits are many per camera sample, each a share of its pixel, and the pixel's
    samples together stratify them."""
    return max(samples // 4, _fewest_world_samples(samples, image))


def _fewest_world_samples(samples, image):
    """The fewest world rays a hit takes, at most World Samples `samples`: one, or for an HDRI (image) two,
    one per sampling technique, so that its sun is still found."""
    return min(samples, 2 if image else 1)


def _program_surface(ctx, triangle, weights, wo, channels):
    """Surface rows (m, SURFACE_WIDTH) at points of triangles (m,) with barycentric weights (m, 3), seen from
    unit directions wo (m, 3) (an emitter's drawn points, a probe's or a shadow ray's hits): their materials'
    constants, with the given channels of material programs computed there."""
    mesh = ctx.scene.mesh
    triangle = np.ascontiguousarray(triangle, np.int32)
    material = np.take(mesh.material_index, triangle)
    surface = np.take(ctx.surface_table, material, axis=0)
    corners = np.take(mesh.vertices, np.take(mesh.triangles, triangle, axis=0), axis=0)
    position = np.einsum("nc,ncd->nd", weights, corners).astype(np.float32)
    geometric = optics.normalize(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
    front = optics.dot(wo, geometric) > 0
    side = np.where(front, np.float32(1), np.float32(-1))
    geometric = optics.scale_rows(geometric, side)
    normal = np.einsum("nc,ncd->nd", weights, np.take(mesh.normals, triangle, axis=0))
    normal = optics.scale_rows(optics.normalize(np.nan_to_num(normal)), side)
    programs.evaluate(ctx.programs, material, triangle, weights, position, normal, geometric, wo, front,
                      np.zeros(len(triangle), np.float32), surface, channels)
    return surface


def _program_emission(ctx, triangle, weights, wo):
    """(m, 3) float32 radiance emitted (emission x alpha) at such points of materials with programs."""
    surface = _program_surface(ctx, triangle, weights, wo, shading.EMISSION_BITS)
    emission = COLUMN["emission"]
    return np.ascontiguousarray(surface[:, emission:emission + 3] * surface[:, COLUMN["alpha"], None], np.float32)


def _run_programs(ctx, rays, rows, hits, count, surfaces):
    """The material programs of hits [0, count) of rays rows (their surface rows, filled with constants, take
    what the programs compute)."""
    n = slice(0, count)
    position = hits.position[n]
    wo = -np.take(rays.direction, rows, axis=0)
    distance = np.sqrt(optics.dot(position - np.float32(ctx.camera_position), position - np.float32(ctx.camera_position)))
    footprint = (ctx.footprint[0] + ctx.footprint[1] * distance).astype(np.float32)
    programs.evaluate(ctx.programs, hits.material[n], hits.triangle[n], hits.weights[n], position, hits.smooth[n],
                      hits.geometric[n], wo, hits.front[n], footprint, surfaces[n])


class _Workspace:
    """One thread's scratch arrays for a render: the hit batch, surface rows and queues, grown as needed and
    reused from chunk to chunk and tile to tile. Fresh arrays of a queue's size cost the kernel a page
    fault per 4 KB on first touch: measured, a shadow ray's queue push took 44 ns into new memory and 22 ns
    into memory written before."""

    def __init__(self):
        self.hits = hit_batch(HIT_CHUNK)
        self.surfaces = np.empty((HIT_CHUNK, SURFACE_WIDTH), np.float32)
        self.cursor = np.zeros(4, np.int64)
        self._pools = {}

    def queue(self, name, make, count):
        """The first `count` rows of this thread's queue `name` (made by make(capacity))."""
        pool = self._pools.get(name)
        if pool is None or len(pool.sample) < count:
            pool = self._pools[name] = make(max(count, int(1.25 * len(pool.sample)) if pool is not None else count))
        return queues.head(pool, count)


def _program_transparency(ctx, shadows, active, triangle, u, v):
    """(n, 3) float32: the transparent colour material programs compute where shadow rays active (n,) cross
    triangles (n,) (-1 none) at barycentrics u, v; zeros where no program computes it."""
    transparency = np.zeros((len(active), 3), np.float32)
    if not ctx.has_programs:
        return transparency
    bit = programs.CHANNEL_BIT["transparent_color"]
    crossed = np.flatnonzero(triangle >= 0)
    crossed = crossed[(ctx.program_channels[ctx.scene.mesh.material_index[triangle[crossed]]] & bit) != 0]
    if len(crossed):
        weights = np.stack([1.0 - u[crossed] - v[crossed], u[crossed], v[crossed]], axis=1).astype(np.float32)
        column = COLUMN["transparent_color"]
        transparency[crossed] = _program_surface(ctx, triangle[crossed], weights,
                                                 -shadows.direction[active[crossed]], bit)[:, column:column + 3]
    return transparency


def _probe_emission(ctx, probes, triangle, u, v):
    """(n, 3) float32: the emission material programs compute where probes found triangles (-1 none) at
    barycentrics u, v; zeros where no program computes it."""
    radiance = np.zeros((len(triangle), 3), np.float32)
    if not ctx.has_programs:
        return radiance
    found = np.flatnonzero(triangle >= 0)
    found = found[(ctx.program_channels[ctx.scene.mesh.material_index[triangle[found]]] & shading.EMISSION_BITS) != 0]
    if len(found):
        weights = np.stack([1.0 - u[found] - v[found], u[found], v[found]], axis=1).astype(np.float32)
        radiance[found] = _program_emission(ctx, triangle[found], weights, -probes.direction[found])
    return radiance


def _test_shadows(ctx, shadows, count, film, counts):
    """Trace shadow rays [0, count) and add the light of those that get through to the film.

    Every surface blocks except materials that let light through (Transparent BSDF, Principled Alpha),
    which pass their transparent colour (Cycles' transparent shadows); glass blocks, as Cycles' direct
    light does with caustics off.
    """
    if not count:
        return
    ctx.check_cancel()
    counts["shadow_rays"] += count
    shadows = queues.head(shadows, count)
    if not ctx.has_alpha:
        blocked = ctx.accel.occluded(shadows.origin, shadows.direction, shadows.tmax)
        shading.add_unblocked(shadows, count, blocked, film)
        return
    transmittance = np.ones((count, 3), np.float32)
    active = np.arange(count)
    for _ in range(TRANSPARENT_LAYERS):
        if not len(active):
            break
        triangle, t, u, v, _ = ctx.accel.intersect(shadows.origin[active], shadows.direction[active],
                                                   shadows.tmax[active])
        still = np.empty(len(active), np.bool_)
        transparency = _program_transparency(ctx, shadows, active, triangle, u, v)
        shading.pass_through(ctx.tables.geometry, ctx.tables.materials, shadows, active, triangle, t,
                             2.0 * ctx.offset_scene, transparency, transmittance, still)
        active = active[still]
    transmittance[active] = 0.0
    shading.add_transmitted(shadows, count, transmittance, film)


def _trace(ctx, x, y, samples, salt, params, strata_tables, counts, passes, recorder=None):
    """Trace the samples x samples camera samples of each pixel (x[i], y[i]) (m,) to completion.

    Returns per-sample color (n, 3) float64, coverage (n,), and, when passes, depth (n,) and the
    primary shading normal (n, 3). recorder (tracer.raytree, one pixel's ray tree): picks the camera ray and
    gives every ray its own film row, between the stages below; None (every render) changes nothing.
    """
    settings = ctx.settings
    per_pixel = samples * samples
    count = len(x) * per_pixel
    workspace = ctx.workspace()
    rays = workspace.queue("rays0", queues.ray_queue, count)
    camera_rays(ctx.camera, np.ascontiguousarray(x, np.int64), np.ascontiguousarray(y, np.int64), samples, salt,
                rays.origin, rays.direction, rays.tmax, rays.key, rays.group)
    rays.throughput.fill(1.0)
    rays.escape.fill(1.0)
    rays.sampled.fill(0.0)
    rays.sample[:] = np.arange(count, dtype=np.int32)
    rays.depth.fill(0)
    rays.camera.fill(True)
    rays.cover.fill(1.0)
    rays.stratum[:] = rays.sample % per_pixel
    rays.absorption.fill(0.0)
    rays.kind.fill(queues.RAY_CAMERA)
    rays.sharp.fill(True)
    film = np.zeros((count, 3), np.float64)
    coverage = np.zeros(count, np.float64)
    depth = np.full(count, BACKGROUND_DEPTH, np.float64) if passes else np.zeros(1)
    normal = np.zeros((count, 3), np.float32) if passes else np.zeros((1, 3), np.float32)
    if recorder is not None:
        rays, film, coverage = recorder.start(rays)
    counts["primary_rays"] += count
    shadows = workspace.queue("shadows", queues.shadow_queue, HIT_CHUNK * max(ctx.shadow_bound(params), 1))
    probes = workspace.queue("probes", queues.probe_queue, HIT_CHUNK * (
        params.light_samples ** 2 if params.cosine_rays and params.has_emitters else 1))
    # points drawn on emitters with programmed emission: as many as their shadow rays
    emitted = workspace.queue("emitted", queues.emitted_queue, HIT_CHUNK * params.light_samples ** 2
                              if params.has_emitters and ctx.has_programs else 1)
    hits, surfaces, cursor = workspace.hits, workspace.surfaces, workspace.cursor
    tables = ctx.tables
    for iteration in range(settings.max_depth + 1 + TRANSPARENT_LAYERS):
        if not len(rays.sample):
            break
        ctx.check_cancel()
        if iteration:
            counts["secondary_rays"] += len(rays.sample)
        triangle, t, u, v, raw_normal = ctx.accel.intersect(rays.origin, rays.direction, rays.tmax)
        if ctx.probe is not None:
            prefer_opaque(ctx.probe_ids, ctx.probe, ctx.probed, tables.geometry.offset,
                          ctx.offset_relative, rays.origin, rays.direction, triangle, t, u, v, raw_normal)
        if ctx.lamps_visible:
            # rays that meet a light with a size end there (triangle -2)
            shading.lamps_in_view(tables.lights, params, rays, triangle, t, film, coverage)
        if recorder is not None:
            recorder.intersected(rays, triangle, t)
        shading.escaped(tables.world, rays, np.flatnonzero(triangle == -1), film, coverage, settings.film_transparent)
        hit = np.flatnonzero(triangle >= 0)
        # the next bounce's queue (the other of the two), sized for the most the hits can send on
        spawned = workspace.queue("rays1" if iteration % 2 == 0 else "rays0", queues.ray_queue, int(np.take(
            ctx.spawn_bound, np.take(tables.geometry.material_index, np.take(triangle, hit))).sum()))
        cursor[2] = 0
        for start in range(0, len(hit), HIT_CHUNK):
            rows = hit[start:start + HIT_CHUNK]
            n = len(rows)
            hit_points(tables.geometry, rays.origin, rays.direction, rows, triangle, t, u, v, raw_normal,
                       ctx.offset_relative, hits)
            bsdf.surface_rows(tables.materials, hits, n, surfaces)
            if ctx.has_programs:
                _run_programs(ctx, rays, rows, hits, n, surfaces)
            cursor[:2] = 0
            cursor[3] = 0
            shading.shade(tables, params, strata_tables, rays, rows, hits, surfaces, n, film, coverage,
                          passes and iteration == 0, depth, normal, ctx.camera_position, ctx.forward, shadows, probes,
                          spawned, emitted, cursor)
            shadow_count, probe_count, emitted_count = int(cursor[0]), int(cursor[1]), int(cursor[3])
            queues.check_fill(shadows, shadow_count, "shadow rays")
            queues.check_fill(probes, probe_count, "emitter probes")
            queues.check_fill(spawned, int(cursor[2]), "rays")
            queues.check_fill(emitted, emitted_count, "programmed emitter points")
            if emitted_count:
                drawn = queues.head(emitted, emitted_count)
                shading.apply_emitted(drawn, emitted_count, _program_emission(ctx, drawn.triangle, drawn.weights,
                                                                              -drawn.toward), shadows, film)
            if recorder is not None:
                recorder.shaded(params, strata_tables, rays, rows, hits, surfaces, n, shadows, shadow_count, probes,
                                probe_count)
            _test_shadows(ctx, shadows, shadow_count, film, counts)
            if probe_count:
                ctx.check_cancel()
                counts["shadow_rays"] += probe_count
                found = queues.head(probes, probe_count)
                triangle_found, found_t, found_u, found_v, found_normal = ctx.accel.intersect(
                    found.origin, found.direction, np.full(probe_count, np.inf, np.float32))
                shading.add_probes(tables, found, probe_count, triangle_found, found_t, found_u, found_v,
                                   found_normal, _probe_emission(ctx, found, triangle_found, found_u, found_v), film)
        rays = queues.head(spawned, int(cursor[2]))
        if recorder is not None:
            recorder.spawned(rays)
    return film, coverage, (depth if passes else None), (normal if passes else None)


def _needs_refining(sample_color, samples, threshold):
    """((pixels, 4) bool, (pixels,) bool): on which sides (-x, +x, -y, +y) pixels hold an edge, and which
    pixels adaptive supersampling refines (those with an edge and the uncertain ones), from their samples'
    colours (pixels, samples^2, 3) on the samples x samples film grid, in tone-mapped luminance L / (1 + L).

    A pixel is refined where its estimate is uncertain: the two halves of its samples (a checkerboard of the
    film grid, each half spread over the whole pixel and, by the joint strata, over every light and lobe)
    differ by more than threshold / 3 (their half-difference above threshold / 6), or where two of its
    samples differ by more than 8 x threshold, an edge however well the halves agree. Comparing single
    samples alone (the test before) fired on 63-66 % of the pixels of the noisy compare scenes, because one
    sample of jointly stratified light sees only its share of the light; the halves measure the error of the
    mean itself (measured: HDRI monkey 0.0145 -> 0.0141 FLIP with 29 % refined instead of 65 %, 28 % faster).
    The factors were 1/8 and 5 until 2026-12-17: at 5 x threshold the edge test still fired on noise (two
    samples of a glossy or HDRI-lit pixel 0.1 apart), not only on edges, whose sides differ by far more; at
    1/6 and 8 make compare's scenes refine 10-43 % fewer pixels at the same FLIP (docs/performance.md).
    With fewer than 4 x 4 samples the single-sample test stays.
    """
    luminance = _luminance(sample_color)
    mapped = luminance / (1.0 + luminance)
    contrast = mapped.max(axis=1) - mapped.min(axis=1)
    if mapped.shape[1] < 16:
        # Halves of fewer than 8 samples estimate the error too poorly (at Samples 2 they refined more
        # than single samples did): below Samples 4, any two samples more than threshold apart.
        edge = contrast > threshold
        return np.repeat(edge[:, None], 4, axis=1), edge
    edge = contrast > 8.0 * threshold
    cell = np.arange(mapped.shape[1])
    half = (cell % samples + cell // samples) % 2 == 0
    error = 0.5 * np.abs(mapped[:, half].mean(axis=1) - mapped[:, ~half].mean(axis=1))
    # The edge's sides: an edge among the samples of the half of the film grid towards -x, +x, -y, +y. The
    # neighbour there sees this pixel's half beside it through its filter's tail; an edge in the far half
    # (only the outermost column tried: far_checker 0.0074, missed) it does not.
    grid = mapped.reshape(len(mapped), samples, samples)       # [pixel, row (y), column (x)]
    h = samples // 2
    outer = (grid[:, :, :h], grid[:, :, -h:], grid[:, :h, :], grid[:, -h:, :])
    sides = np.stack([side.max(axis=(1, 2)) - side.min(axis=(1, 2)) > 8.0 * threshold for side in outer], axis=1)
    return sides, edge | (error > threshold / 6.0)


def _side_bits(sides):
    """(n,) uint8 from sides (n, 4) bool (-x, +x, -y, +y): bits 1, 2, 4, 8 (a byte per pixel of the frame)."""
    return (sides * np.array([1, 2, 4, 8], np.uint8)).sum(axis=1, dtype=np.uint8)


def _next_to(bits):
    """(h, w) bool: the pixels whose left, right, lower or upper neighbour holds an edge on the side towards
    them, from bits (h + 2, w + 2) uint8 (_side_bits) of the pixels and a border of one."""
    return ((bits[:-2, 1:-1] & 8) | (bits[2:, 1:-1] & 4) | (bits[1:-1, :-2] & 2) | (bits[1:-1, 2:] & 1)) != 0


def _ring_samples(adaptive_samples):
    """M: the M x M extra samples of a pixel next to an edge that needs none itself, for Adaptive Samples
    adaptive_samples: three quarters of them per axis (rounded up)."""
    return -(-3 * adaptive_samples // 4)


# What a render counts: rays by kind, and where the tiles' time went (thread-seconds: each tile runs on one
# thread) between the camera samples' pass and adaptive supersampling's, each with its time in Embree.
_COUNTS = ("primary_rays", "shadow_rays", "secondary_rays", "refined_pixels", "edge_neighbour_pixels",
           "adaptive_rays", "adaptive_primary_rays", "base_thread_seconds", "base_embree_thread_seconds",
           "adaptive_thread_seconds", "adaptive_embree_thread_seconds")


def _new_counts():
    return dict.fromkeys(_COUNTS, 0)


def _embree_thread_seconds(ctx):
    return ctx.accel.thread_seconds() + (ctx.probe.thread_seconds() if ctx.probe is not None else 0.0)


def _ray_total(counts):
    return counts["primary_rays"] + counts["shadow_rays"] + counts["secondary_rays"]


class _Partial:
    """A tile after its camera samples' pass, waiting for its adaptive supersampling (_adaptive_pass)."""

    def __init__(self, x0, y0, width, height, total, total_coverage, weight, refined, depth, normal, counts):
        self.x0, self.y0, self.width, self.height = x0, y0, width, height
        self.total, self.total_coverage, self.weight, self.refined = total, total_coverage, weight, refined
        self.depth, self.normal, self.counts = depth, normal, counts


def _adaptive(settings):
    """Whether adaptive supersampling can refine a pixel: it is on, and a pixel has two samples to compare (at
    Samples 1, the viewport's passes among them, a tile is done in one step and keeps no edge flags)."""
    return settings.adaptive_threshold > 0 and settings.adaptive_samples > 0 and settings.samples > 1


def _render_tile(ctx, x0, y0, width, height, region, edges=None):
    """Trace one tile of the frame; x0, y0 in full-frame pixels. Returns a TileResult, or with adaptive
    supersampling a _Partial, its pixels' edge sides (_needs_refining) written into edges (the region's pixels
    and a border of one around them), for _adaptive_pass once the tiles around it have theirs."""
    settings = ctx.settings
    passes = settings.depth_pass or settings.normal_pass
    spp = settings.samples * settings.samples
    pixels = width * height
    counts = _new_counts()
    adaptive = _adaptive(settings)
    # Whether a pixel next to the tile holds an edge decides whether the tile's pixel beside it is refined.
    # Inside the region the neighbouring tile says so from its own samples; beyond the region's side (inside
    # the frame) this tile traces a border of one pixel to know, so that no choice depends on where a tile
    # or the region ends. The border's colours are not kept.
    rx0, ry0, rx1, ry1 = region
    camera = ctx.scene.camera
    bx0 = x0 - 1 if adaptive and x0 == rx0 and x0 > 0 else x0
    by0 = y0 - 1 if adaptive and y0 == ry0 and y0 > 0 else y0
    bx1 = x0 + width + 1 if adaptive and x0 + width == rx1 and rx1 < camera.width else x0 + width
    by1 = y0 + height + 1 if adaptive and y0 + height == ry1 and ry1 < camera.height else y0 + height
    traced_width, traced_height = bx1 - bx0, by1 - by0
    index = np.arange(traced_width * traced_height)
    params, strata_tables = ctx.pass_params(settings.light_samples, settings.env_samples, settings.glossy_samples, spp)
    started, embree = time.perf_counter(), _embree_thread_seconds(ctx)
    color, coverage, depth, normal = _trace(ctx, bx0 + index % traced_width, by0 + index // traced_width,
                                            settings.samples, ctx.salt, params, strata_tables, counts, passes)
    counts["base_thread_seconds"] += time.perf_counter() - started
    counts["base_embree_thread_seconds"] += _embree_thread_seconds(ctx) - embree
    # the tile's own pixels among those traced
    inside = (slice(y0 - by0, y0 - by0 + height), slice(x0 - bx0, x0 - bx0 + width))
    traced_color = color.reshape(traced_height, traced_width, spp, 3)
    total = traced_color[inside].sum(axis=2).reshape(pixels, 3)
    total_coverage = coverage.reshape(traced_height, traced_width, spp)[inside].sum(axis=2).reshape(pixels)
    weight = np.full(pixels, spp, np.float64)
    depth = depth.reshape(traced_height, traced_width, spp)[inside].min(axis=2).astype(np.float32) \
        if settings.depth_pass else None
    normal = optics.normalize(normal.reshape(traced_height, traced_width, spp, 3)[inside].sum(axis=2)
                              .reshape(pixels, 3)).reshape(height, width, 3) if settings.normal_pass else None
    if not adaptive:
        return _tile_result(x0, y0, width, height, region, total, total_coverage, weight, depth, normal, counts)
    # Whitted's adaptive supersampling: where a pixel's samples disagree (edges, refractions, shadow
    # boundaries; the filter spreads them over 3 pixels, so they see the neighbours too), trace
    # adaptive_samples^2 more. Judged on tone-mapped luminance within each pixel.
    sides, refined = _needs_refining(traced_color.reshape(-1, spp, 3), settings.samples,
                                     settings.adaptive_threshold)
    edges[by0 - ry0 + 1:by1 - ry0 + 1, bx0 - rx0 + 1:bx1 - rx0 + 1] = _side_bits(sides).reshape(traced_height,
                                                                                            traced_width)
    return _Partial(x0, y0, width, height, total, total_coverage, weight,
                    refined.reshape(traced_height, traced_width)[inside], depth, normal, counts)


def _adaptive_pass(ctx, partial, region, edges):
    """Adaptive supersampling of a _Partial (the refined pixels, and those next to an edge: edges, as
    _render_tile wrote it, around this tile complete). Returns its TileResult."""
    settings = ctx.settings
    x0, y0, width, height = partial.x0, partial.y0, partial.width, partial.height
    counts, total, total_coverage, weight = partial.counts, partial.total, partial.total_coverage, partial.weight
    # a pixel next to one that holds an edge in its half beside it (the pixel's filter's tail reaches across
    # the edge, though its own samples may all have missed it) gets _ring_samples^2 more
    around = edges[y0 - region[1]:y0 - region[1] + height + 2, x0 - region[0]:x0 - region[0] + width + 2]
    near = _next_to(around) & ~partial.refined
    # The extra camera rays already spread light, world and glossy sampling over the pixel: each carries one
    # sample of each, keeping the rays per pixel in proportion.
    world = _fewest_world_samples(settings.env_samples, ctx.image_world)
    spp = settings.samples * settings.samples
    for chosen, per_axis, count in ((partial.refined, settings.adaptive_samples, "refined_pixels"),
                                    (near, _ring_samples(settings.adaptive_samples), "edge_neighbour_pixels")):
        refine = np.flatnonzero(chosen)
        per_pixel = per_axis * per_axis
        if not len(refine) or not per_pixel:
            continue
        counts[count] += len(refine)
        refined_params, refined_strata = ctx.pass_params(1, world, min(settings.glossy_samples, 1), per_pixel)
        refined_params = refined_params._replace(roulette=_refined_roulette(settings.roulette, spp, per_pixel))
        # In batches of at most ADAPTIVE_BATCH camera rays, so that a large tile's refined pixels do not hold
        # all their ray trees at once (samples are keyed by pixel: batching changes nothing else).
        per_batch = max(1, ADAPTIVE_BATCH // per_pixel)
        for first in range(0, len(refine), per_batch):
            batch = refine[first:first + per_batch]
            ctx.check_cancel()
            started, embree, rays = time.perf_counter(), _embree_thread_seconds(ctx), _ray_total(counts)
            color2, coverage2, _, _ = _trace(ctx, x0 + batch % width, y0 + batch // width, per_axis,
                                             sampling.ADAPTIVE, refined_params, refined_strata, counts, False)
            counts["adaptive_thread_seconds"] += time.perf_counter() - started
            counts["adaptive_embree_thread_seconds"] += _embree_thread_seconds(ctx) - embree
            counts["adaptive_rays"] += _ray_total(counts) - rays
            counts["adaptive_primary_rays"] += len(batch) * per_pixel
            total[batch] += color2.reshape(len(batch), per_pixel, 3).sum(axis=1)
            total_coverage[batch] += coverage2.reshape(len(batch), per_pixel).sum(axis=1)
            weight[batch] += per_pixel
    return _tile_result(x0, y0, width, height, region, total, total_coverage, weight, partial.depth, partial.normal,
                        counts)


def _refined_roulette(roulette, spp, extra):
    """Russian roulette's threshold for the `extra` samples adaptive supersampling adds to a pixel of `spp`:
    Roulette judges a ray by its share of the pixel, so in a pixel of spp + extra samples it ends the rays whose
    share is below what it ends among an unrefined pixel's spp, Roulette x (spp + extra) / spp (at most 1). A
    survivor then changes the pixel by no more than one among an unrefined pixel's samples does."""
    return min(roulette * (spp + extra) / spp, 1.0)


def _tile_result(x0, y0, width, height, region, total, total_coverage, weight, depth, normal, counts):
    combined = np.empty((height, width, 4), np.float32)
    combined[:, :, :3] = (total / weight[:, None]).reshape(height, width, 3)
    combined[:, :, 3] = (total_coverage / weight).reshape(height, width)
    result = TileResult(x0 - region[0], y0 - region[1], combined, counts=counts)
    result.depth, result.normal = depth, normal
    return result


# The share of a triangle's size that rays leaving it start off its surface (and of the scene's size that
# transparent shadows step past one).
OFFSET_SHARE = 2e-5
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

    Larger tiles mean larger batches, fewer calls per ray; small frames keep enough tiles to balance the
    threads (make compare's 480 x 270 ones were 10-30 % slower in 12 tiles of 128).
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


# How often render() asks cancel() while tiles run (seconds): an interactive view wants a stop within 50 ms.
CANCEL_POLL = 0.01


def render(scene, settings: Settings = None, progress=None, cancel=None, on_tile=None, region=None,
           keep_image=True, context=None, salt=0):
    """Render scene; see the module docstring.

    settings: overrides scene.settings. progress(fraction): called after each tile. cancel() -> bool:
    polled between tiles and while tiles run; True stops promptly and returns what was rendered with
    cancelled=True. on_tile(x, y, tile): each finished tile (offset inside the region), in the calling
    thread. region: (x0, y0, x1, y1) pixels of the full frame, bottom-up, exclusive ends; default whole.
    keep_image: False hands the pixels to on_tile only (the result's images are None), so that memory
    stays bounded by the tiles in flight: a caller that stores tiles itself (Blender) needs no second frame.
    context: a prepared context for this scene and settings (tracer.session.Session.context) instead of a new
    one. salt: a pass number; camera samples (and so every sample after them) of pass k are drawn apart from
    those of other passes, so that passes of one sample each add up to a smoother image (0: as always).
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
    ctx = _Context(scene, settings) if context is None else context
    ctx.salt = int(salt)
    ctx.cancel_event.clear()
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

    # With adaptive supersampling a tile is done in two steps: its camera samples, then (once the tiles beside
    # it have their camera samples too: whether their pixels hold an edge) its refinement. Ready refinements
    # go first, so that few tiles wait between the two.
    adaptive = _adaptive(settings)
    edges = np.zeros((height + 2, width + 2), np.uint8) if adaptive else None
    columns = len(range(x0, x1, tiles[0][2])) if tiles else 0
    sampled, waiting = set(), {}

    def ready(i):
        column = i % columns
        beside = [i - columns, i + columns] + ([i - 1] if column else []) + ([i + 1] if column + 1 < columns else [])
        return all(j in sampled for j in beside if 0 <= j < len(tiles))

    pending = iter(range(len(tiles)))
    with ThreadPoolExecutor(max_workers=threads) as pool:
        running = {}
        while True:
            while not cancelled and len(running) < 2 * threads:
                i = next((i for i in waiting if ready(i)), None)
                if i is not None:
                    running[pool.submit(_adaptive_pass, ctx, waiting.pop(i), region, edges)] = None
                    continue
                i = next(pending, None)
                if i is None:
                    break
                running[pool.submit(_render_tile, ctx, *tiles[i], region, edges)] = i
            if not running:
                break
            finished, _ = wait(running, timeout=CANCEL_POLL, return_when=FIRST_COMPLETED)
            for future in finished:
                i = running.pop(future)
                try:
                    result = future.result()
                except RenderCancelled:
                    continue
                if isinstance(result, _Partial):
                    sampled.add(i)
                    waiting[i] = result
                else:
                    finish(result)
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
