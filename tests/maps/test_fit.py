"""Fitting, saving, resuming and evaluating neural surface maps on small generated surfaces."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import neuralatlas as na
from meshes import grid_disk, write_obj
from neuralatlas.errors import FormatError, NeuralAtlasError
from neuralatlas.maps import (NeuralSurfaceMap, domain_triangulation, evaluate_map, fit_surface_map,
                              preset)
from neuralatlas.geometry.distortion import uv_signed_areas


@pytest.fixture(scope="module")
def bump(tmp_path_factory):
    V, F = grid_disk(16)
    V = V.copy()
    V[:, 2] = 0.15 * np.sin(3 * V[:, 0]) * np.cos(2 * V[:, 1])
    p = write_obj(tmp_path_factory.mktemp("bump") / "bump.obj", V, F)
    return na.prepare(p)


def test_fast_fit_reaches_error_bound(bump):
    phi = fit_surface_map(bump, preset("fast", steps=30), seed=0)
    m = evaluate_map(phi, samples=20000, chamfer_samples=20000, resolution=128)
    assert m["mean_error_rel"] < 1e-3
    assert m["normal_error_deg_mean"] < 3.0
    assert m["chamfer_rel"] < 1e-3
    assert phi.meta["fit"]["iterations"] == 30


def test_gradient_phase_lowers_the_loss(bump):
    cfg = preset("fast", steps=60, warm_start=False, lr_direct=1e-2, normal_weight=0.0)
    phi = fit_surface_map(bump, cfg, seed=0)
    h = phi.meta["fit"]["history"]
    assert h[-1]["loss"] < 0.5 * h[0]["loss"]


@pytest.mark.parametrize("name", ["fast", "paper"])
def test_two_step_smoke_per_preset(bump, name):
    phi = fit_surface_map(bump, preset(name, steps=2), seed=0)
    assert phi.meta["fit"]["iterations"] == 2
    y = phi(torch.zeros(4, 2))
    assert y.shape == (4, 3) and torch.isfinite(y).all()


def test_unknown_preset_and_option():
    with pytest.raises(NeuralAtlasError, match="unknown preset"):
        preset("fastest")
    with pytest.raises(NeuralAtlasError, match="unknown fit options"):
        preset("fast", lr_typo=1.0)


def test_deterministic_under_seed(bump):
    a = fit_surface_map(bump, preset("fast", steps=5), seed=3)
    b = fit_surface_map(bump, preset("fast", steps=5), seed=3)
    uv = torch.rand(50, 2) - 0.5
    assert torch.equal(a(uv), b(uv))


def test_save_load_identical_outputs(bump, tmp_path):
    phi = fit_surface_map(bump, preset("fast", steps=3), seed=0)
    p = phi.save(tmp_path / "m.npz")
    psi = na.load(p)
    assert isinstance(psi, NeuralSurfaceMap)
    uv = torch.rand(100, 2) * 1.4 - 0.7
    assert torch.equal(phi(uv), psi(uv))
    assert torch.equal(phi.jacobian(uv), psi.jacobian(uv))
    assert np.allclose(psi.points(uv.numpy(), space="input"), bump.to_input_coordinates(phi(uv).detach().double().numpy()))
    assert psi.meta["fit"]["config"] == phi.meta["fit"]["config"]


def test_bad_map_files(bump, tmp_path):
    prep = bump.save(tmp_path / "prep.npz")
    with pytest.raises(FormatError, match="expected 'neural_surface_map'"):
        NeuralSurfaceMap.load(prep)
    phi = fit_surface_map(bump, preset("fast", steps=1), seed=0)
    p = phi.save(tmp_path / "m.npz")
    data = p.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 3])
    with pytest.raises(FormatError):
        NeuralSurfaceMap.load(tmp_path / "cut.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(FormatError, match="not a neuralatlas file"):
        na.load(tmp_path / "junk.npz")


def test_resume_from_checkpoint_matches_uninterrupted(bump, tmp_path):
    cfg = preset("fast", steps=20, lr_direct=1e-3)
    full = fit_surface_map(bump, cfg, seed=1)
    ck = tmp_path / "ck.npz"

    class Stop(Exception):
        pass

    def interrupt(step, net):
        if step == 10:
            raise Stop

    with pytest.raises(Stop):
        fit_surface_map(bump, cfg, seed=1, checkpoint=ck, checkpoint_every_s=0.0, callback=interrupt)
    resumed = fit_surface_map(bump, cfg, seed=1, resume=ck)
    assert resumed.meta["fit"]["iterations"] == 20
    uv = torch.rand(64, 2) - 0.5
    assert torch.allclose(full(uv), resumed(uv), atol=1e-7)
    with pytest.raises(FormatError, match="another configuration .differs in steps"):
        fit_surface_map(bump, preset("fast", steps=21, lr_direct=1e-3), seed=1, resume=ck)


def test_resume_refuses_a_checkpoint_of_another_surface(bump, tmp_path):
    """Issue 16.3: a checkpoint of another surface was accepted and gave a bad map."""
    from neuralatlas.maps.fit import check_checkpoint

    cfg = preset("fast", steps=4)
    ck = tmp_path / "ck.npz"
    fit_surface_map(bump, cfg, seed=0, checkpoint=ck)
    assert check_checkpoint(ck, bump, cfg)[1]["surface_sha256"] == na.maps.fit.surface_sha256(bump)
    V, F = grid_disk(16)
    other = na.prepare(write_obj(tmp_path / "flat.obj", V, F))
    for bad in (other, ):
        with pytest.raises(FormatError, match="made for another surface") as e:
            fit_surface_map(bad, cfg, seed=0, resume=ck)
        assert "\n" not in str(e.value)
    # the same surface loaded from its file resumes (a finished run: nothing left to do, same weights)
    bump.save(tmp_path / "bump.npz")
    again = na.load(tmp_path / "bump.npz")
    done = fit_surface_map(again, cfg, seed=0, resume=ck)
    assert done.meta["fit"]["iterations"] == 4
    # a checkpoint that does not record its surface (an older neuralatlas) is refused too
    arrays, meta = check_checkpoint(ck, bump, cfg)
    from neuralatlas.io.npzfile import write_npz

    meta = {k: v for k, v in meta.items() if k not in ("format", "kind", "version", "arrays", "surface_sha256")}
    write_npz(tmp_path / "old.npz", kind="fit_checkpoint", version=1, arrays=arrays,
              descriptions={k: "x" for k in arrays}, meta=meta)
    with pytest.raises(FormatError, match="does not record which surface"):
        fit_surface_map(bump, cfg, seed=0, resume=tmp_path / "old.npz")


def test_nan_guard(bump):
    def poison(step, net):
        with torch.no_grad():
            next(net.parameters()).fill_(float("nan"))

    with pytest.raises(NeuralAtlasError, match="diverged"):
        fit_surface_map(bump, preset("fast", steps=5), seed=0, callback=poison)


def test_domain_triangulation_covers_the_disk():
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    B = np.c_[np.cos(t), np.sin(t)]
    UV, F = domain_triangulation(B, 64)
    a = uv_signed_areas(F, UV)
    assert (a > 0).all()
    poly_area = 0.5 * np.abs(np.sum(B[:, 0] * np.roll(B[:, 1], -1) - np.roll(B[:, 0], -1) * B[:, 1]))
    assert a.sum() == pytest.approx(poly_area, rel=1e-9)


def run(*args):
    return subprocess.run([sys.executable, "-m", "neuralatlas", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def test_cli_fit_eval_export(tmp_path, data_dir):
    out = tmp_path / "w.map.npz"
    r = run("fit", data_dir / "woody.obj", "-o", out, "--steps", "5", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for k in ["mean_error_rel", "p95_error_rel", "max_error_rel", "normal_error_deg_mean", "normal_error_deg_p95",
              "chamfer_rel", "parameters", "bytes", "seconds", "iterations", "peak_rss_mb"]:
        assert k in doc, k
    assert doc["iterations"] == 5 and doc["mean_error_rel"] < 1e-2
    assert (tmp_path / "w.map.png").exists()
    r = run("eval", out, "--json", "--samples", "5000")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["mean_error_rel"] == pytest.approx(doc["mean_error_rel"], rel=0.2)
    r = run("export", out, "-o", tmp_path / "w.obj", "--resolution", "64")
    assert r.returncode == 0, r.stderr
    m = na.geometry.read_mesh(tmp_path / "w.obj")
    assert m.F.shape[0] > 1000 and m.FUV is not None
    r = run("eval", tmp_path / "w.obj")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
