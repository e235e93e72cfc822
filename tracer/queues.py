"""The work queues between Embree's queries: rays to intersect, shadow rays to test, emitter probes.

Each queue is a namedtuple of arrays, structure of arrays; kernels append to a queue through a cursor
(the next free row) and the integrator hands the filled rows to Embree.
"""
from collections import namedtuple

import numpy as np

from . import vector
from .jit import device

RayQueue = namedtuple("RayQueue", "origin direction tmax throughput escape sampled sample depth camera cover key "
                                  "group stratum absorption kind sharp")
# RayQueue.kind: what made the ray (which lights with a size it sees: scene.VISIBLE_*)
RAY_CAMERA, RAY_REFLECTION, RAY_TRANSMISSION = 0, 1, 2
RayQueue.__doc__ = """Rays to intersect: origin, direction (n, 3) float32 (unit), tmax (n,) float32;
throughput (n, 3) float32 (from the ray to its camera sample); escape (n, 3) float32, the weight of the light
the ray itself finds (the world where it escapes, the emission of what it hits): the throughput, except on
glossy rays of diffuse-and-glossy surfaces, whose light from other surfaces Cycles cuts (bsdf.closure_cut);
sampled (n,) float32: for glossy rays and rough glass's refracted rays their count per hit x the pdf they were
drawn with (for the multiple importance sampling of the lamps and, glossy, the emitters they find), else 0; sample (n,) int32 the camera sample (row of the
film); depth (n,) int32 specular bounces so far; camera (n,) bool reached straight from the camera (alpha
pass-through only); cover (n,) float32 the share of the sample's coverage carried; key (n,) uint32 the ray's
random key, group (n,) uint32 the key shared by the pixel's samples on the same path, stratum (n,) int32
which of the pixel's camera samples the ray serves (sampling.py); absorption (n, 3) float32 the Beer-Lambert
coefficient (per metre) of the medium the ray travels through (0: none); kind (n,) int8 RAY_CAMERA,
RAY_REFLECTION or RAY_TRANSMISSION (through alpha a ray keeps its kind); sharp (n,) bool its path from the camera
has only sharp bounces (mirrors, clear glass, alpha): a hit it makes while carrying most of its camera sample's
weight takes a camera hit's sampling budget (shading.first_budget)."""

ShadowQueue = namedtuple("ShadowQueue", "origin direction tmax light sample")
ShadowQueue.__doc__ = """Shadow rays: origin, direction (n, 3) float32, tmax (n,) float32, light (n, 3) float32
what reaches the camera sample (n,) int32 if nothing blocks the ray."""

ProbeQueue = namedtuple("ProbeQueue", "origin direction weight cos_s sample")
ProbeQueue.__doc__ = """Rays of a diffuse lobe that look for emitters (traced to their closest hit): origin,
direction (n, 3) float32, weight (n, 3) float32 (throughput x albedo / rays per hit), cos_s (n,) float32 with
the smooth normal, sample (n,) int32."""


EmittedQueue = namedtuple("EmittedQueue", "shadow light sample triangle weights toward")
EmittedQueue.__doc__ = """Points drawn on emitters whose material program computes the emission: the row of their
shadow ray (n,) int64 (-1: no shadows, the light goes to the film), the light without the emission (n, 3)
float32, sample (n,) int32, the triangle (n,) int32 and barycentric weights (n, 3) float32 of the point, the
direction towards it (n, 3) float32 (the emission is seen along its reverse)."""


def ray_queue(count):
    return RayQueue(np.empty((count, 3), np.float32), np.empty((count, 3), np.float32), np.empty(count, np.float32),
                    np.empty((count, 3), np.float32), np.empty((count, 3), np.float32), np.empty(count, np.float32),
                    np.empty(count, np.int32), np.empty(count, np.int32), np.empty(count, np.bool_),
                    np.empty(count, np.float32), np.empty(count, np.uint32), np.empty(count, np.uint32),
                    np.empty(count, np.int32), np.empty((count, 3), np.float32), np.empty(count, np.int8),
                    np.empty(count, np.bool_))


def shadow_queue(count):
    return ShadowQueue(np.empty((count, 3), np.float32), np.empty((count, 3), np.float32), np.empty(count, np.float32),
                       np.empty((count, 3), np.float32), np.empty(count, np.int32))


def probe_queue(count):
    return ProbeQueue(np.empty((count, 3), np.float32), np.empty((count, 3), np.float32),
                      np.empty((count, 3), np.float32), np.empty(count, np.float32), np.empty(count, np.int32))


def emitted_queue(count):
    return EmittedQueue(np.empty(count, np.int64), np.empty((count, 3), np.float32), np.empty(count, np.int32),
                        np.empty(count, np.int32), np.empty((count, 3), np.float32), np.empty((count, 3), np.float32))


def head(queue, count):
    """The first `count` rows of a queue (views)."""
    return type(queue)(*(field[:count] for field in queue))


def concatenate(queues):
    """One RayQueue of the rows of several (copies); None when they hold no rows."""
    queues = [queue for queue in queues if len(queue.sample)]
    if not queues:
        return None
    if len(queues) == 1:
        return queues[0]
    return RayQueue(*(np.concatenate(fields) for fields in zip(*queues)))


def copy(queue):
    return type(queue)(*(field.copy() for field in queue))


def check_fill(queue, count, what):
    """count rows were pushed into queue: more than it holds is a bug in the sizing (the pushes past its end
    were not written), never a wrong image."""
    if count > len(queue.sample):
        raise RuntimeError(f"internal error: {count} {what} for a queue of {len(queue.sample)}")


# The pushes write nothing past a queue's end (the integrator sizes queues for the most a batch can add, and
# treats a count past the end as the bug it is): a kernel must never write outside its arrays.

@device
def push_ray(queue, k, origin, direction, throughput, escape, sampled, sample, depth, camera, cover, key, group,
             stratum, absorption, kind, sharp):
    if k >= len(queue.sample):
        return
    vector.store(queue.origin, k, origin)
    vector.store(queue.direction, k, direction)
    queue.tmax[k] = np.inf
    vector.store(queue.throughput, k, throughput)
    vector.store(queue.escape, k, escape)
    queue.sampled[k] = sampled
    queue.sample[k] = sample
    queue.depth[k] = depth
    queue.camera[k] = camera
    queue.cover[k] = cover
    queue.key[k] = key
    queue.group[k] = group
    queue.stratum[k] = stratum
    vector.store(queue.absorption, k, absorption)
    queue.kind[k] = kind
    queue.sharp[k] = sharp


@device
def push_shadow(queue, k, origin, direction, tmax, light, sample):
    if k >= len(queue.sample):
        return
    vector.store(queue.origin, k, origin)
    vector.store(queue.direction, k, direction)
    queue.tmax[k] = tmax
    vector.store(queue.light, k, light)
    queue.sample[k] = sample


@device
def push_probe(queue, k, origin, direction, weight, cos_s, sample):
    if k >= len(queue.sample):
        return
    vector.store(queue.origin, k, origin)
    vector.store(queue.direction, k, direction)
    vector.store(queue.weight, k, weight)
    queue.cos_s[k] = cos_s
    queue.sample[k] = sample


@device
def push_emitted(queue, k, shadow, light, sample, triangle, weights, toward):
    if k >= len(queue.sample):
        return
    queue.shadow[k] = shadow
    vector.store(queue.light, k, light)
    queue.sample[k] = sample
    queue.triangle[k] = triangle
    vector.store(queue.weights, k, weights)
    vector.store(queue.toward, k, toward)
