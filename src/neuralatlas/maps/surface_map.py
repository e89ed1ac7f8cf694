"""``NeuralSurfaceMap``: a network φ: Ω → R³ overfit to a prepared surface.

φ *is* the surface for every later map. Points are in the prepared
surface's normalised coordinates (area π); :meth:`NeuralSurfaceMap.points`
with ``space="input"`` maps them back to the user's coordinates.

The file (``kind = "neural_surface_map"``) holds the weights
(``param/<name>``), the network's architecture, the fit configuration, the
normalisation transform, provenance, the training history and metrics, and
the prepared surface itself (``surface/<name>``), so it loads, evaluates
and exports with no other file: ``neuralatlas.load(path)``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import FormatError
from ..io.npzfile import read_npz, write_npz
from ..prepared import PreparedSurface
from .networks import build_network, network_config

__all__ = ["NeuralSurfaceMap", "KIND", "VERSION", "default_device"]

KIND = "neural_surface_map"
VERSION = 1


def default_device() -> torch.device:
    """CUDA when available, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class NeuralSurfaceMap(nn.Module):
    """φ: Ω → R³ with its Jacobian and normals.

    Parameters
    ----------
    net
        A network of :mod:`neuralatlas.maps.networks` (it provides ``forward_with_jacobian``).
    surface
        The prepared surface φ was fit to (kept for evaluation, transforms and export).
    meta
        Fit configuration, history, metrics, provenance (JSON-serialisable).
    """

    def __init__(self, net: nn.Module, surface: Optional[PreparedSurface] = None, meta: Optional[dict] = None):
        super().__init__()
        self.net = net
        self.surface = surface
        self.meta = dict(meta or {})

    # -------------------------------------------------------------- evaluation
    def forward(self, uv: Tensor) -> Tensor:
        """φ(uv): (N, 2) → (N, 3), normalised coordinates."""
        return self.net(uv)

    def forward_with_jacobian(self, uv: Tensor) -> tuple[Tensor, Tensor]:
        """(φ(uv) (N, 3), J (N, 3, 2)) with J = ∂φ/∂uv, exact and differentiable."""
        return self.net.forward_with_jacobian(uv)

    def jacobian(self, uv: Tensor) -> Tensor:
        """J: (N, 3, 2)."""
        return self.forward_with_jacobian(uv)[1]

    def normals(self, uv: Tensor) -> Tensor:
        """Unit normals n = J_u × J_v / |J_u × J_v|: (N, 3)."""
        from ..diffgeo import normals

        return normals(self.jacobian(uv))

    @torch.no_grad()
    def points(self, uv: np.ndarray | Tensor, *, space: str = "normalized", batch: int = 65536) -> np.ndarray:
        """φ(uv) as a numpy array (N, 3), in ``"normalized"`` or the user's ``"input"`` coordinates."""
        if space not in ("normalized", "input"):
            raise ValueError(f"space must be 'normalized' or 'input', not {space!r}")
        p = next(self.parameters())
        uv = torch.as_tensor(np.asarray(uv), dtype=p.dtype, device=p.device)
        out = torch.cat([self.net(uv[i:i + batch]) for i in range(0, uv.shape[0], batch)]).cpu().double().numpy()
        if space == "input":
            if self.surface is None:
                raise ValueError("this map has no surface/transform to map back to input coordinates")
            out = self.surface.to_input_coordinates(out)
        return out

    @property
    def parameter_count(self) -> int:
        return int(sum(p.numel() for p in self.parameters()))

    @property
    def parameter_bytes(self) -> int:
        """Bytes of the weights (what the model costs to store, excluding the embedded surface)."""
        return int(sum(p.numel() * p.element_size() for p in self.parameters()))

    # -------------------------------------------------------------- I/O
    def save(self, path: str | Path) -> Path:
        """One self-describing ``.npz`` (atomic write)."""
        arrays, desc, meta = self.to_arrays()
        return write_npz(path, kind=KIND, version=VERSION, arrays=arrays, descriptions=desc, meta=meta)

    def to_arrays(self) -> tuple[dict, dict, dict]:
        """``(arrays, descriptions, meta)`` as stored in a file (also embedded in pair files)."""
        arrays: dict = {}
        desc: dict = {}
        for name, t in self.net.state_dict().items():
            arrays[f"param/{name}"] = t.detach().cpu().numpy()
            desc[f"param/{name}"] = f"network weight {name}"
        meta = dict(self.meta)
        meta["network"] = network_config(self.net)
        if self.surface is not None:
            sa, sd, sm = self.surface.to_arrays()
            for k, v in sa.items():
                arrays[f"surface/{k}"] = v
                desc[f"surface/{k}"] = "prepared surface: " + sd[k]
            meta["surface"] = sm
        return arrays, desc, meta

    @classmethod
    def load(cls, path: str | Path, *, device: str | torch.device | None = None) -> "NeuralSurfaceMap":
        """Read a map file. Raises :class:`~neuralatlas.errors.FormatError` for anything else."""
        arrays, meta = read_npz(path, kind=KIND, max_version=VERSION)
        return cls.from_arrays(arrays, meta, source=str(path), device=device)

    @classmethod
    def from_arrays(cls, arrays: dict, meta: dict, *, source: str = "<arrays>",
                    device: str | torch.device | None = None) -> "NeuralSurfaceMap":
        """Inverse of :meth:`to_arrays`, validating the content."""
        path = source
        try:
            net = build_network(meta["network"])
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"{path}: corrupted map (network: {exc})") from None
        state = {k[len("param/"):]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith("param/")}
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError:
            raise FormatError(f"{path}: corrupted map (weights do not fit the architecture)") from None
        if not all(torch.isfinite(t).all() for t in state.values()):
            raise FormatError(f"{path}: corrupted map (non-finite weights)")
        surface = None
        if "surface" in meta:
            sa = {k[len("surface/"):]: v for k, v in arrays.items() if k.startswith("surface/")}
            surface = PreparedSurface.from_arrays(sa, meta["surface"], source=str(path))
        m = {k: v for k, v in meta.items() if k not in ("format", "kind", "version", "arrays", "network", "surface")}
        out = cls(net, surface, m)
        return out.to(device or default_device())
