"""--cut-order: the keypoints closed shapes are cut through, in one shortest common order."""
import numpy as np
import pytest
import trimesh

from neuralatlas.cli.common import ordered_cuts
from neuralatlas.io.keypoints import Keypoints
from neuralatlas.preparation import common_cut_order, prepare


@pytest.fixture()
def two_spheres(tmp_path):
    paths, ids = [], None
    for i, s in enumerate((1.0, 3.0)):
        m = trimesh.creation.icosphere(subdivisions=2, radius=s)
        m.apply_transform(trimesh.transformations.rotation_matrix(0.3 * i, [0, 1, 0]))
        p = tmp_path / f"s{i}.obj"
        m.export(p)
        paths.append(str(p))
        if ids is None:
            # six vertices around the equator, listed in a scrambled order
            V = m.vertices / s
            eq = np.flatnonzero(np.abs(V[:, 2]) < 0.05)
            ang = np.arctan2(V[eq, 1], V[eq, 0])
            pick = eq[np.argsort(ang)][:: max(1, len(eq) // 6)][:6]
            ids = pick[[3, 0, 5, 1, 4, 2]]
    # the same vertex ids on both (the second sphere is the first scaled and rotated: same connectivity)
    return paths, [Keypoints("indices", ids.copy(), None, f"kp{i}") for i in range(2)]


def test_auto_order_is_the_shortest_common_chain_and_given_keeps_the_files(two_spheres):
    paths, kps = two_spheres
    notes = []
    auto = ordered_cuts(paths, kps, "auto", notes)
    V = [trimesh.load(p, process=False).vertices for p in paths]
    order = common_cut_order(V, kps)
    assert [k.indices.tolist() for k in auto] == [kps[0].indices[order].tolist()] * 2
    # the chain follows the equator: consecutive keypoints are neighbours on it
    ang = np.arctan2(V[0][auto[0].indices, 1], V[0][auto[0].indices, 0])
    steps = np.diff(np.unwrap(ang))
    assert np.all(steps > 0) or np.all(steps < 0)
    assert notes and "--cut-order given" in notes[0]
    given = ordered_cuts(paths, kps, "given", [])
    assert [k.indices.tolist() for k in given] == [k.indices.tolist() for k in kps]
    # a prepared surface or map is cut already: its order is kept
    assert ordered_cuts([paths[0], "x.npz"], kps, "auto", [])[0].indices.tolist() == kps[0].indices.tolist()


def test_the_reordered_cut_puts_the_keypoints_on_the_boundary_in_that_order(two_spheres):
    paths, kps = two_spheres
    auto = ordered_cuts(paths, kps, "auto", [])
    surf = prepare(paths[1], cut_through=auto[1])
    # an icosphere needs no cleaning, so its cleaned vertex ids are the input's: the cut visits them in order
    assert surf.meta["cut"]["landmarks"]["cleaned_vertices"] == auto[1].indices.tolist()


def test_map_command_reports_the_order(two_spheres, tmp_path):
    from neuralatlas.cli.main import main

    paths, kps = two_spheres
    files = []
    for i, k in enumerate(kps):
        f = tmp_path / f"k{i}.txt"
        f.write_text("\n".join(map(str, k.indices.tolist())) + "\n")
        files.append(str(f))
    import contextlib
    import io
    import json

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["map", paths[0], paths[1], "-o", str(tmp_path / "p.npz"), "--keypoints-src", files[0],
                   "--keypoints-tgt", files[1], "--fit-budget", "1", "--steps", "2", "--no-preview", "--json",
                   "--quiet"])
    assert rc == 0
    doc = json.loads(buf.getvalue())
    assert any("cut through the keypoints in the order" in n for n in doc["cleaning"])
    # --cut-spread auto (the default): every candidate scored, the least kept, said and recorded
    scores = {float(a): v for a, v in doc["cut_spread"]["scores"].items()}
    assert sorted(scores) == [0.0, 1.0, 4.0]
    assert doc["cut_spread"]["spread"] == min(scores, key=scores.get)
    assert any(n.startswith("cut spread ") for n in doc["cleaning"])
    # where the vertex stage started: the start of least objective, in --json and in the text
    vs = doc["vertex_start"]
    assert vs["map"] == min(vs["candidates"], key=lambda k: vs["candidates"][k]["objective"])
    from neuralatlas.cli.maps import _map_text

    assert f"stage started from the {vs['map']} map" in _map_text(doc)
    from neuralatlas.maps.pair import SurfacePair

    pair = SurfacePair.load(tmp_path / "p.npz")
    assert pair.meta["cut_spread"]["spread"] == doc["cut_spread"]["spread"]
    assert pair.src.surface.meta["cut"]["spread"] == doc["cut_spread"]["spread"]
    from neuralatlas.viz.pair_sections import _cut_sentence   # what the report says about the cut

    said = _cut_sentence(pair)
    assert f"spread α = {doc['cut_spread']['spread']:g}" in said and "--cut-spread auto" in said
    from neuralatlas.viz.pair_sections import _vertex_start_sentence

    assert f"started from the {vs['map']} map" in _vertex_start_sentence(pair)
    # a number fixes it: nothing to choose, the cut made with it
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["map", paths[0], paths[1], "-o", str(tmp_path / "q.npz"), "--keypoints-src", files[0],
                   "--keypoints-tgt", files[1], "--fit-budget", "1", "--steps", "2", "--no-preview", "--json",
                   "--quiet", "--cut-spread", "2.5"])
    assert rc == 0
    assert "cut_spread" not in json.loads(buf.getvalue())
    assert SurfacePair.load(tmp_path / "q.npz").tgt.surface.meta["cut"]["spread"] == 2.5
