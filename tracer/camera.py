"""Primary rays with Blender's camera conventions, and Cycles' pixel filter importance sampling."""
import functools

import numpy as np

from . import sampling
from .lights import concentric_disk

from .scene import FIT_AUTO, FIT_HORIZONTAL, ORTHOGRAPHIC


def blackman_harris(x, width):
    """Blackman-Harris weight at offset x (pixels) for a filter of the given width (support +-width)."""
    v = 2.0 * np.pi * (np.asarray(x, np.float64) / (2.0 * width) + 0.5)
    w = 0.35875 - 0.48829 * np.cos(v) + 0.14128 * np.cos(2 * v) - 0.01168 * np.cos(3 * v)
    return np.where(np.abs(x) <= width, w, 0.0)


@functools.lru_cache(maxsize=8)
def _inverse_cdf_table(width, size=4097):
    """The filter's inverse CDF tabulated at `size` evenly spaced probabilities."""
    x = np.linspace(-width, width, 8 * size)
    pdf = blackman_harris(x, width)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]))])
    return np.interp(np.linspace(0, 1, size), cdf / cdf[-1], x)


def filter_offset(u, width):
    """Map uniform u in [0, 1) to a pixel offset distributed as the Blackman-Harris filter (one axis).

    Every sample then weighs 1, as in Cycles' filter importance sampling.
    """
    table = _inverse_cdf_table(float(width))
    position = np.asarray(u, np.float64) * (len(table) - 1)
    index = np.minimum(position.astype(np.int64), len(table) - 2)
    fraction = position - index
    return table[index] * (1 - fraction) + table[index + 1] * fraction


def frame_extent(camera):
    """Half width and half height of the image plane (at unit depth for perspective, in metres for
    orthographic), and the size of the fitted dimension used by shift: (half_x, half_y, fitted_size)."""
    aspect_x = camera.width * camera.pixel_aspect_x
    aspect_y = camera.height * camera.pixel_aspect_y
    fit = camera.sensor_fit
    if fit == FIT_AUTO:
        horizontal = aspect_x >= aspect_y
        sensor = camera.sensor_width
    else:
        horizontal = fit == FIT_HORIZONTAL
        sensor = camera.sensor_width if horizontal else camera.sensor_height
    full = camera.ortho_scale if camera.projection == ORTHOGRAPHIC else sensor / camera.lens
    if horizontal:
        return 0.5 * full, 0.5 * full * aspect_y / aspect_x, full
    return 0.5 * full * aspect_x / aspect_y, 0.5 * full, full


def primary_rays(camera, px, py, lens_samples=None):
    """Camera rays through film positions.

    px, py: (n,) float pixel coordinates of the full frame, x right, y up from the bottom edge
    (pixel i covers [i, i + 1)). lens_samples: (n, 2) uniform numbers choosing a point on the lens
    when the camera has an aperture (depth of field), else None. Returns origins (n, 3) float64,
    unit directions (n, 3) float64, tmax (n,) float64 (distance to the far clip plane) and the
    camera's view axis (3,). Origins already sit on the near clip plane.
    """
    half_x, half_y, fitted = frame_extent(camera)
    sx = (2.0 * np.asarray(px) / camera.width - 1.0) * half_x + camera.shift_x * fitted
    sy = (2.0 * np.asarray(py) / camera.height - 1.0) * half_y + camera.shift_y * fitted
    rotation = camera.matrix[:3, :3]
    position = camera.matrix[:3, 3]
    forward = -rotation[:, 2]
    if camera.projection == ORTHOGRAPHIC:
        start = np.stack([sx, sy, np.zeros_like(sx)], axis=1)
        local = np.broadcast_to([0.0, 0.0, -1.0], start.shape)
    else:
        start = np.zeros((len(sx), 3))
        local = np.stack([sx, sy, -np.ones_like(sx)], axis=1)
    if lens_samples is not None and camera.aperture_radius > 0:
        # Thin lens: every ray through the film point meets the same point on the plane in focus.
        focus = start + local * camera.focus_distance
        lx, ly = concentric_disk(np.asarray(lens_samples, np.float64))
        start = start + np.stack([lx, ly, np.zeros_like(lx)], axis=1) * camera.aperture_radius
        local = focus - start
    local = local / np.linalg.norm(local, axis=1)[:, None]
    # Blender clips against planes at clip_start / clip_end along the view axis, not spheres.
    per_depth = 1.0 / -local[:, 2]
    directions = local @ rotation.T
    origins = (start + local * (camera.clip_start * per_depth)[:, None]) @ rotation.T + position
    tmax = (camera.clip_end - camera.clip_start) * per_depth
    return origins, directions, tmax, forward


def film_samples(x, y, samples, filter_width, frame_width, salt=0):
    """Film positions of N x N stratified, filter-importance-sampled samples in pixels (x, y) (m,) int.

    Returns px, py (n,) float64, owner (n,) int32 (which of the m pixels), the samples' random keys
    (n,) uint32 and their pixels' keys (n,) uint32 (shared by the samples of a pixel), n = m * samples^2,
    samples of one pixel adjacent. Keys (and so jitter) depend only on the pixel's place in the frame,
    the sample and salt: not on tiles or threads.
    """
    per_pixel = samples * samples
    owner = np.repeat(np.arange(len(x), dtype=np.int32), per_pixel)
    stratum = np.tile(np.arange(per_pixel, dtype=np.uint32), len(x))
    x = np.asarray(x, np.int64)[owner]
    y = np.asarray(y, np.int64)[owner]
    pixel_id = y * frame_width + x
    keys = sampling.hash32(pixel_id, stratum, salt)
    groups = sampling.hash32(pixel_id, salt, 0x5EED)
    sx = (stratum % samples + sampling.uniform(keys, sampling.FILM_X)) / samples
    sy = (stratum // samples + sampling.uniform(keys, sampling.FILM_Y)) / samples
    px = x + 0.5 + filter_offset(sx, filter_width)
    py = y + 0.5 + filter_offset(sy, filter_width)
    return px, py, owner, keys, groups


def pixel_samples(x0, y0, width, height, samples, filter_width, frame_width, salt=0):
    """film_samples for the block of pixels [x0, x0 + width) x [y0, y0 + height); owner is y * width + x."""
    index = np.arange(width * height)
    return film_samples(x0 + index % width, y0 + index // width, samples, filter_width, frame_width, salt)
