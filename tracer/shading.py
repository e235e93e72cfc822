"""Shading a bounce: what each hit adds to its camera sample, and the rays it sends on.

For every hit of a batch (hits.py's geometry, bsdf.py's surface row and lobes), one kernel pass: its
emission and (classic) ambient light go to the film at once; its light from lamps, from emissive triangles
and from the world becomes shadow rays (ShadowQueue) whose light reaches the film where Embree finds them
unblocked; its diffuse lobe's rays that look for emitters become probes (ProbeQueue); its reflection,
glossy, refraction and pass-through rays become the next bounce (RayQueue). The integrator traces the
queues between kernels.
"""
import math
from collections import namedtuple

import numpy as np

from . import bsdf, hits as hit_geometry, optics, queues, sampling, surface as columns, vector
from .bsdf import color
from .jit import device, kernel
from .lights import emitter_point, illuminate, light_pdf, meet_light
from .scene import VISIBLE_CAMERA, VISIBLE_GLOSSY, VISIBLE_TRANSMISSION
from .textures import world_map_uv, world_pdf, world_radiance1, world_radiance_uv, world_sample

SceneTables = namedtuple("SceneTables", "geometry materials lights emitters world")

Strata = namedtuple("Strata", "light light_deep world world_deep world_image world_image_deep glossy glossy_deep")
Strata.__doc__ = """The joint stratification tables (sampling.joint_tables) a pass uses, each (columns, rows,
column table, row table) for its count of camera samples per pixel and points per sample: light (Light
Samples^2: lamps, emitter points and emitter probes at hits with the first budget) and light_deep (one point
per sample, at the others), world and world_image (the world rays by the cosine
and by the image, at camera hits and below specular bounces), glossy (at camera hits and deeper)."""

Params = namedtuple("Params", "offset_scene offset_relative schlick shadows env_sampling ambient has_emission "
                              "has_emitters has_alpha rough_lobes cosine_rays min_contribution max_depth "
                              "light_samples glossy_samples env_samples deep_env_samples image_world strata "
                              "bump_cubic emission_mis closure_cut escape_uncut emitter_light roulette")
Params.__doc__ = """A pass's scalars: ray offsets; Fresnel (schlick), shadows; env_sampling (world light by rays,
else the classic ambient term of colour ambient); which kinds of work the scene has; the tree's limits; the
pass's budget per camera sample (Light Samples per axis, glossy rays at camera hits, world rays at camera
hits and below specular bounces, image_world: half of them drawn from the world image; strata: camera
samples per pixel stratified jointly); bump_cubic: the bump shadowing of Cycles before Blender 4.5
(bsdf.bump_shadowing); and switches of the estimators that tests turn to compare one
technique against another: emission_mis (0 balance heuristic, 1 glossy rays alone, 2 emitter shadow rays
alone), closure_cut, escape_uncut (the world and emitters seen by glossy rays keep the uncut weight),
emitter_light (the emitters' shadow rays and probes)."""

MIS_BALANCE, MIS_GLOSSY_ONLY, MIS_SHADOW_ONLY = 0, 1, 2
# tracer.programs.CHANNEL_BIT of the channels an emitter's radiance comes from (emission x alpha), and of
# what alpha lets through
_CHANNEL_NAMES = [name for name, _ in columns.CHANNELS]
EMISSION_BITS = (1 << _CHANNEL_NAMES.index("emission")) | (1 << _CHANNEL_NAMES.index("alpha"))
TRANSPARENT_BIT = 1 << _CHANNEL_NAMES.index("transparent_color")


@device
def lobe_normals(row, geometric, shading, smooth, cos_o, wo):
    """The normals a hit's lobes take, from its surface row and the hit's normals (hits.HitBatch: shading,
    smooth, cos_o; geometric facing the viewer wo): (smooth: diffuse light's, shading: the specular lobes',
    cos_o = wo.shading, bumped: a Normal Map or Bump moved the normal, correction: the material's Bump Map
    Correction is on)."""
    mapped = bsdf.color(row, columns.NORMAL)
    bumped = mapped[0] != 0.0 or mapped[1] != 0.0 or mapped[2] != 0.0
    if not row[columns.BUMP_CORRECTION] > 0.0:
        # Bump Map Correction off (Cycles' material setting): every lobe takes the normal as it is, the
        # mapped one or the interpolated one, not raised for specular lobes and without bump shadowing (one
        # turned away from the viewer still falls back to the facet's)
        if bumped:
            smooth = mapped
        shading = smooth
        cos_o = vector.dot(wo, shading)
        if not cos_o > 1e-6:
            shading = geometric
            cos_o = vector.dot(wo, geometric)
        return smooth, shading, min(max(cos_o, 0.0), 1.0), bumped, False
    if bumped:
        # a normal from the material's Normal Map or Bump: diffuse light takes it as it is (as Cycles'
        # diffuse closures, with its bump shadowing: bsdf.bump_shadowing against the interpolated
        # normal), specular rays bent so that the mirror direction stays above the surface
        shading = bsdf.valid_reflection_normal(geometric, wo, mapped)
        return mapped, shading, min(max(vector.dot(wo, shading), 0.0), 1.0), True, True
    return smooth, shading, cos_o, False, True


@device
def _add(film, sample, light):
    film[sample, 0] += light[0]
    film[sample, 1] += light[1]
    film[sample, 2] += light[2]


@device
def _shadow_share(params, shadow_pdf, glossy_pdf):
    """The balance heuristic's weight of a shadow ray's light that glossy rays can find too (pdfs times the
    rays drawn with them), or the switch of Params.emission_mis."""
    if params.emission_mis == MIS_GLOSSY_ONLY:
        return 0.0
    if params.emission_mis == MIS_SHADOW_ONLY:
        return 1.0
    return shadow_pdf / max(shadow_pdf + glossy_pdf, 1e-30)


@device
def _glossy_share(params, glossy_pdf, shadow_pdf):
    """The other side of _shadow_share: the weight of what a glossy ray finds that shadow rays sample too."""
    if params.emission_mis == MIS_GLOSSY_ONLY:
        return 1.0
    if params.emission_mis == MIS_SHADOW_ONLY:
        return 0.0
    return glossy_pdf / max(glossy_pdf + shadow_pdf, 1e-30)


@device
def _started(weight, sigma, direction, geometric, offset):
    """The weight of a ray that leaves a surface into an absorbing medium (sigma): it starts one ray offset
    off the surface, inside the medium already, so the offset's share of its path is taken here."""
    if sigma[0] <= 0.0 and sigma[1] <= 0.0 and sigma[2] <= 0.0:
        return weight
    length = offset / max(abs(vector.dot(direction, geometric)), 0.05)
    return (weight[0] * math.exp(-sigma[0] * length), weight[1] * math.exp(-sigma[1] * length),
            weight[2] * math.exp(-sigma[2] * length))


@device
def _channel(rgb, channel):
    """Colour rgb with only one channel kept."""
    return (rgb[0] if channel == 0 else 0.0, rgb[1] if channel == 1 else 0.0, rgb[2] if channel == 2 else 0.0)


@device
def _cosine_direction(normal, u, v):
    """A cosine-distributed unit direction about a unit normal."""
    radius = math.sqrt(u)
    cos_phi, sin_phi = vector.turn(v)
    return vector.to_world(normal, radius * cos_phi, radius * sin_phi, math.sqrt(max(1.0 - u, 0.0)))


# the share of its camera sample's weight a ray seen through sharp bounces carries to still get a camera hit's
# budget: at most one of a hit's sharp rays (their weights add up to at most 1)
FIRST_BUDGET_WEIGHT = 0.5


@device
def first_budget(depth, sharp, throughput):
    """Whether a hit takes a camera hit's budget of glossy and world rays (Glossy Samples, World Samples) and
    their tables, or the least (one glossy ray, a quarter of the world rays): camera hits do, and hits whose
    path from the camera has only sharp bounces (mirrors, clear glass) while the ray carries at least
    FIRST_BUDGET_WEIGHT of its sample's weight in some channel (a rough floor seen through a glass pane is
    what the pixel shows, as much as one seen directly). Below a glossy bounce the path's rays have split
    already: one each, as Cycles' single path."""
    return depth == 0 or (sharp and vector.max3(throughput) >= FIRST_BUDGET_WEIGHT)


# A lamp with a size at a diffuse hit that sends no glossy rays: where its light (from its centre, unblocked) is at
# least this share of all the lamps' there, Light Samples^2 shadow rays at hits with the first budget; below, one,
# from the table the deep hits use. One ray instead of nine triples that lamp's noise: under a tenth of the light,
# it stays under a third of the other lamps' (+5 % in quadrature). Where glossy rays leave the hit, they weigh
# the lamps they find against Light Samples^2 shadow rays (multiple importance sampling): every lamp keeps them.
LAMP_FULL_SHARE = 0.1


@device
def lamp_centre_light(lights, light, position, smooth, diffuse):
    """What light `light` brings a diffuse hit (its albedo `diffuse`) at position, smooth normal `smooth`, from
    its centre and unblocked (channels summed): the measure of its share, not a sample of it."""
    to_light, _, irradiance = illuminate(lights, light, position, False, 0.0, 0.0)
    cos_s = vector.dot(smooth, to_light)
    if not cos_s > 0.0:
        return 0.0
    return cos_s / math.pi * (diffuse[0] * irradiance[0] + diffuse[1] * irradiance[1] + diffuse[2] * irradiance[2])


# A uniform world's rays at a hit: where the world brings at least this share of the hit's unoccluded light (the
# world's and the lamps' and emitters' shadow rays' together), World Samples at hits with the first budget and a
# quarter of them at the others; where the lamps outshine it, a quarter (the deep hits' count and table) and one.
WORLD_FULL_SHARE = 0.25


@device
def world_counts(params, albedo, radiance, lamp_light):
    """Whether the world keeps a hit's count of rays (World Samples with the first budget, a quarter without),
    else it takes the next fewer (a quarter, one): always under an HDRI (its light depends on the direction);
    under a uniform world of radiance L, where albedo x L (the world's light at the hit were nothing in the
    way, channels summed) is at least WORLD_FULL_SHARE of it plus lamp_light, what the hit's shadow rays to
    lamps and emitters would bring unblocked. A dim world
    beside bright lamps adds little to the pixel, and so does its noise: its rays are spent where it lights
    the hit (a lamp's share counts unblocked: in the lamps' shadows the world keeps the fewer count, not none)."""
    if params.image_world:
        return True
    world = albedo[0] * radiance[0] + albedo[1] * radiance[1] + albedo[2] * radiance[2]
    return world >= WORLD_FULL_SHARE * (world + lamp_light)


@device
def light_points(params, first):
    """Shadow rays per hit to each light with a size, and emitter points (and probes): Light Samples^2 at hits
    with the first budget, one at the others (the pixel's camera samples stratify them jointly, as they do
    the deep hits' glossy and world rays)."""
    return params.light_samples * params.light_samples if first else 1


@device
def _light_ratio(params, first):
    """Light Samples^2 over a hit's light_points: what its glossy and refracted rays' `sampled` is scaled by,
    so that the lights and emitters they find (which weigh them against Light Samples^2 shadow rays) weigh
    them against the shadow rays their hit drew."""
    return params.light_samples * params.light_samples / light_points(params, first)


@device
def _roulette(params, weight, escape, key):
    """Russian roulette for a ray about to be sent on with `weight` and `escape` (what the light it finds
    directly is weighed by: more than `weight` where the closure cut lowered that): below Params.roulette in
    every channel of both it goes on with probability (their largest) / roulette, both divided by that
    probability (the mean is kept; a survivor carries at most 1 / roulette times what it carried), decided by
    its own key. Returns (kept, weight, escape)."""
    most = max(vector.max3(weight), vector.max3(escape))
    if most >= params.roulette:
        return True, weight, escape
    chance = most / params.roulette
    if sampling.uniform(key, sampling.ROULETTE, 0, 0) >= chance:
        return False, weight, escape
    return True, vector.scale(weight, 1.0 / chance), vector.scale(escape, 1.0 / chance)


@device
def _strata_rows(table, group, stratum, purpose, strata):
    """The rows of a Strata table (columns, rows, column table, row table) a sample reads for `purpose`."""
    columns_, rows_, _, _ = table
    return sampling.joint_rows(group, stratum, purpose, columns_, rows_, strata)


@device
def _point(table, at, purpose, key, k):
    """Point k of a sample's joint stratification (at: its _strata_rows), (u, v) float64."""
    columns_, rows_, column_table, row_table = table
    u, v = sampling.joint_point_at(at[0], at[1], purpose, key, k, columns_, rows_, column_table, row_table)
    return np.float64(u), np.float64(v)


@kernel
def shade(scene, params, strata, rays, rows, hits, surfaces, count, film, coverage, passes, depth_pass,
          normal_pass, camera_position, forward, shadows, probes, spawned, emitted, cursor):
    """Shade hits[0:count] of the rays rows[j] of `rays`, with their surface rows `surfaces`.

    Adds emission and ambient light to film (samples, 3) and coverage to coverage (samples,), records the
    first hit's depth and normal (passes), and appends shadow rays, emitter probes and the next bounce's
    rays to the queues at cursor[0], cursor[1], cursor[2] (the integrator sizes the queues for the most a
    hit can add). Points drawn on emitters whose program computes their emission go to `emitted` too
    (cursor[3]), with their shadow ray's row (or -1 without shadows): the integrator evaluates the program
    there and multiplies the ray's light by it (apply_emitted).
    """
    materials, lights, emitters, geometry = scene.materials, scene.lights, scene.emitters, scene.geometry
    per_light = params.light_samples * params.light_samples
    # the bump shadowing of the exporting Blender's Cycles (bsdf.bump_shadowing)
    bump_model = bsdf.BUMP_CUBIC if params.bump_cubic else bsdf.BUMP_MICROFACET
    schlick = params.schlick
    # the queues' fill counts in locals: a store into a queue could alias cursor's memory as far as LLVM
    # knows, and would make it reload the count after every ray
    n_shadows, n_probes, n_spawned, n_emitted = cursor[0], cursor[1], cursor[2], cursor[3]
    for j in range(count):
        r = rows[j]
        m = np.int64(hits.material[j])
        row = surfaces[j]
        position = vector.load(hits.position, j)
        geometric = vector.load(hits.geometric, j)
        shading = vector.load(hits.shading, j)
        smooth = vector.load(hits.smooth, j)
        cos_o = np.float64(hits.cos_o[j])
        front = hits.front[j]
        offset = np.float64(hits.offset[j])
        tri = np.int64(hits.triangle[j])
        direction = vector.load(rays.direction, r)
        wo = vector.neg(direction)
        throughput = vector.load(rays.throughput, r)
        escape = vector.load(rays.escape, r)
        sigma = vector.load(rays.absorption, r)
        if sigma[0] > 0.0 or sigma[1] > 0.0 or sigma[2] > 0.0:
            # the ray came through an absorbing medium: Beer-Lambert over its length
            length = vector.length(vector.sub(position, vector.load(rays.origin, r)))
            attenuation = (math.exp(-sigma[0] * length), math.exp(-sigma[1] * length), math.exp(-sigma[2] * length))
            throughput, escape = vector.mul(throughput, attenuation), vector.mul(escape, attenuation)
        sample, depth, stratum = np.int64(rays.sample[r]), np.int64(rays.depth[r]), np.int64(rays.stratum[r])
        key, group = rays.key[r], rays.group[r]
        alpha = np.float64(row[columns.ALPHA])
        interpolated = smooth
        smooth, shading, cos_o, bumped, correction = lobe_normals(row, geometric, shading, smooth, cos_o, wo)
        # what bump shadowing compares a mapped normal with: the interpolated normal, or with Bump Map
        # Correction off the facet's (only the light below it is rejected)
        model = bump_model if correction else bsdf.BUMP_UNCORRECTED
        reference = interpolated if correction else geometric
        lobes = bsdf.closure(materials, row, m, cos_o, front, schlick, params.rough_lobes)
        diffuse, reflectance = lobes.diffuse, lobes.reflectance

        if rays.camera[r]:
            coverage[sample] += rays.cover[r] * alpha
        if passes:
            depth_pass[sample] = vector.dot(vector.sub(position, camera_position), forward)
            vector.store(normal_pass, sample, shading)

        lifted = vector.madd(position, geometric, offset)
        curved = geometry.curved[tri]
        # the corners' weights, for the terminator patch of the shadow rays that need it (hits.shadow_origin)
        corners = (np.float64(hits.weights[j, 0]), np.float64(hits.weights[j, 1]), np.float64(hits.weights[j, 2]))
        diffusing = vector.max3(diffuse) > 0.0
        rough = lobes.rough and vector.max3(reflectance) > 0.0

        # what the hit sends on (below), decided here: its glossy rays find lights and emitters too, weighed
        # against the shadow rays by multiple importance sampling
        minimum = params.min_contribution
        deeper = depth < params.max_depth
        medium = vector.load(rays.absorption, r)
        transmission = np.float64(row[columns.TRANSMISSION])
        # rough glass reflects and refracts about the same microfacets (_rough_glass_rays); its reflection
        # is then not one of the other specular lobes'
        rough_glass = transmission > 0.0 and lobes.rough and params.glossy_samples > 0
        reflect_throughput = vector.mul(throughput, reflectance)
        if rough_glass:
            reflect_throughput = vector.sub(reflect_throughput, vector.mul(throughput, lobes.glass_reflectance))
        # (rays that carry nothing are not traced, also at Min Contribution 0)
        reflecting = deeper and vector.max3(reflect_throughput) > 1e-12 and vector.max3(reflect_throughput) >= minimum
        glossy = reflecting and lobes.rough and params.glossy_samples > 0
        # camera hits, and hits seen through sharp bounces that still carry most of their sample's weight,
        # take the camera hit's budget of glossy and world rays; the others, Cycles' one path, the least
        first = first_budget(depth, rays.sharp[r], throughput)
        glossy_count = 0
        if glossy or (rough_glass and deeper):
            glossy_count = params.glossy_samples if first else min(params.glossy_samples, 1)
        # shadow rays per light with a size and emitter points, and the table that stratifies them
        points = light_points(params, first)
        light_table = strata.light if first else strata.light_deep

        # the light the hit's shadow rays to lamps and emitters would bring if none were blocked (channel sum)
        lamp_light = 0.0
        if not params.env_sampling:
            _add(film, sample, vector.mul(vector.mul(diffuse, params.ambient), throughput))
        if params.has_emission:
            seen = vector.scale(vector.mul(color(row, columns.EMISSION), escape), alpha)
            drawn = np.float64(rays.sampled[r])
            # (no emitter shadow ray goes through a refraction lobe: what a refracted ray finds is all its own)
            if drawn > 0.0 and params.has_emitters and materials.area_pdf[m] > 0.0 \
                    and rays.kind[r] != queues.RAY_TRANSMISSION:
                # multiple importance sampling against the emitter shadow rays of the hit the glossy ray left
                # (the balance heuristic: n_g pdf_g / (n_g pdf_g + n_l pdf_l), pdf_l = area pdf x t^2 / cos_l)
                to_hit = vector.sub(position, vector.load(rays.origin, r))
                cos_l = abs(vector.dot(direction, geometric))
                point_pdf = materials.area_pdf[m] * vector.dot(to_hit, to_hit) / max(cos_l, 1e-6)
                seen = vector.scale(seen, _glossy_share(params, drawn, per_light * point_pdf))
            _add(film, sample, seen)

        # -- lamps: Lambert and the GGX highlight, behind shadow rays (N x N for lights with a size) --------
        if rough or diffusing or rough_glass:
            # a diffuse hit that sends no glossy ray (none weighs its light against the shadow rays'): the lamps'
            # light there from their centres, each lamp's share of which decides its count of shadow rays
            by_share = first and points > 1 and len(lights.kind) > 1 and diffusing and not rough and not rough_glass
            all_lamps = 0.0
            if by_share:
                for light in range(len(lights.kind)):
                    all_lamps += lamp_centre_light(lights, light, position, smooth, diffuse)
            for light in range(len(lights.kind)):
                soft = lights.soft[light] and per_light * params.strata > 1
                repeat = points if soft else 1
                table = light_table
                if soft and by_share and lamp_centre_light(lights, light, position, smooth, diffuse) \
                        < LAMP_FULL_SHARE * all_lamps:
                    repeat, table = 1, strata.light_deep
                share = 1.0 / repeat
                purpose = sampling.LIGHT + 16 * light
                at = _strata_rows(table, group, stratum, purpose, params.strata)
                for k in range(repeat):
                    u, v = 0.0, 0.0
                    if soft:
                        u, v = _point(table, at, purpose, key, k)
                    to_light, distance, irradiance = illuminate(lights, light, position, soft, u, v)
                    # like Cycles, only the shading normal decides what faces the light; the shadow ray (from
                    # the smooth surface) decides what reaches it
                    cos_s = vector.dot(smooth, to_light)
                    far_side = cos_s <= 0.0 and rough_glass and vector.dot(geometric, to_light) < 0.0
                    if not (cos_s > 0.0 or far_side) or vector.max3(irradiance) <= 0.0:
                        continue
                    if far_side:
                        # a lamp on the far side of rough glass, through its refraction lobe; the refracted
                        # rays find lamps with a size too: the balance heuristic between them
                        through, refracted_pdf = bsdf.rough_refraction(row, lobes, wo, shading, to_light, cos_o,
                                                                       schlick)
                        if soft and glossy_count and lights.visibility[light] & VISIBLE_TRANSMISSION:
                            shadow_pdf = points * light_pdf(lights, light, position, to_light, distance)
                            through = vector.scale(through, _shadow_share(params, shadow_pdf,
                                                                          glossy_count * refracted_pdf))
                        light_in = vector.mul(vector.mul(vector.scale(vector.mul(throughput, lobes.glass_tint),
                                                                      alpha * share), through), irradiance)
                        if vector.max3(light_in) <= 0.0:
                            continue
                    else:
                        response = vector.scale(diffuse, 1.0 / math.pi)
                        if bumped:
                            response = vector.scale(response,
                                                    bsdf.bump_shadowing(reference, smooth, to_light, True, model))
                        if rough and (not bumped
                                      or bsdf.bump_shadowing(reference, shading, to_light, False, model) > 0.0):
                            highlight = bsdf.highlight(row, lobes, to_light, wo, shading, cos_o, cos_s, front,
                                                       schlick)
                            if soft and glossy_count and lights.visibility[light] & VISIBLE_GLOSSY:
                                # the glossy rays see this light too: the balance heuristic against them
                                half = vector.normalize(vector.add(wo, to_light))
                                cos_h = min(max(vector.dot(shading, half), 1e-6), 1.0)
                                glossy_pdf = glossy_count * bsdf.drawn_pdf(cos_h, max(cos_o, 1e-6),
                                                                           lobes.alpha * lobes.alpha)
                                shadow_pdf = points * light_pdf(lights, light, position, to_light, distance)
                                highlight = vector.scale(highlight, _shadow_share(params, shadow_pdf, glossy_pdf))
                            response = vector.add(response, highlight)
                        light_in = vector.scale(vector.mul(vector.mul(throughput, response), irradiance),
                                                cos_s * share)
                    lamp_light += light_in[0] + light_in[1] + light_in[2]
                    if not params.shadows:
                        _add(film, sample, light_in)
                        continue
                    reach = distance * (1.0 - 1e-4) - offset if math.isfinite(distance) else 1e30
                    # through the glass from just below it; on the viewer's side from the smooth surface
                    origin = vector.madd(position, geometric, -offset) if far_side else hit_geometry.shadow_origin(
                        geometry, tri, front, corners, position, lifted, curved, geometric, smooth, to_light)
                    queues.push_shadow(shadows, n_shadows, origin, to_light, reach, light_in, sample)
                    n_shadows += 1

        # -- emissive triangles: points drawn by power, and the diffuse lobe's probes ------------------------
        glossy_emitters = rough and params.glossy_samples > 0
        if params.has_emitters and params.emitter_light and (diffusing or glossy_emitters):
            # the diffuse lobe's other half: cosine-distributed rays that find emitters (not behind alpha
            # surfaces, where shadow rays alone serve), so that a large or close emitter is not left to
            # points drawn by area
            if params.cosine_rays and diffusing:
                probe_weight = vector.scale(vector.mul(throughput, diffuse), 1.0 / points)
                at = _strata_rows(light_table, group, stratum, sampling.EMITTER_COSINE, params.strata)
                for k in range(points):
                    u, v = _point(light_table, at, sampling.EMITTER_COSINE, key, k)
                    toward = _cosine_direction(smooth, u, v)
                    weight = probe_weight
                    if bumped:
                        weight = vector.scale(weight, bsdf.bump_shadowing(reference, smooth, toward, True, model))
                    queues.push_probe(probes, n_probes, hit_geometry.shadow_origin(
                        geometry, tri, front, corners, position, lifted, curved, geometric, smooth,
                        toward), toward, weight,
                        vector.dot(smooth, toward), sample)
                    n_probes += 1
            at = _strata_rows(light_table, group, stratum, sampling.EMITTER, params.strata)
            for k in range(points):
                u, v = _point(light_table, at, sampling.EMITTER, key, k)
                chosen, point, s, t = emitter_point(emitters, u, v)
                to_point = vector.sub(point, position)
                distance = vector.length(to_point)
                toward = vector.scale(to_point, 1.0 / max(distance, 1e-30))
                cos_s = vector.dot(smooth, toward)
                cos_l = abs(vector.dot(vector.load(emitters.normal, chosen), toward))
                if not (cos_s > 0.0 and cos_l > 1e-6 and distance > 0.0):
                    continue
                emitter_material = emitters.material[chosen]
                area_pdf = np.float64(materials.area_pdf[emitter_material])
                # radiance x cos_s cos_l / (distance^2 pdf_area), shared by the points; pdf_l in solid angle
                point_weight = cos_s * cos_l / area_pdf / max(distance * distance, 1e-30) / points
                point_pdf = area_pdf * distance * distance / max(cos_l, 1e-6)
                response = vector.scale(diffuse, 1.0 / math.pi)
                if bumped:
                    response = vector.scale(response, bsdf.bump_shadowing(reference, smooth, toward, True, model))
                if params.cosine_rays:
                    # balance heuristic against the probes (as many per hit): pdf_l / (pdf_l + cos_s / pi)
                    response = vector.scale(response, point_pdf / (point_pdf + cos_s / math.pi))
                if glossy_emitters and (not bumped
                                        or bsdf.bump_shadowing(reference, shading, toward, False, model) > 0.0):
                    # the rough lobes' share, weighed against the glossy rays that could have found the point
                    half = vector.normalize(vector.add(wo, toward))
                    cos_h = min(max(vector.dot(shading, half), 1e-6), 1.0)
                    glossy_pdf = glossy_count * bsdf.drawn_pdf(cos_h, max(cos_o, 1e-6), lobes.alpha * lobes.alpha)
                    share = _shadow_share(params, points * point_pdf, glossy_pdf)
                    response = vector.madd(response, bsdf.highlight(row, lobes, toward, wo, shading, cos_o, cos_s,
                                                                    front, schlick), share)
                programmed = (materials.programmed[emitter_material] & EMISSION_BITS) != 0
                # a programmed emission is evaluated at the drawn point after this kernel (apply_emitted)
                radiance = (1.0, 1.0, 1.0) if programmed else vector.load(emitters.radiance, chosen)
                light_in = vector.scale(vector.mul(vector.mul(throughput, response), radiance), point_weight)
                lamp_light += light_in[0] + light_in[1] + light_in[2]
                if programmed:
                    queues.push_emitted(emitted, n_emitted, n_shadows if params.shadows else -1, light_in, sample,
                                        emitters.triangle[chosen], (1.0 - s, s * (1.0 - t), s * t), toward)
                    n_emitted += 1
                if not params.shadows:
                    if not programmed:
                        _add(film, sample, light_in)
                    continue
                # the shadow ray stops short of the emitter's own surface
                reach = distance * (1.0 - 1e-4) - 2.0 * offset
                queues.push_shadow(shadows, n_shadows, hit_geometry.shadow_origin(
                    geometry, tri, front, corners, position, lifted, curved, geometric, smooth,
                    toward), toward, reach, light_in, sample)
                n_shadows += 1

        # -- the world on diffuse surfaces, occluded as in Cycles ---------------------------------------------
        if params.env_sampling and diffusing:
            albedo = vector.mul(throughput, diffuse)
            # a uniform world's radiance (an HDRI's rays look theirs up, each along its own direction)
            uniform = (0.0, 0.0, 0.0) if params.image_world else world_radiance1(scene.world, smooth)
            lit = world_counts(params, albedo, uniform, lamp_light)
            samples = params.env_samples if first and lit else params.deep_env_samples
            cosine_table = strata.world if first and lit else strata.world_deep
            image_table = strata.world_image if first and lit else strata.world_image_deep
            if not (first or lit):
                # below a bounce, outshone too: one ray (a uniform world's; the one-point table)
                samples, cosine_table = 1, strata.light_deep
            by_image = samples // 2 if params.image_world else 0
            by_cosine = samples - by_image
            # each technique stratifies its own set of points over the whole square, jointly for the pixel
            cosine_at = _strata_rows(cosine_table, group, stratum, sampling.WORLD, params.strata)
            image_at = _strata_rows(image_table, group, stratum, sampling.WORLD_IMAGE, params.strata)
            tangent, bitangent = vector.frame(smooth)
            # a uniform world, sampled by the cosine alone: every ray brings albedo x L / rays, only whether it
            # gets through differs
            uniform_light = vector.scale(vector.mul(uniform, albedo), 1.0 / samples)
            if not params.image_world and vector.max3(uniform_light) <= 0.0:
                samples = 0
            for k in range(samples):
                if k < by_cosine:
                    # cosine-distributed about the smooth normal
                    u, v = _point(cosine_table, cosine_at, sampling.WORLD, key, k)
                    radius = math.sqrt(u)
                    cos_phi, sin_phi = vector.turn(v)
                    toward = vector.madd(vector.madd(vector.scale(smooth, math.sqrt(max(1.0 - u, 0.0))), tangent,
                                                     radius * cos_phi), bitangent, radius * sin_phi)
                    if not params.image_world:
                        light_in = uniform_light
                        if bumped:
                            light_in = vector.scale(
                                light_in, bsdf.bump_shadowing(reference, smooth, toward, True, model))
                        queues.push_shadow(shadows, n_shadows, hit_geometry.shadow_origin(
                            geometry, tri, front, corners, position, lifted, curved, geometric, smooth,
                            toward), toward, 1e30, light_in, sample)
                        n_shadows += 1
                        continue
                    image_u, image_v = world_map_uv(scene.world, toward)
                else:
                    u, v = _point(image_table, image_at, sampling.WORLD_IMAGE, key, k - by_cosine)
                    toward, image_u, image_v = world_sample(scene.world, u, v)
                cos = vector.dot(toward, smooth)
                if cos <= 0.0:
                    continue
                # the balance heuristic over both techniques: each ray adds f L cos / sum_k n_k p_k
                density = by_cosine * cos / math.pi
                if by_image:
                    density += by_image * world_pdf(scene.world, image_u, image_v)
                if params.image_world:
                    radiance = world_radiance_uv(scene.world, image_u, image_v)
                else:
                    radiance = world_radiance1(scene.world, toward)
                light_in = vector.scale(vector.mul(radiance, albedo), cos / math.pi / density)
                if bumped:
                    light_in = vector.scale(light_in, bsdf.bump_shadowing(reference, smooth, toward, True, model))
                if vector.max3(light_in) <= 0.0:
                    continue
                queues.push_shadow(shadows, n_shadows, hit_geometry.shadow_origin(
                    geometry, tri, front, corners, position, lifted, curved, geometric, smooth,
                    toward), toward, 1e30, light_in, sample)
                n_shadows += 1

        # -- the rays the hit sends on ----------------------------------------------------------------------
        # Sharp lobes, as Cycles samples them: a mirror direction below the facet or a refracted one on the
        # viewer's side of it is not followed, and its light is lost (the shading normal was raised so that
        # the mirror direction is above; a refracted one can still stay on the viewer's side when leaving)
        mirrored = optics.reflect(wo, shading)
        if reflecting and not glossy and vector.dot(mirrored, geometric) > 0.0:
            mirror_weight = _started(reflect_throughput, medium, mirrored, geometric, offset)
            child = sampling.child_key(key, sampling.BRANCH_REFLECT, np.int64(0))
            kept, mirror_weight, _ = _roulette(params, mirror_weight, mirror_weight, child)
            if kept:
                queues.push_ray(spawned, n_spawned, lifted, mirrored, mirror_weight, mirror_weight, 0.0,
                                sample, depth + 1, False, 0.0, child,
                                sampling.child_key(group, sampling.BRANCH_REFLECT, np.int64(0)), stratum, medium,
                                queues.RAY_REFLECTION, rays.sharp[r])
                n_spawned += 1
        if glossy:
            n_spawned = _glossy_rays(params, strata, row, lobes, wo, shading, geometric, cos_o, lifted, offset,
                                     throughput, reflect_throughput, sample, depth, first, key, group, stratum,
                                     medium, spawned, n_spawned, schlick)
        # entering glass, a ray takes its medium's absorption; leaving it, none (media do not nest)
        inside = bsdf.color(row, columns.ABSORPTION) if front else (0.0, 0.0, 0.0)
        if rough_glass and deeper:
            n_spawned = _rough_glass_rays(params, strata, row, lobes, wo, shading, geometric, cos_o, position, offset,
                                          throughput, alpha, sample, depth, first, key, group, stratum, medium,
                                          inside, spawned, n_spawned, schlick)
        elif transmission > 0.0:
            refract_weight = vector.mul(vector.scale(vector.mul(throughput, lobes.glass_tint), alpha),
                                        vector.sub((1.0, 1.0, 1.0), lobes.glass_fresnel))
            if deeper and vector.max3(refract_weight) > 0.0 and vector.max3(refract_weight) >= minimum:
                eta = lobes.eta
                dispersive = eta[1] != eta[0] or eta[2] != eta[0]
                below = vector.madd(position, geometric, -offset)
                # where the IOR differs per colour channel, each channel refracts on its own ray
                for channel in range(3 if dispersive else 1):
                    channel_weight = _channel(refract_weight, channel) if dispersive else refract_weight
                    total_internal, refracted, _ = optics.refract(wo, shading, eta[channel])
                    if total_internal or vector.max3(channel_weight) < minimum or vector.max3(channel_weight) <= 0.0:
                        continue
                    if vector.dot(refracted, geometric) >= 0.0:
                        continue
                    branch = sampling.BRANCH_CHANNEL if dispersive else sampling.BRANCH_REFRACT
                    channel_weight = _started(channel_weight, inside, refracted, geometric, offset)
                    child = sampling.child_key(key, branch, channel)
                    kept, channel_weight, _ = _roulette(params, channel_weight, channel_weight, child)
                    if not kept:
                        continue
                    queues.push_ray(spawned, n_spawned, below, refracted, channel_weight, channel_weight, 0.0,
                                    sample, depth + 1, False, 0.0, child,
                                    sampling.child_key(group, branch, channel), stratum, inside,
                                    queues.RAY_TRANSMISSION, rays.sharp[r])
                    n_spawned += 1
        transparent = color(row, columns.TRANSPARENT)
        if vector.max3(transparent) > 0.0:
            through_weight = vector.mul(throughput, transparent)
            if vector.max3(through_weight) > 0.0 and vector.max3(through_weight) >= minimum:
                # a glossy ray keeps its pdf through alpha (the emitter it then finds is weighed by the
                # distance from the alpha surface on: a little more than its share, not all of it)
                queues.push_ray(spawned, n_spawned, vector.madd(position, geometric, -offset), direction,
                                through_weight, vector.mul(escape, transparent), np.float64(rays.sampled[r]),
                                sample, depth, rays.camera[r], np.float64(rays.cover[r]) * (1.0 - alpha),
                                sampling.child_key(key, sampling.BRANCH_THROUGH, np.int64(0)),
                                sampling.child_key(group, sampling.BRANCH_THROUGH, np.int64(0)), stratum, medium,
                                rays.kind[r], rays.sharp[r])
                n_spawned += 1
    cursor[0], cursor[1], cursor[2], cursor[3] = n_shadows, n_probes, n_spawned, n_emitted


@device
def _glossy_rays(params, strata, row, lobes, wo, shading, geometric, cos_o, lifted, offset, throughput,
                 reflect_throughput, sample, depth, first, key, group, stratum, medium, spawned, n_spawned, schlick):
    """Distributed reflection over the GGX lobe: Glossy Samples rays at hits with the first budget (first_budget),
    one at the others, their microfacet normals drawn from those visible from wo (optics.visible_normal) and
    stratified jointly over the pixel's camera samples.

    reflect_throughput holds every lobe at its reflectance towards the viewer; of it the dielectric
    layer's part (its albedo) is replaced by its Fresnel at each ray's microfacet, and so is a rough
    metal's (Schlick's F(wo.h) with F0 its colour). Rays of surfaces with a diffuse base take the light
    Cycles' closure selection lets through them (bsdf.closure_cut). Returns the queue's new fill count.
    """
    count = params.glossy_samples if first else 1
    table = strata.glossy if first else strata.glossy_deep
    at = _strata_rows(table, group, stratum, sampling.GLOSSY, params.strata)
    share = 1.0 / count
    alpha = np.float64(row[columns.ALPHA])
    coat_weight, metal_weight = np.float64(row[columns.COAT_WEIGHT]), np.float64(row[columns.METAL_WEIGHT])
    coat_color = vector.mul(vector.scale(vector.mul(throughput, color(row, columns.SPECULAR)), alpha * coat_weight),
                            lobes.coat_boost)
    coat_part = vector.scale(coat_color, lobes.coat / max(coat_weight, 1e-30))
    metal_color = vector.mul(vector.scale(throughput, alpha * metal_weight), lobes.metal_boost)
    metal_part = vector.mul(metal_color, lobes.metal_albedo)
    rough_metal = metal_weight > 0.0 and params.rough_lobes
    a2 = lobes.alpha * lobes.alpha
    cos_o = max(cos_o, 1e-6)
    # 1 / G1(wo): drawing visible normals makes f cos / pdf = F G2 / G1(wo)
    unmasked = 1.0 + optics.ggx_lambda(cos_o, a2)
    light_ratio = _light_ratio(params, first)
    for k in range(count):
        u, v = _point(table, at, sampling.GLOSSY, key, k)
        normal = optics.visible_normal(shading, wo, lobes.alpha, u, v)
        direction = optics.reflect(wo, normal)
        cos_i = vector.dot(direction, shading)
        if not (cos_i > 0.0 and vector.dot(direction, geometric) > 0.0):
            continue
        cos_oh = abs(vector.dot(wo, normal))
        cos_h = max(vector.dot(normal, shading), 1e-6)
        weight = optics.ggx_masking_shadowing(max(cos_i, 1e-6), cos_o, a2) * unmasked * share
        fresnel = optics.fresnel(cos_oh, np.float64(row[columns.COAT_IOR]), schlick)
        lobe = vector.madd(vector.sub(reflect_throughput, coat_part), coat_color, fresnel)
        if rough_metal:
            lobe = vector.add(lobe, vector.sub(vector.mul(metal_color, optics.fresnel_schlick3(
                cos_oh, color(row, columns.METAL))), metal_part))
        ray_throughput = vector.scale(lobe, weight)
        escape = ray_throughput
        drawn = bsdf.drawn_pdf(cos_h, cos_o, a2)
        if params.closure_cut:
            applies, factor, bleed = bsdf.closure_cut(lobes.diffuse, lobes.reflectance, throughput, max(cos_i, 1e-6),
                                                      cos_h, cos_o, drawn, a2, share)
            if applies:
                ray_throughput = vector.add(vector.scale(ray_throughput, factor), bleed)
        if not params.escape_uncut:
            escape = ray_throughput
        # count per hit x the pdf the direction was drawn with, for the lights and emitters it finds
        sampled = drawn / share * light_ratio
        ray_throughput = _started(ray_throughput, medium, direction, geometric, offset)
        escape = _started(escape, medium, direction, geometric, offset)
        child = sampling.child_key(key, sampling.BRANCH_GLOSSY, k)
        kept, ray_throughput, escape = _roulette(params, ray_throughput, escape, child)
        if not kept:
            continue
        queues.push_ray(spawned, n_spawned, lifted, direction, ray_throughput, escape, sampled, sample, depth + 1,
                        False, 0.0, child,
                        sampling.child_key(group, sampling.BRANCH_GLOSSY, k), stratum, medium,
                        queues.RAY_REFLECTION, False)
        n_spawned += 1
    return n_spawned


@device
def _rough_glass_rays(params, strata, row, lobes, wo, shading, geometric, cos_o, position, offset, throughput, alpha,
                      sample, depth, first, key, group, stratum, medium, inside, spawned, n_spawned, schlick):
    """Rough glass: Glossy Samples microfacet normals at hits with the first budget, one at the others (drawn
    from the normals visible from wo, stratified jointly over the pixel's camera samples like the glossy
    rays), each sending a reflection ray and a refraction ray (one per colour channel where the IOR differs
    per channel) split by the dielectric Fresnel at that microfacet. Drawing visible normals makes
    f |cos_i| / pdf = F G2 / G1(wo) for the reflection and (1 - F) G2 / G1(wo) for the refraction (no
    radiance scaling by eta^2, as Cycles); both are scaled by 1 / E, the lobe's albedo (Cycles' multiscatter
    glass). Returns the queue's new fill count."""
    count = params.glossy_samples if first else 1
    table = strata.glossy if first else strata.glossy_deep
    at = _strata_rows(table, group, stratum, sampling.REFRACT, params.strata)
    share = 1.0 / count
    a2 = lobes.alpha * lobes.alpha
    cos_o = max(cos_o, 1e-6)
    eta = lobes.eta
    dispersive = eta[1] != eta[0] or eta[2] != eta[0]
    reflection_share = np.float64(row[columns.GLASS_REFLECTION])
    weight = vector.scale(vector.mul(throughput, lobes.glass_tint), alpha * lobes.glass_energy * share)
    # the reflection's tint is its own (a Principled's Specular Tint); the transmission's, glass_tint
    reflect_weight = vector.scale(vector.mul(throughput, vector.scale(color(row, columns.GLASS_REFLECTION_COLOR),
                                                                      np.float64(row[columns.TRANSMISSION]))),
                                  alpha * lobes.glass_energy * share)
    lifted = vector.madd(position, geometric, offset)
    below = vector.madd(position, geometric, -offset)
    minimum = params.min_contribution
    scale = 1.0 + optics.ggx_lambda(cos_o, a2)          # 1 / G1(wo)
    light_ratio = _light_ratio(params, first)
    for k in range(count):
        u, v = _point(table, at, sampling.REFRACT, key, k)
        normal = optics.visible_normal(shading, wo, lobes.alpha, u, v)
        cos_oh = vector.dot(wo, normal)
        if cos_oh <= 0.0:
            continue
        cos_h = max(vector.dot(normal, shading), 1e-6)
        red = optics.fresnel(cos_oh, eta[0], schlick)
        fresnel = (red, red, red)
        if dispersive:
            fresnel = (red, optics.fresnel(cos_oh, eta[1], schlick), optics.fresnel(cos_oh, eta[2], schlick))
        fresnel = vector.scale(fresnel, reflection_share)
        reflected = optics.reflect(wo, normal)
        cos_i = vector.dot(reflected, shading)
        if cos_i > 0.0 and vector.dot(reflected, geometric) > 0.0:
            ray_weight = vector.scale(vector.mul(reflect_weight, fresnel),
                                      optics.ggx_masking_shadowing(cos_i, cos_o, a2) * scale)
            ray_weight = _started(ray_weight, medium, reflected, geometric, offset)
            child = sampling.child_key(key, sampling.BRANCH_GLOSSY, k)
            kept = vector.max3(ray_weight) > 0.0 and vector.max3(ray_weight) >= minimum
            if kept:
                kept, ray_weight, _ = _roulette(params, ray_weight, ray_weight, child)
            if kept:
                drawn = bsdf.drawn_pdf(cos_h, cos_o, a2)
                queues.push_ray(spawned, n_spawned, lifted, reflected, ray_weight, ray_weight,
                                drawn / share * light_ratio, sample, depth + 1, False, 0.0, child,
                                sampling.child_key(group, sampling.BRANCH_GLOSSY, k), stratum, medium,
                        queues.RAY_REFLECTION, False)
                n_spawned += 1
        for channel in range(3 if dispersive else 1):
            total_internal, refracted, _ = optics.refract(wo, normal, eta[channel])
            if total_internal:
                continue
            cos_t = -vector.dot(refracted, shading)
            if cos_t <= 0.0 or vector.dot(refracted, geometric) >= 0.0:
                continue
            passed = vector.sub((1.0, 1.0, 1.0), fresnel)
            ray_weight = vector.scale(vector.mul(weight, passed), optics.ggx_masking_shadowing(cos_t, cos_o, a2) * scale)
            if dispersive:
                ray_weight = _channel(ray_weight, channel)
            ray_weight = _started(ray_weight, inside, refracted, geometric, offset)
            if vector.max3(ray_weight) <= 0.0 or vector.max3(ray_weight) < minimum:
                continue
            branch = sampling.BRANCH_CHANNEL if dispersive else sampling.BRANCH_REFRACT
            index = np.int64(k * 3 + channel)
            # count per hit x the density it was drawn with, for the lamps with a size it finds (their shadow
            # rays through the refraction lobe drew them too)
            child = sampling.child_key(key, branch, index)
            kept, ray_weight, _ = _roulette(params, ray_weight, ray_weight, child)
            if not kept:
                continue
            drawn = bsdf.refracted_pdf(cos_h, cos_oh, vector.dot(refracted, normal), cos_o, eta[channel], a2)
            queues.push_ray(spawned, n_spawned, below, refracted, ray_weight, ray_weight, drawn / share * light_ratio,
                            sample,
                            depth + 1, False, 0.0, child,
                            sampling.child_key(group, branch, index), stratum, inside, queues.RAY_TRANSMISSION, False)
            n_spawned += 1
    return n_spawned


@device
def visibility_bit(kind):
    """The scene.VISIBLE_* bit a light or the world must have for a ray of queues.RAY_* kind to see it."""
    if kind == queues.RAY_CAMERA:
        return VISIBLE_CAMERA
    return VISIBLE_GLOSSY if kind == queues.RAY_REFLECTION else VISIBLE_TRANSMISSION


@kernel
def escaped(world, rays, rows, film, coverage, film_transparent):
    """Rays rows[j] that missed everything: the world they see (x their escape weight), where its Ray
    Visibility lets their kind of ray see it (else black, as in Cycles); camera-path rays count as covered
    unless the film is transparent."""
    for j in range(len(rows)):
        r = rows[j]
        bit = visibility_bit(rays.kind[r])
        sample = np.int64(rays.sample[r])
        if rays.camera[r]:
            if film_transparent:
                continue
            coverage[sample] += rays.cover[r]
        if world.visibility & bit:
            _add(film, sample, vector.mul(world_radiance1(world, vector.load(rays.direction, r)),
                                          vector.load(rays.escape, r)))


@kernel
def lamps_in_view(lights, params, rays, triangle, t, film, coverage):
    """Rays that meet a light with a size before the surface they hit (or the sun, escaping), where the light's
    Ray Visibility lets their kind of ray see it: the light's radiance (x their escape weight) goes to the
    film and the ray ends there (triangle set to -2). A glossy ray's share is the balance heuristic against
    the shadow rays of the hit it left (which drew the light with light_pdf, Light Samples^2 of them); a
    sharp reflection's or refraction's is all (no shadow ray sees a light through a mirror or glass)."""
    per_light = params.light_samples * params.light_samples
    sampled_lights = per_light * params.strata > 1
    for r in range(len(triangle)):
        bit = visibility_bit(rays.kind[r])
        tmax = np.float64(t[r]) if triangle[r] >= 0 else np.inf
        origin, direction = vector.load(rays.origin, r), vector.load(rays.direction, r)
        nearest, found, radiance = tmax, -1, (0.0, 0.0, 0.0)
        for light in range(len(lights.kind)):
            if not lights.visibility[light] & bit:
                continue
            met, distance, seen = meet_light(lights, light, origin, direction, tmax)
            if met and distance <= nearest:
                nearest, found, radiance = distance, light, seen
        if found < 0:
            continue
        drawn = np.float64(rays.sampled[r])
        if drawn > 0.0:
            # the hit this glossy ray left drew the light by its shadow rays as well (as a point, without a
            # density to weigh against, where it drew only its centre: then those took all of it)
            weight = _glossy_share(params, drawn, per_light * light_pdf(lights, found, origin, direction, nearest)) \
                if sampled_lights else 0.0
            radiance = vector.scale(radiance, weight)
        sample = np.int64(rays.sample[r])
        if rays.camera[r]:
            coverage[sample] += rays.cover[r]
        _add(film, sample, vector.mul(radiance, vector.load(rays.escape, r)))
        triangle[r] = -2


@kernel
def add_unblocked(shadows, count, blocked, film):
    """The light of shadow rays [0, count) that nothing blocked (blocked (count,) bool)."""
    for i in range(count):
        if not blocked[i]:
            _add(film, np.int64(shadows.sample[i]), vector.load(shadows.light, i))


@kernel
def pass_through(geometry, materials, shadows, active, triangle, t, step, transparency, transmittance, still):
    """One layer of transparent shadows: shadow rays active[j] found triangle[j] at t[j] (-1: nothing more
    in the way). Their transmittance takes the surface's transparent colour (transparency[j] where its
    material's program computes it), they move past it (step beyond), and still[j] says whether they go on
    looking (else: through, or fully blocked)."""
    for j in range(len(active)):
        i = active[j]
        still[j] = False
        if triangle[j] < 0:
            continue
        m = geometry.material_index[triangle[j]]
        programmed = (materials.programmed[m] & TRANSPARENT_BIT) != 0
        for c in range(3):
            transmittance[i, c] *= transparency[j, c] if programmed else materials.surface[m, columns.TRANSPARENT + c]
        advance = t[j] + step
        vector.store(shadows.origin, i, vector.madd(vector.load(shadows.origin, i), vector.load(shadows.direction, i),
                                                    advance))
        shadows.tmax[i] -= advance
        still[j] = vector.max3(vector.load(transmittance, i)) > 0.0 and shadows.tmax[i] > 0.0


@kernel
def add_transmitted(shadows, count, transmittance, film):
    for i in range(count):
        _add(film, np.int64(shadows.sample[i]), vector.mul(vector.load(shadows.light, i), vector.load(transmittance, i)))


@kernel
def add_probes(scene, probes, count, triangle, t, u, v, raw_normal, radiance_found, film):
    """Probes [0, count) that found an emitter (triangle, t, u, v, Embree's Ng): its emission (radiance_found
    where its program computes it) x their weight, by the balance heuristic cos / pi / (cos / pi + pdf_l)
    against the emitter shadow rays (pdf_l = area pdf x t^2 / cos_l)."""
    materials, geometry = scene.materials, scene.geometry
    for i in range(count):
        tri = triangle[i]
        if tri < 0:
            continue
        m = geometry.material_index[tri]
        area_pdf = np.float64(materials.area_pdf[m])
        if area_pdf <= 0.0:
            continue
        direction = vector.load(probes.direction, i)
        cos_l = abs(vector.dot(direction, vector.normalize(vector.load(raw_normal, i))))
        cos_s = max(np.float64(probes.cos_s[i]), 0.0)
        light_pdf = area_pdf * t[i] * t[i] / max(cos_l, 1e-6)
        weight = cos_s / math.pi / max(cos_s / math.pi + light_pdf, 1e-30)
        if materials.programmed[m] & EMISSION_BITS:
            radiance = vector.load(radiance_found, i)
        else:
            radiance = vector.load(materials.radiance, m)
        _add(film, np.int64(probes.sample[i]), vector.scale(vector.mul(radiance, vector.load(probes.weight, i)), weight))


@kernel
def apply_emitted(emitted, count, radiance, shadows, film):
    """The programmed emission (radiance (count, 3), evaluated at the points shade recorded in `emitted`) into
    the light of their shadow rays, or, without shadows, straight into the film."""
    for i in range(count):
        light = vector.mul(vector.load(emitted.light, i), vector.load(radiance, i))
        if emitted.shadow[i] >= 0:
            vector.store(shadows.light, emitted.shadow[i], light)
        else:
            _add(film, np.int64(emitted.sample[i]), light)
