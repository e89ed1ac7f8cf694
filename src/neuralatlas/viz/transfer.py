"""Pictures of a texture transfer: the source wearing the target's texture (baked, and the old per-vertex lookup)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ["per_vertex_transfer_uv", "render_texture_transfer"]


def per_vertex_transfer_uv(pair) -> np.ndarray:
    """The old transfer, for comparison: the target's texture uv of every source cut-mesh vertex (#Vc, 2)."""
    faces, bary, _ = pair.target_uv_of_source_vertices()
    return np.einsum("nk,nkd->nd", bary, pair.tgt.surface.FUV[faces])


def render_texture_transfer(pair, baked, path: str | Path, *, per_vertex: bool = True,
                            size: tuple[int, int] = (1500, 560), title: Optional[str] = None) -> Path:
    """PNG, one camera direction for every panel: the source with the baked texture, (optionally) the source
    with the per-vertex lookup, and the target with its own texture.

    ``baked``: the :class:`~neuralatlas.export.TexturedMesh` of :func:`~neuralatlas.export.bake_texture_transfer`.
    """
    import pyvista as pv

    from .maps import _render_panels, save_titled_png

    ss, ts = pair.src.surface, pair.tgt.surface
    tex_t = ts.texture_image()
    panels = [(ss.from_input_coordinates(baked.V), baked.F, baked.UV, baked.texture, "baked (new)")]
    if per_vertex and tex_t is not None and ts.FUV is not None:
        panels.append((ss.V, ss.F, per_vertex_transfer_uv(pair), tex_t, "per-vertex lookup (old)"))
    if tex_t is not None and ts.FUV is not None:
        from ..export import split_corners

        V2, F2, UV2 = split_corners(ts.V, ts.F, np.clip(ts.FUV, 0, 1))
        panels.append((V2, F2, UV2, tex_t, "target"))

    def draw(pl, k):
        V, F, UV, img, label = panels[k]
        mesh = pv.PolyData(np.asarray(V, dtype=np.float64), np.c_[np.full(F.shape[0], 3), F].ravel())
        mesh.active_texture_coordinates = np.asarray(UV, dtype=np.float64)
        pl.add_mesh(mesh, texture=pv.numpy_to_texture(np.ascontiguousarray(img[..., :3])), smooth_shading=False)
        pl.add_text(label, font_size=11, position="upper_left", color="black")
        pl.view_vector((1.0, 0.35, -0.8), viewup=(0.0, 1.0, 0.0))  # one direction in every panel (y up, OBJ)

    w, h = size
    w = int(w * len(panels) / 3)
    img = _render_panels(len(panels), (w, h - 50), draw)
    return save_titled_png(img, title or "the source wearing the target's texture, carried through the map",
                           path, size=(w, h), image_height=0.92)
