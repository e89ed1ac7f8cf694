"""`atlas --export` writes the same meshes as the atlas' own _meshes folder (resolution and --texture)."""
import numpy as np
import trimesh
from PIL import Image

from neuralatlas.cli.main import main

from meshes import grid_disk


def test_atlas_export_follows_mesh_resolution_and_texture(tmp_path, capsys):
    V, F = grid_disk(6)
    z = 0.3 * (1 - (V[:, :2] ** 2).sum(1))
    mesh = tmp_path / "cap.obj"
    with open(mesh, "w") as f:
        f.writelines(f"v {x:.9g} {y:.9g} {h:.9g}\n" for (x, y, _), h in zip(V, z))
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    tex = np.zeros((16, 16, 3), np.uint8)
    tex[:, :8] = (200, 30, 30)
    Image.fromarray(tex).save(tmp_path / "tex.png")
    out = tmp_path / "a.npz"
    assert main(["atlas", str(mesh), "-o", str(out), "--steps", "2", "--samples", "64", "--mesh-resolution", "12",
                 "--texture", str(tmp_path / "tex.png"), "--export", str(tmp_path / "e.obj"), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "[" not in text and f"  exported  {tmp_path / 'e_cap.obj'}" in text  # no Python list repr
    own = trimesh.load(tmp_path / "a_meshes" / "cap.obj", process=False, force="mesh")
    exp = trimesh.load(tmp_path / "e_cap.obj", process=False, force="mesh")
    # before: --export ignored --mesh-resolution (always 128: ~10x the faces) and dropped --texture
    assert len(exp.faces) == len(own.faces) > 0
    img = np.asarray(exp.visual.material.image.convert("RGB"))
    assert img.shape[:2] == (16, 16) and (img == tex).all()
    assert np.asarray(exp.visual.uv).min() >= 0 and np.asarray(exp.visual.uv).max() <= 1
