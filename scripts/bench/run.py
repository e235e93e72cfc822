"""make bench: render every benchmark scene through Blender with WHITTED (and Cycles at 64 samples), each in
a fresh process, then write out/bench.json and print the table and the issue's targets.

    .venv/bin/python scripts/bench/run.py --zip dist/whitted-0.1.0-linux_x64.zip --out out
    .venv/bin/python scripts/bench/run.py --zip ... --scenes classic_540p glass_sphere_10k --no-cycles
    .venv/bin/python scripts/bench/run.py --zip ... --rounds 2      # every scene twice, best of each kept
    .venv/bin/python scripts/bench/run.py --zip ... --baseline-zip dist/baseline/whitted-cd87ae5-linux_x64.zip

--baseline-zip renders every scene again with an earlier version's zip (scripts/bench/baseline_zip.py builds
it; make bench: the numpy tracer's), right after the current one's in the same round and before it in the
next, so that both see the same machine: the records get baseline_* times and the table a speed-up column.
The current zip renders the scene a second time beside it at the numpy tracer's ray-tree limits (Max Depth 8,
no Roulette: render_one.py NUMPY_LIMITS), so that the speed-up compares the same image (limits_* fields).
Before the scenes, the kernels' start-up is measured (startup.py): the first render after installing (an
empty kernel cache, a fresh process: compile and render) and the one after it (a fresh process, warm cache);
the scenes then render with the kernels compiled (--no-startup: compiled, not measured).

This machine's speed drifts by 10-40 % over minutes (the same code, Embree's own time per ray included), so
one run's timings can disagree with the next's. --rounds N renders the whole list N times over, round after
round, so that the renders of one scene are minutes apart; each scene keeps its fastest Whitted render and
its fastest Cycles render, and the records list every round's times (render_seconds_rounds, ...).
"""
import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import report  # noqa: E402
import bench_scenes  # noqa: E402  (bpy-free until a builder runs)

INSTALL = """
import sys, bpy
result = bpy.ops.extensions.package_install_files(repo="user_default", filepath=sys.argv[1], enable_on_install=True)
if result != {"FINISHED"}:
    sys.exit(f"installing {sys.argv[1]} failed: {result}")
bpy.ops.wm.save_userpref()
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zip", required=True, help="the linux-x64 extension zip (make extension)")
    parser.add_argument("--out", default="out", help="folder for bench.json; images go to <out>/bench/")
    parser.add_argument("--scenes", nargs="*", default=list(bench_scenes.SCENES), help="a subset of the scenes")
    parser.add_argument("--no-cycles", action="store_true", help="skip the Cycles renders")
    parser.add_argument("--cycles-samples", type=int, default=64)
    parser.add_argument("--json", default=None, help="where to write the records (default <out>/bench.json)")
    parser.add_argument("--references", action="store_true",
                        help="also render each scene's 2048-sample Cycles reference where it is not cached "
                             "(out/bench/cache), after its Whitted render, so that its row gets FLIP scores; slow "
                             "(Suzanne about 10 min, the instances 17)")
    parser.add_argument("--rounds", type=int, default=1,
                        help="render the list this many times over and keep each scene's fastest renders")
    parser.add_argument("--baseline-zip", help="also render every scene with this (earlier version's) zip")
    parser.add_argument("--no-startup", action="store_true", help="skip the kernels' start-up measurement")
    arguments = parser.parse_args()
    unknown = set(arguments.scenes) - set(bench_scenes.SCENES)
    if unknown:
        sys.exit(f"bench: unknown scenes {sorted(unknown)}; known: {list(bench_scenes.SCENES)}")
    out = pathlib.Path(arguments.out).resolve()
    images = out / "bench"
    images.mkdir(parents=True, exist_ok=True)
    json_path = pathlib.Path(arguments.json).resolve() if arguments.json else out / "bench.json"

    started = time.perf_counter()
    # One throwaway Blender user folder with the extension installed; every scene's process shares it, and the
    # kernels compiled there, first by the start-up measurement (or the warm-up without it).
    user_folder = install(arguments.zip)
    baseline_folder = install(arguments.baseline_zip) if arguments.baseline_zip else None
    try:
        startup = measure_startup(user_folder, runs=("cold",) if arguments.no_startup else ("cold", "warm"))
        if arguments.no_startup:
            startup = None
        else:
            # the first render where the zip's compiled kernels do not serve (other platforms, older CPUs)
            bare_folder = install(arguments.zip, without_kernels=True)
            try:
                startup.update(measure_startup(bare_folder, runs=("compiling",)))
            finally:
                shutil.rmtree(bare_folder, ignore_errors=True)
        env = environment(user_folder)
        rounds = []
        for round_index in range(max(1, arguments.rounds)):
            rounds.append([])
            for name in arguments.scenes:
                # alternate which version renders first, round by round
                baseline = limits = None
                if baseline_folder and round_index % 2:
                    baseline = run_scene(name, environment(baseline_folder), images, baseline_folder, arguments,
                                         baseline=True)
                    limits = run_scene(name, env, images, user_folder, arguments, baseline=True, numpy_limits=True)
                record = run_scene(name, env, images, user_folder, arguments)
                if baseline_folder and not round_index % 2:
                    limits = run_scene(name, env, images, user_folder, arguments, baseline=True, numpy_limits=True)
                    baseline = run_scene(name, environment(baseline_folder), images, baseline_folder, arguments,
                                         baseline=True)
                if baseline is not None:
                    record.update({f"baseline_{key}": baseline[key] for key in BASELINE_FIELDS})
                    record.update({f"limits_{key}": limits[key] for key in BASELINE_FIELDS})
                rounds[-1].append(record)
                print(f"bench: {name}: whitted {record['whitted_wall_seconds']:.1f} s"
                      + (f" (baseline {record['baseline_whitted_wall_seconds']:.1f} s)" if baseline else "")
                      + (f", cycles {record['cycles_seconds']:.1f} s" if record["cycles_seconds"] else "")
                      + f", peak {record['peak_rss_mb']:.0f} MB"
                      + (f" (round {round_index + 1})" if arguments.rounds > 1 else ""), flush=True)
        records = merge_rounds(rounds)
    finally:
        shutil.rmtree(user_folder, ignore_errors=True)
        if baseline_folder:
            shutil.rmtree(baseline_folder, ignore_errors=True)

    for record in records:
        record.update(report.flip_scores(record, out))
    total = time.perf_counter() - started
    json_path.write_text(json.dumps(records, indent=1) + "\n")
    if startup is not None:
        report.startup_path(json_path).write_text(json.dumps(startup, indent=1) + "\n")
    print()
    print(report.table(records))
    print()
    print(report.targets(records, startup))
    best = f" (the best of {arguments.rounds} rounds per scene)" if arguments.rounds > 1 else ""
    print(f"\nbench: {len(records)} scenes{best} in {total / 60:.1f} min on {report.machine()}; records in {json_path}")


# times measured in each round; a merged record keeps the best of each and lists them all as <name>_rounds
ROUND_TIMES = ("render_seconds", "whitted_wall_seconds", "embree_seconds", "cycles_seconds",
               "baseline_render_seconds", "limits_render_seconds")
# what a record keeps of the baseline version's render of its scene, as baseline_<field>, and of this version's
# at the baseline's ray-tree limits, as limits_<field>
BASELINE_FIELDS = ("render_seconds", "whitted_wall_seconds", "embree_seconds", "rays", "peak_rss_mb",
                   "load_average")


def install(zip_path, without_kernels=False):
    """A throwaway Blender user folder with the extension of zip_path installed (its path). without_kernels:
    the compiled kernels the Linux zip carries are removed, as on a machine they do not serve."""
    folder = tempfile.mkdtemp(prefix="whitted-bench-user-")
    subprocess.run([sys.executable, "-c", INSTALL, str(pathlib.Path(zip_path).resolve())], env=environment(folder),
                   check=True, capture_output=True, text=True, cwd=tempfile.gettempdir())
    if without_kernels:
        for cache in pathlib.Path(folder).glob("extensions/*/whitted/tracer/__pycache__/numba-*"):
            shutil.rmtree(cache)
    return folder


def environment(user_folder):
    # WHITTED_MEASURE_MEMORY: the engine records its own memory (addon/engine.py _memory)
    return dict(os.environ, BLENDER_USER_RESOURCES=user_folder, WHITTED_MEASURE_MEMORY="1")


def measure_startup(folder, runs=("cold", "warm")):
    """startup.py in fresh processes on the fresh install in `folder`: the first finds the kernels the zip
    carries, or none (cold), the second those the first left (warm). {kind: record}."""
    result = {}
    for kind in runs:
        finished = subprocess.run([sys.executable, str(HERE / "startup.py")], env=environment(folder),
                                  capture_output=True, text=True, cwd=tempfile.gettempdir())
        if finished.returncode != 0:
            sys.exit(f"bench: start-up ({kind}) failed:\n{finished.stdout[-3000:]}\n{finished.stderr[-3000:]}")
        result[kind] = json.loads(finished.stdout.strip().splitlines()[-1])
        print(f"bench: start-up {kind}: {result[kind]['process_seconds']:.1f} s in all, first render "
              f"{result[kind]['render_seconds']:.1f} s (compile {result[kind]['compile_seconds']:.1f} s)", flush=True)
    return result


def merge_rounds(rounds):
    """One record per scene from rounds (lists of records in the same scene order): the Whitted fields of
    the round whose render was fastest, the fastest Cycles time (its own, apart), every round's times."""
    if len(rounds) == 1:
        return rounds[0]
    merged = []
    for records in zip(*rounds):
        best = dict(min(records, key=lambda record: record["render_seconds"]))
        cycles = [record["cycles_seconds"] for record in records if record.get("cycles_seconds")]
        best["cycles_seconds"] = min(cycles) if cycles else best.get("cycles_seconds")
        for name in ROUND_TIMES:
            best[f"{name}_rounds"] = [record.get(name) for record in records]
        best["rounds"] = len(records)
        merged.append(best)
    return merged


def run_scene(name, env, images, user_folder, arguments, baseline=False, numpy_limits=False):
    """One scene in a fresh process (its own peak RSS); returns its record. baseline: a render for the speed-up
    column (the other version's, or this one's with numpy_limits), Whitted alone, no images kept."""
    record_path = pathlib.Path(user_folder) / f"{name}.json"
    command = [sys.executable, str(HERE / "render_one.py"), name, "--out", str(images), "--record", str(record_path),
               "--cycles-samples", str(arguments.cycles_samples)]
    _, with_cycles, with_images = bench_scenes.SCENES[name]
    if with_cycles and not arguments.no_cycles and not baseline:
        command.append("--cycles")
    if not with_images or baseline:
        command.append("--no-images")
    if arguments.references and with_cycles and with_images and not baseline:
        command.append("--make-reference")
    if numpy_limits:
        command.append("--numpy-limits")
    finished = subprocess.run(command, env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    if finished.returncode != 0 or not record_path.is_file():
        sys.exit(f"bench: {name} failed (exit {finished.returncode}):\n{finished.stdout[-3000:]}\n{finished.stderr[-3000:]}")
    return json.loads(record_path.read_text())


if __name__ == "__main__":
    main()
