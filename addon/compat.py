"""Blender-version differences in one place (Blender 4.2 and newer)."""
import bpy


def light_temperature(light):
    """(use_temperature, kelvin) of a light; Blender 4.5 added light temperature, older ones have none."""
    return bool(getattr(light, "use_temperature", False)), float(getattr(light, "temperature", 6500.0))


def light_exposure(light):
    """Light exposure in stops; 0 before Blender 4.5."""
    return float(getattr(light, "exposure", 0.0))


def bump_shadowing():
    """The bump shadowing term of this Blender's Cycles (tracer.Settings.bump_shadowing): Blender 4.5 replaced
    Chiang et al.'s cubic by Conty Estevez et al.'s microfacet term (measured: 4.2, 4.3 and 4.4 render the
    cubic, 4.5 and 5.0 the microfacet one)."""
    return "MICROFACET" if bpy.app.version >= (4, 5, 0) else "CUBIC"


def uses_nodes(id_block):
    """Material.use_nodes / World.use_nodes: deprecated in 5.0 (always True), removed in 6.0."""
    if getattr(id_block, "node_tree", None) is None:
        return False
    # from 5.0 the node tree is always used: reading the flag would only print its deprecation
    return bpy.app.version >= (5, 0, 0) or bool(getattr(id_block, "use_nodes", True))


def give_nodes(id_block):
    """The node tree of a Material or World this add-on makes: before 5.0 it appears when use_nodes is set; from
    5.0 it is always there (and setting the flag prints a deprecation)."""
    if bpy.app.version < (5, 0, 0):
        id_block.use_nodes = True
    return id_block.node_tree


def active_output(node_tree, output_type):
    """The output node of output_type ('OUTPUT_MATERIAL', 'OUTPUT_WORLD') that Cycles renders, or None.

    Cycles picks the active output among those targeting All or Cycles.
    """
    outputs = [node for node in node_tree.nodes if node.type == output_type and not node.mute]
    for node in outputs:
        if getattr(node, "is_active_output", False) and getattr(node, "target", "ALL") in ("ALL", "CYCLES"):
            return node
    for node in outputs:
        if getattr(node, "target", "ALL") in ("ALL", "CYCLES"):
            return node
    return None


def exr_output(image_settings):
    """Set a render's output to one-layer 32-bit float OpenEXR. Blender 5.0 moved the choice between one layer
    and multilayer to media_type."""
    if bpy.app.version >= (5, 0, 0):
        image_settings.media_type = "IMAGE"
    image_settings.file_format = "OPEN_EXR"
    image_settings.color_depth = "32"
