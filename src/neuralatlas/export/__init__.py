"""Results a user can take away: meshes with UVs (OBJ/MTL/PNG, GLB, PLY), baked texture transfer, descriptions.

>>> from neuralatlas.export import export_result, describe, format_description   # doctest: +SKIP
>>> export_result(PreparedSurface.load("spot.prep.npz"), "spot_uv.obj", checker=True)
>>> print(format_description(describe("spot.prep.npz")))
"""
from .bake import LAYOUTS, bake_texture, bake_texture_transfer, sample_image, source_layout
from .describe import describe, format_description
from .mesh import TexturedMesh, checker_texture, fit_unit_square, prepared_mesh, split_corners, write_textured_mesh
from .result import export_result, result_meshes

__all__ = ["export_result", "result_meshes", "describe", "format_description", "bake_texture_transfer",
           "bake_texture", "source_layout", "sample_image", "LAYOUTS", "TexturedMesh", "write_textured_mesh",
           "split_corners", "prepared_mesh", "fit_unit_square", "checker_texture"]
