"""resolve_device and the implicit API's device keyword (issue 15.4)."""
import numpy as np
import pytest
import torch

from _fixtures import analytic_surface, tiny_config, write_two_chart_obj
from neuralatlas.device import DeviceError, resolve_device

CUDA = torch.cuda.is_available()


def test_resolve_device_names():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    assert resolve_device("auto") == resolve_device(None) == torch.device("cuda" if CUDA else "cpu")
    for bad, pattern in (("bogus", "unknown device 'bogus'"), ("mps", "'mps' is not supported"),
                         (3, "must be a string or torch.device"), ("cuda:99", "cuda:99")):
        if bad == "cuda:99" and not CUDA:
            pattern = "cuda:99' was requested but"
        with pytest.raises(DeviceError, match=pattern) as e:
            resolve_device(bad)
        assert "\n" not in str(e.value)


@pytest.mark.skipif(CUDA, reason="checks the error on a machine without CUDA")
def test_cuda_without_cuda_is_a_user_error_before_any_work(tmp_path):
    from neuralatlas.errors import NeuralAtlasError
    from neuralatlas.implicit import fit_implicit, render

    with pytest.raises(DeviceError, match="'cuda' was requested but") as e:
        resolve_device("cuda")
    assert isinstance(e.value, NeuralAtlasError) and "--device cpu" in str(e.value)
    with pytest.raises(DeviceError):       # the mesh does not even exist: the device is checked first
        fit_implicit(tmp_path / "missing.obj", tiny_config(), device="cuda")
    with pytest.raises(DeviceError):
        render(analytic_surface(), size=(8, 8), device="cuda")


def test_cpu_device_keyword_leaves_results_unchanged():
    from neuralatlas.implicit import render

    surf = analytic_surface()
    a = render(surf, size=(24, 24))
    b = render(surf, size=(24, 24), device="cpu")
    c = render(surf, size=(24, 24), device=torch.device("cpu"))
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.image, c.image)
    assert a.hit.sum() > 50


@pytest.mark.skipif(not CUDA, reason="needs a CUDA GPU")
def test_fit_and_render_on_cuda_match_the_cpu(tmp_path):
    from neuralatlas.implicit import fit_implicit, render

    obj = write_two_chart_obj(tmp_path / "ball.obj")
    cfg = tiny_config(baselines=False)
    cpu = fit_implicit(obj, cfg, seed=0)
    gpu = fit_implicit(obj, cfg, seed=0, device="cuda")
    assert gpu.meta["device"].startswith("cuda") and next(gpu.networks["sdf"].parameters()).device.type == "cpu"
    p = np.random.default_rng(0).uniform(-0.5, 0.5, (500, 3))
    np.testing.assert_allclose(gpu.sdf(p), cpu.sdf(p), atol=5e-2)     # same init and batches, other arithmetic
    surf = analytic_surface()
    a = render(surf, size=(32, 32))
    b = render(surf, size=(32, 32), device="cuda")
    assert (a.hit == b.hit).mean() > 0.99
    assert np.abs(a.image.astype(int) - b.image.astype(int)).max() <= 2


def test_fit_surface_map_resolves_its_device_first():
    """``fit --device bogus`` (and cuda without CUDA) is a one-line user error before any work."""
    from neuralatlas.maps import fit_surface_map, preset

    with pytest.raises(DeviceError, match="unknown device 'bogus'"):
        fit_surface_map(None, preset("fast", steps=1), device="bogus")
    if not CUDA:
        with pytest.raises(DeviceError, match="'cuda' was requested but"):
            fit_surface_map(None, preset("fast", steps=1), device="cuda")
