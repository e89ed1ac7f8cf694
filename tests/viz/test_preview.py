"""Tests for neuralatlas.viz.preview.render_parameterization_preview."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from neuralatlas.errors import MeshError, NeuralAtlasError, ParameterizationError
from neuralatlas.viz import render_parameterization_preview

pytest.importorskip("pyvista")
pytest.importorskip("matplotlib")
igl = pytest.importorskip("igl")
trimesh = pytest.importorskip("trimesh")
Image = pytest.importorskip("PIL.Image")

SIZE = (800, 400)


@pytest.fixture(scope="module")
def hemisphere():
    """Upper half of an icosphere (a topological disk) with a harmonic disk map."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(sphere.vertices, dtype=np.float64)
    F = np.asarray(sphere.faces, dtype=np.int64)
    F = F[V[F].mean(axis=1)[:, 2] > 0]
    used = np.unique(F)
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    bnd = igl.boundary_loop(F)
    bnd_uv = igl.map_vertices_to_circle(V, bnd)
    UV = igl.harmonic(V, F, bnd, bnd_uv, 1)
    seam = np.stack([bnd, np.roll(bnd, -1)], axis=1)  # the cut lies on the boundary
    return V, F, UV, seam


def _load(path):
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB")).astype(np.int32)


def _thirds(img):
    w = img.shape[1]
    return img[:, : w // 3], img[:, w // 3 : 2 * w // 3], img[:, 2 * w // 3 :]


def _strong_red(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 150) & (g < 90) & (b < 90) & (r - np.maximum(g, b) > 90)


@pytest.fixture(scope="module")
def rendered(hemisphere, tmp_path_factory):
    """Render once with and once without the seam (shared by several tests)."""
    V, F, UV, seam = hemisphere
    root = tmp_path_factory.mktemp("previews")
    with_seam = render_parameterization_preview(
        V, F, UV, root / "nested" / "dir" / "with_seam.png",
        seam_edges=seam, title="hemisphere", size=SIZE,
    )
    without_seam = render_parameterization_preview(V, F, UV, str(root / "without_seam.png"), size=SIZE)
    return root, with_seam, without_seam


def test_writes_png_of_requested_size(rendered):
    root, with_seam, without_seam = rendered
    for path in (with_seam, without_seam):
        assert path.is_file()
        img = _load(path)
        height, width = img.shape[:2]
        assert abs(width - SIZE[0]) <= 3 and abs(height - SIZE[1]) <= 3
        assert img.std() > 20.0, "preview looks blank"
        # all three panels (front view, seam view, UV layout) carry content
        for third in _thirds(img):
            assert third.std() > 10.0


def test_seam_is_drawn_red_on_the_3d_panels(rendered):
    _, with_seam, without_seam = rendered
    a, b = _load(with_seam), _load(without_seam)
    red_with = _strong_red(a[:, : 2 * a.shape[1] // 3]).sum()
    red_without = _strong_red(b[:, : 2 * b.shape[1] // 3]).sum()
    assert red_with > 200
    assert red_with > 5 * red_without + 100
    # the UV boundary is red in both renders
    assert _strong_red(a[:, 2 * a.shape[1] // 3 :]).sum() > 200
    assert _strong_red(b[:, 2 * b.shape[1] // 3 :]).sum() > 200


def test_hidden_seam_is_shown_by_the_seam_view(tmp_path):
    """A seam on the underside is out of sight from the raised front view but not from the seam view."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(sphere.vertices, dtype=np.float64)
    V[:, 2] *= 1.3  # a little longer along Z: not a perfectly round ball
    F = np.asarray(sphere.faces, dtype=np.int64)
    edges = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    seam = edges[(V[edges, 1] < -0.8).all(axis=1)]  # a patch of edges around the bottom (-Y) pole
    assert len(seam) > 10
    UV = np.stack([np.arctan2(V[:, 2], V[:, 0]), V[:, 1]], axis=1)  # not bijective: only the 3D views matter
    out = render_parameterization_preview(V, F, UV, tmp_path / "hidden.png", seam_edges=seam, boundary="free",
                                          size=(900, 400))
    front, seam_view, _ = _thirds(_load(out))
    assert _strong_red(seam_view).sum() > 200
    assert _strong_red(seam_view).sum() > 5 * _strong_red(front).sum()


def test_z_up_shapes_are_shown_upright():
    from neuralatlas.viz.cameras import preview_cameras

    # A tall cone standing on a flat -Z base (like a scanned bust) is Z-up; an
    # ellipsoid as long along Z, without any base, stays Y-up (like an animal).
    cone = trimesh.creation.cone(radius=0.5, height=2.0, sections=48)
    V, F = np.asarray(cone.vertices, dtype=np.float64), np.asarray(cone.faces, dtype=np.int64)
    (_, eye, focal, up), _ = preview_cameras(V, F, np.zeros((0, 2), np.int64), 1.0)
    assert up[2] > 0.9 and eye[1] < focal[1]  # Z up, seen from the -Y (front) side
    ball = trimesh.creation.icosphere(subdivisions=2)
    V = np.asarray(ball.vertices) * np.array([0.5, 0.7, 1.0])
    (_, eye, focal, up), _ = preview_cameras(V, np.asarray(ball.faces), np.zeros((0, 2), np.int64), 1.0)
    assert up[1] > 0.9 and eye[1] > focal[1]  # Y up, seen from above


def test_no_temporary_files_left(rendered):
    root, with_seam, _ = rendered
    assert sorted(p.name for p in root.iterdir()) == ["nested", "without_seam.png"]
    assert [p.name for p in with_seam.parent.iterdir()] == ["with_seam.png"]


def test_overwrites_atomically_and_other_options(hemisphere, tmp_path):
    V, F, UV, _ = hemisphere
    out = tmp_path / "preview.png"
    out.write_bytes(b"not a png")
    size = (500, 300)
    result = render_parameterization_preview(
        V, F, 2.0 * UV + 3.0, out, boundary="free", checker_squares=5, size=size, seam_edges=np.zeros((0, 2), int)
    )
    assert result == out
    img = _load(out)
    assert abs(img.shape[1] - size[0]) <= 3 and abs(img.shape[0] - size[1]) <= 3
    assert img.std() > 20.0
    assert [p.name for p in tmp_path.iterdir()] == ["preview.png"]


def test_closed_mesh_falls_back_to_face_colours(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=2)
    V = np.asarray(sphere.vertices)
    F = np.asarray(sphere.faces)
    UV = np.stack([np.arctan2(V[:, 1], V[:, 0]), V[:, 2]], axis=1)  # not bijective: just must not crash
    out = render_parameterization_preview(V, F, UV, tmp_path / "closed.png", boundary="free", size=(400, 200))
    assert _load(out).std() > 10.0


@pytest.mark.parametrize(
    "kwargs, error",
    [
        (dict(UV=np.zeros((3, 2))), ParameterizationError),
        (dict(UV=np.full((4, 2), np.nan)), ParameterizationError),
        (dict(F=np.array([[0, 1, 7]])), MeshError),
        (dict(V=np.zeros((4, 2))), MeshError),
        (dict(seam_edges=np.array([[0, 9]])), MeshError),
        (dict(boundary="triangle"), NeuralAtlasError),
        (dict(checker_squares=0), NeuralAtlasError),
        (dict(size=(10, 10)), NeuralAtlasError),
    ],
)
def test_invalid_input_is_rejected_before_writing(tmp_path, kwargs, error):
    args = dict(
        V=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]),
        F=np.array([[0, 1, 2], [1, 3, 2]]),
        UV=np.array([[0.0, 0], [1, 0], [0, 1], [1, 1]]),
    )
    args.update(kwargs)
    options = {k: args.pop(k) for k in ("seam_edges", "boundary", "checker_squares", "size") if k in args}
    with pytest.raises(error):
        render_parameterization_preview(args["V"], args["F"], args["UV"], tmp_path / "x.png", **options)
    assert list(tmp_path.iterdir()) == []


def test_missing_pyvista_raises_import_error(hemisphere, tmp_path, monkeypatch):
    V, F, UV, _ = hemisphere
    monkeypatch.setitem(sys.modules, "pyvista", None)
    with pytest.raises(ImportError, match="pyvista"):
        render_parameterization_preview(V, F, UV, tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


def test_module_import_is_lazy():
    code = (
        "import sys, neuralatlas.viz.preview as m; "
        "assert 'pyvista' not in sys.modules and 'matplotlib' not in sys.modules, "
        "sorted(k for k in ('pyvista', 'matplotlib') if k in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
