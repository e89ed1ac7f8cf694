"""Texture transfer by baking: known answers (identity map of a multi-chart texture) and the layouts."""
import numpy as np
import pytest
import torch

from bake_paint import paint
from neuralatlas.errors import NeuralAtlasError
from neuralatlas.export import bake_texture_transfer, sample_image, source_layout
from neuralatlas.maps.pair import SurfacePair
from neuralatlas.maps.planar import ResidualPlanarMap
from neuralatlas.maps.surface_map import NeuralSurfaceMap
from neuralatlas.maps.surface_to_surface import CompositeMap


def identity_pair(surface):
    phi = NeuralSurfaceMap(torch.nn.Identity(), surface)
    return SurfacePair(phi, phi, CompositeMap(ResidualPlanarMap(), np.eye(2)), np.zeros((0, 2)), np.zeros((0, 2)), {})


def test_sample_image_is_bilinear_with_v_up():
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, :, 0] = 255          # top row (v = 1) red
    c = sample_image(img, np.array([[0.5, 0.75], [0.5, 0.25], [0.5, 0.5]]))
    assert np.allclose(c[:, 0], [1.0, 0.0, 0.5])


@pytest.mark.parametrize("layout", ["disk", "xatlas"])
def test_identity_bake_of_a_multichart_texture_reproduces_the_colours(multichart_sphere, layout):
    surf = multichart_sphere["surface"]
    assert surf.FUV is not None and surf.texture_png is not None
    # the target texture has several charts: many input edges are seams of the texture atlas
    FUV = multichart_sphere["FUV"]
    assert np.unique(np.round(FUV.reshape(-1, 2), 9), axis=0).shape[0] > len(multichart_sphere["V"]) + 50
    baked = bake_texture_transfer(identity_pair(surf), layout=layout, size=512)
    lay, used = source_layout(surf, layout=layout)
    assert used == layout and baked.texture.shape == (512, 512, 3)
    s = surf.sample_surface(20_000, seed=3)
    uv = np.einsum("nk,nkd->nd", s.bary, lay[s.faces])
    got = sample_image(baked.texture, uv)
    want = paint(surf.to_input_coordinates(s.points))
    err = np.abs(got - want).max(axis=1)
    assert np.median(err) < 0.01 and np.quantile(err, 0.99) < 0.04, (np.median(err), np.quantile(err, 0.99))
    # the per-vertex lookup that the bake replaces smears across the texture's chart seams
    tf, tb = surf.locate_uv(surf.UV, snap=True)
    vuv = np.einsum("nk,nkd->nd", tb, surf.FUV[tf])
    old = sample_image(multichart_sphere["texture"], np.einsum("nk,nkd->nd", s.bary, vuv[surf.F[s.faces]]))
    assert np.quantile(np.abs(old - want).max(axis=1), 0.99) > 5 * np.quantile(err, 0.99)


def test_bake_through_a_rotation_reads_the_rotated_points(multichart_sphere):
    """H = a rotation of the disk: the source point p gets the colour of f_T(R p)."""
    surf = multichart_sphere["surface"]
    pair = identity_pair(surf)
    c, s_ = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s_], [s_, c]])
    pair.H = CompositeMap(ResidualPlanarMap(), R)
    baked = bake_texture_transfer(pair, layout="disk", size=512)
    lay, _ = source_layout(surf, layout="disk")
    s = surf.sample_surface(5000, seed=4)
    got = sample_image(baked.texture, np.einsum("nk,nkd->nd", s.bary, lay[s.faces]))
    want = paint(surf.to_input_coordinates(surf.points_of_uv(s.uv @ R.T)))
    assert np.median(np.abs(got - want).max(axis=1)) < 0.02


def test_layouts_and_their_errors(multichart_sphere, flat_results):
    surf = multichart_sphere["surface"]
    FUV, used = source_layout(surf)
    assert used == "own" and np.allclose(FUV, np.clip(surf.FUV, 0, 1))
    with pytest.raises(NeuralAtlasError, match="no UVs of its own"):
        source_layout(flat_results["surface"], layout="own")
    with pytest.raises(NeuralAtlasError, match="unknown UV layout"):
        source_layout(surf, layout="sphere")
    disk, used = source_layout(flat_results["surface"], layout="disk")
    assert used == "disk" and disk.min() >= 0 and disk.max() <= 1


def test_baked_mesh_keeps_the_input_vertices_and_pads_the_islands(multichart_sphere):
    surf = multichart_sphere["surface"]
    m = bake_texture_transfer(identity_pair(surf), layout="xatlas", size=256, padding=3)
    V = multichart_sphere["V"]
    assert np.allclose(m.V[:len(V)], V, atol=1e-9) and m.F.shape == multichart_sphere["F"].shape
    assert m.UV.min() >= 0 and m.UV.max() <= 1
    grey = (m.texture == 128).all(axis=2)
    assert 0.0 < grey.mean() < 0.9          # a background remains, but the islands grew by the padding


def test_vectorised_rasterizer_equals_the_per_face_reference():
    from neuralatlas.export.bake import rasterize_uv
    from neuralatlas.implicit.bake import _rasterize

    rng = np.random.default_rng(0)
    FUV = rng.random((300, 3, 2)) * 0.3 + rng.random((300, 1, 2)) * 0.7
    a, b = rasterize_uv(FUV, 128, chunk=5000), _rasterize(FUV, 128)   # small chunks: several groups
    ka, kb = np.lexsort((a[2], a[1], a[0])), np.lexsort((b[2], b[1], b[0]))
    for x, y in zip(a, b):
        assert x.shape == y.shape
    assert all(np.array_equal(x[ka], y[kb]) for x, y in zip(a[:3], b[:3]))
    np.testing.assert_allclose(a[3][ka], b[3][kb], atol=1e-12)
    assert len(a[0]) > 1000
