"""Figures that judge a result independently of how it was optimised (the literature's measures)."""
from .inter_surface import face_symmetric_dirichlet, vertex_map_distortion, vertex_map_face_energy

__all__ = ["face_symmetric_dirichlet", "vertex_map_distortion", "vertex_map_face_energy"]
