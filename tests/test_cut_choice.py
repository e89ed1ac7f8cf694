"""preparation.choose_cut_spread: the disk-map score against a slow reference and closed forms, and the choice it makes."""
import numpy as np
import pytest
import trimesh

import neuralatlas as na
from meshes import torus, write_obj
from neuralatlas.preparation import CUT_SPREAD_CANDIDATES, choose_cut_spread, disk_map_log_distortion


def _rotation(seed):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A bumpy elongated ellipsoid and a bent, thickened copy of it (same connectivity), cut through five vertices."""
    d = tmp_path_factory.mktemp("cutchoice")
    m = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(m.vertices) * [1.0, 0.7, 2.5], np.asarray(m.faces)
    V = V * (1 + 0.03 * np.random.default_rng(0).normal(size=(len(V), 1)))   # no equal-length paths to tie
    W = V.copy()
    W[:, 0] += 0.3 * W[:, 2] ** 2   # bent
    W[:, 1] *= 1.3
    K = [int(np.argmin(np.linalg.norm(V - p, axis=1))) for p in
         ([0, 0, 2.5], [1, 0, 0], [0, 0, -2.5], [-1, 0, 0], [0, 0.7, 0])]
    a, b = write_obj(d / "a.obj", V, F), write_obj(d / "b.obj", W @ _rotation(2).T * 3.0 + 1.0, F)
    kp = d / "kp.txt"
    kp.write_text("\n".join(map(str, K)))
    return str(a), str(b), str(kp)


def _slow_log_mean(src, tgt):
    """Face by face: the PL map's 3×2 Jacobian in a frame of each source triangle, its singular values."""
    n = int(src.J.max()) + 1
    V = np.zeros((n, 3))
    V[src.J] = src.V
    first = {}
    for i, j in enumerate(src.J.tolist()):
        first.setdefault(j, i)
    X = np.array([tgt.points_of_uv(src.UV[[first[j]]] * (1 - 1e-9))[0] for j in range(n)])
    logs, areas = [], []
    for f in src.J[src.F]:
        p, q = V[f], X[f]
        e1, e2 = p[1] - p[0], p[2] - p[0]
        u = e1 / np.linalg.norm(e1)
        w = np.cross(np.cross(e1, e2), e1)
        w /= np.linalg.norm(w)
        P = np.array([[e1 @ u, e2 @ u], [e1 @ w, e2 @ w]])       # source edges in the triangle's frame
        Jm = np.column_stack([q[1] - q[0], q[2] - q[0]]) @ np.linalg.inv(P)
        s = np.linalg.svd(Jm, compute_uv=False)
        sd = s[0] ** 2 + s[1] ** 2 + s[0] ** -2 + s[1] ** -2 if s[1] > 1e-12 else 1e6
        logs.append(np.log(np.clip(sd, 4.0, 1e6)))
        areas.append(0.5 * np.linalg.norm(np.cross(e1, e2)))
    areas = np.asarray(areas)
    return float(np.exp((areas * np.asarray(logs)).sum() / areas.sum()))


def test_score_matches_the_slow_reference(pair):
    a, b, kp = pair
    src, tgt = (na.prepare(p, cut_through=kp) for p in (a, b))
    got = disk_map_log_distortion(src, tgt)
    assert got > 4.2   # the bent, thickened copy is not an isometry
    assert got == pytest.approx(_slow_log_mean(src, tgt), rel=1e-6)


def test_score_of_a_rigid_scaled_copy_is_four(pair, tmp_path):
    a, _, kp = pair
    V = trimesh.load(a, process=False).vertices
    F = trimesh.load(a, process=False).faces
    c = write_obj(tmp_path / "c.obj", V @ _rotation(5).T * 0.2 - 3.0, F)
    src, tgt = (na.prepare(p, cut_through=kp) for p in (a, str(c)))
    assert disk_map_log_distortion(src, tgt) == pytest.approx(4.0, abs=1e-6)
    assert disk_map_log_distortion(src, src) == pytest.approx(4.0, abs=1e-9)


def test_choice_is_the_least_score_and_its_surfaces_are_cut_with_it(pair):
    a, b, kp = pair
    seen = []
    c = choose_cut_spread([a, b], [kp, kp], callback=lambda s, v: seen.append((s, v)))
    assert set(c.scores) == set(CUT_SPREAD_CANDIDATES) and [s for s, _ in seen] == list(CUT_SPREAD_CANDIDATES)
    assert c.spread == min(c.scores, key=c.scores.get)
    assert all(s.meta["cut"]["spread"] == c.spread for s in c.surfaces)
    # the score recorded is the score of the surfaces returned
    assert disk_map_log_distortion(*c.surfaces) == pytest.approx(c.scores[c.spread], rel=1e-9)
    assert c.as_dict()["spread"] == c.spread


def test_shapes_not_cut_through_keypoints_are_prepared_once(tmp_path):
    V, F = torus()
    p = write_obj(tmp_path / "t.obj", V, F)
    kp = tmp_path / "kp.txt"
    kp.write_text("0\n10\n20\n")
    c = choose_cut_spread([str(p), str(p)], [kp, kp])
    assert c.spread is None and c.scores == {} and len(c.surfaces) == 2


def test_bad_calls_are_refused(pair):
    a, _, kp = pair
    with pytest.raises(ValueError):
        choose_cut_spread([a], [kp])
    with pytest.raises(ValueError):
        choose_cut_spread([a, a], [kp, kp], candidates=())


def test_the_benchmark_scores_of_a_free_map(pair, tmp_path):
    """benchmarks/map_cut_scores.py: 4 everywhere for a rigid scaled copy; mean ≥ log-mean ≥ 4 otherwise."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.map_cut_scores import free_map_scores

    a, b, kp = pair
    m = trimesh.load(a, process=False)
    c = write_obj(tmp_path / "c.obj", np.asarray(m.vertices) @ _rotation(7).T * 5.0, np.asarray(m.faces))
    same = free_map_scores(*(na.prepare(p, cut_through=kp) for p in (a, str(c))))
    assert all(v == pytest.approx(4.0, abs=1e-6) for v in same.values())
    bent = free_map_scores(*(na.prepare(p, cut_through=kp) for p in (a, b)))
    assert bent["mean"] >= bent["log_mean"] > 4.0 and bent["median"] >= 4.0   # AM ≥ GM
    src, tgt = (na.prepare(p, cut_through=kp) for p in (a, b))
    assert free_map_scores(src, tgt)["log_mean"] == pytest.approx(disk_map_log_distortion(src, tgt), rel=1e-12)
