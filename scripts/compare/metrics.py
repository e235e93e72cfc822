"""make compare's image metrics: the add-on's own (addon/metrics.py), so the Compare with Cycles operator and
make compare measure with one copy of the code. See that file."""
import addon_source

_metrics = addon_source.load("metrics")
srgb, flip, flip_problem, psnr, difference, mean_ratio = (
    _metrics.srgb, _metrics.flip, _metrics.flip_problem, _metrics.psnr, _metrics.difference, _metrics.mean_ratio)
DIFFERENCE_GAIN = _metrics.DIFFERENCE_GAIN
