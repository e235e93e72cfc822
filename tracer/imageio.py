"""Writing and reading render results: EXR (scene-linear float) through OpenEXR, PNG (sRGB) through Pillow."""
import numpy as np


def linear_to_srgb(linear):
    """The sRGB transfer function (IEC 61966-2-1) on [0, 1]-clipped linear values."""
    x = np.clip(np.nan_to_num(linear), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_to_linear(encoded):
    x = np.asarray(encoded, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def to_top_down(image):
    """Blender's rows are bottom-up; image files are top-down."""
    return np.ascontiguousarray(image[::-1])


def write_image(path, rgba):
    """Write a bottom-up (H, W, 4) float image: .exr keeps the float values, .png is sRGB 8-bit."""
    path = str(path)
    image = to_top_down(np.asarray(rgba, np.float32))
    if path.lower().endswith(".exr"):
        import OpenEXR
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        with OpenEXR.File(header, {"RGBA": image}) as exr:
            exr.write(path)
    elif path.lower().endswith(".png"):
        from PIL import Image
        encoded = np.empty(image.shape, np.float64)
        encoded[..., :3] = linear_to_srgb(image[..., :3])
        encoded[..., 3:] = np.clip(image[..., 3:], 0, 1)
        Image.fromarray(np.round(encoded * 255).astype(np.uint8), "RGBA").save(path)
    else:
        raise ValueError(f"{path}: unsupported image type (use .exr or .png)")


def read_image(path):
    """Read an image written by write_image back into a bottom-up (H, W, 4) float32 array (linear)."""
    path = str(path)
    if path.lower().endswith(".exr"):
        import OpenEXR
        with OpenEXR.File(path) as exr:
            channels = exr.channels()
            if "RGBA" in channels:
                image = channels["RGBA"].pixels
            else:
                image = np.stack([channels[c].pixels for c in "RGBA" if c in channels], axis=-1)
        return to_top_down(np.asarray(image, np.float32))
    from PIL import Image
    data = np.asarray(Image.open(path).convert("RGBA"), np.float64) / 255.0
    data[..., :3] = srgb_to_linear(data[..., :3])
    return to_top_down(data.astype(np.float32))
