"""bpy with the built extension installed into a throwaway Blender user folder (as scripts/demo.py does).

    import blender_env
    with blender_env.installed("dist/whitted-0.1.0-linux_x64.zip") as bpy:
        ...

Blender reads its user folder when bpy is first imported, so call this before anything imports bpy.
"""
import contextlib
import os
import pathlib
import shutil
import tempfile


@contextlib.contextmanager
def installed(zip_path):
    """Yield the bpy module with the extension in zip_path installed and enabled; the user folder is removed after."""
    user_folder = tempfile.mkdtemp(prefix="whitted-compare-user-")
    os.environ["BLENDER_USER_RESOURCES"] = user_folder
    try:
        import bpy
        package = pathlib.Path(zip_path).resolve()
        result = bpy.ops.extensions.package_install_files(repo="user_default", filepath=str(package),
                                                          enable_on_install=True)
        if result != {"FINISHED"}:
            raise RuntimeError(f"installing {package} failed: {result}")
        yield bpy
    finally:
        shutil.rmtree(user_folder, ignore_errors=True)
