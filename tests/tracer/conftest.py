"""Tracer tests run without Blender: the repository root on sys.path is all they need."""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

ARTIFACTS = os.path.join(ROOT, "out", "test-artifacts")


@pytest.fixture
def save_images(request):
    """save_images(name=array, ...): write bottom-up RGBA/RGB float images as PNGs for a person to open."""
    from tracer.imageio import write_image

    def save(**images):
        os.makedirs(ARTIFACTS, exist_ok=True)
        for name, image in images.items():
            image = np.asarray(image, np.float32)
            if image.ndim == 2:
                image = np.repeat(image[:, :, None], 3, axis=2)
            if image.shape[2] == 3:
                image = np.concatenate([image, np.ones(image.shape[:2] + (1,), np.float32)], axis=2)
            write_image(os.path.join(ARTIFACTS, f"{request.node.name}-{name}.png"), image)
    return save
