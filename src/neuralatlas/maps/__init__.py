"""Neural surface maps: networks Ω → R³ overfit to prepared surfaces, their fitting, evaluation and export."""
from __future__ import annotations

from .evaluate import evaluate_map, peak_rss_mb
from .export import domain_triangulation, export_mesh, write_obj
from .fit import PRESETS, FitConfig, fit_surface_map, preset, warm_start_direct_grid
from .networks import MLP, FeatureGridMLP, GridConfig, MLPConfig, ResidualConfig, ResidualMLP, build_network
from .surface_map import NeuralSurfaceMap
from .compose import CommonDomainMap, Composition

__all__ = [
    "Composition", "CommonDomainMap",
    "NeuralSurfaceMap", "FitConfig", "PRESETS", "preset", "fit_surface_map", "warm_start_direct_grid",
    "evaluate_map", "peak_rss_mb", "domain_triangulation", "export_mesh", "write_obj",
    "MLP", "MLPConfig", "ResidualMLP", "ResidualConfig", "FeatureGridMLP", "GridConfig", "build_network",
]
