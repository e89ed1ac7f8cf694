"""Issue 15 item 5: progress bars (step, loss, elapsed, remaining budget) only on a terminal, never with --json/--quiet."""
import io
import sys
from types import SimpleNamespace

from neuralatlas.cli.common import Progress, progress_enabled


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_bars_only_on_a_terminal(monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert not progress_enabled(SimpleNamespace(json=False, quiet=False))   # a log file, a pipe
    monkeypatch.setattr(sys, "stderr", FakeTTY())
    assert progress_enabled(SimpleNamespace(json=False, quiet=False))
    assert not progress_enabled(SimpleNamespace(json=True, quiet=False))
    assert not progress_enabled(SimpleNamespace(json=False, quiet=True))


def test_step_bar_shows_step_loss_and_remaining(monkeypatch):
    tty = FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    with Progress("fit", enabled=True, steps=100) as bar:
        bar.step(1, 0.5)
        bar.step(50, {"loss": 0.25, "chamfer": 1.0})
        bar.bar.refresh()
        text = tty.getvalue()
    assert "fit" in text and "50/100" in text and "step 50" in text and "loss 2.500e-01" in text
    assert "<" in text  # tqdm's elapsed<remaining


def test_time_bar_and_stage_messages(monkeypatch):
    tty = FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    with Progress("map", enabled=True, budget_s=120) as bar:
        bar.step(7, object())  # a trainer's callback(step, H): no loss to show
        bar.message("implicit: training the SDF")
        text = tty.getvalue()
    assert "/120 s" in text and "step 7" in text and "training the SDF" in text


def test_disabled_bar_writes_nothing(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with Progress("fit", enabled=False, steps=10) as bar:
        bar.step(3, 1.0)
        bar.message("x")
    assert err.getvalue() == ""


def test_step_takes_a_model_and_a_keyword_loss(monkeypatch):
    """The form maps' trainers can use without breaking (step, H) callbacks: callback(step, H, loss=loss)."""
    import torch

    from neuralatlas.demo import _time_bar

    tty = FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    H = torch.nn.Linear(1, 1, bias=False)  # one parameter: must still not be read as a loss
    with Progress("map", enabled=True, steps=10) as bar:
        bar.step(3, H)
        bar.bar.refresh()
        assert "step 3" in tty.getvalue() and "loss" not in tty.getvalue()
        bar.step(4, H, loss=torch.tensor(0.125))
        bar.bar.refresh()
        assert "step 4, loss 1.250e-01" in tty.getvalue()
        bar.step(5, H, loss=torch.ones(3))  # not a scalar: no loss shown, no error
        assert bar.bar.postfix == "step 5"
    cb, close = _time_bar(True, 5.0, "demo map")
    cb(1, H, loss=0.5)  # the demo's own bar accepts the keyword as well
    close()
