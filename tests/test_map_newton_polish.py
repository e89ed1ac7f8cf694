"""benchmarks/map_newton_polish.py: the face energy against the package's, its Hessians against finite
differences, the flip-free step against its closed form, and a polish that finds the known optimum."""
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from meshes import ring_disk
from neuralatlas.geometry.sampling import UVLocator
from neuralatlas.metrics.inter_surface import vertex_map_face_energy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.map_newton_polish import NewtonPolish, face_hessians, face_sd, flip_free_step  # noqa: E402


def _random_faces(rng, n):
    """n source triangles (in their frames), target Jacobians and offsets, images y (n, 3, 2)."""
    Vs = rng.normal(size=(n, 3, 3))
    e1, e2 = Vs[:, 1] - Vs[:, 0], Vs[:, 2] - Vs[:, 0]
    A2 = np.linalg.norm(np.cross(e1, e2), axis=1)
    l1 = np.linalg.norm(e1, axis=1)
    frame = [torch.as_tensor(a) for a in (l1, (e1 * e2).sum(1) / l1, A2 / l1)]
    Jt = torch.as_tensor(rng.normal(size=(n, 3, 3, 2)))
    c = torch.as_tensor(rng.normal(size=(n, 3, 3)))
    y = torch.as_tensor(rng.normal(size=(n, 3, 2)))
    return Vs, frame, Jt, c, y


def test_face_energy_is_the_package_vertex_map_energy():
    rng = np.random.default_rng(0)
    Vs, frame, Jt, c, y = _random_faces(rng, 50)
    got = torch.func.vmap(face_sd)(y, Jt, c, *frame)
    X = (Jt @ y.unsqueeze(-1)).squeeze(-1) + c                       # (n, 3, 3) image vertices
    F = torch.arange(3 * len(Vs)).reshape(-1, 3)
    ref, _, _ = vertex_map_face_energy(torch.as_tensor(Vs.reshape(-1, 3)), F, X.reshape(-1, 3))
    np.testing.assert_allclose(got.numpy(), ref.numpy(), rtol=1e-9)


def test_face_hessians_match_finite_differences_and_project_onto_the_psd_cone():
    rng = np.random.default_rng(1)
    _, frame, Jt, c, y = _random_faces(rng, 6)
    H = face_hessians(y, Jt, c, *frame, project=False)
    grad = torch.func.vmap(torch.func.grad(face_sd))
    h = 1e-6
    for k in range(6):
        dy = torch.zeros(6, dtype=torch.float64)
        dy[k] = h
        dy = dy.reshape(3, 2)
        fd = (grad(y + dy, Jt, c, *frame) - grad(y - dy, Jt, c, *frame)).reshape(-1, 6) / (2 * h)
        scale = H.abs().amax(dim=(1, 2))[:, None]                          # per face
        assert bool(((H[:, :, k] - fd).abs() <= 1e-4 * fd.abs() + 1e-6 * scale).all())
    Hp = face_hessians(y, Jt, c, *frame)
    ev = torch.linalg.eigvalsh(Hp)
    assert float(ev.min()) > -1e-9 * float(ev.abs().max())
    ev0 = torch.linalg.eigvalsh(H)
    assert float(ev0.min()) < 0                                         # random faces: something to project
    # the projection drops the negative part: Hp − H is PSD, and its eigenvalues are H's clamped at 0
    assert float(torch.linalg.eigvalsh(Hp - H).min()) > -1e-8 * float(ev.abs().max())
    np.testing.assert_allclose(ev.numpy(), ev0.clamp_min(0).numpy(), atol=1e-8 * float(ev.abs().max()))
    # where H is already PSD (an isometry onto a plane: the energy's minimum), the projection leaves it alone
    l1, x2, y2 = (torch.tensor([a], dtype=torch.float64) for a in (1.0, 0.3, 0.8))
    yi = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.3, 0.8]]], dtype=torch.float64)
    Ji = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]], dtype=torch.float64).expand(1, 3, 3, 2)
    c0 = torch.zeros(1, 3, 3, dtype=torch.float64)
    H1 = face_hessians(yi, Ji, c0, l1, x2, y2, project=False)
    assert float(face_sd(yi[0], Ji[0], c0[0], l1[0], x2[0], y2[0])) == pytest.approx(4.0)
    assert float(torch.linalg.eigvalsh(H1).min()) > -1e-9
    np.testing.assert_allclose(face_hessians(yi, Ji, c0, l1, x2, y2).numpy(), H1.numpy(), atol=1e-9)


def test_flip_free_step_is_the_first_zero_of_the_signed_area():
    y = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]], dtype=torch.float64)
    d = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [0.0, -1.0]]], dtype=torch.float64)
    assert flip_free_step(y, d) == pytest.approx(1.0)                  # the apex reaches the base at α = 1
    d2 = torch.tensor([[[0.0, 0.0], [-1.0, 1.0], [1.0, 0.0]]], dtype=torch.float64)
    # e1 = (1 − α, α), e2 = (α, 1): area(α) = 1 − α − α², its positive root (√5 − 1)/2
    assert flip_free_step(y, d2) == pytest.approx((5 ** 0.5 - 1) / 2)
    assert flip_free_step(y, torch.zeros_like(y)) == float("inf")
    assert flip_free_step(y, d, mask=torch.tensor([False])) == float("inf")
    rng = np.random.default_rng(2)
    Y = torch.as_tensor(rng.normal(size=(200, 3, 2)))
    D = torch.as_tensor(rng.normal(size=(200, 3, 2)))

    def area(a):
        Z = Y + a * D
        e1, e2 = Z[:, 1] - Z[:, 0], Z[:, 2] - Z[:, 0]
        return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]

    a = flip_free_step(Y, D)
    pos = area(0.0) > 0
    for t in np.linspace(0.0, 0.999 * a, 50):
        assert bool((area(t)[pos] > 0).all())
    assert float(area(1.001 * a)[pos].min()) < 0


class _FlatDisk:
    """A flat triangulated unit disk standing for a prepared surface (V = (UV, 0), one copy per vertex)."""

    def __init__(self, rings=8):
        self.UV, F = ring_disk(rings, phase=0.3)
        self.F = F
        self.V = np.c_[self.UV, np.zeros(len(self.UV))]
        self.J = np.arange(len(self.UV))
        self.boundary = np.flatnonzero(np.linalg.norm(self.UV, axis=1) > 1 - 1e-9)
        self.surface_jacobians = np.broadcast_to(np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), (len(F), 3, 2)).copy()
        self._loc = UVLocator(self.F, self.UV)

    def locate_uv(self, uv, snap=True):
        return self._loc(uv, snap=snap)

    def points_of_uv(self, uv):
        return np.c_[uv, np.zeros(len(uv))]


class _Fitted:
    def __init__(self, surface):
        self.surface = surface


def _swirled(disk):
    p = disk.UV
    t = 0.25 * (1 - (p ** 2).sum(1))                 # a smooth swirl that vanishes on the boundary
    return np.c_[np.cos(t) * p[:, 0] - np.sin(t) * p[:, 1], np.sin(t) * p[:, 0] + np.cos(t) * p[:, 1]]


@pytest.mark.parametrize("hold_cut", [True, False])
def test_polish_of_a_disturbed_identity_converges_to_the_identity(hold_cut):
    disk = _FlatDisk()
    pol = NewtonPolish(_Fitted(disk), _Fitted(disk), _swirled(disk), np.zeros((0, 2)), hold_cut=hold_cut)
    before = pol.figures(pol.Y0)
    assert before["sd_mean"] > 4.1 and before["flipped_area"] == 0
    Y, log = pol.run(30.0, max_steps=12)
    after = pol.figures(Y)
    assert after["sd_mean"] == pytest.approx(4.0, abs=1e-6)             # SD = 4 on every face: the optimum
    assert after["flipped_area"] == 0 and after["collapsed_area"] == 0
    assert float(Y.norm(dim=1).max()) <= 1.0 + 1e-12                    # the images stay in the disk
    if hold_cut:   # with the boundary held at the identity, the identity is the only minimum
        np.testing.assert_allclose(Y.numpy(), disk.UV, atol=1e-5)


def test_polish_holds_the_cut_and_the_keypoints_faces():
    disk = _FlatDisk()
    Q = _swirled(disk)
    pol = NewtonPolish(_Fitted(disk), _Fitted(disk), Q, np.array([[0.31, 0.12]]))
    Y, log = pol.run(30.0, max_steps=12)
    held = pol.held
    assert held[disk.boundary].all() and held.sum() == len(disk.boundary) + 3
    np.testing.assert_array_equal(Y.numpy()[held], Q[held])
    assert log["energy_after"] < log["energy_before"] - 0.9 * (log["energy_before"] - 4.0)


def test_the_patched_stage_writes_the_polished_images_back_into_the_map(monkeypatch):
    """patch_vertex_stage: the map the stage returns carries the polish's images (float32 offsets), the cut and
    keypoint faces as the stage left them, and the log's delivered figures are those of that map."""
    import neuralatlas.maps.refine as refine
    from benchmarks.map_newton_polish import patch_vertex_stage
    from neuralatlas.maps.planar import PlanarMapConfig, ResidualPlanarMap
    from neuralatlas.maps.refine import VertexRefinedMap
    from neuralatlas.maps.surface_to_surface import CompositeMap

    disk = _FlatDisk()
    Q = _swirled(disk)
    P = np.array([[0.31, 0.12]])
    torch.manual_seed(0)
    base = CompositeMap(ResidualPlanarMap(PlanarMapConfig(beta=30.0)), np.eye(2))
    uv = torch.as_tensor(disk.UV, dtype=torch.float32)

    def stage(base, src, tgt, P, Q_, cfg, **kw):        # stands for the real stage: it ends at the swirl
        with torch.no_grad():
            dQ = torch.as_tensor(Q, dtype=torch.float64) - base(uv).double()
        return VertexRefinedMap(base, src.surface, dQ), {"iterations": 0}

    monkeypatch.setattr(refine, "refine_vertex_map", stage)
    log = patch_vertex_stage(2.0, {})
    H, _ = refine.refine_vertex_map(base, _Fitted(disk), _Fitted(disk), P, None, None, budget_s=0.0)
    with torch.no_grad():
        got = H(uv).double().numpy()
    pol = NewtonPolish(_Fitted(disk), _Fitted(disk), Q, P)
    held = pol.held
    np.testing.assert_allclose(got[held], Q[held], atol=1e-6)               # the cut and the keypoint's face stay
    assert np.abs(got[~held] - Q[~held]).max() > 1e-3                       # the rest moved
    after, delivered = log["polish"]["after"], log["polish"]["after_delivered"]
    assert delivered["sd_mean"] == pytest.approx(after["sd_mean"], rel=1e-5)
    assert after["sd_mean"] < log["polish"]["before"]["sd_mean"]
    assert pol.figures(torch.as_tensor(got))["sd_mean"] == pytest.approx(delivered["sd_mean"], rel=1e-9)
