"""Surface-to-surface maps: identity, rigid copies, keypoints, transfer, analytic targets, bad keypoints."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import neuralatlas as na
from meshes import sphere, write_obj
from neuralatlas.errors import NeuralAtlasError
from neuralatlas.geometry import locate_uv
from neuralatlas.io.keypoints import KeypointError, Keypoints, read_keypoints
from neuralatlas.maps import fit_surface_map, preset
from neuralatlas.maps.analytic import analytic_target, catenoid, enneper, peano
from neuralatlas.maps.pair import SurfacePair, map_surfaces
from neuralatlas.maps.surface_to_surface import CompositeMap, PairConfig, evaluate_pair, fit_rotation
from neuralatlas.maps.planar import PlanarMapConfig, ResidualPlanarMap

CUT = [0, 5, 11]  # icosphere(3) vertices 0, 5, 11 are spread out


def _rotation(seed=3):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


@pytest.fixture(scope="module")
def spheres(tmp_path_factory):
    d = tmp_path_factory.mktemp("s2s")
    V, F = sphere(3)
    V = V * np.array([1.0, 0.8, 0.6])  # an ellipsoid: no symmetry for the map to hide in
    src_obj = write_obj(d / "src.obj", V, F)
    tgt_obj = write_obj(d / "tgt.obj", V @ _rotation().T * 2.0 + 1.0, F)  # a rigid (and scaled) copy
    cut = d / "cut.txt"
    cut.write_text("\n".join(map(str, CUT)))
    kp = d / "kp.txt"
    kp.write_text("\n".join(map(str, CUT + [100, 300, 500])))
    src = fit_surface_map(na.prepare(src_obj, cut_through=cut), preset("fast", steps=5))
    tgt = fit_surface_map(na.prepare(tgt_obj, cut_through=cut), preset("fast", steps=5))
    return dict(dir=d, V=V, F=F, src=src, tgt=tgt, cut=cut, kp=kp, src_obj=src_obj, tgt_obj=tgt_obj)


def test_cut_through_puts_keypoints_on_the_boundary_at_equal_angles(spheres):
    s = spheres["src"].surface
    lm = s.meta["cut"]["landmarks"]
    assert lm["cleaned_vertices"] == CUT
    uv = s.UV[lm["boundary_vertices"]]
    ang = np.mod(np.arctan2(uv[:, 1], uv[:, 0]), 2 * np.pi)
    assert np.allclose(ang, 2 * np.pi * np.arange(4) / 4, atol=1e-9)
    assert np.array_equal(s.J[lm["boundary_vertices"]], np.array(CUT + [CUT[1]]))


def test_identity_map_has_isometric_distortion(spheres):
    src = spheres["src"]
    P = src.surface.UV[:5]
    H = CompositeMap(ResidualPlanarMap(), np.eye(2))
    m = evaluate_pair(H, src, src, P, src.surface.V[:5], samples=20000)
    assert m["d_iso_median"] == pytest.approx(4.0, abs=1e-9)   # the delivered map: exact mesh Jacobians
    assert m["d_iso_mean"] == pytest.approx(4.0, abs=1e-6)
    assert m["fitted"]["d_iso_median"] == pytest.approx(4.0, abs=1e-3)  # through the fitted maps
    assert m["fitted"]["d_iso_mean"] == pytest.approx(4.0, abs=1e-2)
    assert m["flipped_fraction"] == 0.0
    assert m["keypoint_error_rel"] < 1e-3
    assert m["coverage"] > 0.97
    # the identity's boundary error is the chord sag of the boundary polygon inscribed in the circle
    B = src.surface.UV[src.surface.boundary]
    t = np.linspace(0, 1, 200)[:, None, None]
    pts = (1 - t) * B[None] + t * np.roll(B, -1, axis=0)[None]
    seg = np.linalg.norm(np.roll(B, -1, axis=0) - B, axis=1)
    sag = (np.abs(1 - np.linalg.norm(pts, axis=2)).mean(0) * seg).sum() / seg.sum()
    assert m["boundary_error"] == pytest.approx(sag, rel=0.1)


class _Half(torch.nn.Module):
    """H(p) = p / 2 with its Jacobian."""

    R = torch.eye(2)

    def forward(self, p):
        return 0.5 * p

    def forward_with_jacobian(self, p):
        return 0.5 * p, 0.5 * torch.eye(2, dtype=p.dtype).expand(p.shape[0], 2, 2)


def test_delivered_distortion_of_a_scaled_map_matches_the_closed_form(spheres):
    """H = 0.5 p from a surface onto itself: slow reference from the mesh's own per-face Jacobians."""
    src = spheres["src"]

    m = evaluate_pair(_Half(), src, src, None, None, samples=4000, seed=5)
    s = src.surface
    smp = s.sample_surface(4000, seed=5)
    faces_t, _ = locate_uv(s.F, s.UV, 0.5 * smp.uv)
    ref = []
    for fs, ft in zip(smp.faces, faces_t):
        Js, Jt = s.surface_jacobians[fs], s.surface_jacobians[ft] * 0.5   # uv ↦ x, 3 by 2; J_H = I/2
        sv = np.linalg.svd(Jt @ np.linalg.pinv(Js), compute_uv=False)[:2]   # df on the tangent plane
        ref.append((sv ** 2).sum() + (sv ** -2.0).sum())
    assert m["d_iso_mean"] == pytest.approx(np.mean(ref), rel=1e-6)
    assert m["d_iso_median"] == pytest.approx(np.median(ref), rel=1e-6)


def test_coverage_and_boundary_of_a_shrunk_map(spheres):
    src = spheres["src"]

    m = evaluate_pair(_Half(), src, src, None, None, samples=20000)
    assert m["coverage"] == pytest.approx(0.25, abs=0.03)
    assert m["boundary_error"] == pytest.approx(0.5, abs=0.01)
    assert m["flipped_fraction"] == 0.0


def test_rigid_copy_is_recovered(spheres):
    src, tgt = spheres["src"], spheres["tgt"]
    kp = read_keypoints(spheres["kp"])
    pair = map_surfaces(src, tgt, kp, kp, PairConfig(steps=200, batch_size=1024), seed=0)
    m = pair.meta["metrics"]
    # the target is the source scaled by 2 after normalisation to area π it is the same surface
    assert m["flipped_fraction"] < 1e-3
    assert m["d_iso_mean"] < 4.3
    assert m["keypoint_error_rel"] < 0.01
    assert m["d_iso_mean"] <= m["proxy"]["d_iso_mean"] + 0.05
    # transferring every vertex lands on its copy
    ids = np.arange(0, 642, 7)
    out = pair.transfer(Keypoints("indices", ids, None, "test"))
    xyz = np.array([o["xyz"] for o in out])
    truth = spheres["V"][ids] @ _rotation().T * 2.0 + 1.0
    diag = np.linalg.norm(truth.max(0) - truth.min(0))
    assert np.median(np.linalg.norm(xyz - truth, axis=1)) / diag < 0.01
    # faces, their vertices and the barycentrics reproduce the points on the target input mesh
    Vt = spheres["V"] @ _rotation().T * 2.0 + 1.0
    for o in out:
        assert sorted(o["vertices"]) == sorted(spheres["F"][o["face"]].tolist())
        rebuilt = np.asarray(o["barycentric"]) @ Vt[o["vertices"]]
        assert np.allclose(rebuilt, o["xyz"], atol=1e-9 * diag)


def test_round_trip_through_the_inverse_map(spheres, tmp_path):
    src, tgt = spheres["src"], spheres["tgt"]
    kp = read_keypoints(spheres["kp"])
    fwd = map_surfaces(src, tgt, kp, kp, PairConfig(steps=150, batch_size=1024), seed=0)
    bwd = map_surfaces(tgt, src, kp, kp, PairConfig(steps=150, batch_size=1024), seed=0)
    uv = src.surface.sample_surface(500, seed=1).uv
    back = bwd.transfer_uv(fwd.transfer_uv(uv))
    x0 = src.points(uv)
    x1 = src.points(np.clip(back, -1, 1))
    diag = np.linalg.norm(src.surface.V.max(0) - src.surface.V.min(0))
    assert np.median(np.linalg.norm(x1 - x0, axis=1)) / diag < 0.02


def test_save_load_and_cli_transfer(spheres, tmp_path):
    kp = read_keypoints(spheres["kp"])
    pair = map_surfaces(spheres["src"], spheres["tgt"], kp, kp, PairConfig(steps=3), seed=0)
    p = pair.save(tmp_path / "pair.npz")
    again = na.load(p)
    assert isinstance(again, SurfacePair)
    uv = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 2))
    assert np.allclose(again.transfer_uv(uv), pair.transfer_uv(uv))
    pts = tmp_path / "pts.txt"
    pts.write_text("0\n17\n")
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "transfer", str(p), "--points", str(pts), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert len(doc["points"]) == 2 and set(doc["points"][0]) >= {"xyz", "face", "barycentric"}


def test_analytic_targets_evaluate_their_formulas():
    p = torch.tensor([[0.3, -0.2], [0.0, 0.5]], dtype=torch.float64)
    u, v = np.pi * 0.3, -0.2
    assert torch.allclose(catenoid(p)[0], torch.tensor([np.cosh(v) * np.cos(u), np.cosh(v) * np.sin(u), v],
                                                       dtype=torch.float64))
    u, v = 0.6, -0.4
    assert torch.allclose(enneper(p)[0], torch.tensor([u * (1 - u * u / 3 + v * v) / 3, v * (1 - v * v / 3 + u * u) / 3,
                                                       (u * u - v * v) / 3], dtype=torch.float64))
    assert torch.allclose(peano(p)[1], torch.tensor([0.0, 0.5, (0 - 0.5) * (0.5 - 0)], dtype=torch.float64))
    t = analytic_target("peano")
    _, J = t.forward_with_jacobian(p)
    # ∂z/∂u = 4u(v − u²) − 2u(2u² − v) at (0.3, −0.2)
    uu, vv = 0.3, -0.2
    assert float(J[0, 2, 0]) == pytest.approx(4 * uu * (vv - uu**2) - 2 * uu * (2 * uu**2 - vv), rel=1e-9)
    with pytest.raises(NeuralAtlasError, match="unknown analytic target"):
        analytic_target("torus")


def test_map_onto_an_analytic_target_lowers_d_conf_below_the_proxy(spheres):
    """Fig. 5 of Neural Surface Maps: optimising D_conf onto an analytic target beats the proxy map (H = R).

    D_conf (``conformal_energy`` of the relative metric, the energy the map optimises) is
    measured on 4000 fixed samples that training never drew. Measured on this ellipsoid →
    Peano: 0.4403 for the proxy, 0.4177 after 200 steps (−5 %); 150 steps gave only −0.7 %.
    """
    from neuralatlas.geometry.sampling import AreaSampler
    from neuralatlas.maps.surface_to_surface import _terms, optimize_pair

    src, tgt = spheres["src"], analytic_target("peano")
    cfg = PairConfig(energy="conf", steps=200, batch_size=512)
    none = np.zeros((0, 2))
    H, info = optimize_pair(src, tgt, none, none, cfg, seed=0)
    proxy = CompositeMap(ResidualPlanarMap(PlanarMapConfig(**cfg.network)), np.asarray(info["rotation"]))
    s = src.surface
    uv, faces = AreaSampler(s.V, s.F, s.UV)(4000, np.random.default_rng(123))
    p = torch.as_tensor(uv, dtype=torch.float32)
    ours, ref = (float(_terms(h, src, tgt, p, cfg, faces)[0].mean().detach()) for h in (H, proxy))
    assert np.isfinite(ours) and ref > 0.3                      # the proxy is far from conformal here
    assert ours < 0.98 * ref, (ours, ref)


def test_fit_rotation_recovers_a_rotation():
    P = np.random.default_rng(0).uniform(-1, 1, (6, 2))
    t = 0.7
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    assert np.allclose(fit_rotation(P, P @ R.T), R)


BAD = {
    "empty.txt": ("", "no keypoints"),
    "mixed.txt": ("1\n2 3 4\n", "different numbers of columns"),
    "word.txt": ("1\nfoo\n", "not a number"),
    "neg.txt": ("-1\n", "non-negative"),
    "five.txt": ("1 2 3 4 5\n1 2 3 4 5\n", "columns per row"),
    "nan.txt": ("nan 0 0\n", "non-finite"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_keypoint_files(tmp_path, name):
    text, pattern = BAD[name]
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(KeypointError, match=pattern):
        read_keypoints(p)


def test_keypoints_that_do_not_fit_the_mesh(spheres, tmp_path):
    src, tgt = spheres["src"], spheres["tgt"]
    big = tmp_path / "big.txt"
    big.write_text("1\n99999\n")
    with pytest.raises(KeypointError, match="out of range"):
        map_surfaces(src, tgt, read_keypoints(big), read_keypoints(big), PairConfig(steps=1))
    far = tmp_path / "far.txt"
    far.write_text("10.0 10.0 10.0\n")
    with pytest.raises(KeypointError, match="away from the surface"):
        map_surfaces(src, tgt, read_keypoints(far), read_keypoints(far), PairConfig(steps=1))
    two = tmp_path / "two.txt"
    two.write_text("1\n2\n")
    with pytest.raises(NeuralAtlasError, match="keypoint counts differ"):
        map_surfaces(src, tgt, read_keypoints(spheres["kp"]), read_keypoints(two), PairConfig(steps=1))


def test_cli_map_with_mismatched_keypoints_is_one_line(spheres, tmp_path):
    two = tmp_path / "two.txt"
    two.write_text("1\n2\n")
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "map", str(spheres["src_obj"]), str(spheres["tgt_obj"]),
                        "-o", str(tmp_path / "m.npz"), "--keypoints-src", str(spheres["kp"]), "--keypoints-tgt",
                        str(two)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "counts differ" in r.stderr
    assert not (tmp_path / "m.npz").exists()


def test_texture_transfer_dense_correspondence_and_picture(spheres, tmp_path):
    kp = read_keypoints(spheres["kp"])
    pair = map_surfaces(spheres["src"], spheres["tgt"], kp, kp, PairConfig(steps=50, batch_size=1024), seed=0)
    files = pair.transfer_texture(tmp_path / "tex")
    m = na.geometry.read_mesh(files["obj"])
    assert m.FUV is not None and m.texture is not None
    assert m.F.shape[0] == spheres["F"].shape[0]
    assert (m.FUV >= 0).all() and (m.FUV <= 1).all()
    c = pair.dense_correspondence()
    assert c["source_vertex"].shape[0] == 642 and c["target_xyz"].shape == (642, 3)
    assert np.allclose(c["barycentric"].sum(1), 1)
    from neuralatlas.viz.maps import render_pair
    from PIL import Image

    png = render_pair(pair, tmp_path / "pair.png")
    im = np.asarray(Image.open(png))
    assert im.shape[0] > 300 and im.std() > 20


def test_composition_and_common_domain_map_match_finite_differences():
    from neuralatlas.diffgeo import singular_values
    from neuralatlas.maps.compose import CommonDomainMap, Composition

    torch.manual_seed(0)
    phi = analytic_target("enneper")
    psi = analytic_target("catenoid")
    h = ResidualPlanarMap()
    with torch.no_grad():
        h.mlp.linears[-1].weight.normal_(std=0.05)
    h = h.double()
    p = torch.rand(40, 2, dtype=torch.float64) * 0.8 - 0.4
    comp = Composition(psi, h)
    y, J = comp.forward_with_jacobian(p)
    eps = 1e-6
    fd = torch.stack([(comp(p + torch.tensor([eps, 0.0], dtype=p.dtype)) - comp(p - torch.tensor([eps, 0.0], dtype=p.dtype))) / (2 * eps),
                      (comp(p + torch.tensor([0.0, eps], dtype=p.dtype)) - comp(p - torch.tensor([0.0, eps], dtype=p.dtype))) / (2 * eps)], -1)
    assert torch.allclose(J, fd, atol=1e-6)
    f = CommonDomainMap(phi, psi, h)
    Jf = f.jacobian(p)
    # slow reference: singular values of J_f (rank 2) equal sqrt(eig(metric))
    s_ref = torch.linalg.svdvals(Jf)[:, :2]
    assert torch.allclose(s_ref, singular_values(f.metric(p)), rtol=1e-6, atol=1e-9)
    # f maps φ's tangent vectors to ψ∘h's: J_f J_φ = J_{ψ∘h}
    _, Jphi = phi.forward_with_jacobian(p)
    assert torch.allclose(Jf @ Jphi, J, atol=1e-9)


def test_inconsistent_keypoints_flags_only_pairs_the_cuts_separate():
    from neuralatlas.maps.pair import inconsistent_keypoints

    rng = np.random.default_rng(0)
    P = rng.uniform(-0.5, 0.5, (6, 2))
    t = 0.4
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    Q = P @ R.T + rng.normal(0, 0.01, P.shape)        # consistent up to a rotation and noise
    assert inconsistent_keypoints(P, Q) == []
    Q[3] = -Q[3] * 1.5                                 # one keypoint on the other side of the disk
    w = inconsistent_keypoints(P, Q)
    assert len(w) == 1 and "constraint 3 " in w[0] and "--cut-through" in w[0]
    assert inconsistent_keypoints(np.zeros((0, 2)), np.zeros((0, 2))) == []


def test_the_default_h_can_meet_scattered_keypoint_constraints():
    """Eq. 7 alone: the fast preset's h must interpolate a dozen displacements of ~0.1 in the disk.

    (With Softplus β = 1 the 4 × 128 MLP stalled at its best affine fit, so interior keypoint
    constraints were never met.)"""
    rng = np.random.default_rng(0)
    r, t = np.sqrt(rng.random(12)) * 0.8, rng.random(12) * 2 * np.pi
    P = np.c_[r * np.cos(t), r * np.sin(t)]
    Q = P + 0.1 * rng.standard_normal(P.shape)
    torch.manual_seed(0)
    H = CompositeMap(ResidualPlanarMap(PlanarMapConfig(**PairConfig().network)), np.eye(2))
    opt = torch.optim.Adam(H.h.parameters(), lr=3e-3)
    Pt, Qt = torch.as_tensor(P, dtype=torch.float32), torch.as_tensor(Q, dtype=torch.float32)
    A = np.c_[P, np.ones(12)]
    affine = ((A @ np.linalg.lstsq(A, Q, rcond=None)[0] - Q) ** 2).sum()
    for _ in range(400):
        C = ((H(Pt) - Qt) ** 2).sum()
        opt.zero_grad()
        C.backward()
        opt.step()
    assert float(C.detach()) < 1e-3 * affine


def test_the_mesh_objective_is_the_delivered_distortion(spheres):
    """With jacobians="mesh" the optimised D is the delivered map's: a slow per-sample reference."""
    from neuralatlas.geometry.sampling import AreaSampler
    from neuralatlas.maps.surface_to_surface import _terms

    src = spheres["src"]
    s = src.surface
    uv, faces = AreaSampler(s.V, s.F, s.UV)(500, np.random.default_rng(2))
    cfg = PairConfig(jacobians="mesh", eps=0.0)
    D, *_ = _terms(_Half(), src, src, torch.as_tensor(uv, dtype=torch.float64), cfg, faces)
    faces_t, _ = locate_uv(s.F, s.UV, 0.5 * uv)
    ref = []
    for fs, ft in zip(faces, faces_t):
        sv = np.linalg.svd(0.5 * s.surface_jacobians[ft] @ np.linalg.pinv(s.surface_jacobians[fs]), compute_uv=False)[:2]
        ref.append((sv ** 2).sum() + (sv ** -2.0).sum())
    assert np.allclose(D.numpy(), ref, rtol=1e-9)
    # the samples are uniform by surface area: face frequencies follow the triangle areas
    from neuralatlas.geometry import triangle_areas

    _, many = AreaSampler(s.V, s.F, s.UV)(200_000, np.random.default_rng(3))
    A = triangle_areas(s.V, s.F)
    big = np.argsort(A)[-20:]
    freq = np.bincount(many, minlength=len(A))[big] / 200_000
    assert np.allclose(freq, A[big] / A.sum(), rtol=0.2)


def test_unknown_jacobians_option_is_an_error():
    with pytest.raises(NeuralAtlasError, match="jacobians"):
        PairConfig(jacobians="meshes")


def test_seam_twins_are_copies_of_the_same_cut_edges(spheres):
    s = spheres["src"].surface
    T = s.seam_twins
    assert T.shape[0] > 0 and 2 * T.shape[0] == s.seam.shape[0]   # every seam edge has its twin
    assert np.array_equal(s.J[T[:, 0]], s.J[T[:, 1]])
    assert np.allclose(s.V[T[:, 0]], s.V[T[:, 1]], atol=1e-12)
    assert not np.any(np.all(T[:, 0] == T[:, 1], axis=1))       # two different copies


def test_mesh_points_of_uv_and_their_gradient(spheres):
    s = spheres["src"].surface
    smp = s.sample_domain(200, seed=4)
    uv = torch.tensor(smp.uv, dtype=torch.float64, requires_grad=True)
    x = s.points_of_uv(uv)
    assert np.allclose(x.detach().numpy(), smp.points, atol=1e-10)
    assert np.allclose(s.points_of_uv(smp.uv), smp.points, atol=1e-10)
    x.sum().backward()   # the gradient is that of the face's affine map: the column sums of J
    J = s.surface_jacobians[smp.faces]
    assert np.allclose(uv.grad.numpy(), J.sum(axis=1), atol=1e-10)


def test_seam_error_of_the_identity_is_zero_and_of_a_rotation_is_not(spheres):
    src = spheres["src"]
    m = evaluate_pair(CompositeMap(ResidualPlanarMap(), np.eye(2)), src, src, None, None, samples=2000)
    assert m["seam_error_rel"] == pytest.approx(0.0, abs=1e-6)
    t = 0.3
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    m = evaluate_pair(CompositeMap(ResidualPlanarMap(), R), src, src, None, None, samples=2000)
    assert m["seam_error_rel"] > 0.01
