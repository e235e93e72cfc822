"""Pictures side by side, each under a band with its label: the demo's depth strip and make compare's strips."""


def labelled_strip(images, labels, path, band_fraction=10):
    """Save PIL images (all one size) side by side with a label band above each; returns the strip."""
    from PIL import Image, ImageDraw, ImageFont

    width, height = images[0].size
    band = max(22, height // band_fraction)
    strip = Image.new("RGB", (width * len(images), height + band), (20, 20, 20))
    draw = ImageDraw.Draw(strip)
    try:
        font = ImageFont.load_default(size=int(band * 0.6))
    except TypeError:       # Pillow < 10.1 has one fixed-size default font
        font = ImageFont.load_default()
    for index, (image, label) in enumerate(zip(images, labels)):
        strip.paste(image.convert("RGB"), (index * width, band))
        draw.text((index * width + width // 2, band // 2), label, fill=(235, 235, 235), font=font, anchor="mm")
    strip.save(path)
    return strip
