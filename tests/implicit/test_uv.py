"""Charts of a UV atlas, nearest-chart labels, and the chart classifier + UV net on a synthetic two-chart surface."""
import numpy as np
import pytest
import torch

from meshes import sphere
from neuralatlas.implicit.config import preset
from neuralatlas.implicit.uv import (chart_samples, evaluate_texture_nets, fit_classifier, fit_uv_net, label_points,
                                     texture_lookup, uv_charts)


def two_chart_sphere(subdivisions=3):
    """A sphere whose upper (z > 0) faces map to the left half of the texture and lower faces to the right:
    uv = (0.25 ± 0.2 x, 0.5 + 0.4 y). Returns V, F, FUV (#F, 3, 2), chart (#F,)."""
    V, F = sphere(subdivisions)
    up = V[F].mean(axis=1)[:, 2] > 0
    P = V[F]
    u0 = np.where(up, 0.25, 0.75)[:, None]
    FUV = np.stack([u0 + 0.2 * P[..., 0], 0.5 + 0.4 * P[..., 1]], axis=-1)
    return V, F, FUV, (~up).astype(np.int64)


def test_uv_charts_two_halves():
    V, F, FUV, chart = two_chart_sphere()
    labels, k = uv_charts(F, FUV)
    assert k == 2
    assert np.array_equal(labels, chart) or np.array_equal(labels, 1 - chart)


def test_uv_charts_split_only_at_uv_seams():
    V, F, FUV, _ = two_chart_sphere()
    FUV1 = np.broadcast_to(np.array([0.5, 0.5]), FUV.shape).copy() + V[F][..., :2] * 0.1  # one continuous map
    assert uv_charts(F, FUV1)[1] == 1


def test_spot_has_13_charts():
    from neuralatlas.data import data_path
    from neuralatlas.geometry.io import read_mesh

    m = read_mesh(data_path("spot"))
    labels, k = uv_charts(m.F, m.FUV)
    assert k == 13 and labels.shape == (m.F.shape[0],)


def test_label_points_nearest_chart():
    V, F, FUV, chart = two_chart_sphere()
    p = np.array([[0.0, 0.0, 1.3], [0.0, 0.0, -0.9], [0.5, 0.1, 0.05]])
    s = label_points(p, V, F, FUV, chart)
    assert list(s.chart[:2]) == [0, 1] and s.chart[2] == 0
    # the uv of the closest surface point of (0, 0, ±r) is near (0.25|0.75, 0.5)
    np.testing.assert_allclose(s.uv[0], [0.25, 0.5], atol=0.01)
    np.testing.assert_allclose(s.uv[1], [0.75, 0.5], atol=0.01)


def test_texture_lookup_bilinear_and_v_up():
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[0, 0] = 255          # top-left texel = (u small, v large) in the OBJ convention
    c = texture_lookup(tex, torch.tensor([[0.25, 0.75], [0.75, 0.25], [0.5, 0.5]]))
    np.testing.assert_allclose(c[0].numpy(), [1, 1, 1], atol=1e-6)
    np.testing.assert_allclose(c[1].numpy(), [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(c[2].numpy(), [0.25, 0.25, 0.25], atol=1e-6)


def test_classifier_and_uv_net_reach_bounds_on_two_charts():
    V, F, FUV, chart = two_chart_sphere(3)
    tex = (np.random.default_rng(0).random((32, 32, 3)) * 255).astype(np.uint8)
    cfg = preset("fast", frequencies=4, hidden=32, layers=3, uv_lr=2e-3, uv_batch=1024, steps=300)
    train = chart_samples(V, F, FUV, chart, tex, 10_000, jitter=0.01, seed=0)
    test = chart_samples(V, F, FUV, chart, tex, 4000, jitter=0.0, surface_share=1.0, seed=1)
    torch.manual_seed(0)
    clf, _, _ = fit_classifier(train, 2, cfg, budget_s=60)
    uvn, _, _ = fit_uv_net(train, 2, cfg, budget_s=60)
    single, _, _ = fit_uv_net(train, 0, cfg, budget_s=60)
    m = evaluate_texture_nets(test, tex, classifier=clf, uv_net=uvn, single_uv=single)
    assert m["ours"]["chart_accuracy"] > 0.97
    assert m["ours"]["uv_mae_true_chart"] < 0.01
    assert m["ours"]["uv_mae"] < 0.02
    # the single net must blur the jump of 0.5 in u across the equator: it is worse than ours there
    band = np.abs(test.points[:, 2]) < 0.1
    sub = type(test)(test.points[band], test.chart[band], test.uv[band], test.color[band])
    mb = evaluate_texture_nets(sub, tex, classifier=clf, uv_net=uvn, single_uv=single)
    assert mb["single_uv"]["uv_mae"] > mb["ours"]["uv_mae_true_chart"]


def test_generated_atlases_cover_the_faces_in_order(tmp_path):
    """xatlas (when installed) and the prepared-disk fallback give per-corner uv in [0, 1] for the faces in order."""
    from meshes import torus, write_obj
    from neuralatlas.implicit.model import load_mesh_for_implicit

    V, F = torus(sections=16, tube=8)
    obj = write_obj(tmp_path / "torus.obj", V, F)
    mesh, FUV, src = load_mesh_for_implicit(obj, atlas="disk")
    assert src == "disk" and FUV.shape == (F.shape[0], 3, 2)
    assert FUV.min() >= 0 and FUV.max() <= 1
    assert uv_charts(F, FUV)[1] == 1
    # UV triangles are not degenerate (the map is bijective)
    a = FUV[:, 1] - FUV[:, 0]
    b = FUV[:, 2] - FUV[:, 0]
    assert np.all(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) > 0)
    pytest.importorskip("xatlas")
    mesh, FUV, src = load_mesh_for_implicit(obj, atlas="xatlas")
    assert src == "xatlas" and FUV.shape == (F.shape[0], 3, 2)
    assert uv_charts(F, FUV)[1] >= 1


def test_xatlas_sees_a_normalised_mesh_at_any_scale(tmp_path, capfd):
    """Issue 16.2: at 1e12 xatlas hung printing asserts, at 1e-12 it made hundreds of charts."""
    import time

    from meshes import torus
    from neuralatlas.implicit.model import load_mesh_for_implicit
    from neuralatlas.implicit.uv import generate_atlas, uv_charts

    V, F = torus(sections=24, tube=10)
    V = V + np.array([0.3, -0.2, 0.1])
    counts = {}
    for scale in (1.0, 1e12, 1e-12):
        path = tmp_path / f"torus_{scale:g}.obj"
        with open(path, "w") as f:
            for v in V * scale:
                f.write(f"v {v[0]:.17g} {v[1]:.17g} {v[2]:.17g}\n")
            for t in F:
                f.write(f"f {t[0] + 1} {t[1] + 1} {t[2] + 1}\n")
        t0 = time.perf_counter()
        mesh, FUV, source = load_mesh_for_implicit(path, atlas="xatlas")
        assert time.perf_counter() - t0 < 20
        assert source == "xatlas" and FUV.shape == (F.shape[0], 3, 2) and np.isfinite(FUV).all()
        counts[scale] = uv_charts(F, FUV)[1]
        np.testing.assert_allclose(mesh.V, V * scale, rtol=1e-12, atol=0)     # the mesh itself is untouched
    assert counts[1e12] == counts[1.0] == counts[1e-12], counts
    assert counts[1.0] < 20
    out = capfd.readouterr()
    assert "ASSERT" not in out.out + out.err and out.out == ""
    # the uvs do not depend on the scale either
    np.testing.assert_allclose(generate_atlas(V * 1e12, F), generate_atlas(V, F), atol=1e-6)


def _signed(T):
    e1, e2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]


def test_xatlas_charts_face_up():
    pytest.importorskip("xatlas")
    import trimesh

    from neuralatlas.implicit.uv import generate_atlas

    # with xatlas' default packing 63 % of the icosphere's uv triangles are clockwise (mirrored charts)
    m = trimesh.creation.icosphere(subdivisions=3)
    UV = generate_atlas(m.vertices, m.faces)
    assert (_signed(UV) > 0).all() and UV.min() >= 0 and UV.max() <= 1
    # and the mirror image of the mesh (faces reversed) gets charts facing up too
    UV2 = generate_atlas(m.vertices * np.array([-1.0, 1.0, 1.0]), m.faces[:, ::-1])
    assert (_signed(UV2) > 0).all()
