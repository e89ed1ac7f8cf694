"""Sphere tracing against ray maths, texture editing, normal mapping, renders of a mesh."""

import numpy as np
import pytest
import torch

from _fixtures import SphereSDF, analytic_surface
from neuralatlas.errors import NeuralAtlasError
from neuralatlas.implicit.trace import frame_camera, perturb_normals, psnr, render, render_mesh, sphere_trace


def test_sphere_trace_hits_where_ray_maths_says():
    c = np.array([0.1, -0.05, 0.0])
    cam = frame_camera(azimuth=20, elevation=10, size=(64, 48))
    o, d = cam.rays()
    t, hit, _ = sphere_trace(SphereSDF(0.5, tuple(c)), o, d, eps=1e-5, max_steps=200)
    oc = o.double().numpy() - c
    dd = d.double().numpy()
    b = (oc * dd).sum(1)
    disc = b * b - ((oc * oc).sum(1) - 0.25)
    t_true = -b - np.sqrt(np.maximum(disc, 0))
    clear = np.abs(disc) > 1e-3                          # not grazing
    assert np.array_equal(hit.numpy()[clear], (disc > 0)[clear])
    both = hit.numpy() & (disc > 0.01)                   # t is off by at most eps / cos(incidence)
    assert np.abs(t.numpy()[both] - t_true[both]).max() < 1e-4
    p = oc + t.double().numpy()[:, None] * dd
    assert np.abs(np.linalg.norm(p[hit.numpy()], axis=1) - 0.5).max() < 5e-5
    assert hit.numpy().mean() > 0.1


def test_camera_frames_the_unit_ball():
    for size in [(96, 96), (160, 80), (80, 160)]:       # the 2 % margin is wider than half a pixel here
        cam = frame_camera(azimuth=45, elevation=30, size=size)
        o, d = cam.rays()
        t, hit, _ = sphere_trace(SphereSDF(1.0), o, d, max_steps=200)
        h = hit.numpy().reshape(size[1], size[0])
        # the ball is seen whole: no border pixel hits it, but it touches close to the shorter border
        assert not h[0].any() and not h[-1].any() and not h[:, 0].any() and not h[:, -1].any()
        k = max(2, min(size) // 20)                     # and reaches within 5 % of the shorter side's borders
        if size[0] >= size[1]:
            assert h[:k].any() and h[-k:].any()
        else:
            assert h[:, :k].any() and h[:, -k:].any()


def test_texture_edit_changes_exactly_the_edited_colours():
    tex = (np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)
    surf = analytic_surface(tex)
    a = render(surf, view=(0, 0), size=(96, 96))
    edited = tex.copy()
    r0, r1, c0, c1 = 20, 40, 10, 30                        # rows (v down), columns (u)
    edited[r0:r1, c0:c1] = [255, 0, 0]
    b = render(surf, view=(0, 0), size=(96, 96), texture=edited)
    assert np.array_equal(a.hit, b.hit)
    u, v = a.uv[..., 0] * 64, (1 - a.uv[..., 1]) * 64      # texel coordinates (x, y)
    inside = a.hit & (u > c0 + 1) & (u < c1 - 1) & (v > r0 + 1) & (v < r1 - 1)
    outside = ~a.hit | (u < c0 - 1) | (u > c1 + 1) | (v < r0 - 1) | (v > r1 + 1)
    assert inside.sum() > 20
    changed = np.any(a.image != b.image, axis=-1)
    assert changed[inside].all()
    assert not changed[outside].any()
    # the edited pixels are pure red, shaded
    px = b.image[inside].astype(int)
    assert (px[:, 1] == 0).all() and (px[:, 2] == 0).all() and (px[:, 0] > 50).all()


def test_flat_normal_map_changes_nothing_and_a_tilted_one_tilts():
    surf = analytic_surface((np.full((8, 8, 3), 200)).astype(np.uint8))
    base = render(surf, view=(0, 0), size=(48, 48))
    flat = np.zeros((8, 8, 3), np.uint8) + np.array([128, 128, 255], np.uint8)
    r = render(surf, view=(0, 0), size=(48, 48), normal_map=flat)
    assert np.abs(r.image.astype(int) - base.image.astype(int)).max() <= 2
    tilt = np.zeros((8, 8, 3), np.uint8) + np.array([220, 128, 200], np.uint8)
    r2 = render(surf, view=(0, 0), size=(48, 48), normal_map=tilt)
    assert np.abs(r2.image.astype(int) - base.image.astype(int)).max() > 10


def test_perturb_normals_frame():
    n = torch.tensor([[0.0, 0.0, 1.0]])
    Pu, Pv = torch.tensor([[2.0, 0.0, 0.3]]), torch.tensor([[0.0, -1.0, 0.0]])   # a left-handed (u, v) frame
    out = perturb_normals(n, Pu, Pv, torch.tensor([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(out.numpy(), [[1, 0, 0]], atol=1e-6)
    out = perturb_normals(n, Pu, Pv, torch.tensor([[0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(out.numpy(), [[0, -1, 0]], atol=1e-6)


def test_render_mesh_matches_the_analytic_render():
    """The input-mesh renderer and the SDF renderer agree on a fine sphere (same camera and shading)."""
    from meshes import sphere

    V, F = sphere(5)
    tex = np.full((4, 4, 3), 180, np.uint8)
    surf = analytic_surface(tex)
    a = render(surf, view=(10, 10), size=(40, 40), mode="shape")
    b = render_mesh(V * 0.5, F, None, None, frame_camera(azimuth=10, elevation=10, size=(40, 40)))
    assert (a.hit != b.hit).mean() < 0.02
    assert psnr(a.image, b.image) > 30


def test_bad_render_options():
    surf = analytic_surface()
    with pytest.raises(NeuralAtlasError, match="mode"):
        render(surf, size=(8, 8), mode="nope")
    with pytest.raises(NeuralAtlasError, match="RGB"):
        render(surf, size=(8, 8), texture=np.zeros((4, 4), np.uint8))
    with pytest.raises(NeuralAtlasError, match="color"):
        render(surf, size=(8, 8), mode="overfit_color")


@pytest.mark.parametrize("ts,expect", [((0.6, 0.0, 0.8), (0.6, 0.0, 0.8)), ((0.0, 0.6, 0.8), (0.0, 0.6, 0.8))])
def test_normal_map_tilts_along_the_uv_directions(ts, expect):
    """At the top of the analytic sphere (chart 0: u grows with x, v with y) a tangent-space normal (a, b, c)
    becomes a·x̂ + b·ŷ + c·ẑ."""
    surf = analytic_surface(np.full((4, 4, 3), 200, np.uint8))
    nm = np.zeros((4, 4, 3), np.uint8) + np.round((np.asarray(ts) + 1) * 127.5).astype(np.uint8)
    r = render(surf, view=(0, 0), size=(33, 33), normal_map=nm)
    np.testing.assert_allclose(r.normal[16, 16], expect, atol=0.02)


def test_baked_normal_map_matches_the_detail_normals():
    """Bake a finely bumped plane onto a flat one whose uv = (x, y): the decoded tangent-space normal is the
    detailed surface's normal in the (x, y, z) frame."""
    from neuralatlas.implicit.bake import bake_normal_map

    def grid(n, amp):
        x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="xy")
        z = amp * np.sin(4 * np.pi * x) * np.cos(2 * np.pi * y)
        V = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
        F = []
        for i in range(n - 1):
            for j in range(n - 1):
                a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
                F += [[a, b, d], [a, d, c]]
        return V, np.asarray(F, np.int64)

    Vc, Fc = grid(5, 0.0)
    FUV = Vc[Fc][..., :2]
    Vd, Fd = grid(161, 0.01)
    img = bake_normal_map(Vd, Fd, Vc, Fc, FUV, size=64)
    ts = img.astype(float) / 127.5 - 1
    cols, rows = np.meshgrid(np.arange(64), np.arange(64), indexing="xy")
    x, y = (cols + 0.5) / 64, 1 - (rows + 0.5) / 64
    dzdx = 0.01 * 4 * np.pi * np.cos(4 * np.pi * x) * np.cos(2 * np.pi * y)
    dzdy = -0.01 * 2 * np.pi * np.sin(4 * np.pi * x) * np.sin(2 * np.pi * y)
    n = np.stack([-dzdx, -dzdy, np.ones_like(x)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    inner = (slice(4, -4), slice(4, -4))
    assert np.abs(ts[inner] - n[inner]).max() < 0.03
    assert np.abs(n[..., 0]).max() > 0.1             # the bumps are visible
