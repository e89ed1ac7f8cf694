"""Correspondence measured independently: snapped transfer, the symmetry plane and left/right swaps,
against brute-force references; the atlas PLY reader's malformed inputs."""
import numpy as np
import pytest

from neuralatlas.atlas import atlas_config, evaluate_atlas, fit_atlas, read_shape, shape_from_arrays
from neuralatlas.atlas.evaluate import keypoint_sides, side_swaps, snap_to_surface, symmetry_plane
from neuralatlas.errors import MeshError


def _rotation(rng):
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def _mirrored_set(rng, pairs=8, on_plane=3):
    """Keypoints symmetric about the plane x = 0 (before a random rigid motion)."""
    H = rng.random((pairs, 3)) * [1, 2, 1] + [0.2, -1, -0.5]
    M = H * [-1, 1, 1]
    C = np.c_[np.zeros(on_plane), rng.random((on_plane, 2)) - 0.5]
    return np.r_[H, M, C], np.r_[np.ones(pairs), -np.ones(pairs), np.zeros(on_plane)]


def test_symmetry_plane_of_a_mirrored_keypoint_set():
    rng = np.random.default_rng(0)
    P, side = _mirrored_set(rng)
    R, t = _rotation(rng), rng.standard_normal(3)
    Pm = P @ R.T + t
    Pm_noisy = Pm + 0.01 * rng.standard_normal(Pm.shape)
    pl = symmetry_plane(Pm_noisy)
    n_true = R @ [1.0, 0, 0]
    assert abs(pl["normal"] @ n_true) > 0.999 and pl["symmetric"] and pl["residual"] < 0.05
    assert abs((pl["center"] - t) @ n_true) < 0.01  # the plane passes through the mirrored centre
    s = keypoint_sides(Pm, pl) * np.sign(pl["normal"] @ n_true)
    assert np.array_equal(s, side)
    assert not symmetry_plane(rng.random((19, 3)) * [3, 1, 0.2])["symmetric"]


def test_side_swaps_against_a_brute_force_count():
    rng = np.random.default_rng(1)
    P, _ = _mirrored_set(rng)
    pl = symmetry_plane(P)
    Q = P.copy()
    swap = rng.random(len(P)) < 0.4
    Q[swap] = Q[swap] * [-1, 1, 1]  # mirrored: the wrong side for sided keypoints
    wrong, counted = side_swaps(Q, P, pl)
    brute_w = brute_c = 0
    for k in range(len(P)):
        if abs(P[k, 0]) < 1e-9:  # on the plane: no side
            continue
        brute_c += 1
        brute_w += int(np.sign(Q[k, 0]) != np.sign(P[k, 0]))
    assert (wrong, counted) == (brute_w, brute_c) and brute_w > 0


def _plate(n=11):
    u = np.linspace(-1, 1, n)
    U, V = np.meshgrid(u, u)
    P = np.c_[U.ravel(), V.ravel(), 0 * U.ravel()]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1))
    a = (j * n + i).ravel()
    return P, np.r_[np.c_[a, a + 1, a + n + 1], np.c_[a, a + n + 1, a + n]]


def test_surface_snapped_correspondence_against_a_brute_force_projection(tmp_path):
    V, F = _plate()
    shapes = [shape_from_arrays(V=V, F=F, name="a"), shape_from_arrays(V=V * [1, 0.5, 1], F=F, name="b")]
    atlas = fit_atlas(shapes, atlas_config("fast", "full", steps=3, points=100, components=100, hidden=16, layers=2,
                                           latent_dim=4, pool=500), seed=0)
    ids = [0, 5, 60, 64, 120]
    for name in ("a", "b"):
        (tmp_path / f"{name}.txt").write_text("".join(f"{k}\n" for k in ids))
    ev = evaluate_atlas(atlas, keypoints=[tmp_path / "a.txt", tmp_path / "b.txt"], emd=False, points=200)
    ref, ref_sq, raw_sq = [], [], []
    for i, j in ((0, 1), (1, 0)):
        q = atlas.correspond(i, j, shapes[i].V[ids])
        sj = shapes[j]
        lo, hi = sj.V.min(0), sj.V.max(0)
        snapped = np.clip(np.c_[q[:, :2], np.full(len(q), lo[2])], lo, hi)  # closest point on a flat rectangle
        assert np.allclose(snap_to_surface(sj, q), snapped, atol=1e-9)
        ref.append(100 * np.linalg.norm(snapped - sj.V[ids], axis=1).mean())
        ref_sq.append(100 * sum(float((snapped[k] - sj.V[ids[k]]) @ (snapped[k] - sj.V[ids[k]]))
                                for k in range(len(ids))) / len(ids))
        raw_sq.append(100 * sum(float((q[k] - sj.V[ids[k]]) @ (q[k] - sj.V[ids[k]])) for k in range(len(ids))) / len(ids))
    assert ev["correspondence_l2_surface"] == pytest.approx(np.mean(ref), rel=1e-9)
    assert [p["l2_surface"] for p in ev["pairs"]] == pytest.approx(ref, rel=1e-9)
    # the squared variants (mean ‖q − q_gt‖²) against a loop over the keypoints
    assert ev["correspondence_l2_surface_squared"] == pytest.approx(np.mean(ref_sq), rel=1e-9)
    assert ev["correspondence_l2_squared"] == pytest.approx(np.mean(raw_sq), rel=1e-9)
    assert [p["l2_squared"] for p in ev["pairs"]] == pytest.approx(raw_sq, rel=1e-9)


def test_atlas_ply_reader_refuses_malformed_files(tmp_path):
    hdr = ("ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
           "property float nx\nproperty float ny\nproperty float nz\nend_header\n")
    A = np.random.default_rng(0).random((10, 6)).astype("<f4")
    (tmp_path / "abc.ply").write_text(hdr.format(fmt="ascii", n="abc") + "0 0 0 0 0 1\n")
    with pytest.raises(MeshError, match="element count"):
        read_shape(tmp_path / "abc.ply")
    with open(tmp_path / "trunc.ply", "wb") as f:
        f.write(hdr.format(fmt="binary_little_endian", n=10).encode() + A.tobytes()[:-7])
    with pytest.raises(MeshError, match="truncated"):
        read_shape(tmp_path / "trunc.ply")
    with open(tmp_path / "trunc_ascii.ply", "w") as f:
        f.write(hdr.format(fmt="ascii", n=10))
        np.savetxt(f, A[:6])
    with pytest.raises(MeshError, match="truncated"):
        read_shape(tmp_path / "trunc_ascii.ply")
    strips = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
              "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
              "0 0 0\n1 0 0\n0 1 0\n1 1 0\n4 0 1 2 3\n")
    (tmp_path / "strip.ply").write_text(strips)
    with pytest.raises(MeshError, match="triangle strips") as exc:
        read_shape(tmp_path / "strip.ply")
    assert "no normals" not in str(exc.value)
