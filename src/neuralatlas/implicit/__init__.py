"""Neural implicit surfaces that carry textures (Guan et al.): an OverfitSDF network plus a chart-decomposed
neural UV map, rendered by a sphere tracer (diffuse and normal mapping, texture editing) and compressed by
magnitude pruning.

>>> from neuralatlas.implicit import fit_implicit, preset, render    # doctest: +SKIP
>>> surf = fit_implicit("spot.obj", preset("fast"))
>>> image, info = render(surf, view=(30, 15), size=(512, 512))
"""
from __future__ import annotations

from .bake import bake_normal_map, decimate, write_textured_obj
from .config import PRESETS, ImplicitConfig, preset
from .model import KIND, ImplicitSurface, fit_implicit, load_mesh_for_implicit
from .networks import ChartClassifier, ChartUVNet, ColorNet, FourierFeatures, SDFNet, Siren, SirenLayer
from .prune import PruneConfig, prune_implicit, prune_masks
from .sdf import check_sign, evaluate_sdf, importance_samples, importance_weights, signed_distance
from .trace import Camera, frame_camera, render, render_mesh, sphere_trace
from .uv import default_texture, disk_atlas, generate_atlas, texture_lookup, uv_charts

__all__ = [
    "ImplicitConfig", "PRESETS", "preset", "ImplicitSurface", "fit_implicit", "load_mesh_for_implicit", "KIND",
    "SDFNet", "FourierFeatures", "SirenLayer", "Siren", "ChartClassifier", "ChartUVNet", "ColorNet",
    "signed_distance", "check_sign", "importance_weights", "importance_samples", "evaluate_sdf",
    "uv_charts", "texture_lookup", "default_texture", "generate_atlas", "disk_atlas",
    "Camera", "frame_camera", "sphere_trace", "render", "render_mesh",
    "PruneConfig", "prune_masks", "prune_implicit",
    "bake_normal_map", "decimate", "write_textured_obj",
]
