"""What Embree's own C API would save against embreex's `run`, on the rays a render really traces.

    .venv/bin/python scripts/bench/embree_api.py out/whitted-thin.npz [--rays 4000000]

The scene is an exported tracer.Scene (File > Export > Whitted Scene, or `profile_scene.py --npz`). The
script renders it on one thread, keeps the closest-hit and shadow queries it makes (every fourth call, up to
--rays of each; the render stops there), and traces them again two ways on the same triangles:

- embreex's EmbreeScene.run, as tracer/accel.py calls it;
- the libembree4 inside embreex's wheel through its C API (rtcIntersect1 / rtcOccluded1, one ray at a time
  as embreex does), called from a numba kernel through ctypes function pointers.

The two alternate on slices of 100 k rays (this machine's speed drifts by a third over minutes: only
neighbouring measurements compare) and the median of the per-slice time ratios is printed, with the BVH
build times at Embree's MEDIUM quality (embreex's) and HIGH. A measurement for a design question
(performance.md, 2026-12-18); the tracer itself traces through embreex only.
"""
import argparse
import ctypes
import dataclasses
import glob
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import numba  # noqa: E402
import embreex  # noqa: E402
from embreex import mesh_construction, rtcore_scene  # noqa: E402

SLICE = 100_000
INVALID = 0xFFFFFFFF
GEOMETRY_TRIANGLE, BUFFER_INDEX, BUFFER_VERTEX = 0, 0, 1
FORMAT_UINT3, FORMAT_FLOAT3 = 0x5003, 0x9003
QUALITY = {"MEDIUM": 1, "HIGH": 2}


def _library():
    path = glob.glob(os.path.join(os.path.dirname(embreex.__file__), os.pardir, "embreex.libs", "libembree4*"))
    if not path:
        sys.exit("embree_api: no libembree4 next to embreex (this script reads the Linux wheel's layout)")
    library = ctypes.CDLL(path[0])
    pointer, unsigned, size = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
    for name, result, arguments in (
            ("rtcNewDevice", pointer, [ctypes.c_char_p]), ("rtcNewScene", pointer, [pointer]),
            ("rtcNewGeometry", pointer, [pointer, unsigned]),
            ("rtcSetNewGeometryBuffer", pointer, [pointer, unsigned, unsigned, unsigned, size, size]),
            ("rtcCommitGeometry", None, [pointer]), ("rtcAttachGeometry", unsigned, [pointer, pointer]),
            ("rtcReleaseGeometry", None, [pointer]), ("rtcCommitScene", None, [pointer]),
            ("rtcSetSceneBuildQuality", None, [pointer, unsigned]), ("rtcGetDeviceError", unsigned, [pointer])):
        function = getattr(library, name)
        function.restype, function.argtypes = result, arguments
    return library


LIBRARY = _library()
# The kernels' view of the two queries: every pointer a 64-bit integer (the same registers in the x86-64 ABI).
_QUERY = ctypes.CFUNCTYPE(None, ctypes.c_uint64, ctypes.c_uint64, ctypes.c_uint64)
intersect1 = _QUERY(("rtcIntersect1", LIBRARY))
occluded1 = _QUERY(("rtcOccluded1", LIBRARY))


def build(device, vertices, triangles, quality):
    """A committed RTCScene of one triangle geometry; returns (scene, its build seconds)."""
    vertices = np.ascontiguousarray(vertices, np.float32)
    triangles = np.ascontiguousarray(triangles, np.uint32)
    scene = LIBRARY.rtcNewScene(device)
    LIBRARY.rtcSetSceneBuildQuality(scene, quality)
    geometry = LIBRARY.rtcNewGeometry(device, GEOMETRY_TRIANGLE)
    target = LIBRARY.rtcSetNewGeometryBuffer(geometry, BUFFER_VERTEX, 0, FORMAT_FLOAT3, 12, len(vertices))
    ctypes.memmove(target, vertices.ctypes.data, vertices.nbytes)
    target = LIBRARY.rtcSetNewGeometryBuffer(geometry, BUFFER_INDEX, 0, FORMAT_UINT3, 12, len(triangles))
    ctypes.memmove(target, triangles.ctypes.data, triangles.nbytes)
    LIBRARY.rtcCommitGeometry(geometry)
    LIBRARY.rtcAttachGeometry(scene, geometry)
    LIBRARY.rtcReleaseGeometry(geometry)
    started = time.perf_counter()
    LIBRARY.rtcCommitScene(scene)
    seconds = time.perf_counter() - started
    if LIBRARY.rtcGetDeviceError(device):
        sys.exit("embree_api: Embree reported an error while building the scene")
    return scene, seconds


@numba.njit(nogil=True)
def _start_ray(words, floats, origins, directions, tfar, i):
    # RTCRay: org xyz, tnear, dir xyz, time, tfar, mask, id, flags (12 words); RTCHit follows from word 12
    floats[0], floats[1], floats[2], floats[3] = origins[i, 0], origins[i, 1], origins[i, 2], 0.0
    floats[4], floats[5], floats[6], floats[7] = directions[i, 0], directions[i, 1], directions[i, 2], 0.0
    floats[8] = tfar[i]
    words[9], words[10], words[11] = INVALID, 0, 0


@numba.njit(nogil=True)
def trace_closest(scene, origins, directions, tfar, primitive, distance, record):
    words, floats = record, record.view(np.float32)
    address = record.ctypes.data
    for i in range(len(origins)):
        _start_ray(words, floats, origins, directions, tfar, i)
        words[17], words[18], words[19] = INVALID, INVALID, INVALID     # primID, geomID, instID
        intersect1(scene, address, 0)
        primitive[i] = -1 if words[18] == INVALID else np.int32(words[17])
        distance[i] = floats[8]


@numba.njit(nogil=True)
def trace_occluded(scene, origins, directions, tfar, blocked, record):
    words, floats = record, record.view(np.float32)
    address = record.ctypes.data
    for i in range(len(origins)):
        _start_ray(words, floats, origins, directions, tfar, i)
        occluded1(scene, address, 0)
        blocked[i] = floats[8] < 0.0        # Embree 4 marks an occluded ray with tfar = -inf


def aligned_record():
    """128 bytes on a 64-byte boundary (an RTCRayHit is 80-96 bytes, 16-aligned), as uint32 words."""
    raw = np.zeros(256, np.uint8)
    start = (-raw.ctypes.data) % 64
    return raw[start:start + 128].view(np.uint32)


class _Enough(Exception):
    pass


def capture(scene, limit):
    """The closest-hit and shadow queries of a one-thread render of `scene`, every fourth call, up to
    `limit` rays of each: {'closest': (origins, directions, tfar), 'shadow': (...)}."""
    from tracer import accel, render
    kept = {"closest": [], "shadow": []}
    calls = {"closest": 0, "shadow": 0}
    original = {"closest": accel.Accelerator.intersect, "shadow": accel.Accelerator.occluded}

    def full(kind):
        return sum(len(batch[0]) for batch in kept[kind]) >= limit

    def keeping(kind):
        def query(self, origins, directions, tfar):
            if full("closest") and full("shadow"):
                raise _Enough
            calls[kind] += 1
            if calls[kind] % 4 == 0 and not full(kind):
                kept[kind].append((np.array(origins, np.float32), np.array(directions, np.float32),
                                   np.array(tfar, np.float32)))
            return original[kind](self, origins, directions, tfar)
        return query

    accel.Accelerator.intersect, accel.Accelerator.occluded = keeping("closest"), keeping("shadow")
    try:
        render(scene, dataclasses.replace(scene.settings, threads=1))
    except _Enough:
        pass
    finally:
        accel.Accelerator.intersect, accel.Accelerator.occluded = original["closest"], original["shadow"]
    return {kind: tuple(np.concatenate(part)[:limit] for part in zip(*batches)) for kind, batches in kept.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("npz", help="an exported tracer.Scene")
    parser.add_argument("--rays", type=int, default=4_000_000, help="closest-hit and shadow rays to keep, each")
    arguments = parser.parse_args()

    import tracer
    scene = tracer.Scene.load(arguments.npz)
    if not tracer.kernels_ready():
        tracer.warm_up()
    rays = capture(scene, arguments.rays)
    if not len(rays["closest"][0]) or not len(rays["shadow"][0]):
        sys.exit("embree_api: the render made no closest-hit or no shadow query")
    keep = tracer.accel.valid_triangles(scene.mesh.vertices, scene.mesh.triangles)
    vertices = np.ascontiguousarray(scene.mesh.vertices, np.float32)
    triangles = np.ascontiguousarray(scene.mesh.triangles[keep], np.int32)

    embree = rtcore_scene.EmbreeScene(robust=False)
    mesh_construction.TriangleMesh(embree, vertices, triangles)
    started = time.perf_counter()
    embree.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), dists=np.ones(1, np.float32))
    embreex_build = time.perf_counter() - started
    device = LIBRARY.rtcNewDevice(None)
    scenes = {name: build(device, vertices, triangles, quality) for name, quality in QUALITY.items()}
    record = aligned_record()
    for kind in ("closest", "shadow"):     # compile the two kernels before anything is timed
        query(kind, "C", embree, scenes["MEDIUM"][0], *(a[:1] for a in rays[kind]), record)
    print(f"{len(triangles):,} triangles; {len(rays['closest'][0]):,} closest-hit and {len(rays['shadow'][0]):,} "
          f"shadow rays of the render; BVH build: embreex {embreex_build:.3f} s, C API MEDIUM "
          f"{scenes['MEDIUM'][1]:.3f} s, HIGH {scenes['HIGH'][1]:.3f} s")

    for kind in ("closest", "shadow"):
        origins, directions, tfar = rays[kind]
        for quality in QUALITY:
            handle = scenes[quality][0]
            ratios, same = [], 0
            for number, start in enumerate(range(0, len(origins), SLICE)):
                o, d, t = (np.ascontiguousarray(a[start:start + SLICE]) for a in (origins, directions, tfar))
                seconds, answers = {}, {}
                # each slice both ways, in turns first (the second finds the BVH's nodes in the caches)
                for way in (("embreex", "C") if number % 2 == 0 else ("C", "embreex")):
                    began = time.perf_counter()
                    answers[way] = query(kind, way, embree, handle, o, d, t, record)
                    seconds[way] = time.perf_counter() - began
                ratios.append(seconds["C"] / max(seconds["embreex"], 1e-9))
                same += int(np.count_nonzero(answers["C"] == answers["embreex"]))
            ratios = np.array(ratios)
            print(f"{kind:8s} C API ({quality}) / embreex: median {np.median(ratios):.3f} "
                  f"(quartiles {np.percentile(ratios, 25):.3f}-{np.percentile(ratios, 75):.3f}, {len(ratios)} slices); "
                  f"the same answer for {same / len(origins):.5%} of the rays")


def query(kind, way, embree, handle, origins, directions, tfar, record):
    """One slice traced one way: the primitive ids (closest) or whether blocked (shadow)."""
    n = len(origins)
    if way == "embreex":
        if kind == "closest":
            return embree.run(origins, directions, dists=tfar.copy(), output=1)["primID"]
        return embree.run(origins, directions, dists=tfar.copy(), query="OCCLUDED") >= 0
    if kind == "closest":
        primitive, distance = np.empty(n, np.int32), np.empty(n, np.float32)
        trace_closest(handle, origins, directions, tfar, primitive, distance, record)
        return primitive
    blocked = np.empty(n, np.bool_)
    trace_occluded(handle, origins, directions, tfar, blocked, record)
    return blocked


if __name__ == "__main__":
    main()
