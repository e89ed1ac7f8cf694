"""Named configuration presets with checked keyword overrides (no silent typos)."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable, Mapping, TypeVar

from ..errors import NeuralAtlasError

__all__ = ["named_preset"]

C = TypeVar("C")


def named_preset(registry: Mapping[str, Callable[[], C]], name: str, overrides: dict, *, what: str) -> C:
    """``registry[name]()`` with ``overrides`` applied; unknown names or option keys raise."""
    if name not in registry:
        raise NeuralAtlasError(f"unknown preset {name!r}; choose one of {', '.join(registry)}")
    cfg = registry[name]()
    bad = set(overrides) - set(cfg.__dataclass_fields__)
    if bad:
        raise NeuralAtlasError(f"unknown {what} options: {', '.join(sorted(bad))}")
    return replace(cfg, **overrides)
