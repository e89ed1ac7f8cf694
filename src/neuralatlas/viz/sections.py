"""Report sections for each result kind: metrics tables with baselines, renders, plots and 3D views.

``add_<kind>_sections(rep, result, **kw)`` appends one section to a
:class:`~neuralatlas.viz.report.Report`; :func:`add_result_sections` picks
the function from the result's ``kind`` (new kinds register in
:data:`SECTION_WRITERS`). Every function works on the object in memory, so
the CLI's ``--report`` and ``neuralatlas report FILE`` show the same page.
"""
from __future__ import annotations

import importlib
import logging
import tempfile
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .report import Report, ReportError

__all__ = [
    "SECTION_WRITERS",
    "add_result_sections",
    "add_prepared_surface_sections",
    "add_neural_surface_map_sections",
    "add_neural_parameterization_sections",
    "add_surface_map_pair_sections",
    "result_kind",
]

logger = logging.getLogger(__name__)

#: kind → "module:function" of its section writer (imported lazily). Other result kinds add a line.
SECTION_WRITERS: dict[str, str] = {
    "prepared_surface": "neuralatlas.viz.sections:add_prepared_surface_sections",
    "neural_surface_map": "neuralatlas.viz.sections:add_neural_surface_map_sections",
    "neural_parameterization": "neuralatlas.viz.sections:add_neural_parameterization_sections",
    "surface_map_pair": "neuralatlas.viz.pair_sections:add_surface_map_pair_sections",
    "surface_collection": "neuralatlas.viz.collection_sections:add_surface_collection_sections",
    "implicit_surface": "neuralatlas.implicit.report:add_implicit_surface_sections",
    "surface_atlas": "neuralatlas.atlas.report:add_surface_atlas_sections",
}

_KIND_OF_CLASS = {
    "PreparedSurface": "prepared_surface",
    "NeuralSurfaceMap": "neural_surface_map",
    "NeuralParameterization": "neural_parameterization",
    "SurfacePair": "surface_map_pair",
}


def result_kind(result: Any) -> str:
    """The file kind of a result object (its ``KIND``/``meta['kind']``, or known by class)."""
    kind = getattr(result, "KIND", None) or (getattr(result, "meta", None) or {}).get("kind")
    return kind or _KIND_OF_CLASS.get(type(result).__name__, type(result).__name__)


def add_result_sections(rep: Report, result: Any, **kw) -> Report:
    """Append the sections of any known result; :class:`ReportError` for an unknown kind."""
    kind = result_kind(result)
    spec = SECTION_WRITERS.get(kind)
    if spec is None:
        raise ReportError(f"no report sections for results of kind {kind!r} "
                          f"(known: {', '.join(sorted(SECTION_WRITERS))})")
    module, func = spec.split(":")
    getattr(importlib.import_module(module), func)(rep, result, **kw)
    return rep


# ----------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------
def _png_via_file(render, *args, **kwargs) -> bytes:
    """Call a renderer that writes a PNG to a path and return the bytes."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.png"
        render(*args, p, **kwargs)
        return p.read_bytes()


def _figure(w: float = 6.4, h: float = 3.4):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _history_figure(history: list, keys: list[tuple[str, str]], title: str, *, log: bool = True):
    """Lines of ``history`` entries (dicts with "seconds") over time, one per (key, label)."""
    fig = _figure()
    ax = fig.add_subplot(111)
    t = np.array([h.get("seconds", np.nan) for h in history], dtype=float)
    x, xlabel = (t, "seconds") if np.all(np.isfinite(t)) else (np.array([h["step"] for h in history]), "step")
    drawn = 0
    for key, label in keys:
        y = np.array([h.get(key, np.nan) for h in history], dtype=float)
        ok = np.isfinite(y) & ((y > 0) if log else True)
        if ok.sum() >= 2:
            ax.plot(x[ok], y[ok], marker="o", ms=2.5, lw=1.4, label=label)
            drawn += 1
    if not drawn:
        return None
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    fig.tight_layout()
    return fig


def _histogram_figure(series: dict[str, np.ndarray], xlabel: str, title: str, *, log_x: bool = False,
                      weights: Optional[dict[str, np.ndarray]] = None, ref: Optional[float] = None):
    fig = _figure()
    ax = fig.add_subplot(111)
    finite = [v[np.isfinite(v)] for v in series.values()]
    allv = np.concatenate([v for v in finite if v.size]) if any(v.size for v in finite) else np.zeros(1)
    if log_x:
        allv = allv[allv > 0]
        lo, hi = (np.quantile(allv, 0.002), np.quantile(allv, 0.995)) if allv.size else (1e-6, 1.0)
        bins = np.geomspace(max(lo, 1e-12), max(hi, lo * 10, 1e-11), 60)
        ax.set_xscale("log")
    else:
        lo, hi = (np.quantile(allv, 0.0), np.quantile(allv, 0.995)) if allv.size else (0.0, 1.0)
        bins = np.linspace(lo, hi if hi > lo else lo + 1, 60)
    for (name, v), vf in zip(series.items(), finite):
        w = None if weights is None else np.asarray(weights[name])[np.isfinite(v)]
        ax.hist(np.clip(vf, bins[0], bins[-1]), bins=bins, weights=w, histtype="step", lw=1.6, label=name,
                density=True)
    if ref is not None:
        ax.axvline(ref, color="k", ls=":", lw=1, label=f"ideal ({ref:g})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("density (area weighted)" if weights is not None else "density")
    ax.set_title(title, fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    fig.tight_layout()
    return fig


def _checker_view(rep: Report, heading: str, V, F, UV, *, frame: Optional[tuple] = None, squares: int = 16,
                  **kw) -> None:
    """An interactive view of (V, F) carrying the previews' checkerboard through UV (N, 2).

    ``frame``: (lower-left corner, side) of the uv square the checkerboard covers (default: UV's bounding square).
    """
    import matplotlib as mpl

    from .checker import checker_image, texture_frame

    lo, side = frame if frame is not None else texture_frame(UV)
    rep.add_mesh(heading, V, F, uv=(np.asarray(UV) - lo) / side, texture=checker_image(squares, mpl.colormaps["viridis"]),
                 **kw)


def _textured_view_arrays(surface) -> Optional[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(V, F, uv, image) of a prepared surface with its own texture: corners unshared so per-corner UVs work."""
    if surface.FUV is None or surface.texture_png is None:
        return None
    img = surface.texture_image()
    if img is None:
        return None
    V = surface.V[surface.F].reshape(-1, 3)
    F = np.arange(len(V)).reshape(-1, 3)
    uv = np.asarray(surface.FUV, dtype=np.float64).reshape(-1, 2)
    return V, F, uv, np.asarray(img)


def _name_of(meta: dict, default: str) -> str:
    for k in ("input", "surface_input"):
        for src in (meta.get("provenance") or {}, meta):
            v = src.get(k) if isinstance(src, dict) else None
            if v:
                return Path(str(v)).name
    return default


def _face_sym_dirichlet(V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    from ..geometry.distortion import symmetric_dirichlet

    return symmetric_dirichlet(V, F, UV)


def _face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


# ----------------------------------------------------------------------------
# prepared surface
# ----------------------------------------------------------------------------
def add_prepared_surface_sections(rep: Report, surf, *, name: Optional[str] = None, mesh: bool = True) -> Report:
    """Topology, cut and disk-parameterisation quality of a :class:`~neuralatlas.prepared.PreparedSurface`.

    Table of the summary, the cleaning log, the three-panel preview (checkerboard through the UVs,
    seam in red, UV layout), a per-triangle distortion histogram and a 3D view (textured when the
    input had a texture, else the checkerboard, with the seam).
    """
    from .preview import render_parameterization_preview

    meta = surf.meta or {}
    s = meta.get("summary", {})
    name = name or _name_of(meta, "surface")
    rep.add_section(f"Prepared surface: {name}",
                    f"Cleaned, cut to a disk ({(meta.get('cut') or {}).get('method', 'cut')}), "
                    f"normalised to area π and mapped bijectively onto the {surf.domain} domain.")
    rep.add_table("mesh and topology", {
        "input": {"vertices": s.get("input_vertices"), "faces": s.get("input_faces"),
                  "genus": s.get("genus"), "boundary loops": s.get("boundary_loops_before"),
                  "χ": s.get("euler_characteristic_before")},
        "cut": {"vertices": s.get("vertices"), "faces": s.get("faces"), "genus": s.get("genus"),
                "boundary loops": s.get("boundary_loops_after"), "χ": s.get("euler_characteristic_after")},
    })
    rows = {f"prepared ({surf.domain}, SLIM {(meta.get('parameterization') or {}).get('slim_iterations', '')} it.)": {
        "sym. Dirichlet median": s.get("uv_sym_dirichlet_median"), "mean": s.get("uv_sym_dirichlet_mean"),
        "max": s.get("uv_sym_dirichlet_max"), "conformal median": s.get("uv_conformal_median"),
        "flipped triangles": s.get("uv_flipped_triangles"), "bijective": s.get("bijective"),
        "seconds": s.get("seconds")}}
    rep.add_table("parameterisation quality", rows,
                  note="symmetric Dirichlet σ₁²+σ₂²+σ₁⁻²+σ₂⁻² per triangle (4 at an isometry); conformal σ₁/σ₂+σ₂/σ₁ (2 if conformal).")
    cleaning = [c.get("message", str(c)) for c in meta.get("cleaning", [])]
    notes = list(meta.get("read_notes", [])) + cleaning
    if notes:
        rep.add_text("cleaning and reading", "\n".join(f"- {n}" for n in notes))
    title = f"{name}: genus {s.get('genus')}, {s.get('uv_flipped_triangles')} flips"
    rep.add_image("checkerboard through the UVs, seam and UV layout",
                  _png_via_file(render_parameterization_preview, surf.V, surf.F, surf.UV, seam_edges=surf.seam,
                                boundary=surf.domain, title=title),
                  caption="left: 3D views with the cut seam in red; right: the disk layout with the same checkerboard")
    d = _face_sym_dirichlet(surf.V, surf.F, surf.UV)
    fig = _histogram_figure({"prepared UV": d}, "symmetric Dirichlet per triangle (log)",
                            "distortion of the disk map", log_x=True, weights={"prepared UV": _face_areas(surf.V, surf.F)},
                            ref=4.0)
    rep.add_figure("distortion histogram", fig)
    if mesh:
        tex = _textured_view_arrays(surf)
        if tex is not None:
            V, F, uv, img = tex
            rep.add_mesh("3D view (the input's texture)", V, F, uv=uv, texture=img,
                         caption=f"{name} with its own texture")
        _checker_view(rep, "3D view (checkerboard through the disk map, seam in red)", surf.V, surf.F, surf.UV,
                      lines=surf.seam)
    return rep


# ----------------------------------------------------------------------------
# neural surface map
# ----------------------------------------------------------------------------
def _vertex_errors(phi) -> np.ndarray:
    """|φ(uv_i) − v_i| / diagonal at the prepared mesh's vertices, (N,)."""
    import torch

    surf = phi.surface
    p0 = next(phi.parameters())
    with torch.no_grad():
        x = phi(torch.as_tensor(surf.UV, dtype=p0.dtype, device=p0.device)).double().cpu().numpy()
    diag = float(np.linalg.norm(surf.V.max(0) - surf.V.min(0)))
    return np.linalg.norm(x - surf.V, axis=1) / diag


def add_neural_surface_map_sections(rep: Report, phi, *, name: Optional[str] = None,
                                    baselines: Optional[dict] = None, mesh: bool = True) -> Report:
    """Accuracy of a fitted :class:`~neuralatlas.maps.surface_map.NeuralSurfaceMap`.

    Table: ours next to the mesh it overfits (the PL map f, its size) and any ``baselines``
    (``{"paper preset": other_map}``); the error heat map; loss over time; the error histogram;
    a 3D view of φ's exported mesh coloured by the error (log scale).
    """
    from .maps import render_error_map

    meta = phi.meta or {}
    fit = meta.get("fit", {})
    m = meta.get("metrics")
    if not m:
        from ..maps import evaluate_map

        m = evaluate_map(phi)
    surf = phi.surface
    name = name or _name_of(meta, "surface")
    cfg = fit.get("config", {})
    rep.add_section(f"Neural surface map: {name}",
                    f"φ: Ω → R³ overfit to the prepared surface ({cfg.get('name', '?')} preset, "
                    f"{fit.get('iterations', '?')} iterations in {fit.get('seconds', '?')} s, "
                    f"stopped by {fit.get('stop_reason', '?')}).")

    def row(mm, it=None, secs=None):
        return {"mean error": mm.get("mean_error_rel"), "p95 error": mm.get("p95_error_rel"),
                "max error": mm.get("max_error_rel"), "normals mean °": mm.get("normal_error_deg_mean"),
                "normals p95 °": mm.get("normal_error_deg_p95"), "chamfer": mm.get("chamfer_rel"),
                "parameters": mm.get("parameters"), "bytes": mm.get("bytes"), "iterations": it, "seconds": secs}

    rows = {f"ours ({cfg.get('name', 'fit')})": row(m, fit.get("iterations"), fit.get("seconds"))}
    for label, other in (baselines or {}).items():
        om = other.meta.get("metrics") or {}
        of = other.meta.get("fit", {})
        rows[label] = row(om, of.get("iterations"), of.get("seconds"))
    if surf is not None:
        rows["the mesh (PL f, float32 + int32)"] = {"mean error": 0.0, "p95 error": 0.0, "max error": 0.0,
                                                   "bytes": int(surf.V.size * 4 + surf.F.size * 4)}
    rep.add_table("accuracy", rows, note="errors relative to the bounding-box diagonal; normals in degrees; "
                                         "chamfer between φ's export and the mesh.")
    if surf is None:
        return rep
    rep.add_image("error heat map", _png_via_file(render_error_map, phi),
                  caption="φ's exported mesh coloured by |φ(p) − f(p)| / diagonal (log scale)")
    hist = fit.get("history") or []
    if hist:
        fig = _history_figure(hist, [("loss", "loss"), ("position", "position term"), ("normal", "normal term")],
                              "training loss")
        if fig is not None:
            rep.add_figure("loss over time", fig)
    err = _vertex_errors(phi)
    rep.add_figure("error histogram", _histogram_figure({"vertices of the mesh": err}, "|φ(uv) − v| / diagonal",
                                                        "error at the mesh vertices", log_x=True))
    if mesh:
        from .maps import exported_mesh_errors

        V, F, e = exported_mesh_errors(phi, resolution=128)
        rep.add_mesh("3D view: φ's surface coloured by its error", V, F, scalars=e, log=True, cmap="inferno",
                     scalar_label="error / diagonal", caption="φ exported at resolution 128")
    return rep


# ----------------------------------------------------------------------------
# neural parameterisation
# ----------------------------------------------------------------------------
def add_neural_parameterization_sections(rep: Report, par, *, phi=None, surface=None, name: Optional[str] = None,
                                         mesh: bool = True) -> Report:
    """Distortion of a :class:`~neuralatlas.maps.parametrize.NeuralParameterization` against SLIM.

    Table: ours, SLIM (free boundary) and the input disk map (SLIM, fixed circle); distortion over
    time. With the surface (``phi`` or ``surface``; the parameterisation file does not hold it):
    the checkerboard preview and UV layout, the per-triangle distortion histogram of ours against
    the input, and a 3D view coloured by our distortion.
    """
    meta = par.meta or {}
    m = meta.get("metrics", {})
    cfg = meta.get("config", {})
    surf = surface if surface is not None else getattr(phi, "surface", None)
    if name is None:
        name = _name_of(meta.get("map_provenance") or {}, "")
        name = name or (_name_of(surf.meta or {}, "surface") if surf is not None else "surface")
    rep.add_section(f"Neural parameterisation: {name}",
                    f"h: Ω → R² minimising the true {cfg.get('energy', 'iso')} distortion of f(φ(p)) = h(p) "
                    f"({cfg.get('boundary', 'free')} boundary), compared with SLIM on the mesh.")

    def row(r):
        return {"D_iso median": r.get("d_iso_median"), "D_iso mean": r.get("d_iso_mean"),
                "D_conf median": r.get("d_conf_median"), "flipped triangles": r.get("flipped_triangles"),
                "iterations": r.get("iterations"), "seconds": r.get("seconds")}

    rows = {"ours (neural h)": row(m)}
    if "slim_free" in m:
        rows["SLIM, free boundary"] = row(m["slim_free"])
    if "input" in m:
        rows["input (SLIM, circle)"] = row(m["input"])
    rep.add_table("distortion on the mesh", rows,
                  note="symmetric Dirichlet (4 at an isometry) and σ₁/σ₂ of each triangle's map, lower is better.")
    hist = meta.get("history") or []
    if hist:
        fig = _history_figure(hist, [("distortion", "distortion"), ("loss", "loss (with fold barrier)")],
                              "optimisation of h")
        if fig is not None:
            rep.add_figure("distortion over time", fig)
    if surf is None:
        rep.add_text(None, "The parameterisation file does not hold the surface: give its map file too "
                           "(`neuralatlas report MAP.npz PARAM.npz -o DIR`) for the layout and the 3D view.")
        return rep
    if len(par.UV) != len(surf.V):
        raise ReportError(f"the parameterisation has {len(par.UV)} uvs but the surface {len(surf.V)} vertices")
    from .preview import render_parameterization_preview

    rep.add_image("checkerboard through h and the UV layout",
                  _png_via_file(render_parameterization_preview, surf.V, surf.F, par.UV, seam_edges=surf.seam,
                                boundary="free", title=f"{name}: neural parameterisation h"))
    ours = _face_sym_dirichlet(surf.V, surf.F, par.UV)
    base = _face_sym_dirichlet(surf.V, surf.F, surf.UV)
    a = _face_areas(surf.V, surf.F)
    series = {"ours (h)": ours}
    if isinstance(m.get("slim_free"), dict) and m["slim_free"].get("iterations"):
        from ..maps.parametrize import slim_free_boundary   # the table's baseline, recomputed (deterministic)

        slim = slim_free_boundary(surf.V, surf.F, surf.UV, iterations=int(m["slim_free"]["iterations"]))
        series["SLIM, free boundary"] = _face_sym_dirichlet(surf.V, surf.F, slim)
    series["input (SLIM, circle)"] = base
    rep.add_figure("distortion histogram", _histogram_figure(
        series, "symmetric Dirichlet per triangle (log)", "per-triangle distortion", log_x=True,
        weights={k: a for k in series}, ref=4.0))
    if mesh:
        rep.add_mesh("3D view: distortion of h per triangle", surf.V, surf.F, scalars=ours, log=True,
                     scalar_label="symmetric Dirichlet", cmap="viridis", lines=surf.seam)
    return rep


# ----------------------------------------------------------------------------
# surface-to-surface map
# ----------------------------------------------------------------------------


def add_surface_map_pair_sections(rep: Report, pair, **kw) -> Report:
    """Sections of a surface-to-surface map (:func:`neuralatlas.viz.pair_sections.add_surface_map_pair_sections`)."""
    from .pair_sections import add_surface_map_pair_sections as add

    return add(rep, pair, **kw)
