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

__all__ = ["StepBudget", "StepGuard", "finite_gradients"]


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


class StepGuard:
    """Undo a step that made the loss non-finite or explode, and halve the step size.

    Call ``accept(loss, step)`` with the loss at the current parameters before backward: if the
    loss is finite and at most ``factor`` × the lowest of the last ``window`` accepted losses
    (``warmup_factor`` for the first ``warmup`` steps: Adam's first step raised the loss 17-fold
    on a normal map), the current parameters and optimiser state are remembered and it returns
    True. Otherwise the state with the lowest accepted loss is restored, ``lr_scale`` is halved,
    the event is
    recorded in ``events`` and it returns False (skip this step; multiply the learning rate by
    ``lr_scale``). ``after_backward(step)`` zeroes non-finite gradients (counted as an event).
    Raises :class:`~neuralatlas.errors.NeuralAtlasError` only when the very first loss is
    non-finite (the input, not the step size, is at fault). After ``max_reductions`` halvings
    ``stopped`` is set (the step size is then ~10⁻⁹ of the first, so further steps would change
    nothing): the loop ends with the last good state, and the event says so.
    """

    def __init__(self, params, opt: torch.optim.Optimizer, *, factor: float = 10.0, window: int = 50,
                 max_reductions: int = 30, warmup: int = 10, warmup_factor: float = 100.0):
        self.params = [p for p in params]
        self.opt = opt
        self.factor, self.window, self.max_reductions = float(factor), int(window), int(max_reductions)
        self.warmup, self.warmup_factor = int(warmup), float(warmup_factor)
        self._best = None
        self.lr_scale = 1.0
        self.reductions = 0
        self.stopped = False
        self.events: list[dict] = []
        self._good: list[float] = []
        self._state = None

    def _snapshot(self):
        import copy

        self._state = ([p.detach().clone() for p in self.params], copy.deepcopy(self.opt.state_dict()))

    def _restore(self):
        state = self._best[1] if self._best is not None else self._state
        with torch.no_grad():
            for p, v in zip(self.params, state[0]):
                p.copy_(v)
        self.opt.load_state_dict(state[1])

    def accept(self, loss: torch.Tensor, step: int) -> bool:
        from ..errors import NeuralAtlasError

        value = float(loss.detach())
        finite = math.isfinite(value)
        if self._state is None:
            if not finite:
                raise NeuralAtlasError(f"the loss is not finite at the start ({value}): check the inputs")
            self._snapshot()
            self._good.append(value)
            return True
        # the lowest of the recent accepted losses: against their median, steps that each made things
        # a little worse were accepted one after the other (a 100x learning rate ratcheted up that way)
        ref = min(self._good[-self.window:])
        factor = self.warmup_factor if len(self._good) < self.warmup else self.factor
        if finite and value <= factor * max(ref, 1e-12):
            self._snapshot()
            self._good.append(value)
            if self._best is None or value <= self._best[0]:
                self._best = (value, self._state)
            return True
        self._restore()
        self.lr_scale *= 0.5
        self.reductions += 1
        self.events.append({"step": step, "event": "undone", "loss": value if finite else str(value),
                            "reference": ref, "lr_scale": self.lr_scale})
        if self.reductions >= self.max_reductions:
            self.stopped = True
            self.events.append({"step": step, "event": f"stopped: step size halved {self.reductions} times"})
        return False

    def after_backward(self, step: int) -> None:
        grads = [p.grad for p in self.params if p.grad is not None]
        if all(torch.isfinite(g).all() for g in grads):
            return
        for g in grads:
            g.zero_()
        self.events.append({"step": step, "event": "non-finite gradient zeroed"})
