"""The wavefront Whitted integrator: tiles of camera rays, traced bounce by bounce as numpy batches.

For each tile: generate camera rays -> intersect -> escaped rays take the world -> shade the hits
(emission, ambient, one shadow ray per light) -> spawn reflection / refraction / pass-through rays
-> repeat until max_depth or the throughput is below min_contribution. Tiles run on a thread pool
(embreex and most numpy kernels release the GIL); each tile's random numbers come from its position,
so the image is the same bits whatever the thread count or order.
"""
from __future__ import annotations

import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np

from . import optics
from .accel import Accelerator
from .camera import pixel_samples, primary_rays
from .lights import illuminate
from .scene import (SUN, TEX_DIFFUSE, TEX_EMISSION, TEX_METAL, TEX_MIRROR, TEX_TRANSMISSION, SceneError,
                    Settings)
from .textures import sample_textures, world_average, world_radiance

# Alpha pass-through does not count towards max_depth (as Cycles counts transparent bounces apart);
# this many extra layers are followed at most.
TRANSPARENT_LAYERS = 16
# Cycles treats a lobe as a perfect mirror / refractor below this alpha^2 (alpha = roughness^2).
SHARP_ALPHA2 = 5e-7
BACKGROUND_DEPTH = 1e10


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
    __slots__ = ("origin", "direction", "tmax", "throughput", "pixel", "depth", "camera", "cover")

    def __init__(self, origin, direction, tmax, throughput, pixel, depth, camera, cover):
        self.origin = origin            # (n, 3) float32
        self.direction = direction      # (n, 3) float32 unit
        self.tmax = tmax                # (n,) float32
        self.throughput = throughput    # (n, 3) float32
        self.pixel = pixel              # (n,) int32 pixel inside the tile
        self.depth = depth              # (n,) int32 specular bounces so far
        self.camera = camera            # (n,) bool: reached straight from the camera (alpha pass-through only)
        self.cover = cover              # (n,) float32 share of the camera sample's coverage carried

    def __len__(self):
        return len(self.pixel)

    def take(self, index):
        return _Rays(*(getattr(self, name)[index] for name in self.__slots__))

    @staticmethod
    def concatenate(batches):
        batches = [b for b in batches if len(b)]
        if not batches:
            return None
        return _Rays(*(np.concatenate([getattr(b, name) for b in batches]) for name in _Rays.__slots__))


class _Context:
    """Everything tiles share, computed once per render."""

    def __init__(self, scene, settings):
        self.scene = scene
        self.settings = settings
        self.accel = Accelerator(scene.mesh)
        mesh = scene.mesh
        finite = mesh.vertices[np.all(np.isfinite(mesh.vertices), axis=1)]
        points = np.concatenate([finite.astype(np.float64), scene.camera.matrix[None, :3, 3]])
        diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if len(points) > 1 else 1.0
        # Secondary rays start this far off their surface: a fixed share of the scene's size, plus a
        # share of the hit point's magnitude for float32 rounding far from the origin. Both scale with
        # the scene, so the same scene at 1e-3 or 1e3 renders alike.
        self.offset_scene = np.float32(max(diagonal, 1e-30) * 2e-5)
        self.offset_relative = np.float32(4e-6)
        self.ambient = world_average(scene.world)
        self.materials = scene.materials
        self.has_textures = bool(np.any(scene.materials.texture >= 0))
        self.lights = scene.lights
        self.schlick = settings.fresnel == "SCHLICK"
        self.camera_position = scene.camera.matrix[:3, 3].astype(np.float32)
        self.cancel_event = threading.Event()
        self.has_emission = bool(np.any(scene.materials.emission > 0))
        # All material columns in one float32 table: one gather per bounce instead of one per field.
        m = scene.materials
        self.table = np.ascontiguousarray(np.concatenate([
            m.diffuse_color, m.specular_color, m.roughness[:, None], m.metal_color, m.metal_weight[:, None],
            m.mirror_color, m.coat_weight[:, None], m.coat_ior[:, None], m.transmission_weight[:, None],
            m.transmission_color, m.ior, m.emission, m.alpha[:, None]], axis=1), np.float32)

    def check_cancel(self):
        if self.cancel_event.is_set():
            raise RenderCancelled()


def _accumulate(target, pixel, values):
    """target[pixel] += values with repeated pixels summed; target (P, k), values (n, k)."""
    for k in range(target.shape[1]):
        target[:, k] += np.bincount(pixel, weights=values[:, k], minlength=len(target))


def _dielectric_fresnel(ctx, cos_theta, eta):
    if ctx.schlick:
        return optics.fresnel_dielectric_schlick(cos_theta, eta)
    return optics.fresnel_dielectric(cos_theta, eta)


def _ggx(cos_n_h, cos_n_i, cos_n_o, alpha):
    """GGX (Trowbridge-Reitz) D * G / (4 cos_i cos_o) with the separable Smith G; all (n,)."""
    a2 = alpha * alpha
    denominator = cos_n_h * cos_n_h * (a2 - 1.0) + 1.0
    distribution = a2 / (np.pi * denominator * denominator)

    def g1(cos):
        return 2.0 * cos / (cos + np.sqrt(a2 + (1.0 - a2) * cos * cos))

    return distribution * g1(cos_n_i) * g1(cos_n_o) / (4.0 * cos_n_i * cos_n_o)


def _lift_above(direction, normal, minimum=0.01):
    """Bend unit directions (n, 3) that lie below or on the plane of normal back above it."""
    below = optics.dot(direction, normal)
    bad = below < minimum
    if np.any(bad):
        fixed = direction[bad] + (minimum - below[bad])[:, None] * normal[bad]
        direction = direction.copy()
        direction[bad] = optics.normalize(fixed)
    return direction


def _max3(values):
    """Row-wise maximum of an (n, 3) array; much faster than values.max(axis=1) for three columns."""
    return np.maximum(np.maximum(values[:, 0], values[:, 1]), values[:, 2])


def _shade(ctx, rays, triangle, t, u, v, raw_normal, color, counts):
    """Shade a batch of hits; add their light to color (P, 3) and return the rays they spawn.

    Returns (spawned rays or None, shading normals (n, 3), hit positions (n, 3), alpha (n,)).
    """
    settings = ctx.settings
    mesh = ctx.scene.mesh
    n = len(rays)
    direction = rays.direction
    throughput = rays.throughput
    position = rays.origin + direction * t[:, None]
    wo = -direction

    # Face the geometric normal towards the incoming ray; its side says entering or leaving.
    geometric = optics.normalize(raw_normal)
    front = optics.dot(direction, geometric) < 0
    side = np.where(front, np.float32(1), np.float32(-1))[:, None]
    geometric *= side
    # Smooth shading: corner normals blended with Embree's barycentrics.
    weights = np.stack([1.0 - u - v, u, v], axis=1)
    shading = optics.normalize(np.nan_to_num(np.einsum("nc,ncd->nd", weights, mesh.normals[triangle]), copy=False))
    shading *= side
    cos_o = optics.dot(wo, shading)
    # A shading normal turned away from the viewer (or missing) would shade the hidden side: use the true one.
    unusable = np.flatnonzero(cos_o <= 1e-6)
    if len(unusable):
        shading[unusable] = geometric[unusable]
        cos_o[unusable] = optics.dot(wo[unusable], geometric[unusable])
    np.clip(cos_o, 0.0, 1.0, out=cos_o)

    material = mesh.material_index[triangle]
    row = ctx.table[material]
    diffuse, specular_tint, metal, mirror = row[:, 0:3], row[:, 3:6], row[:, 7:10], row[:, 11:14]
    tint, ior, emission = row[:, 17:20], row[:, 20:23], row[:, 23:26]
    roughness, metal_weight, coat_weight, coat_ior = row[:, 6], row[:, 10], row[:, 14], row[:, 15]
    transmission, alpha = row[:, 16], row[:, 26]
    if ctx.has_textures:
        texture = ctx.materials.texture[material]
        rows = np.flatnonzero(texture >= 0)
        if len(rows):
            uv = np.zeros((len(rows), 2), np.float32)
            generated = np.zeros((len(rows), 3), np.float32)
            if len(mesh.uvs):
                uv = np.einsum("nc,ncd->nd", weights[rows], mesh.uvs[triangle[rows]])
            if len(mesh.generated):
                generated = np.einsum("nc,ncd->nd", weights[rows], mesh.generated[triangle[rows]])
            rgb = sample_textures(ctx.scene.textures, texture[rows], uv, generated)[:, :3]
            mask = ctx.materials.texture_mask[material[rows]]
            for bit, target in ((TEX_DIFFUSE, diffuse), (TEX_METAL, metal), (TEX_MIRROR, mirror),
                                (TEX_TRANSMISSION, tint), (TEX_EMISSION, emission)):
                chosen = (mask & bit) != 0
                target[rows[chosen]] *= rgb[chosen]

    # Reflectance of every specular lobe together: they all share the one mirror direction.
    reflectance = mirror.copy()
    coat = np.zeros(n, np.float32)
    coated = np.flatnonzero(coat_weight > 0)
    if len(coated):
        coat[coated] = coat_weight[coated] * _dielectric_fresnel(ctx, cos_o[coated], coat_ior[coated])
        reflectance[coated] += coat[coated, None] * specular_tint[coated]
    metallic = np.flatnonzero(metal_weight > 0)
    if len(metallic):
        reflectance[metallic] += optics.fresnel_schlick(cos_o[metallic], metal[metallic]) * metal_weight[metallic, None]
    glass = np.flatnonzero(transmission > 0)
    if len(glass):
        # Entering or leaving is the side of the face the ray arrives on; eta inverts on the way out.
        eta = np.where(front[glass, None], ior[glass], 1.0 / ior[glass])
        glass_fresnel = np.empty((len(glass), 3), np.float32)
        glass_fresnel[:] = _dielectric_fresnel(ctx, cos_o[glass], eta[:, 0])[:, None]
        dispersive = np.flatnonzero((eta[:, 1] != eta[:, 0]) | (eta[:, 2] != eta[:, 0]))
        for channel in (1, 2) if len(dispersive) else ():
            glass_fresnel[dispersive, channel] = _dielectric_fresnel(ctx, cos_o[glass[dispersive]],
                                                                     eta[dispersive, channel])
        glass_weight = (transmission[glass, None] * alpha[glass, None]) * tint[glass]
        reflectance[glass] += glass_weight * glass_fresnel / alpha[glass, None].clip(1e-30)
    reflectance *= alpha[:, None]
    # The dielectric layer reflects what the diffuse base then does not get.
    diffuse *= (alpha * (1.0 - coat))[:, None]

    radiance = diffuse * ctx.ambient
    if ctx.has_emission:
        radiance += alpha[:, None] * emission
    radiance *= throughput

    offset = ctx.offset_scene + ctx.offset_relative * _max3(np.abs(position))
    lifted = position + geometric * offset[:, None]
    _direct_light(ctx, rays, position, lifted, offset, wo, cos_o, geometric, shading, diffuse, reflectance,
                  roughness, row, material, color, counts, front)
    _accumulate(color, rays.pixel, radiance)

    # Secondary rays.
    spawned = []
    minimum = settings.min_contribution
    deeper = rays.depth < settings.max_depth
    reflect_throughput = throughput * reflectance
    keep = np.flatnonzero(deeper & (_max3(reflect_throughput) >= minimum))
    if len(keep):
        direction_r = _lift_above(optics.reflect(wo[keep], shading[keep]), geometric[keep])
        spawned.append(_Rays(lifted[keep], direction_r, np.full(len(keep), np.inf, np.float32),
                             reflect_throughput[keep], rays.pixel[keep], rays.depth[keep] + 1,
                             np.zeros(len(keep), bool), np.zeros(len(keep), np.float32)))
    below = None
    if len(glass):
        below = position - geometric * offset[:, None]
        refract_weight = throughput[glass] * glass_weight * (1.0 - glass_fresnel)
        candidates = deeper[glass] & (_max3(refract_weight) >= minimum)
        dispersive_row = np.zeros(len(glass), bool)
        dispersive_row[dispersive] = True
        # Where the IOR differs per channel, each channel refracts on its own ray.
        groups = [(np.flatnonzero(candidates & ~dispersive_row), None)]
        if len(dispersive):
            groups += [(np.flatnonzero(candidates & dispersive_row), channel) for channel in range(3)]
        for local, channel in groups:
            if not len(local):
                continue
            weight = refract_weight[local]
            if channel is not None:
                single = np.zeros_like(weight)
                single[:, channel] = weight[:, channel]
                weight = single
            index = glass[local]
            direction_t, _, total_internal = optics.refract(wo[index], shading[index], eta[local, channel or 0])
            ok = np.flatnonzero(~total_internal & (_max3(weight) >= minimum))
            index, weight, direction_t = index[ok], weight[ok], direction_t[ok]
            if not len(index):
                continue
            direction_t = _lift_above(direction_t, -geometric[index])
            spawned.append(_Rays(below[index], direction_t, np.full(len(index), np.inf, np.float32),
                                 weight, rays.pixel[index], rays.depth[index] + 1,
                                 np.zeros(len(index), bool), np.zeros(len(index), np.float32)))
    through = np.flatnonzero(alpha < 1)
    if len(through):
        if below is None:
            below = position - geometric * offset[:, None]
        weight = throughput[through] * (1.0 - alpha[through])[:, None]
        ok = _max3(weight) >= minimum
        through, weight = through[ok], weight[ok]
        spawned.append(_Rays(below[through], direction[through], np.full(len(through), np.inf, np.float32),
                             weight, rays.pixel[through], rays.depth[through], rays.camera[through],
                             rays.cover[through] * (1.0 - alpha[through])))
    return _Rays.concatenate(spawned), shading, position, alpha


def _direct_light(ctx, rays, position, lifted, offset, wo, cos_o, geometric, shading, diffuse, reflectance,
                  roughness, row, material, color, counts, front):
    """Lambert and GGX highlight from every light, each behind one shadow ray; adds to color."""
    lights = ctx.lights
    if not lights.count:
        return
    glossy_alpha = roughness * roughness
    rough = (glossy_alpha * glossy_alpha > SHARP_ALPHA2) & (_max3(reflectance) > 0)
    responsive = np.flatnonzero(rough | (_max3(diffuse) > 0))
    if not len(responsive):
        return
    points = position[responsive]
    normal = shading[responsive]
    throughput = rays.throughput[responsive]
    response_diffuse = diffuse[responsive] * np.float32(1 / np.pi)
    rough_rows = np.flatnonzero(rough[responsive])
    origins, directions, distances, contributions, pixels = [], [], [], [], []
    for light in range(lights.count):
        to_light, distance, irradiance = illuminate(lights, light, points)
        cos_s = optics.dot(normal, to_light)
        lit = np.flatnonzero((cos_s > 0) & (optics.dot(geometric[responsive], to_light) > 0) & (_max3(irradiance) > 0))
        if not len(lit):
            continue
        response = response_diffuse[lit]
        if len(rough_rows):
            response = response + _highlight(ctx, lit, rough_rows, responsive, to_light, wo, normal, cos_s, cos_o,
                                             glossy_alpha, row, material, front)
        contribution = throughput[lit] * response * (irradiance[lit] * cos_s[lit, None])
        index = responsive[lit]
        if not ctx.settings.shadows:
            _accumulate(color, rays.pixel[index], contribution)
            continue
        origins.append(lifted[index])
        directions.append(to_light[lit])
        finite = np.isfinite(distance[lit])
        distances.append(np.where(finite, distance[lit] * (1 - 1e-4) - offset[index], 1e30).astype(np.float32))
        contributions.append(contribution)
        pixels.append(rays.pixel[index])
    if origins:
        ctx.check_cancel()
        origins = np.concatenate(origins)
        blocked = ctx.accel.occluded(origins, np.concatenate(directions), np.concatenate(distances))
        counts["shadow_rays"] += len(origins)
        visible = np.flatnonzero(~blocked)
        _accumulate(color, np.concatenate(pixels)[visible], np.concatenate(contributions)[visible])


def _highlight(ctx, lit, rough_rows, responsive, to_light, wo, normal, cos_s, cos_o, glossy_alpha, row, material,
               front):
    """GGX highlight (n_lit, 3) of the rough specular lobes for the lit subset of the responsive hits."""
    result = np.zeros((len(lit), 3), np.float32)
    rough_lit = np.flatnonzero(np.isin(lit, rough_rows, assume_unique=True))
    if not len(rough_lit):
        return result
    local = lit[rough_lit]                       # rows of the responsive subset
    hit = responsive[local]                      # rows of the whole batch
    direction = to_light[local]
    half = optics.normalize(direction + wo[hit])
    cos_h = np.clip(optics.dot(normal[local], half), 0.0, 1.0)
    cos_lh = np.clip(optics.dot(direction, half), 0.0, 1.0)
    r = row[hit]
    ior = np.where(front[hit, None], r[:, 20:23], 1.0 / r[:, 20:23])
    fresnel = (r[:, 14] * _dielectric_fresnel(ctx, cos_lh, r[:, 15]))[:, None] * r[:, 3:6] \
        + optics.fresnel_schlick(cos_lh, r[:, 7:10]) * r[:, 10, None] + r[:, 11:14] \
        + (r[:, 16, None] * r[:, 17:20]) * _dielectric_fresnel(ctx, cos_lh, ior[:, 0])[:, None]
    lobe = _ggx(cos_h, np.maximum(cos_s[local], 1e-6), np.maximum(cos_o[hit], 1e-6),
                np.maximum(glossy_alpha[hit], 1e-4))
    result[rough_lit] = (r[:, 26, None] * fresnel) * lobe[:, None]
    return result


def _render_tile(ctx, x0, y0, width, height, region):
    """Trace one tile of the frame; x0, y0 in full-frame pixels. Returns a TileResult."""
    settings = ctx.settings
    scene = ctx.scene
    spp = settings.samples * settings.samples
    rng = np.random.default_rng([0x57484954, x0, y0])
    px, py, pixel = pixel_samples(x0, y0, width, height, settings.samples, settings.filter_width, rng)
    origins, directions, tmax, forward = primary_rays(scene.camera, px, py)
    count = len(pixel)
    pixels = width * height
    rays = _Rays(origins.astype(np.float32), directions.astype(np.float32), tmax.astype(np.float32),
                 np.ones((count, 3), np.float32), pixel, np.zeros(count, np.int32), np.ones(count, bool),
                 np.ones(count, np.float32))
    color = np.zeros((pixels, 3), np.float64)
    coverage = np.zeros(pixels, np.float64)
    depth = np.full(pixels, BACKGROUND_DEPTH, np.float64) if settings.depth_pass else None
    normal = np.zeros((pixels, 3), np.float64) if settings.normal_pass else None
    counts = {"primary_rays": count, "shadow_rays": 0, "secondary_rays": 0}
    forward = forward.astype(np.float32)
    for iteration in range(settings.max_depth + 1 + TRANSPARENT_LAYERS):
        if rays is None or not len(rays):
            break
        ctx.check_cancel()
        if iteration:
            counts["secondary_rays"] += len(rays)
        triangle, t, u, v, raw_normal = ctx.accel.intersect(rays.origin, rays.direction, rays.tmax)
        missed = triangle < 0
        escaped = np.flatnonzero(missed)
        if len(escaped):
            light = world_radiance(scene.world, rays.direction[escaped]) * rays.throughput[escaped]
            if settings.film_transparent:
                light[rays.camera[escaped]] = 0
            else:
                coverage += np.bincount(rays.pixel[escaped], weights=rays.cover[escaped] * rays.camera[escaped],
                                        minlength=pixels)
            _accumulate(color, rays.pixel[escaped], light)
        hits = np.flatnonzero(~missed)
        if not len(hits):
            break
        hit_rays = rays.take(hits)
        rays, shading, position, alpha = _shade(ctx, hit_rays, triangle[hits], t[hits], u[hits], v[hits],
                                                raw_normal[hits], color, counts)
        camera = hit_rays.camera
        coverage += np.bincount(hit_rays.pixel, weights=hit_rays.cover * camera * alpha, minlength=pixels)
        if iteration == 0 and (depth is not None or normal is not None):
            if depth is not None:
                z = (position - ctx.camera_position) @ forward
                np.minimum.at(depth, hit_rays.pixel, z)
            if normal is not None:
                _accumulate(normal, hit_rays.pixel, shading)
    combined = np.empty((height, width, 4), np.float32)
    combined[:, :, :3] = (color / spp).reshape(height, width, 3)
    combined[:, :, 3] = (coverage / spp).reshape(height, width)
    result = TileResult(x0 - region[0], y0 - region[1], combined, counts=counts)
    if depth is not None:
        result.depth = depth.reshape(height, width).astype(np.float32)
    if normal is not None:
        result.normal = optics.normalize(normal).reshape(height, width, 3).astype(np.float32)
    return result


def tiles_of(region, tile_size):
    """Tiles (x0, y0, w, h) covering region (x0, y0, x1, y1), bottom row first."""
    x0, y0, x1, y1 = region
    return [(x, y, min(tile_size, x1 - x), min(tile_size, y1 - y))
            for y in range(y0, y1, tile_size) for x in range(x0, x1, tile_size)]


def render(scene, settings: Settings = None, progress=None, cancel=None, on_tile=None, region=None):
    """Render scene; see the module docstring.

    settings: overrides scene.settings. progress(fraction): called after each tile. cancel() -> bool:
    polled between tiles and while tiles run; True stops promptly and returns what was rendered with
    cancelled=True. on_tile(x, y, tile): each finished tile (offset inside the region), in the calling
    thread. region: (x0, y0, x1, y1) pixels of the full frame, bottom-up, exclusive ends; default whole.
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
    combined = np.zeros((height, width, 4), np.float32)
    depth = np.full((height, width), BACKGROUND_DEPTH, np.float32) if settings.depth_pass else None
    normal = np.zeros((height, width, 3), np.float32) if settings.normal_pass else None
    tiles = tiles_of(region, settings.tile_size)
    counts = {"primary_rays": 0, "shadow_rays": 0, "secondary_rays": 0}
    threads = settings.threads if settings.threads > 0 else (os.cpu_count() or 1)
    cancelled = False
    done = 0

    def finish(tile):
        nonlocal done
        h, w = tile.combined.shape[:2]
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
    stats["rays"] = counts["primary_rays"] + counts["shadow_rays"] + counts["secondary_rays"]
    stats["render_seconds"] = time.perf_counter() - started
    # Thread-seconds inside Embree spread over the threads that ran them: comparable with wall time.
    stats["embree_seconds"] = ctx.accel.seconds / min(threads, max(len(tiles), 1))
    stats["embree_thread_seconds"] = ctx.accel.seconds
    stats["dropped_triangles"] = ctx.accel.dropped
    stats["tiles"] = done
    stats["threads"] = threads
    return RenderResult(combined, depth, normal, region, cancelled, stats)
