"""Batches: the same jobs (prepare, fit, parametrize, implicit, map) over a dataset of shapes, on Ray.

>>> from neuralatlas.batch import read_manifest, BatchOptions, run_batch   # doctest: +SKIP
>>> m = read_manifest("meshes/*.obj")
>>> res = run_batch(m, BatchOptions(jobs=("prepare", "fit"), steps=500), "out/batch")
>>> res.counts, res.table, res.summary

Ray is an optional extra (``pip install 'neuralatlas[distributed]'``), imported
only when a batch runs.
"""
from __future__ import annotations

__all__ = ["Item", "Manifest", "ManifestError", "read_manifest", "BatchOptions", "JOB_KINDS", "plan_jobs",
           "run_job", "result_dir", "BatchResult", "run_batch", "import_ray", "write_summary"]

_WHERE = {"Item": "manifest", "Manifest": "manifest", "ManifestError": "manifest", "read_manifest": "manifest",
          "BatchOptions": "jobs", "JOB_KINDS": "jobs", "plan_jobs": "jobs", "run_job": "jobs", "result_dir": "jobs",
          "BatchResult": "runner", "run_batch": "runner", "import_ray": "runner", "write_summary": "summary"}


def __getattr__(name):  # lazy: importing the package imports neither torch nor ray
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module 'neuralatlas.batch' has no attribute {name!r}")
