"""StepBudget: reproducible schedules for fixed steps, time-driven ones for budgets."""
import math

import pytest

from neuralatlas.maps import schedule
from neuralatlas.maps.schedule import StepBudget


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = FakeClock()
    monkeypatch.setattr(schedule.time, "perf_counter", c)
    return c


def test_fixed_steps_follow_a_cosine_in_the_step_number(clock):
    b = StepBudget(steps=100, budget_s=1e-9, final_ratio=0.1)
    assert b.scale(0) == pytest.approx(1.0)
    assert b.scale(50) == pytest.approx(0.1 + 0.9 * 0.5)
    assert b.scale(100) == pytest.approx(0.1)
    clock.t += 1e6                       # time does not matter with fixed steps
    assert not b.done(99) and b.done(100)


def test_time_budget_runs_until_the_budget_even_if_the_start_was_slow(clock):
    b = StepBudget(steps=None, budget_s=100.0, final_ratio=0.0, calibration_steps=10)
    step = 0
    while not b.done(step):
        clock.t += 5.0 if step < 10 else 0.1      # a busy machine at first, then fast
        step += 1
    # a plan from the first ten steps' speed would have stopped near step 20
    assert step > 500 and b.stop_reason == "budget"   # 10 slow steps (50 s), then 500 fast ones
    assert b.elapsed() == pytest.approx(100.0, abs=0.2)


def test_time_budget_schedule_follows_elapsed_time(clock):
    b = StepBudget(steps=None, budget_s=60.0, final_ratio=0.05)
    clock.t += 30.0
    assert b.scale(3) == pytest.approx(0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    clock.t += 60.0
    assert b.scale(4) == pytest.approx(0.05)
