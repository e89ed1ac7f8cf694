"""Integration: prepare() on generated and real meshes, the file format, keypoint look-ups."""
import json
import zipfile

import numpy as np
import pytest

import neuralatlas as na
from meshes import double_torus, sphere_with_holes, torus, write_obj
from neuralatlas.errors import FormatError, NeuralAtlasError
from neuralatlas.geometry import flipped_triangles, triangle_areas
from neuralatlas.geometry.io import read_mesh
from neuralatlas.prepared import PreparedSurface

SUMMARY_KEYS = ["vertices", "faces", "genus", "boundary_loops_before", "boundary_loops_after",
                "euler_characteristic_after", "uv_flipped_triangles", "uv_sym_dirichlet_median",
                "uv_sym_dirichlet_mean", "seconds"]


def check_prepared(s: PreparedSurface):
    summ = s.meta["summary"]
    for k in SUMMARY_KEYS:
        assert k in summ
    assert summ["boundary_loops_after"] == 1
    assert summ["euler_characteristic_after"] == 1
    assert summ["uv_flipped_triangles"] == 0
    assert flipped_triangles(s.F, s.UV).size == 0
    assert triangle_areas(s.V, s.F).sum() == pytest.approx(np.pi, rel=1e-9)


@pytest.fixture(scope="module")
def spot():
    return na.prepare(na.data_path("spot"))


def test_spot(spot):
    check_prepared(spot)
    assert spot.meta["summary"]["genus"] == 0
    assert spot.meta["summary"]["input_vertices"] == 2930
    assert spot.FUV is not None and spot.FUV.shape == (spot.F.shape[0], 3, 2)
    assert spot.texture_image().shape == (1024, 1024, 3)


def test_transform_round_trip(spot):
    mesh = read_mesh(na.data_path("spot"))
    # cut vertex -> cleaned vertex -> input vertex position, through the stored similarity
    clean_to_input = np.full(int(spot.J.max()) + 1, -1)
    clean_to_input[spot.vmap[spot.vmap >= 0]] = np.where(spot.vmap >= 0)[0]
    orig = mesh.V[clean_to_input[spot.J]]
    diag = np.linalg.norm(mesh.V.max(0) - mesh.V.min(0))
    assert np.abs(spot.to_input_coordinates(spot.V) - orig).max() < 1e-12 * diag
    assert np.abs(spot.from_input_coordinates(orig) - spot.V).max() < 1e-12
    assert spot.bbox_diagonal_input == pytest.approx(diag, rel=1e-9)


def test_keypoint_lookups_land_on_the_same_point(spot):
    mesh = read_mesh(na.data_path("spot"))
    idx = np.array([0, 17, 1000, 2929])
    uv = spot.uv_of_input_vertices(idx)
    back = spot.to_input_coordinates(spot.evaluate_uv(uv).points)
    diag = spot.bbox_diagonal_input
    assert np.abs(back - mesh.V[idx]).max() < 1e-6 * diag
    # points in the user's coordinates, slightly off the surface, snap to it
    rng = np.random.default_rng(0)
    P = mesh.V[idx] + 1e-4 * diag * rng.standard_normal((4, 3))
    uv2, dist = spot.uv_of_input_points(P)
    assert (dist < 1e-3 * diag).all()
    assert np.abs(spot.to_input_coordinates(spot.evaluate_uv(uv2).points) - mesh.V[idx]).max() < 1e-3 * diag
    with pytest.raises(NeuralAtlasError, match="out of range"):
        spot.uv_of_input_vertices([2930])


def test_save_load_round_trip(spot, tmp_path):
    p = spot.save(tmp_path / "spot.prep.npz")
    s2 = na.load(p)
    for k in ("V", "F", "UV", "J", "vmap", "fmap", "boundary", "seam", "cut_edges", "FUV"):
        assert np.array_equal(getattr(spot, k), getattr(s2, k))
    assert s2.texture_png == spot.texture_png
    assert s2.meta["summary"] == spot.meta["summary"]
    assert np.allclose(s2.transform.center, spot.transform.center) and s2.transform.scale == spot.transform.scale
    # self-describing without neuralatlas: numpy + json only
    with np.load(p, allow_pickle=False) as z:
        meta = json.loads(bytes(z["__meta__"]).decode())
    assert meta["format"] == "neuralatlas" and meta["kind"] == "prepared_surface"
    assert meta["arrays"]["UV"]["shape"] == list(spot.UV.shape)
    assert "description" in meta["arrays"]["J"]
    assert list(tmp_path.iterdir()) == [p]  # no temporary files left


def test_corrupted_files_rejected(spot, tmp_path):
    p = spot.save(tmp_path / "a.npz")
    data = p.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError):
        na.load(tmp_path / "trunc.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(FormatError, match="not a neuralatlas file"):
        na.load(tmp_path / "text.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(FormatError, match="not a neuralatlas file"):
        na.load(tmp_path / "other.npz")
    # an array that does not match its metadata
    with zipfile.ZipFile(p) as z:
        members = {n: z.read(n) for n in z.namelist()}
    import io

    buf = io.BytesIO()
    np.save(buf, np.zeros((3, 3)))
    members["UV.npy"] = buf.getvalue()
    with zipfile.ZipFile(tmp_path / "bad.npz", "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(FormatError, match="corrupted"):
        na.load(tmp_path / "bad.npz")
    with pytest.raises(FormatError, match="no such file"):
        na.load(tmp_path / "missing.npz")


@pytest.mark.parametrize("make,genus,loops", [(torus, 1, 0), (double_torus, 2, 0), (sphere_with_holes, 0, 3)])
def test_prepare_generated(tmp_path, make, genus, loops):
    V, F = make()
    path = write_obj(tmp_path / "m.obj", V * 10 + 3, F)
    s = na.prepare(path)
    check_prepared(s)
    assert s.meta["summary"]["genus"] == genus
    assert s.meta["summary"]["boundary_loops_before"] == loops


@pytest.mark.parametrize("name", ["woody.obj", "suzanne.obj", "cow.obj"])
def test_prepare_real(data_dir, name):
    s = na.prepare(data_dir / name)
    check_prepared(s)
    if name == "cow.obj":
        assert any(step["step"] == "split_nonmanifold_vertices" for step in s.meta["cleaning"])
    if name == "suzanne.obj":
        assert s.meta["summary"]["boundary_loops_before"] == 2
        assert any(step["step"] == "keep_largest_component" for step in s.meta["cleaning"])


@pytest.mark.parametrize("boundary", ["square", "free"])
def test_prepare_boundary_variants(boundary):
    s = na.prepare(na.data_path("spot"), boundary=boundary)
    check_prepared(s)
    assert s.domain == boundary
