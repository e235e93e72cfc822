"""Compile the tracer's kernels into the Linux zip, so that its first render after installing loads them.

    python scripts/kernel_cache.py dist/whitted-0.1.0-linux_x64.zip --python .venv/bin/python \\
        --python .venv-5.3/bin/python

For each Python given (one per Python line the zip carries wheels for: 3.11 for Blender 4.2-5.0, 3.13 for
5.1 and later), a fresh process of that Python's bpy module installs the zip into a throwaway user folder,
as Install from Disk does, and runs tracer.warm_up() in the installed extension. The kernel cache it leaves
(tracer/__pycache__/numba-bl_ext_user_default_whitted_tracer/: numba's index and machine code per kernel, the
marker warm_up() writes) is then added to the zip at the same place. numba keys those entries by the tracer's
sources, Python, numba and the CPU they were compiled for (jit.py compiles for the x86-64-v3 level on every
host that has it), so they serve every such Linux machine; any other compiles on its first render as before.
Only an extension installed into the "user_default" repository finds them (the cache folder is named after
the package: bl_ext.user_default.whitted).
"""
import argparse
import concurrent.futures
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import zipfile

HERE = pathlib.Path(__file__).resolve().parent
PACKAGE = "bl_ext.user_default.whitted"
CACHE_FOLDER = "numba-" + (PACKAGE + ".tracer").replace(".", "_")
IN_ZIP = f"tracer/__pycache__/{CACHE_FOLDER}/"


def compile_in_child(zip_path, out_folder):
    """Run in the child: install, warm up, copy the cache folder to out_folder, print what it compiled for."""
    sys.path.insert(0, str(HERE / "compare"))
    import blender_env
    with blender_env.installed(zip_path) as bpy:
        import importlib
        tracer = importlib.import_module(PACKAGE + ".tracer")
        if tracer.kernels_ready():
            sys.exit(f"kernel_cache: {zip_path} already carries this Python's kernels")
        tracer.warm_up()
        folder = pathlib.Path(tracer.jit.cache_folders()[0])
        if folder.name != CACHE_FOLDER or not tracer.kernels_ready():
            sys.exit(f"kernel_cache: the kernels were cached in {folder}, not in the extension's {CACHE_FOLDER}")
        from numba.core.registry import cpu_target
        triple, cpu, features = cpu_target.target_context.codegen().magic_tuple()
        shutil.copytree(folder, out_folder, dirs_exist_ok=True)
        print(json.dumps({"python": sys.version.split()[0], "blender": bpy.app.version_string, "cpu": cpu,
                          "features": features, "files": len(os.listdir(folder))}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("zip", type=pathlib.Path)
    parser.add_argument("--python", action="append", required=True, help="a Python with the bpy module")
    parser.add_argument("--child", type=pathlib.Path, help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.child:
        compile_in_child(arguments.zip.resolve(), arguments.child)
        return
    with zipfile.ZipFile(arguments.zip) as package:
        if any(name.startswith(IN_ZIP) for name in package.namelist()):
            sys.exit(f"kernel_cache: {arguments.zip} has kernels already (build it again first)")
    work = pathlib.Path(tempfile.mkdtemp(prefix="whitted-kernel-cache-"))
    try:
        def child(python):
            out = work / pathlib.Path(python).parent.parent.name
            environment = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "BLENDER_USER"))}
            environment["HOME"] = str(work / "home")
            finished = subprocess.run([python, __file__, str(arguments.zip), "--python", python, "--child", str(out)],
                                      env=environment, capture_output=True, text=True, timeout=1800)
            if finished.returncode != 0:
                raise RuntimeError(f"{python}: {finished.stdout[-2000:]}{finished.stderr[-4000:]}")
            return out, json.loads(finished.stdout.strip().splitlines()[-1])

        # both Pythons at once: each compile runs on one core
        with concurrent.futures.ThreadPoolExecutor(len(arguments.python)) as pool:
            results = list(pool.map(child, arguments.python))
        added = 0
        with zipfile.ZipFile(arguments.zip, "a", compression=zipfile.ZIP_DEFLATED) as package:
            names = set()
            for out, report in results:
                if report["cpu"] != "x86-64-v3":
                    print(f"kernel_cache: warning: compiled for {report['cpu']} (NUMBA_CPU_NAME?), kernels that "
                          f"serve this CPU only")
                print(f"kernel_cache: Python {report['python']} (Blender {report['blender']}): {report['files']} "
                      f"files for {report['cpu']}")
                for path in sorted(out.iterdir()):
                    # each Python's files are its own (py311 / py313 in their names, a marker per codegen key)
                    if path.name in names:
                        sys.exit(f"kernel_cache: two Pythons both wrote {path.name}")
                    names.add(path.name)
                    package.write(path, IN_ZIP + path.name)
                    added += 1
        print(f"kernel_cache: {added} files added to {arguments.zip} ({arguments.zip.stat().st_size / 1e6:.0f} MB)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
