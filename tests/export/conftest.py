"""Tiny results of every kind, made once per test module run (a few seconds in all)."""
import numpy as np
import pytest

from bake_paint import paint  # noqa: F401  (re-exported for the tests)
import torch

import neuralatlas as na
from meshes import flat_ellipse, sphere, write_obj


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def multichart_sphere(tmp_path_factory):
    """An OBJ sphere whose texture is an xatlas atlas of several charts painted with :func:`paint`."""
    from neuralatlas.export import TexturedMesh, bake_texture, split_corners, write_textured_mesh
    from neuralatlas.implicit.uv import generate_atlas

    V, F = sphere(3)
    FUV = generate_atlas(V, F)
    img = bake_texture(FUV, lambda f, b: paint(np.einsum("nk,nkd->nd", b, V[F[f]])), size=512, padding=6)
    d = tmp_path_factory.mktemp("multichart")
    V2, F2, UV2 = split_corners(V, F, FUV)
    obj = write_textured_mesh(d / "ball.obj", TexturedMesh(V2, F2, UV2, img))[0]
    return {"V": V, "F": F, "FUV": FUV, "obj": obj, "texture": img, "surface": na.prepare(obj)}


@pytest.fixture(scope="session")
def flat_results(tmp_path_factory):
    """A flat 2:1 ellipse: prepared, fitted (few steps), parameterised with a free boundary (aspect ≈ 2)."""
    from neuralatlas.maps import fit_surface_map, preset
    from neuralatlas.maps.parametrize import ParametrizeConfig, parametrize

    V, F = flat_ellipse()
    d = tmp_path_factory.mktemp("flat")
    obj = write_obj(d / "flat.obj", V * 3.0 + 1.0, F)
    surf = na.prepare(obj)
    phi = fit_surface_map(surf, preset("fast", steps=20), seed=0)
    par = parametrize(phi, ParametrizeConfig(steps=40, batch_size=1024), slim_iterations=5)
    return {"V": V * 3.0 + 1.0, "F": F, "obj": obj, "surface": surf, "phi": phi, "par": par, "dir": d}
