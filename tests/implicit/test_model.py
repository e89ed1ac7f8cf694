"""Fit → save → load round trip, pruning, the CLI and its errors on bad inputs."""
import json

import numpy as np
import pytest
import torch

from _fixtures import tiny_config, write_two_chart_obj
from meshes import grid_disk, sphere, write_obj
from neuralatlas.errors import FormatError, MeshError, NeuralAtlasError


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from neuralatlas.implicit import fit_implicit

    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("implicit")
    obj = write_two_chart_obj(d / "ball.obj")
    surf = fit_implicit(obj, tiny_config())
    path = surf.save(d / "ball.npz")
    return surf, path, obj


def test_fit_metrics_and_sizes(fitted):
    surf, path, obj = fitted
    m = surf.metrics
    assert m["charts"] == 2
    for k in ("sdf_surface_error_rel", "chamfer_rel", "chart_accuracy", "uv_mae", "color_mae"):
        assert np.isfinite(m[k]), k
    assert 0 <= m["chart_accuracy"] <= 1
    assert m["bytes"] == 4 * sum(p.numel() for n in ("sdf", "classifier", "uv") for p in surf.networks[n].parameters())
    assert m["input_bytes"] == obj.stat().st_size
    assert set(m["baselines"]) == {"overfit_color", "single_uv"}
    assert m["baselines"]["overfit_color"]["uv_mae"] is None


def test_round_trip(fitted):
    import neuralatlas
    from neuralatlas.implicit import ImplicitSurface

    surf, path, _ = fitted
    back = neuralatlas.load(path)
    assert isinstance(back, ImplicitSurface)
    assert set(back.networks) == set(surf.networks)
    p = np.random.default_rng(0).uniform(-1, 1, (100, 3))
    np.testing.assert_array_equal(back.sdf(p), surf.sdf(p))
    c1, uv1 = surf.uv(p)
    c2, uv2 = back.uv(p)
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(uv1, uv2)
    np.testing.assert_array_equal(back.texture, surf.texture)
    assert back.metrics == json.loads(json.dumps(surf.metrics))


def test_export_obj(fitted, tmp_path):
    from neuralatlas.geometry.io import read_mesh

    surf, _, _ = fitted
    out = surf.export_obj(tmp_path / "mesh.obj", resolution=24)
    m = read_mesh(out)
    assert m.F.shape[0] > 0 and m.FUV is not None and m.texture is not None


def test_corrupted_file(fitted, tmp_path):
    from neuralatlas.implicit import ImplicitSurface
    from neuralatlas.io.npzfile import read_npz, write_npz

    _, path, _ = fitted
    arrays, meta = read_npz(path)
    meta["archs"]["sdf"]["hidden"] = 7
    bad = write_npz(tmp_path / "bad.npz", kind="implicit_surface", version=1, arrays=arrays,
                    descriptions={k: "x" for k in arrays}, meta={k: v for k, v in meta.items()
                                                                   if k not in ("format", "kind", "version", "arrays")})
    with pytest.raises(FormatError, match="corrupted"):
        ImplicitSurface.load(bad)


def test_prune_keeps_the_requested_sparsity(fitted):
    from neuralatlas.implicit import PruneConfig, prune_implicit, prune_masks

    surf, _, obj = fitted
    pruned, rows = prune_implicit(surf, PruneConfig(amount=0.7, rounds=2, steps=5), mesh=str(obj))
    assert len(rows) == 3 and rows[0]["sparsity"] == 0
    for name in ("sdf", "classifier", "uv"):
        mats = [p for p in pruned.networks[name].parameters() if p.dim() >= 2]
        n = sum(p.numel() for p in mats)
        zero = sum(int((p == 0).sum()) for p in mats)
        assert zero == round(0.7 * n), name          # retraining kept the pruned weights at zero
    assert abs(rows[1]["target_sparsity"] - (1 - 0.3 ** 0.5)) < 1e-12
    assert pruned.bytes(sparse=True) < surf.bytes(sparse=True)
    # the original is untouched
    assert surf.sparsity() == 0
    net = torch.nn.Linear(10, 10)
    m = prune_masks(net, 0.25)
    assert int((m["weight"] == 0).sum()) == 25 and "bias" not in m
    with pytest.raises(NeuralAtlasError, match="amount"):
        PruneConfig(amount=1.5)


def test_open_surface_is_refused(tmp_path):
    from neuralatlas.implicit import fit_implicit

    V, F = grid_disk(10)
    obj = write_obj(tmp_path / "disk.obj", V, F)
    with pytest.raises(MeshError, match="inside/outside"):
        fit_implicit(obj, tiny_config())


def test_texture_without_uvs_is_refused(tmp_path):
    from PIL import Image

    from neuralatlas.implicit import fit_implicit

    V, F = sphere(2)
    obj = write_obj(tmp_path / "ball.obj", V, F)
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "t.png")
    with pytest.raises(MeshError, match="no UV"):
        fit_implicit(obj, tiny_config(), texture=tmp_path / "t.png")


def test_unknown_option_is_refused():
    from neuralatlas.implicit import preset

    with pytest.raises(NeuralAtlasError, match="unknown"):
        preset("fast", hiden=3)
    with pytest.raises(NeuralAtlasError, match="preset"):
        preset("quick")


def test_cli_render_and_errors(fitted, tmp_path, capsys):
    from PIL import Image

    from neuralatlas.cli.main import main

    _, path, obj = fitted
    png = tmp_path / "r.png"
    assert main(["render", str(path), "-o", str(png), "--size", "40", "30", "--view", "10", "5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["seconds"] > 0 and Image.open(png).size == (40, 30)
    edited = tmp_path / "edit.png"
    Image.fromarray(np.full((16, 16, 3), 255, np.uint8)).save(edited)
    assert main(["render", str(path), "-o", str(png), "--size", "16", "16", "--texture", str(edited)]) == 0
    capsys.readouterr()
    notimg = tmp_path / "x.png"
    notimg.write_text("not an image")
    assert main(["render", str(path), "-o", str(png), "--texture", str(notimg)]) == 2
    err = capsys.readouterr().err
    assert "not a readable texture image" in err and len(err.strip().splitlines()) == 1
    assert main(["render", str(obj), "-o", str(png)]) == 2
    assert "error" in capsys.readouterr().err
    assert main(["prune", str(path), "--amount", "2", "-o", str(tmp_path / "p.npz")]) == 2
    assert "--amount" in capsys.readouterr().err


def test_cli_implicit_json(tmp_path, capsys):
    from neuralatlas.cli.main import main

    obj = write_two_chart_obj(tmp_path / "ball.obj")
    out = tmp_path / "ball.npz"
    assert main(["implicit", str(obj), "-o", str(out), "--steps", "10", "--points", "3000", "--json", "--no-preview"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for k in ("sdf_surface_error_rel", "chamfer_rel", "chart_accuracy", "uv_mae", "color_mae", "bytes",
              "input_bytes", "seconds"):
        assert k in doc
    assert "color_mae" in doc["baselines"]["overfit_color"] and "uv_mae" in doc["baselines"]["single_uv"]
    V, F = grid_disk(8)
    disk = write_obj(tmp_path / "disk.obj", V, F)
    assert main(["implicit", str(disk), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "inside/outside" in err and len(err.strip().splitlines()) == 1


def test_report_sections(fitted, tmp_path):
    from neuralatlas.implicit.report import add_implicit_surface_sections
    from neuralatlas.viz.report import Report

    surf, _, _ = fitted
    rep = Report("implicit")
    add_implicit_surface_sections(rep, surf, size=(24, 24), views=((0.0, 0.0),), mesh_resolution=16)
    html = rep.write(tmp_path).read_text()
    for h in ("ours against the baselines", "Geometry and size", "Renders from azimuth 0", "overfit_color"):
        assert h in html


def test_prune_follows_a_provenance_path_only_when_its_sha256_matches(fitted, tmp_path):
    """Issue 16.12: prune without --mesh opened provenance.input unchecked (a crafted relative path was followed)."""
    import copy
    import shutil

    from neuralatlas.implicit import PruneConfig, prune_implicit
    from neuralatlas.io.provenance import ProvenanceError, resolve_input

    surf, _, obj = fitted
    cfg = PruneConfig(amount=0.5, rounds=1, steps=2)
    assert resolve_input(surf.meta) == obj.resolve()
    pruned, _ = prune_implicit(surf, cfg)                      # recorded path, digest matches: used
    assert pruned.meta["pruning"]["from"] == str(obj.resolve())
    assert pruned.meta["pruning"]["mesh_sha256"] == surf.meta["provenance"]["sha256"]

    def crafted(**prov):
        s = copy.copy(surf)
        s.meta = copy.deepcopy(surf.meta)
        s.meta["provenance"].update(prov)
        return s

    other = tmp_path / "other.obj"
    shutil.copy(obj, other)
    with open(other, "a") as f:
        f.write("# changed\n")
    cases = {
        "SHA-256 differs": crafted(input=str(other)),
        "is relative": crafted(input="../" + obj.name),
        "no longer at": crafted(input=str(tmp_path / "gone.obj")),
        "no SHA-256": crafted(sha256=None),
        "no path": crafted(input=None),
    }
    for pattern, s in cases.items():
        with pytest.raises(ProvenanceError, match=pattern) as e:
            prune_implicit(s, cfg)
        assert "--mesh" in str(e.value) and "\n" not in str(e.value)
    # an explicit --mesh is the user's choice and is used as given
    pruned, _ = prune_implicit(cases["SHA-256 differs"], cfg, mesh=str(obj))
    assert pruned.meta["pruning"]["from"] == str(obj.resolve())


def test_texture_methods_share_the_budget_equally():
    """Ours (classifier + UV net), OverfitColor and the single UV net each get one equal part (issue 18)."""
    from neuralatlas.implicit.config import texture_budgets

    cfg = tiny_config(steps=None)
    parts = texture_budgets(cfg, 30.0)
    assert parts["classifier"] + parts["uv"] == pytest.approx(10.0)
    assert parts["color"] == pytest.approx(10.0) and parts["single_uv"] == pytest.approx(10.0)
    assert parts["classifier"] / parts["uv"] == pytest.approx(cfg.share_classifier / cfg.share_uv)
    alone = texture_budgets(tiny_config(steps=None, baselines=False), 30.0)
    assert set(alone) == {"classifier", "uv"} and alone["classifier"] + alone["uv"] == pytest.approx(30.0)


def test_baselines_train_as_long_as_ours(tmp_path):
    from neuralatlas.implicit import fit_implicit

    obj = write_two_chart_obj(tmp_path / "ball.obj")
    tr = fit_implicit(obj, tiny_config(steps=None, budget_s=6.0)).meta["training"]
    ours = tr["classifier"]["seconds"] + tr["uv"]["seconds"]
    assert ours > 0.5
    for b in ("color", "single_uv"):
        assert tr[b]["seconds"] == pytest.approx(ours, rel=0.2, abs=0.3), b
