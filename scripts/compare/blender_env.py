"""bpy with the built extension installed into a throwaway Blender user folder (as scripts/demo.py does), and
the Blender-version differences the scripts meet (4.2 LTS to the newest), in one place.

    import blender_env
    with blender_env.installed("dist/whitted-0.1.0-linux_x64.zip") as bpy:
        ...

Blender reads its user folder when bpy is first imported, so call this before anything imports bpy.
A fresh process that shares such a folder (BLENDER_USER_RESOURCES) calls load_user_preferences(bpy) first.
"""
import contextlib
import os
import pathlib
import shutil
import tempfile

EXTENSION_MODULE = "bl_ext.user_default.whitted"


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


def load_user_preferences(bpy, module=EXTENSION_MODULE):
    """Enable what the user folder's preferences enable, the installed extension among them, as Blender does at
    startup and the bpy module does not.

    Blender 4.2's bpy module crashes in bpy.ops.wm.read_userpref() in background mode (4.3 and later do not);
    there the extension is enabled by its module name instead.
    """
    if bpy.app.version < (4, 3, 0):
        import addon_utils
        addon_utils.enable(module, default_set=True, handle_error=None)
    else:
        bpy.ops.wm.read_userpref()
    if module not in bpy.context.preferences.addons:
        raise RuntimeError(f"{module} is not enabled in {os.environ.get('BLENDER_USER_RESOURCES')}")


def use_nodes(id_block):
    """Give a Material or World its node tree. From Blender 5.0 it always has one and use_nodes is deprecated
    (setting it warns; it goes in 6.0); before, the tree appears when use_nodes is set."""
    import bpy
    if bpy.app.version < (5, 0, 0):
        id_block.use_nodes = True
    return id_block.node_tree


def openexr_output(image_settings, multilayer=False):
    """Set a render's output to 32-bit OpenEXR, one layer or multilayer (every pass of every view layer).
    Blender 5.0 moved the choice between the two to media_type."""
    import bpy
    if bpy.app.version >= (5, 0, 0):
        image_settings.media_type = "MULTI_LAYER_IMAGE" if multilayer else "IMAGE"
    if bpy.app.version < (5, 0, 0) or not multilayer:
        image_settings.file_format = "OPEN_EXR_MULTILAYER" if multilayer else "OPEN_EXR"
    image_settings.color_depth = "32"
