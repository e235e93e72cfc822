"""How the tracer's kernels are compiled and cached: the one place that configures numba.

Every per-ray, per-hit and per-sample loop of the tracer is a `@kernel` function: compiled by numba to
machine code on its first call, with the GIL released (the tile threads run kernels at the same time) and
cached on disk, so the compile happens once per install. No numba threading layer is used (see FACTS.md:
none is safe inside every Blender); the tile threads are the parallelism.

error_model="numpy": a float division by zero gives inf / nan as numpy does, instead of raising (the
Python model also adds a test to every division).

_nrt=False: without numba's runtime, arrays passed between compiled functions carry no reference counts.
With it, every call of a function that takes arrays (or tuples of them: the tables and queues) increments
and decrements each array's count atomically, which LLVM does not remove across calls it does not inline:
measured here, 58 ns per call of a world lookup taking a 6-array table, 9 ns without. The price: kernels
cannot allocate arrays; every array is made by the caller (numpy) and passed in.
"""
import hashlib
import os
import platform
import re
import shutil
import sys
import tempfile

import numba
from numba.core import caching

# -- the CPU the kernels are compiled for -------------------------------------------------------------------
# numba compiles for the host CPU by default, and the CPU's name and features are part of every cache entry's
# key: kernels compiled on one machine would load on no other. On x86-64 the tracer compiles for the
# x86-64-v3 level instead (AVX2, FMA, BMI2, MOVBE: Intel Haswell, 2013, AMD Excavator / Zen and later)
# whenever the host has all of it, so that the kernels compiled once when the Linux zip is built
# (scripts/kernel_cache.py) load on every such machine: the first render after installing loads them instead
# of compiling for a minute. Measured on this Zen 2 (znver2) against its own code: the images bit-identical,
# thin glassware and the glass sphere as fast, the glTF scene 12 % faster (best of two: 14.8 s / 17.0 s).
# A CPU without the level, another architecture, or a NUMBA_CPU_NAME of the user's own: numba's default (the
# host), compiled on the first render. numba reads the choice from the environment (it reloads its
# configuration from there before each compile), so it is set there, before any kernel is compiled or
# loaded. It is the process's: another extension's numba code in the same Blender compiles for the level too
# (its cache entries made for the host then miss once); a numba another extension used first keeps the CPU it
# started with (then the shipped kernels do not match and compile, as without them).

PORTABLE_CPU = "x86-64-v3"
PORTABLE_CPU_FEATURES = ("cmov", "cx8", "fxsr", "mmx", "sse", "sse2", "cx16", "popcnt", "sahf", "sse3",
                         "ssse3", "sse4.1", "sse4.2", "avx", "avx2", "bmi", "bmi2", "f16c", "fma", "lzcnt",
                         "movbe", "xsave")


def portable_cpu(machine, features):
    """The CPU name to compile for on a host of this architecture (platform.machine()) with these LLVM
    features ({name: bool}): PORTABLE_CPU when it has every feature of that level, else None (the host's)."""
    if machine.lower() not in ("x86_64", "amd64"):
        return None
    return PORTABLE_CPU if all(features.get(name, False) for name in PORTABLE_CPU_FEATURES) else None


def _choose_cpu():
    if "NUMBA_CPU_NAME" in os.environ:
        return
    try:
        import llvmlite.binding
        features = dict(llvmlite.binding.get_host_cpu_features())
    except Exception:         # LLVM cannot tell on this host: numba's default
        return
    if portable_cpu(platform.machine(), features):
        os.environ["NUMBA_CPU_NAME"] = PORTABLE_CPU
        os.environ["NUMBA_CPU_FEATURES"] = ""       # the level's own features, not the host's
        numba.config.reload_config()


_choose_cpu()


def codegen_key():
    """A short digest of what the machine code depends on beyond the sources: Python, numba, the target triple,
    the CPU name and features numba compiles for."""
    from numba.core.registry import cpu_target
    magic = cpu_target.target_context.codegen().magic_tuple()
    return hashlib.sha1(repr((sys.version_info[:2], numba.__version__, magic)).encode()).hexdigest()[:12]


kernel = numba.njit(nogil=True, cache=True, error_model="numpy", _nrt=False)

# What kernels call per ray or per hit: inlined into the caller by LLVM (its alwaysinline attribute).
# A call that is not inlined passes each array of its tables and queues as its 7 to 9 fields, by value:
# measured, a light lookup taking the 15-array light table cost 53 ns called and 9 ns inlined.
device = numba.njit(nogil=True, cache=True, error_model="numpy", _nrt=False, forceinline=True)


# -- the cache ----------------------------------------------------------------------------------------------
# numba's own cache is keyed per source file by its time stamp, and a kernel's entry holds the functions it
# inlined from other files: edit one of those and the stale kernel would still load. Its entries also name
# the tables' namedtuple classes by module path, which differs between the add-on inside Blender
# (bl_ext.user_default.whitted.tracer) and `python -m tracer` in the same folder: one could not read the
# other's entries (an import error, not a cache miss). So the tracer's kernels are cached under their own
# locator: one stamp for all the tracer's sources, one folder per package name.

TRACER_DIR = os.path.dirname(os.path.abspath(__file__))


def _source_stamp():
    digest = hashlib.sha1()
    for name in sorted(os.listdir(TRACER_DIR)):
        if name.endswith(".py"):
            with open(os.path.join(TRACER_DIR, name), "rb") as source:
                digest.update(name.encode() + b"\0" + source.read())
    return digest.hexdigest()


SOURCE_STAMP = _source_stamp()
CACHE_FOLDER = "numba-" + re.sub(r"[^A-Za-z0-9]+", "_", __package__ or "tracer")


def cache_folders():
    """Where the kernels are cached, in order of preference: next to the sources, else the user's cache."""
    from numba.misc.appdirs import AppDirs
    user = AppDirs(appname="whitted", appauthor=False).user_cache_dir
    return [os.path.join(TRACER_DIR, "__pycache__", CACHE_FOLDER),
            os.path.join(user, hashlib.sha1(TRACER_DIR.encode()).hexdigest()[:16], CACHE_FOLDER)]


class TracerCacheLocator(caching._CacheLocator):
    """numba cache locator for the functions of this folder's modules only (see above)."""

    def __init__(self, py_func, folder):
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = folder

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return SOURCE_STAMP

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        if os.path.dirname(os.path.abspath(py_file)) != TRACER_DIR:
            return None
        for folder in cache_folders():
            locator = cls(py_func, folder)
            try:
                locator.ensure_cache_path()
            except OSError:
                continue          # not writable: the next one
            return locator
        return None


def _writable(folder):
    """Whether a file can be made in folder, as numba's locator tests it (ensure_cache_path)."""
    try:
        tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


def seed_user_cache():
    """Where the folder next to the sources holds kernels (the Linux zip's) but cannot be written, as in an
    extension installed read-only for every user (Blender's system extensions, a farm's shared install),
    the locator passes it over for the user's cache folder: copy the kernels there first, once, so that
    they load instead of compiling. The entries are keyed by the sources' digest, not their path, so the
    copies are valid. Returns whether it copied."""
    shipped, user = cache_folders()
    if not os.path.isdir(shipped) or os.path.isdir(user) or _writable(shipped):
        return False
    partial = f"{user}.partial-{os.getpid()}"
    try:
        shutil.copytree(shipped, partial)
        os.replace(partial, user)       # whole or not at all: a half copy would never be completed
        return True
    except OSError:
        shutil.rmtree(partial, ignore_errors=True)
        return False


seed_user_cache()

_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl
if not any(getattr(locator, "__module__", None) == __name__ for locator in _IMPL._locator_classes):
    _IMPL._locator_classes.insert(0, TracerCacheLocator)
