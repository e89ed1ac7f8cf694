"""Mesh geometry on numpy arrays: I/O, cleaning, topology, cutting, parameterisation, sampling.

Conventions (libigl's): ``V`` #V by 3 float64 positions, ``F`` #F by 3 int64
triangles, ``UV`` #V by 2 parameter coordinates, ``J`` index maps.
"""
from __future__ import annotations

from .clean import CleanResult, clean_mesh, triangle_areas
from .cut import CutResult, cut_graph, cut_to_disk, seam_edges, seam_twins
from .distortion import conformal_distortion, flipped_triangles, pl_jacobians, pl_surface_jacobians, symmetric_dirichlet, uv_signed_areas
from .io import MeshData, read_mesh
from .normalize import Similarity, area_normalization
from .parameterize import UVResult, boundary_is_injective, harmonic_uv, parameterize_disk, slim_refine, tutte_uv
from .sampling import SurfaceSamples, UVLocator, locate_uv, sample_domain, sample_surface, uv_of_points
from .topology import TopologyReport, boundary_loops, euler_characteristic, topology_report

__all__ = [
    "CleanResult", "clean_mesh", "triangle_areas",
    "CutResult", "cut_graph", "cut_to_disk", "seam_edges", "seam_twins",
    "conformal_distortion", "flipped_triangles", "pl_jacobians", "pl_surface_jacobians", "symmetric_dirichlet", "uv_signed_areas",
    "MeshData", "read_mesh",
    "Similarity", "area_normalization",
    "UVResult", "boundary_is_injective", "harmonic_uv", "parameterize_disk", "slim_refine", "tutte_uv",
    "SurfaceSamples", "UVLocator", "locate_uv", "sample_domain", "sample_surface", "uv_of_points",
    "TopologyReport", "boundary_loops", "euler_characteristic", "topology_report",
]
