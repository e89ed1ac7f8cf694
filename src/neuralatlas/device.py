"""Choosing the torch device of a command: one rule for every trainer and renderer.

>>> resolve_device("cpu")                       # doctest: +SKIP
device(type='cpu')
>>> resolve_device("auto")                      # CUDA when this torch build sees a GPU, else the CPU
"""
from __future__ import annotations

from typing import Union

import torch

from .errors import NeuralAtlasError

__all__ = ["DEVICE_CHOICES", "DeviceError", "resolve_device", "describe"]

DEVICE_CHOICES = ("auto", "cpu", "cuda")


class DeviceError(NeuralAtlasError):
    """The requested device does not exist or is not available in this torch build."""


def resolve_device(device: Union[str, torch.device, None] = "auto") -> torch.device:
    """The torch device for ``device``.

    Parameters
    ----------
    device : ``"auto"`` or None (CUDA when available, else the CPU), ``"cpu"``, ``"cuda"``, ``"cuda:N"``,
        or a :class:`torch.device`.

    Returns
    -------
    torch.device

    Raises
    ------
    DeviceError
        An unknown device name, CUDA asked for on a machine or torch build without it, or a CUDA index
        beyond the visible GPUs (one line, saying what is available).
    """
    if device is None or (isinstance(device, str) and device.strip().lower() == "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if isinstance(device, torch.device):
        dev = device
    elif isinstance(device, str):
        try:
            dev = torch.device(device.strip().lower())
        except (RuntimeError, ValueError):
            raise DeviceError(f"unknown device {device!r}; choose one of {', '.join(DEVICE_CHOICES)} "
                              "(or cuda:N)") from None
    else:
        raise DeviceError(f"device must be a string or torch.device, got {type(device).__name__}")
    if dev.type == "cpu":
        return torch.device("cpu")
    if dev.type != "cuda":
        raise DeviceError(f"device {str(dev)!r} is not supported; choose one of {', '.join(DEVICE_CHOICES)}")
    if not torch.cuda.is_available():
        build = "this torch build has no CUDA support" if torch.version.cuda is None else "no CUDA GPU is visible"
        raise DeviceError(f"device {str(dev)!r} was requested but {build}; use --device cpu (or auto)")
    count = torch.cuda.device_count()
    if dev.index is not None and dev.index >= count:
        raise DeviceError(f"device {str(dev)!r} was requested but only {count} CUDA GPU(s) are visible")
    return dev


def describe(device: torch.device) -> str:
    """A short name for reports: ``"cpu"`` or ``"cuda:0 (NVIDIA H100)"``."""
    if device.type == "cuda":
        idx = device.index if device.index is not None else torch.cuda.current_device()
        return f"cuda:{idx} ({torch.cuda.get_device_name(idx)})"
    return str(device)

