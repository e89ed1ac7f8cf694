"""The step budget and learning-rate schedule shared by every optimisation loop.

With a fixed ``steps`` the schedule depends only on the step number, so the
run is reproducible. With a time budget the schedule follows the elapsed
fraction of the budget and the loop stops when the budget is spent: a plan
made from the first steps' speed ended runs at a quarter of their budget when
the machine was busy at the start (43 of ~2,500 steps of a 180 s map on a
loaded CPU). ``total`` is then only an estimate, kept for progress bars.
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
        """True when the fixed steps are done or (for a time budget) the budget is spent."""
        if step == 1 and self._t1 is None:
            self._t1 = time.perf_counter()
        if self.fixed:
            return step >= self.total
        if step >= self.calibration_steps:
            per = (time.perf_counter() - (self._t1 or self.t0)) / max(step - 1, 1)
            self.total = step + max(0, int((self.budget_s - self.elapsed()) / max(per, 1e-6)))
        if self.elapsed() > self.budget_s:
            self.stop_reason = "budget"
            return True
        return False

    def fraction(self, step: int) -> float:
        """Progress in [0, 1]: ``step / steps`` for fixed steps, elapsed / budget otherwise."""
        if self.fixed:
            return min(step / self.total, 1.0) if self.total else 1.0
        return min(self.elapsed() / self.budget_s, 1.0) if self.budget_s > 0 else 1.0

    def scale(self, step: int) -> float:
        """Cosine factor for the learning rate at ``step``."""
        frac = self.fraction(step)
        return self.final_ratio + (1 - self.final_ratio) * 0.5 * (1 + math.cos(math.pi * frac))


def finite_gradients(module: torch.nn.Module) -> bool:
    """True if all gradients of ``module`` are finite; otherwise zero them so the step changes nothing."""
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    if all(torch.isfinite(g).all() for g in grads):
        return True
    for g in grads:
        g.zero_()
    return False
