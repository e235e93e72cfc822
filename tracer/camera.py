"""Primary rays with Blender's camera conventions, and Cycles' pixel filter importance sampling."""
import functools
import math
from collections import namedtuple

import numpy as np

from . import sampling, vector
from .jit import device, kernel
from .lights import concentric_disk
from .scene import FIT_AUTO, FIT_HORIZONTAL, ORTHOGRAPHIC


def blackman_harris(x, width):
    """Blackman-Harris weight at offset x (pixels) for a filter of the given width (support +-width)."""
    v = 2.0 * np.pi * (np.asarray(x, np.float64) / (2.0 * width) + 0.5)
    w = 0.35875 - 0.48829 * np.cos(v) + 0.14128 * np.cos(2 * v) - 0.01168 * np.cos(3 * v)
    return np.where(np.abs(x) <= width, w, 0.0)


@functools.lru_cache(maxsize=8)
def inverse_cdf_table(width, size=4097):
    """The filter's inverse CDF tabulated at `size` evenly spaced probabilities (float64)."""
    x = np.linspace(-width, width, 8 * size)
    pdf = blackman_harris(x, width)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]))])
    table = np.interp(np.linspace(0, 1, size), cdf / cdf[-1], x)
    table.flags.writeable = False
    return table


@device
def filter_offset1(table, u):
    """A uniform u in [0, 1) mapped to a pixel offset distributed as the filter (one axis): every sample
    then weighs 1, as in Cycles' filter importance sampling."""
    position = u * (len(table) - 1)
    index = min(np.int64(position), len(table) - 2)
    fraction = position - index
    return table[index] * (1.0 - fraction) + table[index + 1] * fraction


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


CameraTable = namedtuple("CameraTable", "matrix orthographic half_x half_y shift_x shift_y width height clip_start "
                                        "clip_end aperture_radius focus_distance filter")
CameraTable.__doc__ = """A tracer.Camera as the kernels take it: matrix (4, 4) float64 camera-to-world, the image
plane's half extents with shift already in units of it, the frame size, clip planes, thin lens, and the
pixel filter's inverse CDF table (inverse_cdf_table)."""


def camera_table(camera, filter_width=1.5):
    half_x, half_y, fitted = frame_extent(camera)
    return CameraTable(np.ascontiguousarray(camera.matrix, np.float64), camera.projection == ORTHOGRAPHIC,
                       float(half_x), float(half_y), float(camera.shift_x * fitted), float(camera.shift_y * fitted),
                       int(camera.width), int(camera.height), float(camera.clip_start), float(camera.clip_end),
                       float(camera.aperture_radius), float(camera.focus_distance),
                       inverse_cdf_table(float(filter_width)))


@device
def primary_ray(camera, px, py, lens_u, lens_v):
    """The camera ray through film position px, py (pixels of the full frame, x right, y up from the bottom
    edge; pixel i covers [i, i + 1)), through the lens point chosen by lens_u, lens_v when the camera has an
    aperture. Returns (origin on the near clip plane, unit direction, distance to the far clip plane)."""
    sx = (2.0 * px / camera.width - 1.0) * camera.half_x + camera.shift_x
    sy = (2.0 * py / camera.height - 1.0) * camera.half_y + camera.shift_y
    if camera.orthographic:
        start, local = (sx, sy, 0.0), (0.0, 0.0, -1.0)
    else:
        start, local = (0.0, 0.0, 0.0), (sx, sy, -1.0)
    if camera.aperture_radius > 0.0:
        # thin lens: every ray through the film point meets the same point on the plane in focus
        focus = vector.madd(start, local, camera.focus_distance)
        lx, ly = concentric_disk(lens_u, lens_v)
        start = (start[0] + lx * camera.aperture_radius, start[1] + ly * camera.aperture_radius, start[2])
        local = vector.sub(focus, start)
    local = vector.normalize(local)
    # Blender clips against planes at clip_start / clip_end along the view axis, not spheres
    per_depth = 1.0 / -local[2]
    m = camera.matrix
    near = vector.madd(start, local, camera.clip_start * per_depth)
    direction = (m[0, 0] * local[0] + m[0, 1] * local[1] + m[0, 2] * local[2],
                 m[1, 0] * local[0] + m[1, 1] * local[1] + m[1, 2] * local[2],
                 m[2, 0] * local[0] + m[2, 1] * local[1] + m[2, 2] * local[2])
    origin = (m[0, 0] * near[0] + m[0, 1] * near[1] + m[0, 2] * near[2] + m[0, 3],
              m[1, 0] * near[0] + m[1, 1] * near[1] + m[1, 2] * near[2] + m[1, 3],
              m[2, 0] * near[0] + m[2, 1] * near[1] + m[2, 2] * near[2] + m[2, 3])
    return origin, direction, (camera.clip_end - camera.clip_start) * per_depth


@device
def film_sample(camera, x, y, stratum, samples, salt):
    """Film position (px, py) and keys (key, group) of stratified sample `stratum` of samples x samples in
    pixel (x, y): keys (and so jitter) depend only on the pixel's place in the frame, the sample and salt,
    not on tiles or threads; group is shared by the pixel's samples.

    Multi-jittered (Chiu, Shirley and Wang): sample (column i, row j) lies in cell (i, j) of the N x N grid
    and, within it, in sub-column p(j) and sub-row q(i) of N, p and q permutations drawn per pixel (the same
    for every column and row: "correlated"). So the N^2 samples also fall one in each of N^2 columns and one
    in each of N^2 rows: an edge or a texture that varies along one axis (a checkerboard receding to the
    horizon, a near-horizontal silhouette) is sampled at N^2 levels instead of the grid's N."""
    pixel_id = np.uint32(y * camera.width + x)
    key = np.uint32(sampling.hash3(pixel_id, stratum, salt))
    group = np.uint32(sampling.hash3(pixel_id, salt, np.int64(0x5EED)))
    column, row = stratum % samples, stratum // samples
    sub_column = sampling.permute(row, samples, sampling.draw(group, sampling.FILM_X, np.int64(0), np.int64(1)))
    sub_row = sampling.permute(column, samples, sampling.draw(group, sampling.FILM_Y, np.int64(0), np.int64(1)))
    sx = (column + (sub_column + sampling.uniform(key, sampling.FILM_X, np.int64(0), np.int64(0))) / samples) / samples
    sy = (row + (sub_row + sampling.uniform(key, sampling.FILM_Y, np.int64(0), np.int64(0))) / samples) / samples
    px = x + 0.5 + filter_offset1(camera.filter, sx)
    py = y + 0.5 + filter_offset1(camera.filter, sy)
    return px, py, key, group


@kernel
def camera_rays(camera, x, y, samples, salt, origin, direction, tmax, key, group):
    """The samples x samples camera rays of each pixel (x[i], y[i]) (m,), samples of one pixel adjacent:
    ray i * samples^2 + s is sample s of pixel i. Fills origin, direction (n, 3), tmax, key, group (n,)."""
    per_pixel = samples * samples
    for i in range(len(x)):
        for s in range(per_pixel):
            row = i * per_pixel + s
            px, py, key[row], group[row] = film_sample(camera, x[i], y[i], s, samples, salt)
            lens_u = sampling.uniform(key[row], sampling.LENS, np.int64(0), np.int64(0))
            lens_v = sampling.uniform(key[row], sampling.LENS, np.int64(0), np.int64(1))
            o, d, tmax[row] = primary_ray(camera, px, py, lens_u, lens_v)
            vector.store(origin, row, o)
            vector.store(direction, row, d)


# -- the same on arrays, for tests ------------------------------------------------------------------------

@kernel
def _filter_rows(table, u, out):
    for i in range(len(u)):
        out[i] = filter_offset1(table, u[i])


def filter_offset(u, width):
    """filter_offset1 over an array of uniform numbers (any shape)."""
    u = np.asarray(u, np.float64)
    out = np.empty(u.size)
    _filter_rows(inverse_cdf_table(float(width)), u.ravel(), out)
    return out.reshape(u.shape)


@kernel
def _primary_rows(camera, px, py, lens, origin, direction, tmax):
    for i in range(len(px)):
        o, d, tmax[i] = primary_ray(camera, px[i], py[i], lens[i, 0], lens[i, 1])
        vector.store(origin, i, o)
        vector.store(direction, i, d)


def primary_rays(camera, px, py, lens_samples=None):
    """primary_ray over film positions px, py (n,): origins (n, 3), unit directions (n, 3), tmax (n,), all
    float64, and the camera's view axis (3,)."""
    px, py = np.ascontiguousarray(px, np.float64), np.ascontiguousarray(py, np.float64)
    lens = np.zeros((len(px), 2)) if lens_samples is None else np.ascontiguousarray(lens_samples, np.float64)
    table = camera_table(camera)
    if lens_samples is None:
        table = table._replace(aperture_radius=0.0)
    origin, direction, tmax = np.empty((len(px), 3)), np.empty((len(px), 3)), np.empty(len(px))
    _primary_rows(table, px, py, lens, origin, direction, tmax)
    return origin, direction, tmax, -camera.matrix[:3, 2]


@kernel
def _film_rows(camera, x, y, samples, salt, px, py, key, group):
    per_pixel = samples * samples
    for i in range(len(x)):
        for s in range(per_pixel):
            row = i * per_pixel + s
            px[row], py[row], key[row], group[row] = film_sample(camera, x[i], y[i], s, samples, salt)


def film_samples(x, y, samples, filter_width, frame_width, salt=0):
    """Film positions of N x N stratified, filter-importance-sampled samples in pixels (x, y) (m,) int.

    Returns px, py (n,) float64, owner (n,) int32 (which of the m pixels), the samples' random keys
    (n,) uint32 and their pixels' keys (n,) uint32, n = m * samples^2, samples of one pixel adjacent.
    """
    from .scene import Camera
    x, y = np.ascontiguousarray(x, np.int64), np.ascontiguousarray(y, np.int64)
    table = camera_table(Camera(width=frame_width, height=1), filter_width)
    n = len(x) * samples * samples
    px, py, key, group = np.empty(n), np.empty(n), np.empty(n, np.uint32), np.empty(n, np.uint32)
    _film_rows(table, x, y, samples, salt, px, py, key, group)
    owner = np.repeat(np.arange(len(x), dtype=np.int32), samples * samples)
    return px, py, owner, key, group


def pixel_samples(x0, y0, width, height, samples, filter_width, frame_width, salt=0):
    """film_samples for the block of pixels [x0, x0 + width) x [y0, y0 + height); owner is y * width + x."""
    index = np.arange(width * height)
    return film_samples(x0 + index % width, y0 + index // width, samples, filter_width, frame_width, salt)
