"""Image differences between renders: FLIP (LDR) and PSNR on sRGB-encoded images. No bpy and no relative imports.

The one copy of these metrics: the Compare with Cycles operator imports it from the add-on, and `make compare`
(scripts/compare/metrics.py) loads this file from the checkout.

Both images are scene-linear (from EXR); each is clipped to [0, 1] and sRGB-encoded here in the same way,
so Blender's view transform (AgX by default) cannot hide or add differences.
"""
import numpy as np

# The difference image shown where FLIP is missing: |sRGB difference| times this, so that a difference of
# 1/4 (a 64-step error in 8 bits) is white.
DIFFERENCE_GAIN = 4.0


def srgb(linear):
    """(h, w, 3) scene-linear -> sRGB-encoded in [0, 1] (the piecewise IEC 61966-2-1 curve), after clipping."""
    linear = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055).astype(np.float32)


def flip_problem():
    """'' when FLIP can be computed (the flip-evaluator package imports), else why not, for the user."""
    try:
        import flip_evaluator  # noqa: F401
    except (ImportError, OSError) as error:     # OSError: a native library that does not load
        return f"FLIP needs the flip-evaluator package, which does not load here ({error})"
    return ""


def flip(reference, test):
    """(mean FLIP, (h, w, 3) magma heatmap in [0, 1]) of two scene-linear images, LDR FLIP on their sRGB encoding."""
    import flip_evaluator

    heatmap, mean, _parameters = flip_evaluator.evaluate(srgb(reference), srgb(test), "LDR")
    return float(mean), np.asarray(heatmap, np.float32)


def psnr(reference, test):
    """PSNR in dB of the sRGB-encoded images (peak 1); inf when they are equal."""
    mse = float(np.mean((srgb(reference).astype(np.float64) - srgb(test)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def difference(reference, test, gain=DIFFERENCE_GAIN):
    """(h, w, 3) display image in [0, 1]: |sRGB difference| per channel times gain, the stand-in for FLIP's map."""
    return np.clip(np.abs(srgb(reference).astype(np.float64) - srgb(test)) * gain, 0.0, 1.0).astype(np.float32)


def mean_ratio(reference, test, mask=None):
    """Mean linear luminance of test / reference (over mask, (h, w) bool, if given): > 1 means test is brighter."""
    weights = np.array([0.2126, 0.7152, 0.0722])
    ref, tst = np.asarray(reference)[..., :3] @ weights, np.asarray(test)[..., :3] @ weights
    if mask is not None:
        ref, tst = ref[mask], tst[mask]
    return float(tst.mean() / max(ref.mean(), 1e-12))
