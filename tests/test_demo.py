"""The end-to-end demo: the deformed second shape, keypoints, the files it writes and the report."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from demo_run import demo_run
from neuralatlas.demo import DemoConfig, deformed_copy, demo_preset, demo_text, farthest_point_indices
from neuralatlas.errors import NeuralAtlasError

EXPECTED_FILES = {
    "spot_deformed.obj", "spot_deformed.mtl", "spot_deformed_texture.png", "keypoints.txt", "heldout.txt",
    "spot.prep.npz", "spot_deformed.prep.npz", "spot.map.npz", "spot_deformed.map.npz", "spot.param.npz",
    "spot_to_deformed.pair.npz", "spot_transferred.obj", "spot_transferred.mtl", "spot_transferred.png",
    "spot_transferred.glb", "report.html",
}


def test_deformation_is_an_orientation_preserving_diffeomorphism():
    rng = np.random.default_rng(0)
    V = rng.uniform(-1, 1, (400, 3)) * np.array([0.5, 0.8, 0.3])
    corners = np.array(np.meshgrid([-2, 2], [-2, 2], [-2, 2])).reshape(3, -1).T  # fix the bounding box
    a, h = 0.2, 1e-6  # the largest amplitude the config allows
    base = deformed_copy(np.r_[corners, V], a)[8:]
    J = np.stack([(deformed_copy(np.r_[corners, V + h * e], a)[8:] - base) / h for e in np.eye(3)], axis=2)
    det = np.linalg.det(J)  # the docstring's bound: det J >= 1.2 * 0.9 * 1.05 - (1.5 pi a)^3
    assert det.min() >= 1.134 - (1.5 * np.pi * a) ** 3 - 1e-4
    assert det.max() <= 1.134 + (1.5 * np.pi * a) ** 3 + 1e-4
    # not a rigid motion or a similarity: distance ratios vary by more than 5 %
    W = deformed_copy(V, 0.12)
    r = np.linalg.norm(W[:200] - W[200:], axis=1) / np.linalg.norm(V[:200] - V[200:], axis=1)
    assert r.max() / r.min() > 1.05
    # amplitude 0 leaves the anisotropic stretch about the bounding-box centre
    c = 0.5 * (V.min(0) + V.max(0))
    np.testing.assert_allclose(deformed_copy(V, 0.0) - c, (V - c) * [1.2, 0.9, 1.05], atol=1e-12)


def test_farthest_points_match_a_brute_force_reference():
    rng = np.random.default_rng(1)
    V = rng.normal(size=(300, 3))
    ids = farthest_point_indices(V, 7)
    ref = [int(np.argmax(V[:, 1]))]
    for _ in range(6):
        d = np.min([np.linalg.norm(V - V[i], axis=1) for i in ref], axis=0)
        ref.append(int(np.argmax(d)))
    assert ids.tolist() == ref
    assert len(set(ids.tolist())) == 7
    with pytest.raises(NeuralAtlasError):
        farthest_point_indices(V, 0)


@pytest.mark.parametrize("bad", [dict(keypoints=5, heldout=2), dict(deformation=0.5)])
def test_bad_demo_configs_are_refused(bad):
    with pytest.raises(NeuralAtlasError):
        DemoConfig(**bad)


def test_demo_presets():
    q, f = demo_preset("quick"), demo_preset("full")
    assert q.fit_budget_s < f.fit_budget_s and q.map_budget_s < f.map_budget_s
    with pytest.raises(NeuralAtlasError, match="unknown preset"):
        demo_preset("quik")
    with pytest.raises(NeuralAtlasError, match="unknown demo options"):
        demo_preset("quick", fit_budget=3)


@pytest.mark.slow
def test_demo_writes_its_files_and_a_report():
    res, cfg = demo_run()
    assert EXPECTED_FILES <= set(res.files)
    assert res.report == res.output / "report.html"
    for stage in ("shapes", "prepare", "fit", "parametrize", "map", "transfer", "report", "total"):
        assert res.stages[stage] >= 0
    assert res.stages["total"] >= sum(v for k, v in res.stages.items() if k != "total") - 0.5
    page = res.report.read_text()
    for heading in ("error against the true correspondence", "Prepared surface: spot", "Neural surface map: spot",
                    "Neural parameterisation: spot", "Surface-to-surface map: spot → spot_deformed"):
        assert heading in page
    assert page.count('class="na-3d"') >= 5
    gt = res.figures["map"]["true_error_mean_rel"]
    assert np.isfinite(gt) and 0 <= gt < 0.5
    doc = json.loads(json.dumps(res.to_dict()))  # what `neuralatlas demo --json` prints
    assert doc["report"].endswith("report.html") and set(doc["stages_seconds"]) >= {"fit", "map", "total"}
    text = demo_text(doc)
    assert "error against the true correspondence" in text and str(res.report) in text


@pytest.mark.slow
def test_demo_second_shape_keeps_vertex_order_uvs_and_texture():
    from neuralatlas.data import data_path
    from neuralatlas.geometry.io import read_mesh

    res, cfg = demo_run()
    a = read_mesh(data_path("spot"))
    b = read_mesh(res.output / "spot_deformed.obj")
    np.testing.assert_array_equal(a.F, b.F)
    np.testing.assert_allclose(b.V, deformed_copy(a.V, cfg.deformation), atol=1e-5 * np.ptp(a.V))
    assert b.texture is not None  # through its mtllib (spot_deformed.mtl → spot_deformed_texture.png)
    assert "mtllib spot_deformed.mtl" in (res.output / "spot_deformed.obj").read_text()
    assert "map_Kd spot_deformed_texture.png" in (res.output / "spot_deformed.mtl").read_text()
    kp = np.loadtxt(res.output / "keypoints.txt", dtype=int)
    held = np.loadtxt(res.output / "heldout.txt", dtype=int)
    assert len(kp) == cfg.keypoints - cfg.heldout and len(held) == cfg.heldout
    assert not set(kp) & set(held)


@pytest.mark.slow
def test_demo_exports_open_in_other_tools():
    import trimesh

    res, _ = demo_run()
    out = res.output
    obj = (out / "spot_transferred.obj").read_text()
    assert "mtllib spot_transferred.mtl" in obj
    assert "map_Kd spot_transferred.png" in (out / "spot_transferred.mtl").read_text()
    n_v = len(re.findall(r"^v ", obj, re.M))
    glb = trimesh.load(out / "spot_transferred.glb", force="mesh", process=False)
    assert len(glb.vertices) >= n_v - 1 and len(glb.faces) == len(re.findall(r"^f ", obj, re.M))
    img = glb.visual.material.baseColorTexture
    assert img is not None and img.size[0] > 16
    assert glb.visual.uv is not None and len(glb.visual.uv) == len(glb.vertices)
    # the baked transfer lives in spot's own UV layout: no face jumps across the texture sheet
    m = trimesh.load(out / "spot_transferred.obj", force="mesh", process=False)
    t = np.asarray(m.visual.uv)[m.faces]
    edge = np.max([np.linalg.norm(t[:, i] - t[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    assert len(m.faces) == 5856 and int((edge > 0.3).sum()) == 0


@pytest.mark.slow
def test_demo_baked_colours_match_the_map_at_random_points():
    """The bake adds (almost) nothing to the map's own error: at 20k random source points the baked texture
    equals the target texture read at the map's image of the point, and is as close to the truth."""
    import trimesh
    from PIL import Image

    from neuralatlas.data import data_path
    from neuralatlas.export import sample_image
    from neuralatlas.export.bake import pair_lookup
    from neuralatlas.geometry.io import read_mesh
    from neuralatlas.maps.pair import SurfacePair

    res, _ = demo_run()
    pair = SurfacePair.load(res.output / "spot_to_deformed.pair.npz")
    ss = pair.src.surface
    m = trimesh.load(res.output / "spot_transferred.obj", force="mesh", process=False)
    img = np.asarray(Image.open(res.output / "spot_transferred.png").convert("RGB"))
    order = np.argsort(ss.fmap, kind="stable")                # OBJ face k is cut face order[k]
    row = np.empty_like(order)
    row[order] = np.arange(order.size)
    s = ss.sample_surface(20_000, seed=0)
    uv = np.einsum("nk,nkd->nd", s.bary, np.asarray(m.visual.uv)[m.faces[row[s.faces]]])
    baked = sample_image(img, uv)
    direct = pair_lookup(pair)(s.faces, s.bary)
    spot = read_mesh(data_path("spot"))
    truth = sample_image(spot.texture[..., :3], np.einsum("nk,nkd->nd", s.bary, spot.FUV[ss.fmap[s.faces]]))
    e_bake = 255 * np.abs(baked - direct).mean(axis=1)
    assert e_bake.mean() < 2.0 and np.median(e_bake) < 0.5
    err_baked, err_map = 255 * np.abs(baked - truth).mean(), 255 * np.abs(direct - truth).mean()
    assert err_baked <= err_map + 1.0


@pytest.mark.skipif(os.environ.get("NEURALATLAS_SLOW") != "1",
                    reason="the quick preset already runs in-process for the demo tests (tests/demo_run.py); its "
                           "command-line run adds 2 more minutes: set NEURALATLAS_SLOW=1")
def test_real_quick_demo_from_the_command_line(tmp_path):
    """`neuralatlas demo --quick --json` exactly as a user runs it (a subprocess): exit 0, every file, finite figures."""
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "demo", "--quick", "-o", str(tmp_path / "demo"), "--json"],
                       capture_output=True, text=True, timeout=1200)
    seconds = time.perf_counter() - t
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert EXPECTED_FILES <= {p.name for p in (tmp_path / "demo").iterdir()}
    assert doc["stages_seconds"]["total"] <= seconds
    gt = doc["map"]["true_error_mean_rel"]
    assert np.isfinite(gt) and 0 <= gt < 0.5
    print(f"neuralatlas demo --quick: {seconds:.0f} s (load {os.getloadavg()[0]:.1f})")


def test_the_summary_heads_the_map_with_the_vertex_map_figures():
    """One sample in a sliver of the target's UV mesh can decide the sample-based D_iso mean (1e6 once on the
    real demo while the vertex map's mean was 4.51): the summary line shows the vertex map and the median."""
    from neuralatlas.demo import demo_text

    st = {k: 1.0 for k in ("total", "shapes", "prepare", "fit", "parametrize", "map", "transfer", "report")}
    d = {"stages_seconds": st, "output": "o", "report": "r",
         "prepare": {"vertices": 1, "genus": 0, "uv_flipped_triangles": 0, "uv_sym_dirichlet_mean": 6.0},
         "fit": {"mean_error_rel": 1e-4, "normal_error_deg_mean": 1.0, "bytes": 3},
         "parametrize": {"d_iso_mean": 4.8, "slim_free_d_iso_mean": 4.77, "input_d_iso_mean": 6.6, "flipped_triangles": 0},
         "map": {"d_iso_mean": 1.02e6, "d_iso_median": 4.22, "proxy_d_iso_mean": 5.14, "flipped_fraction": 1e-3,
                 "vm_sd_mean": 4.51, "proxy_vm_sd_mean": 5.14, "vm_flipped_area": 6e-4, "keypoint_error_rel": 2.8e-3,
                 "true_error_mean_rel": 0.029}}
    line = next(l for l in demo_text(d).splitlines() if l.strip().startswith("map"))
    assert "vertex-map SD mean 4.51 (proxy 5.14)" in line and "D_iso median 4.22" in line and "0.06%" in line
    assert "1020000" not in line and "e+06" not in line
