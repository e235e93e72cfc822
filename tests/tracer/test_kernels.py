"""The compiled kernels: compiled once by warm_up(), cached on disk, found again by a new process, and in the
user's cache folder where the tracer's own folder cannot hold the cache."""
import json
import os
import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]

# Renders scenes of every kind after warm_up() and counts what numba compiles. Run in a fresh process on a
# copy of the tracer, so that nothing is cached yet: the count cannot be zero for having run before.
SCRIPT = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from numba.core import event
compiled = []
class Count(event.Listener):
    def on_start(self, ev): pass
    def on_end(self, ev): compiled.append(ev.data["dispatcher"].py_func.__qualname__)
event.register("numba:compile", Count())
import numpy as np
import tracer
from tracer import jit, warmup
from tracer.scene import COORDS_GENERATED
from tracer.shapes import box, look_at, merge, quad, sphere

ready_before = tracer.kernels_ready()
started = time.perf_counter()
tracer.warm_up()
warm_seconds = time.perf_counter() - started
at_warm_up = len(compiled)

def scene(materials, lights, world, **settings):
    mesh = merge(quad((0, 0, 0), (4, 0, 0), (0, 4, 0)), sphere((0, 0, 1), 0.8, material=1, segments=12, rings=6),
                 box((1.5, 0, 0.3), 0.3, material=len(materials) - 1))
    return tracer.Scene(mesh, tracer.Materials.make(materials), look_at((0, -5, 2), (0, 0, 0.5), width=16, height=12),
                        tracer.Lights.make(lights), world, settings=tracer.Settings(**settings))

row = tracer.material_row
plain = scene([row(), row(mirror_color=(0.9, 0.9, 0.9)), row(diffuse_color=(0.2, 0.5, 0.8))],
              [tracer.light_row(position=(0, 0, 4))], tracer.World(color=(0.1, 0.1, 0.1)), samples=1)
schlick = scene([row(roughness=0.7, coat_weight=0.5, specular_color=(1, 1, 1)),
                 row(transmission_weight=1, roughness=0.2, diffuse_color=(0, 0, 0)), row(emission=(3, 2, 1))],
                [tracer.light_row(kind="AREA", position=(0, 0, 3), shape=1)], tracer.World(color=(0, 0, 0)),
                fresnel="SCHLICK", film_transparent=True, samples=3, depth_pass=True)
image = tracer.World(image=np.random.default_rng(2).random((8, 16, 3)).astype(np.float32))
veiled = scene([row(alpha=0.3), row(transmission_weight=1, diffuse_color=(0, 0, 0)), row(metal_weight=1)],
               [tracer.light_row(kind="SPOT", position=(0, 0, 3), radius=0.3),
                tracer.light_row(kind="SUN", angle=0.2)], image, samples=2, env_samples=4, normal_pass=True)
for each in (plain, schlick, veiled):
    tracer.render(each)
print(json.dumps({"ready_before": ready_before, "ready_after": tracer.kernels_ready(), "warm_seconds": warm_seconds,
                  "at_warm_up": at_warm_up, "after_warm_up": compiled[at_warm_up:],
                  "cache": [str(folder) for folder in jit.cache_folders()]}))
"""


# Prepended to SCRIPT: the tracer's own __pycache__ folders refuse new files, as a read-only install's do
# (the tests run as root, whom permissions do not stop): numba's locator and jit._writable both test a folder
# with tempfile.TemporaryFile.
READ_ONLY = r"""
import tempfile
_made = tempfile.TemporaryFile
def _refuse(*args, dir=None, **kwargs):
    if dir is not None and "__pycache__" in str(dir) and str(dir).startswith(sys.argv[1]):
        raise PermissionError(13, "read-only", dir)
    return _made(*args, dir=dir, **kwargs)
tempfile.TemporaryFile = _refuse
"""


def _run(root, home, read_only=False):
    env = dict(os.environ, HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"))
    code = "import sys\n" + READ_ONLY + SCRIPT if read_only else SCRIPT
    finished = subprocess.run([sys.executable, "-c", code, str(root)], env=env, capture_output=True, text=True,
                              timeout=600)
    assert finished.returncode == 0, finished.stderr[-3000:]
    return json.loads(finished.stdout.strip().splitlines()[-1])


def test_warm_up_compiles_every_kernel_once_and_a_new_process_finds_them_in_the_users_cache(tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(ROOT / "tracer", root / "tracer", ignore=shutil.ignore_patterns("__pycache__"))
    # the tracer's own folder cannot hold a cache here (its __pycache__ is a file), as in an install folder
    # the user may not write to
    (root / "tracer" / "__pycache__").write_text("not a folder")
    home = tmp_path / "home"
    cold = _run(root, home)
    assert not cold["ready_before"] and cold["ready_after"]
    assert cold["at_warm_up"] > 20, "warm_up compiled the kernels"
    # whatever a render of any kind calls, warm_up compiled already
    assert cold["after_warm_up"] == []
    user_cache = pathlib.Path(cold["cache"][1])
    assert user_cache.is_relative_to(home) and any(user_cache.glob("*.nbi")), "cached in the user's cache folder"
    warm = _run(root, home)
    assert warm["ready_before"] and warm["at_warm_up"] == 0 and warm["after_warm_up"] == []
    # Those kernels shipped next to the sources (as the Linux zip's are), in a folder that cannot be written,
    # and a new user: jit.seed_user_cache copies them to that user's cache, where they load; nothing compiles.
    (root / "tracer" / "__pycache__").unlink()
    shutil.copytree(user_cache, root / "tracer" / "__pycache__" / user_cache.name)
    other = tmp_path / "other-user"
    shipped = _run(root, other, read_only=True)
    assert shipped["ready_before"] and shipped["at_warm_up"] == 0 and shipped["after_warm_up"] == [], shipped
    seeded = pathlib.Path(shipped["cache"][1])
    assert seeded.is_relative_to(other) and len(list(seeded.glob("*.nbi"))) == len(list(user_cache.glob("*.nbi")))


def test_the_kernels_compile_for_the_x86_64_v3_level_where_the_host_has_it():
    """jit.py compiles for x86-64-v3 (AVX2, FMA, BMI2, ...) on every x86-64 host that has all of it, so that
    kernels compiled elsewhere (the Linux zip's) load; any other host keeps numba's default, its own CPU."""
    import platform
    import llvmlite.binding
    from numba.core.registry import cpu_target
    from tracer import jit
    full = {name: True for name in jit.PORTABLE_CPU_FEATURES}
    assert jit.portable_cpu("x86_64", full) == jit.portable_cpu("AMD64", full) == "x86-64-v3"
    assert jit.portable_cpu("x86_64", dict(full, avx2=False)) is None         # Sandy / Ivy Bridge
    assert jit.portable_cpu("x86_64", dict(full, movbe=False)) is None
    assert jit.portable_cpu("arm64", full) is None and jit.portable_cpu("aarch64", full) is None
    # this machine (tests run without a NUMBA_CPU_NAME of their own): the choice reached numba's code generator,
    # and so its cache keys
    host = jit.portable_cpu(platform.machine(), dict(llvmlite.binding.get_host_cpu_features()))
    _triple, cpu, features = cpu_target.target_context.codegen().magic_tuple()
    if host:
        assert (cpu, features) == ("x86-64-v3", "") and os.environ["NUMBA_CPU_NAME"] == "x86-64-v3"
    else:
        assert cpu == llvmlite.binding.get_host_cpu_name() and "NUMBA_CPU_NAME" not in os.environ


def test_the_marker_names_the_sources_and_the_machine_code():
    """kernels_ready() looks for a marker per tracer sources and per Python, numba and CPU target: the Linux
    zip's markers for Python 3.11 and 3.13 sit side by side, and a machine they do not serve compiles."""
    from tracer import jit, warmup
    name = os.path.basename(warmup._marker("folder"))
    assert name == f"ready-{jit.SOURCE_STAMP}-{jit.codegen_key()}"
    assert len(jit.codegen_key()) == 12 and jit.codegen_key() == jit.codegen_key()
