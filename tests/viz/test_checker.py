"""Tests for neuralatlas.viz.checker: the shared checkerboard texture and its uv frame."""
import matplotlib as mpl
import numpy as np
import pytest

from neuralatlas.viz.checker import checker_image, texture_frame


@pytest.mark.parametrize("n", [1, 2, 5, 16, 300])
def test_checker_image_has_n_by_n_square_cells(n):
    img = checker_image(n, mpl.colormaps["viridis"])
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] == img.shape[1] and img.shape[0] % n == 0
    px = img.shape[0] // n
    assert 4 <= px <= 64
    cells = img.reshape(n, px, n, px, 3)
    # every cell is one flat colour
    assert np.all(cells == cells[:, :1, :, :1, :])


def test_checker_image_alternates_and_shows_orientation():
    n = 8
    img = checker_image(n, mpl.colormaps["viridis"]).astype(float)
    px = img.shape[0] // n
    cell = img[px // 2::px, px // 2::px].mean(axis=2)          # (v, u) brightness of each cell
    dark = (np.arange(n)[:, None] + np.arange(n)[None, :]) % 2 == 0
    # neighbours differ: each dark cell is darker than the light cells beside it
    assert np.all(cell[:, :-1][dark[:, :-1]] < cell[:, 1:][dark[:, :-1]])
    assert np.all(cell[:, 1:][dark[:, 1:]] < cell[:, :-1][dark[:, 1:]])
    # row 0 is v = 0: dark cells brighten with v in every column
    for u in range(n):
        col = cell[dark[:, u], u]
        assert np.all(np.diff(col) > 0)


def test_texture_frame_maps_uv_into_the_unit_square_keeping_aspect():
    rng = np.random.default_rng(0)
    UV = rng.uniform(size=(50, 2)) * [3.0, 1.5] + [-2.0, 4.0]
    lo, side = texture_frame(UV)
    t = (UV - lo) / side
    assert t.min() == pytest.approx(0.0, abs=1e-12)
    assert t[:, 0].max() == pytest.approx(1.0)
    assert t[:, 1].max() <= 1.0 + 1e-12
    # a uniform scale: aspect kept
    np.testing.assert_allclose(np.ptp(t, axis=0) / np.ptp(t, axis=0)[0], np.ptp(UV, axis=0) / np.ptp(UV, axis=0)[0])
