"""The step budget and learning-rate schedule shared by every optimisation loop.

A budget in seconds becomes a step count after ``calibration_steps`` steps
(so the schedule depends only on the step number, and a run with a fixed
``steps`` is reproducible); the loop also stops once the budget is spent.
The learning rate follows a cosine from 1 to ``final_ratio`` (a factor).
"""
from __future__ import annotations

import math
import time
from typing import Optional

import torch

__all__ = ["StepBudget", "finite_gradients"]


class StepBudget:
    """``done(step)``, ``scale(step)``; ``total`` is the planned step count once known."""

    def __init__(self, *, steps: Optional[int], budget_s: float, final_ratio: float, calibration_steps: int = 10,
                 elapsed_s: float = 0.0, total: Optional[int] = None):
        self.fixed = steps is not None
        self.total = steps if steps is not None else total
        self.budget_s = float(budget_s)
        self.final_ratio = float(final_ratio)
        self.calibration_steps = calibration_steps
        self.elapsed0 = float(elapsed_s)
        self.t0 = time.perf_counter()
        self._t1: Optional[float] = None
        self.stop_reason = "steps"

    def elapsed(self) -> float:
        return self.elapsed0 + time.perf_counter() - self.t0

    def done(self, step: int) -> bool:
        """True when the planned steps are done or (for a time budget) the budget is spent."""
        if step == 1 and self._t1 is None:
            self._t1 = time.perf_counter()
        if self.total is None and step >= self.calibration_steps:
            per = (time.perf_counter() - (self._t1 or self.t0)) / max(step - 1, 1)
            self.total = step + max(0, int((self.budget_s - self.elapsed()) / max(per, 1e-6)))
        if self.total is not None and step >= self.total:
            return True
        if not self.fixed and self.elapsed() > self.budget_s:
            self.stop_reason = "budget"
            return True
        return False

    def scale(self, step: int) -> float:
        """Cosine factor for the learning rate at ``step``."""
        frac = min(step / self.total, 1.0) if self.total else 0.0
        return self.final_ratio + (1 - self.final_ratio) * 0.5 * (1 + math.cos(math.pi * frac))


def finite_gradients(module: torch.nn.Module) -> bool:
    """True if all gradients of ``module`` are finite; otherwise zero them so the step changes nothing."""
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    if all(torch.isfinite(g).all() for g in grads):
        return True
    for g in grads:
        g.zero_()
    return False
