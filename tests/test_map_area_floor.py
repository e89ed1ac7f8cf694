"""benchmarks/map_area_floor.py: the area/conformal split of the symmetric Dirichlet and the region floor."""
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import sphere

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.map_area_floor import face_areas, region_floor, region_labels, split_distortion  # noqa: E402


@pytest.mark.parametrize("a, b", [(1.0, 1.0), (2.0, 0.5), (3.0, 1.0), (0.3, 0.7)])
def test_split_of_a_linear_stretch_is_its_closed_form(a, b):
    # a planar grid stretched by diag(a, b): J = ab, K = (a/b + b/a)/2, SD = a² + b² + a⁻² + b⁻²
    x, y = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 4))
    V = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    F = []
    for i in range(3):
        for j in range(4):
            v = i * 5 + j
            F += [[v, v + 1, v + 6], [v, v + 6, v + 5]]
    F = np.asarray(F)
    d = split_distortion(V, F, V * [a, b, 1.0])
    np.testing.assert_allclose(d["sd"], a * a + b * b + a ** -2 + b ** -2, rtol=1e-10)
    np.testing.assert_allclose(d["J"], a * b, rtol=1e-10)
    np.testing.assert_allclose(d["K"], 0.5 * (a / b + b / a), rtol=1e-10)


def test_split_marks_a_collapsed_face():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    d = split_distortion(V, F, np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]))
    assert not np.isfinite(d["sd"][0]) and not np.isfinite(d["K"][0])


def test_region_floor_closed_forms():
    assert region_floor([0.5, 0.5], [0.5, 0.5]) == pytest.approx(4.0)
    # one region twice its share on the target, the other shrunk to match
    a, b = np.array([0.25, 0.75]), np.array([0.5, 0.5])
    expect = 0.25 * 2 * (2 + 0.5) + 0.75 * 2 * (2 / 3 + 1.5)
    assert region_floor(a, b) == pytest.approx(expect)
    assert region_floor([0.5, 0.5], [1.0, 0.0]) == np.inf   # a region of the source with nowhere to go
    assert region_floor([1.0, 0.0], [0.5, 0.5]) == np.inf   # a target region nothing is sent onto
    assert region_floor([1.0, 0.0], [1.0, 0.0]) == pytest.approx(4.0)  # a region empty on both sides


def test_region_floor_bounds_the_mean_of_maps_that_keep_the_regions():
    # smooth non-uniform deformations of a sphere: each keeps the two poles' cells as its regions, and its
    # area-weighted mean SD (both shapes at unit area) is never below the floor of the cells' area shares
    V, F = sphere(3)
    K = np.array([int(np.argmax(V[:, 0])), int(np.argmin(V[:, 0]))])
    lab = region_labels(V, F, K)
    rng = np.random.default_rng(0)
    Vs = V / np.sqrt(face_areas(V, F).sum())
    As = face_areas(Vs, F)
    a = np.bincount(lab, As, 2) / As.sum()
    for _ in range(10):
        s = np.exp(rng.normal(scale=0.4, size=3))
        X = V * s * (1 + 0.5 * rng.random() * V[:, :1])  # stretched, and swollen towards +x
        Xi = X / np.sqrt(face_areas(X, F).sum())
        b = np.bincount(lab, face_areas(Xi, F), 2)
        d = split_distortion(Vs, F, Xi)
        mean = float((As * d["sd"]).sum() / As.sum())
        floor = region_floor(a, b / b.sum())
        assert floor > 4.0
        assert mean >= floor - 1e-9


def test_split_counts_a_mirrored_face_as_its_mirror_image():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    d = split_distortion(V, F, V * [2.0, 1.0, 1.0] * [-1.0, 1.0, 1.0])
    assert d["sd"][0] == pytest.approx(4 + 0.25 + 1 + 1) and d["J"][0] == pytest.approx(2.0)


def test_region_labels_split_a_sphere_into_its_keypoints_cells():
    V, F = sphere(3)
    K = np.array([int(np.argmax(V[:, 0])), int(np.argmin(V[:, 0]))])  # the ±x poles
    lab = region_labels(V, F, K)
    c = V[F].mean(1)
    assert (lab[c[:, 0] > 0.1] == 0).all() and (lab[c[:, 0] < -0.1] == 1).all()
    A = face_areas(V, F)
    assert A[lab == 0].sum() / A.sum() == pytest.approx(0.5, abs=0.05)


def test_tube_length_finds_where_the_circumference_jumps():
    from benchmarks.map_area_floor import tube_length

    D = np.linspace(0.0, 1.0, 100001)[:-1]
    a = np.where(D < 0.3, 1.0, 10.0)  # a tube of constant circumference meeting a body at 0.3
    a = a / a.sum()
    assert tube_length(D, a) == pytest.approx(0.3, abs=0.02 + 1e-9)
    assert tube_length(D, np.full_like(D, 1.0 / len(D)), bands=40) == pytest.approx(0.8)  # no jump: the whole range
