"""Pictures and report sections of a surface collection (:mod:`neuralatlas.maps.collection`)."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Optional

import numpy as np

if TYPE_CHECKING:                                 # pragma: no cover
    from ..maps.collection import SurfaceCollection

__all__ = ["render_collection", "add_surface_collection_sections"]


def render_collection(col: SurfaceCollection, path: str | Path, *, squares: int = 12,
                      panel: tuple[int, int] = (420, 460)) -> Path:
    """PNG: every shape side by side wearing one checkerboard drawn on the common domain.

    Face f of shape i gets the checker colour of g_i⁻¹(its uv centroid), so the same
    square covers corresponding regions on all shapes; constraint keypoints are red dots.
    """
    import pyvista as pv

    from .maps import _checker_rgb, _render_panels, save_titled_png

    k = col.n_shapes
    panels = []
    for i, phi in enumerate(col.maps):
        s = phi.surface
        u = col.to_common(i, s.UV[s.F].mean(axis=1))
        kp = phi.points(col.P[i]) if len(col.P[i]) else None
        panels.append((s.V, s.F, _checker_rgb(u, squares), kp))

    def draw(pl, n):
        V, F, rgb, kp = panels[n]
        mesh = pv.PolyData(V, np.c_[np.full(F.shape[0], 3), F].ravel())
        mesh.cell_data["rgb"] = rgb
        pl.add_mesh(mesh, scalars="rgb", rgb=True, smooth_shading=False)
        if kp is not None:
            diag = float(np.linalg.norm(V.max(0) - V.min(0)))
            pl.add_mesh(pv.PolyData(kp).glyph(geom=pv.Sphere(radius=0.012 * diag), scale=False, orient=False),
                        color=(0.85, 0.1, 0.1))
        pl.view_isometric()

    w, h = panel[0] * k, panel[1]
    img = _render_panels(k, (w, h - 60), draw)
    m = col.meta.get("metrics", {})
    title = f"{k} shapes ({', '.join(col.names())}): one checkerboard on the common domain"
    if m.get("d_iso_median") is not None:
        title += (f"\nmean D_iso median {m['d_iso_median']:.2f}, flipped {100 * m.get('flipped_fraction', 0):.2f}%, "
                  f"cycle error max {m.get('cycle_error_rel_max') or 0:.1e}")
    return save_titled_png(img, title, path, size=(w, h), image_height=0.88)


def _table_rows(m: dict) -> dict:
    rows = {"ours (collection)": m}
    for name, b in (m.get("baselines") or {}).items():
        rows[{"pairwise": "independent pairwise maps", "proxy": "proxy (rotations)"}.get(name, name)] = b
    keys = [("d_iso_median", "D_iso median"), ("d_iso_mean", "D_iso mean"), ("flipped_fraction", "flipped %"),
            ("keypoint_error_rel", "keypoint error"), ("heldout_keypoint_error_rel", "held-out error"),
            ("seam_error_rel", "seam gap"), ("cycle_error_rel_max", "cycle error max"), ("cycle_error_rel_mean", "cycle error mean"),
            ("seconds", "seconds")]
    out = {}
    for name, r in rows.items():
        row = {}
        for key, label in keys:
            v = r.get(key)
            row[label] = None if v is None else (100 * v if key == "flipped_fraction" else v)
        out[name] = row
    return out


def add_surface_collection_sections(rep, col: SurfaceCollection, *, name: Optional[str] = None, **_) -> object:
    """Report section of a :class:`SurfaceCollection`: method, means next to the baselines, per-pair table, picture."""
    import tempfile

    m = col.meta.get("metrics", {})
    cfg = col.meta.get("config", {}).get("pair", {})
    names = col.names()
    rep.add_section(f"Cycle-consistent collection: {name or ', '.join(names)}",
                    f"{col.n_shapes} shapes mapped through one common domain (F_i→j = φ_j ∘ g_j ∘ g_i⁻¹ ∘ φ_i⁻¹), "
                    f"{cfg.get('energy', 'iso')} energy, {cfg.get('name', '?')} preset, {m.get('iterations', '?')} "
                    f"iterations in {m.get('seconds', '?')} s, {m.get('pairs_per_step', '?')} pairs per step. "
                    f"Cycle errors are measured by sending random points around every triangle i → j → l → i.")
    rep.add_table("Means over all ordered pairs", _table_rows(m),
                  note="keypoint errors relative to the target's bounding-box diagonal; flipped in %")
    rows = []
    for key, r in (m.get("pairs") or {}).items():
        i, j = map(int, key.split("->"))
        pw = ((m.get("baselines") or {}).get("pairwise") or {}).get("pairs", {}).get(key, {})
        rows.append({"pair": f"{names[i]} → {names[j]}", "D_iso median": r.get("d_iso_median"),
                     "flipped %": 100 * r.get("flipped_fraction", 0.0), "keypoint error": r.get("keypoint_error_rel"),
                     "held-out error": r.get("heldout_keypoint_error_rel"),
                     "pairwise D_iso median": pw.get("d_iso_median"),
                     "pairwise held-out error": pw.get("heldout_keypoint_error_rel")})
    if rows:
        rep.add_table("Per ordered pair", rows)
    with tempfile.TemporaryDirectory() as d:
        png = render_collection(col, Path(d) / "c.png")
        rep.add_image("One checkerboard carried through the collection", png.read_bytes(),
                      caption="each face coloured by the common-domain checkerboard at g_i⁻¹ of its uv")
    return rep
