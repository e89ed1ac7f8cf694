"""Inputs (meshes of any topology, oriented clouds), clear errors, meshing and keypoints."""

import numpy as np
import pytest

from meshes import sphere, torus, write_obj
from neuralatlas.atlas import atlas_config, evaluate_atlas, fit_atlas, read_shape, shape_from_arrays
from neuralatlas.atlas.evaluate import read_atlas_keypoints
from neuralatlas.atlas.mesh import atlas_meshes, checkerboard, domain_mesh, write_textured_obj
from neuralatlas.errors import MeshError
from neuralatlas.io.keypoints import KeypointError


def _cloud():
    V, _ = sphere(2)
    return V * [2.0, 1.0, 1.0] + 3.0, V


def test_oriented_clouds_in_every_format_are_normalised(tmp_path):
    P, N = _cloud()
    np.savetxt(tmp_path / "c.xyz", np.c_[P, N])
    np.savez(tmp_path / "c.npz", points=P, normals=N)
    hdr = ("ply\nformat {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n"
           "property float nx\nproperty float ny\nproperty float nz\nend_header\n")
    with open(tmp_path / "a.ply", "w") as f:
        f.write(hdr.format("ascii 1.0", len(P)))
        np.savetxt(f, np.c_[P, N])
    with open(tmp_path / "b.ply", "wb") as f:
        f.write(hdr.format("binary_little_endian 1.0", len(P)).encode())
        f.write(np.c_[P, N].astype("<f4").tobytes())
    for name in ("c.xyz", "c.npz", "a.ply", "b.ply"):
        s = read_shape(tmp_path / name)
        assert s.kind == "points" and np.allclose(s.points.mean(0), 0, atol=1e-6)
        assert np.linalg.norm(s.points, axis=1).max() == pytest.approx(1.0)
        assert np.allclose(s.to_input(s.points), P, atol=1e-5)
        assert np.allclose(np.linalg.norm(s.normals, axis=1), 1)


def test_point_clouds_without_normals_get_a_clear_error(tmp_path):
    P, _ = _cloud()
    np.savetxt(tmp_path / "c.xyz", P)
    np.savez(tmp_path / "c.npz", points=P)
    with open(tmp_path / "c.ply", "w") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {len(P)}\nproperty float x\nproperty float y\n"
                "property float z\nend_header\n")
        np.savetxt(f, P)
    for name in ("c.xyz", "c.npz", "c.ply"):
        with pytest.raises(MeshError, match="no normals"):
            read_shape(tmp_path / name)


def test_meshes_of_genus_one_and_several_parts(tmp_path):
    V1, F1 = torus()
    V2, F2 = sphere(2)
    V = np.r_[V1, V2 * 0.5 + [3, 0, 0]]
    F = np.r_[F1, F2 + len(V1)]
    write_obj(tmp_path / "two.obj", V, F)
    for path, (VV, FF) in ((tmp_path / "two.obj", (V, F)),):
        s = read_shape(path)
        assert s.kind == "mesh" and len(s.F) == len(FF)
        assert np.linalg.norm(s.V, axis=1).max() == pytest.approx(1.0)
        P, N = s.sample(5000, np.random.default_rng(0))
        assert np.allclose(np.linalg.norm(N, axis=1), 1)
    shapes = [shape_from_arrays(V=V1, F=F1, name="torus"), read_shape(tmp_path / "two.obj")]
    a = fit_atlas(shapes, atlas_config("fast", steps=2, points=100, components=100, hidden=16, layers=2, pool=500))
    meshes = atlas_meshes(a, resolution=24)
    assert len(meshes) == 2 and len(meshes[0].F) > 0 and meshes[0].UV.min() >= 0 and meshes[0].UV.max() <= 1
    assert np.array_equal(meshes[0].F, meshes[1].F)  # one shared domain mesh
    files = write_textured_obj(tmp_path / "m.obj", meshes[0], checkerboard(64))
    txt = open(files["obj"]).read()
    assert "mtllib m.mtl" in txt and txt.count("\nvt ") == len(meshes[0].V)


def test_thresholded_domain_keeps_the_dense_region():
    s = shape_from_arrays(V=sphere(1)[0], F=sphere(1)[1])
    a = fit_atlas([s], atlas_config("fast", steps=1, points=64, components=64, hidden=8, layers=1, pool=100))
    dom = a.model.domain
    with __import__("torch").no_grad():
        dom.means.copy_(0.25 * dom.means)  # all mass in [0, 0.25]²
    uv, F = domain_mesh(a, resolution=80, threshold=0.2)
    c = uv[F].mean(axis=1)
    assert c.max() < 0.25 + 4 * dom.sigma and c.min() > -4 * dom.sigma


def test_keypoint_files_must_match_the_atlas(tmp_path):
    V, F = sphere(1)
    shapes = [shape_from_arrays(V=V, F=F, name="a"), shape_from_arrays(V=V, F=F, name="b")]
    a = fit_atlas(shapes, atlas_config("fast", steps=1, points=64, components=64, hidden=8, layers=1, pool=100))
    (tmp_path / "a.vts").write_text("0 1 0 0\n3 0 1 0\n")
    (tmp_path / "b.vts").write_text("0 1 0 0\n")
    (tmp_path / "c.vts").write_text(f"{len(V)} 1 0 0\n1 0 1 0\n")
    (tmp_path / "i.txt").write_text(f"{len(V) + 5}\n1\n")
    with pytest.raises(KeypointError, match="different numbers of keypoints"):
        read_atlas_keypoints(a, [tmp_path / "a.vts", tmp_path / "b.vts"])
    with pytest.raises(KeypointError, match="1 keypoint files for 2 shapes"):
        evaluate_atlas(a, keypoints=[tmp_path / "a.vts"], emd=False)
    with pytest.raises(KeypointError, match="out of range"):
        read_atlas_keypoints(a, [tmp_path / "a.vts", tmp_path / "i.txt"])
    ev = evaluate_atlas(a, keypoints=[tmp_path / "a.vts", tmp_path / "c.vts"], emd=False, points=200)
    assert len(ev["pairs"]) == 2 and ev["correspondence_l2"] >= 0


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 9, 10, 17])
def test_square_patches_tile_the_texture_without_overlap(n):
    """AtlasNet's unit squares go into a grid of [0, 1]²: inside it, pairwise apart by the gutter, one size,
    and using at least half of the texture from four squares on (a row of ten used a tenth)."""
    from neuralatlas.atlas.mesh import square_patch_frames

    fr = square_patch_frames(n)
    lo, size = fr[:, :2], fr[:, 2]
    assert fr.shape == (n, 3) and np.allclose(size, size[0])
    assert lo.min() >= 0 and (lo + size[:, None]).max() <= 1 + 1e-12
    if n == 1:
        assert np.allclose(fr, [[0, 0, 1]])
        return
    cell = size[0] / (1 - 2 / 32)
    for i in range(n):
        for j in range(i):
            gap = np.maximum(lo[i] - (lo[j] + size[j]), lo[j] - (lo[i] + size[i])).max()
            assert gap >= 2 * cell / 32 - 1e-12
    if n >= 4:
        assert n * size[0] ** 2 >= 0.5 * (1 - 2 / 32) ** 2


def test_atlasnet_squares_meshes_use_the_texture_grid(tmp_path):
    """atlasnet-10's meshes: every patch's UVs fill its own grid cell (the patch's domain square, affinely),
    the shared texture stays consistent across shapes, and the density picture is written."""
    from neuralatlas.atlas.mesh import render_density, square_patch_frames

    s = shape_from_arrays(V=sphere(1)[0], F=sphere(1)[1])
    a = fit_atlas([s], atlas_config("fast", "atlasnet-10", steps=1, points=64, hidden=8, layers=1, pool=100))
    (m,) = atlas_meshes(a, resolution=40)
    fr = square_patch_frames(10)
    per = len(m.V) // 10
    assert per == round(40 * fr[0, 2]) ** 2  # the resolution spans the texture: one texel size per patch
    for p in range(10):
        uv, x = m.UV[p * per:(p + 1) * per], m.domain[p * per:(p + 1) * per]
        assert np.allclose(uv, fr[p, :2] + fr[p, 2] * x)
        assert np.allclose(uv.min(0), fr[p, :2]) and np.allclose(uv.max(0), fr[p, :2] + fr[p, 2])
    assert render_density(a, tmp_path / "d.png", meshes=[m]).stat().st_size > 1000
