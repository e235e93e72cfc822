"""Download every wheel blender_manifest.toml lists into wheels/, unmodified from the registry (make extension).

    python scripts/download_wheels.py [--manifest blender_manifest.toml] [--dest wheels]

Each wheel's file name says what to ask pip for: name, version, Python (cp311 -> 3.11) and platform tags
(every dotted one, since pip matches manylinux tags exactly). A wheel already in wheels/ is kept. Fails
naming the wheel when the registry serves another file name than the manifest's, or none.
"""
import argparse
import pathlib
import subprocess
import sys
import tomllib


def pip_request(wheel_name):
    """(requirement, python version, platform tags) for pip download from a wheel's file name."""
    name, version, python_tag, _abi, platforms = wheel_name.removesuffix(".whl").split("-")
    python = f"{python_tag[2]}.{python_tag[3:]}"      # cp311 -> 3.11
    return f"{name}=={version}", python, platforms.split(".")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", default="blender_manifest.toml")
    parser.add_argument("--dest", default="wheels")
    arguments = parser.parse_args()
    manifest = tomllib.loads(pathlib.Path(arguments.manifest).read_text())
    dest = pathlib.Path(arguments.dest)
    dest.mkdir(parents=True, exist_ok=True)
    for path in manifest["wheels"]:
        wheel = pathlib.PurePosixPath(path).name
        if (dest / wheel).is_file():
            continue
        requirement, python, platforms = pip_request(wheel)
        command = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
                   "--python-version", python, "--dest", str(dest), requirement]
        for platform in platforms:
            command += ["--platform", platform]
        subprocess.run(command, check=True)
        if not (dest / wheel).is_file():
            sys.exit(f"download_wheels: the registry's {requirement} for Python {python} on {'/'.join(platforms)} "
                     f"is not {wheel} (named in {arguments.manifest}); see what pip saved in {dest}/")


if __name__ == "__main__":
    main()
