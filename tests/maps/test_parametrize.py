"""Neural parameterisation: h minimises the true distortion of f with f∘φ = h."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import neuralatlas as na
from meshes import flat_ellipse, grid_disk, write_obj
from neuralatlas.errors import NeuralAtlasError
from neuralatlas.maps import fit_surface_map, preset
from neuralatlas.maps.parametrize import ParametrizeConfig, mesh_uv_metrics, parametrize


@pytest.fixture(scope="module")
def flat_phi(tmp_path_factory):
    """A flat ellipse: its prepared map squeezes it onto the circle; the free-boundary optimum is an isometry."""
    V, F = flat_ellipse()
    surf = na.prepare(write_obj(tmp_path_factory.mktemp("flat") / "flat.obj", V, F))
    return fit_surface_map(surf, preset("fast", steps=5), seed=0)


def test_mesh_uv_metrics_closed_forms():
    V, F = grid_disk(5)
    V = V.copy()
    V[:, 2] = 0
    m = mesh_uv_metrics(V, F, V[:, :2] * np.array([2.0, 1.0]))
    assert m["d_iso_median"] == pytest.approx(4 + 0.25 + 1 + 1, rel=1e-9)  # σ = (2, 1)
    assert m["d_conf_median"] == pytest.approx(2.0, rel=1e-9)
    assert m["flipped_triangles"] == 0


@pytest.mark.parametrize("source_jacobian,discretisation", [("mesh", "samples"), ("fitted", "samples"),
                                                            ("mesh", "faces")])
def test_free_boundary_iso_recovers_an_isometry(flat_phi, source_jacobian, discretisation):
    res = parametrize(flat_phi, ParametrizeConfig(steps=300, batch_size=2048, source_jacobian=source_jacobian,
                                                  discretisation=discretisation), slim_iterations=30)
    m = res.meta["metrics"]
    assert m["flipped_triangles"] == 0
    assert m["input"]["d_iso_mean"] > 4.5
    assert m["d_iso_mean"] < 4.05
    assert m["slim_free"]["d_iso_mean"] < 4.05


def test_conformal_energy_lowers_conformal_distortion(flat_phi):
    res = parametrize(flat_phi, ParametrizeConfig(energy="conf", steps=200, batch_size=2048), slim_iterations=5)
    m = res.meta["metrics"]
    assert m["flipped_triangles"] == 0
    assert m["d_conf_median"] < m["input"]["d_conf_median"]


def test_circle_boundary_stays_on_the_circle(flat_phi):
    res = parametrize(flat_phi, ParametrizeConfig(boundary="circle", steps=150, batch_size=2048), slim_iterations=5)
    B = res.UV[flat_phi.surface.boundary]
    assert np.abs(np.linalg.norm(B, axis=1) - 1).max() < 0.03


def test_bad_options():
    with pytest.raises(NeuralAtlasError, match="unknown energy"):
        ParametrizeConfig(energy="isometric")
    with pytest.raises(NeuralAtlasError, match="unknown boundary"):
        ParametrizeConfig(boundary="disk")
    with pytest.raises(NeuralAtlasError, match="unknown source_jacobian"):
        ParametrizeConfig(source_jacobian="exact")
    with pytest.raises(NeuralAtlasError, match="unknown discretisation"):
        ParametrizeConfig(discretisation="triangles")


@pytest.mark.parametrize("energy", ["iso", "conf"])
def test_pl_distortion_matches_the_mesh_metrics_of_the_mapped_uvs(flat_phi, energy):
    """The torch PL energy of h on the faces against the numpy reference on the UVs h(UV)."""
    from neuralatlas.geometry.distortion import conformal_distortion, symmetric_dirichlet
    from neuralatlas.geometry.clean import triangle_areas
    from neuralatlas.maps.parametrize import pl_distortion
    from neuralatlas.maps.planar import PlanarMapConfig, ResidualPlanarMap

    s = flat_phi.surface
    torch.manual_seed(1)
    h = ResidualPlanarMap(PlanarMapConfig(beta=30.0)).double()
    with torch.no_grad():
        for p in h.parameters():
            p.mul_(3.0)   # far from the identity, still flip-free on this mesh (checked below)
        UV2 = h(torch.as_tensor(s.UV)).numpy()
    E, D, _ = pl_distortion(s.UV, s.V, s.F, energy=energy, dtype=torch.float64)(h)
    assert mesh_uv_metrics(s.V, s.F, UV2)["flipped_triangles"] == 0
    if energy == "iso":
        ref = symmetric_dirichlet(s.V, s.F, UV2)
    else:   # Eq. 3 = (σ₁² − σ₂²)² / (σ₁⁴ + σ₂⁴) = (r² − 4) / (r² − 2) with r = σ₁/σ₂ + σ₂/σ₁
        r = conformal_distortion(s.V, s.F, UV2)
        ref = (r ** 2 - 4) / (r ** 2 - 2)
    A = triangle_areas(s.V, s.F)
    assert np.allclose(D.detach().numpy(), ref, rtol=1e-8)
    assert float(E) == pytest.approx(np.sum(A * ref) / A.sum(), rel=1e-10)


def test_save_load_and_cli(flat_phi, tmp_path):
    mp = flat_phi.save(tmp_path / "flat.map.npz")
    out = tmp_path / "flat.param.npz"
    r = subprocess.run([sys.executable, "-m", "neuralatlas", "parametrize", str(mp), "-o", str(out), "--steps", "20",
                        "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for k in ["d_iso_median", "d_iso_mean", "d_conf_median", "flipped_triangles"]:
        assert k in doc and k in doc["slim_free"] and k in doc["input"]
    res = na.load(out)
    with torch.no_grad():
        uv = res.h(torch.as_tensor(flat_phi.surface.UV, dtype=torch.float32)).double().numpy()
    assert np.allclose(uv, res.UV, atol=1e-6)


def test_pl_fold_barrier_closed_forms():
    """0 for maps that keep every triangle's orientation; F·e for a reflection (det = −1)."""
    import math

    import torch

    from neuralatlas.maps.parametrize import pl_fold_barrier

    V, F = grid_disk(8)
    UV = V[:, :2]
    b = pl_fold_barrier(UV, F)
    assert float(b(lambda u: 2.0 * u + 0.3)) == 0.0
    mirror = torch.tensor([[-1.0, 0.0], [0.0, 1.0]])
    assert math.isclose(float(b(lambda u: u @ mirror)), len(F) * math.e, rel_tol=1e-5)
