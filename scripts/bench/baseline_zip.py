"""The linux-x64 extension zip of an earlier version of this repository, for make bench's speed-up column.

    .venv/bin/python scripts/bench/baseline_zip.py --ref cd87ae5 --out dist/baseline

The version at git `ref` (by default the last one whose tracer was numpy alone, before the compiled kernels)
is exported with `git archive`, its manifest cut down to the linux-x64 wheels (taken from wheels/, which
make extension fills), and built and validated with Blender's own extension builder, as make extension
builds the current one. Prints the zip's path. Built once per ref: an existing zip is kept.
"""
import argparse
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[2]
# The last commit whose tracer was numpy alone (issue 16 replaced it with compiled kernels).
NUMPY_TRACER = "cd87ae5"


def linux_manifest(text):
    """The manifest text with only its linux-x64 platform and wheels."""
    text = re.sub(r"^platforms = \[.*\]$", 'platforms = ["linux-x64"]', text, flags=re.MULTILINE)
    start = text.index("wheels = [")
    end = text.index("]", start)
    wheels = [line for line in text[start:end].splitlines()[1:] if "x86_64" in line and "linux" in line]
    return text[:start] + "wheels = [\n" + "\n".join(wheels) + "\n" + text[end:]


def blender_ext():
    return next(REPO.glob(".venv/lib/python3.11/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))


def build(ref, out):
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", ref], check=True, capture_output=True,
                            text=True).stdout.strip()
    target = out / f"whitted-{commit}-linux_x64.zip"
    if target.is_file():
        return target
    with tempfile.TemporaryDirectory(prefix="whitted-baseline-") as folder:
        source = pathlib.Path(folder) / "source"
        source.mkdir()
        archive = subprocess.run(["git", "-C", str(REPO), "archive", commit], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(source)], input=archive, check=True)
        manifest = source / "blender_manifest.toml"
        manifest.write_text(linux_manifest(manifest.read_text()))
        (source / "wheels").mkdir(exist_ok=True)
        for wheel in re.findall(r'"\./wheels/([^"]+\.whl)"', manifest.read_text()):
            if not (REPO / "wheels" / wheel).is_file():
                sys.exit(f"baseline_zip: wheels/{wheel}, which {commit} bundles, is missing (run make extension)")
            shutil.copy(REPO / "wheels" / wheel, source / "wheels" / wheel)
        built = pathlib.Path(folder) / "dist"
        built.mkdir()
        subprocess.run([sys.executable, str(blender_ext()), "build", "--source-dir", str(source), "--output-dir",
                        str(built), "--split-platforms"], check=True, capture_output=True)
        (zipped,) = built.glob("*.zip")
        subprocess.run([sys.executable, str(blender_ext()), "validate", str(zipped)], check=True, capture_output=True)
        shutil.move(zipped, target)
    return target


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ref", default=NUMPY_TRACER, help="the git commit to build (default: the numpy tracer's)")
    parser.add_argument("--out", default=str(REPO / "dist" / "baseline"))
    arguments = parser.parse_args()
    print(build(arguments.ref, pathlib.Path(arguments.out)))


if __name__ == "__main__":
    main()
