"""Compiling the kernels before the first render, all at once, so that a render never compiles.

The kernels compile on their first call and are cached on disk (jit.py). Which kernels a render calls
depends on its scene (emitters, alpha, glass on a table, ...), so the first render of each new kind of
scene would compile a little more. warm_up() renders two tiny scenes that between them take every path a
render takes, then leaves a marker beside the cache: kernels_ready() says whether it is there, so that a
caller (the add-on) can say "compiling" while it runs. Every scene's tables have the same types (empty
tables are arrays of the same kinds), so these two compile every signature a render needs.
"""
import os

import numpy as np

from . import jit
from .programs import texture_programs
from .scene import (COORDS_UV, Lights, Materials, Scene, Settings, Textures, World, checker_texture,
                    image_texture, light_row, material_row)
from .shapes import box, look_at, merge, quad, sphere


def _marker(folder):
    # per source stamp and per machine code (Python, numba, CPU): the Linux zip ships the kernels of both its
    # Pythons for one CPU level (jit.py), and a machine they do not serve must see "not ready" and compile
    return os.path.join(folder, f"ready-{jit.SOURCE_STAMP}-{jit.codegen_key()}")


def kernels_ready():
    """Whether warm_up() has run with these sources, this Python, numba and CPU target (its marker is in a
    cache folder)."""
    return any(os.path.isfile(_marker(folder)) for folder in jit.cache_folders())


def _materials(alpha):
    """(material rows, the material programs: textures on the floor's colour and roughness, the metal's
    colour, the emitter's emission and the veil's transparency)."""
    rows = [
        material_row(name="floor", diffuse_color=(0.8, 0.8, 0.8), coat_weight=0.5, roughness=0.4,
                     specular_color=(1, 1, 1)),
        material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=(1.45, 1.5, 1.55),
                     roughness=0.0),
        material_row(name="metal", diffuse_color=(0, 0, 0), metal_weight=1.0, metal_color=(0.9, 0.6, 0.3),
                     roughness=0.3),
        material_row(name="emitter", diffuse_color=(0, 0, 0), emission=(4, 4, 4)),
        material_row(name="veil", diffuse_color=(0.5, 0.5, 0.5), alpha=alpha),
        material_row(name="mirror", diffuse_color=(0, 0, 0), mirror_color=(0.9, 0.9, 0.9), roughness=0.0),
        material_row(name="rough glass", diffuse_color=(0, 0, 0), transmission_weight=1.0, roughness=0.3),
    ]
    textured = {0: (0, ["diffuse_color", "roughness"]), 2: (1, ["metal_color"]), 3: (1, ["emission"])}
    if alpha < 1:
        textured[4] = (1, ["transparent_color"])
    programs = texture_programs(rows, _textures(), textured)
    return Materials.make(rows), programs


def _textures():
    image = np.random.default_rng(0).random((4, 4, 3)).astype(np.float32)
    return Textures.build([checker_texture((0.9, 0.9, 0.9), (0.1, 0.1, 0.1)),
                           image_texture(image, coordinates=COORDS_UV, srgb=True)])


def _scenes():
    """Two small scenes: one with an emitter (its probes), one with alpha (transparent shadows); glass
    standing on the floor (the coincident-surface probe), textures, rough and sharp lobes of every kind,
    every light type with and without a size, an HDRI world."""
    lights = Lights.make([light_row(kind="POINT", position=(0, 0, 3), strength=100),
                          light_row(kind="POINT", position=(1, 0, 3), strength=100, radius=0.2),
                          light_row(kind="SPOT", position=(0, 1, 3), strength=100, radius=0.1),
                          light_row(kind="SUN", direction=(0, 0.3, -1), strength=2, angle=0.1),
                          light_row(kind="AREA", position=(-1, 0, 2), strength=50, shape=1)])
    world = World(image=np.random.default_rng(1).random((4, 8, 3)).astype(np.float32), image_srgb=True)
    camera = look_at((0, -4, 2), (0, 0, 0.5), width=12, height=8)
    settings = Settings(samples=2, adaptive_threshold=0.001, adaptive_samples=2, depth_pass=True, normal_pass=True,
                        threads=1)
    common = [quad((0, 0, 0), (3, 0, 0), (0, 3, 0), material=0), box((0, 0, 0.5), 0.5, material=1),
              sphere((1.2, 0, 0.5), 0.4, material=2, segments=8, rings=4), quad((-1.2, 0, 0.5), (0.3, 0, 0),
                                                                               (0, 0, 0.3), material=5),
              sphere((0, 1.2, 0.4), 0.3, material=6, segments=8, rings=4)]
    lit = merge(*common, quad((0, 0, 2.5), (0.3, 0, 0), (0, -0.3, 0), material=3))
    veiled = merge(*common, quad((0, -1, 0.5), (0.5, 0, 0), (0, 0, 0.5), material=4))
    scenes = []
    for mesh, alpha in ((lit, 1.0), (veiled, 0.5)):
        materials, programs = _materials(alpha)
        scenes.append(Scene(mesh, materials, camera, lights, world, _textures(), settings, programs=programs))
    return scenes


def warm_up():
    """Compile (or load from the cache) every kernel a render calls, then leave the marker."""
    from .integrator import render
    for scene in _scenes():
        render(scene)
    for folder in jit.cache_folders():
        try:
            os.makedirs(folder, exist_ok=True)
            with open(_marker(folder), "w") as marker:
                marker.write("the kernels of these tracer sources are compiled and cached here\n")
            return
        except OSError:
            continue
