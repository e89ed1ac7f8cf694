"""One small run of the demo pipeline per test session, shared by tests/test_demo.py and tests/viz/test_browser.py.

The pipeline and the report are those of ``neuralatlas demo --quick``; only the budgets are
cut (fixed step counts) so the suite stays fast. ``NEURALATLAS_SLOW=1`` (or the older
``NEURALATLAS_TEST_REAL_QUICK_DEMO=1``) runs the real ``--quick`` preset instead (its budgets
alone add up to 50 s of training; several minutes on a loaded 2-core machine).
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

    if "1" in (os.environ.get("NEURALATLAS_SLOW"), os.environ.get("NEURALATLAS_TEST_REAL_QUICK_DEMO")):
        cfg = demo_preset("quick")
    else:
        cfg = demo_preset("quick", fit_steps=30, parametrize_steps=10, map_steps=15, eval_samples=5_000,
                          eval_resolution=96, slim_iterations=20)
    out = Path(tempfile.mkdtemp(prefix="neuralatlas-demo-")) / "demo"
    return run_demo(out, cfg, progress=False, command="neuralatlas demo --quick (test budgets)"), cfg
