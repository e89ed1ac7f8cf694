"""Report sections of a surface-to-surface map: quality against the proxy, pictures, the texture transfer."""
from __future__ import annotations

from typing import Optional

import numpy as np

from .report import Report
from .sections import (_checker_view, _face_areas, _histogram_figure, _history_figure, _name_of, _png_via_file,
                       _textured_view_arrays)

__all__ = ["add_surface_map_pair_sections"]


def _pl_map_distortion(Vs: np.ndarray, Vt: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Symmetric Dirichlet per triangle of the PL map sending Vs[i] → Vt[i] on the triangles F, (M,)."""
    from ..geometry.distortion import triangle_frames

    Es, Et = triangle_frames(Vs, F), triangle_frames(Vt, F)
    det = np.linalg.det(Es)
    ok = np.abs(det) > 1e-14
    J = np.full((len(F), 2, 2), np.nan)
    J[ok] = Et[ok] @ np.linalg.inv(Es[ok])
    s = np.linalg.svd(J[ok], compute_uv=False)
    out = np.full(len(F), np.nan)
    with np.errstate(divide="ignore"):
        out[ok] = (s ** 2).sum(1) + (1.0 / np.maximum(s, 1e-12) ** 2).sum(1)
    return out


_PAIR_SHOWN = {"d_iso_median", "d_iso_mean", "d_conf_median", "flipped_fraction", "keypoint_error_rel", "coverage",
               "seconds", "iterations", "eval_seconds"}


def _cut_sentence(pair) -> str:
    """How the two shapes were cut through their keypoints (the spread, and how it was chosen), or ''."""
    spreads = [((getattr(m, "surface", None) and m.surface.meta or {}).get("cut") or {}).get("spread")
               for m in (pair.src, pair.tgt)]
    if spreads[0] is None:
        return ""
    choice = (pair.meta or {}).get("cut_spread")
    if spreads[1] is not None and spreads[1] != spreads[0]:
        return (f" The source is cut through its keypoints with spread α = {spreads[0]:g}, the target with "
                f"α = {spreads[1]:g}.")
    text = f" Both shapes are cut through the keypoints with spread α = {spreads[0]:g}"
    if choice and choice.get("scores"):
        text += (" (--cut-spread auto: the disks' log-mean distortion was "
                 + ", ".join(f"{v:.2f} at α = {a}" for a, v in choice["scores"].items()) + ")")
    return text + "."


def _vertex_start_sentence(pair) -> str:
    """Where the vertex stage started when it had a choice (``refine_start`` auto), or ''."""
    vs = ((pair.meta or {}).get("metrics") or {}).get("vertex_start") or {}
    cands = vs.get("candidates") or {}
    if len(cands) < 2:
        return ""
    scores = ", ".join(f"{k} {v['objective']:.3g}" for k, v in cands.items())
    return (f" The vertex stage started from the {vs['map']} map, the one with the lower objective of the stage "
            f"at the start ({scores}).")


def add_surface_map_pair_sections(rep: Report, pair, *, name: Optional[str] = None, mesh: bool = True,
                                  baked=None) -> Report:
    """A keypoint-constrained map f: S → T (:class:`~neuralatlas.maps.pair.SurfacePair`).

    Table: ours next to the proxy map (H = R, the best rotation of the disks), held-out errors when
    measured; the checkerboard carried through the map with numbered keypoints; loss over time;
    the distortion histogram of the map measured on the source mesh; 3D views of the source wearing
    the target's texture (or checkerboard) and of the target with its keypoints.
    """
    import torch

    from ..maps.analytic import AnalyticSurface
    from .maps import render_pair

    meta = pair.meta or {}
    m = meta.get("metrics", {})
    cfg = meta.get("config", {})
    sname = _name_of(pair.src.meta or {}, "source")
    analytic = isinstance(pair.tgt, AnalyticSurface)
    tname = getattr(pair.tgt, "name", "target") if analytic else _name_of(pair.tgt.meta or {}, "target")
    name = name or f"{sname} → {tname}"
    kp = meta.get("keypoints", {})
    rep.add_section(f"Surface-to-surface map: {name}",
                    f"f = ψ ∘ H ∘ φ⁻¹ with H: Ω → Ω optimised for low {cfg.get('energy', 'iso')} distortion "
                    f"({cfg.get('name', '?')} preset, {m.get('iterations', '?')} iterations in {m.get('seconds', '?')} s) "
                    f"under {kp.get('constraints', 0)} constraints: {kp.get('landmarks', 0)} boundary landmarks (the copies of "
                    f"the keypoints the cut passes through) and {kp.get('constraints', 0) - kp.get('landmarks', 0)} "
                    "interior keypoints." + _cut_sentence(pair) + _vertex_start_sentence(pair))

    def row(r):
        out = {"D_iso median": r.get("d_iso_median"), "D_iso mean": r.get("d_iso_mean"),
               "D_conf median": r.get("d_conf_median"), "flipped %": None if r.get("flipped_fraction") is None
               else 100 * r["flipped_fraction"], "keypoint error": r.get("keypoint_error_rel"),
               "coverage": r.get("coverage")}
        if isinstance(r.get("fitted"), dict):
            out["D_iso mean through the fitted maps"] = r["fitted"].get("d_iso_mean")
        for k, v in r.items():  # the other scalar figures (held-out errors, outside/singular fractions, ...)
            if (k not in _PAIR_SHOWN and not isinstance(v, (dict, list, bool)) and isinstance(v, (int, float))):
                out[k.replace("_", " ")] = v
        return out

    rows = {"ours": row(m)}
    if "proxy" in m:
        rows["proxy (H = rotation)"] = row(m["proxy"])
    rep.add_table("map quality", rows, note="distortion of the delivered map (exact mesh Jacobians) over samples of the source "
                                            "surface, uniform by area (4 = isometry); flipped: samples "
                                            "where H folds; errors relative to the target's bounding-box diagonal; "
                                            "coverage: fraction of the target disk reached.")
    rep.add_image("checkerboard carried by the map, keypoints numbered", _png_via_file(render_pair, pair))
    hist = meta.get("history") or []
    if hist:
        keys = [(k, k) for k in hist[0] if k not in ("step", "seconds") and isinstance(hist[0][k], (int, float))]
        fig = _history_figure(hist, keys, "optimisation of H")
        if fig is not None:
            rep.add_figure("loss over time", fig)
    if analytic:
        return rep
    ss, ts = pair.src.surface, pair.tgt.surface
    faces, bary, q = pair.target_uv_of_source_vertices()
    Vt_of_s = np.einsum("nk,nkd->nd", bary, ts.V[ts.F[faces]])
    d = _pl_map_distortion(ss.V, Vt_of_s, ss.F)
    rep.add_figure("distortion histogram", _histogram_figure(
        {"f on the source mesh": d}, "symmetric Dirichlet per source triangle (log)",
        "distortion of the map (measured on the mesh)", log_x=True, weights={"f on the source mesh": _face_areas(ss.V, ss.F)},
        ref=4.0))
    if not mesh:
        return rep
    with torch.no_grad():
        kp_s = pair.src(torch.as_tensor(pair.P, dtype=torch.float32)).double().numpy() if len(pair.P) else None
        kp_t = pair.tgt(torch.as_tensor(pair.Q, dtype=torch.float32)).double().numpy() if len(pair.Q) else None
    tex = _textured_view_arrays(ts)
    if tex is not None:
        if baked is None:
            from ..export import bake_texture_transfer

            baked = bake_texture_transfer(pair, size=512)
        from .transfer import render_texture_transfer

        rep.add_image("texture transfer: baked vs the per-vertex lookup",
                      _png_via_file(render_texture_transfer, pair, baked),
                      caption="left: the target's texture baked into the source's UV layout; middle: the old "
                              "per-vertex lookup (streaks where a triangle's corners map into different texture "
                              "charts); right: the target")
        from .scene import side_by_side

        # source (baked) and target in one scene: one camera, so the two turn together
        V2, F2, rgb2, (sh_s, sh_t) = side_by_side([
            {"V": ss.from_input_coordinates(baked.V), "F": baked.F, "uv": baked.UV, "texture": baked.texture},
            {"V": tex[0], "F": tex[1], "uv": tex[2], "texture": tex[3]}])
        marks = [k + sh for k, sh in ((kp_s, sh_s), (kp_t, sh_t)) if k is not None]
        rep.add_mesh(f"3D view: {sname} wearing {tname}'s texture (baked, left) beside {tname} (right)", V2, F2,
                     rgb=rgb2, points=np.concatenate(marks) if marks else None,
                     caption="one scene, so one camera for both: the target's texture baked through the map into "
                             "the source's UV layout (every texel reads the target face it maps to with that face's "
                             "own UVs), and the target with its own texture; red: keypoints")
        uv_s = np.einsum("nk,nkd->nd", bary, ts.FUV[faces])  # the target's texture coordinates, per source vertex
        rep.add_mesh(f"3D view: {sname} wearing {tname}'s texture (per-vertex lookup)", ss.V, ss.F, uv=uv_s,
                     texture=tex[3], points=kp_s,
                     caption="the old transfer for comparison: the target's uv looked up per source vertex and "
                             "interpolated, which streaks wherever a triangle's corners land in different charts")
    else:
        disk = (np.array([-1.0, -1.0]), 2.0)
        _checker_view(rep, f"3D view: {sname} wearing the target's checkerboard", ss.V, ss.F, q, frame=disk,
                      points=kp_s, caption="the checkerboard of the target's disk pulled back through the map; red: keypoints")
        _checker_view(rep, f"3D view: {tname} (target)", ts.V, ts.F, ts.UV, frame=disk, points=kp_t)
    return rep
