import numpy as np
import pytest

from meshes import grid_disk, sphere
from neuralatlas.errors import MeshError
from neuralatlas.geometry import clean_mesh, topology_report
from neuralatlas.geometry.topology import nonmanifold_edges, nonmanifold_vertices


def steps(res):
    return {s["step"]: s["count"] for s in res.log}


def test_clean_mesh_is_identity_on_a_clean_mesh():
    V, F = sphere(2)
    res = clean_mesh(V, F)
    assert res.log == []
    assert np.array_equal(res.V, V) and np.array_equal(res.F, F)
    assert np.array_equal(res.vmap, np.arange(V.shape[0]))


def test_triangle_soup_is_merged_and_vmap_tracks_vertices():
    V, F = sphere(2)
    soup_V = V[F].reshape(-1, 3)
    soup_F = np.arange(soup_V.shape[0]).reshape(-1, 3)
    res = clean_mesh(soup_V, soup_F)
    assert res.V.shape[0] == V.shape[0]
    assert steps(res)["merge_duplicate_vertices"] == soup_V.shape[0] - V.shape[0]
    assert np.allclose(res.V[res.vmap], soup_V)
    assert topology_report(res.F).genus == 0


def test_degenerate_duplicate_faces_and_unreferenced_vertices_dropped():
    V, F = grid_disk(6)
    n = V.shape[0]
    V = np.r_[V, [[9.0, 9.0, 9.0]], [(V[0] + V[1]) / 2]]  # unreferenced; midpoint of edge 0-1
    F = np.r_[F, [[0, 0, 1]], [[0, 1, n + 1]], [F[3]], [F[3][::-1]]]  # repeated index, zero area, duplicates
    res = clean_mesh(V, F)
    s = steps(res)
    assert s["drop_degenerate_faces"] == 2
    assert s["drop_duplicate_faces"] == 2
    assert s["drop_unreferenced_vertices"] == 2
    assert (res.vmap[-2:] == -1).all()
    assert res.F.shape[0] == grid_disk(6)[1].shape[0]


def test_largest_component_kept_and_reported():
    V, F = sphere(2)
    Vs, Fs = sphere(0)
    V2 = np.r_[V, 0.1 * Vs + 4]
    F2 = np.r_[F, Fs + V.shape[0]]
    res = clean_mesh(V2, F2)
    assert res.F.shape[0] == F.shape[0]
    assert steps(res)["keep_largest_component"] == 1
    assert (res.vmap[V.shape[0]:] == -1).all()


def test_nonmanifold_edge_repaired():
    V, F = grid_disk(5)
    # a fin: a third face on an interior edge
    a, b = F[5][0], F[5][1]
    V = np.r_[V, [[0.3, 0.3, 1.0]]]
    F = np.r_[F, [[a, b, V.shape[0] - 1]]]
    assert nonmanifold_edges(F).shape[0] == 1
    res = clean_mesh(V, F)
    assert nonmanifold_edges(res.F).shape[0] == 0
    assert nonmanifold_vertices(res.F).shape[0] == 0
    with pytest.raises(MeshError, match="non-manifold"):
        clean_mesh(V, F, repair_nonmanifold=False)


def test_bowtie_vertex_split():
    V, F = sphere(1)
    V2 = np.r_[V, V + np.array([2.0, 0, 0])]
    F2 = np.r_[F, F + V.shape[0]]
    # glue the two spheres at one vertex: the rightmost of the first and leftmost of the second
    i = int(np.argmax(V[:, 0]))
    j = V.shape[0] + int(np.argmin(V[:, 0]))
    F2[F2 == j] = i
    assert nonmanifold_vertices(F2).shape[0] == 1
    res = clean_mesh(V2, F2)
    assert nonmanifold_vertices(res.F).shape[0] == 0
    assert any(s["step"] == "split_nonmanifold_vertices" for s in res.log)


def test_orientation_made_consistent_and_outward():
    V, F = sphere(2)
    F = F.copy()
    F[::3] = F[::3, ::-1]
    res = clean_mesh(V, F)
    c = res.V.mean(0)
    a, b, d = (res.V[res.F[:, k]] - c for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6
    assert vol > 0
    assert steps(res)["orient_faces"] > 0


def test_zero_extent_rejected():
    with pytest.raises(MeshError, match="zero extent"):
        clean_mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]))
