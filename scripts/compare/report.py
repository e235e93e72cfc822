"""The comparison's outputs: a labelled PNG strip per scene, report.md and index.html (no bpy)."""
import html
import math
import pathlib
import sys

import numpy as np

from metrics import srgb

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from strip import labelled_strip  # noqa: E402  (scripts/strip.py, shared with the demo)


def write_strip(panels, labels, path):
    """(h, w, 3) images side by side, each under a band with its label; scene-linear panels are sRGB-encoded,
    heatmaps (already display values in [0, 1]) are passed with is_display=True as (image, True)."""
    from PIL import Image

    images = []
    for panel in panels:
        image, is_display = panel if isinstance(panel, tuple) else (panel, False)
        encoded = np.clip(image, 0, 1) if is_display else srgb(image)
        images.append(Image.fromarray((encoded * 255 + 0.5).astype(np.uint8)))
    labelled_strip(images, labels, path, band_fraction=12)


def _number(value, digits=4):
    if value is None:
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    return f"{value:.{digits}f}"


PARITY_COLUMNS = ("scene", "FLIP Whitted", "FLIP Cycles 64", "target", "PSNR Whitted", "PSNR Cycles 64",
                  "brightness W/C", "s Whitted", "s Cycles 2048", "s Cycles 64")


def _parity_row(result):
    return (result["name"], _number(result["flip_whitted"]), _number(result["flip_low"]),
            "pass" if result["passed"] else "FAIL", _number(result["psnr_whitted"], 2), _number(result["psnr_low"], 2),
            _number(result["brightness_ratio"], 3), _number(result["seconds_whitted"], 1),
            _number(result["seconds_reference"], 1) + (" (cached)" if result["reference_cached"] else ""),
            _number(result["seconds_low"], 1) + (" (cached)" if result["low_cached"] else ""))


LIMIT_COLUMNS = ("scene", "FLIP Whitted vs full Cycles", "PSNR", "brightness W/C", "s Whitted", "s Cycles 2048")


def _limit_row(result):
    return (result["name"], _number(result["flip_whitted"]), _number(result["psnr_whitted"], 2),
            _number(result["brightness_ratio"], 3), _number(result["seconds_whitted"], 1),
            _number(result["seconds_reference"], 1) + (" (cached)" if result["reference_cached"] else ""))


LIMITS_TEXT = (
    "Whitted follows one sharp specular ray per reflection and refraction and lights diffuse surfaces only "
    "directly, so two things Cycles renders cannot appear in it: caustics (light focused through glass onto "
    "the floor; Whitted's glass casts a plain shadow there) and diffuse interreflection (the red wall does not "
    "tint the white floor, and shadowed areas get no bounced light; behind the rough glass pane the wall lacks "
    "the bounced light too, though the pane itself is rough glass as Cycles renders it). The scene below is rendered by "
    "Whitted at its defaults and by Cycles with its own default light paths (caustics on, 4 diffuse bounces, "
    "clamping as Cycles sets it), 2048 samples; it does not count towards the target.")


def _markdown_table(columns, rows):
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def speed_summary(parity, settings):
    """One line: on how many parity scenes Whitted took less wall-clock time than Cycles' low-sample render, and
    whether that render was timed in this run (a cached time comes from another day: this machine's speed drifts)."""
    low = settings["low_samples"]
    faster = [result for result in parity if result["seconds_whitted"] < result["seconds_low"]]
    cached = sum(result["low_cached"] for result in parity)
    timing = ("both timed in this run" if not cached else
              f"{cached} of the Cycles {low} times cached from an earlier run (--cached-low)")
    slower = ", ".join(f"{r['name']} {r['seconds_whitted'] / r['seconds_low']:.2f} x"
                       for r in parity if r not in faster)
    return (f"Whitted faster than Cycles {low} on {len(faster)} of {len(parity)} scenes ({timing})"
            + (f"; slower on {slower}" if slower else ""))


def uncached_seconds(results):
    """The render seconds of a run that finds no cached Cycles image."""
    return sum(result["seconds_whitted"] + result["seconds_reference"] + result.get("seconds_low", 0.0)
               for result in results)


def write_markdown(path, parity, limits, settings, total_seconds):
    passed = sum(result["passed"] for result in parity)
    text = [
        "# Whitted vs Cycles",
        "",
        f"{settings['width']} x {settings['height']} pixels. Reference: Cycles {settings['samples']} samples "
        f"(seed 0) set to Whitted's light paths: caustics off, 0 diffuse bounces, {settings['reference_depth']} "
        "glossy / transmission bounces (twice Whitted's default Max Depth: converged in depth), no clamping, no "
        "denoising, no adaptive sampling, Blackman-Harris 1.5 px. "
        f"Cycles {settings['low_samples']} samples uses seed 1, so its noise is independent of the reference's. "
        + ("Whitted renders at its default settings." if not settings.get("whitted") else
         "Whitted renders at its defaults except " + ", ".join(f"{k} = {v}" for k, v in settings["whitted"].items())
         + " (--set)."),
        "",
        "Both engines write scene-linear float EXR; each image is clipped to [0, 1] and sRGB-encoded the same way "
        "before FLIP (flip-evaluator, LDR, 67 pixels per degree) and PSNR (peak 1), so Blender's view transform "
        "plays no part. Brightness W/C is Whitted's mean linear luminance over the reference's.",
        "",
        f"Target: FLIP(Whitted, Cycles {settings['samples']}) <= FLIP(Cycles {settings['low_samples']}, "
        f"Cycles {settings['samples']}) on every parity scene (the columns named 2048 and 64 hold these two "
        "sample counts).",
        f"**Target met on {passed} of {len(parity)} scenes.** {speed_summary(parity, settings)}.",
        "",
        _markdown_table(PARITY_COLUMNS, [_parity_row(result) for result in parity]),
        "",
        "Seconds are wall-clock for bpy.ops.render.render (scene sync, BVH, rendering, writing the EXR) on this "
        f"machine. The Cycles {settings['low_samples']}-sample render is made again in every run, beside Whitted's, "
        "unless --cached-low; cached Cycles renders show the time measured when they were made. This run took "
        f"{total_seconds:.0f} s; without the cache it takes about {uncached_seconds(parity + limits):.0f} s "
        "plus scene building (the sum of every render's seconds).",
        "",
    ]
    for result in parity:
        text += [f"## {result['name']}", "", result["description"], "",
                 f"![{result['name']}]({result['strip']})", ""]
    text += ["## Where Whitted cannot match Cycles", "", LIMITS_TEXT, "",
             _markdown_table(LIMIT_COLUMNS, [_limit_row(result) for result in limits]), ""]
    for result in limits:
        text += [f"### {result['name']}", "", result["description"], "", f"![{result['name']}]({result['strip']})", ""]
    path.write_text("\n".join(text))


def _html_table(columns, rows):
    head = "".join(f"<th>{html.escape(column)}</th>" for column in columns)
    body = "".join("<tr>" + "".join(
        f"<td class='{'fail' if cell == 'FAIL' else ''}'>{html.escape(cell)}</td>" for cell in row) + "</tr>"
        for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def write_html(path, parity, limits, settings, total_seconds):
    passed = sum(result["passed"] for result in parity)
    figures = "".join(
        f"<h2>{html.escape(r['name'])}</h2><p>{html.escape(r['description'])}</p><img src='{html.escape(r['strip'])}'>"
        for r in parity)
    limit_figures = "".join(
        f"<h3>{html.escape(r['name'])}</h3><p>{html.escape(r['description'])}</p><img src='{html.escape(r['strip'])}'>"
        for r in limits)
    overridden = "".join(f", {html.escape(k)} = {html.escape(str(v))}" for k, v in settings.get("whitted", {}).items())
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>Whitted vs Cycles</title>
<style>body{{font-family:sans-serif;background:#1b1b1b;color:#ddd;max-width:1500px;margin:auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #555;padding:3px 8px}}td.fail{{color:#f66;font-weight:bold}}
img{{max-width:100%}}</style></head><body>
<h1>Whitted vs Cycles</h1>
<p>{settings['width']} x {settings['height']} pixels; reference Cycles {settings['samples']} samples set to Whitted's
light paths; Cycles {settings['low_samples']} samples with another seed; Whitted at its defaults{overridden}. FLIP (LDR) and PSNR
on both images clipped and sRGB-encoded the same way. Target: FLIP(Whitted) &lt;= FLIP(Cycles {settings['low_samples']}).
<b>Met on {passed} of {len(parity)} scenes.</b> {html.escape(speed_summary(parity, settings))}. This run took {total_seconds:.0f} s (about
{uncached_seconds(parity + limits):.0f} s of rendering without the cache). Details: <a href="report.md">report.md</a>.</p>
{_html_table(PARITY_COLUMNS, [_parity_row(r) for r in parity])}
{figures}
<h2>Where Whitted cannot match Cycles</h2><p>{html.escape(LIMITS_TEXT)}</p>
{_html_table(LIMIT_COLUMNS, [_limit_row(r) for r in limits])}
{limit_figures}
</body></html>
"""
    path.write_text(page)
