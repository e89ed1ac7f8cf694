"""Issue 15: meshes with UVs out of the commands (--export, export RESULT), info on a result, transfer --texture."""
import json

import numpy as np
import pytest
import trimesh

from neuralatlas.cli.main import main

from meshes import sphere, write_obj


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """A prepared sphere with an OBJ export (checkerboard) written by ``prepare --export``."""
    d = tmp_path_factory.mktemp("export_cli")
    V, F = sphere(2)
    mesh = write_obj(d / "ball.obj", V, F)
    out = d / "ball.prep.npz"
    assert main(["prepare", str(mesh), "-o", str(out), "--no-preview", "--export", str(d / "ball_uv.obj"),
                 "--checker", "--quiet"]) == 0
    return d, V, F, out


def _uv_area_signs(mesh):
    uv = mesh.visual.uv[mesh.faces]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return np.sign(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_prepare_export_obj_round_trip(prepared):
    d, V, F, _ = prepared
    assert (d / "ball_uv.mtl").is_file() and (d / "ball_uv.png").is_file()
    m = trimesh.load(d / "ball_uv.obj", process=False, force="mesh")
    assert len(m.faces) == len(F)
    uv = np.asarray(m.visual.uv)
    assert uv.min() >= -1e-9 and uv.max() <= 1 + 1e-9
    assert m.visual.material.image is not None          # the checkerboard is attached
    signs = _uv_area_signs(m)
    assert np.all(signs == signs[0])                     # no flipped UV triangle
    # the input's vertices come first, in the input's order (seam copies after)
    assert np.allclose(np.asarray(m.vertices)[: len(V)], V, atol=1e-6)


@pytest.mark.parametrize("suffix", [".glb", ".ply"])
def test_export_command_writes_every_format(prepared, suffix, tmp_path):
    _, _, F, prep = prepared
    out = tmp_path / f"ball{suffix}"
    assert main(["export", str(prep), "-o", str(out), "--quiet"]) == 0
    m = trimesh.load(out, process=False, force="mesh")
    assert len(m.faces) == len(F)


def test_export_refuses_same_path_and_bad_suffix(prepared, capsys):
    _, _, _, prep = prepared
    before = prep.read_bytes()
    assert main(["export", str(prep), "-o", str(prep)]) == 2
    assert main(["export", str(prep), "-o", str(prep.with_suffix(".stl"))]) == 2
    err = [e for e in capsys.readouterr().err.splitlines() if e.strip()]
    assert len(err) == 2 and all("error" in e for e in err)
    assert prep.read_bytes() == before


def test_info_json_describes_a_prepared_surface(prepared, capsys):
    _, _, F, prep = prepared
    assert main(["info", str(prep), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "prepared_surface"
    arrays = {a["name"]: a for a in doc["arrays"]}
    assert arrays["F"]["shape"][1] == 3 and arrays["V"]["shape"][1] == 3


def test_transfer_texture_needs_texture_out(prepared, capsys, tmp_path):
    _, _, _, prep = prepared
    png = tmp_path / "t.png"
    png.write_bytes(b"not an image")
    assert main(["transfer", str(prep), "--texture", str(png)], dry_run=True) == 2
    err = [e for e in capsys.readouterr().err.splitlines() if e.strip()]
    assert len(err) == 1 and "--texture-out" in err[0]


def test_transfer_texture_out_with_a_mesh_suffix_is_refused(prepared, capsys, tmp_path):
    """`--texture-out t.obj` made a folder called t.obj holding transfer.obj; now one line, exit 2, nothing made."""
    _, _, _, prep = prepared
    for name in ("t.obj", "t.glb", "t.PLY"):
        assert main(["transfer", str(prep), "--texture-out", str(tmp_path / name)], dry_run=True) == 2
        err = [e for e in capsys.readouterr().err.splitlines() if e.strip()]
        assert len(err) == 1 and "--texture-out is a folder" in err[0] and not (tmp_path / name).exists()


def test_a_closed_pipe_is_not_an_internal_error(prepared, capsys, monkeypatch):
    """`neuralatlas info F --json | head -c 200` printed "internal error: BrokenPipeError"; now silent, exit 141."""
    import os
    import sys

    _, _, _, prep = prepared
    r, w = os.pipe()

    class ClosedPipe:
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

        def fileno(self):
            return w

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    try:
        assert main(["info", str(prep), "--json"]) == 141
    finally:
        os.close(r)
        os.close(w)
    assert capsys.readouterr().err.strip() == ""
