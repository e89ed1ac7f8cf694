"""The checkerboard texture the previews, the report's checker views and the collection pictures share.

:func:`checker_image` draws the texture (hue along ``u``, brightness along ``v``, so both the
distortion and the orientation of a layout show); :func:`texture_frame` gives the square of uv
space it covers.
"""
from __future__ import annotations

from typing import Any, Tuple

import numpy as np

__all__ = ["checker_image", "texture_frame"]


def checker_image(n_squares: int, cmap: Any) -> np.ndarray:
    """Checker texture, ``(H, W, 3)`` uint8, row 0 at ``v = 0`` (origin lower).

    Dark cells take their hue from ``u`` (the colormap) and get brighter with
    ``v``; light cells are a pale tint of the same colour, so the pattern is
    readable and the orientation of the layout is visible.
    """
    px = int(np.clip(2048 // n_squares, 4, 64))
    centres = (np.arange(n_squares) + 0.5) / n_squares  # cell centres in [0, 1]
    hue = np.asarray(cmap(0.08 + 0.84 * centres))[:, :3]  # (n, 3) colour per u-column
    shade = 0.62 + 0.38 * centres  # brightness per v-row
    dark = shade[:, None, None] * hue[None, :, :]  # (v, u, 3)
    light = 0.72 + 0.28 * dark
    parity = (np.arange(n_squares)[:, None] + np.arange(n_squares)[None, :]) % 2 == 0
    cells = np.where(parity[:, :, None], dark, light)
    img = np.repeat(np.repeat(cells, px, axis=0), px, axis=1)
    return np.ascontiguousarray(np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8))


def texture_frame(UV: np.ndarray) -> Tuple[np.ndarray, float]:
    """Lower-left corner ``(2,)`` and side of the square that holds the bounding box of UV ``(#V, 2)``.

    ``(UV - lo) / side`` lies in ``[0, 1] x [0, aspect]``: checker squares stay square.
    """
    lo = UV.min(axis=0)
    side = float(np.max(UV.max(axis=0) - lo))
    return lo, side
