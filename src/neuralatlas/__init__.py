"""neuralatlas: neural networks as maps of surfaces.

The Python API comes first; the ``neuralatlas`` command is a thin layer over it.

>>> import neuralatlas as na                      # doctest: +SKIP
>>> surf = na.prepare("spot.obj")                  # cut, normalise, parameterise
>>> surf.save("spot.prep.npz"); na.load("spot.prep.npz")
"""
from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "prepare", "load", "PreparedSurface", "NeuralAtlasError", "data_path"]

from .errors import NeuralAtlasError


def __getattr__(name):  # lazy: importing neuralatlas does no work
    if name == "prepare":
        from .preparation import prepare

        return prepare
    if name == "PreparedSurface":
        from .prepared import PreparedSurface

        return PreparedSurface
    if name == "data_path":
        from .data import data_path

        return data_path
    raise AttributeError(f"module 'neuralatlas' has no attribute {name!r}")


def load(path):
    """Load any neuralatlas result file, dispatching on the ``kind`` recorded in it.

    Raises :class:`~neuralatlas.errors.FormatError` (one line, naming the file) for anything that is not a
    well-formed neuralatlas file, including crafted metadata that a kind's reader does not expect.
    """
    from .errors import FormatError, NeuralAtlasError

    try:
        return _load(path)
    except NeuralAtlasError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, RuntimeError) as exc:
        raise FormatError(f"{path}: corrupted file ({exc.__class__.__name__}: "
                          f"{str(exc).splitlines()[0][:80] if str(exc) else ''})") from None


def _load(path):
    from .io.npzfile import read_meta
    from .errors import FormatError

    from pathlib import Path

    if Path(path).is_dir() and (Path(path) / "collection.npz").is_file():  # a collection folder
        path = Path(path) / "collection.npz"
    kind = read_meta(path).get("kind")
    if kind == "surface_collection":
        from .maps.collection import SurfaceCollection

        return SurfaceCollection.load(path)
    if kind == "prepared_surface":
        from .prepared import PreparedSurface

        return PreparedSurface.load(path)
    if kind == "neural_parameterization":
        from .maps.parametrize import NeuralParameterization

        return NeuralParameterization.load(path)
    if kind == "surface_map_pair":
        from .maps.pair import SurfacePair

        return SurfacePair.load(path)
    if kind == "neural_surface_map":
        from .maps.surface_map import NeuralSurfaceMap

        return NeuralSurfaceMap.load(path)
    if kind == "surface_atlas":
        from .atlas.result import SurfaceAtlas

        return SurfaceAtlas.load(path)
    if kind == "implicit_surface":
        from .implicit.model import ImplicitSurface

        return ImplicitSurface.load(path)
    raise FormatError(f"{path}: unknown neuralatlas file kind {kind!r}")
