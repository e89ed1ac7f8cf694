"""Accuracy of a neural surface map against the surface it was fit to.

All distances are divided by the bounding-box diagonal of the surface (the
same ratio in the user's and the normalised coordinates).
"""
from __future__ import annotations

import resource
import sys

import numpy as np
import torch

from ..diffgeo import normals as _normals
from .export import export_mesh
from .surface_map import NeuralSurfaceMap

__all__ = ["evaluate_map", "peak_rss_mb", "point_to_mesh_distance"]


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(r / (1024.0 if sys.platform != "darwin" else 1024.0 * 1024.0), 1)


def point_to_mesh_distance(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 3) to the closest point of the mesh (V, F): (N,)."""
    import igl

    d2 = igl.point_mesh_squared_distance(np.ascontiguousarray(P, dtype=np.float64), np.ascontiguousarray(V),
                                         np.ascontiguousarray(F, dtype=np.int64))[0]
    return np.sqrt(np.maximum(np.asarray(d2), 0.0))


@torch.no_grad()
def evaluate_map(phi: NeuralSurfaceMap, *, samples: int = 100_000, chamfer_samples: int = 100_000,
                 resolution: int = 256, seed: int = 12345) -> dict:
    """Errors of φ against f on fresh samples, normal errors, and two-sided Chamfer.

    Returns ``mean/p95/max_error_rel`` (|φ(p) − f(p)| / diag over ``samples``
    uniform points of Ω), ``normal_error_deg_mean/p95`` (angle between n_φ and
    the face normal), ``chamfer_rel`` (mean of the two one-sided mean
    point-to-surface distances between the surface and the mesh exported at
    ``resolution``, ``chamfer_samples`` each way), ``parameters``, ``bytes``.
    """
    surf = phi.surface
    if surf is None:
        raise ValueError("the map has no embedded surface to evaluate against")
    diag = float(np.linalg.norm(surf.V.max(0) - surf.V.min(0)))
    s = surf.sample_domain(samples, seed=seed)
    p = next(phi.parameters())
    errs, angs = [], []
    for i in range(0, samples, 32768):
        uv = torch.as_tensor(s.uv[i:i + 32768], dtype=p.dtype, device=p.device)
        y, J = phi.forward_with_jacobian(uv)
        y = y.double().cpu().numpy()
        n = _normals(J).double().cpu().numpy()
        errs.append(np.linalg.norm(y - s.points[i:i + 32768], axis=1))
        angs.append(np.degrees(np.arccos(np.clip(np.sum(n * s.normals[i:i + 32768], axis=1), -1, 1))))
    e = np.concatenate(errs) / diag
    a = np.concatenate(angs)
    Ve, Fe, _ = export_mesh(phi, resolution=resolution, space="normalized")
    from ..geometry.sampling import sample_surface

    s_in = sample_surface(surf.V, surf.F, surf.UV, chamfer_samples, seed=seed + 1)
    s_ex = sample_surface(Ve, Fe, np.zeros((Ve.shape[0], 2)), chamfer_samples, seed=seed + 2)
    d1 = point_to_mesh_distance(s_in.points, Ve, Fe).mean()
    d2 = point_to_mesh_distance(s_ex.points, surf.V, surf.F).mean()
    return {
        "mean_error_rel": float(e.mean()),
        "p95_error_rel": float(np.quantile(e, 0.95)),
        "max_error_rel": float(e.max()),
        "normal_error_deg_mean": float(a.mean()),
        "normal_error_deg_p95": float(np.quantile(a, 0.95)),
        "chamfer_rel": float(0.5 * (d1 + d2) / diag),
        "parameters": phi.parameter_count,
        "bytes": phi.parameter_bytes,
        "export_resolution": resolution,
    }
