"""One place for the rules that make a ``steps=`` run bit-reproducible.

A run with a fixed step count and seed on the CPU gives the same arrays, bit
for bit, every time (the tests run every trainer twice and compare the saved
files). What that takes, and what every trainer does through this module:

* all randomness comes from explicitly seeded generators: ``torch.manual_seed``
  before a network is built, a ``torch.Generator`` / ``np.random.default_rng``
  seeded from the run's seed for every sample and batch (never the global numpy
  state), drawn on the CPU so the batches are the same on every device;
* the learning-rate schedule depends on the step only (``steps=``); a budget in
  seconds stops after however many steps fitted in the time, so it is not
  reproducible by nature;
* the same number of torch threads (reductions are split by thread), the same
  torch build and the same device;
* on CUDA, :func:`reproducible` additionally asks torch for deterministic
  kernels (``torch.use_deterministic_algorithms(True, warn_only=True)``, cuDNN
  deterministic, no benchmark autotuning); results on CUDA and the CPU differ
  in the last bits.

>>> with reproducible(seed):                    # doctest: +SKIP
...     net = build(); train(net)
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import numpy as np
import torch

__all__ = ["seed_everything", "reproducible", "numpy_rng", "torch_generator"]


def seed_everything(seed: int) -> None:
    """Seed torch's global generator (CPU and every CUDA device) for network initialisation."""
    torch.manual_seed(int(seed))


def numpy_rng(seed: int, stream: int = 0) -> np.random.Generator:
    """An independent numpy generator for ``(seed, stream)``; streams keep sample sets apart."""
    return np.random.default_rng([int(seed), int(stream)] if stream else int(seed))


def torch_generator(seed: int, device="cpu") -> torch.Generator:
    """A seeded ``torch.Generator`` on ``device`` (batches are drawn from it, not the global state)."""
    return torch.Generator(device=device).manual_seed(int(seed))


@contextmanager
def reproducible(seed: int) -> Iterator[None]:
    """Seed torch and use deterministic kernels for the duration of a training run; restores the flags after."""
    old = (torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(),
           torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark)
    seed_everything(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.backends.cudnn.deterministic = True
    torch.backends.cudnn.benchmark = False
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(old[0], warn_only=old[1])
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = old[2], old[3]
