"""Exceptions raised by neuralatlas.

Every error a user can cause (bad files, bad options, NaNs) is a
:class:`NeuralAtlasError`; the CLI turns it into one line on stderr and a
non-zero exit code. Anything else is a bug.
"""
from __future__ import annotations

__all__ = ["NeuralAtlasError", "MeshError", "TopologyError", "ParameterizationError", "FormatError"]


class NeuralAtlasError(Exception):
    """Base class of all errors caused by the input or options."""


class MeshError(NeuralAtlasError):
    """The mesh file cannot be read, is not a triangle mesh, or cannot be repaired."""


class TopologyError(NeuralAtlasError):
    """The surface cannot be cut to a topological disk."""


class ParameterizationError(NeuralAtlasError):
    """No bijective parameterisation could be computed."""


class FormatError(NeuralAtlasError):
    """A neuralatlas file is missing, corrupted, or of the wrong kind."""
