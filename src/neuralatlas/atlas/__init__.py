"""Joint surface atlases (Deprelle et al., "Learning Joint Surface Atlases").

A learned 2D domain (a mixture of Gaussians with learnable means), a
parametrisation φ: R² → R³ with normals from its Jacobian, a chart map
ψ: R⁶ → R², for one shape or a collection (auto-decoder codes), with the
AtlasNet / AtlasNet-v2 baselines and the Table 1 ablations as switches.

>>> from neuralatlas.atlas import read_shape, atlas_config, fit_atlas, evaluate_atlas  # doctest: +SKIP
>>> shapes = [read_shape(p) for p in ("teddy_1.obj", "teddy_2.obj")]
>>> atlas = fit_atlas(shapes, atlas_config("fast", "full", budget_s=600))
>>> atlas.save("teddy.atlas.npz"); evaluate_atlas(atlas, keypoints=["teddy_1.vts", "teddy_2.vts"])
"""
from __future__ import annotations

__all__ = [
    "GaussianMixtureDomain", "repulsion",
    "AtlasModel", "AtlasSpec",
    "chamfer", "chamfer_terms", "nearest_neighbours", "isometric_energy",
    "AtlasConfig", "atlas_config", "fit_atlas", "PRESETS", "METHODS",
    "Shape", "read_shape", "shape_from_arrays",
    "SurfaceAtlas", "transfer_points", "transfer_keypoints",
    "evaluate_atlas", "point_set_metrics", "PAPER_SHREC",
    "domain_mesh", "atlas_meshes", "checkerboard", "write_textured_obj", "render_density", "render_shapes",
]

_WHERE = {
    "GaussianMixtureDomain": "domain", "repulsion": "domain",
    "AtlasModel": "model", "AtlasSpec": "model",
    "chamfer": "losses", "chamfer_terms": "losses", "nearest_neighbours": "losses", "isometric_energy": "losses",
    "AtlasConfig": "train", "atlas_config": "train", "fit_atlas": "train", "PRESETS": "train", "METHODS": "train",
    "Shape": "inputs", "read_shape": "inputs", "shape_from_arrays": "inputs",
    "SurfaceAtlas": "result", "transfer_points": "result", "transfer_keypoints": "result",
    "evaluate_atlas": "evaluate", "point_set_metrics": "evaluate", "PAPER_SHREC": "evaluate",
    "domain_mesh": "mesh", "atlas_meshes": "mesh", "checkerboard": "mesh", "write_textured_obj": "mesh",
    "render_density": "mesh", "render_shapes": "mesh",
}


def __getattr__(name):  # lazy: importing the package does no work
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module 'neuralatlas.atlas' has no attribute {name!r}")
