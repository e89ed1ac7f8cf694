"""Shared helpers: analytic implicit surfaces and a tiny fitted one."""
import numpy as np
import torch

from meshes import sphere


class SphereSDF(torch.nn.Module):
    def __init__(self, radius=0.5, center=(0.0, 0.0, 0.0)):
        super().__init__()
        self.r = radius
        self.c = torch.tensor(center, dtype=torch.float32)

    def forward(self, p):
        return (p - self.c).norm(dim=-1) - self.r


class HemisphereCharts(torch.nn.Module):
    """Chart 0 for z > 0, chart 1 below (logits)."""

    def forward(self, p):
        return torch.stack([p[:, 2], -p[:, 2]], dim=-1) * 100


class HemisphereUV(torch.nn.Module):
    """uv = (0.25 ± ..) as in two_chart_sphere, scaled for a sphere of radius 0.5."""

    def forward(self, p, chart):
        u0 = torch.where(chart == 0, 0.25, 0.75)
        return torch.stack([u0 + 0.4 * p[:, 0], 0.5 + 0.8 * p[:, 1]], dim=-1)


def analytic_surface(texture=None):
    from neuralatlas.implicit.model import ImplicitSurface

    nets = {"sdf": SphereSDF(), "classifier": HemisphereCharts(), "uv": HemisphereUV()}
    return ImplicitSurface(nets, {}, np.zeros(3), 1.0, texture, 2, {})


def write_two_chart_obj(path, subdivisions=2, texture=True):
    """A sphere OBJ whose two hemispheres are two UV charts, with a random texture next to it."""
    V, F = sphere(subdivisions)
    up = V[F].mean(axis=1)[:, 2] > 0
    P = V[F]
    u0 = np.where(up, 0.25, 0.75)[:, None]
    FUV = np.stack([u0 + 0.2 * P[..., 0], 0.5 + 0.4 * P[..., 1]], axis=-1).reshape(-1, 2)
    with open(path, "w") as f:
        for v in V:
            f.write(f"v {v[0]:.17g} {v[1]:.17g} {v[2]:.17g}\n")
        for t in FUV:
            f.write(f"vt {t[0]:.17g} {t[1]:.17g}\n")
        for i, t in enumerate(F):
            f.write("f " + " ".join(f"{t[k] + 1}/{3 * i + k + 1}" for k in range(3)) + "\n")
    if texture:
        from PIL import Image

        img = (np.random.default_rng(0).random((32, 32, 3)) * 255).astype(np.uint8)
        Image.fromarray(img).save(str(path)[:-4] + "_texture.png")
    return path


def tiny_config(**kw):
    from neuralatlas.implicit.config import preset

    base = dict(sdf_points=4000, sdf_oversample=4, sdf_hidden=16, sdf_layers=3, uv_points=4000, hidden=16, layers=2,
                frequencies=3, steps=40, eval_points=1000, mc_resolution=24, sdf_batch=1024, uv_batch=1024)
    base.update(kw)
    return preset("fast", **base)
