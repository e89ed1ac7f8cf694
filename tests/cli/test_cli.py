"""The command line: JSON output, the preview, and one-line errors for bad input."""
import json
import subprocess
import sys

import numpy as np


from meshes import sphere


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "neuralatlas", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def test_prepare_json_and_preview(tmp_path, data_dir):
    out = tmp_path / "woody.npz"
    r = run("prepare", data_dir / "woody.obj", "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for k in ["vertices", "faces", "genus", "boundary_loops_before", "boundary_loops_after",
              "euler_characteristic_after", "uv_flipped_triangles", "uv_sym_dirichlet_median",
              "uv_sym_dirichlet_mean", "seconds"]:
        assert k in doc
    assert doc["boundary_loops_after"] == 1 and doc["uv_flipped_triangles"] == 0
    assert out.exists() and (tmp_path / "woody.png").exists()
    # the reported mean is the area-weighted symmetric Dirichlet energy of the saved UVs (computed here with numpy)
    from neuralatlas.prepared import PreparedSurface

    surf = PreparedSurface.load(out)
    sd, area = _sym_dirichlet(surf.V, surf.F, surf.UV)
    assert np.all(sd >= 4.0 - 1e-9)  # σ1² + σ2² + σ1⁻² + σ2⁻² ≥ 4, equality at an isometry
    assert abs(doc["uv_sym_dirichlet_mean"] - float((sd * area).sum() / area.sum())) < 1e-6 * doc["uv_sym_dirichlet_mean"]
    assert abs(doc["uv_sym_dirichlet_median"] - float(np.median(sd))) < 1e-6 * doc["uv_sym_dirichlet_median"]
    r = run("info", out, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["kind"] == "prepared_surface"


def _sym_dirichlet(V, F, UV):
    """Per-triangle |J|²_F + |J⁻¹|²_F of the PL map surface → UV, and the triangle areas (independent of the package)."""
    P = V[F]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    x = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    n = np.cross(e1, e2)
    y = np.cross(n / np.linalg.norm(n, axis=1, keepdims=True), x)
    X = np.stack([np.stack([(e1 * x).sum(1), (e1 * y).sum(1)], 1), np.stack([(e2 * x).sum(1), (e2 * y).sum(1)], 1)], 2)
    U = UV[F]
    Uedges = np.stack([U[:, 1] - U[:, 0], U[:, 2] - U[:, 0]], 2)
    J = Uedges @ np.linalg.inv(X)
    sd = (J ** 2).sum((1, 2)) + (np.linalg.inv(J) ** 2).sum((1, 2))
    return sd, 0.5 * np.linalg.norm(n, axis=1)


def _bad_inputs(tmp_path):
    V, F = sphere(1)
    cases = {}
    (tmp_path / "empty.obj").write_bytes(b"")
    cases["empty.obj"] = "empty file"
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n")
    cases["nan.obj"] = "non-finite"
    (tmp_path / "cloud.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                        "property float z\nend_header\n0 0 0\n")
    cases["cloud.ply"] = "point cloud"
    (tmp_path / "strips.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                         "property float z\nelement tristrips 1\nproperty list int int vertex_indices\n"
                                         "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    cases["strips.ply"] = "triangle strips"
    cases["missing.obj"] = "no such file"
    (tmp_path / "x.txt").write_text("hi")
    cases["x.txt"] = "unsupported mesh format"
    return cases


def test_bad_input_one_line_error_no_output(tmp_path):
    for name, pattern in _bad_inputs(tmp_path).items():
        out = tmp_path / "out" / f"{name}.npz"
        r = run("prepare", tmp_path / name, "-o", out)
        assert r.returncode == 2, (name, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1, (name, r.stderr)
        assert "Traceback" not in r.stderr
        assert lines[0].startswith("neuralatlas: error:") and pattern in lines[0], (name, lines)
        assert not out.exists()
        assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_load_of_a_corrupted_file_is_one_line(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"PK\x03\x04 not really a zip")
    r = run("info", p)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_bad_option_is_usage_error(tmp_path, data_dir):
    r = run("prepare", data_dir / "woody.obj", "-o", tmp_path / "w.npz", "--boundary", "triangle")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_genus1_prepare(tmp_path):
    import trimesh

    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    p = tmp_path / "torus.ply"
    m.export(p)
    r = run("prepare", p, "-o", tmp_path / "t.npz", "--json", "--no-preview")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["genus"] == 1 and doc["boundary_loops_after"] == 1 and doc["euler_characteristic_after"] == 1


def test_atlas_choices_match_the_api():
    from neuralatlas.atlas.losses import CHAMFER_VARIANTS
    from neuralatlas.atlas.train import METHODS, PRESETS
    from neuralatlas.cli.atlas import ATLAS_CHAMFERS, ATLAS_METHODS, ATLAS_PRESETS

    assert tuple(PRESETS) == ATLAS_PRESETS and tuple(METHODS) == ATLAS_METHODS
    assert tuple(CHAMFER_VARIANTS) == ATLAS_CHAMFERS


def test_fit_of_a_mesh_prints_the_cleaning_notes(tmp_path):
    """Issue 16 item 9: fit given a mesh reports what cleaning dropped, as prepare does (text and JSON)."""
    V, F = sphere(1)
    tail = len(V)
    lines = [f"v {a:.9g} {b:.9g} {c:.9g}" for a, b, c in V] + ["v 5 5 5", "v 6 5 5", "v 5 6 5"]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F] + [f"f {tail + 1} {tail + 2} {tail + 3}"]
    mesh = tmp_path / "two.obj"
    mesh.write_text("\n".join(lines) + "\n")
    r = run("prepare", mesh, "-o", tmp_path / "p.npz", "--json", "--no-preview")
    assert r.returncode == 0, r.stderr
    notes = json.loads(r.stdout)["cleaning"]
    assert notes and any("component" in n for n in notes), notes
    r = run("fit", mesh, "-o", tmp_path / "f.npz", "--steps", "2", "--json", "--no-preview")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["cleaning"] == notes
    from neuralatlas.cli.surface import _fit_text

    text = _fit_text(json.loads(r.stdout))   # the text the same run prints without --json
    assert all(f"cleaning  {n}" in text for n in notes)
