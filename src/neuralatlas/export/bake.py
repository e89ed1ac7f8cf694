"""Texture transfer by baking: the target's texture carried through a map into the source's UV layout.

For every texel covered by a source UV triangle (face f, barycentrics b), the
source surface point goes through the map to a target face and barycentrics, and
the target's texture is read there with *that face's own* per-corner UVs, so a
chart seam of the target's texture atlas can never smear across a source
triangle (the per-vertex lookup of the target's uv did: a triangle whose corners
land in different charts interpolated across the whole sheet). Texels outside
every source triangle take the colour of the nearest covered texel within
``padding`` texels (against bleeding under bilinear and mip-mapped lookups).

The source layout is, in order of preference (``layout="auto"``): the source
mesh's own UVs (``"own"``), an ``xatlas`` atlas of the source (``"xatlas"``, when
the package is installed), the prepared disk parameterisation (``"disk"``).
"""
from __future__ import annotations

import logging
from typing import Callable, Optional

import numpy as np

from ..errors import NeuralAtlasError
from .mesh import TexturedMesh, checker_texture, fit_unit_square, split_corners

__all__ = ["LAYOUTS", "rasterize_uv", "sample_image", "bake_texture", "source_layout", "pair_lookup",
           "input_faces", "bake_texture_transfer"]

logger = logging.getLogger(__name__)

LAYOUTS = ("auto", "own", "xatlas", "disk")


def rasterize_uv(FUV: np.ndarray, size: int, *, chunk: int = 4_000_000) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Texels (centres) covered by the UV triangles FUV (#F, 3, 2) ⊂ [0, 1]² of a (size, size) image.

    Returns ``rows (M,), cols (M,), faces (M,), bary (M, 3)``; row 0 is v = 1. A texel centre on a
    shared edge belongs to every triangle through it (the last one wins when written). Vectorised over
    the faces' bounding boxes, ``chunk`` candidate texels at a time.
    """
    pix = np.asarray(FUV, dtype=np.float64) * size - 0.5    # texel centres at integer coordinates
    lo = np.clip(np.floor(pix.min(axis=1)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(pix.max(axis=1)).astype(np.int64), 0, size - 1)
    e1, e2 = pix[:, 1] - pix[:, 0], pix[:, 2] - pix[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-14
    w, h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    n = np.where(ok, w * h, 0)
    out = ([], [], [], [])
    start = 0
    while start < n.size:                                     # faces in groups of at most ~chunk candidates
        csum = np.cumsum(n[start:])
        stop = start + max(1, int(np.searchsorted(csum, chunk, side="right")))
        f = np.repeat(np.arange(start, stop), n[start:stop])
        k = np.arange(f.size) - np.repeat(np.cumsum(n[start:stop]) - n[start:stop], n[start:stop])
        x = lo[f, 0] + k % w[f]
        y = lo[f, 1] + k // w[f]
        dx, dy = x - pix[f, 0, 0], y - pix[f, 0, 1]
        l1 = (dx * e2[f, 1] - dy * e2[f, 0]) / det[f]
        l2 = (e1[f, 0] * dy - e1[f, 1] * dx) / det[f]
        l0 = 1 - l1 - l2
        keep = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        out[0].append(size - 1 - y[keep]); out[1].append(x[keep]); out[2].append(f[keep])
        out[3].append(np.stack([l0[keep], l1[keep], l2[keep]], 1))
        start = stop
    if not out[0]:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    return tuple(np.concatenate(a) for a in out)


def sample_image(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear colours (N, C) in [0, 1] of the image (H, W, C) uint8 at uv (N, 2) ∈ [0, 1]² (v up)."""
    img = np.asarray(img)
    if img.ndim == 2:
        img = img[..., None]
    H, W = img.shape[:2]
    x = np.clip(uv[:, 0] * W - 0.5, 0, W - 1)
    y = np.clip((1.0 - uv[:, 1]) * H - 0.5, 0, H - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    tx, ty = (x - x0)[:, None], (y - y0)[:, None]
    f = img.astype(np.float64) / 255.0
    top = f[y0, x0] * (1 - tx) + f[y0, x1] * tx
    bot = f[y1, x0] * (1 - tx) + f[y1, x1] * tx
    return top * (1 - ty) + bot * ty


def bake_texture(FUV: np.ndarray, colour_at: Callable[[np.ndarray, np.ndarray], np.ndarray], *, size: int = 1024,
                 padding: int = 4, background: float = 0.5, batch: int = 262_144) -> np.ndarray:
    """A (size, size, C) uint8 texture for the UV layout FUV (#F, 3, 2) ⊂ [0, 1]².

    ``colour_at(faces (N,), bary (N, 3)) -> (N, C)`` in [0, 1]: the colour at a source surface point
    (face of FUV, barycentrics). Uncovered texels within ``padding`` texels of a covered one take
    its colour; the rest are ``background``.
    """
    from scipy import ndimage

    r, c, f, b = rasterize_uv(FUV, size)
    if r.size == 0:
        raise NeuralAtlasError("the UV layout covers no texel; is it inside [0, 1]²?")
    cols = np.concatenate([np.asarray(colour_at(f[i:i + batch], b[i:i + batch]), dtype=np.float64)
                           for i in range(0, r.size, batch)])
    img = np.full((size, size, cols.shape[1]), float(background))
    covered = np.zeros((size, size), dtype=bool)
    img[r, c] = cols
    covered[r, c] = True
    if padding > 0 and not covered.all():
        d, (ii, jj) = ndimage.distance_transform_edt(~covered, return_indices=True)
        near = (d > 0) & (d <= padding)
        img[near] = img[ii[near], jj[near]]
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def source_layout(surface, *, layout: str = "auto") -> tuple[np.ndarray, str]:
    """Per-corner UVs (#F, 3, 2) ⊂ [0, 1]² of the prepared (cut) mesh's faces, and the layout used.

    ``surface``: a :class:`~neuralatlas.prepared.PreparedSurface`; ``layout``: one of :data:`LAYOUTS`.
    """
    if layout not in LAYOUTS:
        raise NeuralAtlasError(f"unknown UV layout {layout!r}; use one of {', '.join(LAYOUTS)}")
    if layout in ("auto", "own") and surface.FUV is not None:
        FUV = np.asarray(surface.FUV, dtype=np.float64)
        if FUV.min() >= -1e-6 and FUV.max() <= 1 + 1e-6:
            return np.clip(FUV, 0, 1), "own"
        # UVs a little outside the unit square (a wrapping texture): the same layout, scaled into it
        return fit_unit_square(FUV.reshape(-1, 2)).reshape(FUV.shape), "own"
    elif layout == "own":
        raise NeuralAtlasError("the source mesh has no UVs of its own; use layout 'auto', 'xatlas' or 'disk'")
    if layout in ("auto", "xatlas"):
        try:
            import xatlas  # noqa: F401
        except ImportError:
            if layout == "xatlas":
                raise NeuralAtlasError("the optional package 'xatlas' is not installed (pip install xatlas)") from None
        else:
            from ..implicit.uv import generate_atlas

            try:
                return np.clip(generate_atlas(surface.V, surface.F), 0, 1), "xatlas"
            except Exception as exc:  # xatlas changed the faces: fall back to the disk
                if layout == "xatlas":
                    raise NeuralAtlasError(f"xatlas failed on the source ({exc})") from None
                logger.warning("xatlas failed on the source (%s); baking into the prepared disk", exc)
    return fit_unit_square(surface.UV, margin=0.01)[surface.F], "disk"


def input_faces(surface) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The prepared mesh on the input's vertices: ``V (#V_input, 3)`` input coordinates, ``F (#F, 3)`` input
    vertex ids ordered by input face, and ``order (#F,)`` the cut-mesh face of each row of F."""
    from .mesh import prepared_mesh

    V, _, _ = prepared_mesh(surface)
    n_in = np.asarray(surface.vmap).shape[0]
    J, vmap = np.asarray(surface.J), np.asarray(surface.vmap)
    first_input = np.full(int(max(J.max(), vmap.max())) + 1, -1, dtype=np.int64)
    ok = np.flatnonzero(vmap >= 0)
    first_input[vmap[ok][::-1]] = ok[::-1]
    order = np.argsort(np.asarray(surface.fmap), kind="stable")
    return V[:n_in], first_input[J[np.asarray(surface.F)]][order], order


def pair_lookup(pair, texture: Optional[np.ndarray] = None, *, checker: int = 16):
    """``colour_at(faces, bary)`` over the source's prepared faces for a :class:`~neuralatlas.maps.pair.SurfacePair`.

    The point goes through H to the target's disk, is located on the target's prepared mesh (face,
    barycentrics) and read in ``texture`` (default: the target's own) at that face's per-corner UVs;
    a target without UVs and texture shows a checkerboard over its disk.
    """
    from ..maps.analytic import AnalyticSurface

    if isinstance(pair.tgt, AnalyticSurface):
        raise NeuralAtlasError("texture transfer needs a mesh target")
    from .mesh import _image

    ss, ts = pair.src.surface, pair.tgt.surface
    img = _image(texture) if texture is not None else ts.texture_image()
    FUVt = ts.FUV if ts.FUV is not None and img is not None else None
    if FUVt is None:
        FUVt = (0.5 * (ts.UV + 1.0))[ts.F]
        img = checker_texture(512, checker) if img is None else img

    def colour_at(faces, bary):
        uv = np.einsum("nk,nkd->nd", bary, ss.UV[ss.F[faces]])
        q = pair.transfer_uv(uv)
        r = np.linalg.norm(q, axis=1)
        q = np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)
        tf, tb = ts.locate_uv(q, snap=True)
        return sample_image(img, np.einsum("nk,nkd->nd", tb, FUVt[tf]))[:, :3]

    return colour_at


def bake_texture_transfer(pair, *, texture: Optional[np.ndarray] = None, layout: str = "auto", size: int = 1024,
                          padding: int = 4, checker: int = 16) -> TexturedMesh:
    """The source mesh (input coordinates and vertex order, plus seam copies) with the target's texture baked in.

    ``pair``: a :class:`~neuralatlas.maps.pair.SurfacePair` (or a collection's ``pair(i, j)``);
    ``texture``: (H, W, C) uint8 or an image file, read with the target's UVs instead of its own image; ``layout``: the
    source UV layout (:data:`LAYOUTS`); ``size``: texture side in texels; ``padding``: dilation in texels;
    ``checker``: squares of the checkerboard shown for a target without UVs and texture.
    Returns a :class:`TexturedMesh` (``name`` records the layout); write it with
    :func:`~neuralatlas.export.write_textured_mesh`.
    """
    ss = pair.src.surface
    FUV, used = source_layout(ss, layout=layout)
    img = bake_texture(FUV, pair_lookup(pair, texture, checker=checker), size=size, padding=padding)
    V, F, order = input_faces(ss)
    V2, F2, UV2 = split_corners(V, F, FUV[order])
    return TexturedMesh(V2, F2, UV2, img, name=f"texture baked through the map ({used} layout)")
