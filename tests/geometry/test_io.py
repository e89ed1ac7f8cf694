import numpy as np
import pytest

from meshes import sphere, write_obj
from neuralatlas.errors import MeshError
from neuralatlas.geometry.io import read_mesh


@pytest.mark.parametrize("ext", ["obj", "ply", "off", "stl", "glb"])
def test_formats_round_trip(tmp_path, ext):
    import trimesh

    V, F = sphere(1)
    p = tmp_path / f"m.{ext}"
    trimesh.Trimesh(V, F, process=False).export(p)
    m = read_mesh(p)
    if ext == "stl":  # a triangle soup: same triangles
        assert np.allclose(m.V[m.F], V[F], atol=1e-6)
    else:
        assert m.V.shape == V.shape and np.allclose(m.V, V, atol=1e-6)
        assert np.array_equal(m.F, F)


def test_obj_keeps_file_vertex_order_and_per_corner_uvs():
    import neuralatlas as na

    m = read_mesh(na.data_path("spot"))
    assert m.V.shape == (2930, 3) and m.F.shape == (5856, 3)
    first = [float(x) for x in open(na.data_path("spot")).readline().split()[1:]]
    assert np.allclose(m.V[0], first)
    assert m.FUV.shape == (5856, 3, 2)
    assert m.texture is not None


def test_quads_are_triangulated(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    m = read_mesh(p)
    assert m.F.shape == (2, 3)


BAD = {
    "empty.obj": (b"", "empty file"),
    "nan.obj": (b"v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n", "non-finite"),
    "points.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces|no triangles"),
    "points.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                   b"end_header\n0 0 0\n1 0 0\n0 1 0\n", "point cloud"),
    "strips.ply": (b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                   b"element tristrips 1\nproperty list int int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
                   b"1 1 0\n4 0 1 2 3\n", "triangle strips"),
    "garbage.stl": (b"\x00\x01garbage" * 3, "cannot parse|no faces|no triangle|empty"),
    "mesh.xyz": (b"0 0 0\n", "unsupported mesh format"),
    "badidx.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "out of range|cannot parse|no faces"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_files_give_clear_errors(tmp_path, name):
    content, pattern = BAD[name]
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(MeshError, match=pattern):
        read_mesh(p)


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        read_mesh(tmp_path / "nope.obj")


def test_texture_without_uvs_rejected(tmp_path):
    V, F = sphere(1)
    p = write_obj(tmp_path / "m.obj", V, F)
    from PIL import Image

    Image.new("RGB", (4, 4)).save(tmp_path / "t.png")
    with pytest.raises(MeshError, match="no UV"):
        read_mesh(p, texture=tmp_path / "t.png")
