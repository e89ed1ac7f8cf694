import numpy as np
import pytest

from meshes import double_torus, grid_disk, sphere, sphere_with_holes, torus
from neuralatlas.errors import TopologyError
from neuralatlas.geometry import boundary_loops, clean_mesh, cut_to_disk, euler_characteristic, topology_report
from neuralatlas.geometry.cut import seam_edges

CASES = {
    "disk": (grid_disk, 0, 1),
    "sphere": (sphere, 0, 0),
    "torus": (torus, 1, 0),
    "double_torus": (double_torus, 2, 0),
    "sphere_3_holes": (sphere_with_holes, 0, 3),
}


@pytest.mark.parametrize("name", list(CASES))
def test_topology_report(name):
    make, genus, loops = CASES[name]
    V, F = make()
    rep = topology_report(clean_mesh(V, F).F)
    assert rep.genus == genus
    assert rep.boundary_loops == loops
    assert rep.euler_characteristic == 2 - 2 * genus - loops
    assert rep.components == 1


@pytest.mark.parametrize("name", list(CASES))
def test_cut_to_disk_gives_one_loop_and_chi_1(name):
    V, F = CASES[name][0]()
    c = clean_mesh(V, F)
    cut = cut_to_disk(c.V, c.F)
    assert len(boundary_loops(cut.F)) == 1
    assert euler_characteristic(cut.F) == 1
    # the seam as data: every cut vertex is a copy of an input vertex at the same place
    assert np.allclose(cut.V, c.V[cut.J])
    # faces are the same faces, re-indexed through J
    assert np.array_equal(cut.J[cut.F], c.F)
    # vertices along the cut are duplicated, others not
    copies = np.bincount(cut.J, minlength=c.V.shape[0])
    if cut.cut_edges.size:
        on_cut = np.unique(cut.cut_edges)
        assert copies[on_cut].max() >= 2
        assert (copies[np.setdiff1d(np.arange(c.V.shape[0]), on_cut)] == 1).all()
        seam = seam_edges(cut.F, cut.J, cut.cut_edges)
        # each cut edge appears twice on the disk boundary (once per side)
        assert seam.shape[0] == 2 * cut.cut_edges.shape[0]
    else:
        assert (copies == 1).all()


def test_genus_loops_are_short_compared_to_the_shape():
    V, F = torus(1.0, 0.35, 60, 24)
    cut = cut_to_disk(V, F)
    length = np.linalg.norm(V[cut.cut_edges[:, 0]] - V[cut.cut_edges[:, 1]], axis=1).sum()
    # the shortest system of loops of this torus: tube (2π·0.35) + inner equator (2π·0.65) ≈ 6.3
    # through one base point; an arbitrary cut graph would be much longer
    assert length < 1.5 * 2 * np.pi * (0.35 + 0.65)


def test_genus0_cut_prefers_hidden_edges():
    """On a sphere with a deep dent, the seam runs through the occluded region."""
    V, F = sphere(4)
    # push a band around the equator (|z| small, x > 0) inwards: a crease that is occluded
    band = (np.abs(V[:, 2]) < 0.25) & (V[:, 0] > -0.2)
    V = V.copy()
    V[band] *= 0.6
    cut = cut_to_disk(V, F)
    on = np.unique(cut.cut_edges)
    frac_in_crease = np.isin(on, np.where(np.linalg.norm(V, axis=1) < 0.95)[0]).mean()
    assert frac_in_crease > 0.5


def test_two_components_rejected():
    V, F = sphere(1)
    V2 = np.r_[V, V + 5]
    F2 = np.r_[F, F + V.shape[0]]
    with pytest.raises(TopologyError):
        cut_to_disk(V2, F2)
