"""The prepared surface: a mesh cut to a disk with a bijective map onto Ω.

A :class:`PreparedSurface` is what ``neuralatlas prepare`` writes and every
later stage reads. The inverse parameterisation f: Ω → S is the
piecewise-linear map that sends ``UV[i]`` to ``V[i]``.

Coordinates: ``V`` is in *normalised* coordinates (centred, total area π);
``transform`` maps the user's original coordinates to them. Indices: the
``J`` and ``vmap`` arrays connect the cut mesh to the cleaned mesh and the
cleaned mesh to the input file, so a keypoint given as a vertex index of
the input file can be located in Ω (:meth:`PreparedSurface.uv_of_input_vertices`).
The file format is described in ``docs/prepared-surface.md``.
"""
from __future__ import annotations

import io as _io
from functools import cached_property
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from .errors import FormatError, NeuralAtlasError
from .geometry.normalize import Similarity
from .geometry import sampling as _sampling
from .io.npzfile import read_npz, write_npz

__all__ = ["PreparedSurface", "KIND", "VERSION"]

KIND = "prepared_surface"
VERSION = 1

_DESCRIPTIONS = {
    "V": "#Vc by 3 float64: cut-mesh vertices in normalised coordinates (area pi, centred)",
    "F": "#F by 3 int64: cut-mesh triangles (counter-clockwise in UV)",
    "UV": "#Vc by 2 float64: bijective parameterisation of the cut mesh onto the domain",
    "J": "#Vc int64: cleaned-mesh vertex that each cut-mesh vertex is a copy of (seam vertices have several copies)",
    "vmap": "#V_input int64: cleaned-mesh vertex of each input-file vertex, -1 if cleaning removed it",
    "fmap": "#F int64: input-file face that each cut-mesh face comes from",
    "boundary": "#B int64: the domain boundary loop, cut-mesh vertex indices in counter-clockwise order",
    "seam": "#S by 2 int64: cut-mesh boundary edges that lie on the cut (not on an original boundary)",
    "cut_edges": "#C by 2 int64: cleaned-mesh edges that were cut",
    "FUV": "#F by 3 by 2 float64: the input's own texture coordinates per face corner (optional)",
    "texture_png": "#bytes uint8: the input's texture image as PNG (optional)",
}


@dataclass
class PreparedSurface:
    """A cut, normalised, bijectively parameterised surface. See module docstring for the arrays."""

    V: np.ndarray
    F: np.ndarray
    UV: np.ndarray
    J: np.ndarray
    vmap: np.ndarray
    fmap: np.ndarray
    boundary: np.ndarray
    seam: np.ndarray
    cut_edges: np.ndarray
    transform: Similarity
    domain: str = "circle"
    FUV: Optional[np.ndarray] = None
    texture_png: Optional[bytes] = None
    meta: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ geometry
    @property
    def bbox_diagonal_input(self) -> float:
        """Bounding-box diagonal of the surface in the user's original units."""
        return float(np.linalg.norm(self.V.max(0) - self.V.min(0)) / self.transform.scale)

    @cached_property
    def surface_jacobians(self) -> np.ndarray:
        """#F by 3 by 2: the exact Jacobian of the mesh map uv ↦ x on each face (computed once)."""
        from .geometry.distortion import pl_surface_jacobians

        return pl_surface_jacobians(self.V, self.F, self.UV)

    @cached_property
    def seam_twins(self) -> np.ndarray:
        """(#T, 2, 2): the two cut-mesh copies of each cut edge (:func:`~neuralatlas.geometry.cut.seam_twins`)."""
        from .geometry.cut import seam_twins

        return seam_twins(self.seam, self.J)

    def points_of_uv(self, uv):
        """The mesh map f(uv) (N, 3) at domain points (N, 2), differentiable in uv if it is a tensor.

        On the face containing uv (the closest one outside the domain), f(uv) = V[F[t, 0]] +
        J_t (uv − UV[F[t, 0]]), J_t the face's Jacobian (:attr:`surface_jacobians`).
        """
        import torch

        if not torch.is_tensor(uv):
            f, b = self.locate_uv(np.asarray(uv, dtype=np.float64), snap=True)
            return np.einsum("nk,nkd->nd", b, self.V[self.F[f]])
        f, _ = self.locate_uv(uv.detach().cpu().double().numpy(), snap=True)
        v0 = self.F[f, 0]
        x0 = torch.as_tensor(self.V[v0], dtype=uv.dtype, device=uv.device)
        u0 = torch.as_tensor(self.UV[v0], dtype=uv.dtype, device=uv.device)
        Jt = torch.as_tensor(self.surface_jacobians[f], dtype=uv.dtype, device=uv.device)
        return x0 + (Jt @ (uv - u0).unsqueeze(-1)).squeeze(-1)

    @cached_property
    def uv_locator(self) -> _sampling.UVLocator:
        """A point locator over the UV triangles (built once)."""
        return _sampling.UVLocator(self.F, self.UV)

    def locate_uv(self, uv: np.ndarray, *, snap: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Faces (N,) and barycentrics (N, 3) of domain points (N, 2); see :func:`~neuralatlas.geometry.sampling.locate_uv`."""
        return self.uv_locator(uv, snap=snap)

    def to_input_coordinates(self, X: np.ndarray) -> np.ndarray:
        """Normalised → the user's original coordinates, (N, 3)."""
        return self.transform.invert(X)

    def from_input_coordinates(self, X: np.ndarray) -> np.ndarray:
        """The user's original coordinates → normalised, (N, 3)."""
        return self.transform.apply(X)

    def sample_domain(self, n: int, *, seed: int | None = None) -> _sampling.SurfaceSamples:
        """``n`` samples uniform on Ω, with f(uv), normals, faces, barycentrics (normalised coordinates)."""
        return _sampling.sample_domain(self.V, self.F, self.UV, n, seed=seed)

    def sample_surface(self, n: int, *, seed: int | None = None) -> _sampling.SurfaceSamples:
        """``n`` samples uniform on the surface by area, with their uv."""
        return _sampling.sample_surface(self.V, self.F, self.UV, n, seed=seed)

    def evaluate_uv(self, uv: np.ndarray) -> _sampling.SurfaceSamples:
        """f(uv) for domain points (N, 2); raises for points outside the parameterised domain."""
        faces, bary = _sampling.locate_uv(self.F, self.UV, uv)
        if (faces < 0).any():
            raise NeuralAtlasError(f"{int((faces < 0).sum())} points lie outside the parameterised domain")
        return _sampling.evaluate(self.V, self.F, self.UV, faces, bary)

    def uv_of_input_vertices(self, indices: np.ndarray) -> np.ndarray:
        """Domain coordinates of vertices of the *input file* (0-based indices), (N,) → (N, 2).

        A seam vertex has several copies in Ω; the first is returned (all
        copies are the same 3D point).
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        n_in = self.vmap.shape[0]
        bad = (idx < 0) | (idx >= n_in)
        if bad.any():
            raise NeuralAtlasError(f"vertex index {int(idx[bad][0])} out of range: the input mesh has {n_in} vertices")
        clean = self.vmap[idx]
        if (clean < 0).any():
            raise NeuralAtlasError(f"input vertex {int(idx[clean < 0][0])} was removed by cleaning "
                                   "(it is not on the kept surface)")
        first = np.full(int(self.J.max()) + 1, -1, dtype=np.int64)
        order = np.arange(self.J.shape[0])[::-1]
        first[self.J[order]] = order
        return self.UV[first[clean]]

    def uv_of_input_points(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Domain coordinates of 3D points given in the *user's original* coordinates.

        Points are snapped to the closest surface point. Returns
        ``(uv (N, 2), distance (N,))`` with the snapping distance in original units.
        """
        P = self.from_input_coordinates(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        uv, _, d = _sampling.uv_of_points(self.V, self.F, self.UV, P)
        return uv, d / self.transform.scale

    # ------------------------------------------------------------------ I/O
    def to_arrays(self) -> tuple[dict, dict, dict]:
        """``(arrays, descriptions, meta)`` as stored in a file (also embedded in map files)."""
        arrays = {k: getattr(self, k) for k in ("V", "F", "UV", "J", "vmap", "fmap", "boundary", "seam", "cut_edges")}
        if self.FUV is not None:
            arrays["FUV"] = self.FUV
        if self.texture_png is not None:
            arrays["texture_png"] = np.frombuffer(self.texture_png, dtype=np.uint8)
        meta = dict(self.meta)
        meta["domain"] = self.domain
        meta["transform"] = {
            "description": "x_normalised = scale * (x_input - center)",
            "center": self.transform.center.tolist(),
            "scale": float(self.transform.scale),
            "matrix": self.transform.matrix().tolist(),
        }
        return arrays, {k: _DESCRIPTIONS[k] for k in arrays}, meta

    def save(self, path: str | Path) -> Path:
        """Write the surface to one self-describing ``.npz`` file (atomically)."""
        arrays, descriptions, meta = self.to_arrays()
        return write_npz(path, kind=KIND, version=VERSION, arrays=arrays, descriptions=descriptions, meta=meta)

    @classmethod
    def load(cls, path: str | Path) -> "PreparedSurface":
        """Read a file written by :meth:`save`. Raises :class:`FormatError` if it is not one."""
        arrays, meta = read_npz(path, kind=KIND, max_version=VERSION)
        return cls.from_arrays(arrays, meta, source=str(path))

    @classmethod
    def from_arrays(cls, arrays: dict, meta: dict, *, source: str = "<arrays>") -> "PreparedSurface":
        """Inverse of :meth:`to_arrays`, validating the arrays."""
        path = source
        required = ("V", "F", "UV", "J", "vmap", "fmap", "boundary", "seam", "cut_edges")
        missing = [k for k in required if k not in arrays]
        if missing:
            raise FormatError(f"{path}: corrupted prepared surface (missing {', '.join(missing)})")
        try:
            tr = meta["transform"]
            transform = Similarity(center=np.asarray(tr["center"], dtype=np.float64), scale=float(tr["scale"]))
        except (KeyError, TypeError, ValueError):
            raise FormatError(f"{path}: corrupted prepared surface (bad transform)") from None
        V, F, UV = arrays["V"], arrays["F"], arrays["UV"]
        if (V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or UV.shape != (V.shape[0], 2)
                or F.size == 0 or F.min() < 0 or F.max() >= V.shape[0] or not np.isfinite(V).all()
                or not np.isfinite(UV).all()):
            raise FormatError(f"{path}: corrupted prepared surface (inconsistent mesh arrays)")
        tex = arrays.get("texture_png")
        meta = {k: v for k, v in meta.items() if k not in ("format", "kind", "version", "arrays", "transform")}
        return cls(V=V, F=F, UV=UV, J=arrays["J"], vmap=arrays["vmap"], fmap=arrays["fmap"],
                   boundary=arrays["boundary"], seam=arrays["seam"], cut_edges=arrays["cut_edges"],
                   transform=transform, domain=meta.pop("domain", "circle"), FUV=arrays.get("FUV"),
                   texture_png=None if tex is None else tex.tobytes(), meta=meta)

    def texture_image(self) -> Optional[np.ndarray]:
        """The embedded texture as an (H, W, C) uint8 array, or None."""
        if self.texture_png is None:
            return None
        from PIL import Image

        with Image.open(_io.BytesIO(self.texture_png)) as im:
            return np.asarray(im).copy()
