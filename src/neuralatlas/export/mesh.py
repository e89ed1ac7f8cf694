"""Textured triangle meshes and their files: OBJ (+MTL+PNG), GLB and PLY through trimesh's exporters.

:class:`TexturedMesh` is what every export writes: ``V (#V, 3)``, ``F (#F, 3)``,
per-vertex ``UV (#V, 2)`` in [0, 1]² (v up, the OBJ convention) and an optional
texture image. Per-corner UVs (a texture atlas with seams) become per-vertex
UVs by :func:`split_corners`, which keeps the first #V vertices in their order
and appends one copy per extra (vertex, uv) pair, so a file's first vertices
are always the input's.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import NeuralAtlasError
from ..io.npzfile import atomic_path

__all__ = ["TexturedMesh", "SUFFIXES", "fit_unit_square", "split_corners", "checker_texture", "prepared_mesh",
           "write_textured_mesh"]

SUFFIXES = (".obj", ".glb", ".ply")


@dataclass
class TexturedMesh:
    """A mesh with per-vertex texture coordinates.

    ``V``: (#V, 3) positions; ``F``: (#F, 3) triangles; ``UV``: (#V, 2) in [0, 1]² or None;
    ``texture``: (H, W, C) uint8 image (row 0 is v = 1) or None; ``name``: the shape's name.
    """

    V: np.ndarray
    F: np.ndarray
    UV: Optional[np.ndarray] = None
    texture: Optional[np.ndarray] = None
    name: str = ""


def fit_unit_square(uv: np.ndarray, *, lo: Optional[np.ndarray] = None, extent: Optional[float] = None,
                    margin: float = 0.0) -> np.ndarray:
    """uv (N, 2) scaled uniformly into [0, 1]² (the aspect ratio kept, the shorter side centred).

    ``lo``/``extent`` give the frame (default: the bounding box of ``uv``); ``margin`` is left on every side.
    """
    uv = np.asarray(uv, dtype=np.float64)
    if lo is None:
        lo, hi = uv.min(0), uv.max(0)
    else:
        hi = np.asarray(lo) + (extent or 1.0)
    size = float(extent) if extent is not None else float((hi - lo).max())
    size = size if size > 0 else 1.0
    centre = 0.5 * (np.asarray(lo) + hi)
    s = (1.0 - 2 * margin) / size
    return np.clip(0.5 + (uv - centre) * s, 0.0, 1.0)


def split_corners(V: np.ndarray, F: np.ndarray, FUV: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-corner UVs (#F, 3, 2) → per-vertex UVs: ``(V2 (#V2, 3), F2 (#F, 3), UV2 (#V2, 2))``.

    ``V2[:#V] == V`` (in order; a vertex takes the uv of its first corner, 0 if unused), then one
    copy for every further distinct uv of a vertex (seam copies), in order of first use.
    """
    V, F = np.asarray(V), np.asarray(F, dtype=np.int64)
    C = np.asarray(FUV, dtype=np.float64).reshape(-1, 2)
    vid = F.reshape(-1)
    key = np.c_[vid, np.round(C * 2 ** 24)].astype(np.int64)
    uniq, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(first, kind="stable")                  # distinct (vertex, uv) pairs in order of first use
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    pair_vertex = uniq[order, 0]
    pair_uv = C[first[order]]
    is_first = np.zeros(order.size, dtype=bool)
    _, fi = np.unique(pair_vertex, return_index=True)
    is_first[fi] = True                                        # the first pair of each vertex keeps its index
    new_index = np.where(is_first, pair_vertex, 0)
    extra = np.flatnonzero(~is_first)
    new_index[extra] = V.shape[0] + np.arange(extra.size)
    UV2 = np.zeros((V.shape[0] + extra.size, 2))
    UV2[new_index] = pair_uv
    V2 = np.concatenate([V, V[pair_vertex[extra]]])
    F2 = new_index[rank[inv]].reshape(F.shape)
    return V2, F2, UV2


def checker_texture(size: int = 512, squares: int = 16) -> np.ndarray:
    """A two-colour checkerboard (size, size, 3) uint8 with a hue ramp, so position and orientation can be read."""
    t = (np.arange(size) + 0.5) / size
    U, Vv = np.meshgrid(t, t[::-1])                           # row 0 is v = 1
    chk = (np.floor(U * squares) + np.floor(Vv * squares)) % 2
    base = np.stack([0.3 + 0.7 * U, 0.3 + 0.5 * Vv, 0.9 - 0.5 * U], -1)
    img = base * (0.45 + 0.55 * chk[..., None])
    return (255 * np.clip(img, 0, 1)).astype(np.uint8)


def prepared_mesh(surface, UV: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A prepared surface in the *input file's* vertex order plus seam copies, with the cut mesh's UVs.

    ``surface``: a :class:`~neuralatlas.prepared.PreparedSurface`; ``UV``: (#Vc, 2) per cut-mesh vertex
    (default ``surface.UV``). Returns ``V (#V_input + #copies, 3)`` in the input's coordinates,
    ``F (#F, 3)`` (ordered by input face) and ``UV`` (same rows as V, not rescaled). Input vertex
    i is row i; vertices that cleaning removed are placed at the centroid with uv of the centroid and no face.
    """
    UV = surface.UV if UV is None else np.asarray(UV, dtype=np.float64)
    J, vmap, Fc = np.asarray(surface.J), np.asarray(surface.vmap), np.asarray(surface.F)
    n_in, n_clean = vmap.shape[0], int(max(J.max(), vmap.max())) + 1
    # the first cut copy of each cleaned vertex, and the first input vertex of each cleaned vertex
    first_copy = np.full(n_clean, -1, dtype=np.int64)
    rev = np.arange(J.size)[::-1]
    first_copy[J[rev]] = rev
    first_input = np.full(n_clean, -1, dtype=np.int64)
    ok = np.flatnonzero(vmap >= 0)
    first_input[vmap[ok][::-1]] = ok[::-1]
    # output row of each cut vertex: the input vertex for the first copy, else a new row
    row = np.empty(J.size, dtype=np.int64)
    canon = (first_copy[J] == np.arange(J.size)) & (first_input[J] >= 0)
    row[canon] = first_input[J[canon]]
    extra = np.flatnonzero(~canon)
    row[extra] = n_in + np.arange(extra.size)
    Xc = surface.to_input_coordinates(surface.V)
    V = np.empty((n_in + extra.size, 3))
    U = np.empty((n_in + extra.size, 2))
    V[:n_in], U[:n_in] = Xc.mean(0), UV.mean(0)
    has = vmap >= 0
    src = first_copy[vmap[has]]                                 # merged duplicates share their cleaned vertex
    V[:n_in][has], U[:n_in][has] = Xc[src], UV[src]
    V[row], U[row] = Xc, UV
    order = np.argsort(np.asarray(surface.fmap), kind="stable")
    return V, row[Fc][order], U


def _image(texture):
    from PIL import Image

    if isinstance(texture, (str, Path)):
        with Image.open(texture) as im:
            return np.asarray(im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") else "RGB")).copy()
    a = np.asarray(texture)
    if a.dtype != np.uint8:
        a = (255 * np.clip(a, 0, 1)).astype(np.uint8) if a.dtype.kind == "f" else a.astype(np.uint8)
    return a


def _trimesh(mesh: TexturedMesh, name: str):
    import trimesh
    from PIL import Image

    visual = None
    if mesh.UV is not None:
        material = None
        if mesh.texture is not None:
            img = np.ascontiguousarray(_image(mesh.texture))
            material = trimesh.visual.material.SimpleMaterial(
                image=Image.fromarray(img), diffuse=(255, 255, 255, 255), ambient=(255, 255, 255, 255),
                specular=(0, 0, 0, 255), name=name)
        visual = trimesh.visual.TextureVisuals(uv=np.asarray(mesh.UV, dtype=np.float64), material=material)
    return trimesh.Trimesh(np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64),
                           visual=visual, process=False, validate=False)


def write_textured_mesh(path: str | Path, mesh: TexturedMesh) -> list[Path]:
    """Write ``mesh`` as ``.obj`` (+ ``.mtl`` and ``.png`` of the same stem with a texture), ``.glb`` or ``.ply``.

    PLY keeps the UVs as vertex attributes ``s, t`` (and no texture); GLB embeds the texture.
    Every file is replaced only when complete. Returns the files written.
    """
    from trimesh.exchange import gltf, obj, ply

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise NeuralAtlasError(f"{path}: cannot export to {suffix or 'a file without suffix'!r}; "
                               f"use one of {', '.join(SUFFIXES)}")
    if mesh.UV is not None and (mesh.UV.shape != (len(mesh.V), 2) or not np.isfinite(mesh.UV).all()):
        raise ValueError("UV must be (#V, 2) and finite")
    stem = path.stem
    tm = _trimesh(mesh, stem)
    written = []
    if suffix == ".obj":
        has_tex = mesh.UV is not None and mesh.texture is not None
        text, files = obj.export_obj(tm, include_normals=False, include_color=False, include_texture=mesh.UV is not None,
                                     return_texture=True, mtl_name=f"{stem}.mtl" if has_tex else None, digits=10,
                                     header=f"neuralatlas export{': ' + mesh.name if mesh.name else ''}")
        if has_tex:
            for fname, data in files.items():
                target = path.with_name(f"{stem}.png" if fname.lower().endswith(".png") else fname)
                with atomic_path(target) as tmp:
                    tmp.write_bytes(data)
                written.append(target)
        else:
            text = "\n".join(l for l in text.splitlines() if not l.startswith(("mtllib", "usemtl"))) + "\n"
        with atomic_path(path) as tmp:
            tmp.write_text(text)
    elif suffix == ".glb":
        data = gltf.export_glb(tm.scene() if hasattr(tm, "scene") else tm)
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    else:
        data = ply.export_ply(tm, encoding="binary")
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    written.insert(0, path)
    return written
