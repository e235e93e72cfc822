"""The surfaces' response: a hit's lobes from its surface row, the GGX highlight, glossy and rough-glass
sampling, and Cycles' closure selection on layered surfaces.

A hit's response is the sum of these lobes (tracer.scene.Materials): emission, Lambert diffuse, the
Principled dielectric layer (coat: Fresnel at coat_ior, tinted; what it reflects the diffuse base does not
get), metal (Schlick with F0 = metal_color), the plain mirror (Glossy BSDF), and glass (the dielectric
Fresnel split into reflection and refraction, tinted). At roughness above Cycles' sharp limit the
specular lobes are GGX, with the light single scattering loses between microfacets put back
(multiscatter_factor, Cycles' multiscatter GGX).
"""
import math
from collections import namedtuple

import numpy as np

from . import optics, surface as columns, vector
from .jit import device, kernel

# Cycles treats a lobe as a perfect mirror / refractor below this alpha^2 (alpha = roughness^2).
SHARP_ALPHA2 = 5e-7
# Columns of MaterialTable.lobe_tables.
LOBE_LAYER, LOBE_ENERGY, LOBE_EDGE, LOBE_GLASS_FRONT, LOBE_GLASS_BACK = range(5)
LOBE_COLUMNS = 5
# Roughnesses 0..1 tabulated for materials whose program computes the roughness (per hit, interpolated).
ROUGHNESS_LEVELS = 17

MaterialTable = namedtuple("MaterialTable", "surface lobe_grid lobe_tables lobe_levels energy_average "
                                            "coat_average_fresnel area_pdf radiance programmed")
MaterialTable.__doc__ = """Per material (M rows), what the kernels read: surface (M, SURFACE_WIDTH) float32 its
constant surface row (tracer.surface); on the cos_o grid lobe_grid (K,) float64, lobe_tables (M + ..., K, 3)
float32 (its rough layer's directional albedo with its Fresnel, E(cos_o) of its GGX lobe with F = 1, Schlick's
edge term E5), with energy_average E_avg and coat_average_fresnel the layer's F_avg x Specular Tint, a row
per material and, for a material whose program computes its roughness, ROUGHNESS_LEVELS rows from
lobe_levels[m] on (-1: its own row), at roughnesses 0..1; as an emitter, area_pdf (M,) the area density
points are drawn on it with (0 where it does not emit), radiance (M, 3) what it emits (x alpha; for a
programmed emission the export's estimate of its mean); programmed (M,) int32: the tracer.programs
CHANNEL_BIT bits its program computes (0 without one)."""

Closure = namedtuple("Closure", "diffuse reflectance rough alpha coat coat_boost metal_boost metal_albedo "
                                "glass_fresnel eta glass_tint glass_reflectance glass_energy")
Closure.__doc__ = """A hit's lobes towards its viewer: diffuse albedo (x alpha, less what the layer reflects) and
the specular reflectance of all lobes together (x alpha) as 3-tuples; rough: GGX, not a mirror; alpha =
roughness^2; coat the layer's reflectance (its albedo when rough); coat_boost, metal_boost the multiple
scattering factors; metal_albedo a rough metal's single-scattering albedo; for glass its Fresnel per channel,
relative IOR per channel (inverted on the way out), the transmission's tint (transmission weight x colour),
its share of the reflectance (x alpha, tinted by the glass's reflection colour) and, rough, its energy scale
1 / E (Cycles' multiscatter glass; 1 when sharp)."""


@kernel
def surface_rows(materials, hits, count, out):
    """Each hit's surface row (out[j], tracer.surface's columns): its material's constants (material programs
    then compute the channels they have, tracer.programs.evaluate)."""
    width = out.shape[1]
    for j in range(count):
        m = hits.material[j]
        for c in range(width):
            out[j, c] = materials.surface[m, c]


@device
def color(row, column):
    """Three columns of a surface row from `column` on, as a 3-tuple."""
    return np.float64(row[column]), np.float64(row[column + 1]), np.float64(row[column + 2])


@device
def _grid_cell(grid, cos):
    """(cell, fraction): where cos falls on the lobe tables' cos grid, for linear interpolation between
    grid[cell] and grid[cell + 1]."""
    last = len(grid) - 1
    cos = min(max(cos, grid[0]), 1.0)
    cell = min(max(np.int64(cos * last), 0), last - 1)
    # the grid is uniform except its first point (1e-4): step back where cos lies below the cell
    while cell > 0 and grid[cell] > cos:
        cell -= 1
    return cell, (cos - grid[cell]) / (grid[cell + 1] - grid[cell])


@device
def _table_at(materials, m, cos):
    """Lobe table row m at cos (linear between the grid's points): (layer, energy, edge)."""
    cell, fraction = _grid_cell(materials.lobe_grid, cos)
    table = materials.lobe_tables
    return (table[m, cell, 0] * (1.0 - fraction) + table[m, cell + 1, 0] * fraction,
            table[m, cell, 1] * (1.0 - fraction) + table[m, cell + 1, 1] * fraction,
            table[m, cell, 2] * (1.0 - fraction) + table[m, cell + 1, 2] * fraction)


@device
def _glass_albedo_at(materials, m, cos, front):
    """Lobe table row m's rough glass albedo at cos, seen from the front or the back."""
    cell, fraction = _grid_cell(materials.lobe_grid, cos)
    column = LOBE_GLASS_FRONT if front else LOBE_GLASS_BACK
    table = materials.lobe_tables
    return table[m, cell, column] * (1.0 - fraction) + table[m, cell + 1, column] * fraction


@device
def closure(materials, row, m, cos_o, front, schlick, rough_lobes):
    """The Closure of a hit on material m with surface row `row`, seen at cos_o from the front or back."""
    alpha_coverage = row[columns.ALPHA]
    reflectance = color(row, columns.MIRROR)
    alpha = np.float64(row[columns.ROUGHNESS]) ** 2
    rough = alpha * alpha > SHARP_ALPHA2
    coat_weight, metal_weight = np.float64(row[columns.COAT_WEIGHT]), np.float64(row[columns.METAL_WEIGHT])
    one = (1.0, 1.0, 1.0)
    coat_boost, metal_boost, metal_albedo = one, one, (0.0, 0.0, 0.0)
    layer_albedo = 0.0
    lobed = rough and rough_lobes and (coat_weight > 0.0 or metal_weight > 0.0)
    if lobed:
        row_m = m
        levels = materials.lobe_levels[m]
        if levels >= 0:
            # a roughness its program computes: between the two tabulated roughnesses around it
            position = min(max(np.float64(row[columns.ROUGHNESS]), 0.0), 1.0) * (ROUGHNESS_LEVELS - 1)
            low = min(np.int64(position), ROUGHNESS_LEVELS - 2)
            fraction = position - low
            row_m = levels + low
            layer_low, energy_low, edge_low = _table_at(materials, row_m, cos_o)
            layer_high, energy_high, edge_high = _table_at(materials, row_m + 1, cos_o)
            layer_albedo = layer_low * (1.0 - fraction) + layer_high * fraction
            energy = energy_low * (1.0 - fraction) + energy_high * fraction
            edge = edge_low * (1.0 - fraction) + edge_high * fraction
            average = (np.float64(materials.energy_average[row_m]) * (1.0 - fraction)
                       + np.float64(materials.energy_average[row_m + 1]) * fraction)
        else:
            layer_albedo, energy, edge = _table_at(materials, m, cos_o)
            average = np.float64(materials.energy_average[m])
        fresnel_average = materials.coat_average_fresnel[row_m]
        coat_boost = (optics.multiscatter(energy, average, np.float64(fresnel_average[0])),
                      optics.multiscatter(energy, average, np.float64(fresnel_average[1])),
                      optics.multiscatter(energy, average, np.float64(fresnel_average[2])))
        # Schlick's F averaged over the hemisphere: F0 + (1 - F0) / 21
        f0 = color(row, columns.METAL)
        f0 = (min(max(f0[0], 0.0), 1.0), min(max(f0[1], 0.0), 1.0), min(max(f0[2], 0.0), 1.0))
        metal_boost = (optics.multiscatter(energy, average, f0[0] + (1.0 - f0[0]) / 21.0),
                       optics.multiscatter(energy, average, f0[1] + (1.0 - f0[1]) / 21.0),
                       optics.multiscatter(energy, average, f0[2] + (1.0 - f0[2]) / 21.0))
        metal_albedo = (f0[0] * energy + (1.0 - f0[0]) * edge, f0[1] * energy + (1.0 - f0[1]) * edge,
                        f0[2] * energy + (1.0 - f0[2]) * edge)
    glass_energy = 1.0
    transmission = np.float64(row[columns.TRANSMISSION])
    if rough and rough_lobes and transmission > 0.0:
        levels = materials.lobe_levels[m]
        if levels >= 0:
            position = min(max(np.float64(row[columns.ROUGHNESS]), 0.0), 1.0) * (ROUGHNESS_LEVELS - 1)
            low = min(np.int64(position), ROUGHNESS_LEVELS - 2)
            fraction = position - low
            albedo = (_glass_albedo_at(materials, levels + low, cos_o, front) * (1.0 - fraction)
                      + _glass_albedo_at(materials, levels + low + 1, cos_o, front) * fraction)
        else:
            albedo = _glass_albedo_at(materials, m, cos_o, front)
        glass_energy = 1.0 / max(albedo, 0.05)
    coat = 0.0
    if coat_weight > 0.0:
        # a rough layer reflects its lobe's albedo, less than F(cos_o) at grazing angles; the diffuse base
        # below gets the rest (Cycles' Principled layering)
        coat = coat_weight * (layer_albedo if lobed else optics.fresnel(cos_o, np.float64(row[columns.COAT_IOR]), schlick))
        reflectance = vector.add(reflectance, vector.mul(vector.scale(color(row, columns.SPECULAR), coat),
                                                         coat_boost))
    # what the dielectric layer takes from the base: its albedo, multiple scattering included
    layer = coat * vector.max3(coat_boost)
    if metal_weight > 0.0:
        # sharp: Schlick's F(cos_o); rough: the lobe's albedo (as the layer's), multiple scattering included
        if lobed:
            metal_fresnel = vector.mul(metal_albedo, metal_boost)
        else:
            metal_fresnel = optics.fresnel_schlick3(cos_o, color(row, columns.METAL))
        reflectance = vector.madd(reflectance, metal_fresnel, metal_weight)
    glass_fresnel, eta, glass_tint = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)
    glass_reflectance = (0.0, 0.0, 0.0)
    if transmission > 0.0:
        # entering or leaving is the side of the face the ray arrives on; eta inverts on the way out
        ior = color(row, columns.IOR)
        eta = ior if front else (1.0 / ior[0], 1.0 / ior[1], 1.0 / ior[2])
        # the Refraction BSDF has no reflection lobe and refracts everything (glass_reflection 0)
        share = np.float64(row[columns.GLASS_REFLECTION])
        f = optics.fresnel(cos_o, eta[0], schlick) * share
        glass_fresnel = (f, f, f)
        if eta[1] != eta[0] or eta[2] != eta[0]:
            glass_fresnel = (f, optics.fresnel(cos_o, eta[1], schlick) * share,
                             optics.fresnel(cos_o, eta[2], schlick) * share)
        glass_tint = vector.scale(color(row, columns.TRANSMISSION_COLOR), transmission)
        # the reflection's own tint: a Glass BSDF's colour, a Principled's Specular Tint
        reflected = vector.mul(vector.scale(color(row, columns.GLASS_REFLECTION_COLOR), transmission), glass_fresnel)
        glass_reflectance = vector.scale(reflected, alpha_coverage)
        reflectance = vector.add(reflectance, reflected)
    # alpha < 1 lets the rest through; every lobe keeps only alpha of the light
    reflectance = vector.scale(reflectance, alpha_coverage)
    diffuse = vector.scale(color(row, columns.DIFFUSE), alpha_coverage * max(1.0 - layer, 0.0))
    return Closure(diffuse, reflectance, rough, alpha, coat, coat_boost, metal_boost, metal_albedo, glass_fresnel,
                   eta, glass_tint, glass_reflectance, glass_energy)


@device
def ggx(cos_n_h, cos_n_i, cos_n_o, alpha):
    """GGX D * G2 / (4 cos_i cos_o) with the height-correlated Smith G2 (Cycles')."""
    a2 = alpha * alpha
    return (optics.ggx_distribution(cos_n_h, a2) * optics.ggx_masking_shadowing(cos_n_i, cos_n_o, a2)
            / (4.0 * cos_n_i * cos_n_o))


@device
def drawn_pdf(cos_n_h, cos_o, a2):
    """Solid-angle pdf of a glossy ray's direction drawn from the normals visible from wo
    (optics.visible_normal) and reflected: D(h) G1(wo) / (4 cos_o), as Cycles draws its glossy bounces."""
    return optics.ggx_distribution(cos_n_h, a2) / ((1.0 + optics.ggx_lambda(cos_o, a2)) * 4.0 * cos_o)


@device
def refracted_pdf(cos_h, cos_oh, cos_ih, cos_o, eta, a2):
    """Solid-angle pdf of a refracted direction drawn from the normals visible from wo and refracted at
    relative IOR eta: G1(wo) D(h) (wo.h) / cos_o x the half vector's Jacobian eta^2 |wi.h| / (wo.h + eta
    wi.h)^2 (wi.h < 0)."""
    denominator = cos_oh + eta * cos_ih
    return (optics.ggx_distribution(cos_h, a2) * cos_oh / ((1.0 + optics.ggx_lambda(cos_o, a2)) * cos_o)
            * eta * eta * -cos_ih / max(denominator * denominator, 1e-30))


@device
def _refraction_lobe(eta, wo, shading, wi, cos_o, cos_i, a2, share, schlick):
    """(f_t |cos_i|, pdf) of one channel's GGX refraction from wo to wi (wi on the far side, cos_i = -wi.n > 0):
    the lobe and the density the refracted rays draw wi with (refracted_pdf)."""
    half = vector.neg(vector.madd(wo, wi, eta))
    length = math.sqrt(vector.dot(half, half))
    if length <= 0.0:
        return 0.0, 0.0
    half = vector.scale(half, 1.0 / length)
    if vector.dot(half, shading) < 0.0:
        half = vector.neg(half)
    cos_oh, cos_ih = vector.dot(wo, half), vector.dot(wi, half)
    if cos_oh <= 0.0 or cos_ih >= 0.0:
        return 0.0, 0.0
    cos_h = min(vector.dot(half, shading), 1.0)
    pdf = refracted_pdf(cos_h, cos_oh, cos_ih, cos_o, eta, a2)
    # the refracted rays' weight (1 - F) G2 / G1(wo) times the density they are drawn with
    passed = 1.0 - optics.fresnel(cos_oh, eta, schlick) * share
    unmasked = 1.0 + optics.ggx_lambda(cos_o, a2)
    return passed * optics.ggx_masking_shadowing(cos_i, cos_o, a2) * unmasked * pdf, pdf


@device
def rough_refraction(row, lobes, wo, shading, wi, cos_o, schlick):
    """f_t |cos_i| per colour channel of a rough glass's refraction lobe from wo to wi, wi on the far side of
    the shading normal: (1 - F) G2 D(h) (wo.h) eta^2 |wi.h| / (cos_o (wo.h + eta wi.h)^2) at the refraction
    half vector h = -(wo + eta wi) (normalised), each channel at its own eta, times the lobe's energy scale
    1 / E. It is what the refraction rays of the shading's _rough_glass_rays (visible normals, weight
    (1 - F) G2 / G1(wo)) estimate, written out for the lamps' shadow rays. The tint is the caller's
    (lobes.glass_tint). Returns (that 3-tuple, the density the refracted rays draw wi with: the first
    channel's, for the balance heuristic)."""
    cos_i = -vector.dot(wi, shading)
    if cos_i <= 0.0:
        return (0.0, 0.0, 0.0), 0.0
    cos_o = max(cos_o, 1e-6)
    a2 = lobes.alpha * lobes.alpha
    share = np.float64(row[columns.GLASS_REFLECTION])
    eta = lobes.eta
    red, pdf = _refraction_lobe(eta[0], wo, shading, wi, cos_o, cos_i, a2, share, schlick)
    green, blue = red, red
    if eta[1] != eta[0]:
        green = _refraction_lobe(eta[1], wo, shading, wi, cos_o, cos_i, a2, share, schlick)[0]
    if eta[2] != eta[0]:
        blue = _refraction_lobe(eta[2], wo, shading, wi, cos_o, cos_i, a2, share, schlick)[0]
    return vector.scale((red, green, blue), lobes.glass_energy), pdf


@device
def highlight(row, lobes, direction, wo, shading, cos_o, cos_s, front, schlick):
    """GGX highlight (3-tuple) of a hit's rough specular lobes towards a light direction (cos_s: with the
    smooth normal)."""
    half = vector.normalize(vector.add(direction, wo))
    cos_h = min(max(vector.dot(shading, half), 0.0), 1.0)
    cos_lh = min(max(vector.dot(direction, half), 0.0), 1.0)
    # each lobe's Fresnel at the half vector, multiple scattering put back (boost 1 on lobes without it)
    fresnel = color(row, columns.MIRROR)
    coat_weight = np.float64(row[columns.COAT_WEIGHT])
    if coat_weight > 0.0:
        coat = coat_weight * optics.fresnel(cos_lh, np.float64(row[columns.COAT_IOR]), schlick)
        fresnel = vector.add(fresnel, vector.mul(vector.scale(color(row, columns.SPECULAR), coat), lobes.coat_boost))
    metal_weight = np.float64(row[columns.METAL_WEIGHT])
    if metal_weight > 0.0:
        metal = vector.scale(optics.fresnel_schlick3(cos_lh, color(row, columns.METAL)), metal_weight)
        fresnel = vector.add(fresnel, vector.mul(metal, lobes.metal_boost))
    glass = np.float64(row[columns.TRANSMISSION] * row[columns.GLASS_REFLECTION])
    if glass > 0.0:
        ior = np.float64(row[columns.IOR])
        glass *= optics.fresnel(cos_lh, ior if front else 1.0 / ior, schlick) * lobes.glass_energy
        fresnel = vector.madd(fresnel, color(row, columns.GLASS_REFLECTION_COLOR), glass)
    lobe = ggx(cos_h, max(cos_s, 1e-6), max(cos_o, 1e-6), max(lobes.alpha, 1e-4))
    return vector.scale(fresnel, row[columns.ALPHA] * lobe)


@device
def closure_cut(diffuse, reflectance, throughput, cos_i, cos_h, cos_o, drawn, a2, share):
    """What Cycles' one-closure-per-bounce sampling with Diffuse Bounces 0 leaves of the light that a glossy
    ray of a diffuse-and-glossy surface (a Principled base under a rough specular layer) brings from other
    surfaces. At such a hit Cycles picks the glossy closure with probability p_g (its share of the closures'
    albedo) or the diffuse one, draws the bounce from the picked closure and weighs it by both BSDFs over
    p_g pdf_g + p_d pdf_d; the diffuse-picked paths then stop at the bounce limit. In expectation the glossy
    ray's light from surfaces comes in weighted by w_g = p_g pdf_g / (p_g pdf_g + p_d pdf_d), and the diffuse
    BSDF adds f_d cos w_g along it (the floor next to an object takes its colour), with Cycles' pdfs (pdf_g
    of its visible-normal sampling, as Whitted's glossy rays are drawn: drawn, their pdf, divides that
    part). The world and emitters the ray reaches directly are Cycles' direct light,
    uncut (the ray's escape weight).

    diffuse, reflectance: the hit's albedos (x alpha); throughput: the hit's; the ray's cos_i, cos_h,
    cos_o, alpha^2 and share (1 / rays per hit). Returns (applies, w_g, the diffuse part (3-tuple)).
    """
    albedo_d, albedo_g = vector.mean3(diffuse), vector.mean3(reflectance)
    if not (albedo_d > 0.0 and albedo_g > 0.0):
        return False, 1.0, (0.0, 0.0, 0.0)
    p_g = albedo_g / (albedo_g + albedo_d)
    # Cycles' visible-normal pdf of the reflected direction, D(h) G1(wo) / (4 cos_o)
    pdf_g = optics.ggx_distribution(cos_h, a2) / (1.0 + optics.ggx_lambda(cos_o, a2)) / (4.0 * cos_o)
    pdf_d = cos_i / math.pi
    factor = p_g * pdf_g / max(p_g * pdf_g + (1.0 - p_g) * pdf_d, 1e-30)
    bleed = vector.scale(vector.mul(diffuse, throughput), pdf_d * factor / max(drawn, 1e-30) * share)
    return True, factor, bleed


@device
def valid_reflection_normal(geometric, wo, normal):
    """A shading normal (smooth, or from a Normal Map / Bump) raised towards the geometric normal just enough
    that the mirror direction of wo stays above the surface, at least min(0.9 cos_g, 0.01) above it; returned
    as it is where that holds already (Cycles' ensure_valid_specular_reflection, which its specular closures
    apply to any shading normal that differs from Ng). All unit 3-tuples, geometric and wo on the same side."""
    cos_i = vector.dot(wo, normal)
    reflected = vector.sub(vector.scale(normal, 2.0 * cos_i), wo)
    cos_g = vector.dot(wo, geometric)
    threshold = min(0.9 * cos_g, 0.01)
    if vector.dot(geometric, reflected) >= threshold:
        return normal
    # the normal's part along the surface, and how far to tilt it up: a quadratic in the new normal's height
    x = vector.sub(normal, vector.scale(geometric, vector.dot(normal, geometric)))
    size = vector.length(x)
    x = vector.scale(x, 1.0 / size) if size > 0.0 else normal
    ix = vector.dot(wo, x)
    a = ix * ix + cos_g * cos_g
    b = 2.0 * (a + cos_g * threshold)
    c = (threshold + cos_g) ** 2
    root = math.sqrt(max(b * b - 4.0 * a * c, 0.0))
    height2 = (0.25 * (b + root) if ix < 0.0 else 0.25 * (b - root)) / max(a, 1e-30)
    return vector.add(vector.scale(x, math.sqrt(max(1.0 - height2, 0.0))),
                      vector.scale(geometric, math.sqrt(max(height2, 0.0))))


# bump_shadowing's models: Cycles from Blender 4.5, Cycles of Blender 4.2-4.4, Bump Map Correction off
BUMP_MICROFACET, BUMP_CUBIC, BUMP_UNCORRECTED = 0, 1, 2


@device
def bump_shadowing(smooth, bumped, direction, diffuse, model):
    """The factor Cycles puts on a closure whose normal a Normal Map or Bump moved (bumped) off the smooth,
    interpolated one, for light arriving from (or a ray leaving to) direction; all unit 3-tuples. model:
    BUMP_MICROFACET, BUMP_CUBIC or BUMP_UNCORRECTED (below).

    BUMP_MICROFACET (Blender 4.5 on). Any closure: light on the other side of the smooth surface than the
    bumped normal expects gives 0 (a bump may tilt the normal towards a light behind the geometry; none of it
    can arrive). Diffuse closures are, besides, softened towards grazing light by GGX's Smith masking at a
    roughness that grows with how far the normal was moved, alpha^2 = tan^2(theta_d) / 8 (Conty Estevez,
    Lecocq and Stein's microfacet shadowing for the bump terminator), so that a bumped surface darkens
    smoothly where the smooth one turns away from the light instead of ending at a hard line.

    BUMP_CUBIC (Blender 4.2-4.4): diffuse closures are softened by Chiang, Li and Burley's cubic instead
    ("Taming the Shadow Terminator"): g = cos(smooth, light) / (cos(bumped, light) cos(smooth, bumped)),
    clamped to [0, 1], and the factor g + g^2 - g^3; no rejection for the other closures.

    BUMP_UNCORRECTED (the material's Bump Map Correction off; smooth is then the facet's normal): no
    softening; only light from below the facet is rejected, as Cycles does for every reflection closure."""
    cos_i = vector.dot(smooth, direction)
    cos_d = vector.dot(smooth, bumped)
    cos_b = vector.dot(bumped, direction)
    if model == BUMP_CUBIC:
        if not diffuse:
            return 1.0
        denominator = cos_b * cos_d
        g = cos_i / denominator if denominator != 0.0 else 0.0
        if g >= 1.0:
            return 1.0
        if g < 0.0:
            return 0.0
        return g + g * g - g * g * g
    if cos_i * cos_d * cos_b < 0.0:
        return 0.0
    if not diffuse or model == BUMP_UNCORRECTED:
        return 1.0
    cos_i, cos_d = abs(cos_i), abs(cos_d)
    if cos_d >= 1.0 or cos_i >= 1.0:
        return 1.0
    if cos_i < 1e-6:
        return 0.0
    alpha2 = min(max(0.125 * (1.0 / (cos_d * cos_d) - 1.0), 0.0), 1.0)
    return 1.0 / (1.0 + optics.ggx_lambda(cos_i, alpha2))
