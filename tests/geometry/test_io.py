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


# -- issue 16.13: OBJ face indices are 1-based; every reader error names the file (and line) -------------
TRI = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"
OBJ_BAD = {
    "zero.obj": (TRI + b"f 0 1 2\n", r"zero.obj:4: vertex index 0 in a face; OBJ indices start at 1"),
    "zero_uv.obj": (TRI + b"vt 0 0\nf 1/0 2/1 3/1\n", r"zero_uv.obj:5: uv index 0 in a face"),
    "zero_normal.obj": (TRI + b"vn 0 0 1\nf 1//1 2//0 3//1\n", r"zero_normal.obj:5: normal index 0 in a face"),
    "before_first.obj": (TRI + b"f -1 -2 -4\n", r"before_first.obj:4: vertex index -4 refers before the first vertex"),
    "two_corners.obj": (TRI + b"f 1 2\n", r"two_corners.obj:4: a face needs at least 3 vertices, got 2"),
    "word.obj": (TRI + b"f 1 2 x\n", r"word.obj:4: bad face index 'x'"),
    "out_of_range.obj": (TRI + b"f 1 2 3\nf 1 2 9\n", r"out_of_range.obj:5: vertex index 9 out of range .the file has 3"),
    "one_degenerate_face.obj": (TRI + b"f 1 1 2\n", None),
}


@pytest.mark.parametrize("name", sorted(OBJ_BAD))
def test_obj_face_errors_name_the_file_and_line(tmp_path, name):
    import neuralatlas as na

    content, pattern = OBJ_BAD[name]
    p = tmp_path / name
    p.write_bytes(content)
    if pattern is None:       # readable, but no triangle survives cleaning: the message still names the file
        with pytest.raises(MeshError, match="no valid triangles") as e:
            na.prepare(p)
    else:
        with pytest.raises(MeshError, match=pattern) as e:
            read_mesh(p)
    assert str(e.value).startswith(str(p)) and "\n" not in str(e.value)


def test_valid_negative_and_slashed_indices_still_read(tmp_path):
    p = tmp_path / "ok.obj"
    p.write_bytes(TRI + b"f -3 -2 -1\n")
    assert read_mesh(p).F.tolist() == [[0, 1, 2]]
    p.write_bytes(TRI + b"vt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1//1 2//1 3//1\n")
    assert read_mesh(p).F.tolist() == [[0, 1, 2], [0, 1, 2]]


def test_implicit_refuses_a_mesh_without_area_naming_it(tmp_path):
    from neuralatlas.implicit.model import load_mesh_for_implicit

    p = tmp_path / "flat.obj"
    p.write_bytes(b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r"flat.obj: every triangle has zero area"):
        load_mesh_for_implicit(p)


# -- issue 16.8: PLY point clouds read for atlases ------------------------------------------------------
PLY_HEAD = b"ply\nformat %s 1.0\nelement vertex %s\n" + b"".join(
    b"property float %s\n" % k for k in (b"x", b"y", b"z", b"nx", b"ny", b"nz"))


def _cloud_ply(fmt=b"binary_little_endian", count=b"20", body=None):
    rng = np.random.default_rng(0)
    P = rng.normal(size=(20, 6)).astype("<f4")
    if body is None:
        body = P.tobytes() if fmt.startswith(b"binary") else "".join(" ".join(map(str, r)) + "\n" for r in P).encode()
    return PLY_HEAD % (fmt, count) + b"end_header\n" + body


PLY_BAD = {
    "count_word.ply": (_cloud_ply(count=b"abc"), r"bad PLY header line 'element vertex abc'"),
    "count_negative.ply": (_cloud_ply(count=b"-3"), r"bad PLY header line"),
    "truncated.ply": (_cloud_ply()[:-37], r"the PLY body is truncated"),
    "truncated_ascii.ply": (_cloud_ply(fmt=b"ascii", count=b"25"), r"header promises 25 of 6 .truncated"),
    "garbage_ascii.ply": (_cloud_ply(fmt=b"ascii", body=b"1 2 x\n"), r"bad PLY vertex data"),
    "strips.ply": (b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                   b"element tristrips 1\nproperty list int int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
                   b"1 1 0\n4 0 1 2 3\n", r"PLY triangle strips are not supported"),
    "type.ply": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quux x\nend_header\n0\n", "unknown PLY property type"),
    "no_xyz.ply": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n0\n", "need distinct properties x y z"),
    "no_normals.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                       b"end_header\n0 0 0\n1 0 0\n0 1 0\n", "the point cloud has no normals"),
}


@pytest.mark.parametrize("name", sorted(PLY_BAD))
def test_bad_ply_clouds_are_one_line_mesh_errors(tmp_path, name):
    from neuralatlas.atlas.inputs import read_shape

    content, pattern = PLY_BAD[name]
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(MeshError, match=pattern) as e:
        read_shape(p)
    assert str(e.value).startswith(str(p)) and "\n" not in str(e.value)


def test_good_ply_clouds_read(tmp_path):
    from neuralatlas.atlas.inputs import read_shape

    for fmt in (b"ascii", b"binary_little_endian"):
        p = tmp_path / f"c_{fmt.decode()}.ply"
        p.write_bytes(_cloud_ply(fmt=fmt))
        s = read_shape(p)
        assert s.kind == "points" and s.points.shape == (20, 3)
        np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1, atol=1e-6)
