"""Meshes with UVs out of every result: round trips through trimesh of OBJ (+MTL/PNG), GLB and PLY."""
import numpy as np
import pytest

from neuralatlas.errors import NeuralAtlasError
from neuralatlas.export import (TexturedMesh, checker_texture, export_result, fit_unit_square, split_corners,
                                write_textured_mesh)


def load(path):
    import trimesh

    return trimesh.load(path, process=False, force="mesh")


def texture_of(m):
    mat = m.visual.material
    return getattr(mat, "image", None) if getattr(mat, "image", None) is not None else getattr(mat, "baseColorTexture", None)


def signed_uv_areas(UV, F):
    t = UV[F]
    a, b = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def test_fit_unit_square_keeps_the_aspect_and_split_corners_keeps_the_vertex_order():
    uv = np.array([[-3.0, 1.0], [1.0, 1.0], [1.0, 3.0]])
    out = fit_unit_square(uv)
    assert np.allclose(out, [[0, 0.25], [1, 0.25], [1, 0.75]])
    V = np.random.default_rng(0).random((4, 3))
    F = np.array([[0, 1, 2], [2, 1, 3]])
    FUV = np.array([[[0, 0], [1, 0], [0, 1]], [[0, 1], [0.5, 0.5], [1, 1]]])  # vertex 1 has two uvs
    V2, F2, UV2 = split_corners(V, F, FUV)
    assert np.array_equal(V2[:4], V) and len(V2) == 5 and np.array_equal(V2[4], V[1])
    assert np.allclose(UV2[F2], FUV)


@pytest.mark.parametrize("suffix", [".obj", ".glb", ".ply"])
def test_prepared_surface_round_trips_with_input_vertices_first(flat_results, tmp_path, suffix):
    surf, V_in = flat_results["surface"], flat_results["V"]
    files = export_result(surf, tmp_path / f"flat{suffix}", checker=True)
    assert files[0] == tmp_path / f"flat{suffix}"
    if suffix == ".obj":
        assert sorted(p.name for p in files) == ["flat.mtl", "flat.obj", "flat.png"]
        assert "mtllib flat.mtl" in files[0].read_text()
    m = load(files[0])
    assert len(m.faces) == len(flat_results["F"])
    np.testing.assert_allclose(m.vertices[:len(V_in)], V_in, atol=1e-6)   # input order, input coordinates
    uv = np.asarray(m.visual.uv)
    assert uv.shape == (len(m.vertices), 2) and uv.min() >= 0 and uv.max() <= 1
    assert (signed_uv_areas(uv, m.faces) > 0).all()                         # no flipped UV triangle
    if suffix != ".ply":
        assert texture_of(m) is not None and np.asarray(texture_of(m)).shape[:2] == (512, 512)
    # seam copies: every copy is at the position of an input vertex
    extra = m.vertices[len(V_in):]
    if len(extra):
        d = np.linalg.norm(extra[:, None] - V_in[None], axis=2).min(1)
        assert d.max() < 1e-6


def test_parameterisation_export_keeps_the_aspect_and_has_no_flips(flat_results, tmp_path):
    par, phi = flat_results["par"], flat_results["phi"]
    with pytest.raises(NeuralAtlasError, match="only the new UVs"):
        export_result(par, tmp_path / "p.obj")
    files = export_result(par, tmp_path / "p.obj", surface=phi)
    assert files == [tmp_path / "p.obj"]                      # no texture, no .mtl/.png
    assert "mtllib" not in files[0].read_text()
    m = load(files[0])
    uv = np.asarray(m.visual.uv)
    assert (signed_uv_areas(uv, m.faces) > 0).all()
    ext = np.ptp(uv[m.faces.ravel()], axis=0)
    ext_par = np.ptp(par.UV, axis=0)
    assert ext.max() == pytest.approx(1.0, abs=1e-6)
    assert ext[0] / ext[1] == pytest.approx(ext_par[0] / ext_par[1], rel=1e-4)   # aspect kept
    assert max(ext_par) / min(ext_par) > 1.3                  # the free boundary found the 2:1 ellipse's shape


def test_map_export_is_phi_on_the_triangulated_domain(flat_results, tmp_path):
    phi = flat_results["phi"]
    files = export_result(phi, tmp_path / "phi.ply", resolution=24)
    m = load(files[0])
    uv = np.asarray(m.visual.uv)
    assert uv.min() >= 0 and uv.max() <= 1 and len(m.faces) > 200
    dom = (uv - 0.5) * 2 * np.abs(phi.surface.UV).max()       # back to the disk (the circle spans the square)
    np.testing.assert_allclose(m.vertices, phi.points(dom, space="input"), atol=1e-4)


def _collection(flat_results):
    from neuralatlas.maps.collection import SurfaceCollection
    from neuralatlas.maps.planar import ResidualPlanarMap
    from neuralatlas.maps.surface_to_surface import CompositeMap

    phi = flat_results["phi"]
    g = [CompositeMap(ResidualPlanarMap(), np.eye(2)), CompositeMap(ResidualPlanarMap(), -np.eye(2))]
    return SurfaceCollection([phi, phi], g, [np.zeros((0, 2))] * 2, np.zeros((0, 2)), {"names": ["a", "b/c"]})


def test_collection_export_writes_one_mesh_per_shape_with_shared_uvs(flat_results, tmp_path):
    col = _collection(flat_results)
    files = export_result(col, tmp_path / "col.obj", checker=True, resolution=16)
    names = sorted(p.name for p in files)
    assert names == ["col_a.mtl", "col_a.obj", "col_a.png", "col_b_c.mtl", "col_b_c.obj", "col_b_c.png"]
    a, b = load(tmp_path / "col_a.obj"), load(tmp_path / "col_b_c.obj")
    assert np.allclose(a.visual.uv, b.visual.uv) and len(a.faces) == len(b.faces)
    # shape b is reached through g = −id: its vertex k is shape a's point at the opposite domain point
    uv = np.asarray(a.visual.uv)
    far = np.linalg.norm(uv - 0.5, axis=1) < 0.4
    assert not np.allclose(a.vertices[far], b.vertices[far], atol=1e-3)


def test_atlas_and_implicit_exports(tmp_path):
    from meshes import sphere
    from neuralatlas.atlas import atlas_config, fit_atlas, shape_from_arrays

    V, F = sphere(1)
    a = fit_atlas([shape_from_arrays(V=V, F=F, name="s0"), shape_from_arrays(V=V * 1.5, F=F, name="s1")],
                  atlas_config("fast", "full", steps=2, points=100, components=50, hidden=16, layers=2, pool=500), seed=0)
    files = export_result(a, tmp_path / "atlas.glb", resolution=12, checker=True)
    assert [p.name for p in files] == ["atlas_s0.glb", "atlas_s1.glb"]
    for p in files:
        m = load(p)
        assert len(m.faces) > 0 and texture_of(m) is not None and np.asarray(m.visual.uv).max() <= 1

    from implicit._fixtures import analytic_surface  # a two-chart sphere with an exact SDF

    surf = analytic_surface(texture=checker_texture(64))
    files = export_result(surf, tmp_path / "imp.obj", resolution=24)
    m = load(files[0])
    uv = np.asarray(m.visual.uv)
    assert len(files) == 3 and uv.min() >= 0 and uv.max() <= 1
    # the two hemispheres are separate charts: u < 0.5 above z = 0, u > 0.5 below
    c = m.vertices[m.faces].mean(1)
    u = uv[m.faces].mean(1)[:, 0]
    assert ((u < 0.5) == (c[:, 2] > 0))[np.abs(c[:, 2]) > 0.05].all()


def test_pair_export_bakes_and_unknown_suffixes_are_user_errors(multichart_sphere, tmp_path):
    from test_bake import identity_pair

    pair = identity_pair(multichart_sphere["surface"])
    files = export_result(pair, tmp_path / "t.obj", resolution=128)
    assert sorted(p.name for p in files) == ["t.mtl", "t.obj", "t.png"]
    m = load(files[0])
    assert len(m.faces) == len(multichart_sphere["F"]) and texture_of(m) is not None
    np.testing.assert_allclose(m.vertices[:len(multichart_sphere["V"])], multichart_sphere["V"], atol=1e-6)
    with pytest.raises(NeuralAtlasError, match="cannot export to '.stl'"):
        export_result(pair, tmp_path / "t.stl")
    with pytest.raises(NeuralAtlasError, match="cannot export a dict"):
        export_result({}, tmp_path / "t.obj")
    with pytest.raises(NeuralAtlasError, match="cannot export to"):
        write_textured_mesh(tmp_path / "x", TexturedMesh(np.zeros((3, 3)), np.array([[0, 1, 2]])))
    assert not (tmp_path / "t.stl").exists()


def test_a_textured_input_keeps_its_look_in_the_new_uvs(multichart_sphere, tmp_path):
    """prepare on a textured mesh: the disk UVs come with the input's texture re-baked into them."""
    from bake_paint import paint
    from neuralatlas.export import sample_image

    surf = multichart_sphere["surface"]
    files = export_result(surf, tmp_path / "ball.obj", resolution=512)
    assert sorted(p.name for p in files) == ["ball.mtl", "ball.obj", "ball.png"]
    m = load(files[0])
    img = np.asarray(texture_of(m).convert("RGB"))
    rng = np.random.default_rng(1)
    f = rng.integers(0, len(m.faces), 5000)
    b = rng.dirichlet(np.ones(3), 5000)
    X = np.einsum("nk,nkd->nd", b, m.vertices[m.faces[f]])
    got = sample_image(img, np.einsum("nk,nkd->nd", b, np.asarray(m.visual.uv)[m.faces[f]]))
    err = np.abs(got - paint(X)).max(axis=1)
    assert np.median(err) < 0.015 and np.quantile(err, 0.99) < 0.06, (np.median(err), np.quantile(err, 0.99))
