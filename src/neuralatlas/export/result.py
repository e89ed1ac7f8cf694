"""Any neuralatlas result as mesh files with UVs: :func:`export_result`.

=====================  ==========================================================================
result                 what is written
=====================  ==========================================================================
PreparedSurface        the input mesh (its vertex order, plus seam copies) with the disk UVs (a textured
                       input's texture re-baked into them)
NeuralParameterization the same mesh with the new UVs (give ``surface=`` the map or prepared surface)
NeuralSurfaceMap       φ evaluated on a triangulation of its domain, UVs = the domain coordinates
SurfacePair            the source with the target's texture baked through the map (:mod:`.bake`)
SurfaceCollection      the common domain carried to every shape: one mesh per shape, shared UVs
SurfaceAtlas           the learned domain mapped to every shape: one mesh per shape, shared UVs
ImplicitSurface        the marching-cubes mesh with its chart UVs and texture
=====================  ==========================================================================

UVs are scaled uniformly into [0, 1]² (aspect kept). Multi-shape results write
``STEM_<shape name or index>.SUFFIX`` per shape.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import NeuralAtlasError
from .mesh import SUFFIXES, TexturedMesh, checker_texture, fit_unit_square, prepared_mesh, split_corners, write_textured_mesh

__all__ = ["export_result", "result_meshes"]


def _texture(texture, checker: bool):
    from .mesh import _image

    if texture is not None:
        try:
            return _image(texture)
        except (OSError, ValueError) as exc:
            raise NeuralAtlasError(f"{texture}: cannot read the texture image ({exc.__class__.__name__})") from None
    return checker_texture() if checker else None


def _disk_polygon(n: int = 256) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[np.cos(t), np.sin(t)]


def _clamp_disk(q: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(q, axis=1)
    return np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)


def _surface_of(obj):
    from ..maps.surface_map import NeuralSurfaceMap
    from ..prepared import PreparedSurface

    if isinstance(obj, PreparedSurface):
        return obj
    if isinstance(obj, NeuralSurfaceMap) and obj.surface is not None:
        return obj.surface
    raise NeuralAtlasError("a parameterisation holds only the new UVs: give the surface map or prepared surface "
                           "it was computed from")


def _input_texture_in(surface, UV: np.ndarray, *, size: int = 1024) -> Optional[np.ndarray]:
    """The input's own texture (read with its own UVs) re-baked into the layout UV (#Vc, 2) ⊂ [0, 1]², or None."""
    img = surface.texture_image()
    if img is None or surface.FUV is None:
        return None
    from .bake import bake_texture, sample_image

    FUV = np.asarray(surface.FUV, dtype=np.float64)
    return bake_texture(UV[surface.F], lambda f, b: sample_image(img, np.einsum("nk,nkd->nd", b, FUV[f]))[:, :3],
                        size=size)


def result_meshes(result, *, texture=None, checker: bool = False, resolution: Optional[int] = None,
                  surface=None) -> list[TexturedMesh]:
    """The :class:`TexturedMesh` (one per shape) that :func:`export_result` writes; see the module docstring."""
    from ..atlas.result import SurfaceAtlas
    from ..implicit.model import ImplicitSurface
    from ..maps.collection import SurfaceCollection
    from ..maps.export import export_mesh
    from ..maps.pair import SurfacePair
    from ..maps.parametrize import NeuralParameterization
    from ..maps.surface_map import NeuralSurfaceMap
    from ..prepared import PreparedSurface

    if resolution is not None and int(resolution) < 2:
        raise NeuralAtlasError(f"resolution must be at least 2, got {resolution}")
    img = None if isinstance(result, SurfacePair) else _texture(texture, checker)
    if isinstance(result, (PreparedSurface, NeuralParameterization)):
        surf = result if isinstance(result, PreparedSurface) else _surface_of(surface)
        new_uv = surf.UV if isinstance(result, PreparedSurface) else np.asarray(result.UV, dtype=np.float64)
        if new_uv.shape != surf.UV.shape:
            raise NeuralAtlasError(f"the parameterisation has {len(new_uv)} vertices, the surface "
                                   f"{len(surf.UV)}: not the surface it was computed from")
        V, F, UV = prepared_mesh(surf, new_uv)      # UV's rows are new_uv's (same bounding box)
        UV = fit_unit_square(UV)
        if img is None:   # a textured input keeps its look: its texture re-baked into the new layout
            img = _input_texture_in(surf, fit_unit_square(new_uv), size=resolution or 1024)
        return [TexturedMesh(V, F, UV, img)]
    if isinstance(result, NeuralSurfaceMap):
        if result.surface is None:
            raise NeuralAtlasError("the map has no embedded surface (no domain to triangulate)")
        V, F, UV = export_mesh(result, resolution=resolution or 256, space="input")
        return [TexturedMesh(V, F, fit_unit_square(UV), img)]
    if isinstance(result, SurfacePair):
        from .bake import bake_texture_transfer

        tex = None
        if texture is not None:
            tex = _texture(texture, False)
        elif checker:
            tex = checker_texture()
        return [bake_texture_transfer(result, texture=tex, size=resolution or 1024)]
    if isinstance(result, SurfaceCollection):
        from ..maps.export import domain_triangulation

        u, F = domain_triangulation(_disk_polygon(), resolution or 128)
        UV = fit_unit_square(u)
        out = []
        for j, name in enumerate(result.names()):
            q = _clamp_disk(result.from_common(j, u))
            out.append(TexturedMesh(result.maps[j].points(q, space="input"), F, UV, img, name=name))
        return out
    if isinstance(result, SurfaceAtlas):
        from ..atlas.mesh import atlas_meshes

        return [TexturedMesh(m.V, m.F, m.UV, img, name=m.name)
                for m in atlas_meshes(result, resolution=resolution or 128)]
    if isinstance(result, ImplicitSurface):
        V, F, FUV = result.mesh(resolution=resolution or 128)
        if F.shape[0] == 0:
            raise NeuralAtlasError("the implicit surface's zero level set is empty at this resolution")
        V2, F2, UV2 = split_corners(V, F, np.clip(FUV, 0, 1))
        return [TexturedMesh(V2, F2, UV2, img if img is not None else result.texture)]
    raise NeuralAtlasError(f"cannot export a {type(result).__name__}")


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("_") or "shape"


def export_result(result, path: str | Path, *, texture=None, checker: bool = False, resolution: Optional[int] = None,
                  surface=None, meshes: Optional[list[TexturedMesh]] = None) -> list[Path]:
    """Write a result as ``.obj`` (+ ``.mtl``/``.png`` with a texture), ``.glb`` or ``.ply``; returns every file.

    ``texture``: an image (path or (H, W, C) array) to attach (for a pair: read with the target's
    UVs); ``checker``: attach a checkerboard instead; ``resolution``: grid points across the domain
    (maps, collections, atlases, implicit surfaces) or texture side (pairs); ``surface``: the map or
    prepared surface of a parameterisation; ``meshes``: the :func:`result_meshes` of ``result`` when the
    caller already has them (the other options are then unused). Multi-shape results write
    ``STEM_<name>.SUFFIX`` each.
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise NeuralAtlasError(f"{path}: cannot export to {path.suffix or 'a file without suffix'!r}; "
                               f"use one of {', '.join(SUFFIXES)}")
    if meshes is None:
        meshes = result_meshes(result, texture=texture, checker=checker, resolution=resolution, surface=surface)
    if not hasattr(result, "n_shapes"):                      # one shape
        return write_textured_mesh(path, meshes[0])
    files, seen = [], set()
    for i, m in enumerate(meshes):
        tag = _slug(m.name) if m.name else str(i)
        if tag in seen:
            tag = f"{tag}_{i}"
        seen.add(tag)
        files += write_textured_mesh(path.with_name(f"{path.stem}_{tag}{path.suffix}"), m)
    return files
