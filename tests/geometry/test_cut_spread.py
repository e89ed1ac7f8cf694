"""path_through_vertices(spread=α): the spread chain against a slow reference, what the spread does to a limb,
and its inputs."""
import heapq

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import neuralatlas as na
from meshes import sphere, write_obj
from neuralatlas.geometry import boundary_loops, cut_to_disk, euler_characteristic
from neuralatlas.geometry.cut import path_through_vertices
from neuralatlas.geometry.topology import unique_edges


def _dijkstra(adj, sources, n):
    """Plain heap Dijkstra: distances (n,) and predecessors (n,) from a set of sources."""
    dist, pred = np.full(n, np.inf), np.full(n, -1)
    heap = [(0.0, int(s)) for s in sources]
    for _, s in heap:
        dist[s] = 0.0
    heapq.heapify(heap)
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v, w in adj[u]:
            if d + w < dist[v]:
                dist[v], pred[v] = d + w, u
                heapq.heappush(heap, (d + w, v))
    return dist, pred


def _reference(V, F, K, spread):
    """The documented chain, written out: each path the shortest on w_e (1 + α ℓ / (d_e + ℓ/2)),
    d_e the mean endpoint distance to the vertices already cut, used and later keypoints blocked."""
    E = unique_edges(np.asarray(F))[0].tolist()
    n = len(V)
    length = {tuple(e): float(np.linalg.norm(V[e[0]] - V[e[1]])) for e in E}
    ell = float(np.median(list(length.values())))
    full = [[] for _ in range(n)]
    for (a, b), w in length.items():
        full[a].append((b, w))
        full[b].append((a, w))
    used, cut = set(), set()
    for a, b in zip(K[:-1], K[1:]):
        d = _dijkstra(full, sorted(used), n)[0] if used and spread > 0 else np.zeros(n)
        blocked = (used | set(K)) - {a, b}
        adj = [[] for _ in range(n)]
        for (u, v), w in length.items():
            if u in blocked or v in blocked:
                continue
            we = w * (1 + spread * ell / (0.5 * (d[u] + d[v]) + 0.5 * ell)) if used and spread > 0 else w
            adj[u].append((v, we))
            adj[v].append((u, we))
        pred = _dijkstra(adj, [a], n)[1]
        path = [b]
        while path[-1] != a:
            path.append(int(pred[path[-1]]))
        used |= set(path)
        cut |= {tuple(sorted(e)) for e in zip(path[:-1], path[1:])}
    return np.asarray(sorted(cut))


@pytest.fixture(scope="module")
def bumpy():
    """An icosphere with jittered vertices (no ties between paths) and five spread keypoints."""
    V, F = sphere(3)
    V = V * (1 + 0.05 * np.random.default_rng(0).normal(size=(len(V), 1)))
    K = [0, 30, 5, 200, 11]
    return V, F, K


@pytest.mark.parametrize("spread", [0.0, 0.5, 4.0])
def test_spread_chain_matches_the_slow_reference(bumpy, spread):
    V, F, K = bumpy
    E = path_through_vertices(V, F, K, spread=spread)
    assert np.array_equal(E, _reference(V, F, K, spread))
    if spread > 0:   # and the spread does change the cut here
        assert not np.array_equal(E, path_through_vertices(V, F, K))


def test_spread_moves_the_return_path_to_the_far_side_of_a_limb():
    """A long tube (ellipsoid 1 × 1 × 4), cut from its side near one end up to the far tip and back down to a
    point 30° round: plain shortest paths come back beside the first one; spread ones keep well away."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=4)
    V, F = np.asarray(m.vertices) * [1.0, 1.0, 4.0], np.asarray(m.faces)
    z, a = -2.5, np.radians(30)
    r = np.sqrt(1 - (z / 4) ** 2)
    near = lambda p: int(np.argmin(np.linalg.norm(V - p, axis=1)))  # noqa: E731
    K = [near([r, 0, z]), near([0, 0, 4]), near([r * np.cos(a), r * np.sin(a), z])]

    def gap(spread):  # the angle between the two paths halfway up the tube, in degrees
        vs = np.unique(path_through_vertices(V, F, K, spread=spread))
        vs = vs[np.abs(V[vs, 2] - 1.0) < 0.15]
        ang = np.degrees(np.mod(np.arctan2(V[vs, 1], V[vs, 0]), 2 * np.pi))
        return float(ang.max() - ang.min())

    assert gap(0.0) < 40.0
    assert gap(1.0) > 65.0 and gap(4.0) > 65.0


@settings(max_examples=6, deadline=None)
@given(spread=st.floats(0.0, 20.0))
def test_any_spread_gives_a_simple_chain_that_cuts_to_a_disk(bumpy, spread):
    V, F, K = bumpy
    E = path_through_vertices(V, F, K, spread=spread)
    deg = np.bincount(E.ravel(), minlength=len(V))
    assert deg[K[0]] == 1 and deg[K[-1]] == 1 and all(deg[k] == 2 for k in K[1:-1]) and deg.max() == 2
    assert len(E) == len(np.unique(E)) - 1   # a path: one edge fewer than its vertices
    cut = cut_to_disk(V, F, cut_edges=E)
    assert len(boundary_loops(cut.F)) == 1 and euler_characteristic(cut.F) == 1


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_spread_is_refused(bumpy, bad):
    V, F, K = bumpy
    with pytest.raises(ValueError, match="spread"):
        path_through_vertices(V, F, K, spread=bad)


def test_prepare_records_the_spread_and_keeps_the_keypoints_in_order(tmp_path, bumpy):
    V, F, K = bumpy
    obj = write_obj(tmp_path / "s.obj", V, F)
    kp = tmp_path / "kp.txt"
    kp.write_text("\n".join(map(str, K)))
    s = na.prepare(obj, cut_through=kp, cut_spread=2.0)
    assert s.meta["cut"]["spread"] == 2.0
    lm = s.meta["cut"]["landmarks"]
    assert np.array_equal(s.J[lm["boundary_vertices"]], np.array(K + K[-2:0:-1]))
    plain = na.prepare(obj, cut_through=kp, cut_spread=0.0)
    assert not np.array_equal(np.sort(plain.cut_edges, 0), np.sort(s.cut_edges, 0))
