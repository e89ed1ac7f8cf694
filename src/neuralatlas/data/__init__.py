"""Meshes embedded in the package (no download at run time).

* ``spot``: Keenan Crane's spot cow (public domain, see spot_README.txt), with UVs and texture.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["EMBEDDED", "data_path"]

EMBEDDED = {"spot": "spot.obj"}


def data_path(name: str) -> Path:
    """Path of an embedded mesh by name (``"spot"``)."""
    if name not in EMBEDDED:
        from ..errors import NeuralAtlasError

        raise NeuralAtlasError(f"no embedded mesh {name!r}; available: {', '.join(EMBEDDED)}")
    return Path(str(resources.files(__name__).joinpath(EMBEDDED[name])))
