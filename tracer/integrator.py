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
        self.uniform_ior = bool(np.all(scene.materials.ior == scene.materials.ior[:, :1]))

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


def _shade(ctx, rays, triangle, t, u, v, raw_normal, color, counts, first_hit):
    """Shade a batch of hits; add their light to color (P, 3) and return the rays they spawn."""
    settings = ctx.settings
    mesh = ctx.scene.mesh
    mats = ctx.materials
    n = len(rays)
    direction = rays.direction
    throughput = rays.throughput
    position = rays.origin + direction * t[:, None]
    wo = -direction

    geometric = optics.normalize(raw_normal)
    front = optics.dot(direction, geometric) < 0
    geometric = np.where(front[:, None], geometric, -geometric)

    # Smooth shading: corner normals blended with Embree's barycentrics.
    w0 = (1.0 - u - v)[:, None]
    corners = mesh.normals[triangle]
    shading = corners[:, 0] * w0 + corners[:, 1] * u[:, None] + corners[:, 2] * v[:, None]
    shading = optics.normalize(np.where(np.isfinite(shading), shading, 0))
    shading = np.where(front[:, None], shading, -shading)
    # A shading normal turned away from the viewer would shade the hidden side: use the true one.
    unusable = (optics.dot(shading, wo) <= 1e-6) | (optics.dot(shading, shading) < 0.5)
    shading[unusable] = geometric[unusable]

    material = mesh.material_index[triangle]
    diffuse = mats.diffuse_color[material]
    metal = mats.metal_color[material]
    mirror = mats.mirror_color[material]
    tint = mats.transmission_color[material]
    emission = mats.emission[material]
    alpha = mats.alpha[material]
    if ctx.has_textures:
        texture = mats.texture[material]
        textured = texture >= 0
        if np.any(textured):
            rows = np.flatnonzero(textured)
            uv = np.zeros((len(rows), 2), np.float32)
            generated = np.zeros((len(rows), 3), np.float32)
            weights = np.stack([w0[rows, 0], u[rows], v[rows]], axis=1)
            if len(mesh.uvs):
                uv = np.einsum("nc,ncd->nd", weights, mesh.uvs[triangle[rows]])
            if len(mesh.generated):
                generated = np.einsum("nc,ncd->nd", weights, mesh.generated[triangle[rows]])
            rgba = sample_textures(ctx.scene.textures, texture[rows], uv, generated)
            rgb = rgba[:, :3]
            mask = mats.texture_mask[material[rows]]
            diffuse, metal, mirror, tint, emission = (a.copy() for a in (diffuse, metal, mirror, tint, emission))
            for bit, target in ((TEX_DIFFUSE, diffuse), (TEX_METAL, metal), (TEX_MIRROR, mirror),
                                (TEX_TRANSMISSION, tint), (TEX_EMISSION, emission)):
                chosen = (mask & bit) != 0
                target[rows[chosen]] *= rgb[chosen]

    cos_o = np.clip(optics.dot(wo, shading), 0.0, 1.0)
    coat = mats.coat_weight[material] * _dielectric_fresnel(ctx, cos_o, mats.coat_ior[material])
    metal_weight = mats.metal_weight[material]
    metal_fresnel = optics.fresnel_schlick(cos_o, metal) * metal_weight[:, None]
    transmission = mats.transmission_weight[material]
    ior = mats.ior[material]
    # Entering or leaving is the side of the face the ray arrives on; eta inverts on the way out.
    eta = np.where(front[:, None], ior, 1.0 / ior)
    glass = transmission > 0
    glass_fresnel = np.zeros((n, 3), np.float32)
    if np.any(glass):
        for channel in range(3):
            glass_fresnel[glass, channel] = _dielectric_fresnel(ctx, cos_o[glass], eta[glass, channel])
    specular_tint = mats.specular_color[material]
    opaque = alpha[:, None]
    reflectance = opaque * (coat[:, None] * specular_tint + metal_fresnel + mirror
                            + (transmission[:, None] * glass_fresnel) * tint)
    # The dielectric layer reflects what the diffuse base then does not get.
    diffuse = opaque * diffuse * (1.0 - coat)[:, None]

    radiance = throughput * (opaque * emission + diffuse * ctx.ambient)

    # Direct light: one shadow ray per light and hit.
    offset = (ctx.offset_scene + ctx.offset_relative * np.abs(position).max(axis=1))[:, None]
    lifted = position + geometric * offset
    roughness = mats.roughness[material]
    glossy_alpha = roughness * roughness
    rough = (glossy_alpha * glossy_alpha > SHARP_ALPHA2) & (np.max(reflectance, axis=1) > 0)
    shadow_origin, shadow_direction, shadow_distance, shadow_light, shadow_index = [], [], [], [], []
    for light in range(ctx.lights.count):
        to_light, distance, irradiance = illuminate(ctx.lights, light, position)
        cos_s = optics.dot(shading, to_light)
        lit = (cos_s > 0) & (optics.dot(geometric, to_light) > 0) & (np.max(irradiance, axis=1) > 0)
        response = diffuse / np.pi
        if np.any(rough):
            half = optics.normalize(to_light + wo)
            cos_h = np.clip(optics.dot(shading, half), 0.0, 1.0)
            cos_lh = np.clip(optics.dot(to_light, half), 0.0, 1.0)
            specular = np.zeros((n, 3), np.float32)
            r = np.flatnonzero(rough & lit)
            if len(r):
                m = material[r]
                fresnel_h = (mats.coat_weight[m] * _dielectric_fresnel(ctx, cos_lh[r], mats.coat_ior[m]))[:, None] \
                    * specular_tint[r] + optics.fresnel_schlick(cos_lh[r], metal[r]) * metal_weight[r, None] \
                    + mirror[r] + transmission[r, None] * tint[r] * np.stack(
                        [_dielectric_fresnel(ctx, cos_lh[r], eta[r, c]) for c in range(3)], axis=1)
                lobe = _ggx(cos_h[r], np.maximum(cos_s[r], 1e-6), np.maximum(cos_o[r], 1e-6),
                            np.maximum(glossy_alpha[r], 1e-4))
                specular[r] = opaque[r] * fresnel_h * lobe[:, None]
            response = response + specular
        contribution = throughput * response * irradiance * np.maximum(cos_s, 0)[:, None]
        lit &= np.max(contribution, axis=1) > 0
        index = np.flatnonzero(lit)
        if not len(index):
            continue
        if not settings.shadows:
            _accumulate(color, rays.pixel[index], contribution[index])
            continue
        shadow_origin.append(lifted[index])
        shadow_direction.append(to_light[index])
        finite = np.isfinite(distance[index])
        shadow_distance.append(np.where(finite, distance[index] * (1 - 1e-4) - offset[index, 0], 1e30))
        shadow_light.append(contribution[index])
        shadow_index.append(index)
    if shadow_origin:
        ctx.check_cancel()
        origins = np.concatenate(shadow_origin)
        blocked = ctx.accel.occluded(origins, np.concatenate(shadow_direction), np.concatenate(shadow_distance))
        counts["shadow_rays"] += len(origins)
        visible = ~blocked
        _accumulate(color, rays.pixel[np.concatenate(shadow_index)][visible], np.concatenate(shadow_light)[visible])

    _accumulate(color, rays.pixel, radiance)

    # Secondary rays.
    spawned = []
    minimum = settings.min_contribution
    below = position - geometric * offset
    deeper = rays.depth < settings.max_depth
    reflect_throughput = throughput * reflectance
    keep = np.flatnonzero(deeper & (np.max(reflect_throughput, axis=1) >= minimum))
    if len(keep):
        direction_r = _lift_above(optics.reflect(wo[keep], shading[keep]), geometric[keep])
        spawned.append(_Rays(lifted[keep], direction_r.astype(np.float32), np.full(len(keep), np.inf, np.float32),
                             reflect_throughput[keep], rays.pixel[keep], rays.depth[keep] + 1,
                             np.zeros(len(keep), bool), np.zeros(len(keep), np.float32)))
    refract_weight = throughput * (opaque * transmission[:, None] * tint) * (1.0 - glass_fresnel)
    candidates = deeper & glass & (np.max(refract_weight, axis=1) >= minimum)
    if np.any(candidates):
        dispersive = ~np.all(eta == eta[:, :1], axis=1)
        # Where the IOR differs per channel, each channel refracts on its own ray.
        groups = [(np.flatnonzero(candidates & ~dispersive), None)]
        groups += [(np.flatnonzero(candidates & dispersive), channel) for channel in range(3)]
        for index, channel in groups:
            if not len(index):
                continue
            weight = refract_weight[index]
            if channel is not None:
                single = np.zeros_like(weight)
                single[:, channel] = weight[:, channel]
                weight = single
            direction_t, _, total_internal = optics.refract(wo[index], shading[index], eta[index, channel or 0])
            ok = ~total_internal & (np.max(weight, axis=1) >= minimum)
            index, weight, direction_t = index[ok], weight[ok], direction_t[ok]
            if not len(index):
                continue
            direction_t = _lift_above(direction_t, -geometric[index])
            spawned.append(_Rays(below[index], direction_t.astype(np.float32), np.full(len(index), np.inf, np.float32),
                                 weight.astype(np.float32), rays.pixel[index], rays.depth[index] + 1,
                                 np.zeros(len(index), bool), np.zeros(len(index), np.float32)))
    through = np.flatnonzero(alpha < 1)
    if len(through):
        weight = throughput[through] * (1.0 - alpha[through])[:, None]
        ok = np.max(weight, axis=1) >= minimum
        through = through[ok]
        spawned.append(_Rays(below[through], direction[through], np.full(len(through), np.inf, np.float32),
                             weight[ok].astype(np.float32), rays.pixel[through], rays.depth[through],
                             rays.camera[through], rays.cover[through] * (1.0 - alpha[through])))
    return _Rays.concatenate(spawned), shading, position, alpha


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
                                                raw_normal[hits], color, counts, iteration == 0)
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
