"""The PNG writer of the figures: lossless, and bad pictures refused."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from eidors_bridge.figures._output import FigureError, png_bytes


@pytest.mark.parametrize("shape", [(1, 1, 3), (2, 5, 3), (61, 37, 3)])
def test_png_bytes_read_back_as_the_same_pixels(shape):
    rgb = np.random.default_rng(7).integers(0, 256, shape).astype(np.uint8)
    rgb[: shape[0] // 2] = 255  # flat areas, as in figures: rows equal to the one above
    back = Image.open(io.BytesIO(png_bytes(rgb)))
    assert back.mode == "RGB" and back.size == (shape[1], shape[0])
    assert np.array_equal(np.asarray(back), rgb)


def test_png_bytes_compress_flat_pictures():
    assert len(png_bytes(np.full((400, 600, 3), 255, np.uint8))) < 10_000  # of 720 kB


@pytest.mark.parametrize(
    "bad", [np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 3)), np.zeros((0, 4, 3), np.uint8)]
)
def test_png_bytes_refuse_what_is_not_an_rgb_picture(bad):
    with pytest.raises(FigureError, match=r"RGB picture \(h, w, 3\) of uint8"):
        png_bytes(bad)
