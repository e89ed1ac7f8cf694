"""Area-uniform reconstructed samples in the atlas evaluation (the ``*_uniform`` metrics)."""
import numpy as np
import pytest

from meshes import sphere
from neuralatlas.atlas import atlas_config, evaluate_atlas, fit_atlas, shape_from_arrays
from neuralatlas.atlas.evaluate import UNIFORM_KEYS, emd_assignment, sample_uniform


class _SkewedPlane:
    """Stands in for an atlas whose φ pushes P onto the unit square with density 1 / (2 √x)."""

    def sample(self, i, n, *, seed=0):
        u = np.random.default_rng(seed).random((n, 2))
        X = np.c_[u[:, 0] ** 2, u[:, 1], np.zeros(n)]
        return u, np.zeros(n, dtype=np.int64), X, np.tile([0.0, 0.0, 1.0], (n, 1))


def test_uniform_samples_close_the_emd_that_the_density_opens():
    fake = _SkewedPlane()
    _, _, X, _ = fake.sample(0, 1000, seed=1)
    XU, NU = sample_uniform(fake, 0, 1000, seed=2)
    Y = np.c_[np.random.default_rng(3).random((1000, 2)), np.zeros(1000)]  # the true surface, uniform
    Y2 = np.c_[np.random.default_rng(4).random((1000, 2)), np.zeros(1000)]

    def emd(A, B):
        return np.linalg.norm(A - B[emd_assignment(A, B, squared=False)], axis=1).mean()

    floor = emd(Y2, Y)
    assert emd(X, Y) > 2.0 * floor  # the same surface, sampled with the wrong density
    assert emd(XU, Y) < 1.3 * floor
    assert XU.shape == (1000, 3) and np.allclose(NU, [0, 0, 1])


@pytest.fixture(scope="module")
def tiny_atlas():
    V, F = sphere(1)
    shapes = [shape_from_arrays(V=V, F=F, name="a"), shape_from_arrays(V=V * [1.2, 1, 1], F=F, name="b")]
    return fit_atlas(shapes, atlas_config("fast", steps=2, points=64, components=64, hidden=8, layers=1, pool=200))


def test_uniform_keys_leave_the_paper_protocol_unchanged(tiny_atlas):
    with_u = evaluate_atlas(tiny_atlas, points=150)
    without = evaluate_atlas(tiny_atlas, points=150, uniform=False)
    for k in ("chamfer", "chamfer_squared", "emd", "emd_squared", "normal_chamfer", "normal_emd"):
        assert with_u[k] == without[k]
        assert f"{k}_uniform" not in without
    for k in UNIFORM_KEYS:
        assert with_u[f"{k}_uniform"] == pytest.approx(np.mean([r[f"{k}_uniform"] for r in with_u["per_shape"]]))
        assert with_u[f"{k}_uniform"] > 0
    no_emd = evaluate_atlas(tiny_atlas, points=150, emd=False)
    assert no_emd["emd_uniform"] is None and no_emd["normal_emd_uniform"] is None and no_emd["emd"] is None
    assert np.isfinite(no_emd["chamfer_uniform"]) and no_emd["chamfer_uniform"] > 0
    with pytest.raises(ValueError, match="oversample"):
        sample_uniform(tiny_atlas, 0, 10, oversample=1)
