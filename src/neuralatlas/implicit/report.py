"""Report sections of an implicit surface: metrics against the baselines, renders, compression, pruning, 3D view."""
from __future__ import annotations

import numpy as np

__all__ = ["add_implicit_surface_sections"]


def _fmt(v):
    if v is None:
        return "–"
    if isinstance(v, float):
        return float(f"{v:.4g}")
    return v


def add_implicit_surface_sections(rep, surface, *, size=(256, 256), views=((30.0, 15.0), (150.0, 15.0)),
                                  mesh_resolution: int = 96, **_):
    """Append the sections of an :class:`~neuralatlas.implicit.model.ImplicitSurface` to a Report."""
    from .model import BASELINE_NETWORK
    from .trace import render

    m = surface.metrics
    prov = surface.meta.get("provenance", {})
    rep.add_section("Neural implicit surface with a chart-decomposed UV map",
                    f"Input `{prov.get('input')}`, atlas from {prov.get('atlas')} ({surface.charts} charts), "
                    f"preset `{surface.meta.get('config', {}).get('name')}`. Errors are relative to the bounding-box "
                    "diagonal; uv and colour errors are measured on exact surface samples.")
    rows = {"ours (classifier + UV net)": {"chart accuracy": _fmt(m.get("chart_accuracy")), "uv MAE": _fmt(m.get("uv_mae")),
                                          "colour MAE": _fmt(m.get("color_mae")), "bytes": m.get("bytes")}}
    for k, v in m.get("baselines", {}).items():
        rows[k] = {"chart accuracy": "–", "uv MAE": _fmt(v.get("uv_mae")), "colour MAE": _fmt(v.get("color_mae")),
                   "bytes": m.get("sdf_bytes", 0) + v.get("bytes", 0)}
    rep.add_table("Texture: ours against the baselines", rows,
                  note="bytes include the SDF network; OverfitColor predicts colour directly, so it has no uv")
    rep.add_table("Geometry and size", [{
        "SDF surface error / diag": _fmt(m.get("sdf_surface_error_rel")),
        "max": _fmt(m.get("sdf_surface_error_max_rel")), "Chamfer / diag": _fmt(m.get("chamfer_rel")),
        "network bytes": m.get("bytes"), "OBJ bytes": m.get("input_bytes"), "texture bytes": m.get("texture_bytes"),
        "ratio": f"1:{m.get('compression_ratio', float('nan')):.1f}", "sparsity": _fmt(m.get("sparsity"))}])
    modes = ["ours"] + [k for k in ("single_uv", "overfit_color") if BASELINE_NETWORK[k] in surface.networks]
    for az, el in views:
        imgs = [render(surface, view=(az, el), size=size, mode=mode, threads=1).image for mode in modes]
        rep.add_image(f"Renders from azimuth {az:g}°, elevation {el:g}°", np.concatenate(imgs, axis=1),
                      caption=" | ".join(modes))
    pr = surface.meta.get("pruning")
    if pr:
        rep.add_table("Magnitude pruning with retraining",
                      [{k: _fmt(v) for k, v in r.items()} for r in pr["rounds"]],
                      note=f"target sparsity {pr['config']['amount']} over {pr['config']['rounds']} rounds")
    V, F, FUV = surface.mesh(resolution=mesh_resolution)
    if F.shape[0]:
        tex = surface.texture
        if tex is None:
            from .uv import default_texture

            tex = default_texture()
        Vc = V[F].reshape(-1, 3)
        rep.add_mesh("Marching-cubes mesh with predicted uv", Vc, np.arange(Vc.shape[0]).reshape(-1, 3),
                     uv=np.clip(FUV.reshape(-1, 2), 0, 1), texture=tex,
                     caption=f"resolution {mesh_resolution}³, {F.shape[0]} faces")
    return rep
