"""One small run of the demo pipeline per test session, shared by tests/test_demo.py and tests/viz/test_browser.py.

It is the real ``neuralatlas demo --quick`` (the ``quick`` preset, its budgets, its report),
run in this process: 124 s on the 2-core development machine at load 3 with one torch thread
(issue 18: the real quick demo runs once in ``make test``). ``NEURALATLAS_DEMO_TEST_BUDGETS=1``
cuts the budgets to fixed step counts instead (about a minute less; for quick local runs).
"""
from __future__ import annotations

import functools
import os
import tempfile
from pathlib import Path


@functools.lru_cache(maxsize=1)
def demo_run():
    """(DemoResult, DemoConfig) of the demo written to a temporary folder (kept for the session)."""
    from neuralatlas.demo import demo_preset, run_demo

    if os.environ.get("NEURALATLAS_DEMO_TEST_BUDGETS") == "1":
        cfg = demo_preset("quick", fit_steps=30, parametrize_steps=10, map_steps=15, eval_samples=5_000,
                          eval_resolution=96, slim_iterations=20)
        command = "neuralatlas demo --quick (test budgets)"
    else:
        cfg, command = demo_preset("quick"), "neuralatlas demo --quick"
    out = Path(tempfile.mkdtemp(prefix="neuralatlas-demo-")) / "demo"
    return run_demo(out, cfg, progress=False, command=command), cfg
