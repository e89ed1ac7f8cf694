"""Cycle-consistent collections: consistency, recovered ground truth, k = 2 vs the pair, inversion, I/O, CLI, errors."""
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

import neuralatlas as na
from meshes import sphere, write_obj
from neuralatlas.errors import FormatError, NeuralAtlasError
from neuralatlas.io.keypoints import Keypoints, read_keypoints
from neuralatlas.maps import fit_surface_map, preset
from neuralatlas.maps.collection import (DomainInverse, SurfaceCollection, collection_preset, forward_with_jacobian,
                                         map_collection)
from neuralatlas.maps.pair import map_surfaces
from neuralatlas.maps.planar import PlanarMapConfig, ResidualPlanarMap
from neuralatlas.maps.surface_to_surface import CompositeMap, pair_preset

CUT = [0, 5, 11]
KP = CUT + [100, 300, 500]
HELD = [40, 200, 400, 600]
SMALL = {"hidden": 32, "layers": 2, "beta": 1.0}  # a small h keeps the tests fast
STEPS = 150


def _rotation(seed):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    """An ellipsoid, a rotated and scaled copy (an isometry after normalisation) and a smoothly deformed copy,
    all with the same vertex order: vertex v of one corresponds to vertex v of the others."""
    d = tmp_path_factory.mktemp("collection")
    V, F = sphere(3)
    V = V * np.array([1.0, 0.8, 0.6])
    bend = V + 0.15 * np.c_[np.sin(2 * V[:, 1]), np.zeros(len(V)), 0.5 * np.cos(2 * V[:, 0])]
    Vs = [V, V @ _rotation(3).T * 2.0 + 1.0, bend @ _rotation(5).T]
    (d / "cut.txt").write_text("\n".join(map(str, CUT)))
    (d / "kp.txt").write_text("\n".join(map(str, KP)))
    (d / "held.txt").write_text("\n".join(map(str, HELD)))
    objs = [write_obj(d / f"s{i}.obj", v, F) for i, v in enumerate(Vs)]
    maps = [fit_surface_map(na.prepare(o, cut_through=d / "cut.txt"), preset("fast", steps=5)) for o in objs]
    kp = read_keypoints(d / "kp.txt")
    held = read_keypoints(d / "held.txt")
    cfg = collection_preset("fast", steps=STEPS, batch_size=1024, network=SMALL)
    col = map_collection(maps, [kp] * 3, cfg, heldout=[held] * 3, baseline="proxy", samples=20000, cycle_points=500)
    return dict(dir=d, V=Vs, F=F, maps=maps, objs=objs, kp=kp, held=held, col=col, cfg=cfg)


def _vertex_error(col, i, j, Vs, ids):
    out = col.transfer(i, j, Keypoints("indices", ids, None, "test"))
    xyz = np.array([o["xyz"] for o in out])
    truth = Vs[j][ids]
    diag = np.linalg.norm(truth.max(0) - truth.min(0))
    return np.median(np.linalg.norm(xyz - truth, axis=1)) / diag


def test_cycles_close_to_numerical_precision(shapes):
    col = shapes["col"]
    m = col.meta["metrics"]
    assert m["inverse_residual_max"] < 1e-8
    # sent around 0 → 1 → 2 → 0 without clamping, a point comes back to float32 precision of φ
    assert m["cycle_error_rel_max_unclamped"] < 1e-6
    assert m["cycle_error_rel_median"] < 1e-6
    # the composition of two maps is the third one (interior points, float64)
    uv = col.maps[0].surface.sample_surface(300, seed=3).uv * 0.9
    via = col.transfer_uv(1, 2, col.transfer_uv(0, 1, uv))
    assert np.abs(via - col.transfer_uv(0, 2, uv)).max() < 1e-8
    # clamped into the disk after each map (what transfer does) only points in the boundary sliver move
    assert m["cycle_error_rel_p99"] < 1e-4


def test_ground_truth_correspondence_is_recovered(shapes):
    col, Vs = shapes["col"], shapes["V"]
    ids = np.arange(0, 642, 5)
    m = col.meta["metrics"]
    # the cut landmarks (k1, k2, k3, k2 around the boundary) stay on the circle of the common domain
    nl = col.meta["keypoints"]["landmarks"]
    assert nl == 4 and np.allclose(np.linalg.norm(col.C[:nl], axis=1), 1.0, atol=1e-6)
    for i in range(3):
        assert np.abs(col.from_common(i, col.C) - col.P[i]).max() < 0.08  # soft constraint (λ_C), 150 steps
    for key, r in m["pairs"].items():
        assert r["flipped_fraction"] == 0.0, key
        assert r["keypoint_error_rel"] < 0.03, key
    # the rigid copy is an isometry: vertices land on their copies
    assert _vertex_error(col, 0, 1, Vs, ids) < 0.005
    assert _vertex_error(col, 1, 0, Vs, ids) < 0.005
    assert m["pairs"]["0->1"]["d_iso_median"] == pytest.approx(4.0, abs=0.02)
    # the bent copy is not an isometry: the least-distorted map stays near the true correspondence
    for i, j in [(0, 2), (2, 1)]:
        assert _vertex_error(col, i, j, Vs, ids) < 0.03
    assert m["d_iso_mean"] <= m["baselines"]["proxy"]["d_iso_mean"] + 0.05


def test_two_shapes_match_the_pairwise_map(shapes):
    maps, kp = shapes["maps"], shapes["kp"]
    col = map_collection([maps[0], maps[2]], [kp, kp], shapes["cfg"], baseline="none", samples=20000,
                         cycle_points=100)
    pair = map_surfaces(maps[0], maps[2], kp, kp, pair_preset("fast-mlp", steps=STEPS, batch_size=1024, network=SMALL))
    ours, theirs = col.meta["metrics"]["pairs"]["0->1"], pair.meta["metrics"]
    assert ours["d_iso_median"] == pytest.approx(theirs["d_iso_median"], abs=0.05)
    assert ours["d_iso_mean"] == pytest.approx(theirs["d_iso_mean"], abs=0.15)
    assert ours["keypoint_error_rel"] == pytest.approx(theirs["keypoint_error_rel"], abs=0.005)
    assert ours["flipped_fraction"] == theirs["flipped_fraction"] == 0.0
    # and the two maps agree point by point
    uv = maps[0].surface.sample_surface(500, seed=2).uv * 0.9
    d = np.linalg.norm(maps[2].points(np.clip(col.transfer_uv(0, 1, uv), -1, 1))
                       - maps[2].points(np.clip(pair.transfer_uv(uv), -1, 1)), axis=1)
    assert np.median(d) / np.linalg.norm(np.ptp(maps[2].surface.V, axis=0)) < 0.01


def test_fast_jacobian_and_newton_inverse():
    torch.manual_seed(0)
    h = ResidualPlanarMap(PlanarMapConfig(**SMALL))
    with torch.no_grad():
        h.mlp.linears[-1].weight.normal_(std=0.1)
    g = CompositeMap(h, np.array([[0.6, -0.8], [0.8, 0.6]])).double()
    u = torch.rand(200, 2, dtype=torch.float64) * 1.2 - 0.6
    y, J = forward_with_jacobian(g, u)
    y2, J2 = g.forward_with_jacobian(u)
    assert torch.allclose(y, y2, atol=1e-12) and torch.allclose(J, J2, atol=1e-12)
    inv = DomainInverse(g, grid=64)
    back, res = inv(y.detach().numpy())
    assert res.max() < 1e-9
    assert np.abs(back - u.numpy()).max() < 1e-8


def test_mismatched_keypoints_are_clear_errors(shapes, tmp_path):
    maps, kp = shapes["maps"], shapes["kp"]
    two = tmp_path / "two.txt"
    two.write_text("1\n2\n")
    cfg = collection_preset("fast", steps=1, network=SMALL)
    with pytest.raises(NeuralAtlasError, match="keypoint counts differ"):
        map_collection(maps, [kp, kp, read_keypoints(two)], cfg)
    with pytest.raises(NeuralAtlasError, match="one per shape"):
        map_collection(maps, [kp, kp], cfg)
    with pytest.raises(NeuralAtlasError, match="at least two"):
        map_collection(maps[:1], [kp], cfg)
    with pytest.raises(NeuralAtlasError, match="unknown map options"):
        collection_preset("fast", shapes_per_stp=2)
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "collection", *map(str, shapes["objs"][:2]),
                        "-o", str(tmp_path / "c"), "--keypoints", str(shapes["dir"] / "kp.txt"), str(two)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "counts differ" in r.stderr
    assert not (tmp_path / "c").exists()


def test_save_load_and_corrupted_files(shapes, tmp_path):
    col = shapes["col"]
    path = col.save(tmp_path / "c")
    again = na.load(tmp_path / "c")
    assert isinstance(again, SurfaceCollection) and again.n_shapes == 3
    uv = np.random.default_rng(0).uniform(-0.5, 0.5, (30, 2))
    assert np.abs(again.transfer_uv(2, 0, uv) - col.transfer_uv(2, 0, uv)).max() < 1e-9
    assert again.meta["metrics"]["pairs"].keys() == col.meta["metrics"]["pairs"].keys()
    from neuralatlas.cli.report import write_report_for

    html = write_report_for(again, tmp_path / "report")
    assert html.stat().st_size > 20_000 and "Cycle-consistent collection" in html.read_text()
    # truncated file
    bad = tmp_path / "bad" / "collection.npz"
    bad.parent.mkdir()
    bad.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(FormatError):
        SurfaceCollection.load(bad.parent)
    # an array removed (the metadata still lists it)
    miss = tmp_path / "miss" / "collection.npz"
    miss.parent.mkdir()
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(miss, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("h1/"):
                zout.writestr(item, zin.read(item.filename))
    with pytest.raises(FormatError, match="missing"):
        SurfaceCollection.load(miss)
    # another kind of file
    other = shapes["maps"][0].save(tmp_path / "phi.npz")
    with pytest.raises(FormatError, match="expected 'surface_collection'"):
        SurfaceCollection.load(other)


def test_cli_collection_and_transfer(shapes, tmp_path):
    d = shapes["dir"]
    out = tmp_path / "col"
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "collection", *map(str, shapes["objs"][:2]), "-o", str(out),
                        "--keypoints", str(d / "kp.txt"), str(d / "kp.txt"), "--cut-through", str(d / "cut.txt"),
                        str(d / "cut.txt"), "--steps", "20", "--fit-budget", "2", "--baseline", "proxy", "--h-hidden", "32",
                        "--h-layers", "2", "--samples", "5000", "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc["pairs"]) == {"0->1", "1->0"}
    assert {"d_iso_median", "flipped_fraction", "keypoint_error_rel"} <= set(doc["pairs"]["0->1"])
    assert doc.get("cycle_error_rel_max") is None  # no triangle with two shapes
    assert "proxy" in doc["baselines"] and (out / "collection.png").stat().st_size > 10_000
    # --cut-spread auto (the default): the spread whose disks correspond best, recorded with every score
    scores = {float(a): v for a, v in doc["cut_spread"]["scores"].items()}
    assert sorted(scores) == [0.0, 1.0, 4.0] and doc["cut_spread"]["spread"] == min(scores, key=scores.get)
    pts = tmp_path / "pts.txt"
    pts.write_text("0\n17\n")
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "transfer", str(out), "--from", "1", "--to", "0",
                        "--points", str(pts), "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    t = json.loads(r.stdout)
    assert len(t["points"]) == 2 and set(t["points"][0]) >= {"xyz", "face", "barycentric"}
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "transfer", str(out), "--points", str(pts)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--from" in r.stderr
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "transfer", str(out), "--from", "0", "--to", "5",
                        "--points", str(pts)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "not a shape" in r.stderr
